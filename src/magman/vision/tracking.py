"""Ball tracking: window-only tracking of found balls, full-frame search for lost ones.

Pipeline (the aa4cc/raspi-ballpos idea, with a sub-pixel edge fit instead of moments):

1. **Coarse** (:mod:`magman.vision.coarse`; full frame, only when a ball is not being tracked):
   colour classification of a coarse grid of the frame, connected components, area and
   roundness checks, k-means seeds for touching balls of one colour.
2. **Refine** (:mod:`magman.vision.refine`, numba, in a window around each seed): the outermost
   edge of the colour membership along 32 rays, located to sub-pixel precision, and a robust
   circle fit, with a quality in [0, 1]. For a ball cut by the image border the silhouette cone
   is fitted to the edge rays instead (:mod:`magman.vision.silhouette`), since a circle fit of
   part of an ellipse is biased.
3. **Track** (here): while a ball is found, the next frame is only searched in a window around
   its constant-velocity prediction; the full-frame search runs only for the balls that are lost,
   and a fresh detection re-acquires the lost track of its colour that was last seen nearest.

The returned centre is the centroid of the ball's image (a circle fit of the silhouette
ellipse), turned into a world centre by :func:`magman.vision.cast_to_surface` with
``ball_radius`` (perspective correction) when the tracker has a camera and a profile.

The stages' public names are re-exported here, so that this module is the one import for the
whole pipeline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from magman.geometry.profiles import Profile

from .camera import CameraModel
from .coarse import CoarseBlob, classify_grid, coarse_blobs, shrink_factor
from .colors import ColorClass, color_classes, hue_lut
from .raycast import cast_to_surface
from .refine import RAYS, RESULT_FIELDS, refine_balls
from .silhouette import fit_cone, silhouette_centroid

__all__ = [
    "RAYS",
    "RESULT_FIELDS",
    "BallTracker",
    "CoarseBlob",
    "Detection",
    "classify_grid",
    "coarse_blobs",
    "detect_balls",
    "fit_cone",
    "refine_balls",
    "silhouette_centroid",
]

Array = NDArray[np.float64]


@dataclass
class Detection:
    """One ball found in a frame: image centroid (px), radius (px), quality, optional world centre (m)."""

    color: str
    u: float
    v: float
    radius: float
    quality: float
    world: Array | None = None
    track: int = -1

    def as_dict(self) -> dict:
        x, y, z = (float("nan"),) * 3 if self.world is None else (float(c) for c in self.world)
        return {
            "color": self.color, "u": self.u, "v": self.v, "x": x, "y": y, "z": z,
            "radius": self.radius, "quality": self.quality,
        }


@dataclass
class _Track:
    """One configured ball's state: last image centroid and radius (px), its displacement over the last
    frame (the constant-velocity prediction is (u + du, v + dv)), whether it is found, its index in ``colors``."""

    color: str
    u: float
    v: float
    radius: float
    du: float = 0.0
    dv: float = 0.0
    found: bool = False
    ident: int = 0


@dataclass
class BallTracker:
    """Detects and tracks balls of given colours in frames; optionally maps them to world centres.

    Parameters
    ----------
    colors : list of str
        One entry per ball (repeat a colour for several balls of one colour), e.g.
        ``["blue"]`` or ``["green", "green"]``.
    expected_radius : float, optional
        Image radius of a ball (px). Default: from ``camera`` and ``ball_radius`` at the world origin.
    camera : CameraModel, optional
    profile : Profile, optional
        Centre surface; with ``camera`` each detection also gets its world centre.
    ball_radius : float
        Ball radius (m), for the expected image radius and the perspective correction.
    preset : str
        Colour threshold preset (:data:`magman.vision.colors.PRESETS`) or a thresholds file (``colors.toml``,
        :func:`magman.vision.colors.load_thresholds`).
    min_quality : float
        Detections below this quality are dropped.
    min_chroma : float
        Smallest chroma (max - min of B, G, R) whose hue is trusted in the refinement.
    search : float
        Extra search radius (px) around a track's prediction.
    """

    colors: list[str]
    expected_radius: float | None = None
    camera: CameraModel | None = None
    profile: Profile | None = None
    ball_radius: float = 0.015
    preset: str = "default"
    min_quality: float = 0.2
    min_chroma: float = 12.0
    search: float = 10.0
    classes: dict[str, ColorClass] = field(init=False)
    tracks: list[_Track] = field(init=False)

    def __post_init__(self):
        self.colors = list(self.colors)
        self.classes = {c.name: c for c in color_classes(sorted(set(self.colors)), self.preset)}
        if self.expected_radius is None:
            if self.camera is None:
                raise ValueError("expected_radius or camera is needed")
            self.expected_radius = float(self.camera.sphere_pixel_radius(np.zeros(3), self.ball_radius))
        self.tracks = [_Track(c, np.nan, np.nan, self.expected_radius, ident=i) for i, c in enumerate(self.colors)]
        self._class_order = tuple(self.classes.values())
        self._lut_of = {c.name: i for i, c in enumerate(self._class_order)}
        self._luts = _hue_luts(self._class_order)

    def reset(self) -> None:
        for track in self.tracks:
            track.found = False
            track.du = track.dv = 0.0

    def _refine(self, image, seeds: Array, radii: Array, search: Array, colors: list[str]) -> Array:
        image = np.ascontiguousarray(image)
        index = np.array([self._lut_of[c] for c in colors], dtype=np.int64)
        result, edges = refine_balls(image, seeds, radii, search, self._luts, index, self.min_chroma)
        if self.camera is not None:
            # A ball cut by the image border shows only part of its (elliptical) outline, where a
            # circle fit is biased by up to a pixel: fit the silhouette cone to the edge rays instead.
            for b in np.flatnonzero(result[:, 6] > 0):
                if np.isfinite(result[b, 0]):
                    points = edges[b]
                    centroid = silhouette_centroid(self.camera, points[np.isfinite(points[:, 0])])
                    if centroid is not None:
                        result[b, 0], result[b, 1] = centroid
        return result

    def _world(self, detections: list[Detection]) -> None:
        if self.camera is None or self.profile is None or not detections:
            return
        pixels = np.array([[d.u, d.v] for d in detections])
        centres = cast_to_surface(self.camera, pixels, self.profile, ball_radius=self.ball_radius)
        for d, c in zip(detections, centres):
            d.world = c
        return centres

    def detect(self, image: NDArray[np.uint8]) -> list[Detection]:
        """Full-frame detection, no tracking state used or changed."""
        counts: dict[str, int] = {}
        for c in self.colors:
            counts[c] = counts.get(c, 0) + 1
        blobs = coarse_blobs(image, list(self.classes.values()), self.expected_radius, counts)
        detections = self._refine_blobs(image, blobs)
        self._world(detections)
        return detections

    def _refine_blobs(self, image, blobs: list[CoarseBlob]) -> list[Detection]:
        if not blobs:
            return []
        seeds = np.array([[b.u, b.v] for b in blobs])
        radii = np.full(len(blobs), float(self.expected_radius))
        factor = shrink_factor(image.shape[1], self.expected_radius)
        search = np.full(len(blobs), 2.0 * factor + 2.0)
        result = self._refine(image, seeds, radii, search, [b.color for b in blobs])
        detections = [
            Detection(b.color, float(r[0]), float(r[1]), float(r[2]), float(r[3]))
            for b, r in zip(blobs, result)
            if np.isfinite(r[0]) and r[3] >= self.min_quality
        ]
        return _unique(detections, 0.8 * self.expected_radius)

    def update(self, image: NDArray[np.uint8], t: float | None = None) -> list[Detection]:
        """Track in a window around each found ball; run the full-frame search for lost balls.

        Returns the detections of this frame (at most one per configured ball), with
        ``track`` set to the ball's index in ``colors``.
        """
        found_tracks = [tr for tr in self.tracks if tr.found]
        detections: list[Detection] = []
        if found_tracks:
            seeds = np.array([[tr.u + tr.du, tr.v + tr.dv] for tr in found_tracks])
            radii = np.array([tr.radius for tr in found_tracks])
            search = np.array([self.search + 0.5 * math.hypot(tr.du, tr.dv) for tr in found_tracks])
            result = self._refine(image, seeds, radii, search, [tr.color for tr in found_tracks])
            # Plain floats from here: per-element numpy scalars cost more than the refinement of a ball.
            for tr, (u, v, radius, quality, *_) in zip(found_tracks, result.tolist()):
                if math.isfinite(u) and quality >= self.min_quality:
                    tr.du, tr.dv = u - tr.u, v - tr.v
                    tr.u, tr.v, tr.radius = u, v, radius
                else:
                    tr.found = False
            _drop_duplicate_tracks(self.tracks, 0.8 * self.expected_radius)
            # A track dropped as a duplicate reports nothing (the ball is reported by the other one).
            detections = [
                Detection(tr.color, tr.u, tr.v, tr.radius, quality, track=tr.ident)
                for tr, quality in zip(found_tracks, result[:, 3].tolist())
                if tr.found
            ]
        lost = [tr for tr in self.tracks if not tr.found]
        if lost:
            counts: dict[str, int] = {}
            for tr in lost:
                counts[tr.color] = counts.get(tr.color, 0) + 1
            blobs = coarse_blobs(image, [self.classes[c] for c in counts], self.expected_radius, counts)
            fresh = self._refine_blobs(image, blobs)
            taken = [(d.u, d.v) for d in detections]
            for d in fresh:
                if any(np.hypot(d.u - u, d.v - v) < 0.8 * self.expected_radius for u, v in taken):
                    continue
                candidates = [tr for tr in lost if tr.color == d.color and not tr.found]
                if not candidates:
                    continue
                # Re-acquire the lost track of this colour that was last seen nearest.
                def distance(tr, d=d):
                    return np.hypot(tr.u - d.u, tr.v - d.v) if np.isfinite(tr.u) else 0.0

                tr = min(candidates, key=distance)
                tr.u, tr.v, tr.radius, tr.du, tr.dv, tr.found = d.u, d.v, d.radius, 0.0, 0.0, True
                d.track = tr.ident
                detections.append(d)
                taken.append((d.u, d.v))
        detections.sort(key=lambda d: d.track)
        self._world(detections)
        return detections


def _unique(detections: list[Detection], min_distance: float) -> list[Detection]:
    """Drop detections that converged onto the same ball (keep the better one)."""
    kept: list[Detection] = []
    for d in sorted(detections, key=lambda d: -d.quality):
        if all(np.hypot(d.u - k.u, d.v - k.v) >= min_distance for k in kept):
            kept.append(d)
    return kept


def _drop_duplicate_tracks(tracks: list[_Track], min_distance: float) -> None:
    alive = [tr for tr in tracks if tr.found]
    for i, a in enumerate(alive):
        for b in alive[i + 1 :]:
            if a.found and b.found and math.hypot(a.u - b.u, a.v - b.v) < min_distance:
                b.found = False


def detect_balls(
    image: NDArray[np.uint8],
    colors: list[str] | None = None,
    *,
    max_balls: int | None = None,
    expected_radius: float | None = None,
    camera: CameraModel | None = None,
    profile: Profile | None = None,
    ball_radius: float = 0.015,
    preset: str = "default",
) -> list[Detection]:
    """Full-frame detection of balls (the ``magman vision detect`` command).

    With ``colors`` None every default colour is searched, up to ``max_balls`` balls in all
    (default 4) and up to ``max_balls`` of any one colour; the best ``max_balls`` detections by
    quality are returned.
    """
    max_balls = 4 if max_balls is None else int(max_balls)
    names = colors if colors is not None else [c.name for c in color_classes(None, preset)]
    if colors is None:
        per_colour = [name for name in names for _ in range(max_balls)]
    else:
        per_colour = list(colors)
    tracker = BallTracker(per_colour, expected_radius, camera, profile, ball_radius, preset)
    detections = tracker.detect(image)
    detections.sort(key=lambda d: -d.quality)
    return detections[:max_balls] if colors is None else detections


@lru_cache(maxsize=64)
def _hue_luts(classes: tuple[ColorClass, ...]) -> NDArray[np.uint8]:
    """(C, 32, 32, 32) hue tables of ``classes``, stacked for :func:`refine_balls` (which picks one per ball)."""
    return np.stack([hue_lut(c) for c in classes])
