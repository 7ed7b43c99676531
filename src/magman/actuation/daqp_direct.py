"""DAQP called through its C entry point on preallocated arrays (the allocation hot path).

``daqp.solve`` and ``daqp.Model`` cost 8-15 us of Python-side set-up per call, more than the
16-variable QP itself, and a one-shot ``daqp_quadprog`` spends another 5 us allocating and setting
up its workspace. The DAQP extension module exports its C API, so :class:`DirectQP` fills a
``DAQPProblem`` struct once with the addresses of arrays it owns, sets up one DAQP workspace
(``setup_daqp``, default settings) and then each solve is ``daqp_update_ldp`` (new H, f, bounds
and starting working set) followed by ``daqp_solve``: two C calls, no allocation.

The struct layouts are those of DAQP 0.11 (``csrc/include/types.h`` and ``api.h``). They are used
only for a DAQP version in :data:`C_LAYOUT_VERSIONS` and only after a self-check that solves a small
QP through both paths and compares; otherwise :class:`DirectQP` falls back to ``daqp.solve``, which
gives the same answers, slower.

Compiled kernels drive a DirectQP through its three arrays: ``floats`` (:func:`float_layout`),
``ints`` (:func:`int_layout`) and ``index`` (:data:`QP_INDEX`: the struct addresses and the float
table), with :func:`qp_arrays`, :func:`qp_sense` and :func:`qp_solve`. numba calls the two C
functions as external symbols (:data:`numba_update_ldp`, :data:`numba_solve`).
"""

from __future__ import annotations

import ctypes
from functools import lru_cache
from importlib import metadata

import daqp
import numba
import numpy as np

from magman.packing import TABLE_WIDTH, PackedLayout, field1, field2

C_LAYOUT_VERSIONS = ("0.11",)
"""DAQP major.minor versions whose DAQPProblem/DAQPResult layout matches the structs below."""

ACTIVE_AT_LOWER = 3
"""DAQP sense flags: bit 0 active, bit 1 the active side is the lower bound (DAQP_ACTIVE | DAQP_LOWER)."""

INFINITY = 1e30
"""DAQP_INF: bounds beyond this are treated as absent."""


class _Problem(ctypes.Structure):
    """``DAQPProblem``: min 0.5 x'Hx + f'x s.t. blower <= [x_(0..ms); A x] <= bupper."""

    _fields_ = [
        ("n", ctypes.c_int),
        ("m", ctypes.c_int),
        ("ms", ctypes.c_int),
        ("H", ctypes.c_void_p),
        ("f", ctypes.c_void_p),
        ("A", ctypes.c_void_p),
        ("bupper", ctypes.c_void_p),
        ("blower", ctypes.c_void_p),
        ("sense", ctypes.c_void_p),
        ("break_points", ctypes.c_void_p),
        ("nh", ctypes.c_int),
        ("problem_type", ctypes.c_int),
    ]


class _Result(ctypes.Structure):
    """``DAQPResult``."""

    _fields_ = [
        ("x", ctypes.c_void_p),
        ("lam", ctypes.c_void_p),
        ("fval", ctypes.c_double),
        ("soft_slack", ctypes.c_double),
        ("exitflag", ctypes.c_int),
        ("iter", ctypes.c_int),
        ("nodes", ctypes.c_int),
        ("solve_time", ctypes.c_double),
        ("setup_time", ctypes.c_double),
    ]


def _version() -> str:
    try:
        return metadata.version("daqp")
    except metadata.PackageNotFoundError:
        return "unknown"


# daqp_update_ldp mask: new Cholesky factor of H, linear term, bounds and working set (constants.h).
UPDATE_ALL = 1 | 4 | 8 | 16
# sizeof(DAQPWorkspace) is 328 bytes in DAQP 0.11 (and the DAQPProblem/DAQPResult offsets are those
# of the ctypes structs above: checked by compiling against its headers); it lives in a zeroed
# buffer with ample margin.
_WORKSPACE_BYTES = 4096


class _Library:
    """The C functions of the DAQP extension module that :class:`DirectQP` uses."""

    def __init__(self, library):
        void_p, c_int = ctypes.c_void_p, ctypes.c_int
        self.setup = library.setup_daqp
        self.setup.argtypes = [void_p, void_p, void_p]
        self.setup.restype = c_int
        self.update = library.daqp_update_ldp
        self.update.argtypes = [c_int, void_p, void_p]
        self.update.restype = c_int
        self.solve = library.daqp_solve
        self.solve.argtypes = [void_p, void_p]
        self.solve.restype = None
        self.free_workspace = library.free_daqp_workspace
        self.free_workspace.argtypes = [void_p]
        self.free_workspace.restype = None
        self.free_ldp = library.free_daqp_ldp
        self.free_ldp.argtypes = [void_p]
        self.free_ldp.restype = None


