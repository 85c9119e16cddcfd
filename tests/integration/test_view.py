"""``gcs_tools view`` in a real browser during a real lockstep flight.

Debian's Chromium (installed by ``.ci/run``), driven by Playwright, opens the
page while the reference flight (``python -m autopilot --goto 15,20,30``
against ``python -m sitl --speed max``) runs with the viewer and the SITL's
truth side stream attached. The page is read through its status block's
``data-*`` attributes; a MutationObserver installed before the page loads
records every state the page showed, so a short phase cannot slip between
two polls. The page is closed mid-flight, and the flight's two logs are then
compared byte for byte with the same flight flown without any viewer.
"""

from __future__ import annotations

import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from sitl.log import read_log
from tests.support import ROOT, free_instance, start, stop

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
DURATION_S = "34"  # phase 4 begins at ~24 s; the page closes then, and the flight goes on 10 s
# The watched flight runs paced at 4x real time, as a person would watch it; the unwatched one flat out.
# Lockstep makes the two bit-identical whatever the pacing, so the comparison covers both. Flat out (~15x)
# a headless software-rendered page takes its updates in batches a second or more apart and shows only the
# latest (viser drops superseded updates for a page that is behind): a short phase can be skipped.
WATCHED_SPEED = "4"  # the reference flight reaches phase 4 at ~25 s and arrives at ~38 s
FRAMES = "new Promise(r => { let n = 0; const f = () => ++n >= 10 ? r() : requestAnimationFrame(f); " \
         "requestAnimationFrame(f); })"
RECORDER = """
window.__shown = [];
window.__logged = [];  // the page's phase-change log entries, in the order they appeared
new MutationObserver(() => {
  const e = document.getElementById('mav6-status');
  if (!e || !e.dataset.t) return;
  const last = window.__shown[window.__shown.length - 1];
  const s = {t: +e.dataset.t, pos_t: +e.dataset.posT, phase: +e.dataset.phase, begun: e.dataset.begun,
             x: +e.dataset.x, y: +e.dataset.y,
             h: +e.dataset.h, truth: +e.dataset.truth};
  if (!last || last.t !== s.t || last.phase !== s.phase || last.begun !== s.begun) window.__shown.push(s);
  for (const c of document.querySelectorAll('.mav6-phase-change')) {
    const key = c.dataset.t + ':' + c.dataset.phase;
    if (!window.__logged.includes(key)) window.__logged.push(key);
  }
}).observe(document, {subtree: true, childList: true, attributes: true, characterData: true});
"""


def free_tcp_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def fly(tmp: Path, name: str, with_view: bool) -> dict:
    """One reference flight; with_view: viewer + browser page, closed after phase 4 is shown."""
    n = free_instance()
    ap_log, truth_log = tmp / f"{name}_ap.csv", tmp / f"{name}_truth.csv"
    autopilot = start("autopilot", "-i", str(n), "--goto", "15,20,30", "--log", str(ap_log))
    out: dict = {"ap_log": ap_log, "truth_log": truth_log}
    viewer = sitl = None
    try:
        if not with_view:
            sitl = start("sitl", "-i", str(n), "--speed", "max", "--duration", DURATION_S, "--log", str(truth_log))
            sitl.wait(timeout=120)
            return out
        from playwright.sync_api import sync_playwright

        port = free_tcp_port()
        viewer = start("gcs_tools", "view", "-i", str(n), "--port", str(port), "--timeout", "60")
        url = viewer.stdout.readline()  # "view: http://127.0.0.1:PORT (waiting ...)": the page is being served
        assert f"http://127.0.0.1:{port}" in url, url + viewer.stderr.read()
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.add_init_script(RECORDER)
            page.goto(f"http://127.0.0.1:{port}/")
            # the page is up and drawing the vehicle (the autopilot sends heartbeats before the SITL starts)
            page.wait_for_selector("#mav6-status[data-t]", timeout=60_000)
            page.evaluate(FRAMES)  # and has rendered the scene (software WebGL compiles its shaders first)
            sitl = start("sitl", "-i", str(n), "--speed", WATCHED_SPEED, "--duration", DURATION_S,
                         "--log", str(truth_log))
            page.wait_for_function("window.__shown.some(s => s.phase === 4 && s.truth === 1)", timeout=120_000)
            out["shown"] = page.evaluate("window.__shown")
            out["logged"] = page.evaluate("window.__logged")
            page.screenshot(path=str(tmp / "phase4.png"))
            page.close()  # mid-flight: the flight goes on to DURATION_S with the viewer alone
            browser.close()
        out["closed_at_s"] = out["shown"][-1]["t"]
        sitl.wait(timeout=120)
        assert viewer.poll() is None, "the viewer outlives a closed page"
        return out
    finally:
        for proc in (sitl, autopilot, viewer):
            if proc is not None:
                stop(proc)


def test_view_during_the_reference_flight(tmp_path):
    """One test, so that -n 2 never flies this pair twice (xdist may split a module's tests between
    workers, and a module fixture then runs on each): the checks below run in order on one pair."""
    wall0 = time.monotonic()
    with ThreadPoolExecutor(max_workers=1) as pool:  # the unwatched flight flat out while the watched one is paced
        plain_job = pool.submit(fly, tmp_path, "plain", False)
        viewed = fly(tmp_path, "viewed", with_view=True)
        plain = plain_job.result()
    print(f"\ntwo reference flights, one watched: {time.monotonic() - wall0:.1f} s wall")
    flights = (viewed, plain)
    check_page_shows_the_phases_in_table_one_order(flights)
    check_vehicle_moves_on_the_page_where_the_truth_does(flights)
    check_closing_the_page_mid_flight_leaves_the_flight_bit_identical(flights)
    check_replay_of_the_flight_log_follows_the_time_slider(flights)


