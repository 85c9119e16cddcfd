"""The cockpit's pure parts (gcs_tools.pilot): spring-centred sticks, the messages it sends,
and the gamepad options. No network, no screen."""

from __future__ import annotations

import os
import subprocess
import sys

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from autopilot.gcs.interface import FlightMode  # noqa: E402
from autopilot.rc import AxisMode, RcInput, manual_control_channels  # noqa: E402
from gcs_tools.connect import ToolError  # noqa: E402
from gcs_tools.pilot import (  # noqa: E402
    KEY_HOLD_S,
    STICK_RETURN_S,
    SpringStick,
    StickState,
    encode_manual_control,
    encode_rc_override,
    parse_axes,
)
from tests.support import ROOT  # noqa: E402

MAV = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)


def test_a_stick_holds_while_the_key_repeats_and_springs_back_within_a_second():
    s = SpringStick()
    s.press(0.5, 10.0)
    assert s.value(10.0 + KEY_HOLD_S) == 0.5  # held through the terminal's first auto-repeat delay
    s.press(0.5, 10.5)  # a repeat
    assert s.value(10.5 + KEY_HOLD_S + STICK_RETURN_S / 2) == pytest.approx(0.25)  # half way back
    assert s.value(10.5 + KEY_HOLD_S + STICK_RETURN_S) == 0.0
    assert KEY_HOLD_S + STICK_RETURN_S <= 1.0  # the stated return time
    s.press(7.0, 20.0)
    assert s.value(20.0) == 1.0  # never beyond full deflection


def roundtrip(msg):
    return MAV.decode(bytearray(msg.pack(MAV)))


def test_manual_control_as_the_autopilot_reads_it():
    st = StickState(roll=0.5, pitch=-1.0, throttle=0.2, yaw=0.25, switches=["manual", None, "semi", "auto"])
    m = roundtrip(encode_manual_control(MAV, 1, st))
    assert (m.target, m.x, m.y, m.z, m.r) == (1, -1000, 500, 600, 250)
    assert m.enabled_extensions == 0b0011_0100  # aux1, aux3, aux4 set; aux2 (yaw) released
    rc = RcInput()
    rc.update(manual_control_channels(m.x, m.y, m.z, m.r, m.enabled_extensions,
                                      (m.aux1, m.aux2, m.aux3, m.aux4, m.aux5, m.aux6)), 0.0, 0.0)
    assert rc.axis_modes(FlightMode.AUTO_LOITER) == (AxisMode.MANUAL, AxisMode.AUTO, AxisMode.SEMI, AxisMode.AUTO)
    s = rc.sticks(0.0)
    assert (s.roll, s.pitch, s.yaw, s.throttle_centred) == pytest.approx((0.5, -1.0, 0.25, 0.2))


def test_rc_override_and_its_release():
    st = StickState(roll=1.0, throttle=-0.5, switches=[None, "manual", None, None])
    m = roundtrip(encode_rc_override(MAV, 1, 1, st))
    assert [m.chan1_raw, m.chan2_raw, m.chan3_raw, m.chan4_raw] == [2000, 1500, 1250, 1500]
    assert [m.chan5_raw, m.chan6_raw, m.chan7_raw, m.chan8_raw] == [0, 2000, 0, 0]  # 0 = released
    assert m.chan9_raw == 0xFFFF  # 9-18 left alone
    off = roundtrip(encode_rc_override(MAV, 1, 1, None))
    assert [getattr(off, f"chan{i}_raw") for i in range(1, 9)] == [0] * 8


def test_gamepad_axes_option():
    assert parse_axes("3,-4,-1,0") == [(3, 1.0), (4, -1.0), (1, -1.0), (0, 1.0)]
    for bad in ("1,2,3", "a,b,c,d", "1,2,3,4,5"):
        with pytest.raises(ToolError):
            parse_axes(bad)


def run_pilot(*args: str):
    env = dict(os.environ, SDL_JOYSTICK_DEVICE="", SDL_VIDEODRIVER="dummy", SDL_AUDIODRIVER="dummy")
    return subprocess.run([sys.executable, "-m", "gcs_tools", "pilot", *args], capture_output=True, text=True,
                          timeout=60, cwd=ROOT, env=env)