@lru_cache(maxsize=1)
def _library() -> _Library | None:
    """DAQP's C functions, or None when their struct layout is not known to match."""
    if ".".join(_version().split(".")[:2]) not in C_LAYOUT_VERSIONS:
        return None
    try:
        library = _Library(ctypes.CDLL(daqp.__file__))
    except (OSError, AttributeError):
        return None
    return library if _self_check(library) else None


def _self_check(library: _Library) -> bool:
    """Solve a small QP with bounds, a general constraint and a bound at 0 through C and Python."""
    H = np.array([[2.0, 0.5, 0.0], [0.5, 1.0, 0.2], [0.0, 0.2, 3.0]])
    f = np.array([-1.0, -2.0, 0.5])
    A = np.array([[1.0, 1.0, 1.0]])
    bupper = np.array([1.0, 0.6, 0.0, 0.9])
    blower = np.array([0.0, 0.0, 0.0, -INFINITY])
    x_ref, _, flag_ref, _ = daqp.solve(H, f, A, bupper, blower)
    qp = DirectQP(3, 1, library=library)
    if not qp.direct:
        return False
    solutions = []
    for _ in range(2):  # twice: the second solve goes through daqp_update_ldp on the live workspace
        qp.H[:] = H
        qp.f[:] = f
        qp.A[:] = A
        qp.bupper[:] = bupper
        qp.blower[:] = blower
        qp.sense[:] = 0
        flag, _ = qp.solve()
        solutions.append((flag, qp.x.copy()))
        H, f = H * 2.0, f * 2.0  # same minimizer
    return all(flag == flag_ref == 1 and np.allclose(x, x_ref, atol=1e-9) for flag, x in solutions)


def c_interface_available() -> bool:
    """True when :class:`DirectQP` calls DAQP's C functions directly.

    It also makes DAQP's symbols known to numba's linker, so that kernels can call
    :data:`numba_update_ldp` and :data:`numba_solve` (only after this returned True).
    """
    available = _library() is not None
    if available:
        _expose_to_numba()
    return available


@lru_cache(maxsize=1)
def _expose_to_numba() -> None:
    import llvmlite.binding

    llvmlite.binding.load_library_permanently(daqp.__file__)


# Pointers travel as pointer-sized integers (the same registers in the C calling convention).
numba_update_ldp = numba.types.ExternalFunction(
    "daqp_update_ldp", numba.types.intc(numba.types.intc, numba.types.intp, numba.types.intp)
)
"""``int daqp_update_ldp(int mask, DAQPWorkspace*, DAQPProblem*)`` for numba kernels."""
numba_solve = numba.types.ExternalFunction("daqp_solve", numba.types.void(numba.types.intp, numba.types.intp))
"""``void daqp_solve(DAQPResult*, DAQPWorkspace*)`` for numba kernels."""


RESULT_INTS = ctypes.sizeof(_Result) // 4
"""int32 slots taken by the DAQPResult struct at the start of :attr:`DirectQP.ints`."""
RESULT_EXITFLAG = _Result.exitflag.offset // 4
RESULT_ITERATIONS = _Result.iter.offset // 4


QP_FIELDS = ("H", "f", "bupper", "blower", "x", "lam", "A")
"""The float fields of one QP, in memory order (see :func:`float_layout`)."""


def float_layout(n: int, general: int) -> PackedLayout:
    """The float arena of a QP with ``n`` variables and ``general`` rows: H (n, n), f (n), bupper (m),
    blower (m), x (n), lam (m), A (general, n), with m = n + general."""
    m = n + general
    shapes = ((n, n), n, m, m, n, m, (general, n))
    return PackedLayout.from_fields("DAQP problem", dict(zip(QP_FIELDS, shapes)))


QP_H, QP_F, QP_BUPPER, QP_BLOWER, QP_X, QP_LAM, QP_A = (QP_FIELDS.index(name) for name in QP_FIELDS)
"""Field numbers of :func:`float_layout` (rows of its table)."""


def int_layout(m: int) -> PackedLayout:
    """The int32 arena of a QP with m = n + general bounds and rows: the DAQPResult struct, then the
    working set ``sense`` (one flag per bound and row)."""
    return PackedLayout("DAQP result and working set", np.int32, result=RESULT_INTS, sense=m)


INT_SENSE = int_layout(0).offset("sense")
"""Where ``sense`` starts in a QP's ints (the same for every size: the struct comes first)."""

