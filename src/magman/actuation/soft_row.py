"""One soft linear row on the box QP, solved by its one-dimensional dual on the active-set solver.

The multi-ball barrier (docs/physics.md §4) adds one soft row to the allocation: in the scaled
units of :mod:`magman.actuation.box_qp`,

    minimize    |A x - b|^2 + g |x|^2 + mu 1'x + s^2 + rho s
    subject to  c'x + s >= l,   s >= 0,   0 <= x <= upper

with c = A'd for a direction d in force space (the row constrains forces, so it lies in the row
space of A). For a multiplier lambda >= 0 the Lagrangian's minimum over x is the box QP with b
replaced by b + lambda d / 2 (the fast active-set solver, warm-started), and over s it is
s = max(0, (lambda - rho) / 2). The function h(lambda) = c'x(lambda) + s(lambda) - l is continuous,
nondecreasing and piecewise linear (one piece per active set). The optimum is lambda = 0 if
h(0) >= 0; otherwise the root of h, bracketed by [0, rho - 2 h(0)] (there s alone closes the gap)
and found by Newton's method on the slope of the current piece (one more Woodbury solve with the
box solver's factor), safeguarded by bisection: exact in one step once on the root's piece.

Warm starts: ``states[0]`` holds the box solver's sets for lambda = 0 (the unconstrained solve's,
shared with it), ``states[1]`` those at the last root and ``last_root`` that root (NaN: none), the
first point tried; a loop whose problem moves little ends in one or two Newton steps. The optimum
does not depend on them.

Not handled (the kernel returns :data:`NOT_HANDLED` and the caller solves the primal with DAQP):
the box solver failing, no root within 100 steps, or a price rho above :data:`LARGEST_PRICE`, where
the root sits near lambda = rho and s = (lambda - rho) / 2 and b + lambda d / 2 lose their digits.
"""

from __future__ import annotations

import numba

from magman.packing import PackedLayout, concatenate_layouts, field1

from . import box_qp
from .box_qp import FREE, solve_active_set, solve_free_system

NOT_HANDLED = -1
"""Returned by :func:`solve_soft_row` when the problem should go to DAQP instead."""
ROOT_TOLERANCE = 1e-13
"""|h(lambda)| (scaled force units) at which the multiplier counts as found."""
LARGEST_PRICE = 1e6
"""rho above which the dual is not used (see the module docstring)."""
_NEWTON_STEPS = 100


def workspace_layout(rows: int, variables: int) -> PackedLayout:
    """The workspace of :func:`solve_soft_row`: the box solver's (:func:`magman.actuation.box_qp.workspace_layout`,
    first, so its table rows are the first ones), then the row and the dual's own fields.

    Inputs (written by the caller): ``direction`` d (m), ``coefficients`` c = A'd (n), ``bound`` l,
    ``price`` rho; warm start: ``last_root``; outputs: ``multiplier`` lambda and ``slack`` s (scaled);
    scratch: ``shifted`` (m), ``slope_rhs`` and ``slope`` (n).
    """
    dual = PackedLayout(
        "soft-row dual", direction=rows, coefficients=variables, bound=(), price=(), last_root=(), multiplier=(),
        slack=(), shifted=rows, slope_rhs=variables, slope=variables,
    )
    return concatenate_layouts("soft-row workspace", box_qp.workspace_layout(rows, variables), dual)


_NAMES = workspace_layout(1, 1).names
DIRECTION, COEFFICIENTS, BOUND, PRICE, LAST_ROOT, MULTIPLIER, SLACK = (
    _NAMES.index(n) for n in ("direction", "coefficients", "bound", "price", "last_root", "multiplier", "slack")
)
"""Field numbers of :func:`workspace_layout` (rows of its table) that callers read or write."""
_SHIFTED, _SLOPE_RHS, _SLOPE = (_NAMES.index(n) for n in ("shifted", "slope_rhs", "slope"))
FIELD_COUNT = len(_NAMES)


