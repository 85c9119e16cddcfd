"""Failsafes end to end (autopilot.failsafe): the trigger, the STATUSTEXT, the action,
and the vehicle down and disarmed where the action is land.

Flights take off with ``--goto`` to a hold point at 10 m; the trigger comes
after simulated second 14, when the vehicle holds there.
"""

from __future__ import annotations

import numpy as np

from sitl.log import read_log
from tests.integration.harness import PX4_MAIN_OFFBOARD, M, Stack
from tests.support import ROOT

HOLD = "--goto", "0,0,10"
# Link-loss timeouts count wall-clock time (as PX4's do against a real link), so the simulated
# time a loss takes to be declared grows with the speed: paced at 4x, COM_DL_LOSS_T = 5 s is 20 s
# of flight and the landing still fits in the run; flat out (~16x) it would be 80 s.
LINK_LOSS_SPEED = "4"


def landed_and_disarmed(stack: Stack) -> None:
    truth = read_log(stack.truth_log)
    ap = read_log(stack.ap_log)
    assert ap["armed"][-1] == 0.0, "still armed at the end"
    assert truth["on_ground"][-1] == 1.0 and truth["z_m"][-1] == 0.0, "not on the ground"
    assert np.degrees(np.max(np.abs([truth["roll_rad"][-1], truth["pitch_rad"][-1]]))) < 1.0


def after(texts, needle):
    return [t for t, s in texts if needle in s]


def test_ground_station_link_loss_lands(tmp_path):
    stack = Stack(tmp_path, autopilot_args=HOLD, params={"NAV_DLL_ACT": 3, "COM_DL_LOSS_T": 5}, duration_s=60,
                  speed=LINK_LOSS_SPEED)
    try:
        texts = stack.drive(heartbeat_until_s=14.0)
    finally:
        stack.close()
    t_fs = after(texts, "ground station link lost")
    assert t_fs and t_fs[0] > 14.0, texts
    assert after(texts, "Mode Land") and after(texts, "Disarmed after landing"), texts
    landed_and_disarmed(stack)


def test_offboard_loss_lands(tmp_path):
    stack = Stack(tmp_path, params={"COM_OBL_RC_ACT": 4}, duration_s=50, speed=LINK_LOSS_SPEED)

    def setpoint(t_sim=0.0):
        if t_sim < 14.0:  # then the stream stops
            stack.send_position_target(0.0, 0.0, -10.0)

    try:
        stack.wait("HEARTBEAT", timeout_s=30)
        for _ in range(10):
            setpoint()
            stack.pump()
        assert stack.command(M.MAV_CMD_DO_SET_MODE, 1, PX4_MAIN_OFFBOARD, each=setpoint) == M.MAV_RESULT_ACCEPTED
        while stack.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, each=setpoint) != M.MAV_RESULT_ACCEPTED:
            stack.wait("SYS_STATUS", each=setpoint)  # not ready yet: try again a report later
        texts = stack.drive(setpoint)
    finally:
        stack.close()
    assert after(texts, "offboard setpoints lost"), texts
    assert after(texts, "Mode Land") and after(texts, "Disarmed after landing"), texts
    landed_and_disarmed(stack)


def small_battery_vehicle(tmp_path) -> str:
    text = (ROOT / "sitl" / "vehicles" / "mav6.toml").read_text()
    p = tmp_path / "small_battery.toml"
    p.write_text(text.replace("capacity_mah = 5000.0", "capacity_mah = 150.0"))
    return str(p)


def test_low_then_critical_battery_lands(tmp_path):
    vehicle = small_battery_vehicle(tmp_path)
    stack = Stack(tmp_path, autopilot_args=HOLD, sitl_args=("--vehicle", vehicle),
                  params={"COM_LOW_BAT_ACT": 2, "BAT1_CAPACITY": 150}, duration_s=60)
    try:
        texts = stack.drive()
    finally:
        stack.close()
    low, crit = after(texts, "Low battery"), after(texts, "Critical battery")
    assert low and crit and low[0] < crit[0], texts
    assert after(texts, "Mode Land") and after(texts, "Disarmed after landing"), texts
    landed_and_disarmed(stack)


