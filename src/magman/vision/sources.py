"""Frame sources: a camera device, a video file, a folder of images, the simulator. Every frame is timestamped.

All sources yield :class:`Frame` objects (BGR uint8 image, time stamp ``t`` in seconds, running
index) through ``read()`` (None when exhausted) or iteration, and close with ``close()`` or a
``with`` block.

``DeviceSource`` runs ``cv2.VideoCapture`` in a thread that grabs continuously and keeps only
the newest frame (driver buffer size 1, manual exposure): a control loop that is momentarily
slower than the camera then reads a fresh frame instead of a queue of stale ones. Its time stamp
is ``time.monotonic()`` when the grab returned, minus the configured latency from exposure start
(``CameraModel.latency``), i.e. an estimate of when the exposure began.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

import cv2
import numpy as np
from numpy.typing import NDArray

from magman.errors import MagmanError

from .camera import CameraModel
from .image_files import read_image
from .render import RenderedFrame, Renderer

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


@dataclass
class Frame:
    """One frame: BGR image, time stamp (s), index, where it came from, optional ground truth."""

    image: NDArray[np.uint8]
    t: float
    index: int
    source: str = ""
    truth: RenderedFrame | None = None
    meta: dict = field(default_factory=dict)


class FrameSource:
    """Base class: ``read()`` returns the next Frame or None; iterable; a context manager."""

    name = "source"

    def read(self) -> Frame | None:  # pragma: no cover - overridden
        raise MagmanError(f"{type(self).__name__}: cannot read")

    def close(self) -> None:
        """Release the source (files, devices, threads)."""

    def __iter__(self) -> Iterator[Frame]:
        while (frame := self.read()) is not None:
            yield frame

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class ImageFolderSource(FrameSource):
    """Images of a folder in name order; t = index / rate (or the given times)."""

    def __init__(self, folder: str | Path, rate: float = 45.0, times: list[float] | None = None):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise MagmanError(f"{self.folder}: not a folder")
        self.paths = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
        if not self.paths:
            raise MagmanError(f"{self.folder}: no image files ({', '.join(IMAGE_SUFFIXES)}) in the folder, "
                              "so no frames")
        self.rate = float(rate)
        self.times = times
        self.index = 0
        self.name = str(self.folder)

    def read(self) -> Frame | None:
        if self.index >= len(self.paths):
            return None
        path = self.paths[self.index]
        image = read_image(path)  # a truncated or corrupt file is refused, not analysed
        t = self.times[self.index] if self.times is not None else self.index / self.rate
        frame = Frame(image, t, self.index, str(path))
        self.index += 1
        return frame


class VideoFileSource(FrameSource):
    """A video file; t from the container's position (falls back to index / fps)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise MagmanError(f"{self.path}: no such video file")
        self.capture = cv2.VideoCapture(str(self.path))
        if not self.capture.isOpened():
            raise MagmanError(f"{self.path}: cannot be opened as a video")
        self.fps = self.capture.get(cv2.CAP_PROP_FPS) or 0.0
        self.index = 0
        self.name = str(self.path)
        ok, image = self.capture.read()  # a video without a single frame is refused here, not in a loop
        if not ok or image is None or image.size == 0:
            self.capture.release()
            raise MagmanError(f"{self.path}: the video has no frames that can be decoded")
        self._first: NDArray[np.uint8] | None = image

    def read(self) -> Frame | None:
        if self._first is not None:
            ok, image, self._first = True, self._first, None
        else:
            ok, image = self.capture.read()
        if not ok:
            return None
        position = self.capture.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
        t = position if position > 0 or self.index == 0 else (self.index / self.fps if self.fps else float(self.index))
        frame = Frame(image, t, self.index, self.name)
        self.index += 1
        return frame

    def close(self) -> None:
        self.capture.release()


