"""``gcs_tools pilot`` flown as a person flies it: Textual's test pilot presses the keys of the
real cockpit (its MAVLink thread and all), connected over UDP to the real stack.

One flight, the SITL paced at 4x (the sticks go out at 25 Hz of wall clock):

1. ``t``: take off (retried, as a person would, until the vehicle is ready to arm); Hold.
2. ``3``: roll/y to semi; hold the right arrow for 4 s (the key's auto-repeat, every 50 ms):
   the vehicle moves east while x, height and heading hold.
3. ``1`` ``1``: altitude to manual, 3 s at the centred throttle, ``1``: back to auto. The
   transfer is bumpless both ways: no thrust step, the height stays put.
4. A screenshot (SVG) while roll/y is semi and altitude manual; the panel's text is checked
   for the modes and the Table I phase.
5. ``q``: the cockpit releases the sticks and switches and closes; the vehicle says it holds,
   and holds.

Assertions on the flight use the two logs (one simulated clock); the screen is read from the
cockpit's own panel text and from the SVG.
"""

from __future__ import annotations

import asyncio
import html
import os
import re
import shutil
import time

import numpy as np

from gcs_tools.connect import M, Vehicle
from gcs_tools.pilot import CockpitLink, make_app, panel_text
from mav6.geo import GeoOrigin
from sitl.log import read_log
from tests.integration.harness import FlightRecord, Stack
from tests.support import ROOT

TAKEOFF_ALT_M = 6.0
KEY_REPEAT_S = 0.05  # a held key, as a terminal's auto-repeat sends it
# The stick stream counts wall-clock time: on a loaded machine (two cores shared by several flights) a
# process descheduled for over PX4's 0.5 s would read as a stick loss that is not this test's subject
PARAMS = {"MIS_TAKEOFF_ALT": TAKEOFF_ALT_M, "COM_RC_LOSS_T": 1.5}
SCREENSHOT = ROOT / "docs" / "cockpit.svg"  # the README's picture: refreshed with MAV6_UPDATE_SCREENSHOT=1


def axis_mode(snap, axis: int) -> str | None:
    return None if snap.axmode is None else ("auto", "semi", "manual", "?")[(snap.axmode >> 2 * axis) & 3]


def window(rec: FlightRecord, t0: float, t1: float) -> slice:
    return slice(int(np.searchsorted(rec.t_s, t0)), int(np.searchsorted(rec.t_s, t1)))


def svg_text(svg: str) -> str:
    """The characters of an SVG screenshot, tags dropped (Textual writes one <text> per style run)."""
    return html.unescape(re.sub(r"<[^>]+>", "", svg)).replace("\xa0", " ")


class Waits:
    """Waiting on what the cockpit shows, pressing a key meanwhile as a person holding it would."""

    def __init__(self, link: CockpitLink) -> None:
        self.link = link

    async def until(self, cond, timeout_s: float, what: str, pilot, key: str | None = None, every_s: float = 1.0):
        """Wait (wall clock) until cond(snapshot); pressing ``key`` every ``every_s`` meanwhile."""
        deadline, next_key = time.monotonic() + timeout_s, 0.0
        while True:
            s = self.link.snapshot()
            assert s.error is None, s.error
            if cond(s):
                return s
            assert time.monotonic() < deadline, f"cockpit: no {what} within {timeout_s} s; screen:\n" \
                                                f"{panel_text(s, '')}\n" + "\n".join(s.texts[-8:])
            if key is not None and time.monotonic() >= next_key:
                await pilot.press(key)
                next_key = time.monotonic() + every_s
            await pilot.pause(0.02)

    async def sim_wait(self, pilot, seconds: float, key: str | None = None) -> None:
        """``seconds`` of the vehicle's clock, pressing ``key`` every KEY_REPEAT_S (a held key)."""
        t0 = self.link.snapshot().time_s
        await self.until(lambda s: s.time_s >= t0 + seconds, 30.0 + seconds, f"{seconds} s of flight", pilot, key,
                         KEY_REPEAT_S)


