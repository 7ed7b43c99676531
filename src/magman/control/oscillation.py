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

Cross axis on an uneven surface (both controllers): the bumps' slope is a cross force that
depends on the place along the axis, so it repeats with the oscillation (about 1-3 Hz, above
what the cross PID rejects) and it is largest on the rim, where the ball turns slowly and the
coils barely reach. Two things make the cross axis hold there:

* :class:`CrossForceLearner`, a repetitive (iterative-learning) feed-forward of the cross force
  indexed by the place s along the axis and the direction of travel: the PD force the feedback
  needed 0.1 s and 0.25 s after the ball passed a place is added, times learning gains, to the
  table at that place, so the next pass applies it early, before an error builds up.
* Requests the coils can give: coils only pull towards themselves, so beyond the outermost coil
  on the ball's side of the axis (``_reachable``) nothing pushes outward, and a cross force comes
  with an inward pull of at least r(s) = min_k (|s| - a_k) / |n_k| per newton (the coil at
  (a_k, n_k) in the axis frame with the best angle). The outward part of a request is dropped
  there and the inward part raised to r(s) |F_c|; otherwise the allocator returns the closest
  reachable force, which then has little of the cross force that was asked for.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magman.actuation.coils import CoilModel
from magman.errors import MagmanError
from magman.estimation.base import control_period
from magman.estimation.kernels import surface_parameters
from magman.estimation.model import SurfaceModel
from magman.packing import PackedLayout

from . import oscillation_kernels as kernels
from .energy import radial_period, turning_radius
from .gains import THESIS_BALL_MASS, PIDGains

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
        return self.split_xy(float(vector[0]), float(vector[1]))

    def split_xy(self, x: float, y: float) -> tuple[float, float]:
        """(along, across) components of (x, y), plain floats."""
        return x * self._c + y * self._s, -x * self._s + y * self._c

    def join(self, along: float, across: float) -> Array:
        """along e + across n."""
        return np.array([along * self._c - across * self._s, along * self._s + across * self._c])