@numba.njit(cache=True)
def _row_value(A, b, upper, state, x, work, table, lam):
    """h(lambda) = c'x(lambda) + s(lambda) - l, x(lambda) the box optimum for b + lambda d / 2.

    Returns (h, dh/dlambda on the current piece, box iterations or -1).
    """
    box = table[: box_qp.WORKSPACE_FIELDS]
    shifted = field1(work, table, _SHIFTED)
    d = field1(work, table, DIRECTION)
    c = field1(work, table, COEFFICIENTS)
    rho = work[table[PRICE, 0]]
    bound = work[table[BOUND, 0]]
    rows, coils = A.shape
    for r in range(rows):
        shifted[r] = b[r] + 0.5 * lam * d[r]
    iterations = solve_active_set(A, shifted, upper, state, x, work, box)
    value = -bound + max(0.0, 0.5 * (lam - rho))
    for k in range(coils):
        value += c[k] * x[k]
    if iterations < 0:
        return value, 0.0, iterations
    # Slope on this piece: dx_F/dlambda = (g I + A_F'A_F)^-1 A_F'd / 2, so h' = c_F'dx_F/dlambda + s'(lambda).
    rhs = field1(work, table, _SLOPE_RHS)
    rate = field1(work, table, _SLOPE)
    for k in range(coils):
        if state[k] == FREE:
            rhs[k] = 0.5 * c[k]  # A_F'd / 2, as c = A'd
    solve_free_system(A, state, work, box, rhs, rate)
    slope = 0.5 if lam > rho else 0.0
    for k in range(coils):
        if state[k] == FREE:
            slope += c[k] * rate[k]
    return value, slope, iterations


@numba.njit(cache=True)
def solve_soft_row(A, b, upper, states, x, work, table):
    """The QP with one soft row (module docstring) by its dual: x into ``x``, lambda and s into ``work``.

    ``A``, ``b``, ``upper``: the box QP; ``states`` (2, n) int64: the box solver's sets at lambda = 0
    and at the last root (warm starts, updated); ``work``/``table``: a :func:`workspace_layout` arena
    with the settings of the box solver and the row (``direction``, ``coefficients``, ``bound``,
    ``price``) filled in. Returns the box solver's total iterations, or :data:`NOT_HANDLED`.
    """
    rho = work[table[PRICE, 0]]
    if rho > LARGEST_PRICE:
        return NOT_HANDLED
    total = 0
    h, slope, iterations = _row_value(A, b, upper, states[0], x, work, table, 0.0)
    if iterations < 0:
        return NOT_HANDLED
    total += iterations
    lam = 0.0
    if h < -ROOT_TOLERANCE:
        # Safeguarded Newton on the piecewise-linear h: exact in one step once on the root's piece;
        # a step that leaves the bracket (low, high) is replaced by bisection.
        last_root = work[table[LAST_ROOT, 0]]
        low, high = 0.0, rho - 2.0 * h
        found = False
        for attempt in range(_NEWTON_STEPS):
            step = lam - h / slope if slope > 0.0 else rho  # no slope (x saturated): where s starts
            if attempt == 0 and low < last_root < high:
                step = last_root  # the last root first
            lam = step if low < step < high else 0.5 * (low + high)
            h, slope, iterations = _row_value(A, b, upper, states[1], x, work, table, lam)
            if iterations < 0:
                return NOT_HANDLED
            total += iterations
            if abs(h) <= ROOT_TOLERANCE or high - low <= 1e-15 * high:
                found = True
                break
            if h < 0.0:
                low = lam
            else:
                high = lam
        if not found:
            return NOT_HANDLED
        work[table[LAST_ROOT, 0]] = lam
    work[table[MULTIPLIER, 0]] = lam
    work[table[SLACK, 0]] = max(0.0, 0.5 * (lam - rho))
    return total