QP_INDEX = PackedLayout(
    "DAQP handles", np.int64, workspace=(), problem=(), result=(), ints=(), table=(len(QP_FIELDS), TABLE_WIDTH)
)
"""What a kernel needs to drive one QP (:attr:`DirectQP.index`, one row of :attr:`DirectQPFamily.directory`):
the addresses of the DAQP workspace, problem and result structs, where the QP's ints start in the
int32 array handed with it, and the table of its floats (:func:`float_layout`, offsets into the float
array handed with it)."""
_WORKSPACE, _PROBLEM, _RESULT, _INTS = (QP_INDEX.offset(name) for name in ("workspace", "problem", "result", "ints"))
_TABLE_START, _TABLE_STOP = QP_INDEX.slice("table").start, QP_INDEX.slice("table").stop


@numba.njit(cache=True, inline="always")
def qp_table(qp):
    """The float table of the QP described by ``qp`` (a :data:`QP_INDEX` arena)."""
    return qp[_TABLE_START:_TABLE_STOP].reshape((len(QP_FIELDS), TABLE_WIDTH))


@numba.njit(cache=True)
def qp_arrays(floats, qp):
    """(H, f, bupper, blower, x, A) of the QP described by ``qp``, views of ``floats``."""
    table = qp_table(qp)
    return (field2(floats, table, QP_H), field1(floats, table, QP_F), field1(floats, table, QP_BUPPER),
            field1(floats, table, QP_BLOWER), field1(floats, table, QP_X), field2(floats, table, QP_A))


@numba.njit(cache=True)
def qp_sense(ints, qp):
    """The working set (int32, one flag per bound and row) of the QP described by ``qp``, a view of ``ints``."""
    start = qp[_INTS] + INT_SENSE
    return ints[start : start + qp_table(qp)[QP_BUPPER, 1]]


@numba.njit(cache=True)
def qp_solve(ints, qp):
    """Solve the QP described by ``qp`` in place (new H, f, bounds and working set): (exit flag, iterations).

    A failed update (the flag of ``daqp_update_ldp``, < 0: e.g. -1 infeasible bounds) comes back as
    the exit flag with 0 iterations. Only after :func:`c_interface_available` returned True.
    """
    flag = numba_update_ldp(UPDATE_ALL, qp[_WORKSPACE], qp[_PROBLEM])
    if flag < 0:
        return flag, 0
    numba_solve(qp[_RESULT], qp[_WORKSPACE])
    start = qp[_INTS]
    return ints[start + RESULT_EXITFLAG], ints[start + RESULT_ITERATIONS]


class DirectQP:
    """A QP of fixed size with preallocated arrays, solved by DAQP in place.

    ``n`` variables, all with simple bounds (the first ``n`` entries of ``bupper``/``blower``), and
    ``general`` rows ``A`` (general, n); ``use_c=False`` forces the ``daqp.solve`` path. Fill
    ``H`` (n, n), ``f``, ``A``, ``bupper``, ``blower``, ``sense`` (int32) in place, call
    :meth:`solve`, read ``x`` (and ``lam``). The arrays must not be rebound (their addresses are in
    the C struct). All float arrays are views of one arena ``floats`` (:func:`float_layout`),
    ``sense`` is a view of ``ints`` (:func:`int_layout`: the DAQPResult struct, then the working set),
    and ``index`` (:data:`QP_INDEX`) holds the struct addresses and the float table, so that a numba
    kernel drives the solver with three arguments: :func:`qp_arrays`, :func:`qp_sense`, :func:`qp_solve`.
    """

    def __init__(
        self, n: int, general: int = 0, *, use_c: bool = True, library: _Library | None = None,
        floats: np.ndarray | None = None, ints: np.ndarray | None = None,
    ):
        self.n = int(n)
        self.general = int(general)
        m = self.n + self.general
        self.layout = float_layout(self.n, self.general)
        # Buffers may be handed in (views of larger ones that a kernel indexes, see DirectQPFamily).
        if floats is None:
            floats = np.zeros(self.layout.size)
        if not (isinstance(floats, np.ndarray) and floats.shape == (self.layout.size,)
                and floats.dtype == np.float64 and floats.flags.c_contiguous):
            raise ValueError(f"floats: expected a contiguous float64 array of {self.layout.size}")
        self.floats = floats
        views = self.layout.views(self.floats)
        self.H, self.f, self.A = views.H, views.f, views.A
        self.bupper, self.blower, self.x, self.lam = views.bupper, views.blower, views.x, views.lam
        self.H[:] = np.eye(self.n)
        self.bupper[:] = 1.0
        ints_layout = int_layout(m)
        self.ints = np.zeros(ints_layout.size, dtype=np.int32) if ints is None else ints
        if (self.ints.shape != (ints_layout.size,) or self.ints.dtype != np.int32
                or self.ints.ctypes.data % 8 or not self.ints.flags.c_contiguous):
            raise ValueError(f"ints: expected a contiguous, 8-byte aligned int32 array of {ints_layout.size}")
        self.sense = self.ints[ints_layout.slice("sense")]
        self.index, index_views = QP_INDEX.new()
        index_views.table[:] = self.layout.table
        self.handles: tuple[int, int, int] = (0, 0, 0)
        """The addresses of the DAQP workspace, problem and result structs (0 when not live)."""
        self._library = (_library() if library is None else library) if use_c else None
        self._live = False
        if self._library is None:
            return
        # With no general rows A is empty; DAQP reads it only for rows beyond the simple bounds.
        self._problem = _Problem(
            self.n, m, self.n, self.H.ctypes.data, self.f.ctypes.data, self.A.ctypes.data,
            self.bupper.ctypes.data, self.blower.ctypes.data, self.sense.ctypes.data, None, 0, 0,
        )
        self._result = _Result.from_buffer(self.ints)
        self._result.x = self.x.ctypes.data
        self._result.lam = self.lam.ctypes.data
        self._workspace = np.zeros(_WORKSPACE_BYTES, dtype=np.uint8)
        self.handles = (self._workspace.ctypes.data, ctypes.addressof(self._problem), self.ints.ctypes.data)
        index_views.workspace[()], index_views.problem[()], index_views.result[()] = self.handles
        if self._library.setup(self.handles[1], self.handles[0], None) < 0:
            self._library = None
            return
        self._live = True

    @property
    def direct(self) -> bool:
        """True when solves go straight to DAQP's C functions on a live workspace."""
        return self._live

    def solve(self) -> tuple[int, int]:
        """Solve in place, starting from the working set in ``sense``; returns (exit flag, iterations).

        ``x`` holds the solution (meaningful when the exit flag is >= 1).
        """
        if self._live:
            workspace, problem, result = self.handles
            flag = self._library.update(UPDATE_ALL, workspace, problem)
            if flag < 0:
                return flag, 0
            self._library.solve(result, workspace)
            return int(self.ints[RESULT_EXITFLAG]), int(self.ints[RESULT_ITERATIONS])
        x, _, exitflag, info = daqp.solve(self.H, self.f, self.A, self.bupper, self.blower, self.sense.copy())
        self.x[:] = x
        return int(exitflag), int(info.get("iterations", 0))

    def __del__(self):
        if getattr(self, "_live", False):
            self._live = False
            workspace = self.handles[0]
            self._library.free_workspace(workspace)
            self._library.free_ldp(workspace)


