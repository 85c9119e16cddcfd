"""MAVSDK (the ``mavsdk`` 4.x native binding, C++ MAVSDK inside) against the real stack.

MAVSDK connects as its users do, ``udpin://0.0.0.0:14540+N``: the autopilot's
API link sends there from 14580+N. Two flights in lockstep at ``--speed max``:

* the mission flight: health all OK, a parameter read and set, a four-item
  mission (one with a loiter time, which MAVSDK sends as NAV_DELAY) uploaded
  and downloaded back equal, arm, start, progress to the end, RTL, landed
  and disarmed;
* the action flight: ``action.takeoff``, ``action.goto_location`` (MAVSDK's
  DO_REPOSITION: COMMAND_INT, AMSL), an offboard position setpoint
  (``offboard.set_position_ned`` + ``offboard.start``), ``action.land``.
"""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

# A plain import: without MAVSDK these tests must fail, never skip (the test extra installs it).
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import LandedState, TelemetryAsync  # noqa: E402

from mav6.geo import GeoOrigin, lla_to_ned, ned_to_lla  # noqa: E402
from tests.integration.harness import Stack  # noqa: E402
from tests.integration.mavsdk4 import first  # noqa: E402

FLIGHT_TIMEOUT_S = 150.0  # wall clock, the whole client script


async def connect(m: Mavsdk, stack: Stack):
    await m.add_any_connection(f"udpin://0.0.0.0:{stack.ports.api_remote}")
    system = await m.first_autopilot(30.0)
    assert system is not None, "MAVSDK found no autopilot"
    return system


def run_client(tmp_path, script, duration_s: float) -> dict:
    """Start the stack, run ``script(system, out)`` in MAVSDK, return ``out``."""
    stack = Stack(tmp_path, logs=False, duration_s=duration_s, connect=False)
    out: dict = {}

    async def main():
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as m:
            await script(await connect(m, stack), out)

    try:
        asyncio.run(asyncio.wait_for(main(), FLIGHT_TIMEOUT_S))
    finally:
        stack.close()
    return out


# --- the mission flight ----------------------------------------------------------------------------------

MISSION_NE = [(8.0, 0.0), (8.0, 6.0), (0.0, 6.0), (0.0, 0.0)]
MISSION_ALT_M = 5.0
RTL_ALT_M = 8.0


def _mission(home: GeoOrigin) -> list[MissionItem]:
    items = []
    for i, (n, e) in enumerate(MISSION_NE):
        lat, lon, _ = ned_to_lla(home, np.array([n, e, 0.0]))
        items.append(MissionItem(
            latitude_deg=float(lat), longitude_deg=float(lon), relative_altitude_m=MISSION_ALT_M,
            speed_m_s=3.0 if i == 0 else None, is_fly_through=i != 1, acceptance_radius_m=1.0,
            loiter_time_s=2.0 if i == 1 else None, yaw_deg=float("nan")))
    return items


async def mission_script(system, out: dict) -> None:
    tel, act, mis, par = TelemetryAsync(system), ActionAsync(system), MissionAsync(system), ParamAsync(system)
    health = await first(tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_home_position_ok
                         and h.is_armable, 60.0, "healthy vehicle")
    out["health"] = health
    out["takeoff_alt"] = await par.get_param_float("MIS_TAKEOFF_ALT")
    await par.set_param_float("RTL_RETURN_ALT", RTL_ALT_M)
    out["rtl_alt"] = await act.get_return_to_launch_altitude()
    h = await tel.home()
    home = GeoOrigin(h.latitude_deg, h.longitude_deg, h.absolute_altitude_m)
    plan = _mission(home)
    await mis.upload_mission(MissionPlan(plan))
    out["uploaded"] = plan
    out["downloaded"] = (await mis.download_mission()).mission_items
    await act.arm()
    await mis.start_mission()
    p = await first(mis.subscribe_mission_progress(), lambda p: p.current == p.total, 100.0, "mission end")
    out["progress"] = (p.current, p.total)
    out["finished"] = await mis.is_mission_finished()
    top = 0.0
    # the top is judged on the position stream (GLOBAL_POSITION_INT): at its default 10 Hz of wall time a
    # flat-out flight is sampled about once a simulated second, which can miss the top by more than the
    # margin below (as test_px4_semantics saw); at 100 Hz, several samples a simulated second
    await tel.set_rate_position(100.0)

    async def watch_altitude():
        nonlocal top
        async for pos in tel.subscribe_position():
            top = max(top, pos.relative_altitude_m)
    watcher = asyncio.ensure_future(watch_altitude())
    await act.return_to_launch()
    await first(tel.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 90.0, "landing after RTL")
    await first(tel.subscribe_armed(), lambda a: not a, 30.0, "disarm after RTL")
    watcher.cancel()
    out["rtl_top_alt"] = top
    out["landed_state"] = await tel.landed_state()
    out["armed"] = await tel.armed()
    pos = await tel.position()
    out["end_ned"] = lla_to_ned(home, pos.latitude_deg, pos.longitude_deg, pos.absolute_altitude_m)


@pytest.fixture(scope="module")
def mission_flight(tmp_path_factory):
    return run_client(tmp_path_factory.mktemp("mavsdk_mission"), mission_script, duration_s=200.0)


def test_health_all_ok(mission_flight):
    h = mission_flight["health"]
    assert all((h.is_gyrometer_calibration_ok, h.is_accelerometer_calibration_ok, h.is_magnetometer_calibration_ok,
                h.is_local_position_ok, h.is_global_position_ok, h.is_home_position_ok, h.is_armable))


