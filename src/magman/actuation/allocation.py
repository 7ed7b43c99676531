"""Force allocation: the coil weights that produce the desired forces on the balls (physics.md §4).

The thesis's "feedback linearization" (its §5.1): with the coil model F = G(p) w, linear in the
coil weights w_k = f(i_k)^2 (:mod:`magman.actuation.coils`), choose w for desired forces F_des on
B balls by the box-constrained quadratic program

    minimize    |G(p) w - F_des|^2_Q + lambda sum_k w_k / w_max + gamma sum_k (w_k / w_max)^2
                (+ slack_weight sum_m s_m + sum_m s_m^2  (N^2)  with soft constraints)
    subject to  0 <= w_k <= w_max,   w_k = 0 for coils closer than the exclusion radius to any ball,
                C G(p) w + s >= l,   s >= 0            (optional linear force constraints)

G(p) is (2B, K): every coil acts on every ball, so several balls couple through the shared
coils. Q is diagonal, ``force_weights[b]`` on both axes of ball b (default 1).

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
  :meth:`Allocator.reference_problem` hand the same problem to ``scipy.optimize.lsq_linear``.

Scaling
-------
The raw entries of G are of order 1e8 per metre times c; the solvers work on x = w / w_max in [0, 1]
and forces in units of F_ref, the peak force of one fully excited coil on the flat (0.71 N for
the thesis platform), so A = sqrt(Q) G w_max / F_ref has entries <= 1 and the Hessian
2 (A'A + gamma/F_ref^2 I) is O(1).

Saturated and invalid requests
------------------------------
A request beyond what the coils can give needs no special case: the QP returns the reachable
force closest to F_des in the Q-norm (with the clamps above), deterministically. The status is
``"saturated"`` when for some ball |F - F_des| > ``saturation_tolerance`` + ``saturation_fraction``
|F_des| (defaults 1 mN and 2 %). Desired forces longer than ``force_limit`` (default 100 F_ref) are
shortened to it first, keeping their direction, so huge or overflowing requests stay well scaled.
Positions, forces or heights that are NaN or infinite give all coils off and status
``"invalid-input"``; a ball beyond the rim of its centre surface (rho > rho_max) or farther than
``reach`` (default 3 coil pitches, where a full coil gives < 0.1 % of its peak force) from every
coil gives all coils off and status ``"off-surface"``. Nothing in here raises for bad numbers; only
arrays of the wrong shape raise ``ValueError`` (a programming error, not data).

Statuses: ``"optimal"``, ``"saturated"``, ``"relaxed"`` (a soft constraint had to be violated,
``constraint_slack`` > 0), ``"infeasible"`` (hard constraints that no excitation satisfies: coils
off), ``"solver-failed"`` (DAQP did not converge: coils off), ``"invalid-input"``, ``"off-surface"``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import daqp
import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from magman.geometry.profiles import centre_profile

from .coils import CoilModel
from .daqp_direct import (
    ACTIVE_AT_LOWER,
    INFINITY,
    RESULT_EXITFLAG,
    RESULT_INTS,
    RESULT_ITERATIONS,
    UPDATE_ALL,
    DirectQP,
    DirectQPFamily,
    c_interface_available,
    numba_solve,
    numba_update_ldp,
)

Array = NDArray[np.float64]

STATUSES = ("optimal", "saturated", "relaxed", "infeasible", "solver-failed", "invalid-input", "off-surface")
"""Every value ``AllocationResult.status`` can take."""

USABLE_STATUSES = frozenset({"optimal", "saturated", "relaxed"})
"""Statuses whose excitation is the QP's answer (all others: every coil off)."""

DEFAULT_ACTIVATION_PENALTY = 1e-5  # N^2 per fully excited coil
DEFAULT_REGULARIZATION = 1e-6  # N^2 per fully excited coil, squared
DEFAULT_SLACK_WEIGHT = 1e3  # N^2 of objective per N of constraint violation
DEFAULT_SATURATION_TOLERANCE = 1e-3  # N
DEFAULT_SATURATION_FRACTION = 0.02
DEFAULT_REACH_PITCHES = 3.0
DEFAULT_FORCE_LIMIT_FACTOR = 100.0
MAX_SCREENED_COILS = 64
"""Arrays with more coils solve the full QP (one workspace) instead of the screened one."""

_CODE_OK, _CODE_INVALID, _CODE_OFF_SURFACE, _CODE_SOLVER_FAILED, _CODE_INFEASIBLE = 0, 1, 2, 3, 4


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


# --------------------------------------------------------------------------- numba kernels
#
# The hot path is one kernel (_solve_screened_packed: the active-set solver, DAQP on a screened QP as
# its fallback; _solve_constrained_direct with constraints); without DAQP's C functions it is
# _prepare, daqp.solve, _finish. Inputs are packed
# to keep numba's per-argument dispatch cost (~0.1 us each) down: ``consts`` holds the platform
# numbers (layout _C_*), ``work`` holds G, A, b, the clipped desired forces (see _unpack) and the
# screened QP's scratch (see _solve_screened).

_C_WMAX, _C_IMAX, _C_A, _C_B3, _C_FREF, _C_MU, _C_G, _C_EXCL2, _C_REACH2, _C_FLIM, _C_SATTOL, _C_SATFRAC = range(12)
_C_COILS, _C_BALLS = 12, 13
_C_HEADER = 14
_SNAP = 1e-12
"""consts = [w_max, i_max, a, b, F_ref, mu, g, exclusion^2, reach^2, force_limit, sat_tol, sat_frac, K, B,
coil_xy (2K), scale (B), row_gain (B), rhs_gain (B), rho_max (B)]."""


@numba.njit(cache=True)
def _force_matrix_kernel(positions, heights, coil_xy, scale, out):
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
def _unpack(consts, work):
    coils = int(consts[_C_COILS])
    balls = int(consts[_C_BALLS])
    rows = 2 * balls
    start = _C_HEADER
    coil_xy = consts[start : start + 2 * coils].reshape((coils, 2))
    start += 2 * coils
    scale = consts[start : start + balls]
    row_gain = consts[start + balls : start + 2 * balls]
    rhs_gain = consts[start + 2 * balls : start + 3 * balls]
    rho_max = consts[start + 3 * balls : start + 4 * balls]
    G = work[: rows * coils].reshape((rows, coils))
    A = work[rows * coils : 2 * rows * coils].reshape((rows, coils))
    b = work[2 * rows * coils : 2 * rows * coils + rows]
    desired = work[2 * rows * coils + rows : 2 * rows * coils + 2 * rows].reshape((balls, 2))
    return coils, balls, coil_xy, scale, row_gain, rhs_gain, rho_max, G, A, b, desired


