"""mav6.arena: named arrays laid end to end in one buffer, as the compiled kernels read them."""

from __future__ import annotations

import numpy as np
import pytest

from mav6.arena import Arena, SlotArena


def test_the_views_are_the_buffer_in_the_declared_order():
    a = Arena(np.float64, {"x": (2, 3), "y": (4,), "z": (1, 2, 2)})
    assert a.names == ("x", "y", "z")
    assert a.buffer.shape == (14,) and a.offsets.tolist() == [0, 6, 10]
    a["x"][...] = 1.0
    a["y"][1] = 7.0
    a["z"][0, 1, 0] = 3.0
    assert a.buffer.tolist() == [1.0] * 6 + [0.0, 7.0, 0.0, 0.0] + [0.0, 0.0, 3.0, 0.0]
    for name, off in zip(a.names, a.offsets, strict=True):  # what a kernel rebuilds from the offsets
        view = a[name]
        assert np.shares_memory(view, a.buffer) and view.flags.c_contiguous
        np.testing.assert_array_equal(a.buffer[off:off + view.size].reshape(view.shape), view)


def test_fields_of_other_dtypes_start_zero():
    a = Arena(np.bool_, {"m": (3,), "n": (2,)})
    assert a.buffer.dtype == np.bool_ and not a.buffer.any() and a["n"].shape == (2,)


def test_a_slot_arena_holds_its_slotted_fields_twice_and_its_offset_rows_pick_a_slot():
    a = SlotArena(np.float64, {"k": (2,), "out": (3,), "s": (1,)}, ("out",))
    assert a.buffer.shape == (2 + 3 + 3 + 1,)
    assert a.offsets.tolist() == [[0, 2, 8], [0, 5, 8]]  # k, out@0 / out@1, s
    a.view("out", 0)[...] = 1.0
    a.view("out", 1)[...] = 2.0
    a.view("k")[...] = 7.0
    for s in (0, 1):  # what a kernel given row s reads
        row = a.offsets[s]
        assert a.buffer[row[1]:row[1] + 3].tolist() == [1.0 + s] * 3
        assert a.buffer[row[0]:row[0] + 2].tolist() == [7.0, 7.0]
    assert a.view("k", 1) is a.view("k", 0)  # (a field that is not slotted is one array)


def test_a_slotted_field_that_is_not_declared_is_refused():
    with pytest.raises(ValueError, match="not declared"):
        SlotArena(np.float64, {"k": (2,)}, ("out",))
