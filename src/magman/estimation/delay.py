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
from collections.abc import Sequence

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from magman.errors import MagmanError

from .base import Estimator, as_force, valid_measurement
from .kernels import BANK_SCALARS, bank_correct, bank_layout, bank_predict, model_parameters, surface_parameters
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

    def estimate_views(self) -> tuple[Array, Array]:
        """(position, velocity) (2,) views that every later predict/correct keeps current (read only)."""
        return self._bank.position, self._bank.velocity

    def predict(self, force_applied: ArrayLike) -> None:
        self._bank.predict(self.t, force_applied)
        self.t += self.period

    def correct(self, measured_position: ArrayLike, measurement_time: float | None = None) -> float:
        """Fuse the frame at ``measurement_time``; returns |innovation|^2 (m^2), NaN if ignored."""
        t_m = self.t - self.latency if measurement_time is None else float(measurement_time)
        return self._bank.correct(self.t, measured_position, t_m, not self.compensate or t_m >= self.t)


class DelayBank:
    """States, history and compiled model of K delay-compensated members (:mod:`.kernels`).

    Member i fuses a frame stamped t_m at t_m - ``extra[i]``; every member has the model, gain and
    history length of ``estimator`` (a :class:`DelayCompensatedEstimator`). All arrays are views of
    one arena made here once (``layout``, :func:`~magman.estimation.kernels.bank_layout`);
    :meth:`predict` and :meth:`correct` hand it and the layout's table to the kernels, which work on
    it in place (no allocation): ``states`` (K, n, 2), ``innovations`` and ``scores`` (K,), ``best``,
    and ``position`` / ``velocity`` (2,) of the winner. ``memory`` is the scores' time constant (s).
    """

    def __init__(self, estimator: DelayCompensatedEstimator, extra: Sequence[float], memory: float = math.inf):
        n, count, length = estimator.model.size, len(extra), estimator.history_length
        surface, slopes = surface_parameters(estimator.surface)
        self.layout = bank_layout(count, n, length, len(slopes))
        self.arena, views = self.layout.new()
        # The kernels get a writable copy of the layout's (read-only) table: numba's dispatcher
        # checks a read-only array argument more slowly, about 60 ns a call.
        self._kernel_table = np.array(self.layout.table)
        views.model[:] = model_parameters(estimator.model, estimator.period, estimator.gain)
        views.surface[:] = surface
        views.slopes[:] = slopes
        self.extra = views.extra
        self.extra[:] = extra
        self.states = views.states
        self.innovations = views.innovations
        self.scores = views.scores
        self.position, self.velocity = views.output[0], views.output[1]
        self._scalars = BANK_SCALARS.views(views.scalars)
        self._scalars.memory[()] = float(memory)
        self.default_frame = float(estimator.frame_period)

    @property
    def best(self) -> int:
        return int(self._scalars.best)

    def reset(self, state: Array) -> None:
        """Every member at ``state`` (n, 2), history empty, scores zero, no frame yet."""
        self.states[:] = state
        self.scores[:] = 0.0
        scalars = self._scalars
        scalars.start[()] = scalars.count[()] = scalars.best[()] = 0.0
        scalars.last_time[()] = math.nan
        self.position[:] = state[0]
        self.velocity[:] = state[1]

    def predict(self, t: float, force_applied: ArrayLike) -> None:
        """Store the step starting at ``t`` and advance every member with the force held (NaN: 0)."""
        if not (type(force_applied) is np.ndarray and force_applied.shape == (2,)
                and force_applied.dtype == np.float64):
            force_applied = as_force(force_applied)
        bank_predict(self.arena, self._kernel_table, t, force_applied)

    def correct(self, t: float, measured_position: ArrayLike, t_m: float, direct: bool = False) -> float:
        """Fuse a measured position (2,) stamped ``t_m`` in every member; the winner's |nu|^2 (NaN: ignored)."""
        if not (type(measured_position) is np.ndarray and measured_position.shape == (2,)
                and measured_position.dtype == np.float64):
            measured_position = valid_measurement(measured_position)  # checks the shape (raises)
            if measured_position is None:
                return math.nan
        return bank_correct(self.arena, self._kernel_table, t, measured_position, t_m, direct, self.default_frame)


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
        extra = ((0.0, 0.5 * frame, frame, 1.5 * frame) if extra_latencies is None
                 else tuple(map(float, extra_latencies)))
        if not extra or min(extra) < 0:
            raise MagmanError(f"extra_latencies = {extra_latencies}: need one or more delays >= 0")
        self.extra_latencies = np.array(extra)
        self.template = DelayCompensatedEstimator(platform, period, **options)
        self.period = self.template.period
        self.memory = float(memory)
        self._bank = DelayBank(self.template, extra, self.memory)
        self._states = self._bank.states  # (K, n, 2), updated in place
        self.scores = self._bank.scores
        self.reset()

    # -- state ---------------------------------------------------------------------------------------

    def reset(self, position=(0.0, 0.0), velocity=(0.0, 0.0), t: float = 0.0) -> None:
        self.template.reset(position, velocity, t)
        self._bank.reset(self.template._state)
        self.t = float(t)

    @property
    def best(self) -> int:
        """Index of the winning member."""
        return self._bank.best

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
        position[:] = self._bank.position
        velocity[:] = self._bank.velocity

    def estimate_views(self) -> tuple[Array, Array]:
        """(position, velocity) (2,) views of the winner that every later predict/correct keeps current."""
        return self._bank.position, self._bank.velocity

    @property
    def bias_force(self) -> Array:
        if not self.template.model.bias:
            return np.zeros(2)
        return self._states[self.best, 2] * self.template.model.inertance

    # -- steps ---------------------------------------------------------------------------------------

    def predict(self, force_applied: ArrayLike) -> None:
        self._bank.predict(self.t, force_applied)
        self.t += self.period

    def correct(self, measured_position: ArrayLike, measurement_time: float | None = None) -> float:
        """Fuse the frame in every member; returns the winner's |innovation|^2 (m^2), NaN if ignored."""
        t_m = self.t - self.template.latency if measurement_time is None else float(measurement_time)
        return self._bank.correct(self.t, measured_position, t_m)