class DeviceSource(FrameSource):
    """A live camera via ``cv2.VideoCapture``, newest frame only (see the module docstring).

    Parameters
    ----------
    device : int or str
        Device index or URL/pipeline.
    camera : CameraModel, optional
        Resolution, rate, exposure and latency to request (exposure in seconds; drivers differ
        in units, V4L2 takes 100 us steps).
    exposure : float, optional
        Manual exposure value passed to the driver as is (overrides ``camera``).
    timeout : float
        Seconds ``read()`` waits for a new frame before giving up (returns None).
    """

    def __init__(
        self, device: int | str = 0, camera: CameraModel | None = None, *, exposure: float | None = None,
        timeout: float = 1.0,
    ):
        self.capture = cv2.VideoCapture(device)
        if not self.capture.isOpened():
            raise MagmanError(f"camera device {device!r}: cannot be opened")
        self.capture.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        self.latency = 0.0
        if camera is not None:
            width, height = camera.resolution
            self.capture.set(cv2.CAP_PROP_FRAME_WIDTH, width)
            self.capture.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
            self.capture.set(cv2.CAP_PROP_FPS, camera.rate)
            self.latency = camera.latency
            if exposure is None:
                exposure = camera.exposure / 100e-6  # V4L2 units of 100 us
        if exposure is not None:
            self.capture.set(cv2.CAP_PROP_AUTO_EXPOSURE, 0.25)  # V4L2 "manual" in OpenCV's mapping
            self.capture.set(cv2.CAP_PROP_EXPOSURE, float(exposure))
        self.timeout = float(timeout)
        self.name = f"device:{device}"
        self._lock = threading.Condition()
        self._latest: tuple[NDArray[np.uint8], float] | None = None
        self._grabbed = 0
        self._returned = 0
        self._running = True
        self._thread = threading.Thread(target=self._grab_loop, name="magman-camera", daemon=True)
        self._thread.start()

    def _grab_loop(self) -> None:
        while self._running:
            ok, image = self.capture.read()
            stamp = time.monotonic() - self.latency
            if not ok:
                time.sleep(0.005)
                continue
            with self._lock:
                self._latest = (image, stamp)
                self._grabbed += 1
                self._lock.notify_all()

    def read(self) -> Frame | None:
        with self._lock:
            if not self._lock.wait_for(lambda: self._grabbed > self._returned or not self._running, self.timeout):
                return None
            if self._latest is None:
                return None
            image, stamp = self._latest
            dropped = self._grabbed - self._returned - 1
            self._returned = self._grabbed
        return Frame(image, stamp, self._returned - 1, self.name, meta={"dropped": dropped})

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=2.0)
        self.capture.release()


class SimulatorSource(FrameSource):
    """Rendered frames of balls whose state comes from a callback (e.g. the plant simulator).

    ``state(t)`` returns the ball centres (B, 3) at time t, or a pair (centres, velocities) for
    motion blur; frames are stamped at t = index / camera.rate (the exposure start) and rendered
    at mid-exposure. ``count`` limits the number of frames (None = endless).
    """

    def __init__(
        self,
        renderer: Renderer,
        state: Callable[[float], NDArray | tuple[NDArray, NDArray]],
        colors: list[str] | None = None,
        count: int | None = None,
    ):
        self.renderer = renderer
        self.camera: CameraModel = renderer.camera
        self.state = state
        self.colors = colors
        self.count = count
        self.index = 0
        self.name = "simulator"

    def read(self) -> Frame | None:
        if self.count is not None and self.index >= self.count:
            return None
        t = self.index / self.camera.rate
        value = self.state(t + 0.5 * self.camera.exposure)
        centres, velocities = value if isinstance(value, tuple) else (value, None)
        rendered = self.renderer.render(centres, self.colors, velocities=velocities, t=t)
        frame = Frame(rendered.image, t, self.index, self.name, truth=rendered)
        self.index += 1
        return frame


def open_source(spec: str, camera: CameraModel | None = None, rate: float = 45.0) -> FrameSource:
    """A source from a string: ``device:N`` (or a bare integer), a folder of images, or a video file."""
    if spec.startswith("device:") or spec.isdigit():
        device = spec.removeprefix("device:")
        return DeviceSource(int(device) if device.isdigit() else device, camera)
    path = Path(spec)
    if path.is_dir():
        return ImageFolderSource(path, rate=camera.rate if camera else rate)
    if path.is_file():
        return VideoFileSource(path)
    raise MagmanError(f"source = {spec!r}: not a device, folder or video file")
