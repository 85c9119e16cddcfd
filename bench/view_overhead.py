"""Lockstep rate with ``gcs_tools view`` attached against none, in one run.

Each repeat flies the reference flight twice, in alternating order so both
share the machine's noise: the real ``python -m autopilot -i N --goto
15,20,30`` and ``python -m sitl -i N --speed max --duration D``, once alone
and once with ``gcs_tools view -i N`` listening on the ground-station port
and holding the SITL's truth side stream (``sitl/truth_stream.py``), and with
``--browser`` also a headless Chromium page open on it for the whole flight.
The figure is the SITL's own "ran K steps ... in W s wall" line (its clock
starts at the first tick, so process start-up is not counted). Prints the
medians, the ratio (viewer ÷ none; the issue asks ≥ 0.95) and each repeat.

A third flight per repeat has only a bare UDP reader on the ground-station
port (``sink``): with nothing there, every telemetry datagram the autopilot
sends comes back as an ICMP "port unreachable", which the flight pays for;
viewer ÷ sink is the viewer's own cost with that difference taken out.
"""

from __future__ import annotations

import argparse
import re
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run as a script from any directory

from procs import cpu_s, free_instance  # noqa: E402 - bench/procs.py

from mav6.link.ports import Ports  # noqa: E402

SITL_SUMMARY = re.compile(r"ran (\d+) steps .* in ([\d.]+) s wall")
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _start(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _stop(p: subprocess.Popen) -> str:
    if p.poll() is None:
        p.send_signal(2)
    try:
        return p.communicate(timeout=10)[1]
    except subprocess.TimeoutExpired:
        p.kill()
        return p.communicate()[1]


VIEWER_CPU: list[float] = []
PAIR_CPU_US: dict[str, list[float]] = {"none": [], "sink": [], "view": []}  # SITL + autopilot CPU per step


def _sink(port: int):
    """A socket on the GCS port that reads and drops everything (a ground station that only listens)."""
    import socket
    import threading

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("0.0.0.0", port))
    s.settimeout(0.5)

    def drain() -> None:
        while True:
            try:
                s.recv(65535)
            except TimeoutError:
                continue
            except OSError:
                return

    threading.Thread(target=drain, daemon=True).start()
    return s


def flight(duration_s: float, mode: str, browser_pw=None) -> float:
    """Steps per wall-clock second of one flight; mode none, sink or view."""
    import resource

    view = mode == "view"
    n = free_instance(400)
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    ap = _start("autopilot", "-i", str(n), "--goto", "15,20,30")
    viewer = page = browser = sink = None
    try:
        if mode == "sink":
            sink = _sink(Ports(n).gcs_remote)
        if view:
            port = 8400 + n
            viewer = _start("gcs_tools", "view", "-i", str(n), "--port", str(port), "--timeout", "60")
            line = viewer.stdout.readline()  # the page is served
            if "http://" not in line:
                raise SystemExit(f"the viewer did not start: {line}{_stop(viewer)}")
            if browser_pw is not None:
                browser = browser_pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
                page = browser.new_page(viewport={"width": 1400, "height": 900})
                page.goto(f"http://127.0.0.1:{port}/")
                page.wait_for_selector("#mav6-status", timeout=60_000)
        sitl = _start("sitl", "-i", str(n), "--speed", "max", "--duration", f"{duration_s:g}")
        if browser_pw is not None:
            while sitl.poll() is None:  # keep Playwright's event loop turning while the page is open
                page.wait_for_timeout(200)
        cpu0 = cpu_s(viewer.pid) if viewer is not None else 0.0
        sitl.wait()
        err = _stop(sitl)
        _stop(ap)  # both reaped: their CPU is in RUSAGE_CHILDREN (the viewer is still running)
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        if viewer is not None:
            VIEWER_CPU.append(cpu_s(viewer.pid) - cpu0)
    finally:
        if sink is not None:
            sink.close()
        if browser is not None:
            browser.close()
        for p in (viewer, ap):
            if p is not None:
                _stop(p)
    m = SITL_SUMMARY.search(err)
    if m is None:
        raise SystemExit(f"no SITL summary in: {err}")
    steps = int(m.group(1))
    cpu = (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)  # includes both start-ups
    PAIR_CPU_US[mode].append(cpu / steps * 1e6)
    return steps / float(m.group(2))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=40.0, help="simulated seconds per flight (default 40)")
    ap.add_argument("--repeats", type=int, default=5, help="pairs of flights (default 5)")
    ap.add_argument("--browser", action="store_true", help="also keep a headless Chromium page open")
    args = ap.parse_args()
    pw_ctx = browser_pw = None
    if args.browser:
        from playwright.sync_api import sync_playwright

        pw_ctx = sync_playwright()
        browser_pw = pw_ctx.start()
    rates: dict[str, list[float]] = {"none": [], "sink": [], "view": []}
    try:
        for r in range(args.repeats):
            order = ("none", "sink", "view") if r % 2 == 0 else ("view", "sink", "none")
            for mode in order:
                rates[mode].append(flight(args.duration, mode, browser_pw if mode == "view" else None))
            none, sink, viewed = rates["none"], rates["sink"], rates["view"]
            print(f"repeat {r + 1}: none {none[-1]:.0f}, sink {sink[-1]:.0f}, viewer {viewed[-1]:.0f} steps/s; "
                  f"viewer/none {viewed[-1] / none[-1]:.3f}, viewer/sink {viewed[-1] / sink[-1]:.3f}", flush=True)
    finally:
        if browser_pw is not None:
            browser_pw.stop()  # the Playwright object stops its driver; its context manager has no stop()
    a, b = statistics.median(rates["none"]), statistics.median(rates["view"])
    c = statistics.median(rates["sink"])
    what = "viewer + headless Chromium page" if args.browser else "viewer (no page open)"
    print(f"lockstep, no viewer: {a:.0f} steps/s ({a / 250:.1f}x real time)")
    print(f"lockstep, {what}: {b:.0f} steps/s ({b / 250:.1f}x real time)")
    print(f"lockstep, a bare UDP reader on the GCS port: {c:.0f} steps/s ({c / 250:.1f}x real time)")
    print(f"ratio viewer/none {b / a:.3f}, viewer/sink {b / c:.3f} (medians of {args.repeats}; target >= 0.95)")
    print("SITL + autopilot CPU per step (start-up included), medians: " + ", ".join(
        f"{k} {statistics.median(v):.0f} µs" for k, v in PAIR_CPU_US.items()))
    print(f"the viewer's CPU during a flight: median {statistics.median(VIEWER_CPU):.2f} s "
          f"(the flight: {args.duration / (b / 250):.1f} s wall)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
