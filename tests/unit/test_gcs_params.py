"""The parameter protocol of GcsLink over real UDP, and the PX4 parameters clients read."""

from __future__ import annotations

import math
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.gcs.fake import FakeVehicle
from autopilot.gcs.px4_params import GCS_PX4_PARAMS
from autopilot.gcs.testing import LinkHarness
from autopilot.params import ParamRegistry

M = mavlink

# What QGroundControl's PX4 plugin and MAVSDK read (see px4_params.py's docstring for where).
CLIENT_READS = (
    "SYS_AUTOSTART", "SYS_HITL", "CAL_GYRO0_ID", "CAL_ACC0_ID", "CAL_MAG0_ID", "CAL_MAG1_ID", "CAL_MAG2_ID",
    "SYS_HAS_MAG", "COM_RC_IN_MODE", "RC_MAP_ROLL", "RC_MAP_PITCH", "RC_MAP_YAW", "RC_MAP_THROTTLE",
    "BAT1_SOURCE", "BAT1_V_CHARGED", "BAT1_V_EMPTY", "BAT1_N_CELLS", "RTL_RETURN_ALT", "RTL_DESCEND_ALT",
    "RTL_LAND_DELAY", "COM_RC_LOSS_T", "COM_LOW_BAT_ACT", "NAV_RCL_ACT", "NAV_DLL_ACT", "MPC_XY_VEL_MAX",
    "MIS_TAKEOFF_ALT", "MPC_XY_CRUISE", "SYS_FAILURE_EN",
)


@pytest.fixture
def h():
    harness = LinkHarness()
    yield harness
    harness.close()


def int_wire(v: int) -> float:
    return struct.unpack("<f", struct.pack("<i", v))[0]


def wire_int(f: float) -> int:
    return struct.unpack("<i", struct.pack("<f", f))[0]


def test_px4_params_declared_and_honest():
    reg = ParamRegistry(GCS_PX4_PARAMS)
    for name in CLIENT_READS:
        assert name in reg, name
    assert reg["SYS_AUTOSTART"] != 0  # QGC: airframe set up
    assert all(reg[n] != 0 for n in ("CAL_GYRO0_ID", "CAL_ACC0_ID", "CAL_MAG0_ID"))  # QGC: sensors ready
    assert reg["COM_RC_IN_MODE"] == 3  # PX4's default: the first stick source (RC override or MANUAL_CONTROL) kept
    assert all(reg[n] != 0 for n in ("RC_MAP_ROLL", "RC_MAP_PITCH", "RC_MAP_YAW", "RC_MAP_THROTTLE"))  # QGC: set up
    assert reg["MAV_TYPE"] == M.MAV_TYPE_HEXAROTOR
    assert reg["SYS_FAILURE_EN"] == 0  # failure injection off unless asked for
    # the distance/height fence is honoured (autopilot.failsafe) but off until a limit is set; fence
    # *items* are honoured too (autopilot.geofence) and are off until uploaded
    assert reg["GF_MAX_HOR_DIST"] == 0 and reg["GF_MAX_VER_DIST"] == 0


def test_param_request_list_every_index_once(h):
    n = len(h.vehicle.params)
    h.mav.param_request_list_send(1, 1)
    seen: dict[int, str] = {}
    while len(seen) < n:
        m = h.wait("PARAM_VALUE", timeout_s=3.0)
        assert m is not None, f"only {len(seen)} of {n} parameters arrived"
        assert m.param_count == n
        assert m.param_index not in seen, f"index {m.param_index} twice"
        seen[m.param_index] = m.param_id
    assert h.wait("PARAM_VALUE", timeout_s=0.3) is None  # and nothing more
    assert sorted(seen) == list(range(n))
    assert [seen[i] for i in range(n)] == list(h.vehicle.params)


