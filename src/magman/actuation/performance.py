"""Platform performance: the speed a ball gains from rest over an optimally excited array (thesis §2.3).

The thesis (eqs. 2.4-2.5) sizes the surface from "the maximum velocity which the initially
motionless ball can gain during one transition over optimally activated array. Only coils
contributing positively to the ball's acceleration were activated at every moment": 0.75 m/s for
the 110 g ball, and from it the height that speed climbs, h = (1 + k) v^2 / (2 g) = 40 mm.

Here the same experiment is simulated with the coil model of :mod:`magman.actuation.coils` on the
flat (z = d): the ball starts at rest at the edge of the flat disc on a straight path through the
array; a coil is fully on (w = w_max) while the ball approaches it (its pull has a positive
component along the path direction e, i.e. the coil is ahead: (c_k - p) . e > 0) and off once the
ball has passed it. The motion on the flat is

    p'' = F(p) / ((1 + k) m)          (= (5/7) F / m for a homogeneous ball, physics.md §6)

integrated with ``scipy.integrate.solve_ivp`` (DOP853, an event at each coil's passing point, where
its switching makes the force jump) until the ball reaches the opposite edge of the flat. All coils
are behind it by then, so that is the speed it climbs the rim with.

Second formulation (a check): the coil force is the gradient of U_k = (c w / 4) / (|p - c_k|^2 + z^2)^2,
so on a straight path the kinetic energy at the exit is the sum over the coils of
U_k(start) - U_k(switch-off point): :attr:`PassResult.energy_speed`. The same sum with the start
moved infinitely far back is the most any start on that path can give (:attr:`PassResult.speed_bound`).

Paths (:data:`PATHS`): ``row`` along the coil row nearest the centre, that row's coils only (the
thesis's "one row"; the pull has no sideways component, the motion stays on the line); ``centre``
along the x axis between the two middle rows, every coil ahead (symmetric pairs: no sideways pull);
``diagonal`` along the array's diagonal, the diagonal's coils only. The best of them is the answer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from magman.geometry.design import climb_height

from .coils import CoilModel

Array = NDArray[np.float64]

PATHS = ("row", "centre", "diagonal")
"""Paths :func:`array_pass` knows."""

THESIS_EXIT_SPEED = 0.75
"""Thesis eq. 2.4 (m/s)."""
THESIS_CLIMB_HEIGHT = 0.040
"""Thesis eq. 2.5 (m)."""

_PASSED = 1e-9  # m: a coil closer than this ahead of the ball along the path counts as passed


@dataclass(frozen=True)
class PassResult:
    """One pass of a ball from rest over the array, along one path.

    Speeds in m/s, lengths in m, times in s. ``times``, ``positions`` (N, 2), ``speeds`` sample
    the trajectory; ``coil_on`` (N, K) says which coils were on at each sample.
    """

    path: str
    description: str
    start: Array
    direction: Array
    coils: tuple[int, ...]
    exit_speed: float
    energy_speed: float
    speed_bound: float
    climb_height: float
    duration: float
    lateral_deviation: float
    peak_force: float
    times: Array = field(repr=False)
    positions: Array = field(repr=False)
    speeds: Array = field(repr=False)
    coil_on: NDArray[np.bool_] = field(repr=False)

    def summary(self) -> dict:
        """The scalar figures, for tables and JSON."""
        return {
            "path": self.path,
            "description": self.description,
            "start": self.start.tolist(),
            "direction": self.direction.tolist(),
            "coils": list(self.coils),
            "exit_speed": self.exit_speed,
            "energy_speed": self.energy_speed,
            "speed_bound": self.speed_bound,
            "climb_height": self.climb_height,
            "duration": self.duration,
            "lateral_deviation": self.lateral_deviation,
            "peak_force": self.peak_force,
        }


def _path_geometry(platform, path: str) -> tuple[Array, Array, np.ndarray, str]:
    """Start point (on the flat's edge), unit direction, candidate coil indices, description."""
    positions = np.asarray(platform.coil_positions)
    radius = platform.surface.flat_radius
    if path == "row":
        ys = np.unique(np.round(positions[:, 1], 12))
        y_row = float(ys[np.argmin(np.abs(ys))])  # the row nearest the centre (ties: the lower one)
        direction = np.array([1.0, 0.0])
        start = np.array([-math.sqrt(max(radius**2 - y_row**2, 0.0)), y_row])
        candidates = np.flatnonzero(np.isclose(positions[:, 1], y_row, atol=1e-12))
        text = f"along the coil row y = {y_row * 1000:.1f} mm, that row's coils"
    elif path == "centre":
        direction = np.array([1.0, 0.0])
        start = np.array([-radius, 0.0])
        candidates = np.arange(positions.shape[0])
        text = "along the x axis between the middle rows, every coil ahead"
    elif path == "diagonal":
        direction = np.array([1.0, 1.0]) / math.sqrt(2.0)
        start = -radius * direction
        offset = positions[:, 0] - positions[:, 1]
        candidates = np.flatnonzero(np.isclose(offset, 0.0, atol=1e-12))
        text = "along the array diagonal, the diagonal's coils"
    else:
        raise ValueError(f"path = {path!r}: must be one of {', '.join(PATHS)}")
    return start, direction, candidates, text


def array_pass(platform, path: str = "row", ball: int = 0, samples_per_segment: int = 50) -> PassResult:
    """Simulate one pass from rest over the optimally excited array along ``path`` (see module doc)."""
    model = CoilModel.from_platform(platform)
    spec = platform.balls[ball]
    mass_factor = (1.0 + spec.inertia_factor) * spec.mass
    start, direction, candidates, text = _path_geometry(platform, path)
    radius = platform.surface.flat_radius
    coil_xy = model.positions
    w_max = model.w_max
    scale = float(model.scale[ball])
    z2 = model.height**2

    def ahead(p: Array) -> NDArray[np.bool_]:
        # Coils level with the ball (several pass at once, the event stops on one) count as passed.
        on = np.zeros(coil_xy.shape[0], dtype=bool)
        on[candidates] = (coil_xy[candidates] - p) @ direction > _PASSED
        return on

    def force(p: Array, on: NDArray[np.bool_]) -> Array:
        rel = p - coil_xy[on]
        denominator = (np.einsum("ki,ki->k", rel, rel) + z2) ** 3
        return scale * w_max * (rel / denominator[:, None]).sum(axis=0)

    state = np.concatenate([start, [0.0, 0.0]])
    t0 = 0.0
    on = ahead(start)
    times, points, speeds, masks = [], [], [], []
    peak = 0.0
    for _ in range(coil_xy.shape[0] + 1):
        active = np.flatnonzero(on)

        def rhs(_t, y, on=on):
            a = force(y[:2], on) / mass_factor
            return np.array([y[2], y[3], a[0], a[1]])

        events = []
        for k in active:  # coil k is passed: its pull would turn backwards, it switches off
            def passed(_t, y, k=k):
                return float((coil_xy[k] - y[:2]) @ direction)

            passed.terminal = True
            passed.direction = -1
            events.append(passed)

        def leaves_flat(_t, y):
            return float(np.hypot(y[0], y[1]) - radius) if (y[:2] @ direction) > 0 else -1.0

        leaves_flat.terminal = True
        leaves_flat.direction = 1
        events.append(leaves_flat)
        solution = solve_ivp(
            rhs, (t0, t0 + 10.0), state, method="DOP853", rtol=1e-10, atol=1e-13, events=events, dense_output=True,
        )
        end = solution.t[-1]
        grid = np.linspace(t0, end, samples_per_segment)
        sampled = solution.sol(grid)
        times.append(grid)
        points.append(sampled[:2].T)
        speeds.append(np.hypot(sampled[2], sampled[3]))
        masks.append(np.repeat(on[None, :], grid.size, axis=0))
        if active.size:
            peak = max(peak, max(float(np.linalg.norm(force(q, on))) for q in sampled[:2].T))
        state = solution.y[:, -1].copy()
        t0 = end
        if solution.status != 1 or solution.t_events[-1].size:
            break  # left the flat (or the time limit: a ball that never gets going)
        on = ahead(state[:2])

    times_a = np.concatenate(times)
    positions_a = np.concatenate(points)
    speeds_a = np.concatenate(speeds)
    exit_speed = float(np.hypot(state[2], state[3]))
    normal = np.array([-direction[1], direction[0]])
    lateral = float(np.max(np.abs((positions_a - start) @ normal)))
    on_at_start = ahead(start)
    used = tuple(int(k) for k in candidates if on_at_start[k])
    energy, bound = _energy_balance(model, ball, start, direction, candidates, radius)
    return PassResult(
        path=path,
        description=text,
        start=start,
        direction=direction,
        coils=used,
        exit_speed=exit_speed,
        energy_speed=math.sqrt(2.0 * max(energy, 0.0) / mass_factor),
        speed_bound=math.sqrt(2.0 * max(bound, 0.0) / mass_factor),
        climb_height=float(climb_height(exit_speed, spec.inertia_factor)),
        duration=float(t0),
        lateral_deviation=lateral,
        peak_force=peak,
        times=times_a,
        positions=positions_a,
        speeds=speeds_a,
        coil_on=np.concatenate(masks),
    )


def _energy_balance(model: CoilModel, ball: int, start: Array, direction: Array, candidates, radius: float):
    """Work of the switched coils along the straight path: sum_k U_k(start) - U_k(switch-off point).

    U_k(p) = (c w_max / 4) / (|p - c_k|^2 + z^2)^2 (negative: c < 0). Coil k is on from the start
    until the ball passes its closest point on the line. Returns (work from the given start, work
    from a start infinitely far behind), in J.
    """
    c = float(model.scale[ball]) * model.w_max
    z2 = model.height**2

    def potential(p: Array, k: int) -> float:
        rel = p - model.positions[k]
        return c / 4.0 / (rel @ rel + z2) ** 2

    work = bound = 0.0
    for k in candidates:
        along = float((model.positions[k] - start) @ direction)
        if along <= 0.0:
            continue  # behind the ball at the start: never on
        end = start + along * direction  # the closest point: the coil switches off there
        if np.hypot(*end) > radius:  # the ball leaves the flat before it passes the coil
            end = start + _exit_distance(start, direction, radius) * direction
        work += potential(start, k) - potential(end, k)
        bound += -potential(end, k)
    return work, bound


def _exit_distance(start: Array, direction: Array, radius: float) -> float:
    """Distance along the path from ``start`` to where it leaves the disc of ``radius`` (forward root)."""
    b = float(start @ direction)
    c = float(start @ start) - radius**2
    return -b + math.sqrt(max(b * b - c, 0.0))


def best_pass(platform, ball: int = 0) -> tuple[PassResult, list[PassResult]]:
    """The path with the highest exit speed, and the passes along every path of :data:`PATHS`."""
    passes = [array_pass(platform, path, ball) for path in PATHS]
    return max(passes, key=lambda result: result.exit_speed), passes


def single_coil_profile(platform, distances: Array, ball: int = 0) -> Array:
    """Magnitude of the horizontal force of one fully excited coil at horizontal ``distances`` (N), flat.

    Thesis Fig. 1.2b: |F|(r) = w_max |c| r / (r^2 + d^2)^3, highest at r = d / sqrt(5).
    """
    model = CoilModel.from_platform(platform)
    r = np.asarray(distances, dtype=float)
    isolated = CoilModel(np.zeros((1, 2)), model.height, model.scale[ball : ball + 1], model.coefficients, model.i_max)
    positions = np.stack([r, np.zeros_like(r)], axis=-1)[..., None, :]
    return np.linalg.norm(isolated.force(positions, [isolated.w_max]), axis=-1)[..., 0]
