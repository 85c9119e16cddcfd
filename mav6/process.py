"""Process plumbing shared by the two programs' command lines."""

from __future__ import annotations

import signal


def sigterm_as_interrupt() -> None:
    """Treat SIGTERM like Ctrl-C, so a process stopped by a supervisor still
    closes its logs and sockets cleanly (the ``finally`` blocks run)."""

    def _raise(signum, frame):  # noqa: ARG001 - signal handler signature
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
