"""The allocation problem: its public types, its scaling, and the kernels that build and finish it.

The allocation (:mod:`magman.actuation.allocation`, docs/physics.md §4) chooses coil weights w for
desired forces F_des on B balls by a box-constrained QP in G(p), the (2B, K) matrix of every coil's
pull on every ball. This module holds what every solver path shares:

* the public types: :class:`LinearForceConstraints` (the optional force rows), :class:`AllocationResult`,
  :class:`ReferenceProblem` (the scaled QP for independent solvers) and the :data:`STATUSES`;
* the scaling (below);
* the arena that holds one platform's constants, the problem built from the balls' positions and
  the outputs (:func:`problem_layout`), and the kernels on it: :func:`build` (check the input, G(p),
  A, b, the excluded coils), :func:`finish` (from the scaled solution x to weights, currents, the
  produced forces and the objective) and :func:`scale_soft_row` (one force row in the dual's units).

Terms and units
---------------
* ``activation_penalty`` lambda, in N^2 per fully excited coil (w_k = w_max). Default 1e-5 N^2:
  a coil that is fully on costs as much as a 3 mN force error. It picks, among the many weight
  vectors that give the same force (G has rank 2B < K), the one with the least total activation
  (sparse: the coils that pull best in the wanted direction). It biases the produced force by
  about lambda / (2 |g_k . e| w_max) for the pull g_k of the coils used along the wanted direction
  e: about 0.1 mN (median over random small requests over the array; tests/actuation).
* ``regularization`` gamma, in N^2 per fully excited coil squared. Default 1e-6 N^2. It makes the
  Hessian positive definite, so the optimum is unique (the same input always gives the same
  currents, whatever the solver's path) and the solvers can factor it; its bias is smaller than lambda's.
  With gamma > 0 the linear term folds into a least-squares term exactly:
  gamma |x|^2 + lambda 1'x = gamma |x + lambda / (2 gamma) 1|^2 - const, which is what lets
  :meth:`magman.actuation.Allocator.reference_problem` hand the same problem to ``scipy.optimize.lsq_linear``.

Scaling
-------
The raw entries of G are of order 1e8 per metre times c; the solvers work on x = w / w_max in [0, 1]
and forces in units of F_ref, the peak force of one fully excited coil on the flat (0.71 N for
the thesis platform), so A = sqrt(Q) G w_max / F_ref has entries <= 1 and the Hessian
2 (A'A + g I) is O(1), with the scaled weights g = gamma / F_ref^2 and mu = lambda / F_ref^2.

Kernels take the arena and the table of its fields (``table``: offsets into ``arena``, see
:mod:`magman.packing`); the field numbers below (``UPPER``, ``SOLUTION``, ...) are the rows of that table
(``FORCE_MATRIX`` is G, ``SCALED_MATRIX`` A, ``SCALED_TARGET`` b, ``SOLUTION`` x).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from magman.packing import PackedLayout, field1, field2, field3

from .coils import CoilModel

Array = NDArray[np.float64]

STATUSES = ("optimal", "saturated", "relaxed", "slip-capped", "infeasible", "solver-failed", "invalid-input",
            "off-surface")
"""Every value ``AllocationResult.status`` can take."""

USABLE_STATUSES = frozenset({"optimal", "saturated", "relaxed", "slip-capped"})
"""Statuses whose excitation is the QP's answer (all others: every coil off)."""

DEFAULT_ACTIVATION_PENALTY = 1e-5  # N^2 per fully excited coil
DEFAULT_REGULARIZATION = 1e-6  # N^2 per fully excited coil, squared
DEFAULT_SLACK_WEIGHT = 1e3  # N^2 of objective per N of constraint violation
DEFAULT_SATURATION_TOLERANCE = 1e-3  # N
DEFAULT_SATURATION_FRACTION = 0.02
DEFAULT_REACH_PITCHES = 3.0
DEFAULT_FORCE_LIMIT_FACTOR = 100.0
RELAXED_SLACK = 1e-6
"""Slack (N) above which a soft constraint counts as violated (status "relaxed")."""

CODE_OK, CODE_INVALID, CODE_OFF_SURFACE, CODE_SOLVER_FAILED, CODE_INFEASIBLE = 0, 1, 2, 3, 4
"""What a kernel reports (the statuses other than optimal/saturated/relaxed, which need the result)."""
CODE_STATUS = {
    CODE_INVALID: "invalid-input", CODE_OFF_SURFACE: "off-surface", CODE_SOLVER_FAILED: "solver-failed",
    CODE_INFEASIBLE: "infeasible",
}

