"""Process plumbing shared by the two programs' command lines."""

from __future__ import annotations

import ctypes
import re
import signal


def sigterm_as_interrupt() -> None:
    """Treat SIGTERM like Ctrl-C, so a process stopped by a supervisor still
    closes its logs and sockets cleanly (the ``finally`` blocks run)."""

    def _raise(signum, frame):  # noqa: ARG001 - signal handler signature
        # once: a second SIGTERM while the process stops (a supervisor that signals twice, or pkill matching
        # a wrapper too) would raise again in whatever runs then, the interpreter's exit handlers included,
        # and print their traceback
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _raise)


def run_stoppable(name: str, run, args) -> int:
    """``run(args)`` with SIGTERM as Ctrl-C; a stop during start-up (imports,
    compilation) prints "NAME: stopped" instead of a traceback."""
    import sys

    sigterm_as_interrupt()
    try:
        return run(args)
    except KeyboardInterrupt:
        print(f"{name}: stopped", file=sys.stderr)
        return 0


def freeze_startup_objects() -> None:
    """Move every object the start-up made (modules, numba's dispatchers and types, the kernels' arrays,
    ~125,000 in the autopilot) out of the cyclic garbage collector's generations (``gc.freeze``): they live
    as long as the process, and each full collection scanned them all, ~45 ms in the autopilot at --speed 1
    (AMD EPYC, 2026-12-24), twice the lockstep's resend time. Called by both lockstep loops before their
    first tick; the flight's own garbage is collected as before."""
    import gc

    gc.collect()
    gc.freeze()


_MADV_DONTNEED = 4  # <sys/mman.h> on Linux
_SMAPS_RANGE = re.compile(r"([0-9a-f]+)-([0-9a-f]+) (\S+) \S+ \S+ \S+\s*(.*)$")


def release_llvm_pages() -> int:
    """Unmap from this process the pages of LLVM's library that loading the kernels touched.

    Numba links every kernel it loads from its cache with LLVM (and compiles its own
    runtime with it at each start): about 67 MB of libllvmlite.so's code and read-only
    data become resident, in each process, and no kernel call ever runs LLVM again.
    ``madvise(MADV_DONTNEED)`` on a read-only file mapping without private pages only
    drops this process's page-table entries: the pages stay in the page cache (shared,
    reclaimable) and come back as minor faults if a later compile needs them. Mappings
    holding private copy-on-write pages (the relocated RELRO segment) are left alone.
    Call once every per-tick kernel has run. Returns the bytes released (0 off Linux).
    """
    try:
        with open("/proc/self/smaps") as fh:
            lines = fh.read().splitlines()
        libc = ctypes.CDLL(None, use_errno=True)
        madvise = libc.madvise
    except (OSError, AttributeError):
        return 0
    madvise.argtypes = (ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int)
    maps: list[list] = []  # [start, end, permissions, path, anonymous kB]
    for line in lines:
        m = _SMAPS_RANGE.match(line)
        if m:
            maps.append([int(m[1], 16), int(m[2], 16), m[3], m[4], None])
        elif line.startswith("Anonymous:") and maps:
            maps[-1][4] = int(line.split()[1])
    released = 0
    for start, end, perms, path, anonymous_kb in maps:
        if "libllvmlite" in path and "w" not in perms and anonymous_kb == 0 \
                and madvise(start, end - start, _MADV_DONTNEED) == 0:
            released += end - start
    return released
