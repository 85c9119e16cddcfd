"""Motor failures end to end: the real SITL and autopilot over real UDP in lockstep at --speed max.

The paper's reference flight (``--goto 15,20,30``) with motor 1 stopped at 15 s of simulated
time (``--fault``); the autopilot detects it from the wrench residual, re-allocates and does
what COM_ACT_FAIL_ACT says: land, or go on to the target. Judged on the SITL's truth log;
the two flights run at once (this is a 2-core machine), started by a module fixture. And
MAV_CMD_INJECT_FAILURE from a ground station, through the autopilot, to the SITL.

The other five motors stopped, and motor 1 at half thrust, are the same flight through the
same tick pipeline flown in process by ``gcs_tools.batch`` with the real commander (held to
the lockstep flight bit for bit by test_batch_agreement.py): one batch of six flights costs
what one flight over UDP does, and is judged on the same criteria.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import pytest

from gcs_tools.batch import TOUCHDOWN_MAX_M_S, BatchConfig, run_batch
from sitl.log import read_log
from tests.integration.harness import M, Stack

T_FAIL_S = 15.0
TARGET = np.array([15.0, 20.0, -30.0])
LAND_SPEED = 1.5  # MPC_LAND_SPEED for these flights, m/s (default 0.7: a 43 s descent from 30 m)
ACT_CONTINUE, ACT_LAND = 0, 2

# name: (motor, thrust left, COM_ACT_FAIL_ACT, simulated seconds)
FLIGHTS = {"M1-stop-land": (1, 0.0, ACT_LAND, 40.0), "M1-stop-continue": (1, 0.0, ACT_CONTINUE, 40.0)}
# flown in process: (motor, thrust left), all landing
BATCH_FLIGHTS = [(m, 0.0) for m in range(2, 7)] + [(1, 0.5)]


@dataclass
class Flight:
    t: np.ndarray
    pos: np.ndarray  # (T, 3) truth NED
    tilt_deg: np.ndarray  # (T,) max(|roll|, |pitch|)
    cmd: np.ndarray  # (T, 6)
    omega: np.ndarray  # (T, 6)
    armed: np.ndarray
    on_ground: np.ndarray
    ap_err: str

    @classmethod
    def load(cls, path, ap_err: str) -> Flight:
        tr = read_log(path)
        return cls(tr["time_s"], np.stack([tr["x_m"], tr["y_m"], tr["z_m"]], axis=1),
                   np.degrees(np.maximum(np.abs(tr["roll_rad"]), np.abs(tr["pitch_rad"]))),
                   np.stack([tr[f"cmd{i}"] for i in range(1, 7)], axis=1),
                   np.stack([tr[f"omega{i}_rad_s"] for i in range(1, 7)], axis=1),
                   tr["armed"] > 0.5, tr["on_ground"] > 0.5, ap_err)


def _fly(tmp_path, name: str) -> Flight:
    motor, thrust, action, duration = FLIGHTS[name]
    stack = Stack(tmp_path, sitl_args=("--fault", f"t={T_FAIL_S:g} motor={motor} thrust={thrust:g}"),
                  autopilot_args=("--no-gcs", "--goto", "15,20,30"), duration_s=duration, connect=False,
                  params={"COM_ACT_FAIL_ACT": action, "MPC_LAND_SPEED": LAND_SPEED})
    try:
        stack.sitl.wait(timeout=600)
    finally:
        sitl_err, ap_err = stack.close()
    assert stack.sitl.returncode == 0, sitl_err
    return Flight.load(stack.truth_log, ap_err)


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = {n: pool.submit(_fly, tmp_path_factory.mktemp(n), n) for n in FLIGHTS}
        return {n: f.result() for n, f in futures.items()}


def _report(name: str, t: np.ndarray, pos: np.ndarray, tilt_deg: np.ndarray) -> tuple[int, float, float]:
    """Index of the failure, worst altitude lost beyond the landing descent after it, max tilt after it."""
    i = int(np.searchsorted(t, T_FAIL_S))
    h = -pos[:, 2]
    below = h[i] - LAND_SPEED * (t[i:] - t[i]) - h[i:]  # altitude lost beyond the landing descent
    print(f"\n{name}: at the failure h = {h[i]:.2f} m; worst altitude loss {max(below.max(), 0):.2f} m "
          f"beyond the descent; max tilt {tilt_deg[i:].max():.2f}°")
    return i, float(below.max()), float(tilt_deg[i:].max())


def test_motor_failure_then_land_upright_near_the_failure_point(flights):
    name = "M1-stop-land"
    f = flights[name]
    i, lost, tilt = _report(name, f.t, f.pos, f.tilt_deg)
    j = int(np.searchsorted(f.t, T_FAIL_S + 0.5))  # the motor really stopped in the SITL while commanded
    assert f.omega[j, 0] < 5.0 and f.cmd[i - 1, 0] > 0.3
    assert lost < 2.0, f"lost {lost:.2f} m of altitude beyond the landing descent"
    assert tilt < 15.0
    assert f.on_ground[-125:].all(), "resting on the ground at the end"  # (disarm follows 3 s later)
    touchdown = int(np.argmax(f.on_ground[i:])) + i
    dist = float(np.hypot(*(f.pos[touchdown, :2] - f.pos[i, :2])))
    print(f"{name}: touchdown at t = {f.t[touchdown]:.1f} s, {dist:.2f} m from the failure point, "
          f"tilt {f.tilt_deg[touchdown]:.2f}°")
    assert dist < 5.0 and f.tilt_deg[touchdown] < 10.0


@pytest.fixture(scope="module")
def batch():
    fails = tuple((k, m - 1, T_FAIL_S, left) for k, (m, left) in enumerate(BATCH_FLIGHTS))
    return run_batch(BatchConfig(n=len(BATCH_FLIGHTS), duration_s=40.0, seed=0, commander="real",
                                 motor_failures=fails, record_every=5,
                                 params={"COM_ACT_FAIL_ACT": ACT_LAND, "MPC_LAND_SPEED": LAND_SPEED}))


@pytest.mark.parametrize("k", range(len(BATCH_FLIGHTS)), ids=[f"M{m}-{'stop' if left == 0 else 'half'}-land"
                                                            for m, left in BATCH_FLIGHTS])
def test_every_motor_failure_lands_upright_near_the_failure_point(batch, k):
    """The criteria of the flight over UDP above, on the batch's truth (recorded at 50 Hz)."""
    r = batch
    t, pos = r.t_s, r.pos_ned_m[:, k]
    tilt = np.degrees(np.max(np.abs(r.euler_rad[:, k, :2]), axis=1))
    assert T_FAIL_S < r.motor_detected_s[k] < T_FAIL_S + 0.5, r.motor_detected_s[k]
    i, lost, tilt_max = _report(str(BATCH_FLIGHTS[k]), t, pos, tilt)
    print(f"disarmed {r.disarmed_s[k]:.1f} s after arming")
    assert lost < 2.0 and tilt_max < 15.0
    h = -pos[:, 2]
    assert np.isfinite(r.disarmed_s[k]) and h[-1] < 0.05, "landed and disarmed"
    touchdown = int(np.argmax(h[i:] < 0.05)) + i
    sink_m_s = (h[touchdown - 5] - h[touchdown]) / (t[touchdown] - t[touchdown - 5])  # over the last 0.1 s
    assert sink_m_s < TOUCHDOWN_MAX_M_S, f"touched down at {sink_m_s:.2f} m/s"  # (a goto's `crashed` is any touch)
    assert np.hypot(*(pos[touchdown, :2] - pos[i, :2])) < 5.0 and tilt[touchdown] < 10.0


