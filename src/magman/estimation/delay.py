"""Camera-delay compensation (the thesis's future work, §5.4.3): fuse a late frame at its own time.

A frame describes the ball at t_m (middle of the exposure) but reaches the controller about
one frame period later (26.1 ms after the exposure starts on the thesis's platform). The
thesis compared that old position with the estimate *now*, so its estimates lag. Here the
estimator keeps a short history of its past estimates and of the forces it applied, and on a
measurement:

1. takes the stored estimate x_j at the last control step t_j <= t_m and propagates it over
   t_m - t_j with the force then applied (exact ZOH of the model, any fraction of a step);
2. fuses there, x(t_m)+ = x(t_m) + K (y - C x(t_m)) (a current-form update);
3. re-runs the model from t_m to now with the stored forces, overwriting the history so a later
   frame fuses with the corrected past.

For the linear model step 3 adds Phi(now - t_m) K (y - C x(t_m)) to the estimate; with the rim
model (gravity on the slope, evaluated along the re-run) it is the exact re-simulation.

The gain K is by default the steady-state Kalman gain of the per-axis model sampled at the
frame period (measurement noise ``measurement_noise``, an unknown force of std ``force_noise``
held over each frame, a random-walk bias); ``poles`` places the eigenvalues of the error
matrix Phi_f - K C Phi_f instead. With ``bias=True`` (default) a constant disturbance force per
axis (tilt, force-constant error, unmodelled drag) is estimated; :attr:`bias_force` reports it.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from magman.errors import MagmanError

from .base import Estimator, force_floats, measurement_floats
from .kernels import bank_correct, bank_predict, model_parameters, surface_parameters, update_scores
from .model import AxisModel
from .observer import observer_gain

Array = NDArray[np.float64]


def kalman_gain(
    model: AxisModel,
    frame_period: float,
    measurement_noise: float,
    force_noise: float,
    bias_drift: float = 0.0,
) -> Array:
    """Steady-state Kalman gain K (n,) of the current-form update at the frame period.

    Process noise: an acceleration of std force_noise / M held over each frame enters like the
    input (Q = sigma_a^2 Gamma Gamma^T), the bias (if any) is a random walk with
    std ``bias_drift`` (m/s^2) per sqrt(s). R = measurement_noise^2.

    Parameters
    ----------
    model : AxisModel
        Per-axis model (with or without the bias state).
    frame_period : float
        Camera period (s): the gain is for one fusion per frame.
    measurement_noise : float
        Std of a measured position (m).
    force_noise : float
        Std of the unmodelled force held over a frame (N).
    bias_drift : float
        Random-walk intensity of the bias acceleration (m/s^2/sqrt(s)).
    """
    if measurement_noise <= 0 or force_noise <= 0:
        raise MagmanError(
            f"measurement_noise = {measurement_noise}, force_noise = {force_noise}: both must be > 0"
        )
    phi, gamma = model.matrices(frame_period)
    c = model.output
    sigma_a = force_noise / model.inertance
    q = sigma_a**2 * np.outer(gamma, gamma)
    if model.bias:
        q[2, 2] += max(bias_drift, 1e-9) ** 2 * frame_period
    q += 1e-15 * np.eye(model.size)  # keeps the Riccati equation well posed
    r = np.array([[measurement_noise**2]])
    prior = scipy.linalg.solve_discrete_are(phi.T, c.T, q, r)
    return (prior @ c.T / (c @ prior @ c.T + r)).reshape(-1)


class DelayCompensatedEstimator(Estimator):
    """Kalman-type estimator that fuses each frame at the time it describes, then predicts to now.

    Parameters
    ----------
    platform : magman.config.Platform
        Masses, geometry and the camera (frame rate, latency, exposure).
    period : float, optional
        Control period T_s (s); default 1 / platform.rates.control.
    latency : float, optional
        Age of a measurement when it arrives (s), used when ``correct`` gets no measurement time;
        default camera.latency - camera.exposure / 2 (exposure middle to availability).
    frame_period : float, optional
        Camera period used to design the gain; default 1 / camera.rate.
    measurement_noise : float
        Std of the measured position (m) for the Kalman design (default 0.3 mm).
    force_noise : float
        Std of the unmodelled force (N) for the Kalman design (default 0.03 N: allocation error).
    bias : bool
        Estimate a constant disturbance force per axis.
    bias_drift : float
        Random-walk intensity of the bias acceleration (m/s^2/sqrt(s)) in the design.
    poles : sequence of complex, optional
        Place the eigenvalues of Phi_f - K C Phi_f (frame period) instead of the Kalman design.
    drag : float, optional
        Viscous drag b (kg/s) of the model; default the platform's nominal plant.viscous_drag.
    rim_model : bool
        Include the surface's pull on the rim (default True).
    compensate : bool
        Fuse at the measurement time (True) or, for comparison, at the arrival time (False).
    history : float
        Seconds of past estimates and forces kept (at least 3 latencies).
    ball_index : int
        Ball of the platform.
    """

    def __init__(
        self,
        platform,
        period: float | None = None,
        *,
        latency: float | None = None,
        frame_period: float | None = None,
        measurement_noise: float = 3e-4,
        force_noise: float = 0.03,
        bias: bool = True,
        bias_drift: float = 0.05,
        poles: Sequence[complex] | None = None,
        drag: float | None = None,
        rim_model: bool = True,
        compensate: bool = True,
        history: float = 0.25,
        ball_index: int = 0,
    ):
        drag = platform.plant.viscous_drag if drag is None else float(drag)
        super().__init__(platform, period, drag=drag, bias=bias, rim_model=rim_model, ball_index=ball_index)
        camera = platform.camera
        self.latency = camera.latency - camera.exposure / 2 if latency is None else float(latency)
        if not np.isfinite(self.latency) or self.latency < 0:
            raise MagmanError(f"latency = {latency}: must be a non-negative number of seconds")
        self.frame_period = camera.period if frame_period is None else float(frame_period)
        if poles is None:
            self.gain = kalman_gain(self.model, self.frame_period, measurement_noise, force_noise, bias_drift)
        else:
            self.gain = observer_gain(self.model, self.frame_period, poles, form="current")
        self.compensate = bool(compensate)
        span = max(float(history), 3 * self.latency + self.frame_period)
        self.history_length = int(np.ceil(span / self.period)) + 2
        """Control steps of past states and forces kept."""
        self._bank = DelayBank(self, (0.0,))
        self._state = self._bank.states[0]

    @property
    def error_matrix(self) -> Array:
        """(I - K C) Phi_f: estimation-error dynamics from one frame to the next (no delay)."""
        phi, _ = self.model.matrices(self.frame_period)
        return (np.eye(self.model.size) - np.outer(self.gain, self.model.output[0])) @ phi

    def reset(self, position=(0.0, 0.0), velocity=(0.0, 0.0), t: float = 0.0) -> None:
        super().reset(position, velocity, t)
        self._bank.reset(self._state)
        self._state = self._bank.states[0]  # the live state is the bank's only member (a view)

    def predict(self, force_applied: ArrayLike) -> None:
        fx, fy = force_floats(force_applied)
        self._bank.predict(self.t, fx, fy)
        self.t += self.period

    def correct(self, measured_position: ArrayLike, measurement_time: float | None = None) -> float:
        """Fuse the frame at ``measurement_time``; returns |innovation|^2 (m^2), NaN if ignored."""
        y = measurement_floats(measured_position)
        if y is None:
            return math.nan
        t_m = self.t - self.latency if measurement_time is None else float(measurement_time)
        direct = not self.compensate or t_m >= self.t
        self._bank.correct(self.t, y[0], y[1], t_m, direct)
        return float(self._bank.innovations[0])


class DelayBank:
    """States, history and compiled model of K delay-compensated members (:mod:`.kernels`).

    Member i fuses a frame stamped t_m at t_m - ``extra[i]``; every member has the model, gain and
    history length of ``estimator`` (a :class:`DelayCompensatedEstimator`). All arrays are made
    here once; :meth:`predict` and :meth:`correct` work on them in place (no allocation).
    """

    def __init__(self, estimator: DelayCompensatedEstimator, extra: Sequence[float]):
        n, count, length = estimator.model.size, len(extra), estimator.history_length
        self.extra = np.array(extra, dtype=float)
        self.states = np.zeros((count, n, 2))
        self.times = np.zeros(length)
        self.stored = np.zeros((length, count, n, 2))
        self.forces = np.zeros((length, 2))
        self.ring = np.zeros(2, dtype=np.int64)  # [start, count] of the ring buffer
        self.innovations = np.zeros(count)
        self.scratch = np.zeros((n, 2))
        self.model = model_parameters(estimator.model, estimator.period, estimator.gain)
        self.surface, self.table = surface_parameters(estimator.surface)

    def reset(self, state: Array) -> None:
        """Every member at ``state`` (n, 2), history empty."""
        self.states[:] = state
        self.ring[:] = 0

    def predict(self, t: float, fx: float, fy: float) -> None:
        """Store the step starting at ``t`` and advance every member with the force (fx, fy) held."""
        bank_predict(self.states, self.times, self.stored, self.forces, self.ring, t, fx, fy, self.model,
                     self.surface, self.table)

    def correct(self, t: float, yx: float, yy: float, t_m: float, direct: bool = False) -> None:
        """Fuse a measured (yx, yy) stamped ``t_m`` in every member; |nu_i|^2 into :attr:`innovations`."""
        bank_correct(self.states, self.times, self.stored, self.forces, self.ring, t, yx, yy, t_m, self.extra,
                     direct, self.innovations, self.scratch, self.model, self.surface, self.table)


class LatencyAdaptiveEstimator:
    """A bank of delay-compensated estimators over candidate camera latencies; the best one speaks.

    The camera latency is known only nominally (an extra frame of delay happens when a frame is
    processed late). Member i fuses every frame at t_m - delta_i, delta_i one of
    ``extra_latencies`` added to the stamped measurement time, exactly like
    :class:`DelayCompensatedEstimator` (same model, gain and history re-run). Their innovations
    nu_i = y - C x_i(t_m - delta_i) are scored by an exponentially weighted mean of |nu_i|^2
    (time constant ``memory``); the estimate is the member with the smallest score. A wrong
    latency shows as innovations whenever the applied force changes (the response comes earlier or
    later than the model says), so the right member wins within a few force changes.

    The members are stacked, (K, n, 2), and stepped together in one compiled call
    (:class:`DelayBank`): the exact model, rim included, is re-run for every member after each
    frame, with no allocation per control step.

    Parameters
    ----------
    platform : magman.config.Platform
        As for :class:`DelayCompensatedEstimator`.
    period : float, optional
        Control period (s).
    extra_latencies : sequence of float
        Candidate extra delays (s) on top of the measurement's stamped time; default 0 to 1.5
        frames in half frames.
    memory : float
        Time constant of the score (s).
    **options
        Passed to the member model (latency, noise levels, bias, drag, rim_model, ...).
    """

    def __init__(self, platform, period: float | None = None, *, extra_latencies: Sequence[float] | None = None,
                 memory: float = 4.0, **options):
        frame = platform.camera.period
        extra = (0.0, 0.5 * frame, frame, 1.5 * frame) if extra_latencies is None else tuple(map(float, extra_latencies))
        if not extra or min(extra) < 0:
            raise MagmanError(f"extra_latencies = {extra_latencies}: need one or more delays >= 0")
        self.extra_latencies = np.array(extra)
        self.template = DelayCompensatedEstimator(platform, period, **options)
        self.period = self.template.period
        self.memory = float(memory)
        self._bank = DelayBank(self.template, extra)
        self._states = self._bank.states  # (K, n, 2), updated in place
        self.scores = np.zeros(len(extra))
        self.reset()

    # -- state ---------------------------------------------------------------------------------------

    def reset(self, position=(0.0, 0.0), velocity=(0.0, 0.0), t: float = 0.0) -> None:
        self.template.reset(position, velocity, t)
        self._bank.reset(self.template._state)
        self.t = float(t)
        self.scores[:] = 0.0
        self.best = 0
        self._last_time: float | None = None

    @property
    def latency(self) -> float:
        """Total latency of the winning member (stamp offset included) (s)."""
        return self.template.latency + float(self.extra_latencies[self.best])

    @property
    def state(self) -> Array:
        return self._states[self.best].copy()

    @property
    def position(self) -> Array:
        return self._states[self.best, 0].copy()

    @property
    def velocity(self) -> Array:
        return self._states[self.best, 1].copy()

    def write_estimate(self, position: Array, velocity: Array) -> None:
        """Copy the estimate into ``position`` (2,) and ``velocity`` (2,) (no allocation)."""
        position[:] = self._states[self.best, 0]
        velocity[:] = self._states[self.best, 1]

    @property
    def bias_force(self) -> Array:
        if not self.template.model.bias:
            return np.zeros(2)
        return self._states[self.best, 2] * self.template.model.inertance

    # -- steps ---------------------------------------------------------------------------------------

    def predict(self, force_applied: ArrayLike) -> None:
        fx, fy = force_floats(force_applied)
        self._bank.predict(self.t, fx, fy)
        self.t += self.period

    def correct(self, measured_position: ArrayLike, measurement_time: float | None = None) -> float:
        """Fuse the frame in every member; returns the winner's |innovation|^2 (m^2), NaN if ignored."""
        y = measurement_floats(measured_position)
        if y is None:
            return math.nan
        template = self.template
        t_m = self.t - template.latency if measurement_time is None else float(measurement_time)
        dt = template.frame_period if self._last_time is None else max(t_m - self._last_time, 0.0)
        self._last_time = t_m
        bank = self._bank
        bank.correct(self.t, y[0], y[1], t_m)
        self.best = int(update_scores(self.scores, bank.innovations, math.exp(-dt / self.memory)))
        return float(bank.innovations[self.best])
