"""The allocation QP handed to DAQP (:mod:`magman.actuation.daqp_direct`): the paths the box solver does not take.

* :func:`solve_screened`: the box QP by DAQP on a *screened* set of coils, when the active-set
  solver (:mod:`magman.actuation.box_qp`) did not finish; one live DAQP workspace per problem size
  (:class:`~magman.actuation.daqp_direct.DirectQPFamily`).
* :func:`fill_box_qp`: the full box QP, H = 2 (A'A + g I), f = -2 A'b + mu 1, for one DAQP workspace of
  K variables (arrays of more than :data:`magman.actuation.allocation.MAX_SCREENED_COILS` coils, and
  the path without DAQP's C functions, which solves it with ``daqp.solve``).
* :func:`solve_constrained`: the QP with M linear force constraints (hard, or soft with slacks) in a
  compiled kernel;
* :func:`solve_full_qp`: the full QP driven from Python, by :meth:`DirectQP.solve` or, with
  constraints, assembled with numpy for ``daqp.solve`` (:func:`solve_constrained_numpy`).

Kernels take the allocation problem's arena and table (:func:`magman.actuation.problem.problem_layout`).
"""

from __future__ import annotations

import math

import daqp
import numba
import numpy as np

from magman.packing import PackedLayout, field1, field2

from . import problem as P
from .box_qp import KKT_TOLERANCE, misfit
from .daqp_direct import ACTIVE_AT_LOWER, INFINITY, DirectQP, qp_arrays, qp_sense, qp_solve
from .problem import finish


def screened_layout(rows: int, coils: int, family_floats: int) -> PackedLayout:
    """The workspace of :func:`solve_screened`: the settings ``regularization`` g and
    ``linear_penalty`` mu (written by the caller), scratch ``correlation`` (K) and ``residual`` (2B),
    and ``family`` the floats of the DirectQPFamily (``family_floats`` of them)."""
    return PackedLayout(
        "screened DAQP workspace", regularization=(), linear_penalty=(), correlation=coils, residual=rows,
        family=family_floats,
    )


_NAMES = screened_layout(1, 1, 0).names
REGULARIZATION, LINEAR_PENALTY, FAMILY = (_NAMES.index(n) for n in ("regularization", "linear_penalty", "family"))
"""Field numbers of :func:`screened_layout` that callers write or hand to the DirectQPFamily."""
_CORRELATION, _RESIDUAL = _NAMES.index("correlation"), _NAMES.index("residual")
FIELD_COUNT = len(_NAMES)


@numba.njit(cache=True)
def solve_screened(A, b, upper, members, x, work, table, family_ints, family):
    """The box QP on a screened set: only the coils that could help enter DAQP. x into ``x``.

    Start with S = the free coils whose pull has a positive component along the (weighted, stacked)
    desired force, a_k'b > 0; solve the QP over S (the others held at 0) with the family member of
    size |S| (``family[n]``, the DirectQPFamily's directory; its floats are the ``family`` field of
    ``work``, its ints ``family_ints``); then check the KKT condition of every left-out free coil,
    gradient 2 a_k'(A x - b) + mu >= 0. Coils that violate it join S and the QP is solved again, until
    none does: x is then the optimum of the full problem (convex, KKT sufficient). ``members`` (K,)
    int64 is scratch. Returns DAQP's total iterations, or -1 when DAQP failed.
    """
    rows, coils = A.shape
    g = work[table[REGULARIZATION, 0]]
    mu = work[table[LINEAR_PENALTY, 0]]
    correlation = field1(work, table, _CORRELATION)
    residual = field1(work, table, _RESIDUAL)
    floats = field1(work, table, FAMILY)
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
            x[k] = 0.0
            if members[k]:
                n += 1
        if n > 0:
            qp = family[n]
            H, f, bu, bl, xs, _ = qp_arrays(floats, qp)
            sense = qp_sense(family_ints, qp)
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
            exitflag, used = qp_solve(family_ints, qp)
            if exitflag < 1:
                return -1
            iterations += used
            i = 0
            for k in range(coils):
                if members[k]:
                    x[k] = xs[i]
                    i += 1
        misfit(A, b, x, residual)
        joined = False
        for k in range(coils):
            if members[k] or upper[k] <= 0.0:
                continue
            acc = 0.0
            for r in range(rows):
                acc += A[r, k] * residual[r]
            if 2.0 * acc + mu < -KKT_TOLERANCE:
                members[k] = 1
                joined = True
        if not joined:
            break
    return iterations


@numba.njit(cache=True)
def fill_box_qp(arena, table, H, f, bupper, sense):
    """The full box QP of a built problem for DAQP: H = 2 (A'A + g I) (K, K), f = -2 A'b + mu 1,
    ``bupper`` = upper, and ``sense``: every coil starts at its lower bound (most coils end there, so
    DAQP needs few iterations). The lower bounds (0) are the caller's."""
    A = field2(arena, table, P.SCALED_MATRIX)
    b = field1(arena, table, P.SCALED_TARGET)
    upper = field1(arena, table, P.UPPER)
    rows, coils = A.shape
    mu = arena[table[P.ACTIVATION, 0]]
    g = arena[table[P.REGULARIZATION, 0]]
    for k in range(coils):
        bupper[k] = upper[k]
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