@numba.njit(cache=True)
def _build(positions, forces, heights, consts, work, upper):
    """Check the input, mark excluded coils (``upper`` 0, else 1), build G, A, b; returns a _CODE_*.

    ``G`` gets the physical G(p) (N per unit weight), ``desired`` the desired forces shortened to
    ``force_limit``, A = sqrt(Q) G w_max / F_ref, b = sqrt(Q) desired / F_ref.
    """
    coils, balls, coil_xy, scale, row_gain, rhs_gain, rho_max, G, A, b, desired = _unpack(consts, work)
    for j in range(balls):
        for i in range(2):
            if not (math.isfinite(positions[j, i]) and math.isfinite(forces[j, i])):
                return _CODE_INVALID
        if not (math.isfinite(heights[j]) and heights[j] > 0.0):
            return _CODE_INVALID
    for j in range(balls):
        if math.hypot(positions[j, 0], positions[j, 1]) > rho_max[j]:
            return _CODE_OFF_SURFACE
        nearest = math.inf
        for k in range(coils):
            dx = positions[j, 0] - coil_xy[k, 0]
            dy = positions[j, 1] - coil_xy[k, 1]
            nearest = min(nearest, dx * dx + dy * dy)
        if nearest > consts[_C_REACH2]:
            return _CODE_OFF_SURFACE
    for k in range(coils):
        upper[k] = 1.0
        for j in range(balls):
            dx = positions[j, 0] - coil_xy[k, 0]
            dy = positions[j, 1] - coil_xy[k, 1]
            if dx * dx + dy * dy < consts[_C_EXCL2]:
                upper[k] = 0.0
    _force_matrix_kernel(positions, heights, coil_xy, scale, G)
    limit = consts[_C_FLIM]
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
    return _CODE_OK


@numba.njit(cache=True)
def _prepare(positions, forces, heights, consts, work, H, f, upper, sense):
    """:func:`_build`, then the full QP: H = 2 (A'A + g I), f = -2 A'b + mu 1, and ``sense``: start
    with every coil at its lower bound (most coils end there, so DAQP needs few iterations)."""
    code = _build(positions, forces, heights, consts, work, upper)
    if code != _CODE_OK:
        return code
    coils, balls, coil_xy, scale, row_gain, rhs_gain, rho_max, G, A, b, desired = _unpack(consts, work)
    rows = 2 * balls
    mu = consts[_C_MU]
    g = consts[_C_G]
    for k in range(coils):
        sense[k] = ACTIVE_AT_LOWER
        acc = 0.0
        for r in range(rows):
            acc += A[r, k] * b[r]
        f[k] = -2.0 * acc + mu
        for m in range(k, coils):
            acc = 0.0
            for r in range(rows):
                acc += A[r, k] * A[r, m]
            H[k, m] = 2.0 * acc
            H[m, k] = 2.0 * acc
        H[k, k] += 2.0 * g
    return _CODE_OK


@numba.njit(cache=True)
def _misfit(A, b, x, out):
    """out = A x - b (2B,)."""
    rows, coils = A.shape
    for r in range(rows):
        acc = -b[r]
        for k in range(coils):
            acc += A[r, k] * x[k]
        out[r] = acc


_KKT_TOLERANCE = 1e-10
"""Scaled gradient below which a coil left out of the screened QP counts as optimal at 0."""


@numba.njit(cache=True)
def _solve_screened(positions, forces, heights, consts, work, floats, ints, table, members, out, pairs, excluded):
    """The hot path in one call, on a screened QP: only the coils that could help enter DAQP.

    Start with S = the free coils whose pull has a positive component along the (weighted,
    stacked) desired force, a_k'b > 0; solve the QP over S (the others held at 0) with the member of
    the DirectQPFamily of size |S| (``table``); then check the KKT condition of every left-out free
    coil, gradient 2 a_k'(A x - b) + mu >= 0. Coils that violate it join S and the QP is solved
    again, until none does: x is then the optimum of the full problem (convex, KKT sufficient).
    ``members`` (K,) int64 is scratch. Returns a _CODE_*.
    """
    coils, balls, x_full, upper, correlation, _ = _box_views(consts, work)
    rows = 2 * balls
    base = 2 * rows * coils + 2 * rows
    residual = work[base + 3 * coils : base + 3 * coils + rows]
    code = _build(positions, forces, heights, consts, work, upper)
    if code != _CODE_OK:
        return code
    _, _, _, _, _, _, _, _, A, b, _ = _unpack(consts, work)
    mu = consts[_C_MU]
    g = consts[_C_G]
    for k in range(coils):
        acc = 0.0
        for r in range(rows):
            acc += A[r, k] * b[r]
        correlation[k] = acc
        members[k] = 1 if (upper[k] > 0.0 and acc > 0.0) else 0
    iterations = 0
    for _ in range(coils + 1):
        n = 0
        for k in range(coils):
            x_full[k] = 0.0
            if members[k]:
                n += 1
        if n > 0:
            fo = table[n, 3]
            io = table[n, 4]
            H = floats[fo : fo + n * n].reshape((n, n))
            f = floats[fo + n * n : fo + n * n + n]
            bu = floats[fo + n * n + n : fo + n * n + 2 * n]
            bl = floats[fo + n * n + 2 * n : fo + n * n + 3 * n]
            x = floats[fo + n * n + 3 * n : fo + n * n + 4 * n]
            sense = ints[io + RESULT_INTS : io + RESULT_INTS + n]
            i = 0
            for k in range(coils):
                if not members[k]:
                    continue
                f[i] = -2.0 * correlation[k] + mu
                bu[i] = 1.0
                bl[i] = 0.0
                sense[i] = ACTIVE_AT_LOWER
                j = 0
                for m in range(k + 1):
                    if not members[m]:
                        continue
                    acc = 0.0
                    for r in range(rows):
                        acc += A[r, k] * A[r, m]
                    H[i, j] = 2.0 * acc
                    H[j, i] = 2.0 * acc
                    j += 1
                H[i, i] += 2.0 * g
                i += 1
            flag = numba_update_ldp(UPDATE_ALL, table[n, 0], table[n, 1])
            if flag < 0:
                out[-1] = flag
                return _CODE_SOLVER_FAILED
            numba_solve(table[n, 2], table[n, 0])
            exitflag = ints[io + RESULT_EXITFLAG]
            out[-1] = exitflag
            iterations += ints[io + RESULT_ITERATIONS]
            if exitflag < 1:
                return _CODE_SOLVER_FAILED
            i = 0
            for k in range(coils):
                if members[k]:
                    x_full[k] = x[i]
                    i += 1
        _misfit(A, b, x_full, residual)
        joined = False
        for k in range(coils):
            if members[k] or upper[k] <= 0.0:
                continue
            acc = 0.0
            for r in range(rows):
                acc += A[r, k] * residual[r]
            if 2.0 * acc + mu < -_KKT_TOLERANCE:
                members[k] = 1
                joined = True
        if not joined:
            break
    out[-2] = iterations
    _finish(consts, work, x_full, upper, out, pairs, excluded)
    return _CODE_OK


_AT_LOWER, _AT_UPPER, _FREE = 0, 1, 2
_ACTIVE_SET_ITERATIONS = 4
"""Iterations per coil after which the active-set solver gives the problem to DAQP."""


@numba.njit(cache=True)
def active_set_scratch_size(rows: int, coils: int) -> int:
    """Floats of scratch that :func:`_solve_box_active_set` needs for A of shape (rows, coils)."""
    return rows * rows + 2 * rows + 3 * coils


@numba.njit(cache=True)
def _box_views(consts, work):
    """(coils, balls, x, upper, target, scratch) of the box solvers: the views of ``work`` after G, A,
    b, desired; the screened QP's residual (2B) sits between target and the active set's scratch."""
    coils = int(consts[_C_COILS])
    balls = int(consts[_C_BALLS])
    rows = 2 * balls
    base = 2 * rows * coils + 2 * rows
    start = base + 3 * coils + rows
    return (coils, balls, work[base : base + coils], work[base + coils : base + 2 * coils],
            work[base + 2 * coils : base + 3 * coils], work[start : start + active_set_scratch_size(rows, coils)])


