"""mav6.link.process: a process stopped by SIGTERM says so and exits cleanly, also when signalled twice."""

from __future__ import annotations

import subprocess
import sys

from tests.support import ROOT

PROBE = """
import atexit, os, signal, time
from mav6.link.process import run_stoppable

def run(_):
    try:
        os.kill(os.getpid(), signal.SIGTERM)  # the supervisor's stop
        time.sleep(5)
    finally:
        print("cleaned up", flush=True)
    return 0

# a second SIGTERM while the interpreter exits (a supervisor that signals twice; pkill matching a wrapper too)
atexit.register(lambda: (os.kill(os.getpid(), signal.SIGTERM), time.sleep(0.2)))
raise SystemExit(run_stoppable("probe", run, None))
"""


def test_a_second_sigterm_while_stopping_prints_no_traceback():
    r = subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "cleaned up"
    assert r.stderr.strip() == "probe: stopped"  # (before: "Exception ignored in atexit callback", a traceback)
