"""Camera capture on the wall clock: frames in, timestamped ball measurements out.

The loop needs, for every frame, *when the picture was taken* (the middle of the exposure) besides
when it arrived: the estimators' delay compensation propagates a measurement from that moment to now
with the inputs applied since (``magman.estimation``). A frame source gives the arrival time (the
grabber thread stamps it with ``time.monotonic()`` as soon as ``read`` returns) and, where the driver
knows it, the exposure start; otherwise the exposure start is arrival - latency (the camera's
measured pipeline latency, ``platform.camera.latency``), and the frame time is exposure start +
exposure / 2 -- the same stamp the simulated camera block gives (``magman.loop.camera``).

Frame grabbing and detection run in a thread (OpenCV releases the GIL in ``read`` and the tracker's
kernels are numba), so the control tick only picks up the newest finished measurement: ``poll()``
never blocks and never allocates more than the Measurement it returns.

Frame sources themselves (device with manual exposure and a one-frame buffer, video file, image
folder) belong to the vision layer (``magman.vision.sources``); :func:`open_frame_source` opens them
and :class:`FrameCapture` reads them (or anything cv2.VideoCapture-like).
"""

from __future__ import annotations

import math
import os
import threading
import time
from typing import Any, Callable

import numpy as np


def _measurement(sequence: int, frame_time: float, arrival: float, positions: np.ndarray) -> Any:
    from magman.loop.blocks import Measurement

    return Measurement(sequence=sequence, time=frame_time, arrival=arrival, positions=positions)


class VisionLocator:
    """Frame -> (B, 2) ball centres (m) with the vision layer's tracker and the exact ray cast.

    A thin adapter over :class:`magman.vision.BallLocator` (the same set-up the closed loop's
    ``VisionPipeline`` uses): ``locator(frame)`` returns the horizontal centres, NaN rows for balls
    not found.

    Parameters
    ----------
    platform : the platform (camera model, surface, balls and their colours).
    camera : a :class:`magman.vision.CameraModel` (default from ``platform.camera``).
    thresholds : the colour thresholds: a preset name or a ``colors.toml`` (``magman.vision.colors.color_table``).
    """

    def __init__(self, platform: Any, camera: Any = None, thresholds: str = "default"):
        from magman.vision import BallLocator

        self.locator = BallLocator(platform, camera, preset=thresholds)
        self.camera = self.locator.camera
        self.profile = self.locator.profile
        self.ball_count = self.locator.ball_count
        self.tracker = self.locator.tracker

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        return self.locator.horizontal(frame)


def open_frame_source(spec: str, platform: Any) -> Any:
    """A frame source of the vision layer (``magman.vision.sources``) from ``--camera``.

    ``0`` / ``device:N`` / ``/dev/videoN`` is a live camera (newest frame only, manual exposure, stamped
    on ``time.monotonic()``), a folder of images or a video file is replayed. Raises ``MagmanError``.
    """
    from magman.vision import CameraModel, sources

    if spec.startswith("/dev/"):
        spec = f"device:{spec}"
    return sources.open_source(spec, camera=CameraModel.from_config(platform.camera), rate=platform.camera.rate)


def stamps_on_the_wall_clock(source: Any) -> bool:
    """Whether a source's frame times are exposure starts on ``time.monotonic()`` (a live device)."""
    from magman.vision import sources

    return isinstance(source, sources.DeviceSource)