SNAP = 1e-12
"""A scaled weight this close to a bound is put on it: "off" is exactly 0 A (1e-12 w_max is 0.3 uA)."""


@dataclass(frozen=True)
class LinearForceConstraints:
    """Linear constraints on the produced forces: ``matrix @ F_stacked >= lower``.

    ``F_stacked`` is the (2B,) vector of produced forces [F0x, F0y, F1x, F1y, ...] (N). ``soft``
    constraints get a non-negative slack s_m (N, per unit row norm of ``matrix``) penalised by
    ``slack_weight`` * s_m (N^2 of objective per N; an exact penalty: the slack is zero whenever the
    constraint can be met at a marginal cost below that) plus s_m^2 (N^2), so the QP is always
    feasible. Hard constraints (``soft=False``) that cannot be met give status ``"infeasible"``.
    ``slack_weight`` must be finite and >= 0 (``ValueError`` otherwise: a programming error).
    """

    matrix: ArrayLike  # (M, 2B)
    lower: ArrayLike  # (M,)
    soft: bool = True
    slack_weight: float = DEFAULT_SLACK_WEIGHT

    def __post_init__(self) -> None:
        weight = self.slack_weight
        if not (isinstance(weight, (int, float, np.floating, np.integer)) and math.isfinite(weight) and weight >= 0):
            raise ValueError(f"slack_weight = {weight!r}: must be a finite number >= 0 (N^2 per N)")


@dataclass(slots=True)
class AllocationResult:
    """Excitations for one control step and what they do.

    ``u`` (K,) in [0, 1], ``w`` (K,) in [0, w_max], ``current`` (K,) in [0, i_max] A, ``force`` (B, 2)
    N produced by ``w`` (the model G(p) w; zeros when the input was invalid), ``status`` (see
    :data:`STATUSES`), ``residual`` (B, 2) = force - desired (the clipped desired force),
    ``objective`` (N^2, the physical QP objective), ``iterations`` of the solver, ``excluded`` (K,) bool
    coils held off by the exclusion radius, ``constraint_slack`` (M,) N. (A slotted, not a frozen,
    dataclass: building a frozen one costs 3 us, a third of the hot path.)
    """

    u: Array
    w: Array
    current: Array
    force: Array
    status: str
    residual: Array
    objective: float = math.nan
    iterations: int = 0
    excluded: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))
    constraint_slack: Array = field(default_factory=lambda: np.zeros(0))

    @property
    def ok(self) -> bool:
        """True when the excitation is the optimiser's answer (not the all-off fallback)."""
        return self.status in USABLE_STATUSES


@dataclass(frozen=True)
class ReferenceProblem:
    """The scaled QP of one allocation, for independent solvers (tests, benchmarks).

    minimize |A x - b|^2 + mu 1'x + g |x|^2 over 0 <= x <= upper, with x = w / w_max; the physical
    objective is ``force_scale**2`` times this. ``least_squares()`` gives the exactly equivalent
    bounded least-squares problem (the linear term folded into the ridge), for ``lsq_linear``.
    """

    A: Array  # (2B, K)
    b: Array  # (2B,)
    mu: float
    g: float
    upper: Array  # (K,) 1 or 0 (excluded)
    force_scale: float

    def objective(self, x: ArrayLike) -> float:
        """Scaled objective at x (no constant dropped)."""
        x = np.asarray(x, dtype=float)
        r = self.A @ x - self.b
        return float(r @ r + self.mu * x.sum() + self.g * (x @ x))

    def least_squares(self) -> tuple[Array, Array, Array]:
        """(M, y, free): minimize |M z - y|^2 over 0 <= z <= 1 for the free (not excluded) coils.

        Its minimizer z is the QP's minimizer x restricted to the free coils (x = 0 elsewhere):
        |A x - b|^2 + g |x + mu/(2g) 1|^2 differs from the QP objective by a constant.
        """
        free = self.upper > 0
        k = int(free.sum())
        root = math.sqrt(self.g)
        matrix = np.vstack([self.A[:, free], root * np.eye(k)])
        target = np.concatenate([self.b, np.full(k, -self.mu / (2.0 * root))])
        return matrix, target, free


