"""Oscillations of one ball along a radial axis at any angle (thesis §5.5.2-5.5.3).

Axis frame: e = (cos theta, sin theta) along the oscillation, n = (-sin theta, cos theta) across
it; s = p.e, c = p.n, v_s = v.e, v_c = v.n. Both controllers hold the cross axis at c = 0 with a
PID (derivative from v_c) plus the cross part of the gravity feed-forward, and return
F = F_s e + F_c n.

:class:`ReferenceOscillation` (thesis §5.5.2, Fig. 5.4): a PID tracks a reference s_ref(t).
``shape="triangle"`` is the thesis's reference: the frictionless radial oscillation at the
wanted flat speed V, replaced by a piecewise-linear (triangle) wave with slope +-V and the same
period P (so its amplitude is V P / 4). ``shape="natural"`` tracks the frictionless trajectory
itself (the thesis's "ideal behaviour"), with the drag b V fed forward.

:class:`NaturalOscillation` (thesis §5.5.3): no position reference. ``mode="thesis"`` is
F_s = sign(v_s) F_m while |v| < v_max (a limit cycle near |v| = F_m / b). ``mode="energy"``
(default) pumps the energy E = M |rdot|^2 / 2 + m g z towards E_ref = M V^2 / 2 on the flat:

    F_s = sign(v_s) sat(F_0 + k_E (E_ref - E) / E_ref, F_max),
    dF_0/dt = k_I (E_ref - E) / E_ref        (only on the flat; F_0 clamped to [0, F_max])

F_0 starts at the drag the model expects, b V (the thesis's F_m); the integral removes the
steady energy error whatever the real drag, and E > E_ref brakes. An outer loop times each
crossing of the flat (positions only) and scales V in E_ref by the ratio of target to measured
crossing speed, so a biased velocity estimate cannot bias the flat-region speed. On the rim no axial force is
asked for (the coils barely reach there and gravity turns the ball). From rest the ball is
pushed towards the centre.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magman.errors import MagmanError
from magman.estimation.base import control_period
from magman.estimation.model import SurfaceModel

from .energy import radial_period, turning_radius
from .gains import THESIS_BALL_MASS, PIDGains
from .regulation import limit_norm

Array = NDArray[np.float64]

#: Thesis flat-region speed of the oscillation task (m/s) and natural-oscillation force (N).
THESIS_SPEED = 0.24
THESIS_PUMP_FORCE = 0.025


class AxisFrame:
    """Unit vectors of an oscillation axis at ``angle`` (rad) and the projections onto them."""

    def __init__(self, angle: float):
        self.angle = float(angle)
        self._c, self._s = math.cos(self.angle), math.sin(self.angle)
        self.along = np.array([self._c, self._s])
        self.across = np.array([-self._s, self._c])

    def split(self, vector: ArrayLike) -> tuple[float, float]:
        """(along, across) components of one 2-vector."""
        x, y = float(vector[0]), float(vector[1])
        return x * self._c + y * self._s, -x * self._s + y * self._c

    def join(self, along: float, across: float) -> Array:
        """along e + across n."""
        return np.array([along * self._c - across * self._s, along * self._s + across * self._c])


class _AxisTask:
    """Shared parts: axis frame, surface model, cross-axis PID with gravity feed-forward."""

    def __init__(self, platform, speed, angle, cross_gains, period, force_limit, ball_index):
        if not (np.isfinite(speed) and speed > 0):
            raise MagmanError(f"speed = {speed}: must be > 0 m/s")
        self.platform = platform
        self.period = control_period(platform, period)
        self.surface = SurfaceModel.from_platform(platform, ball_index)
        self.speed = float(speed)
        turning_radius(self.surface, self.speed)  # raises if the ball would leave the surface
        self.frame = AxisFrame(angle)
        self.cross_gains = cross_gains or PIDGains.cross_axis(platform, ball_index)
        self.cross_pid = self.cross_gains.make(self.period)
        self.force_limit = force_limit

    def _cross_force(self, p: Array, v: Array) -> float:
        _, c = self.frame.split(p)
        _, v_c = self.frame.split(v)
        gravity = self.frame.split(self.surface.gravity_force(p))[1]
        return float(self.cross_pid.update(-c, -v_c)) + gravity

    def reset(self) -> None:
        self.cross_pid.reset()


class ReferenceOscillation(_AxisTask):
    """Track an oscillating reference along the axis with a PID (thesis §5.5.2).

    Parameters
    ----------
    platform : magman.config.Platform
        Ball, surface and control rate.
    speed : float
        Wanted flat-region speed V (m/s); thesis 0.24.
    angle : float
        Direction of the oscillation axis (rad from +x).
    shape : {"triangle", "natural"}
        Thesis's piecewise-linear reference, or the frictionless trajectory itself.
    gains, cross_gains : PIDGains, optional
        Along-axis gains (default the thesis's Tab. 5.1) and cross-axis gains (default
        :meth:`PIDGains.cross_axis`).
    start_time : float
        Time at which the reference crosses the centre going +e (s).
    drag : float, optional
        Drag b (kg/s) fed forward along the ``natural`` reference; default the platform's nominal.
    period : float, optional
        Control period (s).
    force_limit : float, optional
        Limit of |F| (N); default None.
    ball_index : int
        Ball of the platform.
    """

    def __init__(
        self,
        platform,
        speed: float = THESIS_SPEED,
        angle: float = 0.0,
        *,
        shape: Literal["triangle", "natural"] = "triangle",
        gains: PIDGains | None = None,
        cross_gains: PIDGains | None = None,
        start_time: float = 0.0,
        drag: float | None = None,
        period: float | None = None,
        force_limit: float | None = None,
        ball_index: int = 0,
    ):
        super().__init__(platform, speed, angle, cross_gains, period, force_limit, ball_index)
        if shape not in ("triangle", "natural"):
            raise MagmanError(f"shape = {shape!r}: use 'triangle' or 'natural'")
        self.shape = shape
        self.gains = gains or PIDGains.thesis(platform, ball_index)
        self.pid = self.gains.make(self.period)
        self.start_time = float(start_time)
        self.drag = platform.plant.viscous_drag if drag is None else float(drag)
        self.oscillation_period = radial_period(self.surface, self.speed)
        self.amplitude = self.speed * self.oscillation_period / 4.0
        if shape == "natural":
            self._table = self._natural_table()

    def _natural_table(self, samples: int = 2001) -> tuple[Array, Array, Array, Array]:
        """One frictionless period sampled in time: (t, s, v, a), s(0) = 0 going +e."""
        from scipy.integrate import solve_ivp

        surface = self.surface
        along = self.frame.along

        def rate(_, y):
            p = y[0] * along
            a = surface.acceleration(p, y[1] * along, np.zeros(2)) @ along
            return [y[1], a]

        times = np.linspace(0.0, self.oscillation_period, samples)
        solution = solve_ivp(rate, (0.0, times[-1]), [0.0, self.speed], t_eval=times, rtol=1e-9, atol=1e-12, max_step=1e-3)
        s, v = solution.y
        a = np.array([rate(0.0, [si, vi])[1] for si, vi in zip(s, v)])
        return times, s, v, a

    def reference(self, t: ArrayLike) -> tuple[Array, Array, Array]:
        """(s_ref, v_ref, a_ref) along the axis at time(s) t."""
        if np.ndim(t) == 0 and self.shape == "triangle":
            tau = (float(t) - self.start_time) % self.oscillation_period
            quarter = self.oscillation_period / 4.0
            if tau < quarter:
                return self.speed * tau, self.speed, 0.0
            if tau >= 3 * quarter:
                return self.speed * (tau - 4 * quarter), self.speed, 0.0
            return self.amplitude - self.speed * (tau - quarter), -self.speed, 0.0
        tau = np.mod(np.asarray(t, dtype=float) - self.start_time, self.oscillation_period)
        if self.shape == "natural":
            times, s, v, a = self._table
            return np.interp(tau, times, s), np.interp(tau, times, v), np.interp(tau, times, a)
        quarter = self.oscillation_period / 4.0
        rising = (tau < quarter) | (tau >= 3 * quarter)
        s_up = self.speed * np.where(tau < quarter, tau, tau - 4 * quarter)
        s_down = self.amplitude - self.speed * (tau - quarter)
        s_ref = np.where(rising, s_up, s_down)
        v_ref = np.where(rising, self.speed, -self.speed)
        return s_ref, v_ref, np.zeros_like(s_ref)

    def reset(self) -> None:
        super().reset()
        self.pid.reset()

    def update(self, t: float, position: ArrayLike, velocity: ArrayLike) -> Array:
        p = np.asarray(position, dtype=float)
        v = np.asarray(velocity, dtype=float)
        s_ref, v_ref, a_ref = (float(x) for x in self.reference(t))
        s, _ = self.frame.split(p)
        v_s, _ = self.frame.split(v)
        along = float(self.pid.update(s_ref - s, v_ref - v_s))
        if self.shape == "natural":
            p_ref, w_ref = s_ref * self.frame.along, v_ref * self.frame.along
            feedforward = self.surface.force_for(p_ref, w_ref, a_ref * self.frame.along) @ self.frame.along
            along += feedforward + self.drag * v_ref
        return limit_norm(self.frame.join(along, self._cross_force(p, v)), self.force_limit)


class NaturalOscillation(_AxisTask):
    """Sustain the plant's own oscillation along the axis by pumping energy (thesis §5.5.3).

    Parameters
    ----------
    platform : magman.config.Platform
        Ball, surface and control rate.
    speed : float
        Target flat-region speed V (m/s); default 0.24.
    angle : float
        Direction of the oscillation axis (rad from +x).
    mode : {"energy", "thesis"}
        Energy pump with integral action (default) or the thesis's constant push sign(v_s) F_m.
    energy_gain : float, optional
        k_E (N per unit relative energy error); default 0.15 N x m / 110 g.
    integral_gain : float, optional
        k_I (N/s per unit relative energy error); default 0.1 N/s x m / 110 g.
    max_force : float, optional
        Limit of the axial pump force (N); default 0.15 N x m / 110 g.
    thesis_force : float, optional
        F_m of the thesis mode (N); default the thesis's 0.025 N x m / 110 g.
    max_speed : float, optional
        Safety: no pumping above this speed (m/s); default 0.95 of the speed that reaches the rim top.
    start_speed : float
        Below this axial speed on the flat the ball is pushed towards the centre (m/s).
    drag : float, optional
        Drag b (kg/s) the pump starts from (F_0 = b V); default the platform's nominal.
    pass_gain : float
        k_pass of the outer loop that corrects the energy target by the timed crossings of the
        flat (0 turns it off).
    cross_gains : PIDGains, optional
        Cross-axis gains; default :meth:`PIDGains.cross_axis` (8 rad/s).
    period : float, optional
        Control period (s).
    force_limit : float, optional
        Limit of |F| (N); default None.
    ball_index : int
        Ball of the platform.
    """

    def __init__(
        self,
        platform,
        speed: float = THESIS_SPEED,
        angle: float = 0.0,
        *,
        mode: Literal["energy", "thesis"] = "energy",
        energy_gain: float | None = None,
        integral_gain: float | None = None,
        max_force: float | None = None,
        thesis_force: float | None = None,
        max_speed: float | None = None,
        start_speed: float = 0.03,
        drag: float | None = None,
        pass_gain: float = 0.5,
        cross_gains: PIDGains | None = None,
        period: float | None = None,
        force_limit: float | None = None,
        ball_index: int = 0,
    ):
        super().__init__(platform, speed, angle, cross_gains, period, force_limit, ball_index)
        if mode not in ("energy", "thesis"):
            raise MagmanError(f"mode = {mode!r}: use 'energy' or 'thesis'")
        self.mode = mode
        # Defaults for the 110 g ball, scaled by the mass like the thesis's eq. 5.10.
        scale = platform.balls[ball_index].mass / THESIS_BALL_MASS
        self.energy_gain = 0.15 * scale if energy_gain is None else float(energy_gain)
        self.integral_gain = 0.1 * scale if integral_gain is None else float(integral_gain)
        self.max_force = 0.15 * scale if max_force is None else float(max_force)
        self.thesis_force = THESIS_PUMP_FORCE * scale if thesis_force is None else float(thesis_force)
        top = float(self.surface.profile.height(self.surface.profile.rho_max))
        escape_speed = np.sqrt(2.0 * self.surface.gravity * top * self.surface.mass / self.surface.inertance)
        self.max_speed = 0.95 * escape_speed if max_speed is None else float(max_speed)
        self.start_speed = float(start_speed)
        self.drag = platform.plant.viscous_drag if drag is None else float(drag)
        self.pass_gain = float(pass_gain)
        self.pass_radius = self.surface.flat_radius
        self.reset()

    def reset(self) -> None:
        super().reset()
        self.feedforward = min(self.drag * self.speed, self.max_force)
        self.speed_correction = 1.0
        self.pass_speeds: list[float] = []
        self._pass_start: tuple[float, float] | None = None

    @property
    def target_energy(self) -> float:
        """E_ref = M (c V)^2 / 2, c the pass-speed correction (1 until a pass has been timed)."""
        return 0.5 * self.surface.inertance * (self.speed_correction * self.speed) ** 2

    def _time_pass(self, t: float, s: float, v_s: float) -> None:
        """Time the crossings of |s| < pass_radius; correct the energy target by the mean pass speed.

        The mean speed of a crossing, 2 pass_radius / duration, comes from positions only, so a
        biased velocity estimate (e.g. when the real drag differs from the model's) cannot shift
        the flat-region speed: c <- c (1 + k_pass (V / v_pass - 1)), clipped to [0.8, 1.25].
        """
        inside = abs(s) < self.pass_radius
        if inside and self._pass_start is None and abs(v_s) >= self.start_speed:
            self._pass_start = (t, s)
        elif not inside and self._pass_start is not None:
            t0, s0 = self._pass_start
            self._pass_start = None
            if (s - s0) * v_s > 0 and abs(s - s0) > self.pass_radius and t > t0:  # a full crossing
                measured = abs(s - s0) / (t - t0)
                self.pass_speeds.append(measured)
                if self.pass_gain > 0 and len(self.pass_speeds) > 1:  # the first pass starts from rest
                    factor = 1.0 + self.pass_gain * (self.speed / measured - 1.0)
                    self.speed_correction = min(max(self.speed_correction * factor, 0.8), 1.25)

    def energy(self, position: ArrayLike, velocity: ArrayLike) -> float:
        """E = M |rdot|^2 / 2 + m g z(p) (J), rdot the 3-D velocity (zdot = z'(rho) v . e_rho)."""
        x, y = float(position[0]), float(position[1])
        vx, vy = float(velocity[0]), float(velocity[1])
        rho = math.hypot(x, y)
        z, slope, _ = self.surface.radial(rho)
        vertical = slope * (vx * x + vy * y) / rho if rho > 1e-12 else 0.0
        kinetic = 0.5 * self.surface.inertance * (vx * vx + vy * vy + vertical * vertical)
        return kinetic + self.surface.mass * self.surface.gravity * z

    def _direction(self, s: float, v_s: float, on_flat: bool) -> float:
        if abs(v_s) >= self.start_speed:
            return 1.0 if v_s > 0 else -1.0
        if not on_flat:
            return 0.0
        return -1.0 if s > 0 else 1.0

    def update(self, t: float, position: ArrayLike, velocity: ArrayLike) -> Array:
        p = np.asarray(position, dtype=float)
        v = np.asarray(velocity, dtype=float)
        s, _ = self.frame.split(p)
        v_s, _ = self.frame.split(v)
        on_flat = bool(self.surface.on_flat(p))
        speed = math.hypot(float(v[0]), float(v[1]))
        self._time_pass(t, s, v_s)
        if self.mode == "thesis":
            direction = (v_s > 0) - (v_s < 0)
            along = direction * self.thesis_force if speed < self.max_speed else 0.0
        elif not on_flat:
            along = 0.0
        else:
            error = (self.target_energy - self.energy(p, v)) / self.target_energy
            if abs(v_s) >= self.start_speed:
                self.feedforward = min(max(self.feedforward + self.integral_gain * error * self.period, 0.0), self.max_force)
            magnitude = min(max(self.feedforward + self.energy_gain * error, -self.max_force), self.max_force)
            if speed >= self.max_speed:
                magnitude = min(magnitude, 0.0)
            along = self._direction(s, v_s, on_flat) * magnitude
        return limit_norm(self.frame.join(along, self._cross_force(p, v)), self.force_limit)
