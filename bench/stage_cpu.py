"""CPU per tick of each stage, measured inside the real two processes (not in one, as tick_profile).

``bench/tick_profile.py`` runs both sides in one process, where each side's caches stay warm for
the other; on this project's VMs the real processes pay up to twice that. This bench starts the
real ``python -m autopilot -i N --goto 15,20,30 --no-gcs`` and ``python -m sitl -i N --speed S
--duration D`` (``--links``: the autopilot's links on, nobody connected, as ``bench/realtime_cpu.py``
runs it; ``--gcs``: the links on and ``bench/loop.py``'s ground station
attached), each through a probe that wraps the stages below with a thread-CPU clock
(``time.thread_time_ns``, ~1 µs a wrapped call on this VM) and prints, at exit, µs of CPU per tick
for each. The first ``SKIP_CALLS`` calls of every stage (the warm-up's scratch runs and the first
simulated second) are not counted.

It also answers which side bounds the lockstep at ``--speed max``: the autopilot's ``after()``
(commander, the core's finish and the next tick's preparation, the log) runs while the SITL
integrates, and the bench counts the ticks whose successor was already waiting when ``after()``
ended (the autopilot is then the bound: what it does after its answer is on the loop's path too).

    .venv/bin/python bench/stage_cpu.py --duration 30            # --speed max
    .venv/bin/python bench/stage_cpu.py --duration 20 --speed 1  # paced, as beside QGroundControl
"""

from __future__ import annotations

import argparse
import atexit
import collections
import importlib
import json
import select
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run as a script from any directory

from procs import child, free_instance, wait_listening  # noqa: E402 - bench/procs.py

SKIP_CALLS = 300

# (module, class, method, label): what each side's probe wraps. Nested stages are indented in the label.
AUTOPILOT_STAGES = (
    ("autopilot.hil_link", "SimLink", "receive", "receive (recvfrom, parse, samples)"),
    ("autopilot.runner", "FlightProcess", "fly", "fly (critical path)"),
    ("autopilot.pipeline", "TickPipeline", "estimate", "  estimator (predict, fusions, read-out)"),
    ("autopilot.core", "FlightCore", "run", "  core.run (the kernel call)"),
    ("autopilot.hil_link", "SimLink", "answer", "answer (encode, sendto)"),
    ("autopilot.runner", "FlightProcess", "after", "after the answer"),
    ("autopilot.core", "FlightCore", "finish", "  core.finish"),
    ("autopilot.commander", "Commander", "on_output", "  commander.on_output"),
    ("autopilot.commander", "Commander", "on_estimate", "  commander.on_estimate"),
    ("autopilot.core", "FlightCore", "prepare", "  core.prepare (the next tick's call)"),
    ("autopilot.gcs.link", "GcsLinkSet", "tick", "ground-station links: streams"),
    ("autopilot.gcs.link", "GcsLinkSet", "poll", "ground-station links: receive"),
)
SITL_STAGES = (  # (the second is called once a tick: the count of ticks)
    ("sitl.lockstep_tick", "LockstepTick", "receive", "receive (recv_into, compiled parse)"),
    ("sitl.lockstep_tick", "LockstepTick", "step", "tick.step (one compiled call: physics, sensors, datagram)"),
    ("sitl.lockstep_tick", "LockstepTick", "advance", "tick.advance (a fault due: apart)"),
    ("sitl.lockstep_tick", "LockstepTick", "sense", "tick.sense (a fault due: apart)"),
    ("sitl.hil_link", "HilLink", "send", "send (sendto)"),
)


# --- the probe (runs inside each child) ----------------------------------------------------------