def peak_coil_force(model: CoilModel, ball: int = 0) -> float:
    """Peak horizontal force of one fully excited coil on the flat (N): at r = d / sqrt(5).

    |F| = w_max |c| r / (r^2 + d^2)^3 is largest where d/dr vanishes, r^2 + d^2 = 6 r^2.
    """
    d = model.height
    r = d / math.sqrt(5.0)
    return float(model.w_max * abs(model.scale[ball]) * r / (r * r + d * d) ** 3)


# --------------------------------------------------------------------------- the arena

_SCALARS = (
    "w_max", "i_max", "coefficient_a", "coefficient_b", "force_scale", "activation", "regularization",
    "exclusion_squared", "reach_squared", "force_limit", "saturation_tolerance", "saturation_fraction",
    "objective", "saturated", "iterations",
)


def problem_layout(coils: int, balls: int) -> PackedLayout:
    """The allocation problem's arena for K = ``coils`` and B = ``balls``.

    Constants of the platform (written once): ``w_max``, ``i_max``, the weight law's
    ``coefficient_a``/``coefficient_b`` (w = a i^2 - b i^3), ``force_scale`` F_ref, the scaled
    ``activation`` mu and ``regularization`` g, ``exclusion_squared`` and ``reach_squared`` (m^2),
    ``force_limit`` (N), the saturation test's ``saturation_tolerance`` (N) and
    ``saturation_fraction``; ``coil_xy`` (K, 2), per ball ``scale`` (the force law's c), ``row_gain``
    (sqrt(q) w_max / F_ref: A = G row_gain), ``rhs_gain`` (sqrt(q) / F_ref: b = F_des rhs_gain) and
    ``rho_max`` (the rim of the centre surface).

    Per solve: ``heights`` (B) the ball-centre heights (an input), then what :func:`build` makes: ``G``
    (2B, K) N per unit weight, ``A`` (2B, K), ``b`` (2B), ``desired`` (B, 2) the clipped desired
    forces, ``upper`` (K) 1, or 0 for an excluded coil; the scaled solution ``x`` (K); and what
    :func:`finish` makes: ``excitation`` (3, K) = rows u, w, current; ``pairs`` (2, B, 2) = force,
    residual; ``objective`` (N^2), ``saturated`` (0/1); ``iterations`` (the solver's).
    """
    rows = 2 * balls
    fields = {name: () for name in _SCALARS}
    fields.update(
        coil_xy=(coils, 2), scale=balls, row_gain=balls, rhs_gain=balls, rho_max=balls, heights=balls,
        G=(rows, coils), A=(rows, coils), b=rows, desired=(balls, 2), upper=coils, x=coils,
        excitation=(3, coils), pairs=(2, balls, 2),
    )
    return PackedLayout.from_fields("allocation problem", fields)


_NAMES = problem_layout(1, 1).names
(W_MAX, I_MAX, COEFFICIENT_A, COEFFICIENT_B, FORCE_SCALE, ACTIVATION, REGULARIZATION, EXCLUSION_SQUARED,
 REACH_SQUARED, FORCE_LIMIT, SATURATION_TOLERANCE, SATURATION_FRACTION, OBJECTIVE, SATURATED, ITERATIONS) = (
    _NAMES.index(name) for name in _SCALARS
)
(COIL_XY, SCALE, ROW_GAIN, RHS_GAIN, RHO_MAX, HEIGHTS, FORCE_MATRIX, SCALED_MATRIX, SCALED_TARGET, DESIRED, UPPER,
 SOLUTION, EXCITATION, PAIRS) = (
    _NAMES.index(name) for name in (
        "coil_xy", "scale", "row_gain", "rhs_gain", "rho_max", "heights", "G", "A", "b", "desired", "upper", "x",
        "excitation", "pairs",
    )
)
"""Field numbers of :func:`problem_layout` (rows of its table)."""
FIELD_COUNT = len(_NAMES)


# --------------------------------------------------------------------------- kernels


@numba.njit(cache=True)
def force_matrix(positions, heights, coil_xy, scale, out):
    """G(p) into ``out`` (2B, K): out[2b + i, k] = scale[b] (p_b - c_k)_i / (|p_b - c_k|^2 + z_b^2)^3."""
    balls = positions.shape[0]
    coils = coil_xy.shape[0]
    for b in range(balls):
        z2 = heights[b] * heights[b]
        for k in range(coils):
            dx = positions[b, 0] - coil_xy[k, 0]
            dy = positions[b, 1] - coil_xy[k, 1]
            q = dx * dx + dy * dy + z2
            gain = scale[b] / (q * q * q)
            out[2 * b, k] = gain * dx
            out[2 * b + 1, k] = gain * dy


