"""PackedLayout: offsets derived from declared fields, views share the arena, kernels slice by table."""

import numba
import numpy as np
import pytest

from magman.packing import PackedLayout, concatenate_layouts, field1, field2, field3


def test_offsets_follow_declaration_order_and_sizes():
    layout = PackedLayout("example", w_max=(), coil_xy=(3, 2), scale=4)
    assert [layout.offset(n) for n in layout.names] == [0, 1, 7]
    assert layout.size == 11
    assert layout.slice("coil_xy") == slice(1, 7)
    assert layout.table.tolist() == [[0, 1, 1, 1, 1], [1, 3, 2, 1, 1], [7, 4, 1, 1, 1]]


def test_views_write_through_to_the_arena():
    layout = PackedLayout("example", a=(), b=(2, 2))
    arena, views = layout.new()
    views.a[()] = 5.0
    views.b[1, 0] = 3.0
    assert arena.tolist() == [5.0, 0.0, 0.0, 3.0, 0.0]
    packed, _ = layout.pack({"a": 1.0, "b": [[1, 2], [3, 4]]})
    assert packed.tolist() == [1.0, 1.0, 2.0, 3.0, 4.0]


def test_bad_declarations_and_arenas_are_refused_with_the_field_named():
    with pytest.raises(ValueError, match="dimensions"):
        PackedLayout("x", a=(1, 1, 1, 1, 1))
    with pytest.raises(ValueError, match="negative"):
        PackedLayout("x", a=(-1,))
    layout = PackedLayout("x", a=3)
    with pytest.raises(KeyError, match="no field 'b'"):
        layout.offset("b")
    with pytest.raises(ValueError, match="3"):
        layout.views(np.zeros(4))
    with pytest.raises(KeyError, match="missing"):
        layout.pack({})
    with pytest.raises(ValueError, match="twice"):
        concatenate_layouts("y", layout, layout)


@numba.njit
def _sum_fields(arena, table):
    return field1(arena, table, 0).sum() + field2(arena, table, 1)[1, 1] + field3(arena, table, 2)[0, 1, 0]


def test_compiled_views_by_table_match_the_python_views():
    layout = PackedLayout("kernel", v=3, m=(2, 2), c=(1, 2, 2))
    arena = np.arange(layout.size, dtype=float)
    views = layout.views(arena)
    expected = views.v.sum() + views.m[1, 1] + views.c[0, 1, 0]
    assert _sum_fields(arena, layout.table) == expected
