"""Running ``python -m gcs_tools`` as a user does, for the toolbox tests."""

from __future__ import annotations

import os
import subprocess
import sys

from tests.support import ROOT


def run_tool(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run([sys.executable, "-m", "gcs_tools", *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout)


def one_sentence_error(proc: subprocess.CompletedProcess) -> str:
    """The failure's stderr: exactly one line 'gcs_tools: error: …', no traceback."""
    assert proc.returncode != 0, proc.stdout
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("gcs_tools: error: "), proc.stderr
    assert "Traceback" not in proc.stderr
    return lines[0]
