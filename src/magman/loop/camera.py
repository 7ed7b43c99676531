"""The camera in the loop: exposure window, latency, frame-rate hold, noise and dropped frames.

The block samples the plant's true state at its own period (the control period by default) and
turns it into what the overhead camera delivers (thesis §4.4, physics.md §2):

* a frame starts every ``1 / frame_rate`` (45 Hz) at the exposure start ``a``;
* the measured position is the *average* centre over the exposure window [a, a + exposure]
  (7.5 ms): the blob of a moving ball is smeared over its path, and its centroid is the mean.
  Between samples the trajectory is the cubic Hermite interpolant of the sampled positions and
  velocities, integrated exactly, so the average is right even though the samples are 3.7 ms
  apart (error O(h^4) per interval);
* Gaussian noise of standard deviation ``noise`` per axis is added, a frame is dropped with
  probability ``drop_probability`` (seeded);
* the measurement becomes available ``latency`` after the exposure start (26.1 ms), i.e. at the
  first block step at or after ``a + latency``, and is held until the next one (zero-order hold
  at the frame rate).

The measurement's ``time`` is what the controller side believes: arrival time minus the
*assumed* latency plus half the exposure. With ``latency != assumed_latency`` the plant's camera
is later (or earlier) than the controller thinks, which is how latency mismatch is studied. A
camera that stamps its frames (``timestamped=True``) reports the true exposure middle instead.

Optionally, ``vision=`` runs the real image pipeline (render a frame, detect the ball, cast the
ray to the centre surface) instead of the Hermite average: see :class:`VisionPipeline`.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from .blocks import Block, Measurement, exact_period, period_from_rate

#: Tolerance when comparing block times with event times computed from the same exact ticks.
TIME_EPS = 1e-9


def hermite_integral(t0, p0, v0, t1, p1, v1, start, end):
    """Integral over [start, end] of the cubic Hermite interpolant through (t0, p0, v0), (t1, p1, v1).

    With h = t1 - t0, s = (tau - t0) / h and the basis H00 = 2s^3 - 3s^2 + 1, H10 = s^3 - 2s^2 + s,
    H01 = -2s^3 + 3s^2, H11 = s^3 - s^2, p(tau) = H00 p0 + H10 h v0 + H01 p1 + H11 h v1, whose
    antiderivatives in s are s^4/2 - s^3 + s, s^4/4 - 2s^3/3 + s^2/2, -s^4/2 + s^3, s^4/4 - s^3/3.

    Parameters
    ----------
    t0, t1 : float
        Sample times, t1 > t0.
    p0, v0, p1, v1 : ndarray (..., 2)
        Positions and velocities at the samples.
    start, end : float
        Sub-interval of [t0, t1] to integrate over.

    Returns
    -------
    ndarray (..., 2)
        The integral of position over time (m s).
    """
    h = t1 - t0
    s0 = (start - t0) / h
    s1 = (end - t0) / h

    def antiderivatives(s):
        s2, s3, s4 = s * s, s * s * s, s * s * s * s
        return (s4 / 2 - s3 + s, s4 / 4 - 2 * s3 / 3 + s2 / 2, -s4 / 2 + s3, s4 / 4 - s3 / 3)

    a0, b0, c0, d0 = antiderivatives(s0)
    a1, b1, c1, d1 = antiderivatives(s1)
    return h * ((a1 - a0) * p0 + (b1 - b0) * h * v0 + (c1 - c0) * p1 + (d1 - d0) * h * v1)


class CameraBlock(Block):
    """Camera-in-the-loop block (see the module docstring).

    Parameters
    ----------
    platform : Platform
        Source of the defaults (camera rate, exposure, latency, control rate).
    period : float or Fraction, optional
        How often the block samples the plant; default the control period. The frame period
        must be an integer multiple of it.
    frame_rate, exposure, latency : float, optional
        Camera timing; defaults from ``platform.camera``.
    assumed_latency : float, optional
        The latency the controller side assumes (used to stamp measurements); default ``latency``
        of ``platform.camera`` (the nominal one, whatever the true ``latency``).
    timestamped : bool
        The camera reports its exposure time (a driver that stamps frames): measurements carry
        the true exposure middle and ``assumed_latency`` plays no role. Default False: the
        stamp is arrival - assumed_latency + exposure / 2.
    noise : float
        Standard deviation of the position noise per axis (m).
    drop_probability : float
        Probability that a frame is lost.
    seed : int
        Seed of the noise and drop generator (reset() restarts the same sequence).
    vision : VisionPipeline, optional
        Render + detect + ray cast instead of the analytic exposure average.

    Inputs ``plant_state`` (B, 5) and optionally ``escaped`` (B,); output ``measurement``.
    """

    name = "camera"
    inputs = ("plant_state",)
    outputs = ("measurement",)

    def __init__(
        self,
        platform,
        period=None,
        *,
        frame_rate: float | None = None,
        exposure: float | None = None,
        latency: float | None = None,
        assumed_latency: float | None = None,
        noise: float = 0.0,
        drop_probability: float = 0.0,
        seed: int = 0,
        vision=None,
        ball_count: int | None = None,
        timestamped: bool = False,
    ):
        cam = platform.camera
        self.period = exact_period(period) if period is not None else period_from_rate(platform.rates.control)
        self.frame_period = period_from_rate(frame_rate if frame_rate is not None else cam.rate)
        ratio = self.frame_period / self.period
        if ratio.denominator != 1:
            raise ValueError(
                f"frame period {float(self.frame_period):.6g} s: must be an integer multiple of the block period "
                f"{float(self.period):.6g} s"
            )
        self.steps_per_frame = int(ratio)
        self.exposure = float(cam.exposure if exposure is None else exposure)
        self.latency = float(cam.latency if latency is None else latency)
        self.assumed_latency = float(cam.latency if assumed_latency is None else assumed_latency)
        if not 0 <= self.exposure < float(self.frame_period):
            raise ValueError(f"exposure = {self.exposure}: must be in [0, frame period {float(self.frame_period):.6g} s)")
        if self.latency < self.exposure:
            raise ValueError(f"latency = {self.latency}: must be >= exposure = {self.exposure} (the frame must end first)")
        if noise < 0 or not np.isfinite(noise):
            raise ValueError(f"noise = {noise}: must be finite and >= 0")
        if not 0 <= drop_probability < 1:
            raise ValueError(f"drop_probability = {drop_probability}: must be in [0, 1)")
        self.noise = float(noise)
        self.drop_probability = float(drop_probability)
        self.seed = int(seed)
        self.vision = vision
        self.timestamped = bool(timestamped)
        self.ball_count = ball_count if ball_count is not None else len(platform.balls)
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._steps = 0
        self._previous: tuple[float, np.ndarray, np.ndarray] | None = None
        self._exposure: dict | None = None
        self._pending: deque[Measurement] = deque()
        self._sequence = -1
        self.frames_taken = 0
        self.frames_dropped = 0
        self.frames_delivered = 0

    def initial_outputs(self):
        return {"measurement": self.no_measurement(self.ball_count)}

    @staticmethod
    def no_measurement(ball_count: int = 1) -> Measurement:
        """The placeholder held before the first frame arrives (sequence -1, NaN positions)."""
        return Measurement(sequence=-1, time=float("nan"), arrival=float("nan"), positions=np.full((ball_count, 2), np.nan))

    # --- the frame pipeline -------------------------------------------------------------------------
    def _start_frame(self, t: float, position: np.ndarray) -> None:
        self._sequence += 1
        self.frames_taken += 1
        self._exposure = {"start": t, "end": t + self.exposure, "integral": np.zeros_like(position), "sequence": self._sequence}

    def _finish_frame(self, position_now: np.ndarray, velocity_now: np.ndarray, escaped) -> None:
        exposure = self._exposure
        self._exposure = None
        if self.exposure > 0:
            mean = exposure["integral"] / self.exposure
        else:
            mean = position_now.copy()
        if self.vision is not None:
            mean = self.vision.measure(mean, velocity_now, exposure["start"] + self.exposure / 2)
        if self.noise > 0:
            mean = mean + self._rng.normal(0.0, self.noise, mean.shape)
        dropped = self.drop_probability > 0 and self._rng.random() < self.drop_probability
        if escaped is not None:
            mean = np.where(np.asarray(escaped)[:, None], np.nan, mean)
        if dropped or not np.isfinite(mean).any():
            self.frames_dropped += 1
            return
        arrival = exposure["start"] + self.latency
        if self.timestamped:
            stamp = exposure["start"] + self.exposure / 2
        else:
            stamp = arrival - self.assumed_latency + self.exposure / 2
        self._pending.append(Measurement(sequence=exposure["sequence"], time=stamp, arrival=arrival, positions=mean))

    def step(self, t, inputs):
        # One copy: the producer may reuse its array; the slices below are views of the copy.
        state = inputs["plant_state"][:, 0:4].copy()
        position = state[:, 0:2]
        velocity = state[:, 2:4]
        escaped = inputs.get("escaped")
        exposure = self._exposure
        previous = self._previous
        if exposure is not None and previous is not None:
            t0, p0, v0 = previous
            start = max(t0, exposure["start"])
            end = min(t, exposure["end"])
            if end > start:
                exposure["integral"] += hermite_integral(t0, p0, v0, t, position, velocity, start, end)
        if exposure is not None and t >= exposure["end"] - TIME_EPS:
            self._finish_frame(position, velocity, escaped)
        if self._steps % self.steps_per_frame == 0:
            self._start_frame(t, position)
            if self.exposure == 0:
                self._finish_frame(position, velocity, escaped)
        self._steps += 1
        self._previous = (t, position, velocity)
        newest = None
        pending = self._pending
        while pending and pending[0].arrival <= t + TIME_EPS:
            newest = pending.popleft()
            self.frames_delivered += 1
        if newest is None:
            return {}
        return {"measurement": newest}


class VisionPipeline:
    """The real image pipeline in the loop: render the frame, track the balls, cast to the surface.

    ``measure(positions, velocities, time)`` renders the balls (``magman.vision.Renderer``, with
    motion blur over the exposure, sensor noise and highlight) at the exposure-averaged centres
    lifted onto the centre surface, runs ``magman.vision.BallTracker`` with the camera model and
    the centre profile (exact ray cast) and returns the horizontal centres it finds, (B, 2), NaN
    rows for balls not found. Costs a few milliseconds per frame.
    """

    def __init__(self, platform, seed: int = 0):
        from magman import vision

        # The tracker and the world mapping are the vision layer's BallLocator (shared with the runtime).
        self.locator = vision.BallLocator(platform)
        self.camera = self.locator.camera
        self.profile = self.locator.profile
        self.colors = self.locator.colors
        self.tracker = self.locator.tracker
        self.renderer = vision.Renderer(self.camera, platform.surface, platform.ball.radius, seed=seed)

    def measure(self, positions: np.ndarray, velocities: np.ndarray, t: float) -> np.ndarray:
        rho = np.hypot(positions[:, 0], positions[:, 1])
        heights = self.profile.height(rho)
        # Vertical velocity from the slope along the radial direction (for the motion blur).
        radial = np.where(rho[:, None] > 0, positions / np.maximum(rho, 1e-12)[:, None], 0.0)
        vz = self.profile.slope(rho) * np.einsum("bi,bi->b", radial, velocities)
        frame = self.renderer.render(np.column_stack([positions, heights]), self.colors,
                                     velocities=np.column_stack([velocities, vz]), t=t)
        found = np.full((len(positions), 2), np.nan)
        located = self.locator.horizontal(frame.image, t)
        rows = min(len(found), len(located))
        found[:rows] = located[:rows]
        return found


__all__ = ["CameraBlock", "VisionPipeline", "hermite_integral"]
