"""Arenas: a state of many small arrays held in one flat buffer per dtype, for compiled kernels.

Numba unboxes every array argument of a kernel call, ~0.12 µs each warm and up to twice that in a
flight, where the arguments are cold between ticks (README "Performance", the seventh session of
2026-12-18: the flight core's 95-argument call spent 11.4 µs of its 15.9 on that). A state of thirty
arrays passed as three arenas costs three.

An :class:`Arena` lays named arrays end to end in one buffer; :attr:`Arena.views` are the arrays
the Python code uses, views into the buffer, so they must be written in place (``a[...] = x``,
``a |= m``) and never rebound. A kernel takes the buffer and :attr:`Arena.offsets` and makes the
same views itself (``buf[off[k]:off[k] + size].reshape(shape)``, free in compiled code), in the
order the fields were declared (:func:`field`, :func:`rows`).

A :class:`SlotArena` holds some of its fields twice, for state that a step writes into one set
while the set the step before wrote keeps its values (outputs handed out to readers).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from numba.extending import register_jitable

__all__ = ["Arena", "SlotArena", "field", "rows"]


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


class SlotArena:
    """An :class:`Arena` whose ``slotted`` fields exist twice, as slots 0 and 1.

    :attr:`offsets` is (2, fields): row ``s`` is the offset of each field, in declaration order, with the
    slotted ones of slot ``s`` (the others are the same in both rows). A kernel given row ``s`` reads and
    writes slot ``s``; the caller alternates ``s`` from step to step."""

    def __init__(self, dtype, shapes: Mapping[str, tuple[int, ...]], slotted: tuple[str, ...]) -> None:
        unknown = set(slotted) - set(shapes)
        if unknown:
            raise ValueError(f"slotted fields not declared: {sorted(unknown)}")
        self.names = tuple(shapes)
        self.slotted = frozenset(slotted)
        physical: dict[str, tuple[int, ...]] = {}
        for name in self.names:
            for key in ((f"{name}@0", f"{name}@1") if name in self.slotted else (name,)):
                physical[key] = shapes[name]
        self.arena = Arena(dtype, physical)
        self.buffer = self.arena.buffer
        start = dict(zip(self.arena.names, self.arena.offsets.tolist(), strict=True))
        self.offsets = np.array([[start[self._key(name, s)] for name in self.names] for s in (0, 1)],
                                dtype=np.int64)

    def _key(self, name: str, slot: int) -> str:
        return f"{name}@{slot}" if name in self.slotted else name

    def view(self, name: str, slot: int = 0) -> np.ndarray:
        """Field ``name`` (of slot ``slot`` when it is slotted) as the array the Python code uses."""
        return self.arena[self._key(name, slot)]


@register_jitable(inline="always")
def field(buf, off, k, size):
    """In a kernel: field ``k`` of an arena (``size`` elements) as a 1-D view."""
    return buf[off[k]:off[k] + size]


@register_jitable(inline="always")
def rows(buf, off, k, n, width):
    """In a kernel: field ``k`` of an arena as its (n, width) view."""
    return field(buf, off, k, n * width).reshape((n, width))
