"""CPU the two processes use at ``--speed 1``, as a user runs the stack beside QGroundControl.

Starts the real ``python -m autopilot -i N --goto 15,20,30`` (its ground-station links on) and
``python -m sitl -i N --speed 1``, lets them fly ``--warmup`` wall seconds (start-up, kernel
loads, take-off), then reads both processes' CPU time (utime + stime, /proc/PID/stat) over a
``--window`` of wall seconds, and prints each as a percentage of one core and their sum.
With ``--gcs`` a pymavlink ground station (``bench/loop.py``'s: a HEARTBEAT a second, offboard
setpoints at 20 Hz, every stream parsed) is attached in a third process; its own CPU is
printed apart, as it is the user's, not ours.

The baseline, measured in the same run over the same window, is the floor of any 250 Hz
lockstep pair written in Python: two processes that exchange one small UDP datagram a tick,
paced by the sender's clock (a sleep to each tick's deadline), and do nothing else.

It also prints each process's context switches a tick (``/proc/PID/task/*/status``): one voluntary
switch a tick (the wait for the next datagram) is each side's floor, and an involuntary one is a
preemption; unlike CPU time on a shared VM, the counts are the same from one minute to the next.

With ``--repeats N`` the stack and the baseline run N times, interleaved, and the figures are
medians (this VM's CPU per tick moves by ±20 % from one minute to the next; each repeat is printed).

With ``--where`` (Linux ``perf``, from the Debian package linux-perf; not needed by the tests), the
first run samples both processes for one more window after its measured one and prints where their CPU
goes, by the shared object it runs in: the Python interpreter, numpy, the compiled flight kernels
(numba's JIT code), numba's call boundary, the C library, the OS kernel. It tells what a tick's CPU is
made of, which no per-stage timer in Python can: at ``--speed 1`` on 2026-12-18 (AMD EPYC) the compiled
kernels were 1-3 % of it and the interpreter 61-64 %.

Target (issue "Lockstep on any machine"): autopilot and SITL together under 10 % of one core::

    .venv/bin/python bench/realtime_cpu.py --window 20
    .venv/bin/python bench/realtime_cpu.py --window 20 --gcs
    .venv/bin/python bench/realtime_cpu.py --window 10 --repeats 3
    .venv/bin/python bench/realtime_cpu.py --window 10 --where
    .venv/bin/python bench/realtime_cpu.py --window 10 --repeats 4 --against HEAD~3

With ``--against REV`` it compares this tree with git revision REV (checked out in a temporary worktree,
its kernels compiled first): both stacks fly at the same time, on other instances, and are measured over
the same window, N times. Measured one after the other, two runs of the same tree differ by up to 20 %
on this VM. Flown together the pairs alternate which stack starts first, as the first one is favoured by
a few percent: HEAD against itself (2026-12-18, AMD EPYC, 4 pairs) gave ratios 0.93, 1.19, 1.00 and 1.06,
a median of 1.03, so a median of 4 pairs resolves about 5 %. Each stack is then cheaper than alone (the
cores are busier, and a busy core wakes faster), so the ratio is the finding, not the figures.
"""

from __future__ import annotations

import argparse
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run as a script from any directory

from procs import child, context_switches, cpu_s, free_instance  # noqa: E402 - bench/procs.py

from mav6.link.ports import Ports  # noqa: E402

TICK_S = 0.004  # the lockstep's 250 Hz


def pacer(port: int, seconds: float, speed: float) -> None:
    """Baseline, sender side: a datagram each tick at the tick's deadline (at ``speed``), its echo awaited."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(1.0)
        peer = ("127.0.0.1", port)
        t_next = time.monotonic()
        end = t_next + seconds
        while t_next < end:
            s.sendto(b"x" * 64, peer)
            s.recv(64)
            t_next += TICK_S / speed
            delay = t_next - time.monotonic()
            if delay > 0:
                time.sleep(delay)


def echo(port: int) -> None:
    """Baseline, answering side: every datagram sent back."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))
        print("listening", flush=True)
        s.settimeout(5.0)
        try:
            while True:
                data, addr = s.recvfrom(64)
                s.sendto(data, addr)
        except TimeoutError:
            pass