def test_motor_failure_then_continue_to_the_target(flights):
    f = flights["M1-stop-continue"]
    i, _, tilt = _report("M1-stop-continue", f.t, f.pos, f.tilt_deg)
    h = -f.pos[:, 2]
    print(f"altitude after the failure within [{h[i:].min():.2f}, {h[i:].max():.2f}] m; final error "
          f"{np.linalg.norm(f.pos[-1] - TARGET):.2f} m")
    assert np.abs(h[i:] - h[i]).max() < 2.0 and tilt < 15.0
    assert np.linalg.norm(f.pos[-1] - TARGET) < 1.0 and f.armed[-1]


def test_inject_failure_from_a_ground_station(tmp_path):
    stack = Stack(tmp_path, autopilot_args=("--goto", "0,0,5"), duration_s=30.0, params={"COM_ACT_FAIL_ACT": 1})
    try:
        stack.wait("HEARTBEAT", timeout_s=30.0)
        inject = (M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_OFF, 2)
        assert stack.command(*inject) == M.MAV_RESULT_DENIED  # SYS_FAILURE_EN is 0 by default
        assert stack.command(M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SYSTEM_RC_SIGNAL, M.FAILURE_TYPE_OFF, 0) \
            == M.MAV_RESULT_DENIED
        stack.master.mav.param_set_send(1, 1, b"SYS_FAILURE_EN", *_int32_as_float(1))
        stack.wait("PARAM_VALUE", lambda m: m.param_id == "SYS_FAILURE_EN")
        stack.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_IN_AIR, timeout_s=30.0)
        # the failure is injected in the hover at 5 m, the flight these checks describe: the vehicle's own
        # position says when it is there, not how long the commands took (wall time, which at max speed
        # put the injection anywhere in the climb; once at 2.7 m, with the partners' dip of the climb)
        stack.wait("LOCAL_POSITION_NED", lambda m: m.z < -4.5, timeout_s=30.0)
        assert stack.command(M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SYSTEM_RC_SIGNAL, M.FAILURE_TYPE_OFF, 0) \
            == M.MAV_RESULT_UNSUPPORTED
        assert stack.command(*inject) == M.MAV_RESULT_ACCEPTED
        stack.wait("STATUSTEXT", lambda m: m.text.startswith("Motor 2 failure detected"), timeout_s=30.0)
        stack.sitl.wait(timeout=120)
    finally:
        sitl_err, _ = stack.close()
    f = Flight.load(stack.truth_log, "")
    assert "fault at" in sitl_err
    spinning = f.omega[:, [0, 2, 3, 4, 5]].min(axis=1) > 300.0
    omega_max = 1100.0
    down = np.flatnonzero(spinning & (f.omega[:, 1] < 5.0))
    assert down.size > 0, "motor 2 never stopped in the truth log"
    k = down[0]
    assert np.all(f.omega[k:, 1] < 5.0) and np.all(spinning[k:])  # M2 stays stopped, the others fly on
    w = slice(k - 75, k)  # the 0.3 s before: spinning down although commanded (until the autopilot noticed)
    falling = np.diff(f.omega[k - 76:k, 1]) < 0
    lagging = f.omega[w, 1] < 0.8 * omega_max * f.cmd[w, 1]
    assert np.any(falling & lagging & (f.cmd[w, 1] > 0.3)), "motor 2 commanded but not spinning"
    i = k - 75
    assert f.tilt_deg[i:].max() < 15.0


def _int32_as_float(v: int) -> tuple[float, int]:
    import struct
    return struct.unpack("<f", struct.pack("<i", v))[0], M.MAV_PARAM_TYPE_INT32