async def fly_cockpit(stack: Stack, tmp_path) -> dict:
    vehicle = Vehicle(f"udpin:127.0.0.1:{stack.ports.gcs_remote}", timeout_s=60.0)
    link = CockpitLink(vehicle, "manual", 25.0)
    link.start()
    app = make_app(link, f"system 1 on {vehicle.url}: MANUAL_CONTROL at 25 Hz")
    marks: dict = {}
    w = Waits(link)
    until, sim_wait = w.until, w.sim_wait

    try:
        async with app.run_test(size=(110, 34)) as pilot:
            await until(lambda s: s.connected and s.pos_ned_m is not None, 30.0, "telemetry", pilot)
            await until(lambda s: s.armed, 90.0, "arming after take-off", pilot, key="t", every_s=2.0)
            await until(lambda s: s.mode == "LOITER" and -s.pos_ned_m[2] > TAKEOFF_ALT_M - 0.5, 60.0,
                        "Hold at the take-off altitude", pilot)
            await sim_wait(pilot, 4.0)  # settle

            await pilot.press("3")  # roll/y: semi
            await until(lambda s: axis_mode(s, 2) == "semi", 10.0, "roll/y semi", pilot)
            marks["east_start"] = link.snapshot().time_s
            # hold the right arrow: half stick, 1 m/s on a semi axis. The stick then stays out KEY_HOLD_S of
            # wall clock, which is more or less flight as the machine's load paces the SITL (at most 4x)
            await sim_wait(pilot, 4.0, key="right")
            marks["east_released"] = link.snapshot().time_s
            await sim_wait(pilot, 8.0)  # the stick springs back; the vehicle stops and holds
            marks["east_end"] = link.snapshot().time_s

            await pilot.press("1")
            await pilot.press("1")  # altitude: semi, then at once manual (within the switch debounce)
            s = await until(lambda s: axis_mode(s, 0) == "manual", 10.0, "altitude manual", pilot)
            marks["alt_manual"] = s.time_s
            await sim_wait(pilot, 3.0)
            marks["screen"] = panel_text(link.snapshot(), "")
            svg = app.export_screenshot()
            (tmp_path / "cockpit.svg").write_text(svg)
            if os.environ.get("MAV6_UPDATE_SCREENSHOT") == "1":
                SCREENSHOT.parent.mkdir(exist_ok=True)
                shutil.copyfile(tmp_path / "cockpit.svg", SCREENSHOT)
            marks["svg"] = svg
            marks["phase"] = link.snapshot().phase
            await pilot.press("1")  # altitude: auto
            s = await until(lambda s: axis_mode(s, 0) == "auto", 10.0, "altitude auto", pilot)
            marks["alt_auto"] = s.time_s
            await sim_wait(pilot, 5.0)
            marks["quit"] = link.snapshot().time_s
            await pilot.press("q")
        marks["said"] = link.close()
        marks["after_quit"] = vehicle.time_s
        # the vehicle goes on holding: watch its clock a while longer
        t_end = vehicle.time_s + 6.0
        while vehicle.time_s < t_end:
            await asyncio.sleep(0)
            vehicle.pump(0.05)
        marks["end"] = vehicle.time_s
        m = vehicle.request_message(M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, "GPS_GLOBAL_ORIGIN")
        marks["origin"] = GeoOrigin(m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)
    finally:
        link.close()
        vehicle.close()
    return marks


