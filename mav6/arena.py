"""Arenas: a state of many small arrays held in one flat buffer per dtype, for compiled kernels.

Numba unboxes every array argument of a kernel call, ~0.12 µs each warm and up to twice that in a
flight, where the arguments are cold between ticks (README "Performance", the seventh session of
2026-12-18: the flight core's 95-argument call spent 11.4 µs of its 15.9 on that). A state of thirty
arrays passed as three arenas costs three.

An :class:`Arena` lays named arrays end to end in one buffer; :attr:`Arena.views` are the arrays
the Python code uses, views into the buffer, so they must be written in place (``a[...] = x``,
``a |= m``) and never rebound. A kernel takes the buffer and :attr:`Arena.offsets` and makes the
same views itself (``buf[off[k]:off[k] + size].reshape(shape)``, free in compiled code), in the
order the fields were declared.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

__all__ = ["Arena"]


class Arena:
    """Named arrays of one dtype in one buffer (see the module docstring)."""

    def __init__(self, dtype, shapes: Mapping[str, tuple[int, ...]]) -> None:
        self.names = tuple(shapes)
        sizes = [math.prod(shapes[n]) for n in self.names]
        starts = np.concatenate([[0], np.cumsum(sizes, dtype=np.int64)])
        self.buffer = np.zeros(int(starts[-1]), dtype)
        self.offsets = np.ascontiguousarray(starts[:-1], dtype=np.int64)  # the start of each field, in order
        self.views: dict[str, np.ndarray] = {
            n: self.buffer[int(a):int(a) + s].reshape(shapes[n])
            for n, a, s in zip(self.names, starts[:-1], sizes, strict=True)}

    def __getitem__(self, name: str) -> np.ndarray:
        return self.views[name]
