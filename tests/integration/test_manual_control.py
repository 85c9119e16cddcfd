"""MANUAL_CONTROL with the aux axis switches, from pymavlink, against the real stack.

One flight, the SITL paced at 4x (the sticks go out at a wall-clock rate, 25 Hz): take off
with ``--goto`` to a hold 10 m up, then, on the vehicle's clock (time_boot_ms):

1. aux1..aux4 = altitude auto, yaw manual, roll/y semi, pitch/x auto (AXMODE 0b00_01_10_00);
2. roll stick full right for 2 s (semi: the y setpoint moves east at MAN_SEMI_VXY), then
   yaw stick right for 2 s (manual: a yaw rate), then centred;
3. bad input beside the good stream: values out of range, and a full-deflection stream
   for system 7 on the ground-station link; a flood of thousands of MANUAL_CONTROL a
   second from a second client on the API link; and, not bad but second, full-deflection
   RC_CHANNELS_OVERRIDE (the first source keeps control: COM_RC_IN_MODE 3, PX4's default);
4. the stream stops: MANUAL_CONTROL loss, every axis back to auto, holding.

Every assertion about the flight is made on the two logs, which share the simulated clock.
"""

from __future__ import annotations

import time

import numpy as np
from pymavlink import mavutil

from sitl.log import read_log
from tests.integration.harness import FlightRecord, Stack

M = mavutil.mavlink
HOLD = np.array([0.0, 0.0, -10.0])
AUX_SWITCHES = 0b0011_1100  # enabled_extensions: aux1..aux4 carry the axis switches
AUTO, SEMI, MANUAL = -1000, 0, 1000
SWITCHES = (AUTO, MANUAL, SEMI, AUTO)  # altitude, yaw, roll/y, pitch/x
AXMODE_WANTED = 0 | 2 << 2 | 1 << 4 | 0 << 6
RATE_HZ = 25.0
SETTLE_S = 14.0
# (name, simulated seconds, sticks (x, y, z, r) or None = stop sending)
SCRIPT = (
    ("switches", 1.5, (0, 0, 500, 0)),
    ("roll right", 2.0, (0, 1000, 500, 0)),
    ("centred", 1.0, (0, 0, 500, 0)),
    ("yaw right", 2.0, (0, 0, 500, 300)),
    ("hold", 4.0, (0, 0, 500, 0)),
    ("bad input", 3.0, (0, 0, 500, 0)),
    ("stopped", 6.0, None),
)


def starts() -> dict[str, float]:
    t, out = SETTLE_S, {}
    for name, dur, _ in SCRIPT:
        out[name] = t
        t += dur
    out["end"] = t
    return out


def send_manual(conn, target: int, x: int, y: int, z: int, r: int, aux=SWITCHES, ext=AUX_SWITCHES) -> None:
    conn.mav.manual_control_send(target, x, y, z, r, 0, 0, ext, 0, 0, *aux, 0, 0)


def window(rec: FlightRecord, t0: float, t1: float) -> slice:
    return slice(int(np.searchsorted(rec.t_s, t0)), int(np.searchsorted(rec.t_s, t1)))


def fly(tmp_path):
    t = starts()
    stack = Stack(tmp_path, autopilot_args=("--goto", f"{HOLD[0]},{HOLD[1]},{-HOLD[2]}"),
                  duration_s=t["end"] + 1.0, speed="4")
    api = mavutil.mavlink_connection(f"udpin:127.0.0.1:{stack.ports.api_remote}", source_system=254,
                                     source_component=191)
    texts: list[tuple[float, str]] = []
    api_texts: list[str] = []
    axmodes: list[tuple[float, int]] = []
    flood_sent = 0
    t_sim, next_send, origin = 0.0, 0.0, None
    try:
        stack.wait("HEARTBEAT", timeout_s=60)
        api.wait_heartbeat(timeout=30)
        while stack.sitl.poll() is None:
            a = api.recv_match(type="STATUSTEXT", blocking=False)
            if a is not None:
                api_texts.append(a.text)
            # every datagram waiting, not one: the vehicle's clock as of now, not of a backlog (the SITL
            # paces on the wall clock whether this loop keeps up or not; one message a turn fell a whole
            # simulated second behind on a loaded machine, and the switches went out that late)
            m = stack.pump(0.005)
            while m is not None:
                if hasattr(m, "time_boot_ms"):
                    t_sim = max(t_sim, m.time_boot_ms * 1e-3)
                if m.get_type() == "STATUSTEXT":
                    texts.append((t_sim, m.text))
                elif m.get_type() == "NAMED_VALUE_INT" and m.name == "AXMODE":
                    axmodes.append((t_sim, m.value))
                m = stack.pump(0.0)
            if origin is None and t_sim > SETTLE_S - 4.0:  # the estimator has its origin by then (armed)
                origin = stack.origin()
            step = next((s for s in reversed(SCRIPT) if t_sim >= t[s[0]]), None)
            if step is None or step[2] is None:
                continue
            now = time.monotonic()
            if now < next_send:
                continue
            next_send = now + 1.0 / RATE_HZ
            send_manual(stack.master, 1, *step[2])
            if step[0] == "bad input":
                send_manual(stack.master, 1, 3000, 0, 500, 0)  # x out of range
                send_manual(stack.master, 1, 0, 0, 500, 0, aux=(AUTO, MANUAL, 5000, AUTO))  # an aux out of range
                send_manual(stack.master, 7, 0, 1000, 0, 1000, aux=(MANUAL,) * 4)  # for system 7: everything hard
                # RC overrides, hard too: MANUAL_CONTROL came first and keeps control (COM_RC_IN_MODE 3)
                stack.master.mav.rc_channels_override_send(1, 1, 2000, 2000, 1000, 2000, 2000, 2000, 2000, 2000,
                                                           *([65535] * 10))
                if flood_sent < 3000:  # a flood from another client, on the API link
                    for _ in range(500):
                        send_manual(api, 1, 0, -1000, 0, -1000, aux=(MANUAL,) * 4)
                    flood_sent += 500
        # the summaries of ignored input come once a burst is over (one second after it began)
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and not (sum("MANUAL_CONTROL ignored" in s for _, s in texts) >= 2
                                                   and any("MANUAL_CONTROL ignored" in s for s in api_texts)):
            m = stack.master.recv_match(type="STATUSTEXT", blocking=True, timeout=0.1)
            if m is not None:
                texts.append((t_sim, m.text))
            a = api.recv_match(type="STATUSTEXT", blocking=False)
            if a is not None:
                api_texts.append(a.text)
    finally:
        sitl_err, _ = stack.close()
        api.close()
    assert stack.sitl.returncode == 0, sitl_err
    return FlightRecord.load(stack.truth_log, stack.ap_log, origin), texts, api_texts, axmodes


