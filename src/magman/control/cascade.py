"""Cascade controller for synchronized oscillations of several balls (thesis §5.7.1, built).

Each ball b oscillates along its own radial axis e_b (unit vector at angle theta_b); s_b = p.e_b
is its position along the axis, c_b = p.e_b_perp across it. Two loops:

* **Inner loop** (per ball, every control step): a velocity loop along the axis,
  F_axis = M (k_v (v_ref - v_s)) + b v_s, with v_ref = sign(v_s) V_ref,b on the flat (the ball
  keeps the direction it has, like the thesis's natural oscillations; from rest it starts toward
  the centre) and no axial force beyond the flat, where the rim turns the ball around; a PD loop
  holds the cross axis at zero, F_cross = -M (k_c c + d_c v_c). M = (1 + k) m is the inertance.
* **Outer loop** (phase): each ball's oscillation phase phi_b (0 at the centre crossing in the +e_b
  direction, pi/2 at the + apex, ...) is estimated by :class:`OrbitPhase`, an action-angle map of
  the frictionless orbit on the real meridian profile, so the phase advances uniformly in time and
  two balls on the same orbit a quarter period apart stay exactly 90 deg apart all along the cycle.
  With psi_b the commanded lag of ball b, r_b = wrap(phi_b + psi_b - phi_0 - psi_0) is ball b's
  error against ball 0, and e_b = r_b - mean(r) shares the correction out; e_b is low-passed
  (the orbit phase of a driven, damped ball ripples within a cycle). A ball ahead (e_b > 0) gets
  a lower flat speed, a ball behind a higher one: V_ref,b = V_nom (1 - k_phi e_b - I_b), clipped;
  a slower ball has a longer period, so the error closes (gain design: :class:`CascadeGains`).
  The integral I_b (conditional, near synchronism only) removes the steady error left by balls
  whose natural periods differ (tilt, off-axis motion). The cross-axis loop has an integral too
  (a tilted surface is a constant force).
* **Staged start**: slots handed out by least travel, gather at parking points, timed release
  toward the centre (see :class:`CascadeController`).

The whole step runs in one numba kernel (``_cascade_step``): a few microseconds, where the same
logic on small numpy arrays takes about 130 us. numba unboxes every array argument of every call,
so the controller keeps its gains, state, per-ball arrays and the orbit map's tables in one float
arena (:func:`cascade_layout`, a :class:`~magman.packing.PackedLayout`) and the kernel takes that
arena, its layout's table, the estimates and the output.

Collision avoidance is not this controller's job: the pair barrier (``magman.control.barrier``)
acts inside the allocation QP on whatever this controller asks for.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from magman.packing import PackedLayout, concatenate_layouts, field1, field2

from .orbit_phase import ORBIT, OrbitPhase, orbit_layout, orbit_phase_kernel, phase_plane_angle, wrap_angle

__all__ = ["CascadeController", "CascadeGains", "OrbitPhase", "cascade_layout", "phase_plane_angle", "wrap_angle"]

Array = NDArray[np.float64]

GRAVITY = 9.81
TWO_PI = 2.0 * np.pi


#: The cascade's gains (:class:`CascadeGains`; the error filter's time constant >= 0) and the
#: controller's constants: the drag b, the longest gather stage, the release period T(V_nom), and
#: how near its parking point (m) and how slow (m/s) a ball counts as parked.
CASCADE_GAINS = PackedLayout(
    "cascade gains", speed=(), kv=(), kc=(), dc=(), kphi=(), kphi_i=(), window=(), kc_i=(), ci_limit=(), authority=(),
    active=(), filter=(), drag=(), gather_timeout=(), release_period=(), park_tol=(), park_speed=(),
)
#: The cascade's state: the time of the first step and of the last (NaN: none yet), the stage
#: (:data:`GATHER`, :data:`RELEASE`, :data:`RUN`) and three flags (1 or 0): the sign of the lags
#: chosen, the error filter started, every ball oscillating (the phase loop acts).
CASCADE_STATE = PackedLayout("cascade state", t0=(), last_t=(), stage=(), sign_chosen=(), filter_ready=(),
                             oscillating=())
_O_FLAT_RADIUS = ORBIT.offset("flat_radius")
_G_SPEED, _G_KV, _G_KC, _G_DC = map(CASCADE_GAINS.offset, ("speed", "kv", "kc", "dc"))
_G_KPHI, _G_KPHI_I, _G_WINDOW, _G_KC_I = map(CASCADE_GAINS.offset, ("kphi", "kphi_i", "window", "kc_i"))
_G_CI_LIMIT, _G_AUTHORITY, _G_ACTIVE = map(CASCADE_GAINS.offset, ("ci_limit", "authority", "active"))
_G_FILTER, _G_DRAG, _G_GATHER_TIMEOUT = map(CASCADE_GAINS.offset, ("filter", "drag", "gather_timeout"))
_G_RELEASE_PERIOD, _G_PARK_TOL, _G_PARK_SPEED = map(CASCADE_GAINS.offset, ("release_period", "park_tol",
                                                                             "park_speed"))
_T0, _LAST_T, _STAGE = map(CASCADE_STATE.offset, ("t0", "last_t", "stage"))
_SIGN_CHOSEN, _FILTER_READY, _OSCILLATING = map(CASCADE_STATE.offset, ("sign_chosen", "filter_ready", "oscillating"))
GATHER, RELEASE, RUN = 0, 1, 2
STAGE_NAMES = ("gather", "release", "run")


def cascade_layout(orbit: PackedLayout, balls: int) -> PackedLayout:
    """The arena of a :class:`CascadeController` of ``balls`` balls: its orbit map's fields first, then
    the gains and state, per ball its slot (axis, cross direction, parking point, commanded and
    used lag), inertance, force limit and loop state, and the step's work rows: ``axial`` (4, B)
    = s, v_s, c, v_c and ``orbit_out`` (3, B) = phase, energy speed, amplitude.

    The orbit's fields keep their rows of its table, so :func:`~magman.control.orbit_phase.orbit_phase_kernel` reads a
    cascade's arena as it reads an orbit's own.
    """
    b = int(balls)
    return concatenate_layouts("cascade", orbit, PackedLayout(
        "cascade fields", gains=CASCADE_GAINS.size, state=CASCADE_STATE.size, axes=(b, 2), cross=(b, 2), park=(b, 2),
        commanded_lags=b, lags=b, inertance=b, force_limit=b, release_times=b, launch=b, phase_integral=b,
        cross_integral=b, filtered_error=b, raw_error=b, speed_ref=b, axial=(4, b), orbit_out=(3, b),
    ))


# Field numbers (rows of a layout's table), the same in every cascade and orbit arena.
_CASCADE = cascade_layout(orbit_layout(2, 2, 2), 1)
_F_ORBIT, _F_Z_TABLE, _F_ZP_TABLE = map(_CASCADE.index, ("orbit", "z_table", "zp_table"))
_F_APEX, _F_RIM_TIME, _F_RIM_APEX = map(_CASCADE.index, ("apex", "rim_time", "rim_apex"))
_F_GAINS, _F_STATE, _F_AXES, _F_CROSS, _F_PARK = map(_CASCADE.index, ("gains", "state", "axes", "cross", "park"))
_F_COMMANDED_LAGS, _F_LAGS, _F_INERTANCE = map(_CASCADE.index, ("commanded_lags", "lags", "inertance"))
_F_FORCE_LIMIT, _F_RELEASE_TIMES, _F_LAUNCH = map(_CASCADE.index, ("force_limit", "release_times", "launch"))
_F_PHASE_INTEGRAL, _F_CROSS_INTEGRAL = _CASCADE.index("phase_integral"), _CASCADE.index("cross_integral")
_F_FILTERED_ERROR, _F_RAW_ERROR, _F_SPEED_REF = map(_CASCADE.index, ("filtered_error", "raw_error", "speed_ref"))
_F_AXIAL, _F_ORBIT_OUT = _CASCADE.index("axial"), _CASCADE.index("orbit_out")


@numba.njit(cache=True)
def _phase_error_kernel(phases, lags, out):
    """out_b = r_b - mean(r), r_b = wrap(phi_b + psi_b - phi_0 - psi_0) (ball 0 as the reference).

    Errors relative to one ball, not to the circular mean: for three or more balls the circular
    mean has splay equilibria (aligned phases spread evenly, zero resultant) where a consensus
    loop can stall; relative to ball 0 the only equilibrium is synchronism. Subtracting the
    arithmetic mean splits the correction among all balls.
    """
    n = phases.shape[0]
    ref = phases[0] + lags[0]
    total = 0.0
    for b in range(n):
        out[b] = (phases[b] + lags[b] - ref + np.pi) % TWO_PI - np.pi
        total += out[b]
    mean = total / n
    for b in range(n):
        out[b] -= mean


@numba.njit(cache=True)
def _cascade_step(arena, table, t, p, v, force):
    """One control step of :class:`CascadeController` (stage logic, outer phase loop, inner loops).

    ``arena`` is the controller's (:func:`cascade_layout`, ``table`` its layout's table); ``p`` and
    ``v`` (B, 2) the estimated positions and velocities; the desired forces go into ``force`` (B, 2).
    Scalar loops on the arena's fields: no temporaries.
    """
    gains, state = field1(arena, table, _F_GAINS), field1(arena, table, _F_STATE)
    axes, cross, park = field2(arena, table, _F_AXES), field2(arena, table, _F_CROSS), field2(arena, table, _F_PARK)
    commanded_lags, lags = field1(arena, table, _F_COMMANDED_LAGS), field1(arena, table, _F_LAGS)
    inertance, force_limit = field1(arena, table, _F_INERTANCE), field1(arena, table, _F_FORCE_LIMIT)
    release_times, launch = field1(arena, table, _F_RELEASE_TIMES), field1(arena, table, _F_LAUNCH)
    phase_integral, cross_integral = field1(arena, table, _F_PHASE_INTEGRAL), field1(arena, table, _F_CROSS_INTEGRAL)
    filtered_error, raw_error = field1(arena, table, _F_FILTERED_ERROR), field1(arena, table, _F_RAW_ERROR)
    speed_ref = field1(arena, table, _F_SPEED_REF)
    axial, orbit_out = field2(arena, table, _F_AXIAL), field2(arena, table, _F_ORBIT_OUT)
    phase, energy = orbit_out[0], orbit_out[1]
    flat = field1(arena, table, _F_ORBIT)[_O_FLAT_RADIUS]
    B = p.shape[0]
    for b in range(B):
        axial[0, b] = p[b, 0] * axes[b, 0] + p[b, 1] * axes[b, 1]
        axial[1, b] = v[b, 0] * axes[b, 0] + v[b, 1] * axes[b, 1]
        axial[2, b] = p[b, 0] * cross[b, 0] + p[b, 1] * cross[b, 1]
        axial[3, b] = v[b, 0] * cross[b, 0] + v[b, 1] * cross[b, 1]
    orbit_phase_kernel(arena, table, axial[0], axial[1], orbit_out)
    dt = 0.0 if np.isnan(state[_LAST_T]) else max(t - state[_LAST_T], 0.0)
    state[_LAST_T] = t
    limit = gains[_G_CI_LIMIT]
    for b in range(B):
        cross_integral[b] = min(max(cross_integral[b] + gains[_G_KC_I] * axial[2, b] * dt, -limit), limit)
    if np.isnan(state[_T0]):
        state[_T0] = t
    if state[_STAGE] == GATHER:
        parked = True
        tol2 = gains[_G_PARK_TOL] ** 2
        speed2 = gains[_G_PARK_SPEED] ** 2
        for b in range(B):
            dx = p[b, 0] - park[b, 0]
            dy = p[b, 1] - park[b, 1]
            if dx * dx + dy * dy >= tol2 or v[b, 0] ** 2 + v[b, 1] ** 2 >= speed2:
                parked = False
        if parked or t - state[_T0] >= gains[_G_GATHER_TIMEOUT]:
            for b in range(B):
                release_times[b] = t + (commanded_lags[b] % TWO_PI) / TWO_PI * gains[_G_RELEASE_PERIOD]
            state[_STAGE] = RELEASE
    all_released = True
    for b in range(B):
        if t < release_times[b]:
            all_released = False
    if state[_STAGE] == RELEASE and all_released:
        state[_STAGE] = RUN
    oscillating = state[_STAGE] == RUN
    for b in range(B):
        if not energy[b] > gains[_G_ACTIVE]:
            oscillating = False
    if oscillating and state[_SIGN_CHOSEN] == 0.0:
        # the pattern with lags psi and with -psi are the same task: keep the nearer one
        _phase_error_kernel(phase, commanded_lags, raw_error)
        plus = 0.0
        for b in range(B):
            plus += raw_error[b] ** 2
        for b in range(B):
            lags[b] = -commanded_lags[b]
        _phase_error_kernel(phase, lags, raw_error)
        minus = 0.0
        for b in range(B):
            minus += raw_error[b] ** 2
        if plus <= minus:
            for b in range(B):
                lags[b] = commanded_lags[b]
        state[_SIGN_CHOSEN] = 1.0
    state[_OSCILLATING] = 1.0 if oscillating else 0.0
    authority = gains[_G_AUTHORITY]
    if oscillating:
        _phase_error_kernel(phase, lags, raw_error)
        # first-order low-pass of the error (on the circle), time constant gains[_G_FILTER]: the
        # orbit phase of a driven, damped ball ripples within each cycle
        blend = 1.0 if state[_FILTER_READY] == 0.0 else dt / (gains[_G_FILTER] + dt)
        state[_FILTER_READY] = 1.0
        for b in range(B):
            filtered_error[b] += blend * ((raw_error[b] - filtered_error[b] + np.pi) % TWO_PI - np.pi)
            e = filtered_error[b]
            # conditional integration (|e| < window) with clamping anti-windup: the integral only
            # trims the steady error left by different natural periods, the proportional part
            # does the approach without winding the integral up into an overshoot
            if abs(e) < gains[_G_WINDOW]:
                phase_integral[b] = min(max(phase_integral[b] + gains[_G_KPHI_I] * e * dt, -authority), authority)
            factor = min(max(1.0 - gains[_G_KPHI] * e - phase_integral[b], 1.0 - authority), 1.0 + authority)
            speed_ref[b] = gains[_G_SPEED] * factor
    else:
        state[_FILTER_READY] = 0.0
        for b in range(B):
            raw_error[b] = 0.0
            filtered_error[b] = 0.0
            speed_ref[b] = gains[_G_SPEED]
    kv, kc, dc, drag = gains[_G_KV], gains[_G_KC], gains[_G_DC], gains[_G_DRAG]
    for b in range(B):
        s, vs, c, vc = axial[0, b], axial[1, b], axial[2, b], axial[3, b]
        if t < release_times[b]:
            # parked ball: position PD on its parking point (gravity-free on the flat)
            fx = inertance[b] * (kc * (park[b, 0] - p[b, 0]) - dc * v[b, 0]) + drag * v[b, 0]
            fy = inertance[b] * (kc * (park[b, 1] - p[b, 1]) - dc * v[b, 1]) + drag * v[b, 1]
        else:
            if launch[b] == 0.0 and state[_STAGE] != GATHER and release_times[b] > -np.inf:
                # just released: launched toward the centre, and kept so until it crosses it
                launch[b] = -1.0 if s > 0 else 1.0
            if launch[b] != 0.0 and launch[b] * s > 0.0:
                launch[b] = 2.0  # crossed its centre: free oscillation from now on
            if launch[b] == 1.0 or launch[b] == -1.0:
                direction = launch[b]
            elif abs(vs) > 0.02:
                direction = 1.0 if vs > 0 else -1.0
            else:
                direction = -1.0 if s + 1e-12 > 0 else 1.0  # from rest: toward the centre
            along = inertance[b] * kv * (direction * speed_ref[b] - vs) + drag * vs if abs(s) < flat else 0.0
            across = -inertance[b] * (kc * c + dc * vc + cross_integral[b]) + drag * vc
            fx = along * axes[b, 0] + across * cross[b, 0]
            fy = along * axes[b, 1] + across * cross[b, 1]
        norm = np.sqrt(fx * fx + fy * fy)
        scale = min(1.0, force_limit[b] / max(norm, 1e-12))
        force[b, 0] = fx * scale
        force[b, 1] = fy * scale


@dataclass(frozen=True)
class CascadeGains:
    """Gains of the cascade (accelerations per error, so they carry over between ball masses).

    Phase loop design: a relative speed change f of one ball changes its period by
    d ln T / d ln V ~ -0.54 f (small balls, V = 0.24 m/s: ``OrbitPhase.period``), so its phase
    error obeys de/dt = -a u with a = 0.54 omega = 2.1 rad/s per unit of relative speed and
    u = k_phi e + k_phi,i int e. With k_phi = 0.5 the proportional loop closes at a k_phi = 1.05 1/s
    (a 30 deg error is under 10 deg in about 1 s); the integral is small (a k_phi,i = 0.1 1/s^2)
    and runs only near synchronism, so it trims steady errors without the overshoot that a
    k_phi = 0.25, k_phi,i = 0.1 pair gave (zeta 0.57, natural frequency 0.46 rad/s: errors that
    took 10-20 s to settle, observed in sync3).
    """

    speed: float = 0.24
    """Nominal flat speed V_nom (m/s); thesis: 24 cm/s."""
    velocity_gain: float = 12.0
    """k_v (1/s) of the inner velocity loop."""
    cross_stiffness: float = 40.0
    """k_c (1/s^2) of the cross-axis PD."""
    cross_damping: float = 10.0
    """d_c (1/s) of the cross-axis PD."""
    phase_gain: float = 0.5
    """k_phi (1/rad): relative change of the flat speed per radian of phase error."""
    phase_integral_gain: float = 0.05
    """k_phi,i (1/(rad s)): integral action, removes the steady phase error that different
    natural periods of the balls (tilt, uneven surface, off-axis motion) would leave."""
    integral_window: float = 0.2
    """Phase error (rad) below which the phase integrator runs (conditional integration)."""
    error_filter: float = 0.3
    """Time constant (s) of the low-pass on the phase error."""
    cross_integral_gain: float = 60.0
    """k_c,i (1/s^3): integral action of the cross-axis loop (a tilt is a constant force)."""
    cross_integral_limit: float = 0.5
    """Largest acceleration (m/s^2) the cross-axis integrator may ask for (anti-windup)."""
    speed_authority: float = 0.25
    """Largest relative change of the flat speed the phase loop may ask for."""
    force_limit: float = 0.2
    """Largest desired force per ball for a 110 g ball (N); scaled with the mass (thesis eq. 5.10)."""
    active_speed: float = 0.12
    """Energy speed (m/s) above which a ball counts as oscillating (its phase is meaningful)."""


class CascadeController:
    """Synchronized radial oscillations of B balls: inner velocity loops + an outer phase loop.

    Parameters
    ----------
    platform
        The controller's platform (balls, surface, drag estimate ``plant.viscous_drag``).
    axis_angles
        (B,) axis angle theta_b of each ball (rad), axis e_b = (cos, sin).
    phase_lags
        (B,) commanded lag psi_b of each ball (rad): ball b passes its centre psi_b / (2 pi)
        periods after the reference ball does.
    gains
        :class:`CascadeGains`.
    auto_sign
        Quarter-period (or third-period) apart holds for lags psi and -psi alike; with
        ``auto_sign`` the controller picks, once every ball oscillates, the sign with the smaller
        initial error and keeps it (only for ``staged=False``: a staged start releases the balls
        in the commanded order).
    staged
        Start in stages (the default): *gather* every ball at rest at its parking point
        -park_radius e_b on its own axis (position PD; the parking points of the scenarios are
        >= 49 mm apart), then *release* ball b at t_r + (psi_b mod 2 pi) / (2 pi) T(V_nom), each
        toward the centre, so the balls enter the oscillation already nearly in the commanded
        pattern instead of all heading for the centre at once and fighting through the barrier.
        ``staged=False`` starts every ball at once from where it lies.
    park_radius, gather_timeout
        Parking distance from the centre (m); longest gather stage (s), after which the release
        starts wherever the balls are.
    assign_slots
        With a staged start, hand the pattern's slots (axis, lag and parking point) to the balls
        at the first step by the assignment of least total straight-line distance from where they
        lie to the parking points (the balls are alike; which one takes which slot is free). The
        least-total-length matching has no crossing paths, so the balls do not all cut through the
        centre on their way to park (observed with fixed slots: three balls converging on the
        centre in the gather stage, a contact in 2 of 26 sync3 seeds). ``axes``, ``lags``,
        ``park`` and ``commanded_lags`` are the assigned ones afterwards.

    The whole step is one numba kernel (``_cascade_step``) on the controller's arena; ``axes``,
    ``lags``, ``phase_integral`` and the attributes ``last_phase``, ``last_error`` (filtered, rad),
    ``last_speed_ref`` are views of it (read them, do not keep them across steps).
    """

    def __init__(self, platform, axis_angles: ArrayLike, phase_lags: ArrayLike, *, gains: CascadeGains | None = None,
                 auto_sign: bool = True, staged: bool = True, park_radius: float = 0.035,
                 gather_timeout: float = 6.0, assign_slots: bool = True):
        self.gains = gains or CascadeGains()
        angles = np.asarray(axis_angles, dtype=float)
        self.ball_count = B = angles.size
        platform = platform.with_ball_count(self.ball_count)
        self.auto_sign = auto_sign
        self.drag = platform.plant.viscous_drag
        self.orbit = OrbitPhase(platform, 0)
        self.flat_radius = self.orbit.flat_radius
        self.staged = staged
        self.assign_slots = bool(assign_slots) and staged
        self.gather_timeout = float(gather_timeout)
        # Everything the compiled step reads and writes lives in one arena (cascade_layout): the
        # orbit map's tables first (copied: they never change), then the controller's fields. The
        # arrays below are views of it.
        self.layout = cascade_layout(self.orbit.layout, B)
        """Fields of the controller's arena (:func:`cascade_layout`)."""
        self.arena, views = self.layout.new()
        self.arena[: self.orbit.layout.size] = self.orbit.arena
        self._kernel_table = np.array(self.layout.table)  # writable: read-only arrays dispatch more slowly
        self.axes, self.cross, self.park = views.axes, views.cross, views.park
        self.axes[:] = np.column_stack([np.cos(angles), np.sin(angles)])
        self.cross[:] = np.column_stack([-np.sin(angles), np.cos(angles)])
        self.park[:] = -park_radius * self.axes
        self.commanded_lags, self.lags = views.commanded_lags, views.lags
        self.commanded_lags[:] = np.asarray(phase_lags, dtype=float)
        self.inertance, self.force_limit = views.inertance, views.force_limit
        self.inertance[:] = [(1.0 + b.inertia_factor) * b.mass for b in platform.balls]
        self.force_limit[:] = self.gains.force_limit * np.array([b.mass for b in platform.balls]) / 0.110
        views.gains[:] = self._pack_gains()
        self.release_times = views.release_times
        self._launch = views.launch  # 0 not launched, +-1 launch direction, 2 free (see _cascade_step)
        self.phase_integral = views.phase_integral  # k_phi,i * int e dt, relative speed
        self.cross_integral = views.cross_integral  # k_c,i * int c dt, m/s^2
        self.last_phase = views.orbit_out[0]
        self.last_error = views.filtered_error  # the filtered error the loop acts on
        self.last_speed_ref = views.speed_ref
        self._state_vector = views.state
        self._state = CASCADE_STATE.views(views.state)
        # the pattern's slots as given; reset() restores them, the first staged step may permute
        self._slots = (self.axes.copy(), self.cross.copy(), self.park.copy(), self.commanded_lags.copy())
        self.slot_of_ball = np.arange(B)
        self.reset()

    def _pack_gains(self) -> Array:
        """The ``gains`` field (:data:`CASCADE_GAINS`)."""
        g = self.gains
        packed, _ = CASCADE_GAINS.pack({
            "speed": g.speed, "kv": g.velocity_gain, "kc": g.cross_stiffness, "dc": g.cross_damping,
            "kphi": g.phase_gain, "kphi_i": g.phase_integral_gain, "window": g.integral_window,
            "kc_i": g.cross_integral_gain, "ci_limit": g.cross_integral_limit, "authority": g.speed_authority,
            "active": g.active_speed, "filter": max(g.error_filter, 0.0), "drag": self.drag,
            "gather_timeout": self.gather_timeout, "release_period": float(self.orbit.period(g.speed)),
            "park_tol": 0.004, "park_speed": 0.02,
        })
        return packed

    def reset(self) -> None:
        axes, cross, park, lags = self._slots
        self.axes[:], self.cross[:], self.park[:], self.commanded_lags[:] = axes, cross, park, lags
        self.slot_of_ball[:] = np.arange(self.ball_count)
        self._slots_pending = self.assign_slots
        self.lags[:] = self.commanded_lags
        self.release_times[:] = np.inf if self.staged else -np.inf
        self._launch[:] = 0.0
        self.phase_integral[:] = 0.0
        self.cross_integral[:] = 0.0
        self.last_phase[:] = 0.0
        self.last_error[:] = 0.0
        self.last_speed_ref[:] = self.gains.speed
        self._state_vector[:] = CASCADE_STATE.pack({
            "t0": np.nan, "last_t": np.nan, "stage": GATHER if self.staged else RUN,
            "sign_chosen": 0.0 if self.auto_sign and not self.staged else 1.0, "filter_ready": 0.0,
            "oscillating": 0.0,
        })[0]

    @property
    def stage(self) -> str:
        """"gather", "release" or "run"."""
        return STAGE_NAMES[int(self._state.stage)]

    @property
    def sign_chosen(self) -> bool:
        return bool(self._state.sign_chosen)

    @property
    def synchronizing(self) -> bool:
        """True while the phase loop acts (every ball released and oscillating)."""
        return bool(self._state.oscillating)

    def phases(self, positions: ArrayLike, velocities: ArrayLike) -> tuple[Array, Array, Array]:
        """(phase, energy speed, amplitude) of every ball, each (B,)."""
        p = np.asarray(positions, dtype=float)
        v = np.asarray(velocities, dtype=float)
        s = np.einsum("bi,bi->b", p, self.axes)
        vs = np.einsum("bi,bi->b", v, self.axes)
        return self.orbit.estimate(s, vs)

    def phase_errors(self, phases: ArrayLike, lags: ArrayLike | None = None) -> Array:
        """e_b = r_b - mean(r), r_b = wrap(phi_b + psi_b - phi_0 - psi_0) (rad), unfiltered."""
        lags = self.lags if lags is None else np.ascontiguousarray(lags, dtype=float)
        out = np.empty(self.ball_count)
        _phase_error_kernel(np.ascontiguousarray(phases, dtype=float), lags, out)
        return out

    def _assign_slots(self, positions: Array) -> None:
        """Slot permutation of least total distance from ``positions`` to the parking points."""
        from itertools import permutations

        axes, cross, park, lags = self._slots
        distance = np.linalg.norm(positions[:, None, :] - park[None, :, :], axis=-1)  # (ball, slot)
        if self.ball_count <= 7:
            rows = np.arange(self.ball_count)
            order = min(permutations(range(self.ball_count)), key=lambda perm: distance[rows, list(perm)].sum())
            order = np.array(order)
        else:
            from scipy.optimize import linear_sum_assignment

            order = linear_sum_assignment(distance)[1]
        self.slot_of_ball[:] = order
        self.axes[:], self.cross[:], self.park[:] = axes[order], cross[order], park[order]
        self.commanded_lags[:] = lags[order]
        self.lags[:] = self.commanded_lags

    def update(self, t: float, positions: ArrayLike, velocities: ArrayLike) -> Array:
        """Desired force (B, 2) N for estimated positions and velocities (B, 2)."""
        p = np.ascontiguousarray(positions, dtype=np.float64)
        v = np.ascontiguousarray(velocities, dtype=np.float64)
        if self._slots_pending:
            self._slots_pending = False
            if np.all(np.isfinite(p)):
                self._assign_slots(p)
        force = np.empty((self.ball_count, 2))
        _cascade_step(self.arena, self._kernel_table, float(t), p, v, force)
        return force