@pytest.mark.parametrize("args, error", [
    (("--gamepad", "-i", "77"), "no gamepad 0 found"),  # pygame is there (the test extra), no pad is
    (("--gamepad", "--gamepad-axes", "1,2"), "--gamepad-axes takes four axis numbers"),
    (("-i", "77", "--timeout", "0.5"), "no heartbeat on udpin:0.0.0.0:14627 within 0.5 s"),
    (("--rate", "500"), "--rate must be between 5 and 100 Hz"),
])
def test_bad_starts_fail_in_one_sentence(args, error):
    r = run_pilot(*args)
    assert r.returncode == 1
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert lines == [f"gcs_tools: error: {lines[0].removeprefix('gcs_tools: error: ')}"], r.stderr
    assert error in lines[0] and "Traceback" not in r.stderr


def test_a_long_statustext_arrives_joined():
    from gcs_tools.connect import Vehicle

    v = Vehicle.__new__(Vehicle)  # no connection: only the joining
    v._chunks = {}
    text = "Axes alt manual, yaw manual, roll/y manual, pitch/x manual"
    chunks = [text[:50], text[50:]]
    got = [v._join_statustext(MAV.statustext_encode(6, c.encode(), 7, i)) for i, c in enumerate(chunks)]
    assert got == [None, text]
    assert v._join_statustext(MAV.statustext_encode(6, b"Mode Hold", 0, 0)) == "Mode Hold"


def test_the_screen_hands_each_key_to_the_link_and_q_closes():
    import asyncio

    from gcs_tools.pilot import Snapshot, make_app

    class FakeLink:
        def __init__(self) -> None:
            self.keys: list[str] = []

        def press(self, key: str) -> bool:
            self.keys.append(key)
            return True

        def snapshot(self) -> Snapshot:
            return Snapshot(connected=True, mode="POSCTL", armed=True, phase=4, axmode=0b01010101,
                            texts=["   1.0 s  Mode Position"])

    link = FakeLink()
    app = make_app(link, "fake")

    async def drive():
        async with app.run_test(size=(110, 34)) as pilot:
            for k in ("right", "shift+right", "w", "W", "1", "0", "t"):
                await pilot.press(k)
            await pilot.pause(0.15)  # one redraw of the panel
            text = str(app.query_one("#panel").render())
            await pilot.press("q")
        return text

    text = asyncio.run(drive())
    assert link.keys == ["right", "shift+right", "w", "W", "1", "0", "t"]
    assert "mode POSCTL" in text and "Table I phase 4 pitch/x" in text and "semi" in text
    assert app.return_code in (0, None)


def test_gamepad_axes_are_read_mapped_and_inverted():
    from gcs_tools.pilot import Gamepad

    class FakePygame:
        class event:
            @staticmethod
            def pump() -> None:
                pass

    class FakeStick:  # an Xbox-style pad under Linux: left x 0, left y 1, right x 3, right y 4 (y down)
        axes = {0: 0.25, 1: -0.5, 3: 1.0, 4: -1.0}

        def get_axis(self, i: int) -> float:
            return self.axes.get(i, 0.0)

    pad = Gamepad.__new__(Gamepad)  # no SDL: the mapping only
    pad._pygame, pad.js, pad.map = FakePygame, FakeStick(), parse_axes("3,-4,-1,0")
    # right stick full right and pushed forward; left stick half up (throttle) and a little right (yaw)
    assert pad.read() == (1.0, 1.0, 0.5, 0.25)


class FakeVehicle:
    """What CockpitLink uses of gcs_tools.connect.Vehicle; pump() blocks like a quiet link."""

    def __init__(self) -> None:
        from gcs_tools.connect import VehicleState

        self.master = type("Master", (), {"mav": MAV})()
        self.target_system, self.target_component = 1, 1
        self.state = VehicleState(mode="LOITER")
        self.time_s = 0.0
        self.sent: list[tuple[float, object]] = []
        self.on_statustext = None

    def add_handler(self, fn) -> None:
        pass

    def send(self, msg) -> None:
        import time

        self.sent.append((time.monotonic(), msg))

    def pump(self, timeout_s: float = 0.05):
        import time

        time.sleep(timeout_s)


def test_sticks_go_out_at_a_steady_rate_from_their_own_thread_and_rc_quits_with_a_release():
    import time

    from gcs_tools.pilot import CockpitLink

    v = FakeVehicle()
    link = CockpitLink(v, "rc", rate_hz=25.0)
    link.start()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.0:  # the measuring window: no screen runs, the sticks still flow
        time.sleep(0.05)
    n = sum(1 for t, _ in v.sent if t - t0 <= 1.0)
    link.close()
    assert 15 <= n <= 27, n  # 25 Hz (loosely: a loaded machine delays a thread)
    last = v.sent[-1][1]
    assert last.get_type() == "RC_CHANNELS_OVERRIDE"
    assert [getattr(last, f"chan{i}_raw") for i in range(1, 9)] == [0] * 8  # quitting released every channel
