"""MAVSDK-Python 3.x (the API most published scripts use) as a subprocess of the test.

MAVSDK 3.x and 4.x cannot share one interpreter, so the 3.x scripts in
``mavsdk3_scripts/`` run under a second interpreter whose venv holds
``mavsdk>=3,<4`` (``tests.support.mavsdk3_python()``, made once per test
session). Each script prints one JSON object on its last stdout line; a
missing venv or a failed script fails the test.
"""

from __future__ import annotations

import json
import socket
import subprocess
from pathlib import Path

from tests.support import ROOT, mavsdk3_python

SCRIPTS = Path(__file__).resolve().parent / "mavsdk3_scripts"


def free_tcp_port() -> int:
    """A free TCP port for the script's own mavsdk_server (gRPC), so parallel tests never share one."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_mavsdk3(script: str, *args: str, timeout_s: float = 150.0) -> dict:
    """Run ``mavsdk3_scripts/<script>`` under MAVSDK 3.x and return its JSON answer."""
    assert mavsdk3_python().exists(), f"MAVSDK 3.x interpreter missing: {mavsdk3_python()}"
    proc = subprocess.run([str(mavsdk3_python()), str(SCRIPTS / script), "--grpc-port", str(free_tcp_port()),
                           *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout_s)
    lines = [ln for ln in proc.stdout.splitlines() if ln.strip()]
    assert proc.returncode == 0 and lines, f"MAVSDK 3.x script {script} failed:\n{proc.stdout}\n{proc.stderr}"
    return json.loads(lines[-1])
