"""DAQP called through its C entry point on preallocated arrays (the allocation hot path).

``daqp.solve`` and ``daqp.Model`` cost 8-15 us of Python-side set-up per call, more than the
16-variable QP itself, and a one-shot ``daqp_quadprog`` spends another 5 us allocating and setting
up its workspace. The DAQP extension module exports its C API, so :class:`DirectQP` fills a
``DAQPProblem`` struct once with the addresses of arrays it owns, sets up one DAQP workspace
(``setup_daqp``, default settings) and then each solve is ``daqp_update_ldp`` (new H, f, bounds
and starting working set) followed by ``daqp_solve``: two C calls, no allocation.

The struct layouts are those of DAQP 0.11 (``csrc/include/types.h`` and ``api.h``). They are used
only for a DAQP version in :data:`C_LAYOUT_VERSIONS` and only after a self-check that solves a small
QP through both paths and compares; otherwise :class:`DirectQP` falls back to ``daqp.Model``, which
gives the same answers, slower.
"""

from __future__ import annotations

import ctypes
from functools import lru_cache
from importlib import metadata

import daqp
import numba
import numpy as np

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


def float_layout(n: int, general: int) -> tuple[int, int, int, int, int, int, int]:
    """Offsets in :attr:`DirectQP.floats` of H (n*n), f (n), bupper (m), blower (m), x (n), lam (m); total."""
    m = n + general
    offsets = np.cumsum([0, n * n, n, m, m, n, m])
    return tuple(int(o) for o in offsets)


class DirectQP:
    """A QP of fixed size with preallocated arrays, solved by DAQP in place.

    ``n`` variables, all with simple bounds (the first ``n`` entries of ``bupper``/``blower``), and
    ``general`` rows ``A`` (general, n); ``use_c=False`` forces the ``daqp.solve`` path. Fill
    ``H`` (n, n), ``f``, ``A``, ``bupper``, ``blower``, ``sense`` (int32) in place, call
    :meth:`solve`, read ``x`` (and ``lam``). The arrays must not be rebound (their addresses are in
    the C struct). All float arrays are views of one buffer
    ``floats`` (layout :func:`float_layout`), ``sense`` is a view of ``ints``, which starts with the
    DAQPResult struct, and ``handles`` holds the addresses (workspace, problem, result): numba
    kernels can then drive the solver with a few arguments (see :mod:`magman.actuation.allocation`).
    """

    def __init__(
        self, n: int, general: int = 0, *, use_c: bool = True, library: _Library | None = None,
        floats: np.ndarray | None = None, ints: np.ndarray | None = None,
    ):
        self.n = int(n)
        self.general = int(general)
        m = self.n + self.general
        o = float_layout(self.n, self.general)
        # Buffers may be handed in (views of larger ones that a kernel indexes, see DirectQPFamily).
        self.floats = np.zeros(o[-1]) if floats is None else floats
        if self.floats.shape != (o[-1],) or self.floats.dtype != np.float64 or not self.floats.flags.c_contiguous:
            raise ValueError(f"floats: expected a contiguous float64 array of {o[-1]}")
        self.H = self.floats[o[0] : o[1]].reshape(self.n, self.n)
        self.f = self.floats[o[1] : o[2]]
        self.bupper = self.floats[o[2] : o[3]]
        self.blower = self.floats[o[3] : o[4]]
        self.x = self.floats[o[4] : o[5]]
        self.lam = self.floats[o[5] : o[6]]
        self.H[:] = np.eye(self.n)
        self.bupper[:] = 1.0
        self.A = np.zeros((max(self.general, 1), self.n))
        self.ints = np.zeros(RESULT_INTS + m, dtype=np.int32) if ints is None else ints
        if (self.ints.shape != (RESULT_INTS + m,) or self.ints.dtype != np.int32
                or self.ints.ctypes.data % 8 or not self.ints.flags.c_contiguous):
            raise ValueError(f"ints: expected a contiguous, 8-byte aligned int32 array of {RESULT_INTS + m}")
        self.sense = self.ints[RESULT_INTS:]
        self.handles = np.zeros(3, dtype=np.int64)
        self._library = (_library() if library is None else library) if use_c else None
        self._live = False
        if self._library is None:
            return
        self._problem = _Problem(
            self.n, m, self.n, self.H.ctypes.data, self.f.ctypes.data, self.A.ctypes.data,
            self.bupper.ctypes.data, self.blower.ctypes.data, self.sense.ctypes.data, None, 0, 0,
        )
        self._result = _Result.from_buffer(self.ints)
        self._result.x = self.x.ctypes.data
        self._result.lam = self.lam.ctypes.data
        self._workspace = np.zeros(_WORKSPACE_BYTES, dtype=np.uint8)
        self.handles[:] = (self._workspace.ctypes.data, ctypes.addressof(self._problem), self.ints.ctypes.data)
        if self._library.setup(int(self.handles[1]), int(self.handles[0]), None) < 0:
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
            workspace, problem, result = (int(h) for h in self.handles)
            flag = self._library.update(UPDATE_ALL, workspace, problem)
            if flag < 0:
                return flag, 0
            self._library.solve(result, workspace)
            return int(self.ints[RESULT_EXITFLAG]), int(self.ints[RESULT_ITERATIONS])
        A = self.A[: self.general]
        x, _, exitflag, info = daqp.solve(self.H, self.f, A, self.bupper, self.blower, self.sense.copy())
        self.x[:] = x
        return int(exitflag), int(info.get("iterations", 0))

    def __del__(self):
        if getattr(self, "_live", False):
            self._live = False
            self._library.free_workspace(int(self.handles[0]))
            self._library.free_ldp(int(self.handles[0]))


