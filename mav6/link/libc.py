"""The C library's ``poll``, ``recvfrom`` and ``sendto``, callable from compiled kernels (numba intrinsics).

For the flight process's compiled lockstep loop (``autopilot.wire_tick.serve_ticks``): at ``--speed 1``
the Python around each tick's three system calls cost more than the calls (README "Performance").
Each intrinsic declares the libc function by name; the process's dynamic linker resolves it when numba
loads the kernel (from its cache too). Arguments are arrays (their data pointers are passed) and
integers; the results are the calls' own (-1 on an error: the caller then hands over to Python, whose
socket calls report it).
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic, register_jitable

_I32, _I64 = ir.IntType(32), ir.IntType(64)
_PTR = ir.IntType(8).as_pointer()

POLLIN = 0x001
MSG_DONTWAIT = 0x40
SOCKADDR_IN_SIZE = 16


def _data(context, builder, array_type, value):
    return builder.bitcast(context.make_array(array_type)(context, builder, value).data, _PTR)


@intrinsic
def poll(typingctx, fds, nfds, timeout_ms):
    """``poll(fds, nfds, timeout_ms)``: ``fds`` an int16 array of ``struct pollfd`` (8 bytes each: the fd as
    int32, then events and revents as int16), written in place."""
    sig = types.int64(fds, types.int64, types.int64)

    def codegen(context, builder, signature, args):
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_I32, [_PTR, _I64, _I32]), "poll")
        r = builder.call(fn, [_data(context, builder, signature.args[0], args[0]), args[1],
                              builder.trunc(args[2], _I32)])
        return builder.sext(r, _I64)

    return sig, codegen


@intrinsic
def recvfrom(typingctx, fd, buf, flags, src, src_len):
    """``recvfrom(fd, buf, len(buf), flags, src, src_len)``: the sender's address into ``src`` (uint8, 16 bytes),
    ``src_len`` an int32 array of one (in: the room, 16; out: the address's length)."""
    sig = types.int64(types.int64, buf, types.int64, src, src_len)

    def codegen(context, builder, signature, args):
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_I64, [_I32, _PTR, _I64, _I32, _PTR, _PTR]),
                                            "recvfrom")
        ary = context.make_array(signature.args[1])(context, builder, args[1])
        return builder.call(fn, [builder.trunc(args[0], _I32), builder.bitcast(ary.data, _PTR), ary.nitems,
                                 builder.trunc(args[2], _I32), _data(context, builder, signature.args[3], args[3]),
                                 _data(context, builder, signature.args[4], args[4])])

    return sig, codegen


@intrinsic
def sendto(typingctx, fd, buf, n, flags, dest):
    """``sendto(fd, buf, n, flags, dest, 16)``: the first ``n`` bytes of ``buf`` to the IPv4 address ``dest``
    (uint8, a ``struct sockaddr_in``: :func:`sockaddr_in`)."""
    sig = types.int64(types.int64, buf, types.int64, types.int64, dest)

    def codegen(context, builder, signature, args):
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_I64, [_I32, _PTR, _I64, _I32, _PTR, _I32]),
                                            "sendto")
        return builder.call(fn, [builder.trunc(args[0], _I32), _data(context, builder, signature.args[1], args[1]),
                                 args[2], builder.trunc(args[3], _I32),
                                 _data(context, builder, signature.args[4], args[4]),
                                 ir.Constant(_I32, SOCKADDR_IN_SIZE)])

    return sig, codegen


@intrinsic
def monotonic_ns(typingctx, scratch):
    """``clock_gettime(CLOCK_MONOTONIC)`` in ns (Python's ``time.monotonic`` clock); ``scratch`` an int64 array of
    two (the ``struct timespec``)."""
    sig = types.int64(scratch)

    def codegen(context, builder, signature, args):
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_I32, [_I32, _PTR]), "clock_gettime")
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        builder.call(fn, [ir.Constant(_I32, 1), builder.bitcast(ary.data, _PTR)])  # CLOCK_MONOTONIC
        ts = builder.bitcast(ary.data, _I64.as_pointer())
        sec = builder.load(ts)
        nsec = builder.load(builder.gep(ts, [ir.Constant(_I32, 1)]))
        return builder.add(builder.mul(sec, ir.Constant(_I64, 1_000_000_000)), nsec)

    return sig, codegen


@intrinsic
def sleep_until_ns(typingctx, t_ns, scratch):
    """``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`` to ``t_ns`` of :func:`monotonic_ns`'s clock (``scratch``: an
    int64 array of two); returns its result (0, or an error number: EINTR on a signal)."""
    sig = types.int64(types.int64, scratch)

    def codegen(context, builder, signature, args):
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_I32, [_I32, _I32, _PTR, _PTR]),
                                            "clock_nanosleep")
        ary = context.make_array(signature.args[1])(context, builder, args[1])
        ts = builder.bitcast(ary.data, _I64.as_pointer())
        billion = ir.Constant(_I64, 1_000_000_000)
        builder.store(builder.sdiv(args[0], billion), ts)
        builder.store(builder.srem(args[0], billion), builder.gep(ts, [ir.Constant(_I32, 1)]))
        null = ir.Constant(_PTR, None)
        r = builder.call(fn, [ir.Constant(_I32, 1), ir.Constant(_I32, 1), builder.bitcast(ary.data, _PTR), null])
        return builder.sext(r, _I64)

    return sig, codegen


@register_jitable
def same_address(src, addr, any_host: bool) -> bool:
    """Whether the ``struct sockaddr_in`` ``src`` (a datagram's sender) is ``addr``: its port, and its host unless
    ``any_host`` (an address of 0.0.0.0, which any local address reaches)."""
    if src[2] != addr[2] or src[3] != addr[3]:
        return False
    if not any_host:
        for j in range(4, 8):
            if src[j] != addr[j]:
                return False
    return True


def sockaddr_in(host: str, port: int) -> np.ndarray:
    """The ``struct sockaddr_in`` of an IPv4 address (Linux: family, port in network order, address, zeros)."""
    out = np.zeros(SOCKADDR_IN_SIZE, dtype=np.uint8)
    out[0:2] = np.frombuffer(np.uint16(2).tobytes(), np.uint8)  # AF_INET, host order
    out[2:4] = (port >> 8) & 0xFF, port & 0xFF
    out[4:8] = [int(b) for b in host.split(".")]
    return out


def address_of(sockaddr: np.ndarray) -> tuple[str, int]:
    """(host, port) of a ``struct sockaddr_in`` (:func:`sockaddr_in`'s inverse)."""
    return ".".join(str(int(b)) for b in sockaddr[4:8]), (int(sockaddr[2]) << 8) | int(sockaddr[3])


def pollfds(fds: list[int]) -> np.ndarray:
    """A ``struct pollfd`` array (int16, see :func:`poll`) waiting for input on ``fds``."""
    out = np.zeros(4 * len(fds), dtype=np.int16)
    out.view(np.int32)[0::2] = fds
    out[2::4] = POLLIN
    return out


__all__ = ["MSG_DONTWAIT", "POLLIN", "address_of", "monotonic_ns", "poll", "pollfds", "recvfrom", "same_address",
           "sendto", "sleep_until_ns", "sockaddr_in"]