class CrossForceLearner:
    """Repetitive feed-forward of the cross-axis force along a periodic path (iterative learning).

    Two tables u_d[j] (d: direction of travel, + or -) of the cross force (N) on nodes
    s_j = -span + j ds along the axis; the feed-forward at (s, v_s) interpolates linearly. Each
    control step, for each (lead delta_i, gain g_i) of ``leads``, the sample taken delta_i
    earlier, at (s_i, d_i), learns the PD force the loop needs now for the current error e (= -c)
    and its rate:

        u_{d_i}(s_i) += g_i w_i (K_P e + K_D de/dt),      w_i = |v_s(t - delta_i)| T / ds

    spread over the two nodes around s_i by the interpolation weights. w_i is the fraction of a
    bin the ball crossed in that step, so one pass moves each node by g_i times the mean
    correction, whatever the speed (the rim is crossed slowly and sampled often). This is
    feedback-error learning: what the feedback had to do shortly after a place is applied at that
    place the next time, early. Per harmonic of the cross loop's complementary sensitivity
    T(jw) a pass multiplies the error by 1 - T(jw) sum_i g_i e^{jw delta_i}. The short lead
    (0.1 s) offsets the loop's phase lag up to about 3 Hz; the long one (0.25 s, half the gain)
    reaches across a rim visit, so the flat before the rim learns what the error after it needs
    (measured: bump pattern 2 with tilt 0.5 deg 0.87 -> 0.69 mm; leads of 0.35-0.45 s are worse).
    The table is learned on the whole path, clamped per node to ``limit`` (the largest cross
    force the coils can give there): on the rim the error cannot be removed, and an unclamped
    table would wind up there. Q filter: at the node being passed, u_j += smoothing w
    ((u_{j-1} + u_{j+1}) / 2 - u_j), then u_j *= 1 - leak w (once per pass in total). Above
    ~4 Hz the pass factor exceeds 1 (the loop's lag beats the lead), and without the filter
    those harmonics grew over a minute (measured: 0.3 mm -> 0.8-1.4 mm after 40-90 s).

    State in one arena (:attr:`layout`), stepped by :func:`magman.control.oscillation_kernels.learner_step`;
    a task moves it into its own arena (:meth:`move_into`).
    """

    def __init__(self, span: float, period: float, kp: float, kd: float, *,
                 leads: tuple[tuple[float, float], ...] = ((0.1, 0.4), (0.25, 0.2)),
                 bin_width: float = 0.005, limit=None, smoothing: float = 0.5, leak: float = 0.01):
        leads = tuple((float(lead), float(gain)) for lead, gain in leads)
        total_gain = sum(gain for _, gain in leads)
        valid_leads = bool(leads) and all(lead >= 0 and gain >= 0 for lead, gain in leads) and total_gain < 2
        if not (span > 0 and period > 0 and bin_width > 0 and valid_leads):
            raise MagmanError(f"learner: span {span}, period {period}, bin width {bin_width} must be > 0, leads "
                              f"{leads} (lead s, gain) >= 0 with the gains summing to < 2")
        self.span, self.period, self.kp, self.kd = float(span), float(period), float(kp), float(kd)
        self.leads, self.bin_width = leads, float(bin_width)
        if not (0 <= smoothing <= 1 and 0 <= leak < 1):
            raise MagmanError(f"learner: smoothing {smoothing} must be in [0, 1], leak {leak} in [0, 1)")
        self.smoothing, self.leak = float(smoothing), float(leak)
        self.nodes = math.ceil(2.0 * self.span / self.bin_width) + 1
        lead_steps = [max(1, round(lead / self.period)) for lead, _ in leads]
        # Ring of the last ring_size samples: direction, node, interpolation fraction, weight.
        self.ring_size = max(lead_steps)
        self.layout = kernels.learner_layout(self.nodes, self.ring_size, len(leads))
        """Fields of the learner's arena (:func:`~magman.control.oscillation_kernels.learner_layout`)."""
        arena, views = self.layout.new()
        views.learner[:] = kernels.LEARNER.pack({
            "span": self.span, "bin": self.bin_width, "period": self.period, "kp": self.kp, "kd": self.kd,
            "smoothing": self.smoothing, "leak": self.leak, "slot": 0.0,
        })[0]
        views.leads[:, kernels.LEAD.offset("steps")] = lead_steps
        views.leads[:, kernels.LEAD.offset("gain")] = [gain for _, gain in leads]
        # The kernels get a writable copy of the layout's (read-only) table: numba's dispatcher
        # checks a read-only array argument more slowly, about 60 ns a call.
        self._kernel_table = np.array(self.layout.table)
        self._place(arena)
        self.limits = np.inf if limit is None else limit
        self.reset()

    def _place(self, arena: Array) -> None:
        """Work on ``arena`` (laid out by :attr:`layout`): the arrays below become its fields' views."""
        self.arena = arena
        views = self.layout.views(arena)
        self.parameters, self.tables, self._limits = views.learner, views.tables, views.limits
        self.ring, self.leads_table = views.ring, views.leads
        self._slot = kernels.LEARNER.views(self.parameters).slot

    def move_into(self, arena: Array) -> None:
        """Keep the learner's fields in ``arena`` from now on (``layout.size`` elements, values copied).

        A task puts them at the start of its own arena, whose layout begins with this learner's
        (:func:`~magman.control.oscillation_kernels.axis_layout`), so that its compiled step learns
        in the same tables that :meth:`step`, :attr:`tables` and :meth:`reset` use.
        """
        arena = self.layout.check(arena)
        arena[:] = self.arena
        self._place(arena)

    @property
    def limits(self) -> Array:
        """Per node, the largest |u| the table may hold (N)."""
        return self._limits

    @limits.setter
    def limits(self, value: ArrayLike) -> None:
        limits = np.broadcast_to(np.asarray(value, dtype=float), (self.nodes,))
        if np.any(np.isnan(limits)) or np.any(limits < 0):
            raise MagmanError(f"learner: limits must be >= 0 N, got {value}")
        self._limits[:] = limits

    @property
    def positions(self) -> Array:
        """The nodes s_j (m along the axis)."""
        return -self.span + self.bin_width * np.arange(self.nodes)

    def reset(self) -> None:
        self.tables[:] = 0.0
        self.ring[:] = 0.0
        self._slot[()] = 0.0

    def _locate(self, s: float) -> tuple[int, float]:
        return kernels.locate(self.parameters, self.nodes, s)

    def feedforward(self, s: float, v_s: float) -> float:
        """u(s, direction of v_s) (N), without learning."""
        return kernels.learner_feedforward(self.arena, self._kernel_table, s, v_s)

    def step(self, s: float, v_s: float, error: float, error_rate: float) -> float:
        """Learn from the current error (m) and its rate (m/s), record this sample; the feed-forward here (N)."""
        return kernels.learner_step(self.arena, self._kernel_table, s, v_s, error, error_rate)