@numba.njit(cache=True)
def _free_product(A, state, vector, out):
    """out = A_F vector_F (2B,): the columns of the free coils only."""
    rows, coils = A.shape
    for r in range(rows):
        acc = 0.0
        for k in range(coils):
            if state[k] == _FREE:
                acc += A[r, k] * vector[k]
        out[r] = acc


@numba.njit(cache=True)
def _woodbury_solve(A, g, state, L, y, rhs, out):
    """out_F = (g I + A_F'A_F)^-1 rhs_F by the Woodbury identity: (rhs_F - A_F' y) / g with L L' y = A_F rhs_F.

    L is the Cholesky factor of g I + A_F A_F' (2B x 2B); only the free coils (state _FREE) take part.
    """
    rows, coils = A.shape
    _free_product(A, state, rhs, y)
    for i in range(rows):
        acc = y[i]
        for m in range(i):
            acc -= L[i, m] * y[m]
        y[i] = acc / L[i, i]
    for i in range(rows - 1, -1, -1):
        acc = y[i]
        for m in range(i + 1, rows):
            acc -= L[m, i] * y[m]
        y[i] = acc / L[i, i]
    for k in range(coils):
        if state[k] == _FREE:
            acc = rhs[k]
            for r in range(rows):
                acc -= A[r, k] * y[r]
            out[k] = acc / g


@numba.njit(cache=True)
def _free_minimizer(A, b, g, mu, upper, state, target, scratch) -> bool:
    """Minimizer over the free coils of the box QP with the others held at their bounds, in ``target``.

    With F the free coils and the held ones at x_W: (g I + A_F'A_F) x_F = A_F'(b - A_W x_W) - mu / 2.
    A has only 2B rows, so the Woodbury form needs one (2B x 2B) Cholesky factorization: O(K B^2)
    per call instead of a K x K one. One step of iterative refinement removes the round-off of the
    1 / g form (g is ~1e-6 in the scaled units).
    """
    rows, coils = A.shape
    L = scratch[: rows * rows].reshape((rows, rows))
    e = scratch[rows * rows : rows * rows + rows]
    y = scratch[rows * rows + rows : rows * rows + 2 * rows]
    rhs = scratch[rows * rows + 2 * rows : rows * rows + 2 * rows + coils]
    residual = scratch[rows * rows + 2 * rows + coils : rows * rows + 2 * rows + 2 * coils]
    for r in range(rows):
        acc = b[r]
        for k in range(coils):
            if state[k] == _AT_UPPER:
                acc -= A[r, k] * upper[k]
        e[r] = acc
    for i in range(rows):  # Cholesky of g I + A_F A_F' (positive definite: g > 0)
        for j in range(i + 1):
            acc = g if i == j else 0.0
            for k in range(coils):
                if state[k] == _FREE:
                    acc += A[i, k] * A[j, k]
            for m in range(j):
                acc -= L[i, m] * L[j, m]
            if i == j:
                # A pivot lost to round-off (g far below A_F A_F''s precision): let DAQP have it.
                if not acc > 0.5 * g:
                    return False
                L[i, j] = math.sqrt(acc)
            else:
                L[i, j] = acc / L[j, j]
    for k in range(coils):
        if state[k] == _FREE:
            acc = -0.5 * mu
            for r in range(rows):
                acc += A[r, k] * e[r]
            rhs[k] = acc
    _woodbury_solve(A, g, state, L, y, rhs, target)
    _free_product(A, state, target, e)  # e <- A_F x (e is not needed any more)
    for k in range(coils):
        if state[k] == _FREE:
            acc = rhs[k] - g * target[k]
            for r in range(rows):
                acc -= A[r, k] * e[r]
            residual[k] = acc
    _woodbury_solve(A, g, state, L, y, residual, rhs)  # the correction, in rhs
    for k in range(coils):
        if state[k] == _FREE:
            target[k] += rhs[k]
            if not math.isfinite(target[k]):
                return False
    return True


@numba.njit(cache=True)
def _solve_box_active_set(A, b, g, mu, upper, state, x, target, scratch, max_iterations):
    """Exact optimum of min x'(A'A + g I)x - 2 b'A x + mu 1'x over 0 <= x <= upper (primal active set).

    Cold start (``state[0]`` = -1): x = 0, every coil held at 0 (the first iterations free the best aligned ones). Warm
    start (any other ``state``, e.g. the previous step's final one): its free coils at 0 and its
    coils at the upper bound there, so a loop whose optimum moves little ends in one or two
    iterations. The optimum is unique and the returned x is computed from its sets alone, so the
    result does not depend on the start (bar degenerate ties within the KKT tolerance). Each iteration takes the
    minimizer over the free coils (:func:`_free_minimizer`) or, if it leaves the box, the longest
    feasible step towards it, and holds the coil that blocked it at that bound; when the step is
    whole, the held coil whose multiplier has the wrong sign (gradient 2 (a_k'(A x - b) + g x_k) + mu
    below -tol at 0, above tol at its upper bound) is freed, the worst first. The objective is
    strictly convex (g > 0), so it ends at the KKT point, the unique optimum. Coils with upper 0
    (excluded) stay at 0. Returns the iteration count, or -1 after ``max_iterations`` or when a
    Cholesky pivot or the minimizer is lost to round-off (a regularization far below the default).
    """
    rows, coils = A.shape
    warm = state[0] >= 0  # the previous optimum's sets (a cold start is marked by state[0] = -1)
    for k in range(coils):
        x[k] = 0.0
        if warm and upper[k] > 0.0 and (state[k] == _FREE or state[k] == _AT_UPPER):
            if state[k] == _AT_UPPER:
                x[k] = upper[k]
            continue
        state[k] = _AT_LOWER
    for iteration in range(1, max_iterations + 1):
        if not _free_minimizer(A, b, g, mu, upper, state, target, scratch):
            return -1
        alpha = 1.0
        blocking = -1
        blocking_state = _AT_LOWER
        for k in range(coils):
            if state[k] != _FREE:
                continue
            step = target[k] - x[k]
            if target[k] < 0.0 and step < 0.0:
                ratio = -x[k] / step
                if ratio < alpha:
                    alpha, blocking, blocking_state = ratio, k, _AT_LOWER
            elif target[k] > upper[k] and step > 0.0:
                ratio = (upper[k] - x[k]) / step
                if ratio < alpha:
                    alpha, blocking, blocking_state = ratio, k, _AT_UPPER
        if blocking >= 0:
            for k in range(coils):
                if state[k] == _FREE:
                    x[k] += alpha * (target[k] - x[k])
            state[blocking] = blocking_state
            x[blocking] = 0.0 if blocking_state == _AT_LOWER else upper[blocking]
            continue
        # Whole step: optimal on this face. x is the face's minimizer itself, a function of the sets
        # alone, so the result does not depend on the path (the start) that found them. Check the
        # multipliers of the held coils.
        for k in range(coils):
            if state[k] == _FREE:
                x[k] = target[k]
        misfit = scratch[rows * rows : rows * rows + rows]
        _misfit(A, b, x, misfit)
        worst = _KKT_TOLERANCE
        release = -1
        for k in range(coils):
            if state[k] == _FREE or upper[k] <= 0.0:
                continue
            acc = 0.0
            for r in range(rows):
                acc += A[r, k] * misfit[r]
            gradient = 2.0 * (acc + g * x[k]) + mu
            violation = -gradient if state[k] == _AT_LOWER else gradient
            if violation > worst:
                worst, release = violation, k
        if release < 0:
            return iteration
        state[release] = _FREE
    return -1


