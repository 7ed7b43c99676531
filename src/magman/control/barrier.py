"""Collision avoidance of several balls: an exponential control-barrier constraint per pair.

For balls i, j with centres p_i, p_j (horizontal chart) define the barrier

    h_ij = |p_i - p_j|^2 - d_min^2            (h >= 0: the pair keeps its distance)
    hdot = 2 dp . dv
    hddot = 2 |dv|^2 + 2 dp . (a_i - a_j)

with dp = p_i - p_j, dv = v_i - v_j. The acceleration of a rolling ball on the flat is
a_i = alpha_i (F_i + D_i) with alpha_i = 1 / ((1 + k) m_i) = 5 / (7 m_i), F_i the coil force and
D_i the forces the controller knows of but does not choose (viscous drag -b v_i, gravity along
the rim, the mutual attraction of close balls). Requiring the second-order (exponential) CBF
condition

    hddot + 2 lam hdot + lam^2 h >= 0

makes h(t) >= 0 forward invariant whenever it holds (the error dynamics of h are those of a
critically damped (s + lam)^2 system). It is linear in the coil forces:

    2 dp . (alpha_i F_i - alpha_j F_j)
        >= -2 |dv|^2 - 2 dp . (alpha_i D_i - alpha_j D_j) - 2 lam hdot - lam^2 h

which is one row of the allocation's ``LinearForceConstraints`` on the stacked forces
[F0x, F0y, F1x, F1y, ...]. The allocation QP takes the rows as *soft* constraints with a large
slack weight: it never becomes infeasible, and it gives up the nominal task (the desired forces)
long before it gives up distance, so a nominal controller cannot talk it out of keeping apart.

The camera delay and the finite control rate make the estimate late by a few milliseconds, so
``d_min`` should carry a margin over the contact distance r_i + r_j (default: 6 mm).
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from magman.geometry.profiles import centre_profile
from magman.packing import PackedLayout, field1, field2

Array = NDArray[np.float64]

GRAVITY = 9.81


#: The barrier's scalars: the drag b (kg/s) and the pair attraction (peak force at contact, N, and
#: decay length, m) it knows of, the step of the slope tables over rho, whether the rim's gravity
#: counts (1 or 0), and the barrier rate lam (1/s).
BARRIER = PackedLayout("pair barrier parameters", drag=(), attraction=(), attraction_range=(), rho_step=(),
                       gravity=(), rate=())
_DRAG, _ATTRACTION, _ATTRACTION_RANGE = map(BARRIER.offset, ("drag", "attraction", "attraction_range"))
_RHO_STEP, _GRAVITY_ON, _RATE = map(BARRIER.offset, ("rho_step", "gravity", "rate"))


def barrier_layout(ball_count: int, slope_samples: int) -> PackedLayout:
    """The arena of a :class:`PairBarrier`: its scalars, per ball m and alpha, per pair the contact and
    least distances, per ball its z'(rho) table, then the rows it builds (``matrix`` (P, 2B), ``lower``
    and ``h`` (P,)) and the known forces ``known`` (B, 2).

    Pairs (i, j), i < j, are in row-major order (:func:`pair_indices`).
    """
    b = int(ball_count)
    pairs = b * (b - 1) // 2
    return PackedLayout("pair barrier", parameters=BARRIER.size, mass=b, alpha=b, contact=pairs, d_min=pairs,
                        slopes=(b, slope_samples), matrix=(pairs, 2 * b), lower=pairs, h=pairs, known=(b, 2))


# Field numbers (rows of a layout's table), the same in every barrier's arena.
_LAYOUT = barrier_layout(2, 2)
_F_PARAMETERS, _F_MASS, _F_ALPHA, _F_CONTACT = map(_LAYOUT.index, ("parameters", "mass", "alpha", "contact"))
_F_D_MIN, _F_SLOPES, _F_MATRIX, _F_LOWER = map(_LAYOUT.index, ("d_min", "slopes", "matrix", "lower"))
_F_H, _F_KNOWN = _LAYOUT.index("h"), _LAYOUT.index("known")


@numba.njit(cache=True)
def _barrier_kernel(arena, table, p, v):
    """Rows of :meth:`PairBarrier.rows` and the known forces into ``arena``, as scalar loops (no temporaries).

    ``arena`` is laid out by a :func:`barrier_layout`, ``table`` is its table; ``p``, ``v`` (B, 2).
    """
    parameters = field1(arena, table, _F_PARAMETERS)
    mass, alpha = field1(arena, table, _F_MASS), field1(arena, table, _F_ALPHA)
    contact, d_min = field1(arena, table, _F_CONTACT), field1(arena, table, _F_D_MIN)
    slope_table, known = field2(arena, table, _F_SLOPES), field2(arena, table, _F_KNOWN)
    matrix, lower, h = field2(arena, table, _F_MATRIX), field1(arena, table, _F_LOWER), field1(arena, table, _F_H)
    drag, attraction, attraction_range = parameters[_DRAG], parameters[_ATTRACTION], parameters[_ATTRACTION_RANGE]
    rho_step, gravity_on = parameters[_RHO_STEP], parameters[_GRAVITY_ON] != 0.0
    B = p.shape[0]
    n_tab = slope_table.shape[1]
    for b in range(B):
        known[b, 0] = -drag * v[b, 0]
        known[b, 1] = -drag * v[b, 1]
        if gravity_on:
            rho = np.sqrt(p[b, 0] ** 2 + p[b, 1] ** 2)
            f = rho / rho_step
            if f >= n_tab - 1:
                zp = slope_table[b, n_tab - 1]
            else:
                i = int(f)
                w = f - i
                zp = (1.0 - w) * slope_table[b, i] + w * slope_table[b, i + 1]
            if rho > 1e-12:
                gx = zp * p[b, 0] / rho
                gy = zp * p[b, 1] / rho
                pull = mass[b] * GRAVITY / (1.0 + gx * gx + gy * gy)
                known[b, 0] -= pull * gx
                known[b, 1] -= pull * gy
    k = 0
    for i in range(B):
        for j in range(i + 1, B):
            dx = p[i, 0] - p[j, 0]
            dy = p[i, 1] - p[j, 1]
            dist = np.sqrt(dx * dx + dy * dy)
            gap = max(dist - contact[k], 0.0)
            magnitude = attraction * np.exp(-gap / attraction_range)
            ux = dx / max(dist, 1e-9)
            uy = dy / max(dist, 1e-9)
            known[i, 0] -= magnitude * ux
            known[i, 1] -= magnitude * uy
            known[j, 0] += magnitude * ux
            known[j, 1] += magnitude * uy
            k += 1
    lam = parameters[_RATE]
    k = 0
    for i in range(B):
        for j in range(i + 1, B):
            dx = p[i, 0] - p[j, 0]
            dy = p[i, 1] - p[j, 1]
            dvx = v[i, 0] - v[j, 0]
            dvy = v[i, 1] - v[j, 1]
            hk = dx * dx + dy * dy - d_min[k] ** 2
            hdot = 2.0 * (dx * dvx + dy * dvy)
            rel = (dx * (alpha[i] * known[i, 0] - alpha[j] * known[j, 0])
                   + dy * (alpha[i] * known[i, 1] - alpha[j] * known[j, 1]))
            h[k] = hk
            lower[k] = -2.0 * (dvx * dvx + dvy * dvy) - 2.0 * rel - 2.0 * lam * hdot - lam * lam * hk
            for c in range(matrix.shape[1]):
                matrix[k, c] = 0.0
            matrix[k, 2 * i] = 2.0 * alpha[i] * dx
            matrix[k, 2 * i + 1] = 2.0 * alpha[i] * dy
            matrix[k, 2 * j] = -2.0 * alpha[j] * dx
            matrix[k, 2 * j + 1] = -2.0 * alpha[j] * dy
            k += 1


@numba.njit(cache=True)
def _rows_violated(matrix, lower, produced):
    """Whether the stacked forces ``produced`` violate any row: matrix @ produced < lower."""
    for k in range(matrix.shape[0]):
        total = 0.0
        for c in range(matrix.shape[1]):
            total += matrix[k, c] * produced[c]
        if total < lower[k]:
            return True
    return False


def pair_indices(ball_count: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Indices (i, j), i < j, of every pair of ``ball_count`` balls, in row-major order."""
    i, j = np.triu_indices(ball_count, k=1)
    return i.astype(np.intp), j.astype(np.intp)


