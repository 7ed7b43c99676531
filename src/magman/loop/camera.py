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

import math
from collections import deque

import numba
import numpy as np

from .blocks import Block, Measurement, exact_period, period_from_rate

#: Tolerance when comparing block times with event times computed from the same exact ticks.
TIME_EPS = 1e-9


_F8 = numba.float64
_HERMITE_SIGNATURE = _F8(_F8, _F8, _F8, _F8, _F8, _F8, _F8, _F8)


@numba.njit(cache=True)
def _hermite_integral_scalar(t0, p0, v0, t1, p1, v1, start, end):
    """One coordinate of :func:`hermite_integral` (the math is documented there)."""
    h = t1 - t0
    s0 = (start - t0) / h
    s1 = (end - t0) / h
    s02, s03, s04 = s0 * s0, s0 * s0 * s0, s0 * s0 * s0 * s0
    s12, s13, s14 = s1 * s1, s1 * s1 * s1, s1 * s1 * s1 * s1
    a0, b0, c0, d0 = s04 / 2 - s03 + s0, s04 / 4 - 2 * s03 / 3 + s02 / 2, -s04 / 2 + s03, s04 / 4 - s03 / 3
    a1, b1, c1, d1 = s14 / 2 - s13 + s1, s14 / 4 - 2 * s13 / 3 + s12 / 2, -s14 / 2 + s13, s14 / 4 - s13 / 3
    return h * ((a1 - a0) * p0 + (b1 - b0) * h * v0 + (c1 - c0) * p1 + (d1 - d0) * h * v1)


@numba.vectorize([_HERMITE_SIGNATURE], cache=True)
def hermite_integral(t0, p0, v0, t1, p1, v1, start, end):
    # Integral over [start, end] of the cubic Hermite interpolant through (t0, p0, v0), (t1, p1, v1)
    # (a ufunc: positions and velocities broadcast, e.g. (..., 2) arrays, times are scalars).
    # With h = t1 - t0, s = (tau - t0) / h and the basis H00 = 2s^3 - 3s^2 + 1, H10 = s^3 - 2s^2 + s,
    # H01 = -2s^3 + 3s^2, H11 = s^3 - s^2, p(tau) = H00 p0 + H10 h v0 + H01 p1 + H11 h v1, whose
    # antiderivatives in s are s^4/2 - s^3 + s, s^4/4 - 2s^3/3 + s^2/2, -s^4/2 + s^3, s^4/4 - s^3/3.
    # Returns the integral of position over time (m s); sub-interval [start, end] of [t0, t1], t1 > t0.
    return _hermite_integral_scalar(t0, p0, v0, t1, p1, v1, start, end)


@numba.njit(cache=True)
def _sample_exposure(t0, previous, t1, state, start, end, integral):
    """One camera sample: add the exposure integral over [start, end] (if non-empty), then keep the sample.

    ``previous`` (B, 4) holds (x, y, vx, vy) sampled at ``t0``; ``state`` (B, >= 4) is the plant state at
    ``t1``. The integral of the Hermite interpolant over [start, end] is added to ``integral`` (B, 2) when
    end > start; then ``previous`` is overwritten with the new sample (the block keeps no reference to the
    producer's array, which may be reused).
    """
    balls = state.shape[0]
    if end > start:
        for b in range(balls):
            for axis in range(2):
                integral[b, axis] += _hermite_integral_scalar(
                    t0, previous[b, axis], previous[b, 2 + axis], t1, state[b, axis], state[b, 2 + axis], start, end
                )
    for b in range(balls):
        for column in range(4):
            previous[b, column] = state[b, column]


@numba.njit(cache=True)
def _finish_mean(mean, divisor, noise, escaped):
    """A frame's measured centres in place: mean / divisor + noise, NaN rows for escaped balls.

    ``mean`` (B, 2) holds the exposure integral (``divisor`` = the exposure time) or the positions
    themselves (``divisor`` = 1); ``noise`` (B, 2); ``escaped`` (B,) bool. Returns True when some ball
    has a finite centre (else the frame is lost).
    """
    found = False
    for b in range(mean.shape[0]):
        for axis in range(2):
            value = mean[b, axis] / divisor + noise[b, axis]
            if escaped[b]:
                value = math.nan
            mean[b, axis] = value
            found = found or math.isfinite(value)
    return found


#: Offset of the seed of the detection order (``unordered``) from the noise seed: its own stream, so
#: the noise of a frame does not depend on whether the rows are shuffled.
DETECTION_ORDER_SEED = 7919

