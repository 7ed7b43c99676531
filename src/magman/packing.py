"""Packed buffers: named fields of one dtype laid out in one flat array, offsets derived, never typed.

Compiled kernels (numba) pay a dispatch cost for every array argument of every call, so the hot
paths hand a kernel a few flat arrays ("arenas") instead of many small ones. Without help such code
ends up with hand-counted offset constants (``_C_WMAX, _C_IMAX, ... = range(12)``) that another
module must not read and that break silently when a field is added. A :class:`PackedLayout`
declares the fields once, by name and shape, and derives everything else:

    CONSTANTS = PackedLayout("allocation constants", w_max=(), i_max=(), coil_xy=(16, 2))
    CONSTANTS.offset("coil_xy")     # 2: where the field starts in the arena
    CONSTANTS.size                  # 34 floats in all
    arena, views = CONSTANTS.new()  # a zeroed arena and a view per field (views.coil_xy is (16, 2))

Two ways for a kernel to find a field:

* **Static** (shapes known when the module is imported): take the offsets as module constants,
  ``W_MAX = CONSTANTS.offset("w_max")``; numba freezes a global int into the compiled code.
* **Dynamic** (shapes known only per instance, e.g. per coil count): pass ``layout.table`` (an int64
  array: per field its offset and up to four dimensions) next to the arena and slice with
  :func:`field1` ... :func:`field4` and the field's number ``layout.index("name")``.

Scalar fields have shape ``()`` and occupy one element. A field's shape may be given as an int
(one dimension). Names are Python identifiers; the order of declaration is the order in memory.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import SimpleNamespace

import numba
import numpy as np

#: Largest number of dimensions a field may have (the columns of :attr:`PackedLayout.table` after
#: the offset).
MAX_DIMENSIONS = 4
#: Columns of :attr:`PackedLayout.table`: offset, then the dimensions (1 where a field has fewer).
TABLE_WIDTH = 1 + MAX_DIMENSIONS


def _shape(name: str, shape) -> tuple[int, ...]:
    if isinstance(shape, (int, np.integer)):
        shape = (int(shape),)
    try:
        shape = tuple(int(n) for n in shape)
    except TypeError:
        raise TypeError(f"field {name!r}: shape {shape!r} is not an int or a tuple of ints") from None
    if len(shape) > MAX_DIMENSIONS:
        raise ValueError(f"field {name!r}: {len(shape)} dimensions, at most {MAX_DIMENSIONS}")
    if any(n < 0 for n in shape):
        raise ValueError(f"field {name!r}: shape {shape} has a negative dimension")
    return shape


class PackedLayout:
    """Fields of one dtype packed one after the other into a flat array.

    Parameters
    ----------
    title : str
        What the arena holds (used in error messages and ``repr``).
    dtype : numpy dtype, optional
        The arena's dtype (default float64).
    **fields : shape
        Field name -> shape (``()`` for a scalar, an int for a vector, a tuple of up to four ints).
        A mapping may be given instead with :meth:`from_fields` (names that are not keywords).
    """

    def __init__(self, title: str, dtype=np.float64, **fields):
        self._init(title, dtype, fields)

    @classmethod
    def from_fields(cls, title: str, fields: Mapping[str, object], dtype=np.float64) -> PackedLayout:
        """The layout of ``fields`` (name -> shape), in the mapping's order."""
        layout = cls.__new__(cls)
        layout._init(title, dtype, dict(fields))
        return layout

    def _init(self, title: str, dtype, fields: Mapping[str, object]) -> None:
        if not fields:
            raise ValueError(f"{title}: a layout needs at least one field")
        self.title = str(title)
        self.dtype = np.dtype(dtype)
        self._names: tuple[str, ...] = tuple(fields)
        self._shapes: dict[str, tuple[int, ...]] = {}
        self._offsets: dict[str, int] = {}
        offset = 0
        for name, shape in fields.items():
            if not str(name).isidentifier():
                raise ValueError(f"{title}: field name {name!r} is not an identifier")
            shape = _shape(name, shape)
            self._shapes[name] = shape
            self._offsets[name] = offset
            offset += int(np.prod(shape, dtype=np.int64)) if shape else 1
        self.size: int = offset
        table = np.ones((len(self._names), TABLE_WIDTH), dtype=np.int64)
        for row, name in enumerate(self._names):
            table[row, 0] = self._offsets[name]
            shape = self._shapes[name]
            table[row, 1 : 1 + len(shape)] = shape
        table.setflags(write=False)
        self.table: np.ndarray = table
        """(fields, 5) int64, read-only: per field its offset and dimensions, for :func:`field1`..."""

    # --- what the layout says ------------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        return self._names

    def _known(self, name: str) -> None:
        if name not in self._offsets:
            raise KeyError(f"{self.title}: no field {name!r} (have {', '.join(self._names)})")

    def offset(self, name: str) -> int:
        """Where field ``name`` starts in the arena (elements)."""
        self._known(name)
        return self._offsets[name]

    def shape(self, name: str) -> tuple[int, ...]:
        self._known(name)
        return self._shapes[name]

    def field_size(self, name: str) -> int:
        """Elements that field ``name`` occupies (1 for a scalar)."""
        shape = self.shape(name)
        return int(np.prod(shape, dtype=np.int64)) if shape else 1

    def slice(self, name: str) -> slice:
        """The arena's elements of field ``name``."""
        start = self.offset(name)
        return slice(start, start + self.field_size(name))

    def index(self, name: str) -> int:
        """The field's number: its row in :attr:`table`, for :func:`field1` ... :func:`field4`."""
        self._known(name)
        return self._names.index(name)

    # --- arenas --------------------------------------------------------------------------------------
    def views(self, arena: np.ndarray) -> SimpleNamespace:
        """A view of ``arena`` per field (scalars as 0-d views, written with ``view[()] = x``)."""
        arena = self.check(arena)
        return SimpleNamespace(**{name: arena[self.slice(name)].reshape(self._shapes[name]) for name in self._names})

    def new(self) -> tuple[np.ndarray, SimpleNamespace]:
        """A zeroed arena and its field views."""
        arena = np.zeros(self.size, dtype=self.dtype)
        return arena, self.views(arena)

    def pack(self, values: Mapping[str, object]) -> tuple[np.ndarray, SimpleNamespace]:
        """A new arena holding ``values`` (every field given, each broadcast to its shape) and its views."""
        missing = [name for name in self._names if name not in values]
        extra = [name for name in values if name not in self._offsets]
        if missing or extra:
            raise KeyError(f"{self.title}: missing fields {missing}, unknown fields {extra}")
        arena, views = self.new()
        for name in self._names:
            getattr(views, name)[...] = values[name]
        return arena, views

    def check(self, arena: np.ndarray) -> np.ndarray:
        """``arena`` if it can hold this layout (1-d, right dtype and size, contiguous), else ValueError."""
        if not isinstance(arena, np.ndarray) or arena.ndim != 1 or arena.dtype != self.dtype:
            raise ValueError(f"{self.title}: the arena must be a 1-d {self.dtype} array")
        if arena.size != self.size or not arena.flags.c_contiguous:
            raise ValueError(f"{self.title}: the arena has {arena.size} elements, the layout {self.size}")
        return arena

    def describe(self) -> str:
        """One line per field: name, offset, shape."""
        width = max(len(n) for n in self._names)
        lines = [f"{self.title}: {self.size} x {self.dtype}"]
        lines += [f"  {n:<{width}}  @{self._offsets[n]:<6d} {self._shapes[n] or 'scalar'}" for n in self._names]
        return "\n".join(lines)

    def __repr__(self) -> str:
        return f"PackedLayout({self.title!r}, {len(self._names)} fields, {self.size} x {self.dtype})"


