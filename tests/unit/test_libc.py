"""The C library's socket calls from compiled code (mav6.link.libc), over real UDP sockets on localhost."""

from __future__ import annotations

import socket
import time

import numba
import numpy as np
import pytest

from mav6.link import libc


@numba.njit
def _exchange(fds, fd, rx, src, src_len, dest, tx, n, timespec, timeout_ms):
    t0 = libc.monotonic_ns(timespec)
    ready = libc.poll(fds, fds.shape[0] // 4, timeout_ms)
    src_len[0] = src.shape[0]
    got = libc.recvfrom(fd, rx, libc.MSG_DONTWAIT, src, src_len)
    sent = libc.sendto(fd, tx, n, 0, dest) if got >= 0 else -1
    return ready, got, sent, libc.monotonic_ns(timespec) - t0


@pytest.fixture
def pair():
    a, b = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    for s in (a, b):
        s.bind(("127.0.0.1", 0))
    yield a, b
    a.close()
    b.close()


def _call(a, b, timeout_ms: int):
    rx, src = np.zeros(64, np.uint8), np.zeros(16, np.uint8)
    tx = np.frombuffer(b"the answer", np.uint8).copy()
    out = _exchange(libc.pollfds([a.fileno()]), a.fileno(), rx, src, np.zeros(1, np.int32),
                    libc.sockaddr_in(*b.getsockname()), tx, 6, np.zeros(2, np.int64), timeout_ms)
    return out, rx, src


def test_a_datagram_is_polled_read_with_its_sender_and_answered(pair):
    a, b = pair
    b.sendto(b"a tick", a.getsockname())
    (ready, got, sent, _), rx, src = _call(a, b, 1000)
    assert (ready, got, sent) == (1, 6, 6)
    assert bytes(rx[:6]) == b"a tick"
    assert libc.address_of(src) == b.getsockname()
    b.settimeout(2.0)
    assert b.recv(64) == b"the an"


def test_nothing_waiting_times_out_and_reads_nothing(pair):
    a, b = pair
    wall = time.monotonic()
    (ready, got, sent, elapsed_ns), _, _ = _call(a, b, 30)
    assert (ready, got, sent) == (0, -1, -1)
    assert 0.02 <= elapsed_ns * 1e-9 <= time.monotonic() - wall  # the compiled clock is time.monotonic's


def test_addresses_round_trip():
    for host, port in (("127.0.0.1", 14550), ("10.0.0.254", 1), ("192.168.1.20", 65535)):
        assert libc.address_of(libc.sockaddr_in(host, port)) == (host, port)


def test_a_sender_is_its_address_by_port_and_host_or_port_alone_for_any_host():
    a = libc.sockaddr_in("127.0.0.1", 4560)
    assert libc.same_address(a, libc.sockaddr_in("127.0.0.1", 4560), False)
    assert not libc.same_address(a, libc.sockaddr_in("127.0.0.1", 4561), False)
    assert not libc.same_address(a, libc.sockaddr_in("10.0.0.1", 4560), False)
    assert libc.same_address(a, libc.sockaddr_in("0.0.0.0", 4560), True)
    assert not libc.same_address(a, libc.sockaddr_in("0.0.0.0", 4561), True)