class DirectQPFamily:
    """Live DAQP workspaces for every size n = 1..size (simple bounds only), in shared buffers.

    A kernel that picks the problem size at run time (the allocation's screened QP) finds member n
    through ``directory[n]``, a :data:`QP_INDEX` arena whose offsets point into the family's
    ``floats`` and ``ints``: ``qp_arrays(floats, directory[n])``, ``qp_solve(ints, directory[n])``.
    """

    def __init__(self, size: int, *, use_c: bool = True, floats: np.ndarray | None = None):
        self.size = int(size)
        float_sizes = [float_layout(n, 0).size for n in range(self.size + 1)]
        # Each member's int block starts 8-byte aligned: the DAQPResult struct holds doubles.
        int_sizes = [int_layout(n).size + int_layout(n).size % 2 for n in range(self.size + 1)]
        float_offsets = np.concatenate([[0], np.cumsum(float_sizes)]).astype(np.int64)
        int_offsets = np.concatenate([[0], np.cumsum(int_sizes)]).astype(np.int64)
        # ``floats`` may be handed in (a view of a caller's larger arena; it must outlive the family).
        self.floats = np.zeros(int(float_offsets[-1])) if floats is None else floats
        if self.floats.shape != (int(float_offsets[-1]),) or self.floats.dtype != np.float64:
            raise ValueError(f"floats: expected a contiguous float64 array of {int(float_offsets[-1])}")
        self.ints = np.zeros(int(int_offsets[-1]), dtype=np.int32)
        self.directory = np.zeros((self.size + 1, QP_INDEX.size), dtype=np.int64)
        self.members: list[DirectQP | None] = [None]
        for n in range(1, self.size + 1):
            fo, io = int(float_offsets[n]), int(int_offsets[n])
            member = DirectQP(
                n, use_c=use_c, floats=self.floats[fo : fo + float_sizes[n]],
                ints=self.ints[io : io + int_layout(n).size],
            )
            self.members.append(member)
            entry = QP_INDEX.views(self.directory[n])
            entry.workspace[()], entry.problem[()], entry.result[()] = member.handles
            entry.ints[()] = io
            entry.table[:] = member.layout.table
            entry.table[:, 0] += fo  # offsets into the family's floats

    @staticmethod
    def float_size(size: int) -> int:
        """Length of the ``floats`` buffer of a family of ``size``."""
        return int(sum(float_layout(n, 0).size for n in range(int(size) + 1)))

    @property
    def direct(self) -> bool:
        """True when every member solves through DAQP's C functions."""
        return all(member.direct for member in self.members[1:])
