"""HIGHRES_IMU and its kin at the rate MAVSDK asks, and the calibration commands (issue 18).

MAVSDK 4.x and 3.x, each as a user's script: ``telemetry.set_rate_imu(R)``
then ``telemetry.imu()`` counted over a few wall-clock seconds on a paced
(``--speed 1``) stack; then ``calibration.calibrate_gyro()``, which must end
in success through PX4's "[cal] …" STATUSTEXTs (the simulated sensors are
calibrated already). pymavlink covers what MAVSDK has no plugin call for:
the other calibrations, RC calibration refused with its reason, calibration
refused while armed, SCALED_PRESSURE / ODOMETRY / SYSTEM_TIME / ALTITUDE.
"""

from __future__ import annotations

import asyncio
import time

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.calibration import CalibrationAsync, CalibrationResult  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402

from tests.integration.harness import M, Stack  # noqa: E402
from tests.integration.mavsdk3 import run_mavsdk3  # noqa: E402

RATE_HZ = 50.0
SECONDS = 3.0


def _judge(rate_hz: float, acc_z: float, temp_c: float, texts: list[str], done: bool) -> None:
    assert 0.8 * RATE_HZ <= rate_hz <= 1.2 * RATE_HZ, rate_hz
    assert -10.5 < acc_z < -9.0, acc_z  # specific force at rest on the ground: about -g, body down
    assert 0.0 < temp_c < 40.0, temp_c
    assert done, texts


def test_imu_rate_and_gyro_calibration_mavsdk4(tmp_path):
    stack = Stack(tmp_path, logs=False, duration_s=60.0, connect=False, speed="1")
    out: dict = {}

    async def main():
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as m:
            await m.add_any_connection(f"udpin://0.0.0.0:{stack.ports.api_remote}")
            system = await m.first_autopilot(30.0)
            assert system is not None
            tel, cal = TelemetryAsync(system), CalibrationAsync(system)
            await tel.set_rate_imu(RATE_HZ)
            n, t0, acc, temp = 0, None, [], 0.0
            async for imu in tel.subscribe_imu():
                now = time.monotonic()
                if t0 is None:
                    t0 = now
                    continue
                n += 1
                acc.append(imu.acceleration_frd.down_m_s2)
                temp = imu.temperature_degc
                if now - t0 >= SECONDS:
                    break
            out["rate"], out["acc_z"], out["temp"] = n / (time.monotonic() - t0), sum(acc) / len(acc), temp
            out["texts"], out["done"] = [], False
            async for result, p in cal.calibrate_gyro():  # NEXT with progress, then SUCCESS ("calibration done")
                out["texts"].append(p.status_text if p.has_status_text else f"{p.progress:g}")
                out["done"] = result == CalibrationResult.SUCCESS

    try:
        asyncio.run(asyncio.wait_for(main(), 90.0))
    finally:
        stack.close()
    _judge(out["rate"], out["acc_z"], out["temp"], out["texts"], out["done"])


def test_imu_rate_and_gyro_calibration_mavsdk3(tmp_path):
    stack = Stack(tmp_path, logs=False, duration_s=60.0, connect=False, speed="1")
    try:
        out = run_mavsdk3("imu_and_calibration.py", "--udp-port", str(stack.ports.api_remote),
                          "--rate", str(RATE_HZ), "--seconds", str(SECONDS))
    finally:
        stack.close()
    _judge(out["rate_hz"], out["acc_z"], out["temp_c"], [str(p) for p in out["calibration"]],
           bool(out["calibration"]) and out["calibration"][-1][1] == 1.0)  # 3.x: a fraction; the loop ends on SUCCESS


def _text(stack: Stack, pred) -> str:
    """The first STATUSTEXT since ``stack.records`` was emptied that ``pred`` accepts: already received
    (it may come before the COMMAND_ACK, which ``command`` waits for) or the next to come."""
    for m in stack.recorded("STATUSTEXT"):
        if pred(m.text):
            return m.text
    return stack.wait("STATUSTEXT", lambda m: pred(m.text)).text


def test_calibrations_and_sensor_streams_pymavlink(tmp_path):
    stack = Stack(tmp_path, logs=False, duration_s=60.0, speed="1")
    try:
        stack.wait("HEARTBEAT", timeout_s=30.0)
        stack.wait("SYS_STATUS")
        got: dict[str, list[str]] = {}
        for name, params in (("accel", (0, 0, 0, 0, 1)), ("mag", (0, 1)), ("level", (0, 0, 0, 0, 2)),
                             ("baro", (0, 0, 1))):
            stack.record = {"STATUSTEXT"}
            stack.records = []
            assert stack.command(M.MAV_CMD_PREFLIGHT_CALIBRATION, *params) == M.MAV_RESULT_ACCEPTED, name
            _text(stack, lambda t: t.startswith("[cal] calibration done"))
            got[name] = [m.text for m in stack.recorded("STATUSTEXT")]
        stack.records = []
        assert stack.command(M.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 1) == M.MAV_RESULT_UNSUPPORTED  # RC
        rc_text = _text(stack, lambda t: "RC calibration" in t)
        for mid in (M.MAVLINK_MSG_ID_SCALED_PRESSURE, M.MAVLINK_MSG_ID_ODOMETRY, M.MAVLINK_MSG_ID_SCALED_IMU):
            assert stack.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 100_000) == M.MAV_RESULT_ACCEPTED
        pressure = stack.wait("SCALED_PRESSURE")
        odom = stack.wait("ODOMETRY")
        scaled = stack.wait("SCALED_IMU")
        stack.wait("SYSTEM_TIME")
        stack.wait("ALTITUDE")
        stack.arm_when_ready()
        stack.records = []
        assert stack.command(M.MAV_CMD_PREFLIGHT_CALIBRATION, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED
        armed_text = _text(stack, lambda t: t.startswith("[cal] calibration denied"))
    finally:
        stack.close()
    for name, texts in got.items():
        assert texts[0] == f"[cal] calibration started: 2 {name}" and texts[-1] == f"[cal] calibration done: {name}"
    assert "GCS" in rc_text and "armed" in armed_text
    assert 900 < pressure.press_abs < 1100
    assert odom.frame_id == M.MAV_FRAME_LOCAL_NED and odom.child_frame_id == M.MAV_FRAME_BODY_FRD
    assert -1100 < scaled.zacc < -900  # mG at rest