def _changes(t, phase):
    idx = np.flatnonzero(np.diff(phase)) + 1
    return [(float(t[i]), int(phase[i])) for i in idx]


def check_page_shows_the_phases_in_table_one_order(flights):
    viewed, _ = flights
    ap = read_log(viewed["ap_log"])
    # what the vehicle announces (autopilot/commander.py): every phase that begins, in order, also one that
    # begins and ends in the tick the next begins (phase 2 here: the yaw error is settled from the start)
    logged = []
    last = 0
    for t, p in _changes(ap["time_s"], ap["phase"].astype(int)):
        logged += [(t, k) for k in range(last + 1, p + 1)] if p > last else [(t, p)]
        last = p
    # the page's phase log: every change the vehicle reported, in order, at the time it happened
    page_log = [(float(k.split(":")[0]), int(k.split(":")[1])) for k in viewed["logged"]]
    assert [p for _, p in page_log] == [p for _, p in logged] == [1, 2, 3, 4], (page_log, logged)
    assert all(abs(a - b) < 0.05 for (a, _), (b, _) in zip(page_log, logged, strict=True)), (page_log, logged)
    # the live status: the phase it showed never went back and ended at 4; the phases it listed as begun
    # grew 1, then 2, 3, 4. A page that falls behind may skip a status update (2 lasts no time here),
    # never a phase-log entry.
    shown = [s for s in viewed["shown"] if s["phase"] > 0]
    phases = [s["phase"] for s in shown]
    assert phases == sorted(phases) and phases[-1] == 4 and set(phases) <= {1, 2, 3, 4}, phases
    begun = [s["begun"] for s in shown]
    steps = [b for k, b in enumerate(begun) if k == 0 or b != begun[k - 1]]
    assert steps[-1] == "1,2,3,4" and all(b in ("1", "1,2", "1,2,3", "1,2,3,4") for b in steps), steps
    assert steps == sorted(steps, key=len)
    print(f"\npage showed phases {[p for k, p in enumerate(phases) if k == 0 or p != phases[k - 1]]}, "
          f"logged {page_log}")


def check_vehicle_moves_on_the_page_where_the_truth_does(flights):
    viewed, _ = flights
    shown = [s for s in viewed["shown"] if s["pos_t"] > 0]
    pos = np.array([[s["x"], s["y"], s["h"]] for s in shown])
    assert np.ptp(pos[:, 1]) > 10.0 and np.ptp(pos[:, 2]) > 10.0, pos  # it climbed and flew east on the page
    tr = read_log(viewed["truth_log"])
    for s in shown:  # each position the page showed is where the vehicle was at that position's time
        i = int(np.searchsorted(tr["time_s"], s["pos_t"] - 1e-6))
        true = np.array([tr["x_m"][i], tr["y_m"][i], -tr["z_m"][i]])
        # within 1.5 m: the page shows the estimate, whose origin (the mean of the first GPS fixes) may
        # sit up to about a metre from the SITL's home before the fixes have averaged out
        assert np.linalg.norm(true - [s["x"], s["y"], s["h"]]) < 1.5, (s, true)


def check_closing_the_page_mid_flight_leaves_the_flight_bit_identical(flights):
    viewed, plain = flights
    assert viewed["closed_at_s"] < float(DURATION_S) - 5.0, "closed well before the flight's end"
    for key in ("ap_log", "truth_log"):
        a, b = viewed[key].read_bytes(), plain[key].read_bytes()
        assert len(a) > 1000 and a == b, f"{key} differs with a viewer attached"


def test_view_without_a_stack_says_so_in_one_line():
    n = free_instance()
    r = subprocess.run([sys.executable, "-m", "gcs_tools", "view", "-i", str(n), "--port", str(free_tcp_port()),
                        "--timeout", "1"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "no heartbeat" in lines[0] and "is the stack running" in lines[0], r.stderr


def test_view_with_its_port_in_use_says_so_in_one_line():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "gcs_tools", "view", "-i", str(free_instance()), "--port",
                            str(port), "--timeout", "1"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and f"port {port}" in lines[0] and "in use" in lines[0], r.stderr


def check_replay_of_the_flight_log_follows_the_time_slider(flights):
    """The watched flight's autopilot CSV log, replayed: the slider's end shows the end of the flight
    (phase 4, at 30 m), its start the vehicle on the ground before take-off."""
    from playwright.sync_api import sync_playwright

    viewed, _ = flights
    port = free_tcp_port()
    viewer = start("gcs_tools", "view", str(viewed["ap_log"]), "--port", str(port))
    try:
        first = viewer.stdout.readline()
        assert "playing" in first and f"to {float(DURATION_S) - 0.04:.1f} s" in first, first
        assert f"http://127.0.0.1:{port}" in viewer.stdout.readline()
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(f"http://127.0.0.1:{port}/")
            page.wait_for_selector("#mav6-status[data-t]", timeout=60_000)
            state = "document.getElementById('mav6-status').dataset"
            assert page.evaluate(f"{state}.phase") == "0"
            slider = page.get_by_role("slider").first
            slider.press("End", timeout=90_000)  # (a loaded machine: the page may still be busy drawing)
            page.wait_for_function(f"{state}.phase === '4' && +{state}.t > {float(DURATION_S) - 1}", timeout=30_000)
            assert abs(float(page.evaluate(f"{state}.h")) - 30.0) < 1.0
            slider.press("Home", timeout=90_000)
            page.wait_for_function(f"{state}.phase === '0' && +{state}.h < 0.5", timeout=30_000)
            browser.close()
    finally:
        stop(viewer)