@numba.njit(cache=True)
def build(positions, forces, arena, table):
    """Check the input, mark the excluded coils (``upper`` 0, else 1), build G, A, b; returns a CODE_*.

    ``G`` gets the physical G(p) (N per unit weight), ``desired`` the desired forces shortened to
    ``force_limit``, A = sqrt(Q) G w_max / F_ref, b = sqrt(Q) desired / F_ref. Positions, forces or
    heights that are not finite (heights also <= 0) are invalid input; a ball beyond ``rho_max`` or
    farther than the reach from every coil is off the surface.
    """
    coil_xy = field2(arena, table, COIL_XY)
    coils = coil_xy.shape[0]
    balls = positions.shape[0]
    heights = field1(arena, table, HEIGHTS)
    rho_max = field1(arena, table, RHO_MAX)
    row_gain = field1(arena, table, ROW_GAIN)
    rhs_gain = field1(arena, table, RHS_GAIN)
    G = field2(arena, table, FORCE_MATRIX)
    A = field2(arena, table, SCALED_MATRIX)
    b = field1(arena, table, SCALED_TARGET)
    desired = field2(arena, table, DESIRED)
    upper = field1(arena, table, UPPER)
    for j in range(balls):
        for i in range(2):
            if not (math.isfinite(positions[j, i]) and math.isfinite(forces[j, i])):
                return CODE_INVALID
        if not (math.isfinite(heights[j]) and heights[j] > 0.0):
            return CODE_INVALID
    reach_squared = arena[table[REACH_SQUARED, 0]]
    for j in range(balls):
        if math.hypot(positions[j, 0], positions[j, 1]) > rho_max[j]:
            return CODE_OFF_SURFACE
        nearest = math.inf
        for k in range(coils):
            dx = positions[j, 0] - coil_xy[k, 0]
            dy = positions[j, 1] - coil_xy[k, 1]
            nearest = min(nearest, dx * dx + dy * dy)
        if nearest > reach_squared:
            return CODE_OFF_SURFACE
    exclusion_squared = arena[table[EXCLUSION_SQUARED, 0]]
    for k in range(coils):
        upper[k] = 1.0
        for j in range(balls):
            dx = positions[j, 0] - coil_xy[k, 0]
            dy = positions[j, 1] - coil_xy[k, 1]
            if dx * dx + dy * dy < exclusion_squared:
                upper[k] = 0.0
    force_matrix(positions, heights, coil_xy, field1(arena, table, SCALE), G)
    limit = arena[table[FORCE_LIMIT, 0]]
    for j in range(balls):
        fx = forces[j, 0]
        fy = forces[j, 1]
        # hypot does not overflow; a request longer than force_limit keeps its direction.
        length = math.hypot(fx, fy)
        shrink = 1.0 if length <= limit else limit / length
        desired[j, 0] = fx * shrink
        desired[j, 1] = fy * shrink
        b[2 * j] = desired[j, 0] * rhs_gain[j]
        b[2 * j + 1] = desired[j, 1] * rhs_gain[j]
        for k in range(coils):
            A[2 * j, k] = G[2 * j, k] * row_gain[j]
            A[2 * j + 1, k] = G[2 * j + 1, k] * row_gain[j]
    return CODE_OK


