"""Box-constrained ridge least squares by a primal active-set method, fast for a matrix with few rows.

The problem, with a matrix A (m, n), a vector b (m,), g > 0 and mu >= 0::

    minimize    |A x - b|^2 + g |x|^2 + mu sum_k x_k
    subject to  0 <= x_k <= upper_k            (upper_k = 0 holds x_k at 0)

It is the force allocation's QP in scaled units (:mod:`magman.actuation.problem`, docs/physics.md
§4): m = 2B force components for B balls, n = K coils, m << n. The objective is strictly convex
(g > 0), so the optimum is unique and the KKT conditions characterise it.

Method
------
A primal active set: the variables are split into *free* ones and ones *held* at a bound. Each
iteration minimizes over the free variables with the held ones fixed; if that minimizer leaves the
box, the solver steps as far towards it as the box allows and holds the variable that blocked it at
that bound; if it stays inside, the held variable whose multiplier has the wrong sign (the worst
one) is freed. It ends when no multiplier has the wrong sign (:data:`KKT_TOLERANCE`), at the optimum.

The minimizer over the free set F solves (g I + A_F'A_F) x_F = A_F'(b - A_W x_W) - mu / 2. A has
only m rows, so the Woodbury identity turns that n x n system into one Cholesky factorization of
g I + A_F A_F' (m x m): O(n m^2) per iteration, independent of how many variables are free. That is
why this solver is fast where A has few rows, and slow (an m x m factor per iteration, m^3) for a
tall A; there an n x n method is the better tool. The 1 / g of the Woodbury form amplifies round-off
by about |A|^2 / g, so one step of iterative refinement follows each solve; the solver gives up
(see below) when a Cholesky pivot is lost, i.e. when g is so small next to |A|^2 that the round-off of
A_F A_F' (about 1e-16 |A|^2 per entry) swamps it. The allocation's g is ~1e-6 with |A| <= 1.

Warm start
----------
The sets travel in an int64 array ``state`` (one of :data:`AT_LOWER`, :data:`AT_UPPER`, :data:`FREE`
per variable). ``state[0] = COLD`` starts from x = 0 with everything held at 0. Any other ``state``
(the one the previous solve left) starts from those sets, so a sequence of problems whose optimum
moves little (a control loop) ends in one or two iterations. The returned x is the minimizer of its
final sets, a function of those sets alone, so the answer does not depend on the start (bar ties
within the KKT tolerance).

Failure
-------
The iteration count is capped. If the cap is reached, or a Cholesky pivot or the free minimizer is
lost to round-off, the solver reports failure (the kernels return -1, :func:`solve_box_qp` says
``converged=False``); x is then the last iterate, inside the box but not the optimum. The
allocation hands such a problem to DAQP. Variables with upper 0 never leave 0.

Two levels of interface: :func:`solve_box_qp` for plain arrays, and the numba kernels
:func:`solve_active_set` / :func:`solve_free_system` on a preallocated workspace
(:func:`workspace_layout`) for compiled callers on a hot path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from magman.packing import PackedLayout, field1, field2

AT_LOWER, AT_UPPER, FREE = 0, 1, 2
"""A variable's place in the active set: held at 0, held at its upper bound, free."""
COLD = -1
"""``state[0] = COLD`` asks for a cold start (x = 0, every variable held at 0)."""
KKT_TOLERANCE = 1e-10
"""A held variable is freed when its multiplier has the wrong sign by more than this (gradient units)."""
ITERATIONS_PER_VARIABLE = 4
"""Default iteration cap per variable (the allocation finds its optimum in about one per coil used)."""


def workspace_layout(rows: int, variables: int) -> PackedLayout:
    """The workspace of :func:`solve_active_set` for A of shape (``rows``, ``variables``).

    The settings (written by the caller): ``regularization`` g, ``linear_penalty`` mu,
    ``max_iterations``. Scratch: ``target`` the free set's minimizer, ``factor`` the Cholesky factor
    of g I + A_F A_F' (valid after a successful solve, for :func:`solve_free_system`), ``row_work``
    and ``row_solve`` (m), ``rhs`` and ``refinement`` (n).
    """
    return PackedLayout(
        "box QP workspace", regularization=(), linear_penalty=(), max_iterations=(),
        target=variables, factor=(rows, rows), row_work=rows, row_solve=rows, rhs=variables, refinement=variables,
    )


