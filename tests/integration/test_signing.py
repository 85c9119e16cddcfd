"""MAVLink 2 signing on the ground-station link, end to end (README "Signing").

The real stack with ``--signing-key``; one pymavlink ground station on the
GCS port, first without the key (it reads the signed HEARTBEAT but its
commands and parameter sets are dropped, with a STATUSTEXT), then with a
wrong key (the same), then with the key (``setup_signing``): arm → ACCEPTED,
PARAM_SET applies.
"""

from __future__ import annotations

import time

from pymavlink import mavutil

from tests.integration.harness import Stack

M = mavutil.mavlink
KEY = bytes(range(1, 33))
PARAM = "MPC_XY_CRUISE"


def collect(stack: Stack, seconds: float, each=None) -> list:
    out, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        if each is not None:
            each()
        m = stack.pump(0.05)
        if m is not None:
            out.append(m)
    return out


def test_signed_link_refuses_keyless_commands_and_accepts_signed_ones(tmp_path):
    key_file = tmp_path / "signing.key"
    key_file.write_text(KEY.hex() + "\n")
    # (a bound: the SITL flat out, the test's ~10 s of wall clock are 100-200 simulated seconds, and a wait
    # ends at once when the SITL has exited; 120 s was too short once the stack got faster, 2026-12-25)
    stack = Stack(tmp_path, logs=False, autopilot_args=("--signing-key", str(key_file)), duration_s=900.0)
    try:
        hb = stack.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, timeout_s=30.0)
        assert hb._header.incompat_flags & M.MAVLINK_IFLAG_SIGNED  # signed, and readable without the key
        assert hb.type == M.MAV_TYPE_HEXAROTOR

        for wrong_key in (None, bytes(32)):  # no key, then a wrong key
            if wrong_key is not None:
                # sign with a wrong key; read the vehicle's frames all the same (their signature fails here)
                stack.master.setup_signing(wrong_key, sign_outgoing=True, allow_unsigned_callback=lambda *_: True)
            stack.master.mav.param_set_send(1, 1, PARAM.encode(), 7.5, M.MAV_PARAM_TYPE_REAL32)

            def arm():
                stack.master.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)

            seen = collect(stack, 4.0, each=arm)
            assert not [m for m in seen if m.get_type() in ("COMMAND_ACK", "PARAM_VALUE")]
            assert not [m for m in seen if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
                        and m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED]
            texts = [m.text for m in seen if m.get_type() == "STATUSTEXT"]
            assert any("unsigned message refused" in t.lower() for t in texts), texts

        # a read-only parameter request is taken unsigned, and shows the set above was not applied
        stack.master.mav.signing.sign_outgoing = False
        stack.master.mav.signing.secret_key = None
        stack.master.mav.param_request_read_send(1, 1, PARAM.encode(), -1)
        assert stack.wait("PARAM_VALUE", lambda m: m.param_id == PARAM).param_value != 7.5

        stack.master.setup_signing(KEY, sign_outgoing=True)
        sig = stack.master.mav.signing
        good0, bad0 = sig.goodsig_count, sig.badsig_count
        assert stack.set_param(PARAM, 7.5) == 7.5
        stack.arm_when_ready()  # COMMAND_ACK ACCEPTED, signed both ways
        stack.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1 and m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert sig.goodsig_count > good0 and sig.badsig_count == bad0  # the vehicle's frames check out
    finally:
        sitl_err, ap_err = stack.close()
    assert "Traceback" not in sitl_err + ap_err, (sitl_err, ap_err)
