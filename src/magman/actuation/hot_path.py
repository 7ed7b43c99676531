"""The Allocator's hot path: its two arenas and the compiled entry points that run on them.

numba pays a dispatch cost for every argument of every call from Python, so everything one
allocation touches lives in two arenas (:mod:`magman.packing`) and the two entry points,
:func:`solve_unconstrained` and :func:`solve_constrained_rows`, take a handful of arguments and call
the modules' kernels with the runs of the arenas' tables that belong to them:

* the float arena (:func:`arena_layout`): four blocks, each one module's layout, one after the other:
  the problem (:func:`magman.actuation.problem.problem_layout`), the solver's workspace
  (:func:`magman.actuation.soft_row.workspace_layout`, which starts with
  :func:`magman.actuation.box_qp.workspace_layout`), the screened DAQP path's
  (:func:`magman.actuation.daqp_paths.screened_layout`) and the constraint request
  (:data:`REQUEST`). Its table is the blocks' tables one after the other, offsets into the whole
  arena, so a block's table is a run of rows that its module's kernels take as is; field counts do
  not depend on K or B, so where each run starts is a constant.
* the int64 index (:func:`index_layout`): its own table first (the offsets of its last two fields
  depend on K), the float arena's table, the active-set solver's sets (row 0: the box QP at
  lambda = 0, which the unconstrained solve shares; row 1: the soft row's at its last root) and the
  directory of the screened path's DAQP workspaces (:data:`magman.actuation.daqp_direct.QP_INDEX`
  per problem size).

Which path runs when: :mod:`magman.actuation.allocation`.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numba
import numpy as np

from magman import packing
from magman.packing import TABLE_WIDTH, PackedLayout, field1, field2

from . import box_qp, daqp_direct, daqp_paths, soft_row
from . import problem as P
from .box_qp import COLD, solve_active_set
from .daqp_direct import QP_INDEX, qp_arrays
from .daqp_paths import solve_constrained, solve_screened
from .problem import CODE_OK, build, finish, scale_soft_row
from .soft_row import solve_soft_row

# --------------------------------------------------------------------------- the arenas

REQUEST = PackedLayout("constraint request", soft=(), slack_weight=(), dual=())
"""Written per constrained solve: soft (0/1), the slack weight (N^2 per N), dual (1: try the soft-row dual)."""
_SOFT, _SLACK_WEIGHT, _DUAL = (REQUEST.index(name) for name in ("soft", "slack_weight", "dual"))

BLOCKS = ("problem", "box", "screened", "request")
"""The float arena's blocks; each field's name in :func:`arena_layout` is its block's, a '_', its own."""
_PROBLEM_ROWS = 0
_BOX_ROWS = _PROBLEM_ROWS + P.FIELD_COUNT
_SCREENED_ROWS = _BOX_ROWS + soft_row.FIELD_COUNT
_REQUEST_ROWS = _SCREENED_ROWS + daqp_paths.FIELD_COUNT
_ARENA_FIELDS = _REQUEST_ROWS + len(REQUEST.names)
_BOX_SOLVER_ROWS = _BOX_ROWS + box_qp.WORKSPACE_FIELDS
PROBLEM_ROWS = slice(_PROBLEM_ROWS, _BOX_ROWS)
"""The problem block's rows of the float arena's table (for the problem's kernels called from Python)."""


def arena_layout(coils: int, balls: int, family_floats: int) -> PackedLayout:
    """The float arena: the four blocks' fields, each name prefixed with its block's."""
    rows = 2 * balls
    blocks = (P.problem_layout(coils, balls), soft_row.workspace_layout(rows, coils),
              daqp_paths.screened_layout(rows, coils, family_floats), REQUEST)
    fields = {f"{prefix}_{name}": block.shape(name) for prefix, block in zip(BLOCKS, blocks) for name in block.names}
    layout = PackedLayout.from_fields("allocator arena", fields)
    starts = (_PROBLEM_ROWS, _BOX_ROWS, _SCREENED_ROWS, _REQUEST_ROWS)
    assert len(layout.names) == _ARENA_FIELDS
    for start, block in zip(starts, blocks):  # each run of rows is its block's table, shifted
        run = layout.table[start : start + len(block.names)]
        assert np.array_equal(run[:, 1:], block.table[:, 1:])
        assert np.array_equal(run[:, 0] - run[0, 0], block.table[:, 0])
    return layout


_INDEX_NAMES = ("index_table", "arena_table", "states", "family")
_ARENA_TABLE, _STATES, _FAMILY = (_INDEX_NAMES.index(name) for name in ("arena_table", "states", "family"))


def index_layout(coils: int, family_size: int) -> PackedLayout:
    """The int64 index for K = ``coils`` and a DAQP directory of ``family_size`` rows (K + 1, or 0)."""
    shapes = ((len(_INDEX_NAMES), TABLE_WIDTH), (_ARENA_FIELDS, TABLE_WIDTH), (2, coils), (family_size, QP_INDEX.size))
    return PackedLayout.from_fields("allocator index", dict(zip(_INDEX_NAMES, shapes)), dtype=np.int64)


_OWN_TABLE_SIZE = index_layout(1, 0).field_size("index_table")
assert index_layout(1, 0).offset("index_table") == 0


@numba.njit(cache=True, inline="always")
def _tables(index):
    """(the index's own table, the float arena's table)."""
    own = index[:_OWN_TABLE_SIZE].reshape((len(_INDEX_NAMES), TABLE_WIDTH))
    return own, field2(index, own, _ARENA_TABLE)


