"""Recorded flights for the viewer: a ``.tlog`` or the autopilot's CSV log, read as far as it goes.

A ``.tlog`` is a run of records, each an 8-byte big-endian UNIX time in µs
and one MAVLink frame (pymavlink's and QGroundControl's format). The reader
walks it record by record and never gives up on a bad one: a record that
does not start with a MAVLink magic byte is searched past (its bytes counted
as foreign), a frame whose CRC fails or whose id the dialect lacks is counted
and skipped, and a file cut short leaves its last partial record, counted.
What was skipped is then named in one line (:attr:`Recording.skipped`).
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from gcs_tools.connect import ToolError  # noqa: E402
from mav6.link.mavlink_io import new_codec  # noqa: E402

TLOG_STAMP_BYTES = 8
V1_MAGIC, V2_MAGIC = 0xFE, 0xFD
CSV_DECIMATE = 10  # the autopilot logs at 250 Hz; the viewer keeps every 10th row (25 Hz)


@dataclass
class Recording:
    path: Path
    items: list = field(default_factory=list)  # pymavlink messages, or CSV rows (dict), in file order
    kind: str = "tlog"
    foreign_bytes: int = 0  # bytes that were not a record
    truncated_bytes: int = 0  # the partial last record
    bad_frames: int = 0  # CRC failures and ids the common dialect lacks
    bad_rows: int = 0

    def skipped(self, not_used: str = "") -> str:
        """What was not played, as a list ('' when nothing)."""
        parts = []
        if self.truncated_bytes:
            parts.append(f"the last {self.truncated_bytes} bytes (a record cut short)")
        if self.foreign_bytes:
            parts.append(f"{self.foreign_bytes} bytes that are not tlog records")
        if self.bad_frames:
            parts.append(f"{self.bad_frames} frames with a bad CRC or an unknown message id")
        if self.bad_rows:
            parts.append(f"{self.bad_rows} unreadable CSV rows")
        if not_used:
            parts.append(f"messages the viewer does not use: {not_used}")
        return "; ".join(parts)


def _frame_length(buf: bytes, i: int) -> int | None:
    """Length of the MAVLink frame starting at ``buf[i]``, or None if no magic byte is there."""
    if i >= len(buf):
        return None
    if buf[i] == V2_MAGIC:
        if i + 3 > len(buf):
            return 10 + 2 + 255  # header cut short: longer than anything left
        signed = len(buf) > i + 2 and buf[i + 2] & 0x01
        return 10 + buf[i + 1] + 2 + (13 if signed else 0)
    if buf[i] == V1_MAGIC:
        if i + 2 > len(buf):
            return 6 + 2 + 255
        return 6 + buf[i + 1] + 2
    return None


def read_tlog(path: Path) -> Recording:
    try:
        buf = path.read_bytes()
    except OSError as e:
        raise ToolError(f"cannot read {path}: {e.strerror}") from None
    rec = Recording(path)
    mav = new_codec(255, 190)
    i, n = 0, len(buf)
    while i < n:
        flen = _frame_length(buf, i + TLOG_STAMP_BYTES)
        if flen is None:
            if i + TLOG_STAMP_BYTES >= n:  # a stamp with no frame after it: the file was cut short
                rec.truncated_bytes += n - i
                break
            j = _resync(buf, i + 1)  # not a record here: find the next place that looks like one
            rec.foreign_bytes += j - i
            i = j
            continue
        end = i + TLOG_STAMP_BYTES + flen
        if end > n:
            rec.truncated_bytes += n - i
            break
        frame = buf[i + TLOG_STAMP_BYTES:end]
        m = _decode(mav, frame)
        if m is None:
            rec.bad_frames += 1
        else:
            rec.items.append(m)
        i = end
    if not rec.items:
        what = rec.skipped()
        raise ToolError(f"{path}: no MAVLink messages to play ({what or 'empty file'}): not a .tlog?")
    return rec


def _resync(buf: bytes, start: int) -> int:
    """The next offset ≥ start where a magic byte follows a stamp and a whole frame fits, else the end."""
    n = len(buf)
    for j in range(start, n - TLOG_STAMP_BYTES):
        flen = _frame_length(buf, j + TLOG_STAMP_BYTES)
        if flen is not None and j + TLOG_STAMP_BYTES + flen <= n:
            nxt = j + TLOG_STAMP_BYTES + flen
            if nxt == n or _frame_length(buf, nxt + TLOG_STAMP_BYTES) is not None:
                return j
    return n


def _decode(mav: mavlink.MAVLink, frame: bytes):
    mav.buf, mav.buf_index = bytearray(), 0
    mav.expected_length = mavlink.HEADER_LEN_V1 + 2
    try:
        m = mav.parse_char(frame)
    except Exception:  # noqa: BLE001 - pymavlink may raise on a crafted frame: count it as bad
        return None
    if m is None or isinstance(m, (mavlink.MAVLink_bad_data, mavlink.MAVLink_unknown)):
        return None
    return m


def read_autopilot_csv(path: Path) -> Recording:
    rec = Recording(path, kind="csv")
    try:
        fh = open(path, newline="")  # noqa: SIM115 - closed below
    except OSError as e:
        raise ToolError(f"cannot read {path}: {e.strerror}") from None
    with fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if not header or "sp_x_m" not in header or "phase" not in header:
            raise ToolError(f"{path}: not the autopilot's --log CSV (no time_s, sp_x_m, phase columns)")
        for k, row in enumerate(reader):
            try:
                vals = [float(v) for v in row]
            except ValueError:
                rec.bad_rows += 1
                continue
            if len(vals) != len(header):
                rec.bad_rows += 1  # a line cut short (a log still being written, or truncated)
                continue
            if k % CSV_DECIMATE == 0:
                rec.items.append(dict(zip(header, vals, strict=True)))
    if not rec.items:
        raise ToolError(f"{path}: no rows to play")
    return rec


def read_recording(path: str | Path) -> Recording:
    p = Path(path)
    if not p.exists():
        raise ToolError(f"{p}: no such file")
    if p.suffix == ".csv":
        return read_autopilot_csv(p)
    return read_tlog(p)
