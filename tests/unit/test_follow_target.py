"""Follow-me (autopilot.follow_target, autopilot.gcs.follow_decode): the pure law with injected time.

No sockets, no clock: every fix carries the simulated and wall times it arrived at.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from autopilot.commander import Commander
from autopilot.follow_target import TARGET_TIMEOUT_S, FollowState, FollowTarget, TargetFix
from autopilot.gcs.follow_decode import EST_CAP_VEL, decode_follow_target
from autopilot.gcs.interface import FlightMode, FollowTargetFix
from autopilot.registry import build_registry
from mav6.geo import GeoOrigin

DT = 0.02  # s, the tick of these runs
HOME = np.zeros(3)


def params(**over):
    reg = build_registry()
    for k, v in over.items():
        reg.set(k, v)
    return reg


def fly(ft: FollowTarget, p, target_at, seconds: float, est=None, t0: float = 0.0, fix_every_s: float = 0.1,
        vel=None):
    """Run ``seconds`` of ticks with a fix of ``target_at(t)`` every ``fix_every_s`` (sim = wall time)."""
    est = np.array([0.0, -20.0, -8.0]) if est is None else est
    sp, next_fix, t = None, t0, t0
    while t < t0 + seconds - 1e-9:
        if t >= next_fix - 1e-9:
            ft.add_fix(TargetFix(tuple(target_at(t)), vel, t, t), p)
            next_fix += fix_every_s
        sp = ft.step(t, t, DT, est, HOME, p)
        t += DT
    return sp, t


def test_a_target_that_never_moved_keeps_the_vehicle_where_it_is_about_it():
    p = params(FLW_TGT_DST=8.0, FLW_TGT_FA=180.0, FLW_TGT_HT=10.0)
    ft = FollowTarget()
    assert ft.state == FollowState.WAITING
    est = np.array([0.0, -8.0, -5.0])  # 8 m west of the target at the origin
    sp, _ = fly(ft, p, lambda t: (0.0, 0.0, 0.0), 5.0, est)
    assert ft.state == FollowState.FOLLOWING
    np.testing.assert_allclose(sp.pos_ned_m, [0.0, -8.0, -10.0], atol=1e-9)  # where it is, at FLW_TGT_HT
    np.testing.assert_allclose(sp.vel_ned_m_s, 0.0, atol=1e-9)
    assert sp.yaw_rad == pytest.approx(math.pi / 2)  # facing the target: east


@pytest.mark.parametrize("fa_deg,offset", [(180.0, (0.0, -6.0)), (90.0, (-6.0, 0.0)), (0.0, (0.0, 6.0)),
                                           (-90.0, (6.0, 0.0))])
def test_the_follow_angle_counts_clockwise_from_the_targets_course(fa_deg, offset):
    """Target running east at 1 m/s (velocity from its fixes): 180 behind (west), 90 its right (south)."""
    p = params(FLW_TGT_DST=6.0, FLW_TGT_FA=fa_deg, FLW_TGT_HT=9.0, FLW_TGT_RS=0.1)
    ft = FollowTarget()
    sp, t = fly(ft, p, lambda t: (0.0, 1.0 * t, 0.0), 20.0)
    target = sp.target_ned_m
    assert target[1] == pytest.approx(t - DT, abs=0.05)  # dead-reckoned between fixes, on the filtered velocity
    np.testing.assert_allclose(sp.pos_ned_m[:2] - target[:2], offset, atol=0.05)
    np.testing.assert_allclose(sp.vel_ned_m_s, [0.0, 1.0, 0.0], atol=0.02)  # the target's velocity as feed-forward
    assert sp.pos_ned_m[2] == pytest.approx(-9.0)
    to_target = math.atan2(*(target[:2] - sp.pos_ned_m[:2])[::-1])
    assert abs((sp.yaw_rad - to_target + math.pi) % (2 * math.pi) - math.pi) < 1e-6


def test_the_orbit_angle_turns_no_faster_than_flw_tgt_max_vel():
    p = params(FLW_TGT_DST=10.0, FLW_TGT_FA=0.0, FLW_TGT_MAX_VEL=2.0)
    ft = FollowTarget()
    # vehicle due west of a target that then runs north: the goal (in front, north) is 90° round
    vel = (1.0, 0.0, 0.0)
    sp, _ = fly(ft, p, lambda t: (1.0 * t, 0.0, 0.0), 1.0, est=np.array([0.0, -10.0, -8.0]), vel=vel)
    rel = sp.pos_ned_m[:2] - sp.target_ned_m[:2]
    turned = math.atan2(rel[1], rel[0]) - (-math.pi / 2)  # from west (-90°) toward north (0°)
    assert turned == pytest.approx(2.0 / 10.0 * 1.0, abs=0.03)  # 0.2 rad/s for one second
    tangential = sp.vel_ned_m_s[:2] - np.array(vel[:2])
    assert float(np.hypot(*tangential)) == pytest.approx(2.0, abs=1e-6)  # FLW_TGT_MAX_VEL along the circle
    sp, _ = fly(ft, p, lambda t: (1.0 * t, 0.0, 0.0), 10.0, t0=1.0, vel=vel)
    np.testing.assert_allclose(sp.pos_ned_m[:2] - sp.target_ned_m[:2], [10.0, 0.0], atol=1e-6)


def test_without_fresh_fixes_it_holds_and_the_next_fix_restarts_the_estimate():
    p = params(FLW_TGT_RS=0.5)
    ft = FollowTarget()
    assert ft.step(0.0, 0.0, DT, np.zeros(3), HOME, p) is None  # no fix yet: hold
    assert ft.state == FollowState.WAITING
    _, t = fly(ft, p, lambda t: (0.0, 2.0 * t, 0.0), 3.0)
    assert ft.state == FollowState.FOLLOWING
    late = t + TARGET_TIMEOUT_S + 0.1  # wall clock past the timeout
    assert ft.step(late, late, DT, np.zeros(3), HOME, p) is None
    assert ft.state == FollowState.LOST
    ft.add_fix(TargetFix((50.0, 50.0, 0.0), None, late, late), p)  # far from the prediction: taken as it is
    sp = ft.step(late, late, DT, np.zeros(3), HOME, p)
    assert ft.state == FollowState.FOLLOWING
    np.testing.assert_allclose(sp.target_ned_m, [50.0, 50.0, 0.0])


def test_responsiveness_blends_the_prediction_with_each_fix():
    p = params(FLW_TGT_RS=0.25)
    ft = FollowTarget()
    ft.add_fix(TargetFix((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0), p)
    ft.add_fix(TargetFix((4.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1.0, 1.0), p)
    np.testing.assert_allclose(ft.target_now(1.0), [3.0, 0.0, 0.0])  # 0.25·0 + 0.75·4
    p0 = params(FLW_TGT_RS=0.0)
    ft.add_fix(TargetFix((8.0, 1.0, 0.0), (0.0, 0.0, 0.0), 2.0, 2.0), p0)
    np.testing.assert_allclose(ft.target_now(2.0), [8.0, 1.0, 0.0])  # 0: every fix as it is


def test_height_above_home_or_above_the_target():
    ft = FollowTarget()
    ft.add_fix(TargetFix((0.0, 0.0, -30.0), None, 0.0, 0.0), params())
    home = np.array([0.0, 0.0, -2.0])
    sp = ft.step(0.0, 0.0, DT, np.array([0.0, -8.0, -5.0]), home, params(FLW_TGT_HT=12.0, FLW_TGT_ALT_M=0))
    assert sp.pos_ned_m[2] == pytest.approx(-14.0)  # 12 m above home
    sp = ft.step(0.0, 0.0, DT, np.array([0.0, -8.0, -5.0]), home, params(FLW_TGT_HT=12.0, FLW_TGT_ALT_M=2))
    assert sp.pos_ned_m[2] == pytest.approx(-42.0)  # 12 m above the target


def test_mavsdk_finds_the_flw_parameters_with_px4s_types_and_defaults():
    reg = build_registry()
    for name, default in (("FLW_TGT_HT", 8.0), ("FLW_TGT_DST", 8.0), ("FLW_TGT_FA", 180.0), ("FLW_TGT_RS", 0.1),
                          ("FLW_TGT_MAX_VEL", 5.0)):
        assert reg[name] == pytest.approx(default) and reg.definition(name).kind == "float", name
    assert reg["FLW_TGT_ALT_M"] == 0 and reg.definition("FLW_TGT_ALT_M").kind == "int"


# --- the wire: FOLLOW_TARGET decoded, bad input refused with its reason ----------------------------

def _msg(lat=473977420, lon=85455940, alt=500.0, caps=1, vel=(1.0, 2.0, 0.0)):
    return SimpleNamespace(lat=lat, lon=lon, alt=alt, est_capabilities=caps, vel=list(vel))


def test_decoder_refuses_what_a_nan_becomes_in_degE7():
    assert "Follow target: latitude -2147483648 invalid" in decode_follow_target(_msg(lat=-2**31), 0.0)
    assert "Follow target: longitude 2147483647 invalid" in decode_follow_target(_msg(lon=2**31 - 1), 0.0)
    fix = decode_follow_target(_msg(), 3.0)
    assert fix.lat_deg == pytest.approx(47.397742) and fix.received_wall_s == 3.0
    assert fix.vel_ned_m_s is None  # POS only: the velocity is not the sender's estimate
    assert decode_follow_target(_msg(caps=1 | EST_CAP_VEL), 0.0).vel_ned_m_s == (1.0, 2.0, 0.0)
    assert decode_follow_target(_msg(caps=EST_CAP_VEL, vel=(math.nan, 0, 0)), 0.0).vel_ned_m_s is None
    assert math.isnan(decode_follow_target(_msg(alt=math.nan), 0.0).alt_amsl_m)


def test_commander_refuses_a_far_target_or_a_missing_altitude_it_must_track():
    c = Commander(build_registry(), 6)
    assert not c.follow_target(FollowTargetFix(47.0, 8.0, 500.0, None, 0.0)).accepted  # no origin yet
    c.origin = GeoOrigin(47.397742, 8.545594, 488.0)
    far = c.follow_target(FollowTargetFix(48.0, 8.545594, 500.0, None, 0.0))
    assert not far.accepted and "km from home" in far.reason
    assert c.follow_target(FollowTargetFix(47.3978, 8.5456, math.nan, None, 0.0)).accepted
    c.params.set("FLW_TGT_ALT_M", 2)
    no_alt = c.follow_target(FollowTargetFix(47.3978, 8.5456, math.nan, None, 0.0))
    assert not no_alt.accepted and no_alt.reason == "Follow target: no altitude for FLW_TGT_ALT_M 2"
    assert c.set_mode(FlightMode.AUTO_FOLLOW_TARGET).reason == "Follow me refused: not flying"


def test_fixes_bunched_in_time_give_no_velocity_spike():
    """A fast simulation can hand two fixes over one tick apart: the velocity waits for a baseline."""
    p = params(FLW_TGT_RS=0.0)
    ft = FollowTarget()
    ft.add_fix(TargetFix((0.0, 0.0, 0.0), None, 0.0, 0.0), p)
    ft.add_fix(TargetFix((0.0, 0.5, 0.0), None, 0.004, 0.004), p)  # 0.5 m in one 4 ms tick
    assert ft.target_now(0.004)[1] == pytest.approx(0.5) and np.allclose(ft._vel, 0.0)
    ft.add_fix(TargetFix((0.0, 1.0, 0.0), None, 1.0, 1.0), p)
    np.testing.assert_allclose(ft._vel, [0.0, 1.0, 0.0])  # 1 m over the 1 s since the baseline's start