def measure(pids: dict[str, int], window_s: float) -> tuple[dict[str, float], dict[str, tuple[float, float]]]:
    """Each process's CPU over ``window_s`` wall seconds, in % of one core, and its (voluntary,
    involuntary) context switches per second over the same window."""
    c0 = {k: cpu_s(p) for k, p in pids.items()}
    s0 = {k: context_switches(p) for k, p in pids.items()}
    t0 = time.monotonic()
    time.sleep(window_s)  # a measuring window of wall time: what is measured is the processes' pace
    dt = time.monotonic() - t0
    s1 = {k: context_switches(p) for k, p in pids.items()}
    cpu = {k: 100.0 * (cpu_s(p) - c0[k]) / dt for k, p in pids.items()}
    return cpu, {k: ((s1[k][0] - s0[k][0]) / dt, (s1[k][1] - s0[k][1]) / dt) for k in pids}


# perf's shared objects, grouped by what they are (the first pattern a name contains wins)
WHERE = (("compiled kernels (numba JIT)", ("[JIT]",)),
         ("numba's call boundary", ("_dispatcher", "_nrt_python", "_helperlib", "libstdc++")),
         ("Python interpreter", ("libpython", "python3")),
         ("numpy", ("_multiarray", "numpy", "_umath")),
         ("C library (malloc, memcpy, math)", ("libc.so", "libm.so")),
         ("OS kernel (syscalls, scheduling)", ("[kernel", "[vdso]")))


def where(pids: dict[str, int], window_s: float) -> dict[str, dict[str, float]] | str:
    """Each process's CPU by kind of code (``WHERE``), in % of its samples, from ``perf record``
    over ``window_s``; or why it could not be had."""
    if shutil.which("perf") is None:
        return "perf is not installed (Debian: apt install linux-perf)"
    out: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        recs = {k: subprocess.Popen(["perf", "record", "-q", "-F", "999", "-p", str(pid), "-o", f"{tmp}/{k}.data",
                                     "--", "sleep", f"{window_s:g}"], stdout=subprocess.DEVNULL,
                                    stderr=subprocess.PIPE, text=True) for k, pid in pids.items()}
        for k, rec in recs.items():
            _, err = rec.communicate(timeout=window_s + 60)
            if rec.returncode != 0:
                return f"perf record failed: {err.strip().splitlines()[-1] if err.strip() else rec.returncode}"
            report = subprocess.run(["perf", "report", "-i", f"{tmp}/{k}.data", "--sort", "dso", "-g", "none",
                                     "--stdio"], capture_output=True, text=True, timeout=120).stdout
            kinds = dict.fromkeys([name for name, _ in WHERE] + ["other"], 0.0)
            for line in report.splitlines():
                parts = line.split(None, 1)
                if len(parts) != 2 or not parts[0].endswith("%"):
                    continue
                kind = next((name for name, pats in WHERE if any(p in parts[1] for p in pats)), "other")
                kinds[kind] += float(parts[0].rstrip("%"))
            out[k] = kinds
    return out


def _launch(cwd: Path, n: int, gcs: bool, speed: float, duration_s: float) -> tuple[list, dict[str, int]]:
    """The stack of the source tree ``cwd`` as instance ``n`` (and a ground station with ``gcs``): its
    processes (to stop, last first) and their pids by name."""
    autopilot = child("-m", "autopilot", "-i", str(n), "--goto", "15,20,30", cwd=cwd)
    procs = [autopilot]
    pids = {"autopilot": autopilot.pid}
    try:
        if gcs:
            client = child(str(ROOT / "bench" / "loop.py"), "--gcs-client", str(Ports(n).gcs_remote))
            procs.append(client)
            pids["gcs"] = client.pid
            if client.stdout.readline().strip() != "listening":
                raise RuntimeError("the ground-station process did not start")
        sitl = child("-m", "sitl", "-i", str(n), "--speed", f"{speed:g}", "--duration", str(duration_s * speed),
                     cwd=cwd)
        procs.append(sitl)
        pids["sitl"] = sitl.pid
    except BaseException:
        _stop(procs)
        raise
    return procs, pids


def _stop(procs: list) -> None:
    for p in reversed(procs):
        p.terminate()
        p.wait(timeout=10)


def _check_running(procs: list) -> None:
    for p in procs:
        if p.poll() is not None:
            raise RuntimeError(f"a process ended early: {p.args}\n{p.stderr.read()}")


def run_stack(warmup_s: float, window_s: float, gcs: bool, speed: float = 1.0,
              where_too: bool = False) -> tuple[dict[str, float], dict | str | None, dict]:
    procs, pids = _launch(ROOT, free_instance(320), gcs, speed, warmup_s + 2 * window_s + 30.0)
    try:
        time.sleep(warmup_s)  # start-up and take-off are not what is measured
        _check_running(procs)
        cpu, switches = measure(pids, window_s)
        kinds = where({k: v for k, v in pids.items() if k != "gcs"}, window_s) if where_too else None
        return cpu, kinds, switches
    finally:
        _stop(procs)