@numba.njit(cache=True)
def _solve_screened_packed(positions, forces, arena, index, ints, excluded, max_iterations):
    """The box QP (no constraints) on the Allocator's arenas, by :func:`_solve_box_active_set` (warm
    from the sets it left in ``members``), or by :func:`_solve_screened` (DAQP) if that does not finish
    within ``max_iterations``. ``arena`` = consts | work | out | pairs | heights | DAQP family floats
    (bounds in ``index[:7]``), ``index[7:]`` = family table ((K + 1) x 5) and the sets (K)."""
    consts = arena[index[0] : index[1]]
    coils = int(consts[_C_COILS])
    balls = int(consts[_C_BALLS])
    work = arena[index[1] : index[2]]
    out = arena[index[2] : index[3]]
    pairs = arena[index[3] : index[4]].reshape((2 * balls, 2))
    heights = arena[index[4] : index[5]]
    floats = arena[index[5] : index[6]]
    table = index[7 : 7 + 5 * (coils + 1)].reshape((coils + 1, 5))
    members = index[7 + 5 * (coils + 1) : 7 + 5 * (coils + 1) + coils]
    _, _, x, upper, target, scratch = _box_views(consts, work)
    rows = 2 * balls
    code = _build(positions, forces, heights, consts, work, upper)
    if code != _CODE_OK:
        return code
    A = work[rows * coils : 2 * rows * coils].reshape((rows, coils))
    b = work[2 * rows * coils : 2 * rows * coils + rows]
    iterations = _solve_box_active_set(A, b, consts[_C_G], consts[_C_MU], upper, members, x, target, scratch,
                                       max_iterations)
    if iterations < 0:  # not expected (finite for a strictly convex QP): DAQP on the screened QP instead
        code = _solve_screened(positions, forces, heights, consts, work, floats, ints, table, members, out, pairs,
                               excluded)
        members[0] = -1  # DAQP used the array as scratch: the next solve starts cold
        return code
    out[-1] = 1.0
    out[-2] = iterations
    _finish(consts, work, x, upper, out, pairs, excluded)
    return _CODE_OK


@numba.njit(cache=True)
def _finish(consts, work, x, upper, out, pairs, excluded):
    """From the scaled solution x: out = [u (K), w (K), current (K), objective (N^2), saturated (0/1),
    iterations, exit flag] (the last two are the caller's), ``pairs`` = [force (B, 2); residual
    (B, 2)], ``excluded`` (K,) = coils held at 0 by the exclusion radius.

    x is clipped to its bounds (DAQP meets them to its primal tolerance) and snapped to a bound
    within 1e-12. i = f^-1(sqrt(w)) by Newton's method from sqrt(w / a), below the root on the
    increasing branch of a i^2 - b i^3, so the iterates rise monotonically: the scalar form of
    :func:`magman.actuation.coils.current_for_weight`.
    """
    coils, balls, coil_xy, scale, row_gain, rhs_gain, rho_max, G, A, b, desired = _unpack(consts, work)
    w_max = consts[_C_WMAX]
    i_max = consts[_C_IMAX]
    a = consts[_C_A]
    c3 = consts[_C_B3]
    u = out[:coils]
    w = out[coils : 2 * coils]
    current = out[2 * coils : 3 * coils]
    force = pairs[:balls]
    residual = pairs[balls:]
    penalty = 0.0
    for k in range(coils):
        xk = min(max(x[k], 0.0), upper[k])
        # Round-off of the LDP back-substitution leaves ~1e-16 on coils at a bound: snap it, so that
        # "off" is exactly 0 A (1e-12 w_max is 0.3 uA).
        if xk < _SNAP:
            xk = 0.0
        elif xk > upper[k] - _SNAP:
            xk = upper[k]
        penalty += consts[_C_MU] * xk + consts[_C_G] * xk * xk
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
        if error > consts[_C_SATTOL] + consts[_C_SATFRAC] * wanted:
            saturated = 1.0
    fref = consts[_C_FREF]
    out[3 * coils] = fref * fref * (misfit + penalty)
    out[3 * coils + 1] = saturated
    for k in range(coils):
        excluded[k] = upper[k] <= 0.0


@numba.njit(cache=True)
def _solve_constrained_direct(
    positions, forces, heights, consts, work, matrix, lower, settings, floats, ints, general, handles, out, pairs,
    excluded, slack,
):
    """The hot path with M linear force constraints (``matrix`` (M, 2B) @ F >= ``lower``), in one call.

    ``settings`` = [soft (0/1), slack_weight (N^2 per N)]. The QP's variables are x (K) and, when soft,
    the slacks s (M, in units of F_ref): H = blockdiag(2 (A'A + g I), 2 I), f = [-2 A'b + mu, w_s / F_ref],
    rows [unit(C) Ghat, I] >= lower / (|C_i| F_ref) with Ghat = G w_max / F_ref. Rows with NaN/inf
    entries or zero norm are dropped (lower -inf). ``floats``, ``ints``, ``general``, ``handles`` are
    those of a :class:`DirectQP` with n = K (+ M) variables and M general rows. ``slack`` gets s in N.
    """
    coils = int(consts[_C_COILS])
    count = matrix.shape[0]
    soft = settings[0] > 0.0
    n = coils + count if soft else coils
    m = n + count
    H = floats[: n * n].reshape((n, n))
    f = floats[n * n : n * n + n]
    upper = floats[n * n + n : n * n + n + m]
    low = floats[n * n + n + m : n * n + n + 2 * m]
    x = floats[n * n + n + 2 * m : n * n + 2 * n + 2 * m]
    sense = ints[RESULT_INTS : RESULT_INTS + m]
    for i in range(n):
        for j in range(n):
            H[i, j] = 0.0
    code = _prepare(positions, forces, heights, consts, work, H[:coils, :coils], f[:coils], upper[:coils], sense[:coils])
    if code != _CODE_OK:
        return code
    fref = consts[_C_FREF]
    for k in range(coils):
        low[k] = 0.0
    for i in range(coils, n):  # slack variables
        H[i, i] = 2.0
        f[i] = settings[1] / fref
        upper[i] = INFINITY
        low[i] = 0.0
        sense[i] = ACTIVE_AT_LOWER
    G = work[: 2 * int(consts[_C_BALLS]) * coils].reshape((2 * int(consts[_C_BALLS]), coils))
    gain = consts[_C_WMAX] / fref
    ceiling = 10.0 * consts[_C_FLIM] / fref
    for i in range(count):
        norm = 0.0
        for r in range(matrix.shape[1]):
            norm += matrix[i, r] * matrix[i, r]
        norm = math.sqrt(norm)
        usable = math.isfinite(norm) and norm > 0.0 and not math.isnan(lower[i])
        for k in range(coils):
            acc = 0.0
            if usable:
                for r in range(matrix.shape[1]):
                    acc += matrix[i, r] * G[r, k]
                acc *= gain / norm
            general[i, k] = acc
        for j in range(coils, n):
            general[i, j] = 1.0 if j - coils == i else 0.0
        # An unreachable lower bound (even +inf) stays finite: hard -> infeasible, soft -> finite slack.
        bound = lower[i] / norm / fref if usable else -INFINITY
        low[n + i] = min(max(bound, -INFINITY), ceiling)
        upper[n + i] = INFINITY
        sense[n + i] = 0
    flag = numba_update_ldp(UPDATE_ALL, handles[0], handles[1])
    if flag < 0:
        out[-1] = flag
        return _CODE_INFEASIBLE if (flag == -1 and not soft) else _CODE_SOLVER_FAILED
    numba_solve(handles[2], handles[0])
    exitflag = ints[RESULT_EXITFLAG]
    out[-1] = exitflag
    out[-2] = ints[RESULT_ITERATIONS]
    if exitflag < 1:
        return _CODE_INFEASIBLE if (exitflag == -1 and not soft) else _CODE_SOLVER_FAILED
    _finish(consts, work, x[:coils], upper[:coils], out, pairs, excluded)
    for i in range(count):
        slack[i] = max(x[coils + i], 0.0) * fref if soft else 0.0
    return _CODE_OK


