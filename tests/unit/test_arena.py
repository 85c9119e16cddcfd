"""mav6.arena: named arrays laid end to end in one buffer, as the compiled kernels read them."""

from __future__ import annotations

import numpy as np

from mav6.arena import Arena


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
