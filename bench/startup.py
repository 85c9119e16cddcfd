"""Start-up time of the two processes, cold (fresh source tree, empty caches) and warm.

    .venv/bin/python bench/startup.py [--repeats 3]

For each case it starts the real programs and measures, in wall seconds
from the start command:

- ``heartbeat``: the first HEARTBEAT a ground station receives (the
  autopilot's on its QGroundControl port; the SITL's on the simulator port,
  where it comes with its first sensor datagram);
- ``ready``: the process is ready to fly (the autopilot prints "listening for
  the SITL", the SITL "sending sensors"): every kernel loaded.

Cold runs copy the source tree (no ``__pycache__``, so numba's cache is
empty) and run the programs from the copy; warm runs repeat the start in
the same copy. "both" starts the two together, as ``gcs_tools stack`` does,
on the same two cores. "install" is the README's install command's last step on a
cold tree (``python -m mav6.kernels``: every kernel, ahead of the first start), and "both
after install" the first start that follows it. "autopilot-serial" is the autopilot compiling in its own
process (``MAV6_COMPILE_JOBS=0``) instead of in parallel child processes: the
choice the default makes, measured. Medians over ``--repeats`` are printed, with the
machine.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pymavlink import mavutil  # noqa: E402

from mav6.link.ports import Ports  # noqa: E402

PACKAGES = ("mav6", "sitl", "autopilot", "gcs_tools")


def fresh_tree(parent: Path) -> Path:
    tree = Path(tempfile.mkdtemp(prefix="mav6-cold-", dir=parent))
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, tree / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    return tree


def _watch(proc: subprocess.Popen, marker: str, t0: float, out: dict) -> None:
    for line in proc.stderr:
        if marker in line and "ready" not in out:
            out["ready"] = time.monotonic() - t0


def _start(tree: Path, module: str, *args: str, extra_env: dict[str, str] | None = None) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "MAV6_COMPILE_JOBS")}
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra_env or {})
    return subprocess.Popen([sys.executable, "-m", module, *args], cwd=tree, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _heartbeat(sock_url: str, t0: float, out: dict, key: str, timeout_s: float = 120.0) -> None:
    conn = mavutil.mavlink_connection(sock_url, source_system=255)
    try:
        if conn.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout_s) is not None:
            out[key] = time.monotonic() - t0
    finally:
        conn.close()


def run_case(tree: Path, case: str, instance: int) -> dict[str, float]:
    ports = Ports(instance)
    t0 = time.monotonic()
    res: dict[str, float] = {}
    procs, threads = [], []
    if case in ("autopilot", "both", "autopilot-serial"):
        hb = threading.Thread(target=_heartbeat, args=(f"udpin:127.0.0.1:{ports.gcs_remote}", t0, res,
                                                       "heartbeat"))
        hb.start()
        threads.append(hb)
        serial = {"MAV6_COMPILE_JOBS": "0"} if case == "autopilot-serial" else None  # compile in-process
        ap = _start(tree, "autopilot", "-i", str(instance), extra_env=serial)
        ap_out: dict = {}
        procs.append((ap, "listening for the SITL", ap_out))
    if case == "sitl":
        hb = threading.Thread(target=_heartbeat, args=(f"udpin:127.0.0.1:{ports.sim}", t0, res, "heartbeat"))
        hb.start()
        threads.append(hb)
    if case in ("sitl", "both"):
        procs.append((_start(tree, "sitl", "-i", str(instance), "--speed", "max"), "sending sensors", {}))
    watchers = [threading.Thread(target=_watch, args=(p, marker, t0, out), daemon=True) for p, marker, out in procs]
    for w in watchers:
        w.start()
    for t in threads:
        t.join()
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not all("ready" in out for _, _, out in procs):
        time.sleep(0.05)  # polling the watchers' results for the report; nothing is synchronised by it
    res["ready"] = max(out.get("ready", float("nan")) for _, _, out in procs)
    for p, _, _ in procs:
        p.terminate()
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
    return res


def install_compile_s(tree: Path) -> float:
    """The README's install command's last step on a cold tree: ``python -m mav6.kernels`` (every
    group, two at a time), wall seconds."""
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "MAV6_COMPILE_JOBS")}
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-m", "mav6.kernels"], cwd=tree, env=env, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.monotonic() - t0


def free_instance(start: int) -> int:
    for n in range(start, start + 500):
        if Ports(n).free():
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                try:
                    s.bind(("127.0.0.1", Ports(n).gcs_remote))
                except OSError:
                    continue
            return n
    raise RuntimeError("no free instance")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    cpu = next((ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                if ln.startswith("model name")), platform.processor())
    print(f"machine: {os.cpu_count()} cores, {cpu}; python {platform.python_version()}")
    results: dict[tuple[str, str], list[dict[str, float]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            for case in ("autopilot", "autopilot-serial", "sitl", "both"):
                tree = fresh_tree(Path(tmp))
                for kind in ("cold", "warm"):
                    res = run_case(tree, case, free_instance(400 + 7 * r))
                    results.setdefault((case, kind), []).append(res)
                    print(f"  repeat {r + 1} {case:16s} {kind}: heartbeat {res.get('heartbeat', float('nan')):5.2f} s, "
                          f"ready {res['ready']:5.2f} s", flush=True)
                shutil.rmtree(tree)
            # what the README's install command does last, then the first start of both (warm by then)
            tree = fresh_tree(Path(tmp))
            compile_s = install_compile_s(tree)
            res = run_case(tree, "both", free_instance(400 + 7 * r))
            results.setdefault(("install", "cold"), []).append({"ready": compile_s})
            results.setdefault(("both", "after install"), []).append(res)
            print(f"  repeat {r + 1} install: python -m mav6.kernels {compile_s:5.2f} s; then both start: ready "
                  f"{res['ready']:5.2f} s", flush=True)
            shutil.rmtree(tree)
    print("\nmedians (s)                     first HEARTBEAT   ready to fly (install: its compile step)")
    for (case, kind), rs in results.items():
        hb = statistics.median(r.get("heartbeat", float("nan")) for r in rs)
        ready = statistics.median(r["ready"] for r in rs)
        print(f"  {case:16s} {kind:13s} {hb:8.2f}        {ready:8.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
