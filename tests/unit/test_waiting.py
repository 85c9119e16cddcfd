"""mav6.link.waiting: spin-then-block returns what select would, and backs off when spinning does not pay."""

from __future__ import annotations

import socket

import pytest

from mav6.link.waiting import BACK_OFF_WAITS, MISSES_TO_BACK_OFF, SpinWait


@pytest.fixture
def pair():
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    yield a, b
    a.close()
    b.close()


def test_data_waiting_is_a_hit(pair):
    a, b = pair
    waiter = SpinWait(0.01)
    b.send(b"x")
    assert waiter.wait([a.fileno()], 1.0) == [a.fileno()]
    assert (waiter.hits, waiter.blocks) == (1, 0)


def test_no_spin_blocks_and_times_out(pair):
    a, _ = pair
    waiter = SpinWait(0.01)
    assert waiter.wait([a.fileno()], 0.0, spin=False) == []
    assert (waiter.hits, waiter.blocks, waiter.misses) == (0, 1, 0)


def test_misses_back_off_then_spin_again(pair):
    a, b = pair
    waiter = SpinWait(1e-5)
    for _ in range(MISSES_TO_BACK_OFF):  # nothing arrives within the budget: misses
        assert waiter.wait([a.fileno()], 0.0) == []
    assert waiter.back_off == BACK_OFF_WAITS
    b.send(b"x")
    for _ in range(BACK_OFF_WAITS):  # backing off: every wait blocks, even with data waiting
        assert waiter.wait([a.fileno()], 0.0) == [a.fileno()]
    assert waiter.hits == 0
    assert waiter.wait([a.fileno()], 0.0) == [a.fileno()]  # spinning again
    assert waiter.hits == 1


def test_zero_budget_never_spins(pair):
    a, b = pair
    waiter = SpinWait(0.0)
    b.send(b"x")
    assert waiter.wait([a.fileno()], 0.0) == [a.fileno()]
    assert (waiter.hits, waiter.blocks) == (0, 1)