def test_manual_control_aux_switches_fly_one_axis_manual_one_semi_two_auto_and_loss_holds(tmp_path):
    rec, texts, api_texts, axmodes = fly(tmp_path)
    t = starts()
    ap = read_log(rec.ap_log)
    ax = ap["axmode"].astype(int)
    pos, yaw = rec.truth_pos, np.degrees(rec.truth_euler[:, 2])

    # AXMODE: the four switches as set, reported on the wire and in the log
    piloted = window(rec, t["roll right"], t["bad input"] + 3.0)
    assert np.all(ax[piloted] == AXMODE_WANTED), np.unique(ax[piloted])
    assert any(v == AXMODE_WANTED for _, v in axmodes), axmodes
    # (over 50 bytes, so in two STATUSTEXT chunks; pymavlink shows them apart)
    assert any(s.startswith("Axes alt auto, yaw manual, roll/y semi, pitch/x") for _, s in texts), texts

    # semi roll/y: 2 s of full right stick moved the vehicle east by ~MAN_SEMI_VXY x 2 s, then it holds
    y0 = pos[window(rec, t["switches"], t["roll right"]), 1].mean()
    y_hold = pos[window(rec, t["hold"] + 2.0, t["hold"] + 3.0), 1]
    moved_east = float(y_hold.mean() - y0)
    # manual yaw: the stick's rate turned the vehicle right; centred, the turn stops
    turned = float(yaw[window(rec, t["hold"] - 0.2, t["hold"])].mean()
                   - yaw[window(rec, t["yaw right"] - 0.2, t["yaw right"])].mean())
    # auto altitude and pitch/x: hold where they were, whatever the other sticks did
    during = window(rec, t["switches"], t["stopped"])
    x_dev = float(np.max(np.abs(pos[during, 0] - HOLD[0])))
    h_dev = float(np.max(np.abs(-pos[during, 2] + HOLD[2])))
    print(f"\nMANUAL_CONTROL aux: semi roll/y moved {moved_east:.2f} m east, manual yaw turned {turned:.1f}°, "
          f"auto x within {x_dev:.2f} m, auto h within {h_dev:.2f} m")
    assert 3.0 < moved_east < 5.0
    assert np.ptp(y_hold) < 0.3
    assert turned > 10.0  # 0.3 of MAN_YAW_RATE (45°/s) for 2 s is 27°, less the law's lag (seen: 18-26°)
    assert x_dev < 0.5 and h_dev < 0.3

    # bad input: ignored, counted, and nothing jumped (system 7 and the RC override asked for zero thrust
    # and full tilt)
    bad = window(rec, t["bad input"], t["bad input"] + 3.0)
    tilt = np.degrees(np.max(np.abs(rec.truth_euler[bad, :2])))
    assert tilt < 3.0 and np.max(np.abs(-pos[bad, 2] + HOLD[2])) < 0.3
    # (judged on speed, not position: the roll/y hold may still be settling from the semi move)
    step = 25  # 0.1 s of ticks
    speed = np.linalg.norm(pos[bad][step:] - pos[bad][:-step], axis=1) / (rec.t_s[bad][step:] - rec.t_s[bad][:-step])
    assert speed.max() < 0.5, speed.max()
    gcs_summary = [s for _, s in texts if s.startswith("MANUAL_CONTROL ignored")]
    api_summary = [s for s in api_texts if s.startswith("MANUAL_CONTROL ignored")]
    assert any(s.endswith(" out of range") for s in gcs_summary), texts
    assert any(s.endswith(" for another system") for s in gcs_summary), texts
    assert any(s.endswith(" too fast") for s in api_summary), api_texts
    assert any(s.startswith("RC unused: Manual control (GCS link) fl") for _, s in texts), texts  # and says so
    print(f"ground-station link: {gcs_summary}; API link: {api_summary}")

    # loss: the stream stops, COM_RC_LOSS_T later every axis is auto again and the vehicle holds
    lost = [ts for ts, s in texts if s.startswith("Manual control lost: every axis auto, holding")]
    assert lost and lost[0] > t["stopped"], texts
    after = window(rec, lost[0] + 0.5, t["end"])
    assert np.all(ax[after] == 0)
    held = pos[window(rec, lost[0] + 2.0, t["end"])]
    assert np.max(np.linalg.norm(held - held.mean(axis=0), axis=1)) < 0.5
