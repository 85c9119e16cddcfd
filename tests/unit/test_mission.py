"""The pure mission model: what we can fly, and where it is."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from autopilot.mission import (
    MavCmd,
    MavFrame,
    MissionItem,
    MissionResult,
    check_item,
    check_mission,
    deg_to_e7,
    item_alt_amsl_m,
    item_pos_ned_m,
    validate_mission,
)
from mav6.geo import GeoOrigin, ned_to_lla

HOME = GeoOrigin(47.397742, 8.545594, 488.0)


def wp(seq: int, lat: float = 47.398, lon: float = 8.546, alt: float = 10.0,
       frame: int = MavFrame.GLOBAL_RELATIVE_ALT_INT, **kw) -> MissionItem:
    return MissionItem(seq=seq, frame=frame, command=MavCmd.NAV_WAYPOINT, x=deg_to_e7(lat), y=deg_to_e7(lon),
                       z=alt, **kw)


def good_mission() -> list[MissionItem]:
    return [
        MissionItem(0, MavFrame.GLOBAL_RELATIVE_ALT, MavCmd.NAV_TAKEOFF, z=5.0),
        MissionItem(1, MavFrame.MISSION, MavCmd.DO_CHANGE_SPEED, param1=1, param2=3.0, param3=-1),
        wp(2),
        MissionItem(3, MavFrame.GLOBAL_INT, MavCmd.NAV_LOITER_TIME, param1=5.0, x=deg_to_e7(47.3982),
                    y=deg_to_e7(8.5458), z=500.0),
        MissionItem(4, MavFrame.GLOBAL_RELATIVE_ALT_INT, MavCmd.NAV_RETURN_TO_LAUNCH),
        MissionItem(5, MavFrame.GLOBAL_RELATIVE_ALT, MavCmd.NAV_LAND, z=0.0),
    ]


def test_good_mission_is_flyable():
    assert validate_mission(good_mission()) == []
    assert check_mission(good_mission()) is None


@pytest.mark.parametrize("item,code", [
    (MissionItem(0, MavFrame.GLOBAL_RELATIVE_ALT, 31000, z=5.0), MissionResult.UNSUPPORTED),  # unknown command
    (MissionItem(0, MavFrame.GLOBAL_RELATIVE_ALT, 183), MissionResult.UNSUPPORTED),  # DO_SET_SERVO
    (wp(0, frame=MavFrame.GLOBAL_TERRAIN_ALT), MissionResult.UNSUPPORTED_FRAME),
    (wp(0, frame=MavFrame.LOCAL_NED), MissionResult.UNSUPPORTED_FRAME),
    (wp(0, frame=MavFrame.MISSION), MissionResult.UNSUPPORTED_FRAME),
    (wp(0, lat=95.0), MissionResult.INVALID_PARAM5_X),
    (wp(0, lat=0.0, lon=0.0), MissionResult.INVALID_PARAM5_X),
    (wp(0, lon=-181.0), MissionResult.INVALID_PARAM6_Y),
    (wp(0, alt=5000.0), MissionResult.INVALID_PARAM7),
    (wp(0, alt=math.nan), MissionResult.INVALID_PARAM7),
    (wp(0, param1=-1.0), MissionResult.INVALID_PARAM1),
    (MissionItem(0, MavFrame.MISSION, MavCmd.DO_CHANGE_SPEED, param2=80.0), MissionResult.INVALID_PARAM2),
    (MissionItem(0, MavFrame.MISSION, MavCmd.DO_CHANGE_SPEED, param1=2, param2=1.0), MissionResult.INVALID_PARAM1),
    (MissionItem(0, MavFrame.GLOBAL, MavCmd.NAV_LOITER_TIME, param1=-3, x=deg_to_e7(47.4), y=deg_to_e7(8.5),
                 z=500.0), MissionResult.INVALID_PARAM1),
])
def test_unflyable_items_refused(item, code):
    issue = check_item(item)
    assert issue is not None and issue.code == code
    assert issue.text.startswith("mission item 0")
    assert validate_mission([item]) == [issue.text]


def test_amsl_altitude_below_home_is_still_an_altitude():
    assert check_item(wp(0, alt=20.0, frame=MavFrame.GLOBAL)) is None


def test_sequence_errors_name_the_item():
    items = good_mission()
    items[2] = wp(7)
    errors = validate_mission(items)
    assert errors == ["mission item 2 has seq 7"]
    assert check_mission(items).code == MissionResult.INVALID_SEQUENCE


def test_takeoff_and_land_at_zero_mean_here():
    to = MissionItem(0, MavFrame.GLOBAL_RELATIVE_ALT, MavCmd.NAV_TAKEOFF, z=5.0)
    assert check_item(to) is None and not to.has_position
    with pytest.raises(ValueError):
        item_pos_ned_m(to, HOME)


def test_relative_and_amsl_altitudes():
    assert item_alt_amsl_m(wp(0, alt=10.0), HOME.alt_m) == 498.0
    assert item_alt_amsl_m(wp(0, alt=510.0, frame=MavFrame.GLOBAL), HOME.alt_m) == 510.0
    ned = item_pos_ned_m(wp(0, lat=HOME.lat_deg, lon=HOME.lon_deg, alt=10.0), HOME)
    assert ned == pytest.approx(np.array([0.0, 0.0, -10.0]), abs=0.01)


@given(st.floats(-2000, 2000), st.floats(-2000, 2000), st.floats(0, 500))
def test_item_position_roundtrip(north_m, east_m, up_m):
    lat, lon, alt = ned_to_lla(HOME, np.array([north_m, east_m, -up_m]))
    item = wp(0, lat=float(lat), lon=float(lon), alt=float(alt) - HOME.alt_m)
    ned = item_pos_ned_m(item, HOME)
    # degE7 quantisation: about 1 cm
    assert ned == pytest.approx(np.array([north_m, east_m, -up_m]), abs=0.02)
