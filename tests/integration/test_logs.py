"""Per-flight ULog logs served by the MAVLink log protocol (issue 18).

One flight (MAVSDK 4.x: take off, land, disarm) in lockstep; then, as users
fetch the flight just flown: MAVSDK 4.x ``log_files.get_entries`` and
``download_log_file``, MAVSDK 3.x the same from its API, both files parsed
back with pyulog (PX4's reader) and checked against the flight; a log id that
does not exist answered with its reason (pymavlink); LOG_ERASE empties the list.
"""

from __future__ import annotations

import asyncio

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.log_files import LogFilesAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from pyulog import ULog  # noqa: E402

from tests.integration.harness import Stack  # noqa: E402
from tests.integration.mavsdk3 import run_mavsdk3  # noqa: E402
from tests.integration.mavsdk4 import first  # noqa: E402

ALT_M = 4.0


def _check_ulog(path) -> None:
    u = ULog(str(path))
    names = {d.name for d in u.data_list}
    assert {"vehicle_local_position", "vehicle_attitude", "vehicle_local_position_setpoint", "actuator_outputs",
            "mav6_phase"} <= names, names
    pos = u.get_dataset("vehicle_local_position").data
    assert -pos["z"].min() > ALT_M - 0.5  # the take-off is in it
    assert abs(pos["z"][-1] - pos["z"][0]) < 0.5  # and the landing
    assert u.msg_info_dict["sys_name"] == "3P-MAV6"
    assert "MPC_XY_CRUISE" in u.initial_parameters and u.initial_parameters["MIS_TAKEOFF_ALT"] == ALT_M
    assert len(u.get_dataset("actuator_outputs").data["output[5]"]) == len(pos["z"])  # six motors


def test_log_list_download_parse_bad_id_erase(tmp_path):
    stack = Stack(tmp_path, logs=False, duration_s=300.0)
    out: dict = {}
    mavsdk4_file = tmp_path / "mavsdk4.ulg"
    mavsdk3_file = tmp_path / "mavsdk3.ulg"

    async def main():
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as m:
            await m.add_any_connection(f"udpin://0.0.0.0:{stack.ports.api_remote}")
            system = await m.first_autopilot(30.0)
            assert system is not None
            tel, act, logs = TelemetryAsync(system), ActionAsync(system), LogFilesAsync(system)
            await first(tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_armable, 60.0, "health")
            await act.set_takeoff_altitude(ALT_M)
            await act.arm()
            await act.takeoff()
            await first(tel.subscribe_flight_mode(), lambda m: m.name == "HOLD", 60.0, "hold after takeoff")
            await act.land()
            await first(tel.subscribe_armed(), lambda a: not a, 90.0, "disarm after landing")
            entries = await logs.get_entries()
            out["ids"] = [e.id for e in entries]
            async for _result, _progress in logs.download_log_file(entries[-1], str(mavsdk4_file)):
                pass

    try:
        asyncio.run(asyncio.wait_for(main(), 150.0))
        out["mavsdk3"] = run_mavsdk3("log_download.py", "--udp-port", str(stack.ports.api_remote),
                                     "--out", str(mavsdk3_file))
        while stack.pump(0.01) is not None:  # the telemetry queued on the unread GCS port while MAVSDK flew
            pass
        stack.master.mav.log_request_data_send(1, 1, 99, 0, 0xFFFFFFFF)
        out["bad_id"] = stack.wait("STATUSTEXT", lambda m: "Log 99" in m.text, 10.0).text
        out["on_disk"] = (stack.ulog_dir / "log_000.ulg").read_bytes()
        stack.master.mav.log_erase_send(1, 1)
        stack.master.mav.log_request_list_send(1, 1, 0, 0xFFFF)
        out["after_erase"] = stack.wait("LOG_ENTRY", timeout_s=10.0).num_logs
    finally:
        _, err = stack.close()
    assert "Traceback" not in err, err[-3000:]
    assert out["ids"] == [0], out["ids"]  # one flight, one log (armed to disarmed)
    assert out["mavsdk3"]["ids"] == [0]
    for f in (mavsdk4_file, mavsdk3_file):
        _check_ulog(f)
    assert mavsdk4_file.read_bytes() == mavsdk3_file.read_bytes() == out["on_disk"]  # whole, byte for byte
    assert not list(stack.ulog_dir.glob("*.ulg"))
    assert "does not exist" in out["bad_id"]
    assert out["after_erase"] == 0