def against_tree(rev: str, parent: Path) -> Path:
    """A checkout of git revision ``rev`` of this repository (a detached worktree in ``parent``) with its
    kernels compiled, so that its first start loads them as this tree's does."""
    tree = parent / "against"
    add = subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "--force", str(tree), rev],
                         capture_output=True, text=True)
    if add.returncode != 0:
        raise RuntimeError(f"cannot check out {rev!r}: {add.stderr.strip()}")
    build = subprocess.run([sys.executable, "-m", "mav6.kernels"], cwd=tree, capture_output=True, text=True)
    if build.returncode != 0:
        raise RuntimeError(f"{rev}: python -m mav6.kernels failed: {build.stderr.strip()[-500:]}")
    return tree


def remove_tree(tree: Path) -> None:
    subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], capture_output=True)


def run_pair(other: Path, warmup_s: float, window_s: float, gcs: bool, speed: float,
             other_first: bool = False) -> dict[str, dict[str, float]]:
    """This tree's stack and ``other``'s flown at the same time and measured over the same window:
    {"this": cpu, "other": cpu}, each as :func:`measure`'s. Both see the same minute of the VM, whose
    pace moves by ±20 % from one minute to the next (a paired comparison of trees that differ by
    less than that needs this); each is cheaper than alone, as busier cores wake faster, so only
    the ratio of the two is a finding. Which stack starts first sets where in the other's 4 ms tick
    its ticks fall, which favours one of the two by a few percent: callers alternate ``other_first``."""
    duration_s = warmup_s + window_s + 30.0
    trees = [("other", other), ("this", ROOT)] if other_first else [("this", ROOT), ("other", other)]
    started: list[tuple[str, list, dict[str, int]]] = []
    try:
        for k, (side, tree) in enumerate(trees):
            procs, pids = _launch(tree, free_instance(320 + 300 * k), gcs, speed, duration_s)
            started.append((side, procs, pids))
        time.sleep(warmup_s)
        _check_running([p for _, procs, _ in started for p in procs])
        cpu, _ = measure({f"{side}/{k}": v for side, _, pids in started for k, v in pids.items()}, window_s)
    finally:
        for _, procs, _ in reversed(started):
            _stop(procs)
    return {side: {k.split("/")[1]: v for k, v in cpu.items() if k.startswith(side + "/")}
            for side in ("this", "other")}


def compare(rev: str, args) -> int:
    """``--against REV``: paired runs of this tree and REV (see run_pair), their figures and ratio."""
    with tempfile.TemporaryDirectory(prefix="mav6-against-") as tmp:
        other = against_tree(rev, Path(tmp))
        try:
            pairs = []
            for k in range(max(args.repeats, 1)):
                pair = run_pair(other, args.warmup, args.window, args.gcs, args.speed, other_first=k % 2 == 1)
                pairs.append(pair)
                this, then = (pair[s]["autopilot"] + pair[s]["sitl"] for s in ("this", "other"))
                print(f"  pair {k + 1}: this tree {this:.1f} % (autopilot {pair['this']['autopilot']:.1f}), {rev} "
                      f"{then:.1f} % (autopilot {pair['other']['autopilot']:.1f}): ratio {this / then:.2f}", flush=True)
        finally:
            remove_tree(other)
    print(f"--speed {args.speed:g}, {args.window:g} s window, this tree and {rev} flown at the same time, "
          f"medians of {len(pairs)} pairs (each stack cheaper than alone: the ratios are the finding):")
    for name in ("autopilot", "sitl"):
        a = statistics.median(p["this"][name] for p in pairs)
        b = statistics.median(p["other"][name] for p in pairs)
        r = statistics.median(p["this"][name] / p["other"][name] for p in pairs)
        print(f"  {name:9} {a:5.1f} % against {b:5.1f} %: ratio {r:.2f}")
    both = statistics.median((p["this"]["autopilot"] + p["this"]["sitl"]) / (p["other"]["autopilot"]
                                                                                + p["other"]["sitl"]) for p in pairs)
    print(f"  together ratio {both:.2f}")
    return 0