def test_request_read_by_name_and_index(h):
    reg = h.vehicle.params
    h.mav.param_request_read_send(1, 1, b"MPC_XY_CRUISE", -1)
    m = h.wait("PARAM_VALUE")
    assert m.param_id == "MPC_XY_CRUISE" and m.param_type == M.MAV_PARAM_TYPE_REAL32
    assert m.param_value == pytest.approx(reg["MPC_XY_CRUISE"]) and m.param_index == reg.index("MPC_XY_CRUISE")
    idx = reg.index("SYS_AUTOSTART")
    h.mav.param_request_read_send(1, 1, b"", idx)
    m = h.wait("PARAM_VALUE")
    assert m.param_id == "SYS_AUTOSTART" and m.param_type == M.MAV_PARAM_TYPE_INT32
    assert wire_int(m.param_value) == 11001  # bytewise
    h.mav.param_request_read_send(1, 1, b"NO_SUCH_PARAM", -1)
    h.mav.param_request_read_send(1, 1, b"", 10_000)
    assert h.wait("PARAM_VALUE", timeout_s=0.3) is None


@pytest.mark.parametrize("value", [0, 1, -1, 99999, -100000, 21196])
def test_int32_bytewise_roundtrip(h, value):
    h.mav.param_set_send(1, 1, b"TST_INT", int_wire(value), M.MAV_PARAM_TYPE_INT32)
    m = h.wait("PARAM_VALUE", lambda m: m.param_id == "TST_INT")
    assert m is not None and m.param_type == M.MAV_PARAM_TYPE_INT32
    assert wire_int(m.param_value) == value
    assert h.vehicle.params["TST_INT"] == value
    assert h.vehicle.log.named("on_param_changed") == ([] if value == 7 else [("TST_INT",)])


def test_float_set_and_echo(h):
    h.mav.param_set_send(1, 1, b"TST_FLOAT", 2.25, M.MAV_PARAM_TYPE_REAL32)
    m = h.wait("PARAM_VALUE", lambda m: m.param_id == "TST_FLOAT")
    assert m.param_value == 2.25 and h.vehicle.params["TST_FLOAT"] == 2.25


@pytest.mark.parametrize("wire,ptype,why", [
    (11.0, M.MAV_PARAM_TYPE_REAL32, "range"),  # out of range
    (math.nan, M.MAV_PARAM_TYPE_REAL32, "NaN"),
    (int_wire(2), M.MAV_PARAM_TYPE_INT32, "type"),  # an int for a float parameter
])
def test_refused_set_echoes_old_value(h, wire, ptype, why):
    h.mav.param_set_send(1, 1, b"TST_FLOAT", wire, ptype)
    m = h.wait("PARAM_VALUE", lambda m: m.param_id == "TST_FLOAT")
    assert m is not None and m.param_value == 1.5, why
    assert h.vehicle.params["TST_FLOAT"] == 1.5
    assert h.wait("STATUSTEXT") is not None
    assert h.vehicle.log.named("on_param_changed") == []


def test_refused_int_out_of_range(h):
    h.mav.param_set_send(1, 1, b"TST_INT", int_wire(100001), M.MAV_PARAM_TYPE_INT32)
    m = h.wait("PARAM_VALUE", lambda m: m.param_id == "TST_INT")
    assert wire_int(m.param_value) == 7


def test_unknown_name_ignored(h):
    n = len(h.vehicle.params)
    h.mav.param_set_send(1, 1, b"NOT_A_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32)
    st = h.wait("STATUSTEXT")
    assert st is not None and "NOT_A_PARAM" in st.text
    assert h.wait("PARAM_VALUE", timeout_s=0.3) is None
    assert len(h.vehicle.params) == n and "NOT_A_PARAM" not in h.vehicle.params


def test_set_for_other_system_ignored(h):
    h.mav.param_set_send(2, 1, b"TST_FLOAT", 2.0, M.MAV_PARAM_TYPE_REAL32)
    h.mav.param_request_read_send(1, 1, b"TST_FLOAT", -1)
    m = h.wait("PARAM_VALUE")
    assert m.param_value == 1.5


def test_sixteen_char_name(h):
    v = FakeVehicle()
    assert v is not None
    # a 16-character name has no NUL terminator on the wire
    from autopilot.gcs.params_protocol import param_id_text

    assert param_id_text(b"ABCDEFGHIJKLMNOP") == "ABCDEFGHIJKLMNOP"
    assert param_id_text(b"MPC_XY_CRUISE\0\0\0") == "MPC_XY_CRUISE"