def test_cockpit_flies_semi_east_manual_altitude_bumpless_and_quit_holds(tmp_path):
    stack = Stack(tmp_path, duration_s=200.0, connect=False, speed="4", params=PARAMS)
    try:
        marks = asyncio.run(fly_cockpit(stack, tmp_path))
    finally:
        stack.close()
    rec = FlightRecord.load(stack.truth_log, stack.ap_log, marks["origin"])
    ap = read_log(rec.ap_log)
    pos, yaw = rec.truth_pos, np.degrees(rec.truth_euler[:, 2])

    # semi roll/y: the right arrow moved the vehicle east; x, height and heading held
    before = pos[window(rec, marks["east_start"] - 1.0, marks["east_start"])].mean(axis=0)
    seg = window(rec, marks["east_start"], marks["east_end"])
    after = pos[window(rec, marks["east_end"] - 1.0, marks["east_end"])].mean(axis=0)
    east = after[1] - before[1]
    x_dev = np.max(np.abs(pos[seg, 0] - before[0]))
    h_dev = np.max(np.abs(pos[seg, 2] - before[2]))
    yaw_dev = np.max(np.abs(yaw[seg] - yaw[seg][0]))
    print(f"\ncockpit: roll/y semi, right arrow held 4 s: {east:.2f} m east; x within {x_dev:.2f} m, "
          f"height within {h_dev:.2f} m, heading within {yaw_dev:.1f}°")
    assert east > 1.0  # 4 s at 1 m/s less the law's lag (seen 1.5-4 m: load paces the SITL against the key)
    assert x_dev < 0.5 and h_dev < 0.3 and yaw_dev < 3.0

    # altitude manual and back: bumpless (no thrust step at either switch, the height stays put)
    thrust = ap["thrust_n"]
    alt_mode = ap["axmode"].astype(int) & 3
    switches = np.flatnonzero(np.diff(alt_mode) != 0) + 1  # ticks where the altitude axis changed mode
    assert len(switches) >= 2, np.unique(alt_mode)
    hover_n = float(np.median(thrust[window(rec, marks["alt_manual"] - 3.0, marks["alt_manual"] - 1.0)]))
    steps = [abs(float(thrust[i] - thrust[i - 1])) for i in switches]
    around = window(rec, marks["alt_manual"] - 1.0, marks["alt_auto"] + 5.0)
    h = -pos[around, 2]
    print(f"cockpit: altitude manual and back: thrust steps {', '.join(f'{s:.2f}' for s in steps)} N "
          f"(hover {hover_n:.1f} N), height {h.min():.2f}..{h.max():.2f} m")
    assert max(steps) < 0.05 * hover_n
    assert np.ptp(h) < 0.6

    # the screen: modes and phase as the vehicle reports them
    screen = marks["screen"]
    assert re.search(r"^roll/y\s+semi\s+semi", screen, re.M), screen
    assert re.search(r"^alt\s+manual\s+manual", screen, re.M), screen
    assert f"Table I phase {marks['phase']}" in screen and marks["phase"] > 0, screen
    assert "LOITER" in screen and "ARMED" in screen
    text = svg_text(marks["svg"])
    for word in ("semi", "manual", "Table I phase", "LOITER", "vehicle messages"):
        assert word in text, word

    # quit: released, the vehicle says it holds, and holds
    assert any("holding" in t for t in marks["said"]), marks["said"]
    quiet = window(rec, marks["after_quit"] + 1.0, marks["end"])
    held = pos[quiet]
    assert len(held) > 250
    assert np.max(np.linalg.norm(held - held.mean(axis=0), axis=1)) < 0.5
    assert np.all(ap["axmode"][quiet] == 0)


def test_cockpit_over_rc_overrides_flies_semi_and_releases_cleanly(tmp_path):
    """``--send rc``: the same sticks and switches as RC_CHANNELS_OVERRIDE; quitting releases every
    channel (0), and the vehicle says it holds (judged on the cockpit's own telemetry)."""
    stack = Stack(tmp_path, autopilot_args=("--goto", "0,0,8"), duration_s=200.0, connect=False, speed="4",
                  params={"COM_RC_LOSS_T": 1.5})
    out: dict = {}

    async def fly():
        vehicle = Vehicle(f"udpin:127.0.0.1:{stack.ports.gcs_remote}", timeout_s=60.0)
        link = CockpitLink(vehicle, "rc", 25.0)
        link.start()
        app = make_app(link, "RC")
        w = Waits(link)
        try:
            async with app.run_test(size=(110, 34)) as pilot:
                await w.until(lambda s: s.armed and s.pos_ned_m is not None and -s.pos_ned_m[2] > 7.5, 90.0,
                              "the --goto hold", pilot)
                await w.sim_wait(pilot, 3.0)
                y0 = link.snapshot().pos_ned_m[1]
                await pilot.press("3")
                await w.until(lambda s: axis_mode(s, 2) == "semi", 10.0, "roll/y semi", pilot)
                await w.sim_wait(pilot, 4.0, key="right")
                await w.sim_wait(pilot, 6.0)
                out["east"] = link.snapshot().pos_ned_m[1] - y0
                out["rc_seen"] = vehicle.state.last["RC_CHANNELS"].chan7_raw  # the roll/y switch, as the vehicle has it
                await pilot.press("q")
            out["said"] = link.close()
        finally:
            link.close()
            vehicle.close()

    try:
        asyncio.run(fly())
    finally:
        stack.close()
    print(f"\ncockpit over RC: {out['east']:.2f} m east; on quit the vehicle said {out['said']}")
    assert out["rc_seen"] == 1500  # semi, on channel 7
    assert out["east"] > 1.5  # 4 s at 1 m/s, less the law's lag (seen: 2.5-4 m, as load paces the SITL)
    assert any(t == "RC released: holding" for t in out["said"]), out["said"]
