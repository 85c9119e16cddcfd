"""``gcs_tools stack``: the SITL and the autopilot together, on their defaults.

Starts ``python -m autopilot`` and ``python -m sitl`` for each vehicle
(instance i uses every port + i, as PX4's multi-vehicle SITL), prints where
QGroundControl and MAVSDK connect, and stops everything on Ctrl-C or as
soon as one process dies, returning that process's error.
"""

from __future__ import annotations

import subprocess
import sys
import time
from dataclasses import dataclass

from mav6.ports import Ports


@dataclass
class Member:
    name: str
    proc: subprocess.Popen


def start_stack(count: int = 1, instance: int = 0, speed: str = "1", seed: int = 0, vehicle: str | None = None,
                extra_sitl: list[str] | None = None, extra_autopilot: list[str] | None = None,
                quiet: bool = False) -> list[Member]:
    members: list[Member] = []
    for k in range(count):
        i = instance + k
        ap = [sys.executable, "-m", "autopilot", "-i", str(i)] + (extra_autopilot or [])
        si = [sys.executable, "-m", "sitl", "-i", str(i), "--speed", speed, "--seed", str(seed + k)]
        if vehicle:
            ap += ["--vehicle", vehicle]
            si += ["--vehicle", vehicle]
        si += extra_sitl or []
        out = subprocess.DEVNULL if quiet else None
        members.append(Member(f"autopilot {i}", subprocess.Popen(ap, stdout=out, stderr=subprocess.PIPE, text=True)))
        members.append(Member(f"sitl {i}", subprocess.Popen(si, stdout=out, stderr=subprocess.PIPE, text=True)))
    return members


def stop_stack(members: list[Member], timeout_s: float = 5.0) -> None:
    for m in members:
        if m.proc.poll() is None:
            m.proc.terminate()
    deadline = time.monotonic() + timeout_s
    for m in members:
        try:
            m.proc.wait(max(deadline - time.monotonic(), 0.1))
        except subprocess.TimeoutExpired:
            m.proc.kill()
            m.proc.wait()


def describe(count: int, instance: int) -> str:
    lines = []
    for k in range(count):
        p = Ports(instance + k)
        lines.append(f"vehicle {k + 1} (instance {instance + k}): QGroundControl on UDP {p.gcs_remote} "
                     f"(its default{'' if p.gcs_remote == 14550 else ' +' + str(instance + k)}), "
                     f"MAVSDK udpin://0.0.0.0:{p.api_remote}, pymavlink udpin:0.0.0.0:{p.gcs_remote}")
    return "\n".join(lines)


def run_stack(count: int, instance: int, speed: str, seed: int, vehicle: str | None) -> int:
    members = start_stack(count, instance, speed, seed, vehicle)
    print(describe(count, instance), flush=True)
    print("Ctrl-C stops the stack.", flush=True)
    try:
        while True:
            for m in members:
                rc = m.proc.poll()
                if rc is not None:
                    err = (m.proc.stderr.read() if m.proc.stderr else "").strip().splitlines()
                    last = next((ln for ln in reversed(err) if "error" in ln), err[-1] if err else "")
                    print(f"gcs_tools: {m.name} stopped (exit {rc}): {last}", file=sys.stderr)
                    stop_stack(members)
                    return rc or 1
            time.sleep(0.2)  # supervision poll of child processes, not synchronisation
    except KeyboardInterrupt:
        print("gcs_tools: stopping the stack", file=sys.stderr)
        stop_stack(members)
        return 0
