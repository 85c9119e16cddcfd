"""Process plumbing shared by the two programs' command lines."""

from __future__ import annotations

import signal


def sigterm_as_interrupt() -> None:
    """Treat SIGTERM like Ctrl-C, so a process stopped by a supervisor still
    closes its logs and sockets cleanly (the ``finally`` blocks run)."""

    def _raise(signum, frame):  # noqa: ARG001 - signal handler signature
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _raise)