#: Frames of measurement noise drawn at once (when frames are never dropped; a drop draw between two
#: frames' noise keeps one frame per draw so that the random sequence is the same either way).
NOISE_BLOCK = 512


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
    ball_count : int, optional
        Balls in the frame (default: the platform's).
    unordered : bool
        Deliver what a blob detector gives: the found centres only (N <= B rows) in a random
        order (seeded apart from the noise), so that the estimator side has to associate them with
        the balls. Default False: rows in ball order, NaN rows for balls not found.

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
        unordered: bool = False,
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
            raise ValueError(
                f"exposure = {self.exposure}: must be in [0, frame period {float(self.frame_period):.6g} s)")
        if self.latency < self.exposure:
            raise ValueError(
                f"latency = {self.latency}: must be >= exposure = {self.exposure} (the frame must end first)")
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
        self.unordered = bool(unordered)
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._order_rng = np.random.default_rng(self.seed + DETECTION_ORDER_SEED)
        self._noise_bank = np.empty((0, self.ball_count, 2))
        self._noise_index = 0
        self._steps = 0
        # The last sample (x, y, vx, vy) per ball and its time; NaN time = no sample yet.
        self._previous = np.zeros((self.ball_count, 4))
        self._previous_time = math.nan
        # The frame being exposed: start, end, sequence and the running integral of the position.
        self._exposing = False
        self._exposure_start = self._exposure_end = math.nan
        self._exposure_sequence = -1
        self._integral = np.zeros((self.ball_count, 2))
        self._no_noise = np.zeros((self.ball_count, 2))
        self._no_escape = np.zeros(self.ball_count, dtype=np.bool_)
        self._pending: deque[Measurement] = deque()
        self._sequence = -1
        self.frames_taken = 0
        self.frames_dropped = 0
        self.frames_delivered = 0

    def initial_outputs(self):
        return {"measurement": self.no_measurement(self.ball_count)}

    def summary(self) -> dict[str, int]:
        """Frame counters of the run so far."""
        return {"frames_taken": self.frames_taken, "frames_dropped": self.frames_dropped,
                "frames_delivered": self.frames_delivered}

    @staticmethod
    def no_measurement(ball_count: int = 1) -> Measurement:
        """The placeholder held before the first frame arrives (sequence -1, NaN positions)."""
        return Measurement(sequence=-1, time=float("nan"), arrival=float("nan"),
                           positions=np.full((ball_count, 2), np.nan))

    # --- the frame pipeline -------------------------------------------------------------------------
    def _start_frame(self, t: float) -> None:
        self._sequence += 1
        self.frames_taken += 1
        self._exposing = True
        self._exposure_start = t
        self._exposure_end = t + self.exposure
        self._exposure_sequence = self._sequence
        self._integral[:] = 0.0

    def _noise(self) -> np.ndarray:
        """The next frame's noise (B, 2), drawn in blocks of frames from the seeded generator."""
        if self._noise_index == len(self._noise_bank):
            frames = 1 if self.drop_probability > 0 else NOISE_BLOCK
            self._noise_bank = self._rng.normal(0.0, self.noise, (frames, self.ball_count, 2))
            self._noise_index = 0
        noise = self._noise_bank[self._noise_index]
        self._noise_index += 1
        return noise

    def _finish_frame(self, escaped) -> None:
        self._exposing = False
        start = self._exposure_start
        if self.exposure > 0:
            mean, divisor = self._integral.copy(), self.exposure
        else:
            mean, divisor = self._previous[:, 0:2].copy(), 1.0
        if self.vision is not None:
            mean = self.vision.measure(mean / divisor, self._previous[:, 2:4].copy(), start + self.exposure / 2)
            divisor = 1.0
        noise = self._noise() if self.noise > 0 else self._no_noise
        dropped = self.drop_probability > 0 and self._rng.random() < self.drop_probability
        found = _finish_mean(mean, divisor, noise, self._no_escape if escaped is None else escaped)
        if dropped or not found:
            self.frames_dropped += 1
            return
        arrival = start + self.latency
        if self.timestamped:
            stamp = start + self.exposure / 2
        else:
            stamp = arrival - self.assumed_latency + self.exposure / 2
        self._pending.append(Measurement(sequence=self._exposure_sequence, time=stamp, arrival=arrival, positions=mean))

    def step(self, t, inputs):
        state = inputs["plant_state"]
        if self._exposing:
            # Integrate the exposure over [previous sample, t] (the part inside the window) and keep this
            # sample, in one compiled call (the frame's first sample was kept when the frame started).
            t0 = self._previous_time
            start = t0 if t0 > self._exposure_start else self._exposure_start
            end = t if t < self._exposure_end else self._exposure_end
            _sample_exposure(t0, self._previous, t, state, start, end, self._integral)
            self._previous_time = t
            if t >= self._exposure_end - TIME_EPS:
                self._finish_frame(inputs.get("escaped"))
        steps = self._steps
        self._steps = steps + 1
        if steps % self.steps_per_frame == 0:
            if self._previous_time != t:  # keep the frame's first sample (an empty interval: no integral)
                _sample_exposure(t, self._previous, t, state, 0.0, 0.0, self._integral)
                self._previous_time = t
            self._start_frame(t)
            if self.exposure == 0:
                self._finish_frame(inputs.get("escaped"))
        pending = self._pending
        if not pending or pending[0].arrival > t + TIME_EPS:
            return {}
        newest = None
        while pending and pending[0].arrival <= t + TIME_EPS:
            newest = pending.popleft()
            self.frames_delivered += 1
        if self.unordered:
            found = newest.positions[np.all(np.isfinite(newest.positions), axis=1)]
            newest = Measurement(newest.sequence, newest.time, newest.arrival,
                                 found[self._order_rng.permutation(len(found))])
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
