"""Output: permanent lines on stdout (plain text, as the README shows them), a live progress
line on stderr (rich; transient, so a terminal keeps only the permanent lines)."""

from __future__ import annotations

import sys
import time

from rich.console import Console
from rich.live import Live
from rich.text import Text

PHASE_NAMES = {0: "0 on ground", 1: "1 altitude", 2: "2 yaw", 3: "3 roll/y", 4: "4 pitch/x"}
SEVERITY_NAMES = {0: "EMERGENCY", 1: "ALERT", 2: "CRITICAL", 3: "ERROR", 4: "WARNING", 5: "NOTICE", 6: "INFO",
                  7: "DEBUG"}

err_console = Console(stderr=True, highlight=False)


def say(text: str) -> None:
    """A permanent line of output."""
    print(text, flush=True)


def statustext_printer(clock):
    """An ``on_statustext`` callback printing 'vehicle: <text>' with the vehicle's clock."""
    def show(s) -> None:
        sev = "" if s.severity >= 6 else f"{SEVERITY_NAMES.get(s.severity, s.severity)}: "
        say(f"  t = {clock():6.1f} s  vehicle: {sev}{s.text}")
    return show


class LiveLine:
    """One line of progress, redrawn at most ``hz`` times a second (on a terminal only)."""

    def __init__(self, hz: float = 8.0) -> None:
        self._live = Live(Text(""), console=err_console, transient=True, auto_refresh=False)
        self._period = 1.0 / hz
        self._next = 0.0

    def __enter__(self) -> LiveLine:
        if err_console.is_terminal:
            self._live.start()
        return self

    def __exit__(self, *exc) -> None:
        if err_console.is_terminal:
            self._live.stop()

    def update(self, text: str) -> None:
        now = time.monotonic()
        if now >= self._next and err_console.is_terminal:
            self._next = now + self._period
            self._live.update(Text(text), refresh=True)


def fail(message: str) -> int:
    """Print the one-sentence error; the exit code of a failure."""
    print(f"gcs_tools: error: {message}", file=sys.stderr, flush=True)
    return 1
