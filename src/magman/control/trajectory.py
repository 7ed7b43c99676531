"""Planned paths, a reachability check against the coils' force and gravity, and a tracking controller.

Paths: ``sample(t) -> (p, v, a)``, each (..., 2) for t of shape (...). They start at rest and
speed up smoothly (quintic smoothstep of the angular rate over ``ramp`` seconds, so the
reference acceleration is continuous):

* :func:`circle` - radius r about a centre at period P;
* :func:`figure_eight` - the 1:2 Lissajous curve (A sin theta, A/2 sin 2 theta);
* :func:`rim_path` - a spiral from the flat out to a circular orbit on the rim, run somewhat
  faster than the free orbit (v^2 = g rho tan(alpha) / (1 + k), physics.md §6): the slope does
  part of the turning and the coils pull inwards.

Reachability (:func:`check_reachable`): the horizontal force a path needs at each sample is
F = M ((I + g g^T) a + g Q) + m g_0 g + b v (:class:`magman.estimation.SurfaceModel`, drag b).
What the coils can give at p is the zonotope Z(p) = {G(p) w : 0 <= w <= w_max} (optionally
without the coils nearer than an exclusion radius, like the allocator). Its usage
u(F) = max_d d.F / h_Z(d) over the facet normals d (perpendicular to each coil's generator;
h_Z(d) = sum_k max(0, d.g_k)) is the smallest scale s with F in s Z; the distance from F to
headroom * Z is the force the coils would miss. A path is reachable if that miss stays within
``tolerance`` at every sample.

:class:`TrajectoryTracker`: F = F_ff(p_ref, v_ref, a_ref) + PID(p_ref - p, v_ref - v), the
feed-forward being the required force above with the gravity term taken at the ball's actual
position.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magman.actuation.coils import CoilModel
from magman.errors import MagmanError
from magman.estimation.base import control_period
from magman.estimation.model import SurfaceModel

from .gains import PIDGains
from .regulation import limit_norm

Array = NDArray[np.float64]


def _smoothstep(x: Array) -> tuple[Array, Array, Array, Array]:
    """Quintic s(x) = 10x^3 - 15x^4 + 6x^5 on [0, 1]: (integral S, s, s', s''), clamped outside."""
    x = np.asarray(x, dtype=float)
    inside = (x > 0) & (x < 1)
    xc = np.clip(x, 0.0, 1.0)
    s = xc**3 * (10 - 15 * xc + 6 * xc * xc)
    ds = np.where(inside, 30 * xc**2 * (1 - xc) ** 2, 0.0)
    dds = np.where(inside, 60 * xc - 180 * xc**2 + 120 * xc**3, 0.0)
    integral = np.where(x < 1, xc**4 * (2.5 - 3 * xc + xc * xc), 0.5 + (x - 1))
    integral = np.where(x <= 0, 0.0, integral)
    return integral, s, ds, dds


def _smoothstep_scalar(x: float) -> tuple[float, float, float, float]:
    """:func:`_smoothstep` for one float (the controllers' hot path)."""
    if x <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if x >= 1.0:
        return 0.5 + (x - 1.0), 1.0, 0.0, 0.0
    x2 = x * x
    return (
        x2 * x2 * (2.5 - 3 * x + x2),
        x2 * x * (10 - 15 * x + 6 * x2),
        30 * x2 * (1 - x) ** 2,
        60 * x - 180 * x2 + 120 * x2 * x,
    )


def _ramped_angle(t: Array, rate: float, ramp: float) -> tuple[Array, Array, Array]:
    """theta, theta_dot, theta_ddot for an angular rate ramped smoothly 0 -> rate over ``ramp``."""
    t = np.asarray(t, dtype=float)
    if ramp <= 0:
        return rate * np.maximum(t, 0.0), np.full_like(t, rate), np.zeros_like(t)
    integral, s, ds, _ = _smoothstep(t / ramp)
    return rate * ramp * integral, rate * s, rate * ds / ramp


class Path(ABC):
    """A planned path of the ball centre; subclasses implement :meth:`sample`.

    ``horizon`` is the time span worth checking (ramp plus one period).
    """

    horizon: float

    @abstractmethod
    def sample(self, t: ArrayLike) -> tuple[Array, Array, Array]:
        """(p, v, a), each (..., 2), at time(s) t of shape (...)."""


@dataclass(frozen=True)
class PolarPath(Path):
    """p = centre + r(t) (cos theta, sin theta).

    The angular rate ramps 0 -> 2 pi / period over [0, ramp]; the radius ramps start_radius ->
    radius over [radius_delay, radius_delay + radius_ramp] (both quintic smoothsteps).
    """

    radius: float
    period: float
    centre: tuple[float, float] = (0.0, 0.0)
    ramp: float = 1.0
    start_radius: float | None = None
    radius_ramp: float = 0.0
    radius_delay: float = 0.0
    phase: float = 0.0
    name: str = "circle"

    @property
    def horizon(self) -> float:
        return max(self.ramp, self.radius_delay + self.radius_ramp) + self.period

    def _sample_scalar(self, t: float) -> tuple[Array, Array, Array]:
        rate = 2 * math.pi / self.period
        if self.ramp > 0:
            integral, s, ds, _ = _smoothstep_scalar(t / self.ramp)
            theta, w, dw = rate * self.ramp * integral, rate * s, rate * ds / self.ramp
        else:
            theta, w, dw = rate * max(t, 0.0), rate, 0.0
        theta += self.phase
        r0 = self.radius if self.start_radius is None else self.start_radius
        r, dr, ddr = self.radius, 0.0, 0.0
        if self.radius_ramp > 0 and r0 != self.radius:
            _, s, ds, dds = _smoothstep_scalar((t - self.radius_delay) / self.radius_ramp)
            span = self.radius - r0
            r, dr, ddr = r0 + span * s, span * ds / self.radius_ramp, span * dds / self.radius_ramp**2
        c, si = math.cos(theta), math.sin(theta)
        radial_acc, tangential_acc = ddr - r * w * w, r * dw + 2 * dr * w
        return (
            np.array([self.centre[0] + r * c, self.centre[1] + r * si]),
            np.array([dr * c - r * w * si, dr * si + r * w * c]),
            np.array([radial_acc * c - tangential_acc * si, radial_acc * si + tangential_acc * c]),
        )

    def sample(self, t):
        if np.ndim(t) == 0:
            return self._sample_scalar(float(t))
        t = np.asarray(t, dtype=float)
        theta, w, dw = _ramped_angle(t, 2 * np.pi / self.period, self.ramp)
        theta = theta + self.phase
        r0 = self.radius if self.start_radius is None else self.start_radius
        if self.radius_ramp > 0 and r0 != self.radius:
            _, s, ds, dds = _smoothstep((t - self.radius_delay) / self.radius_ramp)
            span = self.radius - r0
            r, dr, ddr = r0 + span * s, span * ds / self.radius_ramp, span * dds / self.radius_ramp**2
        else:
            r, dr, ddr = np.full_like(t, self.radius), np.zeros_like(t), np.zeros_like(t)
        radial = np.stack([np.cos(theta), np.sin(theta)], axis=-1)
        tangent = np.stack([-np.sin(theta), np.cos(theta)], axis=-1)
        p = np.asarray(self.centre) + r[..., None] * radial
        v = dr[..., None] * radial + (r * w)[..., None] * tangent
        a = (ddr - r * w * w)[..., None] * radial + (r * dw + 2 * dr * w)[..., None] * tangent
        return p, v, a


@dataclass(frozen=True)
class FigureEight(Path):
    """p = centre + (A sin theta, A/2 sin 2 theta), theta ramped like :class:`PolarPath`."""

    size: float
    period: float
    centre: tuple[float, float] = (0.0, 0.0)
    ramp: float = 1.0
    name: str = "figure-eight"

    @property
    def horizon(self) -> float:
        return self.ramp + self.period

    def sample(self, t):
        if np.ndim(t) == 0:
            rate = 2 * math.pi / self.period
            if self.ramp > 0:
                integral, s, ds, _ = _smoothstep_scalar(float(t) / self.ramp)
                theta, w, dw = rate * self.ramp * integral, rate * s, rate * ds / self.ramp
            else:
                theta, w, dw = rate * max(float(t), 0.0), rate, 0.0
            a_ = self.size
            s1, c1, s2, c2 = math.sin(theta), math.cos(theta), math.sin(2 * theta), math.cos(2 * theta)
            return (
                np.array([self.centre[0] + a_ * s1, self.centre[1] + 0.5 * a_ * s2]),
                np.array([a_ * c1 * w, a_ * c2 * w]),
                np.array([-a_ * s1 * w * w + a_ * c1 * dw, -2 * a_ * s2 * w * w + a_ * c2 * dw]),
            )
        t = np.asarray(t, dtype=float)
        theta, w, dw = _ramped_angle(t, 2 * np.pi / self.period, self.ramp)
        a_ = self.size
        p = np.stack([a_ * np.sin(theta), 0.5 * a_ * np.sin(2 * theta)], axis=-1) + np.asarray(self.centre)
        d1 = np.stack([a_ * np.cos(theta), a_ * np.cos(2 * theta)], axis=-1)
        d2 = np.stack([-a_ * np.sin(theta), -2 * a_ * np.sin(2 * theta)], axis=-1)
        v = d1 * w[..., None]
        acc = d2 * (w * w)[..., None] + d1 * dw[..., None]
        return p, v, acc


def circle(radius: float = 0.03, period: float = 3.0, centre=(0.0, 0.0), ramp: float = 1.0) -> PolarPath:
    """Circle of ``radius`` (m) about ``centre`` at ``period`` (s), starting at rest at angle 0.

    The angular rate ramps up smoothly over ``ramp`` seconds.
    """
    if radius <= 0 or period <= 0:
        raise MagmanError(f"circle radius = {radius}, period = {period}: both must be > 0")
    return PolarPath(float(radius), float(period), tuple(map(float, centre)), float(ramp))


def figure_eight(size: float = 0.035, period: float = 4.0, centre=(0.0, 0.0), ramp: float = 1.0) -> FigureEight:
    """Figure eight of half-width ``size`` (m) and period ``period`` (s), starting at ``centre``.

    The rate ramps up smoothly over ``ramp`` seconds.
    """
    if size <= 0 or period <= 0:
        raise MagmanError(f"figure eight size = {size}, period = {period}: both must be > 0")
    return FigureEight(float(size), float(period), tuple(map(float, centre)), float(ramp))


def orbit_period(platform, radius: float, ball_index: int = 0) -> float:
    """Period of the free circular orbit at ``radius`` on the rim: v^2 = g rho tan(alpha)/(1 + k).

    Ball ``ball_index`` of ``platform``.
    """
    surface = SurfaceModel.from_platform(platform, ball_index)
    slope = float(surface.profile.slope(radius))
    if radius <= surface.flat_radius or slope <= 0 or radius >= surface.profile.rho_max:
        raise MagmanError(
            f"orbit radius = {1e3 * radius:.1f} mm: must lie on the rim, between "
            f"{1e3 * surface.flat_radius:.1f} and {1e3 * surface.profile.rho_max:.1f} mm"
        )
    speed = np.sqrt(surface.gravity * radius * slope * surface.mass / surface.inertance)
    return float(2 * np.pi * radius / speed)


def rim_path(
    platform,
    radius: float = 0.055,
    speed_factor: float = 1.5,
    start_radius: float = 0.03,
    ramp: float = 2.0,
    radius_ramp: float = 2.0,
    ball_index: int = 0,
) -> PolarPath:
    """A circle at ``start_radius`` on the flat that spirals out to an orbit at ``radius`` on the rim.

    The angular rate first reaches the orbit's (over ``ramp`` s, still on the flat), then the
    radius grows (over ``radius_ramp`` s). The orbit runs ``speed_factor`` times faster than the
    free orbit (v^2 = g rho tan(alpha) / (1 + k)), so there the coils pull inwards (the only way
    they can pull on the rim) and the slope does part of the turning. Slower or wider orbits need
    outward or forward force beyond the outer coils that the array cannot give:
    :func:`check_reachable` rejects them (e.g. the free orbit at 58 mm misses 12 mN).
    Ball ``ball_index`` of ``platform`` sets the orbit's speed.
    """
    if speed_factor <= 0:
        raise MagmanError(f"speed_factor = {speed_factor}: must be > 0")
    return PolarPath(
        float(radius),
        orbit_period(platform, radius, ball_index) / float(speed_factor),
        ramp=float(ramp),
        start_radius=float(start_radius),
        radius_ramp=float(radius_ramp),
        radius_delay=float(ramp),
        name="rim",
    )


@dataclass(frozen=True)
class Reachability:
    """Outcome of :func:`check_reachable`: the worst sample and its numbers.

    ``usages[i]`` is the fraction of the coils' force set sample i needs (inf if no scale of it
    holds the force), ``deficits[i]`` the force (N) that ``headroom`` times that set misses.
    """

    ok: bool
    usage: float
    deficit: float
    time: float
    position: Array
    required: Array
    times: Array
    usages: Array
    deficits: Array

    def describe(self) -> str:
        x, y = 1e3 * self.position
        fx, fy = self.required
        share = "more than all" if not np.isfinite(self.usage) else f"{100 * self.usage:.0f} %"
        return (
            f"at t = {self.time:.2f} s, p = ({x:.1f}, {y:.1f}) mm the path needs F = ({fx:.3f}, {fy:.3f}) N, "
            f"{share} of what the coils can give in that direction ({1e3 * self.deficit:.1f} mN short)"
        )


def _generators(coils: CoilModel, positions: Array, heights: Array | None, exclusion_radius: float) -> Array:
    """Coil generators g_k = w_max G(p)[:, k], (N, 2, K), zero for coils nearer than the exclusion radius."""
    h = None if heights is None else np.asarray(heights, dtype=float).reshape(-1, 1)
    g = coils.force_matrix(positions[:, None, :], h)[:, 0] * coils.w_max
    distance = np.linalg.norm(positions[:, None, :] - coils.positions[None], axis=-1)
    return g * (distance >= exclusion_radius)[:, None, :]


def force_usage(coils: CoilModel, positions: ArrayLike, forces: ArrayLike, heights: ArrayLike | None = None,
                exclusion_radius: float = 0.0) -> tuple[Array, Array]:
    """How much of the achievable force set each force needs, and by how much it misses it.

    Z(p) = {G(p) w : 0 <= w <= w_max} is a zonotope (a convex polygon in 2-D): its edges are
    translates of the generators g_k, its facet normals d_k are perpendicular to them and its
    support function is h(d) = sum_k max(0, d.g_k).

    Parameters
    ----------
    coils : CoilModel
        The force law (one ball).
    positions, forces : array_like (N, 2)
        Ball centres (m) and the wanted horizontal forces (N).
    heights : array_like (N,), optional
        Centre heights above the coil plane (m); default the flat's d.
    exclusion_radius : float
        Coils nearer than this to the ball are left out (m).

    Returns
    -------
    usage : ndarray (N,)
        min s >= 0 with F in s Z(p) (max over facets of d.F / h(d)); inf if no scale suffices
        (the force points where no coil pulls).
    deficit : ndarray (N,)
        Distance (N) from F to Z(p): 0 inside, else the norm of the part the coils cannot give.
    """
    p = np.atleast_2d(np.asarray(positions, dtype=float))
    f = np.atleast_2d(np.asarray(forces, dtype=float))
    g = _generators(coils, p, heights, exclusion_radius)  # (N, 2, K)
    length = np.linalg.norm(g, axis=1)  # (N, K)
    present = length > 0
    normals = np.stack([-g[:, 1], g[:, 0]], axis=-1) / np.maximum(length, 1e-300)[..., None]  # (N, K, 2)
    normals = np.concatenate([normals, -normals], axis=1)  # (N, 2K, 2)
    valid = np.concatenate([present, present], axis=1)
    projections = np.einsum("nmi,nik->nmk", normals, g)  # (N, 2K, K): d_m . g_k
    support = np.clip(projections, 0.0, None).sum(axis=-1)  # (N, 2K)
    demand = np.einsum("nmi,ni->nm", normals, f)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(support > 1e-12, demand / support, np.where(demand > 1e-12, np.inf, 0.0))
    ratio = np.where(valid, ratio, -np.inf)
    usage = np.maximum(np.max(ratio, axis=1), 0.0)
    usage = np.where(np.any(valid, axis=1), usage, np.where(np.linalg.norm(f, axis=1) > 0, np.inf, 0.0))
    # Facet m (normal d_m, perpendicular to generator k = m mod K) is the segment
    # start + t g_k, start = sum of the generators strictly on d_m's side.
    k_of_m = np.concatenate([np.arange(g.shape[2])] * 2)
    side = projections > 1e-15 * np.max(length, initial=1.0)
    side[:, np.arange(side.shape[1]), k_of_m] = False
    start = np.einsum("nmk,nik->nmi", side.astype(float), g)  # (N, 2K, 2)
    edge = np.swapaxes(g, 1, 2)[:, k_of_m]  # (N, 2K, 2)
    rel = f[:, None, :] - start
    t = np.clip(np.einsum("nmi,nmi->nm", rel, edge) / np.maximum(np.einsum("nmi,nmi->nm", edge, edge), 1e-300), 0, 1)
    gap = np.linalg.norm(rel - t[..., None] * edge, axis=-1)
    gap = np.where(valid, gap, np.inf)
    inside = np.all(np.where(valid, demand <= support + 1e-15, True), axis=1)
    nearest = np.min(gap, axis=1)
    nearest = np.where(np.any(valid, axis=1), nearest, np.linalg.norm(f, axis=1))
    return usage, np.where(inside, 0.0, nearest)


def required_force(surface: SurfaceModel, path: Path, times: ArrayLike, drag: float = 0.0) -> tuple[Array, Array]:
    """(positions, forces) (N, 2): the horizontal force the path needs at each time."""
    p, v, a = path.sample(np.asarray(times, dtype=float))
    return p, surface.force_for(p, v, a) + drag * v


def check_reachable(
    platform,
    path: Path,
    *,
    duration: float | None = None,
    rate: float = 200.0,
    headroom: float = 0.8,
    tolerance: float = 0.005,
    exclusion_radius: float | None = None,
    drag: float | None = None,
    ball_index: int = 0,
    raise_error: bool = True,
) -> Reachability:
    """Check before start that the coils can drive the ball along ``path`` (on the nominal model).

    Parameters
    ----------
    platform : magman.config.Platform
        Coils, ball and surface.
    path : Path
        The planned path.
    duration : float, optional
        Time span to check (s); default ``path.horizon``.
    rate : float
        Samples per second.
    headroom : float
        Share of the coils' force set the path may use (the rest is left for feedback); 0.8.
    tolerance : float
        Force (N) the path may miss at a sample (default 5 mN): near a coil or on the rim some
        directions are out of reach by a hair (e.g. outward at x beyond the outer coil column),
        which feedback absorbs.
    exclusion_radius : float, optional
        Coils nearer than this to the ball are not counted; default 0 (the array's full force;
        pass the coil radius r_c to match the allocator's one-ball exclusion).
    drag : float, optional
        Drag b (kg/s) to overcome; default the platform's nominal plant.viscous_drag.
    ball_index : int
        Ball of the platform.
    raise_error : bool
        Raise :class:`MagmanError` naming the worst point if the path is not reachable.
    """
    surface = SurfaceModel.from_platform(platform, ball_index)
    coils = CoilModel.from_platform(platform.with_ball_count(ball_index + 1))
    span = path.horizon if duration is None else float(duration)
    times = np.linspace(0.0, span, max(int(span * rate), 2) + 1)
    drag = platform.plant.viscous_drag if drag is None else float(drag)
    positions, forces = required_force(surface, path, times, drag)
    rho = np.hypot(positions[:, 0], positions[:, 1])
    outside = rho > surface.profile.rho_max
    if np.any(outside):
        k = int(np.argmax(outside))
        x, y = 1e3 * positions[k]
        raise MagmanError(
            f"path {getattr(path, 'name', '')!s} leaves the surface at t = {times[k]:.2f} s, p = ({x:.1f}, {y:.1f}) mm "
            f"(rho = {1e3 * rho[k]:.1f} mm > edge {1e3 * surface.profile.rho_max:.1f} mm)"
        )
    heights = platform.coils.height + surface.height(positions)
    exclusion = 0.0 if exclusion_radius is None else float(exclusion_radius)
    usage, deficit = force_usage(_single_ball(coils, ball_index), positions, forces / headroom, heights, exclusion)
    usage, deficit = usage * headroom, deficit * headroom
    worst = int(np.argmax(deficit)) if np.max(deficit) > tolerance else int(np.argmax(usage))
    result = Reachability(
        ok=bool(deficit[worst] <= tolerance),
        usage=float(usage[worst]),
        deficit=float(deficit[worst]),
        time=float(times[worst]),
        position=positions[worst],
        required=forces[worst],
        times=times,
        usages=usage,
        deficits=deficit,
    )
    if raise_error and not result.ok:
        raise MagmanError(
            f"path {getattr(path, 'name', '')!s} is not reachable: {result.describe()} "
            f"(allowed: {100 * headroom:.0f} % of the coils' force, {1e3 * tolerance:.0f} mN short)"
        )
    return result


def _single_ball(coils: CoilModel, ball_index: int) -> CoilModel:
    return CoilModel(coils.positions, coils.height, coils.scale[ball_index : ball_index + 1], coils.coefficients,
                     coils.i_max)


class TrajectoryTracker:
    """Follow a :class:`Path` with feed-forward of the required force plus a PID per axis.

    Parameters
    ----------
    platform : magman.config.Platform
        Ball, surface, coils, control rate.
    path : Path
        Reference; time 0 of the path is ``start_time``.
    gains : PIDGains, optional
        Per-axis feedback; default :meth:`PIDGains.tracking` (10 rad/s, damping 0.8).
    check : bool
        Run :func:`check_reachable` now (raises MagmanError if the path cannot be followed).
    headroom : float
        Usage accepted by the check.
    drag : float, optional
        Drag b (kg/s) fed forward; default the platform's nominal.
    start_time : float
        Time (s) at which the path starts.
    period : float, optional
        Control period (s).
    force_limit : float, optional
        Limit of |F| (N); default None (the allocator saturates).
    ball_index : int
        Ball of the platform.
    """

    def __init__(
        self,
        platform,
        path: Path,
        *,
        gains: PIDGains | None = None,
        check: bool = True,
        headroom: float = 0.8,
        drag: float | None = None,
        start_time: float = 0.0,
        period: float | None = None,
        force_limit: float | None = None,
        ball_index: int = 0,
    ):
        self.path = path
        self.period = control_period(platform, period)
        self.surface = SurfaceModel.from_platform(platform, ball_index)
        self.gains = gains or PIDGains.tracking(platform, ball_index)
        self.pid = self.gains.make(self.period)
        self.drag = platform.plant.viscous_drag if drag is None else float(drag)
        self.start_time = float(start_time)
        self.force_limit = force_limit
        self.reachability = (
            check_reachable(platform, path, headroom=headroom, drag=self.drag, ball_index=ball_index) if check else None
        )

    def reset(self) -> None:
        self.pid.reset()

    def reference(self, t: float) -> tuple[Array, Array, Array]:
        """(p_ref, v_ref, a_ref) at time t."""
        return self.path.sample(t - self.start_time)

    def update(self, t: float, position: ArrayLike, velocity: ArrayLike) -> Array:
        p = np.asarray(position, dtype=float)
        v = np.asarray(velocity, dtype=float)
        p_ref, v_ref, a_ref = self.reference(t)
        surface = self.surface
        feedforward = surface.force_for(p_ref, v_ref, a_ref) - surface.gravity_force(p_ref) + surface.gravity_force(p)
        feedforward = feedforward + self.drag * v_ref
        feedback = np.asarray(self.pid.update(p_ref - p, v_ref - v), dtype=float)
        return limit_norm(feedforward + feedback, self.force_limit)