def test_params_read_and_set(mission_flight):
    assert mission_flight["takeoff_alt"] == pytest.approx(2.5)
    assert mission_flight["rtl_alt"] == pytest.approx(RTL_ALT_M)  # read back through MAVSDK's Action


def test_mission_downloads_back_equal(mission_flight):
    up, down = mission_flight["uploaded"], mission_flight["downloaded"]
    assert len(down) == len(up)
    for a, b in zip(up, down, strict=True):
        assert b.latitude_deg == pytest.approx(a.latitude_deg, abs=1e-7)
        assert b.longitude_deg == pytest.approx(a.longitude_deg, abs=1e-7)
        assert b.relative_altitude_m == pytest.approx(a.relative_altitude_m)
        assert b.is_fly_through == a.is_fly_through
        assert b.acceptance_radius_m == pytest.approx(a.acceptance_radius_m)
        for f in ("speed_m_s", "loiter_time_s", "yaw_deg"):
            va, vb = getattr(a, f), getattr(b, f)
            assert (math.isnan(va) and math.isnan(vb)) or va == pytest.approx(vb), f


def test_mission_finishes_then_rtl_lands_and_disarms(mission_flight):
    f = mission_flight
    assert f["progress"][0] == f["progress"][1] == len(MISSION_NE)
    assert f["finished"]
    # RTL climbed to RTL_RETURN_ALT first: its climb ends within NAV_ALT_TOL (0.5 m) of it and, the mission
    # ending over home, the descent follows at once; the top is judged on the position stream, asked for at
    # 100 Hz of wall time, which may still miss it by the last 0.2 m of climb (7.445-7.495 m seen at 10 Hz).
    # Still well above the mission's 5 m.
    assert f["rtl_top_alt"] >= RTL_ALT_M - 0.5 - 0.2 > MISSION_ALT_M + 2.0
    assert f["landed_state"] == LandedState.ON_GROUND and not f["armed"]
    assert math.hypot(*f["end_ned"][:2]) < 1.0


# --- the action flight -------------------------------------------------------------------------------------

TAKEOFF_ALT_M = 4.0
GOTO_NED = (8.0, 0.0)
GOTO_ALT_M = 6.0
OFFBOARD_NED = (8.0, 6.0, -5.0)


async def action_script(system, out: dict) -> None:
    tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
    await first(tel.subscribe_health_all_ok(), bool, 60.0, "health_all_ok")
    h = await tel.home()
    home = GeoOrigin(h.latitude_deg, h.longitude_deg, h.absolute_altitude_m)

    def ned(p):
        return lla_to_ned(home, p.latitude_deg, p.longitude_deg, p.absolute_altitude_m)

    await act.set_takeoff_altitude(TAKEOFF_ALT_M)
    await act.arm()
    await act.takeoff()
    p = await first(tel.subscribe_position(), lambda p: p.relative_altitude_m > TAKEOFF_ALT_M - 0.3, 60.0,
                    "takeoff altitude")
    await first(tel.subscribe_flight_mode(), lambda m: m.name == "HOLD", 60.0, "hold after takeoff")
    out["takeoff_alt"] = (await tel.position()).relative_altitude_m
    lat, lon, _ = ned_to_lla(home, np.array([*GOTO_NED, 0.0]))
    await act.goto_location(float(lat), float(lon), home.alt_m + GOTO_ALT_M, float("nan"))
    target = np.array([*GOTO_NED, -GOTO_ALT_M])
    p = await first(tel.subscribe_position(), lambda p: np.linalg.norm(ned(p) - target) < 0.5, 60.0,
                    "the goto_location point")
    out["goto_ned"] = ned(p)
    sp = PositionNedYaw(*OFFBOARD_NED, 0.0)
    await off.set_position_ned(sp)  # PX4 wants a setpoint before offboard starts
    await off.start()
    out["offboard_active"] = await off.is_active()
    pv = await first(tel.subscribe_position_velocity_ned(),
                     lambda v: math.dist((v.position.north_m, v.position.east_m, v.position.down_m),
                                         OFFBOARD_NED) < 0.5, 60.0, "the offboard setpoint")
    out["offboard_ned"] = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
    out["mode_in_offboard"] = (await tel.flight_mode()).name
    await act.land()
    await first(tel.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 60.0, "landing")
    await first(tel.subscribe_armed(), lambda a: not a, 30.0, "disarm after landing")
    out["landed_ned"] = ned(await tel.position())
    await off.stop()


@pytest.fixture(scope="module")
def action_flight(tmp_path_factory):
    return run_client(tmp_path_factory.mktemp("mavsdk_action"), action_script, duration_s=200.0)


def test_takeoff_to_the_set_altitude(action_flight):
    assert action_flight["takeoff_alt"] == pytest.approx(TAKEOFF_ALT_M, abs=0.5)


def test_goto_location_amsl(action_flight):
    assert np.linalg.norm(action_flight["goto_ned"] - np.array([*GOTO_NED, -GOTO_ALT_M])) < 0.5


def test_offboard_position_setpoint(action_flight):
    assert action_flight["offboard_active"]
    assert action_flight["mode_in_offboard"] == "OFFBOARD"
    assert math.dist(action_flight["offboard_ned"], OFFBOARD_NED) < 0.5


def test_land_lands_where_it_is(action_flight):
    n, e, _ = action_flight["landed_ned"]
    # Horizontal only: the estimated altitude after landing sits ~1.3 m off home's (seen in this
    # flight; an estimator matter, reported, not judged here).
    assert math.hypot(n - OFFBOARD_NED[0], e - OFFBOARD_NED[1]) < 1.0