def _parameter(name: str, doc: str) -> property:
    """A float attribute kept in the barrier's arena (field ``parameters``, entry ``name``)."""

    def get(self) -> float:
        return float(getattr(self._parameters, name))

    def set_(self, value: float) -> None:
        getattr(self._parameters, name)[()] = float(value)

    return property(get, set_, doc=doc)


class PairBarrier:
    """Builds the exponential-CBF rows for every pair of balls, vectorized over pairs.

    Parameters
    ----------
    platform
        The controller's (nominal) platform; ball count, masses, radii, inertia factors and the
        plant's drag / attraction model come from it.
    ball_count
        Number of balls B (>= 2).
    margin
        Extra distance over contact (m): d_min = r_i + r_j + margin.
    rate
        lam of the critically damped barrier dynamics (1/s). Larger allows closer, faster
        approaches; smaller reacts earlier and needs less force.
    slack_weight
        Weight of the slack of the soft constraint in the allocation QP
        (:class:`magman.actuation.LinearForceConstraints`).
    drag
        Viscous drag b (kg/s) the controller assumes; default ``platform.plant.viscous_drag``.
    include_gravity
        Add the tangential gravity of the rim to the known accelerations.
    """

    def __init__(
        self,
        platform,
        ball_count: int,
        *,
        margin: float = 0.006,
        rate: float = 5.0,
        slack_weight: float = 1e3,
        drag: float | None = None,
        include_gravity: bool = True,
    ) -> None:
        if ball_count < 2:
            raise ValueError(f"ball_count = {ball_count}: a pair barrier needs at least 2 balls")
        platform = platform.with_ball_count(ball_count)
        balls = platform.balls
        self.ball_count = ball_count
        self.slack_weight = float(slack_weight)
        self.radius = np.array([b.radius for b in balls])
        self.first, self.second = pair_indices(ball_count)
        # z'(rho) of each ball's centre surface, tabulated (the hot path interpolates).
        self._rho_table = np.linspace(0.0, 0.2, 2001)
        slopes = np.stack([
            centre_profile(platform.surface, float(r)).slope(
                np.minimum(self._rho_table, centre_profile(platform.surface, float(r)).rho_max))
            for r in self.radius
        ])
        # Everything the compiled kernel reads and writes lives in one arena (barrier_layout); the
        # arrays below are views of it, and the scalar attributes (rate, drag, ...) write into it.
        self.layout = barrier_layout(ball_count, self._rho_table.size)
        """Fields of the barrier's arena (:func:`barrier_layout`)."""
        self.arena, views = self.layout.new()
        self._kernel_table = np.array(self.layout.table)  # writable: read-only arrays dispatch more slowly
        self._parameters = BARRIER.views(views.parameters)
        self.rate = rate
        self.drag = platform.plant.viscous_drag if drag is None else drag
        self.attraction = platform.plant.attraction
        self.attraction_range = platform.plant.attraction_range
        self._parameters.rho_step[()] = float(self._rho_table[1])
        self.include_gravity = include_gravity
        self.mass, self.alpha = views.mass, views.alpha
        self.mass[:] = [b.mass for b in balls]
        self.alpha[:] = 1.0 / ((1.0 + np.array([b.inertia_factor for b in balls])) * self.mass)
        self.contact_distance, self.d_min = views.contact, views.d_min
        self.contact_distance[:] = self.radius[self.first] + self.radius[self.second]
        self.d_min[:] = self.contact_distance + margin
        views.slopes[:] = slopes
        self._slope_table = views.slopes
        self._matrix, self._lower, self._h, self._known = views.matrix, views.lower, views.h, views.known
        self._outputs = slice(self.layout.offset("matrix"), self.layout.size)  # the last fields: what the kernel builds

    rate = _parameter("rate", "lam of the barrier dynamics (1/s).")
    drag = _parameter("drag", "Viscous drag b (kg/s) the barrier assumes.")
    attraction = _parameter("attraction", "Peak attraction of a pair at contact (N).")
    attraction_range = _parameter("attraction_range", "Decay length of the pair attraction (m).")

    @property
    def include_gravity(self) -> bool:
        """Whether the tangential gravity of the rim counts among the known forces."""
        return bool(self._parameters.gravity)

    @include_gravity.setter
    def include_gravity(self, value: bool) -> None:
        self._parameters.gravity[()] = 1.0 if value else 0.0

    @property
    def pair_count(self) -> int:
        return self.first.shape[0]

    def update(self, positions: ArrayLike, velocities: ArrayLike) -> None:
        """Build every pair's row for the current estimates into the kept buffers (hot path)."""
        p = np.ascontiguousarray(positions, dtype=np.float64).reshape(self.ball_count, 2)
        v = np.ascontiguousarray(velocities, dtype=np.float64).reshape(self.ball_count, 2)
        _barrier_kernel(self.arena, self._kernel_table, p, v)

    def violated_by(self, forces: ArrayLike) -> bool:
        """Whether forces (B, 2) violate any row built by the last :meth:`update`."""
        return bool(_rows_violated(self._matrix, self._lower,
                                   np.ascontiguousarray(forces, dtype=np.float64).reshape(-1)))

    def violated(self, positions: ArrayLike, velocities: ArrayLike, forces: ArrayLike) -> bool:
        """:meth:`update`, then :meth:`violated_by`; the rows are kept for :meth:`last_constraints`."""
        self.update(positions, velocities)
        return self.violated_by(forces)

    def last_constraints(self):
        """The soft ``LinearForceConstraints`` of the rows the last :meth:`violated` call built."""
        from magman.actuation import LinearForceConstraints

        return LinearForceConstraints(matrix=self._matrix.copy(), lower=self._lower.copy(), soft=True,
                                      slack_weight=self.slack_weight)

    def _evaluate(self, positions: ArrayLike, velocities: ArrayLike) -> tuple[Array, Array, Array, Array]:
        p = np.ascontiguousarray(positions, dtype=float).reshape(self.ball_count, 2)
        v = np.ascontiguousarray(velocities, dtype=float).reshape(self.ball_count, 2)
        # Fresh rows in new arrays; the rows kept for last_constraints() are put back afterwards.
        outputs = self._outputs
        kept = self.arena[outputs].copy()
        _barrier_kernel(self.arena, self._kernel_table, p, v)
        matrix, lower, h, known = self._matrix.copy(), self._lower.copy(), self._h.copy(), self._known.copy()
        self.arena[outputs] = kept
        return matrix, lower, h, known

    def known_forces(self, positions: ArrayLike, velocities: ArrayLike) -> Array:
        """D_i (B, 2): drag, rim gravity and pair attraction that act besides the coil force.

        Gravity along the rim is -m g grad z / (1 + |grad z|^2) (the chart's tangential part);
        the attraction pulls each ball of a pair toward the other with a force that decays
        exponentially with the gap, peak ``platform.plant.attraction`` at contact.
        """
        return self._evaluate(positions, velocities)[3]

    def rows(self, positions: ArrayLike, velocities: ArrayLike) -> tuple[Array, Array, Array]:
        """(matrix (P, 2B), lower (P,), h (P,)): matrix @ F_stacked >= lower, one row per pair."""
        matrix, lower, h, _ = self._evaluate(positions, velocities)
        return matrix, lower, h

    def constraints(self, positions: ArrayLike, velocities: ArrayLike):
        """The allocation's ``LinearForceConstraints`` (soft) for the current estimates."""
        from magman.actuation import LinearForceConstraints

        matrix, lower, _ = self.rows(positions, velocities)
        return LinearForceConstraints(matrix=matrix, lower=lower, soft=True, slack_weight=self.slack_weight)

    def distances(self, positions: ArrayLike) -> Array:
        """Centre distance of every pair (P,)."""
        p = np.asarray(positions, dtype=float)
        return np.sqrt(np.sum((p[self.first] - p[self.second]) ** 2, axis=-1))
