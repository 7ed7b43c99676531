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

from collections import deque
from typing import Sequence

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from magman.errors import MagmanError

from .base import Estimator, as_force, valid_measurement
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


def fusion_point(entries, t_m: float, period: float) -> tuple[int, float]:
    """(j, offset): the last stored step j with t_j <= t_m and t_m - t_j in [0, period].

    ``entries`` are (t_j, state_j, force_j) in time order; a time older than the history fuses at
    its first entry (offset 0).
    """
    j = len(entries) - 1
    while j > 0 and entries[j][0] > t_m:
        j -= 1
    return j, min(max(t_m - entries[j][0], 0.0), period)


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
        self._history: deque[tuple[float, Array, Array]] = deque(maxlen=int(np.ceil(span / self.period)) + 2)

    @property
    def error_matrix(self) -> Array:
        """(I - K C) Phi_f: estimation-error dynamics from one frame to the next (no delay)."""
        phi, _ = self.model.matrices(self.frame_period)
        return (np.eye(self.model.size) - np.outer(self.gain, self.model.output[0])) @ phi

    def reset(self, position=(0.0, 0.0), velocity=(0.0, 0.0), t: float = 0.0) -> None:
        super().reset(position, velocity, t)
        self._history.clear()

    def predict(self, force_applied: ArrayLike) -> None:
        force = as_force(force_applied)
        self._history.append((self.t, self._state.copy(), force))
        self._state = self._step(self._state, force)
        self.t += self.period

    def correct(self, measured_position: ArrayLike, measurement_time: float | None = None) -> float:
        """Fuse the frame at ``measurement_time``; returns |innovation|^2 (m^2), NaN if ignored."""
        y = valid_measurement(measured_position)
        if y is None:
            return float("nan")
        t_m = self.t - self.latency if measurement_time is None else float(measurement_time)
        if not self.compensate or t_m >= self.t or not self._history:
            innovation = y - self._state[0]
            self._state += self.gain[:, None] * innovation
            return float(innovation @ innovation)
        entries = self._history
        j, offset = fusion_point(entries, t_m, self.period)
        _, x_j, force_j = entries[j]
        phi, gamma = self.model.matrices(offset)
        x = self._step(x_j, force_j, phi, gamma)
        innovation = y - x[0]
        x += self.gain[:, None] * innovation
        phi, gamma = self.model.matrices(self.period - offset)
        x = self._step(x, force_j, phi, gamma)
        for i in range(j + 1, len(entries)):
            t_i, _, force_i = entries[i]
            entries[i] = (t_i, x, force_i)
            x = self._step(x, force_i)
        self._state = x
        return float(innovation @ innovation)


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

    The members are stacked, (K, n, 2), and stepped together, so a bank of four costs about one
    and a half single estimators per control step.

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
        template = self.template
        n, count = template.model.size, len(extra)
        # History as arrays (times, member states at the start of each step, forces held over it);
        # twice the span is allocated so appending only copies the buffer back every span steps.
        self._span = template._history.maxlen
        self._times = np.empty(2 * self._span)
        self._stored = np.empty((2 * self._span, count, n, 2))
        self._forces = np.empty((2 * self._span, 2))
        # Phi^k for the linear re-run on the flat (k = 0 .. span).
        powers = np.empty((self._span + 1, n, n))
        powers[0] = np.eye(n)
        for k in range(1, self._span + 1):
            powers[k] = template.phi @ powers[k - 1]
        self._phi_powers = powers
        self._gamma_column = template.gamma[:, None]
        self._inverse_inertance = 1.0 / template.model.inertance
        self._flat_radius = template.surface.flat_radius if template.surface is not None else np.inf
        self.reset()

    # -- state ---------------------------------------------------------------------------------------

    def reset(self, position=(0.0, 0.0), velocity=(0.0, 0.0), t: float = 0.0) -> None:
        self.template.reset(position, velocity, t)
        self._states = np.repeat(self.template.state[None], len(self.extra_latencies), axis=0)  # (K, n, 2)
        self._start = 0
        self._count = 0
        self.t = float(t)
        self.scores = np.zeros(len(self.extra_latencies))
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

    @property
    def bias_force(self) -> Array:
        if not self.template.model.bias:
            return np.zeros(2)
        return self._states[self.best, 2] * self.template.model.inertance

    # -- model ---------------------------------------------------------------------------------------

    def _step_all(self, states: Array, force: Array, phi: Array | None = None, gamma: Array | None = None) -> Array:
        """Every member over one period (or the given Phi, Gamma) with ``force`` held; (K, n, 2)."""
        template = self.template
        phi = template.phi if phi is None else phi
        gamma_column = self._gamma_column if gamma is None else gamma[:, None]
        u = force * self._inverse_inertance
        result = phi @ states + gamma_column * u
        surface = template.surface
        if surface is not None:
            positions = states[:, 0, :]
            off_flat = positions[:, 0] ** 2 + positions[:, 1] ** 2 > self._flat_radius**2
            if off_flat.any():
                for i in np.flatnonzero(off_flat):
                    result[i] += gamma_column * surface.rim_acceleration(states[i, 0], states[i, 1], force)
        return result

    def _step_members(self, states: Array, forces: Array, matrices) -> Array:
        """Member i over its own (Phi_i, Gamma_i) with forces[i] held; (K, n, 2)."""
        phis = np.stack([phi for phi, _ in matrices])
        gammas = np.stack([gamma for _, gamma in matrices])
        result = phis @ states + gammas[:, :, None] * (forces * self._inverse_inertance)[:, None, :]
        surface = self.template.surface
        if surface is not None:
            positions = states[:, 0, :]
            off_flat = positions[:, 0] ** 2 + positions[:, 1] ** 2 > self._flat_radius**2
            for i in np.flatnonzero(off_flat):
                result[i] += gammas[i][:, None] * surface.rim_acceleration(states[i, 0], states[i, 1], forces[i])
        return result

    def _window(self) -> tuple[Array, Array, Array]:
        """Views of the stored (times, states, forces), oldest first."""
        window = slice(self._start, self._start + self._count)
        return self._times[window], self._stored[window], self._forces[window]

    def predict(self, force_applied: ArrayLike) -> None:
        force = as_force(force_applied)
        if self._count == self._span:  # drop the oldest entry
            self._start += 1
            self._count -= 1
        end = self._start + self._count
        if end == len(self._times):  # move the window back to the front of the buffer
            window = slice(self._start, end)
            self._times[: self._count] = self._times[window]
            self._stored[: self._count] = self._stored[window]
            self._forces[: self._count] = self._forces[window]
            self._start, end = 0, self._count
        self._times[end] = self.t
        self._stored[end] = self._states
        self._forces[end] = force
        self._count += 1
        self._states = self._step_all(self._states, force)
        self.t += self.period

    def correct(self, measured_position: ArrayLike, measurement_time: float | None = None) -> float:
        """Fuse the frame in every member; returns the winner's |innovation|^2 (m^2), NaN if ignored."""
        y = valid_measurement(measured_position)
        if y is None:
            return float("nan")
        template = self.template
        t_m = self.t - template.latency if measurement_time is None else float(measurement_time)
        dt = template.frame_period if self._last_time is None else max(t_m - self._last_time, 0.0)
        self._last_time = t_m
        gain = template.gain[:, None]
        count = len(self.extra_latencies)
        innovations = np.empty(count)
        if self._count == 0:
            for i in range(count):
                nu = y - self._states[i, 0]
                self._states[i] += gain * nu
                innovations[i] = nu @ nu
        else:
            times, stored, forces = self._window()
            # Per member: the last step j with t_j <= its fusion time, and its corrected state at
            # the end of that step ("landed", the new state at step j + 1).
            fusion_times = np.minimum(t_m - self.extra_latencies, self.t)
            starts = np.maximum(np.searchsorted(times, fusion_times, side="right") - 1, 0)
            offsets = np.clip(fusion_times - times[starts], 0.0, self.period)
            before = [template.model.matrices(offset) for offset in offsets]
            after = [template.model.matrices(self.period - offset) for offset in offsets]
            members = np.arange(count)
            held = forces[starts]
            x = self._step_members(stored[starts, members], held, before)
            nu = y - x[:, 0, :]
            innovations = np.einsum("ki,ki->k", nu, nu)
            x += gain[None] * nu[:, None, :]
            landed = self._step_members(x, held, after)
            if not self._rerun_linear(stored, starts, landed):
                self._rerun_exact(stored, forces, starts, landed)
        forget = np.exp(-dt / self.memory)
        self.scores = forget * self.scores + (1.0 - forget) * innovations
        self.best = int(np.argmin(self.scores))
        return float(innovations[self.best])

    def _rerun_linear(self, stored: Array, starts, landed: Array) -> bool:
        """Re-run on the flat by superposition; False (nothing changed) if a state leaves the flat.

        On the flat the model is linear with the same stored forces, so the corrected trajectory
        of member i after its landing step is the stored one plus Phi^k (landed_i - stored_i).
        """
        length = len(stored)
        first = int(starts.min()) + 1
        if first < length and self.template.surface is not None:
            old = stored[first:, :, 0, :]
            if (np.einsum("kmi,kmi->km", old, old) > self._flat_radius**2).any():
                return False
        new_stored = stored[first:].copy()
        new_states = self._states.copy()
        for i in range(len(starts)):
            begin = int(starts[i]) + 1  # first step whose start state changes
            steps = length - begin
            previous = stored[begin, i] if steps > 0 else self._states[i]
            delta = landed[i] - previous
            if steps > 0:
                new_stored[begin - first :, i] += self._phi_powers[:steps] @ delta
            new_states[i] += self._phi_powers[steps] @ delta
        if new_stored.size and self.template.surface is not None:
            new = new_stored[:, :, 0, :]
            if (np.einsum("kmi,kmi->km", new, new) > self._flat_radius**2).any():
                return False
        stored[first:] = new_stored
        self._states = new_states
        return True

    def _rerun_exact(self, stored: Array, forces: Array, starts, landed: Array) -> None:
        """Re-run all members together from the earliest start with the model (rim included).

        Each member takes over its corrected state after its own start step and keeps its stored
        past before it.
        """
        states = None
        for e in range(int(starts.min()), len(stored)):
            current = stored[e] if states is None else np.where((starts < e)[:, None, None], states, stored[e])
            if states is not None:
                stored[e] = current
            states = self._step_all(current, forces[e])
            states[starts == e] = landed[starts == e]
        self._states = states
