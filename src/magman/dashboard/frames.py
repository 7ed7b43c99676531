"""The camera image the page shows: rendered frames in simulation and replay, the real frames on hardware.

The image is made when a page asks for it (at most :data:`FRAME_RATE` new images per second for all
pages together; pages asking in between get the cached JPEG), never in the loop's process. A rendered
frame costs ~25 ms of numpy work, so rendered frames are made and served by a process of their own
(:class:`RenderWorker`, at lowered priority), which keeps the server's process free for the pages.
Real frames are copied by the loop's capture thread into shared memory (:class:`FrameKeeper`, at most
:data:`FRAME_RATE` per second) and annotated and encoded in the server's process.
On the image: each detection of the newest frame (circle) and each estimate (cross), projected with
the camera model onto the ball-centre surface's height.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

#: New camera images per second at most (rendering a 640 x 480 frame takes ~25 ms of CPU).
FRAME_RATE = 4.0
DETECTION_COLOUR = (40, 200, 40)  # BGR
ESTIMATE_COLOUR = (30, 120, 255)


class FrameKeeper:
    """Wraps a frame locator (``locate(image) -> centres``, in the capture thread of the loop's process) and
    copies the real images it sees into ``slot`` (a :class:`~magman.dashboard.shared.FrameSlot`, at most
    :data:`FRAME_RATE` per second) for the server's process."""

    def __init__(self, locate: Any, slot: Any):
        self.locate = locate
        self.slot = slot

    def __call__(self, image: np.ndarray) -> np.ndarray:
        self.slot.put(image)
        return self.locate(image)


class CameraView:
    """Images for the page from a state snapshot (``plant`` rows rendered) or from ``keeper`` (anything with
    an ``image`` attribute: the real camera's :class:`~magman.dashboard.shared.FrameSlot`)."""

    def __init__(self, platform: Any, camera: Any = None, keeper: Any = None):
        from magman.geometry import centre_profile
        from magman.vision import CameraModel

        self.platform = platform
        self.camera = camera if camera is not None else CameraModel.from_config(platform.camera)
        self.keeper = keeper
        self.profile = centre_profile(platform.surface, platform.ball.radius)
        self._lock = threading.Lock()
        self._made = -1.0
        self._jpeg: bytes | None = None

    def _centres(self, xy: Any) -> np.ndarray:
        xy = np.asarray([row[:2] for row in xy if row[0] is not None and np.isfinite(row[0]) and
                         np.isfinite(row[1])], dtype=float).reshape(-1, 2)
        z = self.profile.height_xy(xy) if len(xy) else np.zeros(0)
        return np.column_stack([xy, z])

    def raw(self, state: dict | None) -> np.ndarray:
        """The bare image (BGR) for ``state``: the real camera's newest frame, else a rendered one."""
        image = None if self.keeper is None else self.keeper.image
        if image is not None:
            return image if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        from magman.vision import render_frame

        rows = (state or {}).get("plant") or []
        centres = self._centres(rows) if rows else np.zeros((0, 3))
        colours = [ball.color for ball in self.platform.balls][:len(centres)] or None
        if len(centres) == 0:
            centres = np.zeros((0, 3))
        return render_frame(self.camera, self.platform.surface, centres, colours,
                            ball_radius=self.platform.ball.radius, noise=1.0).image

    def annotated(self, state: dict | None) -> np.ndarray:
        image = self.raw(state).copy()
        if not state:
            return image
        scale = max(1, image.shape[1] // 320)
        for row in self._centres(state.get("meas") or []):
            u, v = self.camera.project(row[None])[0]
            radius = float(self.camera.sphere_pixel_radius(row[None], self.platform.ball.radius)[0])
            cv2.circle(image, (int(round(u)), int(round(v))), int(round(radius)) + 3, DETECTION_COLOUR, scale,
                       cv2.LINE_AA)
        for row in self._centres([e[:2] for e in state.get("est") or []]):
            u, v = self.camera.project(row[None])[0]
            p, s = (int(round(u)), int(round(v))), 6 * scale
            cv2.line(image, (p[0] - s, p[1]), (p[0] + s, p[1]), ESTIMATE_COLOUR, scale, cv2.LINE_AA)
            cv2.line(image, (p[0], p[1] - s), (p[0], p[1] + s), ESTIMATE_COLOUR, scale, cv2.LINE_AA)
        return image

    def encoded(self, state: dict | None) -> bytes:
        ok, encoded = cv2.imencode(".jpg", self.annotated(state), [cv2.IMWRITE_JPEG_QUALITY, 80])
        return encoded.tobytes()

    def jpeg(self, state: dict | None) -> bytes:
        """The page's JPEG (annotated), remade at most :data:`FRAME_RATE` times per second."""
        with self._lock:
            now = time.monotonic()
            if self._jpeg is not None and now - self._made < 1.0 / FRAME_RATE:
                return self._jpeg
            self._jpeg, self._made = self.encoded(state), now
            return self._jpeg



class RenderWorker:
    """The process that renders the page's simulated camera frames and serves them itself.

    ``python -m magman.dashboard.frame_process`` (at lowered priority): it watches the dashboard's
    WebSocket like a page (``?role=frames``: no control, not counted as a page), renders the newest
    snapshot at most :data:`FRAME_RATE` times per second and answers ``GET /frame.jpg`` on its own port,
    so neither the rendering nor the image requests touch the loop's process.
    """

    def __init__(self, platform: Any, socket_url: str, host: str = "127.0.0.1"):
        import subprocess
        import sys
        import tempfile

        from magman import config

        self.platform = platform
        self._folder = tempfile.TemporaryDirectory(prefix="magman-frames-")
        description = Path(self._folder.name) / "platform.toml"
        description.write_text(config.to_toml(platform))
        self.process = subprocess.Popen([sys.executable, "-m", "magman.dashboard.frame_process", "--platform",
                                         str(description), "--socket", socket_url, "--host", host],
                                        stdout=subprocess.PIPE, text=True)
        line = self.process.stdout.readline().strip()
        if not line.startswith("port "):
            self.process.kill()
            raise RuntimeError(f"frame process did not start: {line!r}")
        self.port = int(line.split()[1])

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(5)
            except Exception:
                self.process.kill()
        self._folder.cleanup()