_CODE_NOT_HANDLED = -1
"""Returned by :func:`_solve_one_soft_row` when the problem goes to DAQP instead."""
_ROOT_TOLERANCE = 1e-13
"""|h(lambda)| (scaled force units) at which the soft row's multiplier counts as found."""
_LARGEST_SLACK_WEIGHT = 1e6
"""rho = slack_weight / F_ref above which the soft row goes to DAQP (see _solve_one_soft_row)."""


@numba.njit(cache=True)
def _row_value(A, b, shifted, d, c, g, mu, upper, state, x, target, scratch, max_iterations, lam, rho, bound):
    """h(lambda) = c'x(lambda) + s(lambda) - l of one soft row, x(lambda) the box optimum for b + lambda d / 2.

    Returns (h, dh/dlambda on the current piece, box iterations or -1).
    """
    rows, coils = A.shape
    for r in range(rows):
        shifted[r] = b[r] + 0.5 * lam * d[r]
    iterations = _solve_box_active_set(A, shifted, g, mu, upper, state, x, target, scratch, max_iterations)
    value = -bound + max(0.0, 0.5 * (lam - rho))
    for k in range(coils):
        value += c[k] * x[k]
    if iterations < 0:
        return value, 0.0, iterations
    # Slope on this piece: dx_F/dlambda = (g I + A_F'A_F)^-1 A_F'd / 2 (L of the final sets is still in
    # scratch), so h' = c_F'dx_F/dlambda + s'(lambda).
    L = scratch[: rows * rows].reshape((rows, rows))
    y = scratch[rows * rows + rows : rows * rows + 2 * rows]
    rhs = scratch[rows * rows + 2 * rows : rows * rows + 2 * rows + coils]
    rate = scratch[rows * rows + 2 * rows + coils : rows * rows + 2 * rows + 2 * coils]
    for k in range(coils):
        if state[k] == _FREE:
            rhs[k] = 0.5 * c[k]  # A_F'd / 2, as c = A'd
    _woodbury_solve(A, g, state, L, y, rhs, rate)
    slope = 0.5 if lam > rho else 0.0
    for k in range(coils):
        if state[k] == _FREE:
            slope += c[k] * rate[k]
    return value, slope, iterations