def probe(side: str, out_path: str, argv: list[str]) -> int:
    acc: dict[str, list[int]] = collections.defaultdict(lambda: [0, 0])
    order: list[str] = []
    balance = {"after_wall_s": [], "waiting": 0, "ticks": 0}

    def wrap(module: str, cls_name: str, method: str, label: str) -> None:
        cls = getattr(importlib.import_module(module), cls_name)
        real = getattr(cls, method, None)
        if real is None:  # (an older tree without that stage)
            return
        order.append(label)

        def timed(*args, **kwargs):
            t = time.thread_time_ns()
            try:
                return real(*args, **kwargs)
            finally:
                entry = acc[label]
                entry[1] += 1
                if entry[1] > SKIP_CALLS:
                    entry[0] += time.thread_time_ns() - t

        setattr(cls, method, timed)

    for stage in AUTOPILOT_STAGES if side == "autopilot" else SITL_STAGES:
        wrap(*stage)
    if side == "autopilot":
        from autopilot.hil_link import SimLink
        from autopilot.runner import FlightProcess

        sockets = []
        real_answer, real_after = SimLink.answer, FlightProcess.after

        def answer(self, *args, **kwargs):
            if not sockets:
                sockets.append(self.sock)
            return real_answer(self, *args, **kwargs)

        def after(self, now_wall_s):
            t = time.perf_counter()
            real_after(self, now_wall_s)
            balance["ticks"] += 1
            if balance["ticks"] > SKIP_CALLS:
                balance["after_wall_s"].append(time.perf_counter() - t)
                if sockets and select.select(sockets, [], [], 0)[0]:
                    balance["waiting"] += 1

        SimLink.answer, FlightProcess.after = answer, after

    def dump() -> None:
        ticks = max(acc[order[1]][1] - SKIP_CALLS, 1)  # fly / tick.step: one call a tick
        rows = [(label, acc[label][0] / 1e3 / ticks, (acc[label][1] - SKIP_CALLS) / ticks)
                for label in order if acc[label][1] > SKIP_CALLS]
        result = {"ticks": ticks, "rows": rows}
        if balance["after_wall_s"]:
            result["after_wall_median_us"] = statistics.median(balance["after_wall_s"]) * 1e6
            result["next_tick_waiting"] = balance["waiting"] / len(balance["after_wall_s"])
        Path(out_path).write_text(json.dumps(result))

    atexit.register(dump)
    sys.argv = [side, *argv]
    return importlib.import_module(f"{side}.__main__").main()


# --- the bench ------------------------------------------------------------------------------------

def run(duration_s: float, speed: str, gcs: bool, links: bool = False) -> tuple[dict, dict, str]:
    from mav6.link.ports import Ports

    n = free_instance(330)
    with tempfile.TemporaryDirectory() as tmp:
        ap_json, sitl_json = str(Path(tmp) / "ap.json"), str(Path(tmp) / "sitl.json")
        ap_args = ["-i", str(n), "--goto", "15,20,30"] + ([] if gcs or links else ["--no-gcs"])
        ap_err = open(Path(tmp) / "ap.err", "w+")  # noqa: SIM115 - closed with the directory
        autopilot = child(__file__, "--probe", "autopilot", ap_json, "--", *ap_args, stdout=subprocess.DEVNULL,
                          stderr=ap_err)
        procs = [autopilot]
        try:
            wait_listening(autopilot, ap_err, timeout_s=120.0)
            if gcs:
                client = child(str(ROOT / "bench" / "loop.py"), "--gcs-client", str(Ports(n).gcs_remote))
                procs.append(client)
                if client.stdout.readline().strip() != "listening":
                    raise RuntimeError("the ground-station process did not start")
            sitl = child(__file__, "--probe", "sitl", sitl_json, "--", "-i", str(n), "--speed", speed,
                          "--duration", f"{duration_s:g}")
            _, err = sitl.communicate(timeout=600 + 2 * duration_s)
            summary = next((line for line in err.splitlines() if " steps " in line), err.strip()[-300:])
        finally:
            for p in reversed(procs):
                p.terminate()
                p.wait(timeout=30)
            ap_err.close()
        return json.loads(Path(ap_json).read_text()), json.loads(Path(sitl_json).read_text()), summary


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--probe"]:
        side, out_path, rest = argv[1], argv[2], argv[4:]
        return probe(side, out_path, rest)
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=30.0, help="simulated seconds (default 30)")
    p.add_argument("--speed", default="max", help="the SITL's --speed (default max)")
    p.add_argument("--gcs", action="store_true", help="links on, a pymavlink ground station attached")
    p.add_argument("--links", action="store_true", help="links on, nobody connected (as bench/realtime_cpu.py)")
    args = p.parse_args(argv)
    ap, sim, summary = run(args.duration, args.speed, args.gcs, args.links)
    attached = ", a ground station attached" if args.gcs else ", links on" if args.links else ""
    print(f"--speed {args.speed}{attached}: {summary.strip()}")
    for name, side in (("autopilot", ap), ("SITL", sim)):
        print(f"{name}, µs of thread CPU a tick ({side['ticks']} ticks counted; calls a tick):")
        for label, us, calls in side["rows"]:
            print(f"  {label:44s} {us:7.1f}   ({calls:.2f})")
    if "after_wall_median_us" in ap:
        print(f"autopilot after() {ap['after_wall_median_us']:.0f} µs of wall (median); the next tick was already "
              f"waiting when it ended at {100 * ap['next_tick_waiting']:.0f} % of ticks")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