def test_geofence_breach_lands_near_the_fence(tmp_path):
    stack = Stack(tmp_path, autopilot_args=("--goto", "15,20,10"),
                  params={"GF_MAX_HOR_DIST": 10.0, "GF_ACTION": 5}, duration_s=60)
    try:
        texts = stack.drive()
    finally:
        stack.close()
    assert after(texts, "Geofence breached"), texts
    assert after(texts, "Mode Land") and after(texts, "Disarmed after landing"), texts
    landed_and_disarmed(stack)
    truth = read_log(stack.truth_log)
    d = float(np.hypot(truth["x_m"][-1], truth["y_m"][-1]))
    assert 8.0 < d < 16.0, f"landed {d:.1f} m from home"  # just past the 10 m fence, not at the target


def test_simulator_link_loss_is_reported_on_both_sides(tmp_path):
    import signal

    stack = Stack(tmp_path, autopilot_args=HOLD, duration_s=20)
    try:
        stack.wait("STATUSTEXT", lambda m: "Home set" in m.text, timeout_s=30)
        stack.sitl.send_signal(signal.SIGSTOP)  # the SITL freezes: no sensor data
        stack.wait("STATUSTEXT", lambda m: "Simulator link lost" in m.text, timeout_s=10)
        stack.sitl.send_signal(signal.SIGCONT)
        stack.wait("STATUSTEXT", lambda m: "Simulator link regained" in m.text, timeout_s=10)
        stack.autopilot.send_signal(signal.SIGSTOP)  # now the autopilot freezes: the SITL holds its clock
        line = ""
        while "no answer from the autopilot" not in line:
            line = stack.sitl.stderr.readline()
            assert line, "the SITL ended without saying it lost the autopilot"
        stack.autopilot.send_signal(signal.SIGCONT)
        while "autopilot answering again" not in line:
            line = stack.sitl.stderr.readline()
            assert line, "the SITL never saw the autopilot again"
    finally:
        stack.autopilot.send_signal(signal.SIGCONT)
        stack.close()
    assert stack.sitl.returncode == 0


def test_gps_loss_holds_attitude_and_altitude_and_lands(tmp_path):
    stack = Stack(tmp_path, autopilot_args=HOLD, sitl_args=("--fault", "t=16 gps=off"), duration_s=60)
    try:
        # drive() dates a STATUSTEXT by the newest time_boot_ms before it: with ATTITUDE at 200 Hz of wall time
        # that is a few ticks, not the ~0.8 simulated seconds of its default 20 Hz flat out, which the margin of
        # the "after 16 s" test below (the loss is declared at ~16.9 s) would not hold at a faster loop
        stack.wait("HEARTBEAT", timeout_s=30)
        assert stack.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 5_000) == M.MAV_RESULT_ACCEPTED
        texts = stack.drive()
    finally:
        stack.close()
    t_fs = after(texts, "position lost")
    assert t_fs and t_fs[0] > 16.0, texts
    assert after(texts, "Mode Land") and after(texts, "Disarmed after landing"), texts
    landed_and_disarmed(stack)
    truth = read_log(stack.truth_log)
    t = truth["time_s"]
    descent = (t > t_fs[0]) & (truth["on_ground"] == 0)
    tilt = np.degrees(np.max(np.abs(np.stack([truth["roll_rad"], truth["pitch_rad"]])[:, descent])))
    drift = float(np.hypot(truth["x_m"][-1], truth["y_m"][-1]))
    print(f"\nGPS lost at 16 s, declared by {t_fs[0]:.2f} s: landed {drift:.2f} m from the hold point, worst tilt "
          f"{tilt:.1f}° on the way down")
    assert tilt < 5.0 and drift < 5.0  # level attitude held, no position: it drifts only a little