@numba.njit(cache=True)
def finish(arena, table, x, excluded):
    """From the scaled solution x (K): ``excitation`` (u, w, current), ``pairs`` (force, residual),
    ``objective`` (N^2), ``saturated``, and ``excluded`` (K,) bool = the coils held at 0 by the
    exclusion radius.

    x is clipped to its bounds (DAQP meets them to its primal tolerance) and snapped to a bound within
    :data:`SNAP`. i = f^-1(sqrt(w)) by Newton's method from sqrt(w / a), below the root on the
    increasing branch of a i^2 - b i^3, so the iterates rise monotonically: the scalar form of
    :func:`magman.actuation.coils.current_for_weight`.
    """
    upper = field1(arena, table, UPPER)
    G = field2(arena, table, FORCE_MATRIX)
    A = field2(arena, table, SCALED_MATRIX)
    b = field1(arena, table, SCALED_TARGET)
    desired = field2(arena, table, DESIRED)
    excitation = field2(arena, table, EXCITATION)
    pairs = field3(arena, table, PAIRS)
    coils = upper.shape[0]
    balls = desired.shape[0]
    w_max = arena[table[W_MAX, 0]]
    i_max = arena[table[I_MAX, 0]]
    a = arena[table[COEFFICIENT_A, 0]]
    c3 = arena[table[COEFFICIENT_B, 0]]
    mu = arena[table[ACTIVATION, 0]]
    g = arena[table[REGULARIZATION, 0]]
    u = excitation[0]
    w = excitation[1]
    current = excitation[2]
    force = pairs[0]
    residual = pairs[1]
    penalty = 0.0
    for k in range(coils):
        xk = min(max(x[k], 0.0), upper[k])
        # Round-off of the solvers' back-substitution leaves ~1e-16 on coils at a bound.
        if xk < SNAP:
            xk = 0.0
        elif xk > upper[k] - SNAP:
            xk = upper[k]
        penalty += mu * xk + g * xk * xk
        wk = xk * w_max
        w[k] = wk
        if wk <= 0.0:
            current[k] = 0.0
            u[k] = 0.0
            continue
        i = math.sqrt(wk / a)
        for _ in range(8):
            derivative = 2.0 * a * i - 3.0 * c3 * i * i
            if derivative <= 0.0:
                break
            i -= (a * i * i - c3 * i * i * i - wk) / derivative
        i = min(max(i, 0.0), i_max)
        current[k] = i
        u[k] = i / i_max
    saturated = 0.0
    misfit = 0.0
    tolerance = arena[table[SATURATION_TOLERANCE, 0]]
    fraction = arena[table[SATURATION_FRACTION, 0]]
    for j in range(balls):
        for i in range(2):
            acc = 0.0
            scaled = 0.0
            for k in range(coils):
                acc += G[2 * j + i, k] * w[k]
                scaled += A[2 * j + i, k] * w[k]
            force[j, i] = acc
            residual[j, i] = acc - desired[j, i]
            r = scaled / w_max - b[2 * j + i]
            misfit += r * r
        wanted = math.hypot(desired[j, 0], desired[j, 1])
        error = math.hypot(residual[j, 0], residual[j, 1])
        if error > tolerance + fraction * wanted:
            saturated = 1.0
    fref = arena[table[FORCE_SCALE, 0]]
    arena[table[OBJECTIVE, 0]] = fref * fref * (misfit + penalty)
    arena[table[SATURATED, 0]] = saturated
    for k in range(coils):
        excluded[k] = upper[k] <= 0.0


@numba.njit(cache=True)
def scale_soft_row(arena, table, row, lower, slack_weight, direction, coefficients):
    """One soft force row ``row`` (2B,) @ F + s >= ``lower`` in the scaled units of the box QP.

    With the unit row e = row / |row| and gain = w_max / F_ref: ``coefficients`` c = e' G gain (K,),
    the row's coefficients on x, and ``direction`` d (2B,) with c = A'd (d = e gain / row_gain per
    ball, as A = G row_gain); returns (usable, l, rho) with the bound l = lower / (|row| F_ref), capped
    at 10 force limits (an unreachable bound stays finite), and the slack's price rho =
    slack_weight / F_ref. Not usable: a row that is zero or not finite, a NaN bound, a ball with no
    force weight.
    """
    G = field2(arena, table, FORCE_MATRIX)
    row_gain = field1(arena, table, ROW_GAIN)
    rows, coils = G.shape
    fref = arena[table[FORCE_SCALE, 0]]
    gain = arena[table[W_MAX, 0]] / fref
    norm = 0.0
    for r in range(rows):
        norm += row[r] * row[r]
    norm = math.sqrt(norm)
    if not (math.isfinite(norm) and norm > 0.0 and not math.isnan(lower)):
        return False, 0.0, 0.0
    for j in range(rows // 2):
        if not row_gain[j] > 0.0:
            return False, 0.0, 0.0
    for r in range(rows):
        direction[r] = row[r] / norm * gain / row_gain[r // 2]
    for k in range(coils):
        acc = 0.0
        for r in range(rows):
            acc += row[r] * G[r, k]
        coefficients[k] = acc * gain / norm
    bound = min(lower / norm / fref, 10.0 * arena[table[FORCE_LIMIT, 0]] / fref)
    return True, bound, slack_weight / fref