class FrameCapture:
    """Grabs frames in a thread, locates the balls, keeps the newest timestamped measurement.

    Parameters
    ----------
    source : a ``magman.vision.sources`` source (``read() -> Frame | None``), or a cv2.VideoCapture-like
        object (``read() -> (ok, image)``, where ``image`` may also be ``(image, exposure_start)``).
    locate : ``locate(image) -> (B, 2)`` centres in metres, NaN rows for balls not found.
    latency : seconds from exposure start to the frame being available (used when the source's stamps
        are not exposure starts on ``time.monotonic()``).
    exposure : exposure time (s).
    pace : deliver at most this many frames per second (a video file or image folder would otherwise
        be read as fast as it decodes).
    stamped : the source's ``Frame.t`` is the exposure start on ``time.monotonic()``; default: true for a
        live device (:func:`stamps_on_the_wall_clock`).

    ``start(epoch)`` starts the thread; measurement times are ``time.monotonic() - epoch`` (loop time).
    ``poll()`` returns the newest measurement not returned before, or None. When the source ends or
    fails the thread stops (``error`` holds a failure): the supervisor then sees the frames stop.
    """

    def __init__(self, source: Any, locate: Callable[[np.ndarray], np.ndarray], *, latency: float,
                 exposure: float, pace: float | None = None, stamped: bool | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.source = source
        self.locate = locate
        self.latency = float(latency)
        self.exposure = float(exposure)
        self.pace = pace
        self.stamped = stamps_on_the_wall_clock(source) if stamped is None else bool(stamped)
        self.realtime_priority = False
        """Run the grabber thread under SCHED_FIFO (below the loop's): it shares the GIL with the loop."""
        self.clock = clock
        self.epoch = 0.0
        self.frames = 0
        self.failures = 0
        self.ended = False
        self.error: BaseException | None = None
        self._newest: Any = None
        self._taken = -1
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def prime(self) -> bool:
        """Read and locate one frame now (then forget it): the tracker's first call compiles and
        allocates, which must not delay the first measurement of the run. False if no frame came."""
        frame = self._read()
        if frame is None:
            return False
        self.locate(frame[0])
        return True

    def start(self, epoch: float) -> FrameCapture:
        self.epoch = float(epoch)
        self._thread = threading.Thread(target=self._grab, name="frame-capture", daemon=True)
        self._thread.start()
        return self

    def _read(self) -> tuple[Any, float | None] | None:
        """(image, exposure start or None) of the next frame, or None when there is none."""
        result = self.source.read()
        if result is None:
            return None
        if isinstance(result, tuple):  # cv2 style
            ok, frame = result
            if not ok:
                return None
            return frame if isinstance(frame, tuple) else (frame, None)
        return result.image, (float(result.t) if self.stamped else None)

    def _grab(self) -> None:
        if self.realtime_priority:
            try:  # on Linux this applies to the calling thread only
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(5))
            except (AttributeError, OSError):
                pass
        next_due = self.clock()
        while not self._stop.is_set():
            try:
                frame = self._read()
            except Exception as error:  # a vanished device: the supervisor sees the frames stop
                self.error = error
                return
            arrival = self.clock()
            if frame is None:
                self.failures += 1
                if self.failures > 100 or not self.stamped:  # a file has ended; a device may hiccup
                    self.ended = True
                    return
                time.sleep(0.001)
                continue
            image, exposure_start = frame
            if exposure_start is None:
                exposure_start = arrival - self.latency
            try:
                positions = np.asarray(self.locate(image), dtype=float)
            except Exception as error:
                self.error = error
                return
            frame_time = exposure_start + self.exposure / 2 - self.epoch
            measurement = _measurement(self.frames, frame_time, arrival - self.epoch, positions)
            with self._lock:
                self._newest = measurement
            self.frames += 1
            if self.pace:
                next_due += 1.0 / self.pace
                pause = next_due - self.clock()
                if pause > 0:
                    time.sleep(pause)

    def poll(self) -> Any:
        with self._lock:
            newest = self._newest
        if newest is None or newest.sequence <= self._taken:
            return None
        self._taken = newest.sequence
        return newest

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        release = getattr(self.source, "close", None) or getattr(self.source, "release", None)
        if release is not None:
            release()


class CaptureBlock:
    """A :class:`FrameCapture` as a rate block of ``magman.loop`` (output ``measurement``, held).

    Publishes a new ``measurement`` only when a frame arrived since the previous step.
    """

    name = "camera"
    inputs: tuple[str, ...] = ()
    outputs = ("measurement",)

    def __init__(self, capture: FrameCapture, period: float, ball_count: int = 1):
        from magman.loop.blocks import exact_period

        self.capture = capture
        self.period = exact_period(period)
        self.ball_count = ball_count

    def reset(self) -> None:
        """Frames are real: nothing to rewind."""

    def initial_outputs(self) -> dict[str, Any]:
        return {"measurement": _measurement(-1, math.nan, math.nan, np.full((self.ball_count, 2), np.nan))}

    def step(self, t: float, inputs: Any) -> dict[str, Any]:
        if self.capture.error is not None:
            raise RuntimeError(f"camera: {self.capture.error}")
        newest = self.capture.poll()
        return {} if newest is None else {"measurement": newest}