def concatenate_layouts(title: str, *layouts: PackedLayout) -> PackedLayout:
    """One layout holding the fields of several, in order (names must not repeat)."""
    fields: dict[str, tuple[int, ...]] = {}
    dtype = layouts[0].dtype
    for layout in layouts:
        if layout.dtype != dtype:
            raise ValueError(f"{title}: layouts of different dtypes ({dtype}, {layout.dtype})")
        for name in layout.names:
            if name in fields:
                raise ValueError(f"{title}: field {name!r} appears twice")
            fields[name] = layout.shape(name)
    return PackedLayout.from_fields(title, fields, dtype)


# --- views inside compiled kernels ------------------------------------------------------------------
# numba's reshape needs a tuple of static length, so there is one helper per number of dimensions.
@numba.njit(cache=True, inline="always")
def field1(arena, table, index):
    """The 1-d field number ``index`` of ``arena`` (``table`` = ``layout.table``)."""
    start = table[index, 0]
    return arena[start : start + table[index, 1]]


@numba.njit(cache=True, inline="always")
def field2(arena, table, index):
    """The 2-d field number ``index`` of ``arena``."""
    start, d0, d1 = table[index, 0], table[index, 1], table[index, 2]
    return arena[start : start + d0 * d1].reshape((d0, d1))


@numba.njit(cache=True, inline="always")
def field3(arena, table, index):
    """The 3-d field number ``index`` of ``arena``."""
    start, d0, d1, d2 = table[index, 0], table[index, 1], table[index, 2], table[index, 3]
    return arena[start : start + d0 * d1 * d2].reshape((d0, d1, d2))


@numba.njit(cache=True, inline="always")
def field4(arena, table, index):
    """The 4-d field number ``index`` of ``arena``."""
    start, d0, d1, d2, d3 = table[index, 0], table[index, 1], table[index, 2], table[index, 3], table[index, 4]
    return arena[start : start + d0 * d1 * d2 * d3].reshape((d0, d1, d2, d3))