# --------------------------------------------------------------------------- compiled entry points
#
# numba's cache checks the file that defines a kernel, not the modules whose code it compiles in: an
# edit to box_qp.py alone would leave these kernels loading the old solver from the cache. They are
# therefore made inside a function and close over a hash of those modules' sources, and numba's cache
# key includes a kernel's closure: an edit to any of them recompiles these.

_COMPILED_IN = (P, box_qp, soft_row, daqp_paths, daqp_direct, packing)


def _sources_hash() -> int:
    digest = hashlib.sha256()
    for module in _COMPILED_IN:
        try:
            digest.update(Path(module.__file__).read_bytes())
        except (OSError, TypeError):  # no source file: the module's name at least
            digest.update(module.__name__.encode())
    return int(digest.hexdigest()[:15], 16)


def _entry_kernels(dependencies: int):
    """The two kernels Python calls on the hot paths; ``dependencies`` is :func:`_sources_hash`."""

    @numba.njit(cache=True)
    def solve_unconstrained(positions, forces, arena, index, family_ints, excluded):
        """The box QP (no constraints) by the active-set solver, warm from the sets it left in
        ``states[0]``, or by DAQP on the screened QP if it does not finish. Returns a CODE_*."""
        if dependencies < 0:  # never (a hash is >= 0): the hash is a closure cell, in numba's cache key
            return P.CODE_SOLVER_FAILED
        own, table = _tables(index)
        problem = table[_PROBLEM_ROWS:_BOX_ROWS]
        code = build(positions, forces, arena, problem)
        if code != CODE_OK:
            return code
        A = field2(arena, problem, P.SCALED_MATRIX)
        b = field1(arena, problem, P.SCALED_TARGET)
        upper = field1(arena, problem, P.UPPER)
        x = field1(arena, problem, P.SOLUTION)
        states = field2(index, own, _STATES)
        iterations = solve_active_set(A, b, upper, states[0], x, arena, table[_BOX_ROWS:_BOX_SOLVER_ROWS])
        if iterations < 0:  # not expected (finite for a strictly convex QP): DAQP on the screened QP instead
            iterations = solve_screened(A, b, upper, states[0], x, arena, table[_SCREENED_ROWS:_REQUEST_ROWS],
                                        family_ints, field2(index, own, _FAMILY))
            states[0, 0] = COLD  # DAQP used the sets as scratch: the next solve starts cold
            if iterations < 0:
                return P.CODE_SOLVER_FAILED
        arena[problem[P.ITERATIONS, 0]] = iterations
        finish(arena, problem, x, excluded)
        return CODE_OK

    @numba.njit(cache=True)
    def solve_constrained_rows(positions, forces, arena, index, excluded, matrix, lower, floats, ints, qp, slack):
        """The QP with M force rows (``matrix`` @ F >= ``lower``; settings in the request block): one soft
        row by its dual when the request asks for it, else (or if the dual declines) DAQP on the QP with
        ``floats``, ``ints``, ``qp`` (a DirectQP of K (+ M) variables and M rows). ``slack`` (M) gets the
        slacks in N. Returns a CODE_*."""
        if dependencies < 0:  # never (a hash is >= 0): the hash is a closure cell, in numba's cache key
            return P.CODE_SOLVER_FAILED
        own, table = _tables(index)
        problem = table[_PROBLEM_ROWS:_BOX_ROWS]
        code = build(positions, forces, arena, problem)
        if code != CODE_OK:
            return code
        request = table[_REQUEST_ROWS:_ARENA_FIELDS]
        soft = arena[request[_SOFT, 0]] > 0.0
        slack_weight = arena[request[_SLACK_WEIGHT, 0]]
        fref = arena[problem[P.FORCE_SCALE, 0]]
        if arena[request[_DUAL, 0]] > 0.0:
            dual = table[_BOX_ROWS:_SCREENED_ROWS]
            usable, bound, price = scale_soft_row(arena, problem, matrix[0], lower[0], slack_weight,
                                                  field1(arena, dual, soft_row.DIRECTION),
                                                  field1(arena, dual, soft_row.COEFFICIENTS))
            if usable:
                arena[dual[soft_row.BOUND, 0]] = bound
                arena[dual[soft_row.PRICE, 0]] = price
                x = field1(arena, problem, P.SOLUTION)
                A = field2(arena, problem, P.SCALED_MATRIX)
                b = field1(arena, problem, P.SCALED_TARGET)
                upper = field1(arena, problem, P.UPPER)
                total = solve_soft_row(A, b, upper, field2(index, own, _STATES), x, arena, dual)
                if total >= 0:
                    arena[problem[P.ITERATIONS, 0]] = total
                    finish(arena, problem, x, excluded)
                    slack[0] = arena[dual[soft_row.SLACK, 0]] * fref
                    return CODE_OK
        code, iterations = solve_constrained(arena, problem, matrix, lower, soft, slack_weight, floats, ints, qp,
                                             slack)
        if code != CODE_OK:
            return code
        arena[problem[P.ITERATIONS, 0]] = iterations
        x = qp_arrays(floats, qp)[4]
        finish(arena, problem, x[: excluded.shape[0]], excluded)
        return CODE_OK

    return solve_unconstrained, solve_constrained_rows


solve_unconstrained, solve_constrained_rows = _entry_kernels(_sources_hash())

