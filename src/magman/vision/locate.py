"""Frames -> world ball centres: the tracker and the exact ray cast set up once for a platform.

The closed loop (``magman.loop.VisionPipeline``, rendered frames) and the runtime
(``magman.runtime.capture.VisionLocator``, camera frames) both turn an image into one world
centre per configured ball; :class:`BallLocator` is that step. The tracker
(:class:`magman.vision.BallTracker`) follows each ball in a window around its prediction and
searches the full frame for lost ones; each detection's blob centroid is cast onto the platform's
centre surface with the perspective correction (:func:`magman.vision.cast_to_surface` with
``ball_radius``), so the centres are exact for any camera pose, flat and rim alike.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from magman.geometry.profiles import centre_profile

from .camera import CameraModel
from .tracking import BallTracker

Array = NDArray[np.float64]


@dataclass
class Located:
    """World centres of the configured balls in one frame (row b = ball b; NaN where not found).

    Attributes
    ----------
    centres : (B, 3) world ball centres (m) on the centre surface.
    pixels : (B, 2) image centroids (px).
    quality : (B,) detection quality in [0, 1]; 0 where not found.
    """

    centres: Array
    pixels: Array
    quality: Array

    @property
    def found(self) -> NDArray[np.bool_]:
        return np.all(np.isfinite(self.centres), axis=-1)


class BallLocator:
    """Turns frames into the world centres of a platform's balls (one row per ``platform.balls``).

    Parameters
    ----------
    platform : Platform
        Camera (unless ``camera`` is given), surface and balls (colours, radius).
    camera : CameraModel, optional
        The calibrated camera; default ``platform.camera``.
    **tracker_options
        Passed to :class:`BallTracker` (``preset``, ``min_quality``, ``search``, ...).
    """

    def __init__(self, platform: Any, camera: CameraModel | None = None, **tracker_options):
        self.camera = camera if camera is not None else CameraModel.from_config(platform.camera)
        self.profile = centre_profile(platform.surface, platform.ball.radius)
        self.colors = [ball.color for ball in platform.balls]
        self.ball_count = len(self.colors)
        self.tracker = BallTracker(
            self.colors, camera=self.camera, profile=self.profile, ball_radius=platform.ball.radius, **tracker_options
        )

    def reset(self) -> None:
        """Forget the tracks (the next frame is searched in full)."""
        self.tracker.reset()

    def locate(self, image: NDArray[np.uint8], t: float | None = None) -> Located:
        """Track the balls in ``image`` and cast them onto the centre surface."""
        centres = np.full((self.ball_count, 3), np.nan)
        pixels = np.full((self.ball_count, 2), np.nan)
        quality = np.zeros(self.ball_count)
        for detection in self.tracker.update(image, t):
            index = detection.track if detection.track >= 0 else 0
            if index < self.ball_count and detection.world is not None:
                centres[index] = detection.world
                pixels[index] = detection.u, detection.v
                quality[index] = detection.quality
        return Located(centres, pixels, quality)

    def horizontal(self, image: NDArray[np.uint8], t: float | None = None) -> Array:
        """(B, 2) horizontal world centres (m), NaN rows for balls not found (what the controllers use)."""
        return self.locate(image, t).centres[:, :2].copy()

    __call__ = horizontal
