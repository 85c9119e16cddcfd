"""The viewer's model and its recordings: phases as the page lists them, and ``.tlog`` files read as
far as they go (cut short, with foreign bytes, with frames of another dialect), naming what was skipped."""

from __future__ import annotations

import os
import struct
import subprocess
import sys

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from gcs_tools.connect import ToolError  # noqa: E402
from gcs_tools.view.replay import read_recording  # noqa: E402
from gcs_tools.view.state import FlightState  # noqa: E402
from tests.support import ROOT  # noqa: E402


def _frames(n_s: int = 10) -> list[bytes]:
    """A small recorded flight from system 1, component 1: it climbs, phases 1 → 3 → 4."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = [mavlink.MAVLink_heartbeat_message(13, 12, 1 | 128, 6 << 16, 4, 3).pack(mav)]
    phase = 0
    for k in range(n_s * 4):
        t_ms = k * 250
        out.append(mav.local_position_ned_encode(t_ms, 0.1 * k, 0.2 * k, -0.5 * k, 0, 0, 0).pack(mav))
        out.append(mav.attitude_encode(t_ms, 0.01, -0.02, 0.0, 0, 0, 0).pack(mav))
        p = 1 if k >= 4 else 0
        p = 3 if k >= 16 else p
        p = 4 if k >= 28 else p
        if p != phase:
            out.append(mav.named_value_int_encode(t_ms, b"PHASE", p).pack(mav))
            phase = p
    out.append(mav.statustext_encode(6, b"Table I phase 4: pitch/x").pack(mav))
    return out


def _tlog(frames: list[bytes]) -> bytes:
    return b"".join(struct.pack(">Q", 1_767_225_600_000_000 + i * 1000) + f for i, f in enumerate(frames))


def _play(path) -> FlightState:
    rec = read_recording(path)
    st = FlightState()
    for m in rec.items:
        st.ingest(m)
    return st, rec


def test_a_whole_tlog_plays_with_nothing_skipped(tmp_path):
    p = tmp_path / "flight.tlog"
    p.write_bytes(_tlog(_frames()))
    st, rec = _play(p)
    assert rec.skipped() == "" and not st.skipped
    assert [ph for _, ph in st.phase_changes] == [1, 3, 4]
    assert sorted(st.begun) == [1, 2, 3, 4] and st.begun[2] == st.begun[3] == 4.0  # 2 began with 3
    assert st.est_pos == pytest.approx((3.9, 7.8, -19.5)) and st.armed and st.mode == "OFFBOARD"


def test_a_cut_short_tlog_plays_up_to_the_cut_and_says_how_much_was_lost(tmp_path):
    data = _tlog(_frames())
    p = tmp_path / "cut.tlog"
    p.write_bytes(data[:-7])  # inside the last record
    st, rec = _play(p)
    last_len = len(_frames()[-1]) + 8
    assert rec.truncated_bytes == last_len - 7
    assert f"the last {last_len - 7} bytes (a record cut short)" in rec.skipped()
    assert [ph for _, ph in st.phase_changes] == [1, 3, 4]  # everything before the cut


def test_a_foreign_tlog_plays_what_it_can_and_names_the_rest(tmp_path):
    frames = _frames()
    other = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    vfr = other.vfr_hud_encode(1.0, 1.0, 0, 50, 2.0, 0.0).pack(other)  # a message the viewer has no use for
    unknown = bytearray(other.attitude_encode(0, 0, 0, 0, 0, 0, 0).pack(other))
    unknown[7:10] = (11000).to_bytes(3, "little")  # an id common.xml lacks (another dialect's)
    bad_crc = bytearray(frames[5])
    bad_crc[-1] ^= 0xFF
    mixed = frames[:10] + [vfr, bytes(unknown), bytes(bad_crc)] + frames[10:]
    data = _tlog(mixed)
    junk = b"not a tlog record at all"
    cut = len(_tlog(mixed[:20]))
    p = tmp_path / "foreign.tlog"
    p.write_bytes(data[:cut] + junk + data[cut:])
    st, rec = _play(p)
    text = rec.skipped(st.skipped_summary())
    assert rec.foreign_bytes == len(junk) and f"{len(junk)} bytes that are not tlog records" in text
    assert rec.bad_frames == 2 and "2 frames with a bad CRC or an unknown message id" in text
    assert "1 VFR_HUD" in text
    assert [ph for _, ph in st.phase_changes] == [1, 3, 4]


def test_a_file_that_is_no_tlog_at_all_fails_in_one_sentence(tmp_path):
    p = tmp_path / "photo.tlog"
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4)
    with pytest.raises(ToolError, match="no MAVLink messages to play"):
        read_recording(p)


def test_the_autopilot_csv_log_plays_with_its_cut_last_line_counted(tmp_path):
    from autopilot.flight_log import COLUMNS

    cols = COLUMNS + [f"cmd{i + 1}" for i in range(6)]
    rows = []
    for k in range(500):
        r = dict.fromkeys(cols, 0.0)
        r.update(time_s=k * 0.004, z_m=-0.01 * k, armed=1.0, phase=1.0 if k > 100 else 0.0, sp_z_m=-30.0)
        rows.append(",".join(repr(r[c]) for c in cols))
    p = tmp_path / "autopilot.csv"
    p.write_text(",".join(cols) + "\n" + "\n".join(rows) + "\n" + rows[-1][:10] + "\n")
    rec = read_recording(p)
    assert rec.bad_rows == 1 and "1 unreadable CSV rows" in rec.skipped()
    st = FlightState()
    for r in rec.items:
        st.ingest_csv_row(r)
    assert st.phase_changes == [(0.44, 1)] and st.sp_pos == (0.0, 0.0, -30.0)


def test_gcs_tools_view_names_what_a_replay_skipped(tmp_path):
    """The command itself: one line for what it plays, one for what it skipped, then the page (stopped)."""
    p = tmp_path / "cut.tlog"
    p.write_bytes(_tlog(_frames())[:-7])
    proc = subprocess.Popen([sys.executable, "-m", "gcs_tools", "view", str(p), "--port", "0"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = [proc.stdout.readline() for _ in range(3)]
    finally:
        proc.send_signal(2)
        proc.communicate(timeout=30)
    assert "playing" in lines[0] and "t = 0.0 to 9.8 s" in lines[0], lines
    assert "skipped the last" in lines[1] and "(a record cut short)" in lines[1], lines
    assert lines[2].startswith("view: http://127.0.0.1:"), lines


def test_mission_items_and_truth_land_in_the_autopilots_local_frame():
    """HOME_POSITION says where the autopilot's local frame starts; a waypoint (global, altitude above
    home) and the SITL's truth (its own home frame, GPS_GLOBAL_ORIGIN) are both drawn in that frame."""
    from mav6.geo import GeoOrigin, ned_to_lla

    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    sitl = mavlink.MAVLink(None, srcSystem=1, srcComponent=200)
    origin = GeoOrigin(47.397742, 8.545594, 488.0)  # the autopilot's local origin
    home_ned = (1.0, -2.0, -0.5)  # home, in that frame
    lat, lon, alt = ned_to_lla(origin, home_ned)
    sitl_home_ned = (3.0, 4.0, 0.0)  # the SITL's home frame starts here, in the autopilot's frame
    s_lat, s_lon, s_alt = ned_to_lla(origin, sitl_home_ned)
    wp_ned = (10.0, 5.0, -20.5)  # 20 m above home
    w_lat, w_lon, _ = ned_to_lla(origin, wp_ned)
    st = FlightState()
    msgs = [
        ap.home_position_encode(int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)),
                                int(round(float(alt) * 1000)), *home_ned, [1, 0, 0, 0], 0, 0, 0),
        ap.mission_count_encode(255, 190, 1, 0),
        ap.mission_item_int_encode(255, 190, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, 0, 1, 0, 0, 0, 0,
                                   int(round(float(w_lat) * 1e7)), int(round(float(w_lon) * 1e7)), 20.0, 0),
        sitl.gps_global_origin_encode(int(round(float(s_lat) * 1e7)), int(round(float(s_lon) * 1e7)),
                                      int(round(float(s_alt) * 1000)), 0),
        sitl.local_position_ned_encode(1000, 1.0, 1.0, -5.0, 0, 0, 0),
    ]
    for k, m in enumerate(msgs):
        m.pack(ap if k < 3 else sitl)  # gives the message its header (source ids) as a received one has
        assert st.ingest(m), m
    assert st.missing_mission_items() == []
    assert st.mission[0][0] == 16 and st.mission[0][1] == pytest.approx(wp_ned, abs=0.05)
    assert st.truth_pos == pytest.approx((4.0, 5.0, -5.0), abs=0.05)
