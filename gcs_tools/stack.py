"""``gcs_tools stack``: the SITL and the autopilot together, on their defaults.

Starts ``python -m autopilot`` and ``python -m sitl`` for each vehicle
(instance i uses every port + i, as PX4's multi-vehicle SITL), prints where
QGroundControl and MAVSDK connect, and stops everything on Ctrl-C or as
soon as one process dies, returning that process's error.

Each child's stderr is read by a thread (so a chatty child can never block
on a full pipe), echoed unless ``quiet``, and its last lines kept for the
error message.
"""

from __future__ import annotations

import collections
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from mav6.link.ports import Ports

ROOT = Path(__file__).resolve().parent.parent


@dataclass
class Member:
    name: str
    proc: subprocess.Popen
    tail: collections.deque = field(default_factory=lambda: collections.deque(maxlen=40))
    reader: threading.Thread | None = None

    def error_line(self) -> str:
        """The child's last line that says 'error' (else its last line)."""
        if self.reader is not None:
            self.reader.join(timeout=2.0)
        lines = [ln for ln in self.tail if ln.strip()]
        return next((ln for ln in reversed(lines) if "error" in ln.lower()), lines[-1] if lines else "")


def _drain(member: Member, echo: bool) -> None:
    for line in member.proc.stderr:
        line = line.rstrip("\n")
        member.tail.append(line)
        if echo:
            print(line, file=sys.stderr, flush=True)


def _compile_once(quiet: bool) -> None:
    """Several vehicles: compile a cold kernel cache once, for all of them, before they start
    (one vehicle starts at once instead: its autopilot shows in QGroundControl while it compiles)."""
    from mav6.kernels import ALL, cold_kernels

    if cold_kernels(ALL):
        subprocess.run([sys.executable, "-m", "mav6.kernels"], cwd=ROOT,
                       stderr=subprocess.DEVNULL if quiet else None, check=False)


def start_stack(count: int = 1, instance: int = 0, speed: str = "1", seed: int = 0, vehicle: str | None = None,
                extra_sitl: list[str] | None = None, extra_autopilot: list[str] | None = None,
                quiet: bool = False) -> list[Member]:
    members: list[Member] = []
    if count > 1:
        _compile_once(quiet)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    for k in range(count):
        i = instance + k
        ap = [sys.executable, "-m", "autopilot", "-i", str(i)] + (extra_autopilot or [])
        if count > 1:  # PX4's multi-vehicle SITL: every vehicle's GCS link to the one QGroundControl port
            ap += ["--gcs", f"udpout:127.0.0.1:{Ports(instance).gcs_remote}"]
        si = [sys.executable, "-m", "sitl", "-i", str(i), "--speed", speed, "--seed", str(seed + k)]
        if vehicle:
            ap += ["--vehicle", vehicle]
            si += ["--vehicle", vehicle]
        si += extra_sitl or []
        out = subprocess.DEVNULL if quiet else None
        for name, cmd in ((f"autopilot {i}", ap), (f"sitl {i}", si)):
            # own process group: a Ctrl-C reaches the stack, which then stops the children in order
            proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
                                    env=env, start_new_session=True)
            m = Member(name, proc)
            m.reader = threading.Thread(target=_drain, args=(m, not quiet), daemon=True)
            m.reader.start()
            members.append(m)
    return members


def start_viewer(instance: int, port: int | None = None, timeout_s: float = 120.0, quiet: bool = False) -> Member:
    """``gcs_tools view`` of ``instance`` as a child, on the API port (QGroundControl's stays free);
    ``port`` None or negative: its default. Its own lower CPU priority keeps it off the flight's way."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    cmd = [sys.executable, "-m", "gcs_tools", "view", "-i", str(instance), "--api", "--timeout", f"{timeout_s:g}"]
    if port is not None and port >= 0:
        cmd += ["--port", str(port)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL if quiet else None, stderr=subprocess.PIPE,
                            stdin=subprocess.DEVNULL, text=True, env=env, start_new_session=True)
    m = Member(f"view {instance}", proc)
    m.reader = threading.Thread(target=_drain, args=(m, True), daemon=True)
    m.reader.start()
    return m


def stop_stack(members: list[Member], timeout_s: float = 5.0) -> None:
    for m in members:
        if m.proc.poll() is None:
            m.proc.terminate()  # SIGTERM: both processes stop as on Ctrl-C
    deadline = time.monotonic() + timeout_s
    for m in members:
        try:
            m.proc.wait(max(deadline - time.monotonic(), 0.1))
        except subprocess.TimeoutExpired:
            m.proc.kill()
            m.proc.wait()
        if m.reader is not None:
            m.reader.join(timeout=2.0)


def describe(count: int, instance: int) -> str:
    """Where each vehicle is seen. One vehicle: every port +N (test runs side by side stay apart);
    several: all on the first instance's QGroundControl port, told apart by system id (instance + 1)."""
    lines = []
    qgc = Ports(instance).gcs_remote
    for k in range(count):
        i = instance + k
        p = Ports(i)
        gcs = qgc if count > 1 else p.gcs_remote
        lines.append(f"vehicle {k + 1} (instance {i}, system id {i + 1}): QGroundControl on UDP {gcs} "
                     f"(its default{'' if gcs == 14550 else ' +' + str(gcs - 14550)}), "
                     f"MAVSDK udpin://0.0.0.0:{p.api_remote}, pymavlink udpin:0.0.0.0:{gcs}"
                     + (f" (gcs_tools --sysid {i + 1} -i {instance})" if count > 1 else ""))
    return "\n".join(lines)


def exit_status(m: Member) -> tuple[int, str]:
    """(exit code for the stack, one sentence) of a member that has stopped."""
    rc = m.proc.returncode
    if rc < 0:
        try:
            sig = signal.Signals(-rc).name
        except ValueError:
            sig = f"signal {-rc}"
        return 1, f"{m.name} was killed by {sig}"
    line = m.error_line()
    return rc, f"{m.name} stopped (exit {rc})" + (f": {line}" if line else "")


def supervise(members: list[Member], poll_s: float = 0.2) -> int:
    """Wait until a member stops; stop the others; return its exit code (0 on Ctrl-C)."""
    try:
        while True:
            for m in members:
                if m.proc.poll() is not None:
                    rc, text = exit_status(m)
                    print(f"gcs_tools: {'error: ' if rc else ''}{text}", file=sys.stderr, flush=True)
                    stop_stack(members)
                    return rc
            time.sleep(poll_s)  # supervision poll of child processes, not synchronisation
    except KeyboardInterrupt:
        print("gcs_tools: stopping the stack", file=sys.stderr, flush=True)
        import signal

        for sig in (signal.SIGINT, signal.SIGTERM):  # a second Ctrl-C must not cut the clean stop short
            signal.signal(sig, signal.SIG_IGN)
        stop_stack(members)
        return 0


def run_stack(count: int, instance: int, speed: str, seed: int, vehicle: str | None,
              extra_autopilot: list[str] | None = None, view: int | None = None) -> int:
    from mav6.link.process import sigterm_as_interrupt

    sigterm_as_interrupt()  # `kill` stops the stack as cleanly as Ctrl-C
    members = start_stack(count, instance, speed, seed, vehicle, extra_autopilot=extra_autopilot)
    if view is not None:  # of the first vehicle; it prints its URL, then waits for the vehicle
        members.append(start_viewer(instance, view))
    print(describe(count, instance), flush=True)
    print("Ctrl-C stops the stack.", flush=True)
    return supervise(members)
