"""MAV_CMD_DO_ORBIT as PX4 flies it, from MAVSDK's ``action.do_orbit`` (4.x and 3.x), lockstep at max speed.

Bad orbits first, each refused (COMMAND_DENIED, the reason in a STATUSTEXT) while
the vehicle keeps hovering: radius 0, and a circle that leaves the geofence
(GF_MAX_HOR_DIST). Then an orbit about a centre RADIUS_M north of the vehicle,
judged on the vehicle's own positions over half a lap (distance from the
centre, direction of travel) and on its heading: MAVSDK 4.x holds the initial
heading (north, all the way), MAVSDK 3.x asks PX4's default yaw behaviour, the
front to the centre (the heading turns all round the circle; sampled against
the bearing to the centre from the first quarter lap on, and at the end, where
it points south, away from the initial heading).
"""

from __future__ import annotations

import math

import numpy as np
from mavsdk.asyncio.plugins.action import ActionAsync, OrbitYawBehavior  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402

from mav6.geo import GeoOrigin, lla_to_ned, ned_to_lla  # noqa: E402
from tests.integration.harness import Stack  # noqa: E402
from tests.integration.mavsdk3 import run_mavsdk3  # noqa: E402
from tests.integration.mavsdk4 import first, fly_mavsdk4  # noqa: E402

RADIUS_M = 8.0
SPEED_M_S = 1.0  # PX4's default orbit speed
ALT_M = 6.0
FENCE_M = 30.0
FACE_TOL_DEG = 15.0


async def fly(system) -> dict:
    tel, act, par = TelemetryAsync(system), ActionAsync(system), ParamAsync(system)
    out: dict = {"refused": []}
    await first(tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable,
                60.0, "health")
    h = await tel.home()
    home = GeoOrigin(h.latitude_deg, h.longitude_deg, h.absolute_altitude_m)
    await par.set_param_float("GF_MAX_HOR_DIST", FENCE_M)
    await act.set_takeoff_altitude(ALT_M)
    await act.arm()
    await act.takeoff()
    await first(tel.subscribe_flight_mode(), lambda m: m.name == "HOLD", 60.0, "hold after takeoff")
    lat, lon, _ = ned_to_lla(home, np.array([RADIUS_M, 0.0, 0.0]))
    face = OrbitYawBehavior.HOLD_INITIAL_HEADING
    for name, radius in (("radius 0", 0.0), ("beyond the fence", FENCE_M)):
        try:
            await act.do_orbit(radius, SPEED_M_S, face, float(lat), float(lon), home.alt_m + ALT_M)
        except Exception as e:  # MAVSDK's ActionError (COMMAND_DENIED)
            out["refused"].append((name, str(e)))
    out["mode_after_refusals"] = (await tel.flight_mode()).name
    await act.do_orbit(RADIUS_M, SPEED_M_S, face, float(lat), float(lon), home.alt_m + ALT_M)
    centre = np.array([RADIUS_M, 0.0])
    swept, last, samples = 0.0, None, []
    async for p in tel.subscribe_position():  # half a lap: the angle about the centre swept by the vehicle
        ne = lla_to_ned(home, p.latitude_deg, p.longitude_deg, p.absolute_altitude_m)[:2] - centre
        a = math.atan2(ne[1], ne[0])
        if last is not None:
            swept += (a - last + math.pi) % (2 * math.pi) - math.pi
        last = a
        samples.append(float(np.hypot(*ne)))
        if abs(swept) > math.pi:
            break
    heading = (await tel.heading()).heading_deg
    p = await tel.position()
    ne = lla_to_ned(home, p.latitude_deg, p.longitude_deg, p.absolute_altitude_m)[:2] - centre
    out.update(swept=swept, radii=samples[len(samples) // 2:], heading_deg=heading,
               to_centre_deg=math.degrees(math.atan2(-ne[1], -ne[0])) % 360.0)
    return out


def _judge(out: dict, face_centre: bool = False) -> None:
    assert [n for n, _ in out["refused"]] == ["radius 0", "beyond the fence"], out["refused"]
    assert out["mode_after_refusals"] == "HOLD"
    assert out["swept"] > math.pi, out["swept"]  # clockwise (positive radius): north → east → south
    # the nested-saturation law (poles at -1 rad/s) does not follow a point turning at v/r exactly:
    # within 20 % of the radius at every sample, 15 % on average
    assert max(abs(r - RADIUS_M) for r in out["radii"]) < 0.2 * RADIUS_M, out["radii"]
    assert abs(sum(out["radii"]) / len(out["radii"]) - RADIUS_M) < 0.15 * RADIUS_M, out["radii"]
    if not face_centre:
        assert abs((out["heading_deg"] + 180) % 360 - 180) < 10.0, out  # the initial heading, north
        return
    # the heading setpoint turns at v/r; the law's yaw chain follows that ramp a little behind
    errors = [abs((h - c + 180.0) % 360.0 - 180.0) for h, c in out["facing"]]
    print(f"\norbit facing the centre: worst error {max(errors, default=0.0):.1f}° over {len(errors)} samples")
    assert len(errors) > 10 and max(errors) < FACE_TOL_DEG, errors
    assert abs((out["heading_deg"] - out["to_centre_deg"] + 180.0) % 360.0 - 180.0) < FACE_TOL_DEG, out
    assert abs((out["heading_deg"] + 180) % 360 - 180) > 150.0, out  # south: not the initial heading


def test_orbit_mavsdk4(tmp_path):
    stack = Stack(tmp_path, logs=False, duration_s=300.0, connect=False)
    _judge(fly_mavsdk4(stack, fly))


def test_orbit_mavsdk3(tmp_path):
    stack = Stack(tmp_path, logs=False, duration_s=300.0, connect=False)
    try:
        out = run_mavsdk3("orbit.py", "--udp-port", str(stack.ports.api_remote), "--radius", str(RADIUS_M),
                          "--speed", str(SPEED_M_S), "--alt", str(ALT_M), "--fence", str(FENCE_M), "--face", "centre")
    finally:
        _, err = stack.close()
    assert "Traceback" not in err, err[-3000:]
    _judge(out, face_centre=True)