def run_baseline(window_s: float, speed: float) -> dict[str, float]:
    with socket.socket() as s:  # a free UDP port number (TCP's free set is a good guess on loopback)
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    answer = child(__file__, "--echo", str(port))
    if answer.stdout.readline().strip() != "listening":
        raise RuntimeError("the baseline's echo did not start")
    send = child(__file__, "--pacer", str(port), "--window", str(window_s + 2.0), "--speed", f"{speed:g}")
    try:
        time.sleep(1.0)
        return measure({"sender": send.pid, "echo": answer.pid}, window_s)[0]
    finally:
        send.wait(timeout=window_s + 30)
        answer.terminate()
        answer.wait(timeout=10)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--warmup", type=float, default=8.0, help="wall seconds flown before measuring (default 8)")
    p.add_argument("--window", type=float, default=20.0, help="wall seconds measured (default 20)")
    p.add_argument("--gcs", action="store_true", help="a pymavlink ground station in a third process")
    p.add_argument("--speed", type=float, default=1.0, help="the SITL's pace (default 1: real time)")
    p.add_argument("--repeats", type=int, default=1, help="stack and baseline runs, interleaved; medians (default 1)")
    p.add_argument("--where", action="store_true",
                   help="also sample the first run with Linux perf and print where its CPU goes (see above)")
    p.add_argument("--against", metavar="REV", default=None,
                   help="paired runs: this tree and git revision REV flown at the same time (see above)")
    p.add_argument("--echo", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--pacer", type=int, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.echo is not None:
        echo(args.echo)
        return 0
    if args.pacer is not None:
        pacer(args.pacer, args.window, args.speed)
        return 0
    if args.against is not None:
        return compare(args.against, args)
    runs = []
    kinds = None
    switch_runs = []
    for k in range(max(args.repeats, 1)):
        stack, found, switches = run_stack(args.warmup, args.window, args.gcs, args.speed,
                                           where_too=args.where and k == 0)
        switch_runs.append(switches)
        kinds = found if k == 0 else kinds
        base = run_baseline(args.window, args.speed)
        runs.append((stack, base))
        if args.repeats > 1:
            print(f"  repeat {k + 1}: autopilot {stack['autopilot']:.1f} % + sitl {stack['sitl']:.1f} % = "
                  f"{stack['autopilot'] + stack['sitl']:.1f} %; baseline {base['sender'] + base['echo']:.1f} %",
                  flush=True)
    stack = {key: statistics.median(r[0][key] for r in runs) for key in runs[0][0]}
    ours = statistics.median(r[0]["autopilot"] + r[0]["sitl"] for r in runs)
    floor = statistics.median(r[1]["sender"] + r[1]["echo"] for r in runs)
    per_tick = 1e6 / (250.0 * args.speed) / 100.0  # µs of CPU a tick per % of a core
    medians = f", medians of {len(runs)}" if len(runs) > 1 else ""
    print(f"--speed {args.speed:g}, {args.window:g} s window{' with a pymavlink ground station' if args.gcs else ''}"
          f"{medians}:")
    print(f"  autopilot {stack['autopilot']:5.1f} % of a core ({stack['autopilot'] * per_tick:.0f} µs a tick)")
    print(f"  sitl      {stack['sitl']:5.1f} %            ({stack['sitl'] * per_tick:.0f} µs a tick)")
    print(f"  together  {ours:5.1f} %   (target at --speed 1: < 10 %)")
    if "gcs" in stack:
        print(f"  the ground station itself {stack['gcs']:.1f} %")
    # Context switches a tick: 1 voluntary (the wait for the next datagram) is the floor of each side; an
    # involuntary one is a preemption (before the sixth session of 2026-12-18 the SITL woken by the
    # answer preempted the autopilot at every tick). Counts, unlike CPU time, do not move with the VM.
    ticks_per_s = 250.0 * args.speed
    for name in switch_runs[0]:
        vol = statistics.median(r[name][0] for r in switch_runs) / ticks_per_s
        invol = statistics.median(r[name][1] for r in switch_runs) / ticks_per_s
        print(f"  context switches a tick, {name}: {vol:.2f} voluntary, {invol:.2f} involuntary")
    print(f"  baseline, a bare {250 * args.speed:g} Hz UDP exchange between two Python processes: {floor:.1f} % "
          f"(ours / baseline = {ours / floor:.1f})")
    if isinstance(kinds, str):
        print(f"  where the CPU goes: not measured: {kinds}")
    elif kinds is not None:
        print(f"  where the CPU goes (perf, {args.window:g} s after the first run's window; % of each process's "
              "samples):")
        print(f"    {'':34}{'autopilot':>10}{'sitl':>8}")
        for name in kinds["autopilot"]:
            print(f"    {name:34}{kinds['autopilot'][name]:9.1f}%{kinds['sitl'][name]:7.1f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
