"""Offboard forms (autopilot.offboard) and PX4's type_mask rules (autopilot.gcs.offboard_decode), pure."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from autopilot.gcs.offboard_decode import decode_attitude, decode_local
from autopilot.offboard import OffboardTracker
from autopilot.registry import build_registry

MAV = M.MAVLink(None, 255, 190)
VEL_ONLY = 0b0000_1001_1100_0111  # vx, vy, vz and yaw


def local(mask: int, frame=M.MAV_FRAME_LOCAL_NED, **f):
    v = dict(x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0, vz=0.0, afx=0.0, afy=0.0, afz=0.0, yaw=0.0, yaw_rate=0.0)
    v.update(f)
    return MAV.set_position_target_local_ned_encode(0, 1, 1, frame, mask, *v.values())


def test_velocity_body_is_rotated_by_the_heading():
    sp = decode_local(local(VEL_ONLY, M.MAV_FRAME_BODY_NED, vx=1.0), (0, 0, 0), math.pi / 2, 0.0)
    assert np.allclose(sp.vel_ned_m_s, (0.0, 1.0, 0.0)) and all(math.isnan(p) for p in sp.pos_ned_m)


def test_offset_frame_is_about_the_vehicle():
    sp = decode_local(local(0b1101_1111_1000, M.MAV_FRAME_LOCAL_OFFSET_NED, x=1.0, z=-2.0), (5, 5, -5), 0.0, 0.0)
    assert sp.pos_ned_m == (6.0, 5.0, -7.0)


@pytest.mark.parametrize("mask, why", [(0b1_1111_1111, "gives x no setpoint"), (0b1101_1111_1000 | 512, "force"),
                                       (0b1_0010_0100, "gives z no setpoint")])
def test_senseless_type_mask_is_refused(mask, why):
    out = decode_local(local(mask), (0, 0, 0), 0.0, 0.0)
    assert isinstance(out, str) and why in out and len(out) <= 50


def test_attitude_rules():
    ok = decode_attitude(MAV.set_attitude_target_encode(0, 1, 1, 0b111, [1, 0, 0, 0], 0, 0, 0, 0.5), 0.0)
    assert ok.q_ned_frd == (1.0, 0.0, 0.0, 0.0) and ok.thrust == 0.5
    assert "unit" in decode_attitude(MAV.set_attitude_target_encode(0, 1, 1, 7, [0, 0, 0, 0], 0, 0, 0, 0.5), 0.0)
    assert "some body rates" in decode_attitude(MAV.set_attitude_target_encode(0, 1, 1, 0x81, [1, 0, 0, 0], 0, 0, 0,
                                                                               0.5), 0.0)


def test_velocity_axis_tracks_the_estimate_position_axis_the_point():
    p = build_registry()
    t = OffboardTracker()
    t.reset((0, 0, -5), 0.0)
    sp = decode_local(local(0b1101_1100_0011, vx=2.0, z=-7.0), (0, 0, 0), 0.0, 0.0)  # vx, vy, z
    out = t.step(sp, (1.0, 0.0, -5.0), (0, 0, 0), 0.1, p)
    assert out.pos_ned_m[0] == pytest.approx(1.0) and out.vel_ned_m_s[0] == 2.0  # leash 0: velocity alone
    assert out.pos_ned_m[2] == -7.0


def test_yaw_rate_moves_the_heading_and_rates_move_the_tilt():
    p = build_registry()
    t = OffboardTracker()
    t.reset((0, 0, -5), 0.0)
    sp = decode_local(local(0b0101_1100_0111, yaw_rate=0.5), (0, 0, 0), 0.0, 0.0)
    for _ in range(10):
        out = t.step(sp, (0, 0, -5), (0, 0, 0), 0.1, p)
    assert out.yaw_rad == pytest.approx(0.5)
    rates = decode_attitude(MAV.set_attitude_target_encode(0, 1, 1, 0x80, [1, 0, 0, 0], 0.2, 0, 0, 0.5), 0.0)
    for _ in range(10):
        out = t.step(rates, (0, 0, -5), (0, 0, 0), 0.1, p)
    assert out.tilt_rad[0] == pytest.approx(0.2) and out.thrust_n == pytest.approx(p["MDL_MASS"] * 9.80665)