@numba.njit(cache=True)
def solve_constrained(arena, table, matrix, lower, soft, slack_weight, floats, ints, qp, slack):
    """The built problem with M force rows (``matrix`` (M, 2B) @ F >= ``lower``) by DAQP: (CODE_*, iterations).

    The QP's variables are x (K) and, when ``soft``, the slacks s (M, in units of F_ref): H =
    blockdiag(2 (A'A + g I), 2 I), f = [-2 A'b + mu, slack_weight / F_ref], rows [unit(C) Ghat, I] >=
    lower / (|C_i| F_ref) with Ghat = G w_max / F_ref. Rows with NaN/inf entries or zero norm are
    dropped (lower -inf). ``floats``, ``ints``, ``qp`` are those of a DirectQP with K (+ M) variables
    and M general rows (x is its ``x[:K]``); ``slack`` (M) gets s in N.
    """
    G = field2(arena, table, P.FORCE_MATRIX)
    coils = G.shape[1]
    count = matrix.shape[0]
    n = coils + count if soft else coils
    H, f, upper, low, x, general = qp_arrays(floats, qp)
    sense = qp_sense(ints, qp)
    for i in range(n):
        for j in range(n):
            H[i, j] = 0.0
    fill_box_qp(arena, table, H[:coils, :coils], f[:coils], upper[:coils], sense[:coils])
    fref = arena[table[P.FORCE_SCALE, 0]]
    for k in range(coils):
        low[k] = 0.0
    for i in range(coils, n):  # slack variables
        H[i, i] = 2.0
        f[i] = slack_weight / fref
        upper[i] = INFINITY
        low[i] = 0.0
        sense[i] = ACTIVE_AT_LOWER
    gain = arena[table[P.W_MAX, 0]] / fref
    ceiling = 10.0 * arena[table[P.FORCE_LIMIT, 0]] / fref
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
    exitflag, iterations = qp_solve(ints, qp)
    if exitflag < 1:
        return (P.CODE_INFEASIBLE if (exitflag == -1 and not soft) else P.CODE_SOLVER_FAILED), 0
    for i in range(count):
        slack[i] = max(x[coils + i], 0.0) * fref if soft else 0.0
    return P.CODE_OK, iterations


def solve_constrained_numpy(qp: DirectQP, G, matrix, lower, soft: bool, slack_weight: float, scales):
    """:func:`solve_constrained` assembled with numpy and solved by ``daqp.solve``, for a DAQP without
    usable C functions: (x (K), slack (M) N, exit flag, iterations).

    ``qp`` holds the full box QP (:func:`fill_box_qp`), ``G`` (2B, K) the problem's G(p), ``scales`` =
    (w_max, F_ref, force_limit).
    """
    w_max, force_scale, force_limit = scales
    k = qp.n
    count = matrix.shape[0]
    # Rows with NaN/inf entries or zero rows carry no usable constraint: they are dropped (lower -inf).
    with np.errstate(all="ignore"):
        norms = np.linalg.norm(matrix, axis=1)
        usable = np.isfinite(norms) & (norms > 0) & ~np.isnan(lower)
        safe_norms = np.where(usable, norms, 1.0)
        unit = np.where(usable[:, None], matrix / safe_norms[:, None], 0.0)
        # matrix @ F >= lower  <=>  unit @ (F_ref Ghat x) >= lower / norm, Ghat = G w_max / F_ref.
        rows_x = unit @ (G * (w_max / force_scale))
        bound = np.where(usable, lower / safe_norms / force_scale, -INFINITY)
    # An unreachable lower bound (even +inf) stays finite: hard -> infeasible, soft -> a finite slack.
    bound = np.clip(bound, -INFINITY, 10.0 * force_limit / force_scale)
    H0, f0, upper0 = qp.H, qp.f, qp.bupper[:k]
    if soft:
        n = k + count
        H = np.zeros((n, n))
        H[:k, :k] = H0
        H[k:, k:] = 2.0 * np.eye(count)
        f = np.concatenate([f0, np.full(count, float(slack_weight) / force_scale)])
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
    slack = np.maximum(x[k:], 0.0) * force_scale if soft else np.zeros(count)
    return np.ascontiguousarray(x[:k]), slack, int(exitflag), int(info.get("iterations", 0))


def solve_full_qp(arena, table, qp: DirectQP, excluded, G, constraint=None):
    """The built problem's full QP by DAQP, driven from Python; the solution finished into the arena.

    ``qp`` is a DirectQP of K variables with lower bounds 0; :meth:`DirectQP.solve` calls DAQP's C
    functions when its workspace is live, else ``daqp.solve``. With ``constraint`` = (matrix, lower,
    soft, slack_weight) the QP with those rows goes to ``daqp.solve`` (:func:`solve_constrained_numpy`,
    ``G`` the problem's G(p)). Returns (CODE_*, slack in N, or None without constraints).
    """
    fill_box_qp(arena, table, qp.H, qp.f, qp.bupper, qp.sense)
    slack = None
    if constraint is None:
        exitflag, iterations = qp.solve()
        x = qp.x
    else:
        matrix, lower, soft, slack_weight = constraint
        scales = tuple(float(arena[table[i, 0]]) for i in (P.W_MAX, P.FORCE_SCALE, P.FORCE_LIMIT))
        x, slack, exitflag, iterations = solve_constrained_numpy(qp, G, matrix, lower, soft, slack_weight, scales)
        if exitflag == -1 and not soft:
            return P.CODE_INFEASIBLE, slack
    if exitflag < 1:
        return P.CODE_SOLVER_FAILED, slack
    finish(arena, table, x, excluded)
    arena[table[P.ITERATIONS, 0]] = iterations
    return P.CODE_OK, slack