@numba.njit(cache=True)
def _solve_one_soft_row(positions, forces, heights, consts, work, row, lower, slack_weight, state, row_state,
                        memory, max_iterations, out, pairs, excluded, slack):
    """The QP with one soft force row (``row`` (2B,) @ F + s >= ``lower``) by its dual, on the box solver.

    Same problem as :func:`_solve_constrained_direct` with M = 1: in scaled units, minimize
    x'(A'A + g I)x - 2 b'A x + mu 1'x + s^2 + rho s subject to c'x + s >= l, s >= 0 and the box.
    The row c = A'd lies in the row space of A (it constrains forces), so for a multiplier
    lambda >= 0 the Lagrangian's minimum over x is the box QP with b + lambda d / 2 (the fast
    active-set solver, warm) and over s is s = max(0, (lambda - rho) / 2). h(lambda) = c'x + s - l
    is continuous, nondecreasing and piecewise linear; the optimum is lambda = 0 if h(0) >= 0, else
    the root of h, bracketed by [0, rho - 2 h(0)] (s alone closes the gap there) and found by
    Newton's method with the slope of the current piece (one more Woodbury solve), safeguarded by
    bisection: exact in one step once on the root's piece. Warm starts: ``state`` holds the box
    solver's sets for lambda = 0, ``row_state`` those at the last root and ``memory[0]`` that root
    (NaN: none), the first point tried, so a loop whose problem moves little ends in one or two
    Newton steps. Returns a
    _CODE_*, or _CODE_NOT_HANDLED (DAQP takes the problem) if the iterations run out.
    """
    coils, balls, x, upper, target, scratch = _box_views(consts, work)
    rows = 2 * balls
    code = _build(positions, forces, heights, consts, work, upper)
    if code != _CODE_OK:
        return code
    _, _, _, _, row_gain, _, _, G, A, b, _ = _unpack(consts, work)
    fref = consts[_C_FREF]
    gain = consts[_C_WMAX] / fref
    norm = 0.0
    for r in range(rows):
        norm += row[r] * row[r]
    norm = math.sqrt(norm)
    if not (math.isfinite(norm) and norm > 0.0 and not math.isnan(lower)):
        return _CODE_NOT_HANDLED  # a row to drop: DAQP's path handles it
    for j in range(balls):
        if not row_gain[j] > 0.0:
            return _CODE_NOT_HANDLED
    c = np.empty(coils)
    d = np.empty(rows)
    shifted = np.empty(rows)
    for r in range(rows):
        d[r] = row[r] / norm * gain / row_gain[r // 2]  # c = A'd, as A = G row_gain
    for k in range(coils):
        acc = 0.0
        for r in range(rows):
            acc += row[r] * G[r, k]
        c[k] = acc * gain / norm
    bound = min(lower / norm / fref, 10.0 * consts[_C_FLIM] / fref)
    rho = slack_weight / fref
    if rho > _LARGEST_SLACK_WEIGHT:
        # The root sits near lambda = rho, where s = (lambda - rho) / 2 and b + lambda d / 2 lose
        # their digits: DAQP solves the primal instead.
        return _CODE_NOT_HANDLED
    g, mu = consts[_C_G], consts[_C_MU]
    total = 0
    h, slope, iterations = _row_value(A, b, shifted, d, c, g, mu, upper, state, x, target, scratch,
                                      max_iterations, 0.0, rho, bound)
    if iterations < 0:
        return _CODE_NOT_HANDLED
    total += iterations
    lam = 0.0
    if h < -_ROOT_TOLERANCE:
        # Safeguarded Newton on the piecewise-linear h: exact in one step once on the root's piece;
        # a step that leaves the bracket (low, high) is replaced by bisection.
        low, high = 0.0, rho - 2.0 * h
        found = False
        for attempt in range(100):
            step = lam - h / slope if slope > 0.0 else rho  # no slope (x saturated): where s starts
            if attempt == 0 and low < memory[0] < high:
                step = memory[0]  # the last root first
            lam = step if low < step < high else 0.5 * (low + high)
            h, slope, iterations = _row_value(A, b, shifted, d, c, g, mu, upper, row_state, x, target, scratch,
                                              max_iterations, lam, rho, bound)
            if iterations < 0:
                return _CODE_NOT_HANDLED
            total += iterations
            if abs(h) <= _ROOT_TOLERANCE or high - low <= 1e-15 * high:
                found = True
                break
            if h < 0.0:
                low = lam
            else:
                high = lam
        if not found:
            return _CODE_NOT_HANDLED
        memory[0] = lam
    out[-1] = 1.0
    out[-2] = total
    _finish(consts, work, x, upper, out, pairs, excluded)
    slack[0] = max(0.0, 0.5 * (lam - rho)) * fref
    return _CODE_OK


# --------------------------------------------------------------------------- the allocator


def peak_coil_force(model: CoilModel, ball: int = 0) -> float:
    """Peak horizontal force of one fully excited coil on the flat (N): at r = d / sqrt(5).

    |F| = w_max |c| r / (r^2 + d^2)^3 is largest where d/dr vanishes, r^2 + d^2 = 6 r^2.
    """
    d = model.height
    r = d / math.sqrt(5.0)
    return float(model.w_max * abs(model.scale[ball]) * r / (r * r + d * d) ** 3)


class Allocator:
    """Force allocation for a fixed platform and ball count, built once, solved every step.

    An Allocator owns preallocated buffers and live DAQP workspaces: use one per thread. Results
    are fresh arrays, never views of those buffers, unless ``reuse_results`` is set.

    Parameters
    ----------
    platform : magman.config.Platform
    ball_count : int
        B; the balls are ``platform.with_ball_count(B).balls``.
    exclusion_radius : float, optional
        Coils closer than this (m) to any ball stay off. Default: the coil radius r_c for one ball,
        r_c / 5 for several (thesis §5.6-5.7).
    activation_penalty : float, optional
        lambda (N^2 per fully excited coil); default :data:`DEFAULT_ACTIVATION_PENALTY`.
    regularization : float, optional
        gamma (N^2 per fully excited coil squared); must be > 0. Default 1e-6.
    force_weights : (B,) array, optional
        Q = diag(q_b, q_b): relative weight of each ball's force error (default 1).
    reach : float, optional
        A ball farther than this (m) from every coil is "off-surface". Default 3 pitches.
    saturation_tolerance, saturation_fraction : float
        The "saturated" test |F - F_des| > tolerance + fraction |F_des| (N, -).
    force_limit : float, optional
        Desired forces are shortened to at most this (N). Default 100 x the peak coil force.
    use_c_interface : bool
        Call DAQP's C functions directly when their layout is known (default); False: ``daqp.solve``.
    reuse_results : bool
        Every :meth:`solve` returns the same :class:`AllocationResult` object, its arrays
        overwritten in place: no allocation per call (a real-time tick), for callers that are done
        with a result before the next solve (copy what you keep). Default False: fresh arrays.
    """

    def __init__(
        self,
        platform,
        ball_count: int = 1,
        exclusion_radius: float | None = None,
        activation_penalty: float | None = None,
        *,
        regularization: float | None = None,
        force_weights: ArrayLike | None = None,
        reach: float | None = None,
        saturation_tolerance: float = DEFAULT_SATURATION_TOLERANCE,
        saturation_fraction: float = DEFAULT_SATURATION_FRACTION,
        force_limit: float | None = None,
        use_c_interface: bool = True,
        reuse_results: bool = False,
    ):
        if int(ball_count) < 1:
            raise ValueError(f"ball_count = {ball_count}: must be >= 1")
        self.platform = platform.with_ball_count(int(ball_count))
        self.ball_count = B = int(ball_count)
        self.model = CoilModel.from_platform(self.platform)
        coil_radius = platform.coils.radius
        if exclusion_radius is None:
            exclusion_radius = coil_radius if B == 1 else coil_radius / 5.0
        self.exclusion_radius = float(exclusion_radius)
        self.activation_penalty = DEFAULT_ACTIVATION_PENALTY if activation_penalty is None else float(activation_penalty)
        self.regularization = DEFAULT_REGULARIZATION if regularization is None else float(regularization)
        if not self.regularization > 0:
            raise ValueError(f"regularization = {regularization}: must be > 0 (it makes the optimum unique)")
        if not self.activation_penalty >= 0:
            raise ValueError(f"activation_penalty = {activation_penalty}: must be >= 0")
        weights = np.ones(B) if force_weights is None else np.asarray(force_weights, dtype=float)
        if weights.shape != (B,) or not np.all(weights > 0):
            raise ValueError(f"force_weights = {force_weights}: must be {B} positive numbers")
        self.force_weights = weights

        self.coil_positions = np.ascontiguousarray(self.model.positions, dtype=float)
        self.coil_count = K = self.coil_positions.shape[0]
        self.w_max = self.model.w_max
        self.i_max = self.model.i_max
        self.coefficients = self.model.coefficients
        self.force_scale = peak_coil_force(self.model)  # F_ref (N)
        self.scale = np.ascontiguousarray(self.model.scale, dtype=float)  # c * force_scale per ball
        self.reach = DEFAULT_REACH_PITCHES * platform.coils.pitch if reach is None else float(reach)
        self.rho_max = np.array([centre_profile(platform.surface, ball.radius).rho_max for ball in self.platform.balls])
        self.force_limit = DEFAULT_FORCE_LIMIT_FACTOR * self.force_scale if force_limit is None else float(force_limit)
        self.saturation_tolerance = float(saturation_tolerance)
        self.saturation_fraction = float(saturation_fraction)
        self._default_heights = np.full(B, self.model.height)
        self._pair_shape = (B, 2)

        root_q = np.sqrt(weights)
        self._mu = self.activation_penalty / self.force_scale**2
        self._g = self.regularization / self.force_scale**2
        header = np.zeros(_C_HEADER)
        header[[_C_WMAX, _C_IMAX, _C_A, _C_B3, _C_FREF, _C_MU, _C_G]] = (
            self.w_max, self.i_max, *self.coefficients, self.force_scale, self._mu, self._g,
        )
        header[[_C_EXCL2, _C_REACH2, _C_FLIM, _C_SATTOL, _C_SATFRAC, _C_COILS, _C_BALLS]] = (
            self.exclusion_radius**2, self.reach**2, self.force_limit, self.saturation_tolerance,
            self.saturation_fraction, K, B,
        )
        consts = np.concatenate([
            header, self.coil_positions.ravel(), self.scale,
            root_q * self.w_max / self.force_scale,  # A = sqrt(Q) G w_max / F_ref
            root_q / self.force_scale,  # b = sqrt(Q) F / F_ref
            self.rho_max,
        ])
        rows = 2 * B
        self._out_size = 3 * K + 4
        # One float arena holds consts, work (G, A, b, desired; then the screened QP's x, upper, a'b and
        # residual, see _solve_screened), out, pairs, the heights and the DAQP family's arrays, and one
        # int arena their offsets, the family's table and the screened set: the hot-path kernel takes
        # six arguments instead of twelve (numba's dispatch costs ~0.3 us per argument).
        family_floats = DirectQPFamily.float_size(K) if K <= MAX_SCREENED_COILS else 0
        work_size = 2 * rows * K + 2 * rows + 3 * K + rows + active_set_scratch_size(rows, K)
        sizes = [len(consts), work_size, self._out_size, 4 * B, B, family_floats]
        bounds = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self._arena = np.zeros(int(bounds[-1]))
        views = [self._arena[bounds[i] : bounds[i + 1]] for i in range(len(sizes))]
        self._consts, self._work, self._out, pairs, self._heights, family_buffer = views
        self._consts[:] = consts
        self._pairs = pairs.reshape(2 * B, 2)
        self._heights[:] = self._default_heights
        self._custom_heights = False
        self._G = self._work[: rows * K].reshape(rows, K)
        self._A = self._work[rows * K : 2 * rows * K].reshape(rows, K)
        self._b = self._work[2 * rows * K : 2 * rows * K + rows]
        self._qp = DirectQP(K, use_c=use_c_interface)
        self._fused = self._qp.direct and c_interface_available()
        # The screened QP keeps a DAQP workspace per size 1..K (sum of n^2 floats): small arrays only.
        self._family = DirectQPFamily(K, floats=family_buffer) if self._fused and K <= MAX_SCREENED_COILS else None
        self._screened = self._family is not None and self._family.direct
        table_size = 5 * (K + 1)
        self._index = np.zeros(len(bounds) + table_size + K, dtype=np.int64)
        self._index[: len(bounds)] = bounds
        if self._family is not None:
            self._index[len(bounds) : len(bounds) + table_size] = self._family.table.ravel()
        self._members = self._index[len(bounds) + table_size :]
        self._members[:1] = -1  # the active-set solver's sets, kept between solves (-1: start cold)
        self._active_set_iterations = _ACTIVE_SET_ITERATIONS * K
        # One soft row's warm start (see _solve_one_soft_row): the sets at the last root, and that root.
        self._row_state = np.full(K, -1, dtype=np.int64)
        self._row_memory = np.full(1, np.nan)
        self._constrained: dict[tuple[int, bool], DirectQP] = {}
        self._upper = self._qp.bupper  # the bounds of the coils' weights, x = w / w_max
        self._qp.blower[:] = 0.0
        self.reuse_results = bool(reuse_results)
        # Output buffers (u, w, current, objective, saturated, iterations, exit flag | force over residual
        # (2B, 2) | excluded (K,)): the kernels write these; fresh copies per solve unless reuse_results.
        self._excluded = np.zeros(K, dtype=np.bool_)
        self._result = AllocationResult(
            self._out[:K], self._out[K : 2 * K], self._out[2 * K : 3 * K], self._pairs[:B], "optimal", self._pairs[B:],
            math.nan, 0, self._excluded, _NO_SLACK,
        )

    def reset(self) -> None:
        """Forget the previous optimum's active sets: the next solve starts cold (as a new Allocator).

        Results do not depend on the start beyond round-off (the optimum is unique); a loop that is
        reset calls this so that it repeats bit for bit.
        """
        self._members[:1] = -1
        self._row_state[:1] = -1
        self._row_memory[0] = math.nan

    @property
    def direct(self) -> bool:
        """True when DAQP is called through its C functions (else through ``daqp.solve``)."""
        return self._qp.direct

    # ------------------------------------------------------------------ the hot path

    def solve(
        self,
        positions: ArrayLike,
        forces: ArrayLike,
        constraints: LinearForceConstraints | None = None,
        heights: ArrayLike | None = None,
    ) -> AllocationResult:
        """Excitations for desired ``forces`` (B, 2) N on balls at ``positions`` (B, 2) m.

        ``heights`` (B,) are the ball-centre heights above the coil plane (default d, the flat).
        Never raises for bad numbers: see the module docstring for the statuses.
        """
        K, B = self.coil_count, self.ball_count
        out, pairs, excluded = self._out, self._pairs, self._excluded  # force (B, 2) above residual (B, 2)
        if self._screened and constraints is None:
            p = self._as_pairs(positions, "positions")
            F = self._as_pairs(forces, "forces")
            if heights is not None or self._custom_heights:
                self._set_heights(heights)
            code = _solve_screened_packed(p, F, self._arena, self._index, self._family.ints, excluded,
                                          self._active_set_iterations)
            if code != _CODE_OK:
                return self._all_off(_CODE_STATUS[code])
            slack = _NO_SLACK
        elif self._fused and constraints is not None:
            p, F, z = self._inputs(positions, forces, heights)
            matrix, lower = self._constraint_arrays(constraints)
            slack = np.zeros(matrix.shape[0])
            code = _CODE_NOT_HANDLED
            if self._screened and matrix.shape[0] == 1 and constraints.soft:
                # One soft row (two balls' barrier): its dual on the box solver, DAQP if that fails.
                code = _solve_one_soft_row(p, F, z, self._consts, self._work, matrix[0], float(lower[0]),
                                           float(constraints.slack_weight), self._members, self._row_state,
                                           self._row_memory, self._active_set_iterations, out, pairs, excluded,
                                           slack)
            if code == _CODE_NOT_HANDLED:
                qp = self._constrained_qp(matrix.shape[0], bool(constraints.soft))
                settings = np.array([1.0 if constraints.soft else 0.0, float(constraints.slack_weight)])
                code = _solve_constrained_direct(
                    p, F, z, self._consts, self._work, matrix, lower, settings, qp.floats, qp.ints, qp.A, qp.handles,
                    out, pairs, excluded, slack,
                )
            if code != _CODE_OK:
                return self._all_off(_CODE_STATUS[code])
        else:
            code = self._prepare(positions, forces, heights)
            if code != _CODE_OK:
                return self._all_off(_CODE_STATUS[code])
            if constraints is None:
                exitflag, iterations = self._qp.solve()
                x, slack = self._qp.x, _NO_SLACK
            else:
                x, slack, exitflag, iterations = self._solve_constrained(constraints)
                if exitflag == -1 and not constraints.soft:
                    return self._all_off("infeasible")
            if exitflag < 1:
                return self._all_off("solver-failed")
            _finish(self._consts, self._work, x, self._upper, out, pairs, excluded)
            out[-2] = iterations
        status = "saturated" if out[-3] > 0 else "optimal"
        if slack.size and slack.max() > RELAXED_SLACK:
            status = "relaxed"
        if self.reuse_results:
            result = self._result
            result.status = status
            result.objective = float(out[-4])
            result.iterations = int(out[-2])
            result.constraint_slack = slack
            return result
        out, pairs, excluded = out.copy(), pairs.copy(), excluded.copy()
        return AllocationResult(
            out[:K], out[K : 2 * K], out[2 * K : 3 * K], pairs[:B], status, pairs[B:], float(out[-4]), int(out[-2]),
            excluded, slack,
        )

    def _set_heights(self, heights) -> None:
        """Ball-centre heights for the packed kernel: ``heights`` (B,), or back to the default for None."""
        if heights is None:
            self._heights[:] = self._default_heights
            self._custom_heights = False
            return
        z = np.asarray(heights, dtype=np.float64).reshape(-1)
        if z.shape != (self.ball_count,):
            raise ValueError(f"heights: expected shape ({self.ball_count},), got {np.shape(heights)}")
        self._heights[:] = z
        self._custom_heights = True

    def _inputs(self, positions, forces, heights) -> tuple[Array, Array, Array]:
        p = self._as_pairs(positions, "positions")
        F = self._as_pairs(forces, "forces")
        if heights is None:
            return p, F, self._default_heights
        z = np.asarray(heights, dtype=np.float64).reshape(-1)
        if z.shape != (self.ball_count,):
            raise ValueError(f"heights: expected shape ({self.ball_count},), got {np.shape(heights)}")
        return p, F, np.ascontiguousarray(z)

    def _prepare(self, positions, forces, heights) -> int:
        p, F, z = self._inputs(positions, forces, heights)
        qp = self._qp
        return _prepare(p, F, z, self._consts, self._work, qp.H, qp.f, qp.bupper, qp.sense)

    def _constraint_arrays(self, constraints: LinearForceConstraints) -> tuple[Array, Array]:
        matrix = np.ascontiguousarray(constraints.matrix, dtype=np.float64)
        lower = np.ascontiguousarray(constraints.lower, dtype=np.float64).reshape(-1)
        rows = 2 * self.ball_count
        if matrix.ndim != 2 or matrix.shape[1] != rows or lower.shape != (matrix.shape[0],):
            raise ValueError(
                f"constraints: matrix must be (M, {rows}) and lower (M,), got {matrix.shape} and {lower.shape}"
            )
        return matrix, lower

    def _constrained_qp(self, count: int, soft: bool) -> DirectQP:
        """A live DAQP workspace per (constraint count, soft), made on first use."""
        key = (count, soft)
        qp = self._constrained.get(key)
        if qp is None:
            qp = DirectQP(self.coil_count + (count if soft else 0), count)
            self._constrained[key] = qp
        return qp

    def _solve_constrained(self, constraints: LinearForceConstraints):
        """The constrained QP assembled with numpy and solved by ``daqp.solve`` (the fallback path)."""
        matrix, lower = self._constraint_arrays(constraints)
        k = self.coil_count
        count = matrix.shape[0]
        # Rows with NaN/inf entries or zero rows carry no usable constraint: they are dropped (lower -inf).
        with np.errstate(all="ignore"):
            norms = np.linalg.norm(matrix, axis=1)
            usable = np.isfinite(norms) & (norms > 0) & ~np.isnan(lower)
            safe_norms = np.where(usable, norms, 1.0)
            unit = np.where(usable[:, None], matrix / safe_norms[:, None], 0.0)
            # matrix @ F >= lower  <=>  unit @ (F_ref Ghat x) >= lower / norm, Ghat = G w_max / F_ref.
            rows_x = unit @ (self._G * (self.w_max / self.force_scale))
            bound = np.where(usable, lower / safe_norms / self.force_scale, -INFINITY)
        # An unreachable lower bound (even +inf) stays finite: hard -> infeasible, soft -> a finite slack.
        bound = np.clip(bound, -INFINITY, 10.0 * self.force_limit / self.force_scale)
        H0, f0, upper0 = self._qp.H, self._qp.f, self._upper[:k]
        if constraints.soft:
            n = k + count
            H = np.zeros((n, n))
            H[:k, :k] = H0
            H[k:, k:] = 2.0 * np.eye(count)
            f = np.concatenate([f0, np.full(count, float(constraints.slack_weight) / self.force_scale)])
            general = np.hstack([rows_x, np.eye(count)])
            upper = np.concatenate([upper0, np.full(count, INFINITY), np.full(count, INFINITY)])
            lower_b = np.concatenate([np.zeros(k), np.zeros(count), bound])
            sense = np.zeros(n + count, dtype=np.int32)
            sense[:n] = ACTIVE_AT_LOWER
        else:
            H, f, general = H0, f0, rows_x
            upper = np.concatenate([upper0, np.full(count, INFINITY)])
            lower_b = np.concatenate([np.zeros(k), bound])
            sense = np.zeros(k + count, dtype=np.int32)
            sense[:k] = ACTIVE_AT_LOWER
        x, _, exitflag, info = daqp.solve(H, f, general, upper, lower_b, sense)
        x = np.asarray(x, dtype=float)
        slack = np.maximum(x[k:], 0.0) * self.force_scale if constraints.soft else np.zeros(count)
        return np.ascontiguousarray(x[:k]), slack, int(exitflag), int(info.get("iterations", 0))

    def _all_off(self, status: str) -> AllocationResult:
        K, B = self.coil_count, self.ball_count
        if self.reuse_results:
            result = self._result
            self._out[: 3 * K] = 0.0
            self._pairs[:B] = 0.0
            self._pairs[B:] = math.nan
            self._excluded[:] = False
            result.status, result.objective, result.iterations, result.constraint_slack = status, math.nan, 0, _NO_SLACK
            return result
        return AllocationResult(
            np.zeros(K), np.zeros(K), np.zeros(K), np.zeros((B, 2)), status, np.full((B, 2), np.nan),
            math.nan, 0, np.zeros(K, dtype=bool), _NO_SLACK,
        )

    def _as_pairs(self, value: ArrayLike, name: str) -> Array:
        if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == self._pair_shape:
            return value if value.flags.c_contiguous else np.ascontiguousarray(value)
        try:
            array = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{name}: expected numbers of shape ({self.ball_count}, 2)") from None
        if array.shape != (self.ball_count, 2):
            if array.shape == (2,) and self.ball_count == 1:
                return np.ascontiguousarray(array.reshape(1, 2))
            raise ValueError(f"{name}: expected shape ({self.ball_count}, 2), got {array.shape}")
        return array if array.flags.c_contiguous else np.ascontiguousarray(array)

    # ------------------------------------------------------------------ helpers for checks

    def force_matrix(self, positions: ArrayLike, heights: ArrayLike | None = None) -> Array:
        """G(p) (2B, K) in N per unit weight, from the hot-path kernel (equals CoilModel.force_matrix)."""
        p = self._as_pairs(positions, "positions")
        z = self._default_heights if heights is None else np.ascontiguousarray(heights, dtype=float).reshape(-1)
        out = np.empty((2 * self.ball_count, self.coil_count))
        _force_matrix_kernel(p, z, self.coil_positions, self.scale, out)
        return out

    def reference_problem(
        self, positions: ArrayLike, forces: ArrayLike, heights: ArrayLike | None = None
    ) -> ReferenceProblem | None:
        """The scaled QP that :meth:`solve` hands DAQP (no constraints); None for invalid input."""
        if self._prepare(positions, forces, heights) != _CODE_OK:
            return None
        return ReferenceProblem(
            A=self._A.copy(), b=self._b.copy(), mu=self._mu, g=self._g, upper=self._upper[: self.coil_count].copy(),
            force_scale=self.force_scale,
        )


_CODE_STATUS = {
    _CODE_INVALID: "invalid-input", _CODE_OFF_SURFACE: "off-surface", _CODE_SOLVER_FAILED: "solver-failed",
    _CODE_INFEASIBLE: "infeasible",
}
_NO_SLACK = np.zeros(0)
_NO_SLACK.setflags(write=False)
RELAXED_SLACK = 1e-6
"""Slack (N) above which a soft constraint counts as violated (status "relaxed")."""


_ALLOCATORS: dict = {}


def allocate(
    platform,
    positions: ArrayLike,
    forces: ArrayLike,
    *,
    exclusion_radius: float | None = None,
    activation_penalty: float | None = None,
    constraints: LinearForceConstraints | None = None,
    heights: ArrayLike | None = None,
) -> AllocationResult:
    """One allocation (contract A): excitations for desired ``forces`` (B, 2) at ``positions`` (B, 2).

    Builds (and caches, per platform and settings) an :class:`Allocator`; use one directly in loops.
    """
    shape = np.shape(positions)
    ball_count = 1 if len(shape) == 1 else int(shape[0])
    key = (platform, ball_count, exclusion_radius, activation_penalty)
    try:
        allocator = _ALLOCATORS.get(key)
    except TypeError:  # an unhashable platform: no caching
        key, allocator = None, None
    if allocator is None:
        allocator = Allocator(platform, ball_count, exclusion_radius, activation_penalty)
        if key is not None:
            if len(_ALLOCATORS) > 16:
                _ALLOCATORS.clear()
            _ALLOCATORS[key] = allocator
    allocator.reset()  # a one-off call: no warm start from an earlier caller's problem
    return allocator.solve(positions, forces, constraints=constraints, heights=heights)