_NAMES = workspace_layout(1, 1).names
REGULARIZATION, LINEAR_PENALTY, MAX_ITERATIONS = (_NAMES.index(n) for n in ("regularization", "linear_penalty",
                                                                            "max_iterations"))
"""Field numbers of the settings in :func:`workspace_layout` (rows of its table)."""
_TARGET, _FACTOR, _ROW_WORK, _ROW_SOLVE, _RHS, _REFINEMENT = (
    _NAMES.index(n) for n in ("target", "factor", "row_work", "row_solve", "rhs", "refinement")
)
WORKSPACE_FIELDS = len(_NAMES)
"""Fields of :func:`workspace_layout`: a larger layout that starts with them can pass its first
``WORKSPACE_FIELDS`` table rows to the kernels."""


@numba.njit(cache=True)
def misfit(A, b, x, out):
    """out = A x - b."""
    rows, coils = A.shape
    for r in range(rows):
        acc = -b[r]
        for k in range(coils):
            acc += A[r, k] * x[k]
        out[r] = acc


@numba.njit(cache=True)
def _free_product(A, state, vector, out):
    """out = A_F vector_F: the columns of the free variables only."""
    rows, coils = A.shape
    for r in range(rows):
        acc = 0.0
        for k in range(coils):
            if state[k] == FREE:
                acc += A[r, k] * vector[k]
        out[r] = acc