# The learner fields of a task without learning: never read (the axis's ``learning`` flag is 0).
_NO_LEARNER = kernels.learner_layout(2, 1, 1)


class _AxisTask:
    """Shared parts: axis frame, surface model, cross-axis PID with gravity feed-forward and the learner."""

    def __init__(self, platform, speed, angle, cross_gains, period, force_limit, ball_index, learning,
                 integral_share, reachable_requests):
        if not (np.isfinite(speed) and speed > 0):
            raise MagmanError(f"speed = {speed}: must be > 0 m/s")
        self.platform = platform
        self.ball_index = int(ball_index)
        self.period = control_period(platform, period)
        self.surface = SurfaceModel.from_platform(platform, ball_index)
        self.speed = float(speed)
        turning_radius(self.surface, self.speed)  # raises if the ball would leave the surface
        self.frame = AxisFrame(angle)
        self.cross_gains = cross_gains or PIDGains.cross_axis(platform, ball_index)
        self.force_limit = force_limit
        self.reachable_requests = bool(reachable_requests)
        reach, ratios = self._coil_reach(np.asarray(platform.coil_positions, dtype=float))
        options = {} if learning is True else (dict(learning) if learning else None)
        self.learner = None
        pid_gains = self.cross_gains
        if options is not None:
            options.setdefault("limit", None)
            # The table carries the steady cross force too (its constant part); a full integrator on
            # top integrates the alternating error pattern and the start-up offset (measured: cross RMS
            # 0.95 -> 0.75 mm on bump pattern 2 with a quarter of K_I). Part of K_I stays so a constant
            # force is removed before the table has learned.
            pid_gains = replace(pid_gains, ki=integral_share * pid_gains.ki)
            limit = options.pop("limit")
            self.learner = CrossForceLearner(
                self.surface.profile.rho_max, self.period, self.cross_gains.kp, self.cross_gains.kd, **options
            )
            if limit is None:
                reach_limit = self.cross_reach(self.learner.positions)
                output_limit = self.cross_gains.output_limit
                limit = reach_limit if output_limit is None else np.minimum(reach_limit, output_limit)
            self.learner.limits = limit
        self.cross_pid = pid_gains.make(self.period)
        self._weight = self.surface.mass * self.surface.gravity
        self._limit_value = np.inf if force_limit is None else float(force_limit)
        # One arena for everything the compiled steps read and write (oscillation_kernels): the
        # learner's fields first, then the axis, the cross PID, the surface and the coil reach.
        surface, slopes = surface_parameters(self.surface)
        learner_fields = _NO_LEARNER if self.learner is None else self.learner.layout
        self.layout = self._arena_layout(kernels.axis_layout(learner_fields, len(slopes), ratios.size))
        """Fields of the task's arena (:mod:`magman.control.oscillation_kernels`)."""
        self.arena, self._views = self.layout.new()
        self._kernel_table = np.array(self.layout.table)  # writable: read-only arrays dispatch more slowly
        if self.learner is not None:
            self.learner.move_into(self.arena[: learner_fields.size])
        self._views.axis[:] = kernels.AXIS.pack({
            "cos": self.frame.along[0], "sin": self.frame.along[1], "weight": self._weight,
            "force_limit": self._limit_value, "reachable": 1.0 if self.reachable_requests else 0.0,
            "learning": 0.0 if self.learner is None else 1.0,
        })[0]
        self.cross_pid.place_scalar(self._views.pid_parameters, self._views.pid_state)
        self._views.surface[:] = surface
        self._views.slopes[:] = slopes
        self._views.reach[:] = reach
        self._views.ratios[:] = ratios

    def _arena_layout(self, axis: PackedLayout) -> PackedLayout:
        """The layout of this task's arena, given the axis task's (a task with fields of its own extends it)."""
        return axis

    def _coil_reach(self, coils: Array, step: float = 5e-4) -> tuple[Array, Array]:
        """The ``reach`` vector (outermost coil on each side of the axis, ratio grid) and the inward ratios r(s)."""
        along = coils @ self.frame.along
        across = np.abs(coils @ self.frame.across)
        rho_max = self.surface.profile.rho_max
        grid = np.arange(-rho_max, rho_max + step, step)
        usable = across > 1e-9
        if usable.any():
            # Coil k pulls the ball at (s, 0) along (a_k - s, n_k): inward |s - a_k| per |n_k| of cross force.
            outward = np.where(grid[:, None] >= 0.0, grid[:, None] - along[usable], along[usable] - grid[:, None])
            ratio = np.maximum(np.min(outward / across[usable], axis=1), 0.0)
        else:  # every coil on the axis line: no cross force anywhere, nothing to trade for it
            ratio = np.zeros_like(grid)
        reach, _ = kernels.REACH.pack({"plus": along.max(), "minus": along.min(), "start": grid[0], "step": step})
        return reach, np.ascontiguousarray(ratio, dtype=float)

    def cross_reach(self, s: ArrayLike) -> Array:
        """Largest cross force (N) the coils can give at s along the axis (all coils pulling that way at full).

        Planar coil law at the ball-centre height over the coils (d plus the surface height),
        the smaller of the two directions.
        """
        s = np.asarray(s, dtype=float)
        coils = CoilModel.from_platform(self.platform, ball_count=self.ball_index + 1)
        points = s[:, None] * self.frame.along
        heights = coils.height + self.surface.profile.height(np.abs(s))
        g = coils.force_matrix(points[:, None, :], heights[:, None])[:, self.ball_index]  # (N, 2, K)
        cross = np.einsum("i,nik->nk", self.frame.across, g)
        return coils.w_max * np.minimum(np.maximum(cross, 0.0).sum(axis=1), np.maximum(-cross, 0.0).sum(axis=1))

    def inward_ratio(self, s: float) -> float:
        """r(s): the least inward pull (N) per newton of cross force at s along the axis (0 inside the array)."""
        return kernels.inward_ratio(self.arena, self._kernel_table, s)

    def _reachable(self, s: float, along: float, across: float) -> float:
        """The along-axis request made compatible with what the coils can give at s (see the module doc)."""
        return kernels.reachable_along(self.arena, self._kernel_table, s, along, across)

    def _cross_force(self, s: float, c: float, v_s: float, v_c: float, rho: float, slope: float) -> float:
        """Cross PID + the cross part of the gravity feed-forward m g z'(rho) c / rho + the learned force."""
        return kernels.cross_force(self.arena, self._kernel_table, s, c, v_s, v_c, rho, slope)

    def _output(self, s: float, along: float, across: float) -> Array:
        return np.array(kernels.axis_output(self.arena, self._kernel_table, s, along, across))

    def reset(self) -> None:
        self.cross_pid.reset()
        if self.learner is not None:
            self.learner.reset()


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
    learning : bool or dict
        Cross-axis repetitive feed-forward (:class:`CrossForceLearner`); a dict gives its keyword
        arguments (leads, bin_width, limit); False turns it off.
    integral_share : float
        With learning, the cross PID keeps this fraction of the cross gains' K_I (the table
        carries the steady cross force).
    reachable_requests : bool
        Shape requests beyond the outer coils to what the coils can give (see the module doc).
        Off by default here: the inward pull it adds slows the tracked reference (measured:
        flat speed -4.6 % instead of -3.1 %, per-pass speeds no longer within 5 %).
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
        learning: bool | dict = True,
        integral_share: float = 0.25,
        reachable_requests: bool = False,
    ):
        super().__init__(platform, speed, angle, cross_gains, period, force_limit, ball_index, learning,
                         integral_share, reachable_requests)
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
        solution = solve_ivp(rate, (0.0, times[-1]), [0.0, self.speed], t_eval=times, rtol=1e-9, atol=1e-12,
                             max_step=1e-3)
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
        x, y = float(position[0]), float(position[1])
        s, c = self.frame.split_xy(x, y)
        v_s, v_c = self.frame.split_xy(float(velocity[0]), float(velocity[1]))
        rho = math.hypot(x, y)
        slope = self.surface.radial(rho)[1]
        s_ref, v_ref, a_ref = (float(x) for x in self.reference(t))
        along = self.pid.update_scalar(s_ref - s, v_ref - v_s)
        if self.shape == "natural":
            p_ref, w_ref = s_ref * self.frame.along, v_ref * self.frame.along
            feedforward = self.surface.force_for(p_ref, w_ref, a_ref * self.frame.along) @ self.frame.along
            along += feedforward + self.drag * v_ref
        return self._output(s, along, self._cross_force(s, c, v_s, v_c, rho, slope))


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
    learning : bool or dict
        Cross-axis repetitive feed-forward (:class:`CrossForceLearner`); a dict gives its keyword
        arguments (leads, bin_width, limit); False turns it off.
    integral_share : float
        With learning, the cross PID keeps this fraction of the cross gains' K_I (the table
        carries the steady cross force).
    reachable_requests : bool
        Shape requests beyond the outer coils to what the coils can give (see the module doc);
        the energy pump makes up for the inward pull.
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
        learning: bool | dict = True,
        integral_share: float = 0.25,
        reachable_requests: bool = True,
    ):
        super().__init__(platform, speed, angle, cross_gains, period, force_limit, ball_index, learning,
                         integral_share, reachable_requests)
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
        self._views.pump[:] = self._pump_parameters()
        self._state = kernels.PUMP_STATE.views(self._views.pump_state)
        self.reset()

    def _arena_layout(self, axis: PackedLayout) -> PackedLayout:
        return kernels.natural_layout(axis)

    def _pump_parameters(self) -> Array:
        """The ``pump`` field of :func:`~magman.control.oscillation_kernels.natural_step` (read once, here)."""
        pump, _ = kernels.PUMP.pack({
            "flat_radius": self.surface.flat_radius, "inertance": self.surface.inertance,
            "flat_height": self.surface.radial(0.0)[0], "thesis_mode": 1.0 if self.mode == "thesis" else 0.0,
            "thesis_force": self.thesis_force, "max_speed": self.max_speed, "start_speed": self.start_speed,
            "energy_gain": self.energy_gain, "integral_gain": self.integral_gain, "max_force": self.max_force,
            "period": self.period, "speed": self.speed, "pass_gain": self.pass_gain, "pass_radius": self.pass_radius,
        })
        return pump

    def reset(self) -> None:
        super().reset()
        self._views.pump_state[:] = 0.0
        self._state.feedforward[()] = min(self.drag * self.speed, self.max_force)
        self._state.speed_correction[()] = 1.0
        self.pass_speeds: list[float] = []

    @property
    def feedforward(self) -> float:
        """F_0, the pump force the integral action has reached (N)."""
        return float(self._state.feedforward)

    @property
    def speed_correction(self) -> float:
        """c, the factor on V from the timed crossings of the flat."""
        return float(self._state.speed_correction)

    @property
    def target_energy(self) -> float:
        """E_ref = M (c V)^2 / 2, c the pass-speed correction (1 until a pass has been timed)."""
        return 0.5 * self.surface.inertance * (self.speed_correction * self.speed) ** 2

    def energy(self, position: ArrayLike, velocity: ArrayLike) -> float:
        """E = M |rdot|^2 / 2 + m g z(p) (J), rdot the 3-D velocity (zdot = z'(rho) v . e_rho)."""
        x, y = float(position[0]), float(position[1])
        z, slope, _ = self.surface.radial(math.hypot(x, y))
        return kernels.ball_energy(self.surface.inertance, self._weight, x, y, float(velocity[0]),
                                   float(velocity[1]), z, slope)

    def update(self, t: float, position: ArrayLike, velocity: ArrayLike) -> Array:
        """The force (2,) N for the estimated state at t: one call of the compiled step.

        The crossings of the flat are timed from positions only (|s| < pass_radius entered and left
        on the other side): c <- c (1 + k_pass (V / v_pass - 1)), clipped to [0.8, 1.25], so a biased
        velocity estimate cannot shift the flat-region speed.
        """
        return self.update_into(t, position, velocity, np.zeros(2))

    def update_into(self, t: float, position: ArrayLike, velocity: ArrayLike, out: Array) -> Array:
        """:meth:`update` writing the force into ``out`` (2,), which it returns (nothing allocated)."""
        fx, fy, measured = kernels.natural_step(self.arena, self._kernel_table, float(t), float(position[0]),
                                                float(position[1]), float(velocity[0]), float(velocity[1]))
        if measured >= 0.0:
            self.pass_speeds.append(measured)
        out[0], out[1] = fx, fy
        return out