class DirectQPFamily:
    """Live DAQP workspaces for every size n = 1..size (simple bounds only), in shared buffers.

    A kernel that picks the problem size at run time (the allocation's screened QP) reads member n
    through ``table[n]`` = (workspace, problem, result addresses, offset in ``floats``, offset in
    ``ints``); member n's own arrays follow :func:`float_layout` (n, 0) from its offset.
    """

    def __init__(self, size: int, *, use_c: bool = True, floats: np.ndarray | None = None):
        self.size = int(size)
        float_sizes = [float_layout(n, 0)[-1] for n in range(self.size + 1)]
        # Each member's int block starts 8-byte aligned: the DAQPResult struct holds doubles.
        int_sizes = [RESULT_INTS + n + (RESULT_INTS + n) % 2 for n in range(self.size + 1)]
        float_offsets = np.concatenate([[0], np.cumsum(float_sizes)])
        int_offsets = np.concatenate([[0], np.cumsum(int_sizes)])
        # ``floats`` may be handed in (a view of a caller's larger buffer; it must outlive the family).
        self.floats = np.zeros(int(float_offsets[-1])) if floats is None else floats
        if self.floats.shape != (int(float_offsets[-1]),) or self.floats.dtype != np.float64:
            raise ValueError(f"floats: expected a contiguous float64 array of {int(float_offsets[-1])}")
        self.ints = np.zeros(int(int_offsets[-1]), dtype=np.int32)
        self.table = np.zeros((self.size + 1, 5), dtype=np.int64)
        self.members: list[DirectQP | None] = [None]
        for n in range(1, self.size + 1):
            fo, io = int(float_offsets[n]), int(int_offsets[n])
            member = DirectQP(
                n, use_c=use_c, floats=self.floats[fo : fo + float_sizes[n]], ints=self.ints[io : io + RESULT_INTS + n],
            )
            self.members.append(member)
            self.table[n] = (*member.handles, fo, io)

    @staticmethod
    def float_size(size: int) -> int:
        """Length of the ``floats`` buffer of a family of ``size``."""
        return int(sum(float_layout(n, 0)[-1] for n in range(int(size) + 1)))

    @property
    def direct(self) -> bool:
        """True when every member solves through DAQP's C functions."""
        return all(member.direct for member in self.members[1:])