@numba.njit(cache=True)
def _woodbury_solve(A, g, state, L, y, rhs, out):
    """out_F = (g I + A_F'A_F)^-1 rhs_F by the Woodbury identity: (rhs_F - A_F' y) / g with L L' y = A_F rhs_F.

    L is the Cholesky factor of g I + A_F A_F' (m x m); only the free variables take part.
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
        if state[k] == FREE:
            acc = rhs[k]
            for r in range(rows):
                acc -= A[r, k] * y[r]
            out[k] = acc / g


@numba.njit(cache=True)
def _free_minimizer(A, b, upper, state, work, table) -> bool:
    """Minimizer over the free variables with the others held at their bounds, into ``target``.

    With F the free variables and the held ones at x_W: (g I + A_F'A_F) x_F = A_F'(b - A_W x_W) - mu / 2,
    solved in the Woodbury form (one m x m Cholesky factorization) and refined once. False when a
    pivot or the result is lost to round-off.
    """
    rows, coils = A.shape
    g = work[table[REGULARIZATION, 0]]
    mu = work[table[LINEAR_PENALTY, 0]]
    target = field1(work, table, _TARGET)
    L = field2(work, table, _FACTOR)
    e = field1(work, table, _ROW_WORK)
    y = field1(work, table, _ROW_SOLVE)
    rhs = field1(work, table, _RHS)
    residual = field1(work, table, _REFINEMENT)
    for r in range(rows):
        acc = b[r]
        for k in range(coils):
            if state[k] == AT_UPPER:
                acc -= A[r, k] * upper[k]
        e[r] = acc
    for i in range(rows):  # Cholesky of g I + A_F A_F' (positive definite: g > 0)
        for j in range(i + 1):
            acc = g if i == j else 0.0
            for k in range(coils):
                if state[k] == FREE:
                    acc += A[i, k] * A[j, k]
            for m in range(j):
                acc -= L[i, m] * L[j, m]
            if i == j:
                # A pivot lost to round-off (g far below the precision of A_F A_F'): give up.
                if not acc > 0.5 * g:
                    return False
                L[i, j] = math.sqrt(acc)
            else:
                L[i, j] = acc / L[j, j]
    for k in range(coils):
        if state[k] == FREE:
            acc = -0.5 * mu
            for r in range(rows):
                acc += A[r, k] * e[r]
            rhs[k] = acc
    _woodbury_solve(A, g, state, L, y, rhs, target)
    _free_product(A, state, target, e)  # e <- A_F x (e is not needed any more)
    for k in range(coils):
        if state[k] == FREE:
            acc = rhs[k] - g * target[k]
            for r in range(rows):
                acc -= A[r, k] * e[r]
            residual[k] = acc
    _woodbury_solve(A, g, state, L, y, residual, rhs)  # the correction, in rhs
    for k in range(coils):
        if state[k] == FREE:
            target[k] += rhs[k]
            if not math.isfinite(target[k]):
                return False
    return True


@numba.njit(cache=True)
def solve_active_set(A, b, upper, state, x, work, table):
    """The optimum of the box QP (module docstring) into ``x``; returns the iteration count, -1 on failure.

    ``A`` (m, n), ``b`` (m,), ``upper`` (n,) >= 0, ``state`` (n,) int64 (the warm start in, the final
    sets out; ``state[0] = COLD``: cold start), ``x`` (n,) out; ``work`` holds the fields of
    :func:`workspace_layout` (m, n), settings included, and ``table`` is their table (offsets into
    ``work``). Failure (-1): the iteration cap, or a pivot or minimizer lost to round-off; x is then
    the last iterate.
    """
    rows, coils = A.shape
    g = work[table[REGULARIZATION, 0]]
    mu = work[table[LINEAR_PENALTY, 0]]
    max_iterations = int(work[table[MAX_ITERATIONS, 0]])
    target = field1(work, table, _TARGET)
    warm = state[0] >= 0
    for k in range(coils):
        x[k] = 0.0
        if warm and upper[k] > 0.0 and (state[k] == FREE or state[k] == AT_UPPER):
            if state[k] == AT_UPPER:
                x[k] = upper[k]
            continue
        state[k] = AT_LOWER
    for iteration in range(1, max_iterations + 1):
        if not _free_minimizer(A, b, upper, state, work, table):
            return -1
        alpha = 1.0
        blocking = -1
        blocking_state = AT_LOWER
        for k in range(coils):
            if state[k] != FREE:
                continue
            step = target[k] - x[k]
            if target[k] < 0.0 and step < 0.0:
                ratio = -x[k] / step
                if ratio < alpha:
                    alpha, blocking, blocking_state = ratio, k, AT_LOWER
            elif target[k] > upper[k] and step > 0.0:
                ratio = (upper[k] - x[k]) / step
                if ratio < alpha:
                    alpha, blocking, blocking_state = ratio, k, AT_UPPER
        if blocking >= 0:
            for k in range(coils):
                if state[k] == FREE:
                    x[k] += alpha * (target[k] - x[k])
            state[blocking] = blocking_state
            x[blocking] = 0.0 if blocking_state == AT_LOWER else upper[blocking]
            continue
        # Whole step: optimal on this face. x is the face's minimizer itself, a function of the sets
        # alone, so the result does not depend on the path (the start) that found them. Check the
        # multipliers of the held variables.
        for k in range(coils):
            if state[k] == FREE:
                x[k] = target[k]
        residual = field1(work, table, _ROW_WORK)
        misfit(A, b, x, residual)
        worst = KKT_TOLERANCE
        release = -1
        for k in range(coils):
            if state[k] == FREE or upper[k] <= 0.0:
                continue
            acc = 0.0
            for r in range(rows):
                acc += A[r, k] * residual[r]
            gradient = 2.0 * (acc + g * x[k]) + mu
            violation = -gradient if state[k] == AT_LOWER else gradient
            if violation > worst:
                worst, release = violation, k
        if release < 0:
            return iteration
        state[release] = FREE
    return -1


@numba.njit(cache=True)
def solve_free_system(A, state, work, table, rhs, out):
    """out_F = (g I + A_F'A_F)^-1 rhs_F for the free set F of ``state``, after a successful solve.

    Uses the Cholesky factor that :func:`solve_active_set` left in ``work`` for its final sets: the
    derivative of the optimum with respect to b is (g I + A_F'A_F)^-1 A_F' on the free set, which is
    what a caller that moves b (the soft-row dual) needs. Only the free entries of ``out`` are written.
    """
    g = work[table[REGULARIZATION, 0]]
    _woodbury_solve(A, g, state, field2(work, table, _FACTOR), field1(work, table, _ROW_SOLVE), rhs, out)


# --------------------------------------------------------------------------- plain-array interface


@dataclass(frozen=True)
class BoxQPSolution:
    """What :func:`solve_box_qp` found.

    ``x`` (n,) the solution (the optimum when ``converged``, else the last iterate: inside the box,
    not optimal); ``iterations`` active-set iterations taken (-1 when it did not converge); ``state``
    (n,) int64 the final sets, to pass as the next call's ``warm_start``.
    """

    x: NDArray[np.float64]
    iterations: int
    state: NDArray[np.int64]

    @property
    def converged(self) -> bool:
        return self.iterations >= 0


def solve_box_qp(
    A: ArrayLike,
    b: ArrayLike,
    upper: ArrayLike,
    *,
    regularization: float,
    linear_penalty: float = 0.0,
    warm_start: ArrayLike | None = None,
    max_iterations: int | None = None,
) -> BoxQPSolution:
    """Minimize |A x - b|^2 + g |x|^2 + mu sum(x) subject to 0 <= x <= upper (see the module docstring).

    Parameters
    ----------
    A : (m, n) array
        Fast when m is small (a cost of O(n m^2) per iteration); any shape works.
    b : (m,) array
    upper : (n,) array
        Upper bounds, finite and >= 0 (0 holds a variable at 0). The lower bound is 0 for every
        variable; for other lower bounds shift the variables (the linear term then differs per
        variable, which this solver does not take: use a general QP solver).
    regularization : float
        g > 0: makes the optimum unique. Near the round-off of A A' (~1e-16 |A|^2) the factorization
        loses its pivots (no convergence).
    linear_penalty : float
        mu >= 0 (any finite value works): a price per unit of sum(x), which favours sparse solutions.
    warm_start : (n,) int array, optional
        The ``state`` of an earlier solution of a similar problem: start from its sets (fewer
        iterations when the optimum moved little). The answer does not depend on it.
    max_iterations : int, optional
        Default :data:`ITERATIONS_PER_VARIABLE` x n (at least 10).

    Returns a :class:`BoxQPSolution`; never raises for a problem that does not converge (see
    ``converged``), only for arrays of the wrong shape or non-finite values (``ValueError``).
    """
    A = np.array(A, dtype=np.float64, order="C", ndmin=2)
    if A.ndim != 2:
        raise ValueError(f"A: expected a 2-d array, got shape {A.shape}")
    rows, n = A.shape
    b = np.ascontiguousarray(b, dtype=np.float64).reshape(-1)
    upper = np.ascontiguousarray(upper, dtype=np.float64).reshape(-1)
    if b.shape != (rows,) or upper.shape != (n,):
        raise ValueError(f"b and upper: expected shapes ({rows},) and ({n},), got {b.shape} and {upper.shape}")
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b)) and np.all(np.isfinite(upper))):
        raise ValueError("A, b and upper must be finite")
    if np.any(upper < 0):
        raise ValueError("upper: the bounds must be >= 0 (the lower bound is 0)")
    g, mu = float(regularization), float(linear_penalty)
    if not (math.isfinite(g) and g > 0 and math.isfinite(mu)):
        raise ValueError(f"regularization = {regularization} must be finite and > 0, linear_penalty finite")
    limit = max(ITERATIONS_PER_VARIABLE * n, 10) if max_iterations is None else int(max_iterations)
    state = np.zeros(n, dtype=np.int64)
    if warm_start is None:
        state[:1] = COLD
    else:
        state[:] = np.asarray(warm_start, dtype=np.int64).reshape(n)
        if n and state[0] != COLD and not np.all(np.isin(state, (AT_LOWER, AT_UPPER, FREE))):
            raise ValueError(f"warm_start: expected the state of an earlier solution ({AT_LOWER}, {AT_UPPER}, {FREE})")
    x = np.zeros(n)
    if n == 0:
        return BoxQPSolution(x, 0, state)
    layout = workspace_layout(rows, n)
    work, views = layout.new()
    views.regularization[()] = g
    views.linear_penalty[()] = mu
    views.max_iterations[()] = limit
    iterations = solve_active_set(A, b, upper, state, x, work, np.array(layout.table))
    return BoxQPSolution(x, int(iterations), state)
