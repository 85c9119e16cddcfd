"""Recording a link: a ``.tlog`` (every message, both ways) and a CSV of chosen fields.

The ``.tlog`` is pymavlink's telemetry log, the one QGroundControl and
MAVProxy write and replay: per message an 8-byte big-endian timestamp
(µs since 1970, wall clock) and the raw MAVLink frame
(``mavutil.mavlink_connection("flight.tlog")`` reads it back).

The CSV has one row per recorded message of the chosen types, with every
chosen field carried forward from its last message (as MAVProxy's
``mavlogdump.py --format csv``), so each row is the whole known state:
``wall_s`` (since the recording began), ``time_s`` (the vehicle's clock,
from ``time_boot_ms``: simulated seconds in the SITL), ``msg`` (what the
row updates), then ``TYPE.field`` columns. ``NAMED_VALUE_INT.PHASE``
picks one named value.
"""

from __future__ import annotations

import csv
import struct
import time
from collections.abc import Sequence
from pathlib import Path

from gcs_tools.connect import M, ToolError

DEFAULT_CSV_MESSAGES = ("LOCAL_POSITION_NED", "ATTITUDE", "NAMED_VALUE_INT.PHASE", "HEARTBEAT")


def _message_class(type_: str):
    cls = getattr(M, f"MAVLink_{type_.lower()}_message", None)
    if cls is None:
        raise ToolError(f"{type_} is not a MAVLink message name (try ATTITUDE, LOCAL_POSITION_NED, …)")
    return cls


class Recorder:
    """Writes a ``.tlog`` and/or a CSV; either path may be None."""

    def __init__(self, tlog: str | Path | None = None, csv_path: str | Path | None = None,
                 messages: Sequence[str] = DEFAULT_CSV_MESSAGES) -> None:
        self.tlog_path = Path(tlog) if tlog else None
        self.csv_path = Path(csv_path) if csv_path else None
        self._t0 = time.time()
        self._time_s = 0.0
        self.count = 0
        self._tlog = None
        self._csv_fh = None
        self._columns: list[str] = []
        self._types: dict[str, list[str]] = {}  # type → its fields (NAMED_VALUE_*: names)
        for spec in messages:
            type_, _, name = spec.strip().upper().partition(".")
            cls = _message_class(type_)
            if type_ in ("NAMED_VALUE_INT", "NAMED_VALUE_FLOAT"):
                if not name:
                    raise ToolError(f"{type_} needs a name: {type_}.PHASE")
                self._types.setdefault(type_, []).append(name)
                self._columns.append(f"{type_}.{name}")
            else:
                fields = [f for f in cls.fieldnames if f not in ("time_boot_ms", "time_usec")]
                self._types[type_] = fields
                self._columns += [f"{type_}.{f}" for f in fields]
        self._row: dict[str, object] = {c: "" for c in self._columns}
        try:
            if self.tlog_path is not None:
                self._tlog = open(self.tlog_path, "wb")  # noqa: SIM115 - open for the recording
            if self.csv_path is not None:
                self._csv_fh = open(self.csv_path, "w", newline="")  # noqa: SIM115
                self._csv = csv.writer(self._csv_fh)
                self._csv.writerow(["wall_s", "time_s", "msg"] + self._columns)
        except OSError as e:
            self.close()
            raise ToolError(f"cannot write {e.filename}: {e.strerror}") from None

    def record(self, msg, sent: bool = False) -> None:
        if self._tlog is not None:
            usec = int(time.time() * 1e6) & ~3
            self._tlog.write(struct.pack(">Q", usec) + msg.get_msgbuf())
        self.count += 1
        if sent or self._csv_fh is None:
            return
        tb = getattr(msg, "time_boot_ms", None)
        if tb is not None:
            self._time_s = tb / 1000.0
        t = msg.get_type()
        fields = self._types.get(t)
        if fields is None:
            return
        if t in ("NAMED_VALUE_INT", "NAMED_VALUE_FLOAT"):
            if msg.name not in fields:
                return
            self._row[f"{t}.{msg.name}"] = msg.value
            label = f"{t}.{msg.name}"
        else:
            for f in fields:
                v = getattr(msg, f)
                self._row[f"{t}.{f}"] = v if not isinstance(v, (bytes, list)) else str(v)
            label = t
        self._csv.writerow([f"{time.time() - self._t0:.3f}", f"{self._time_s:.3f}", label]
                           + [self._row[c] for c in self._columns])

    def close(self) -> None:
        for fh in (self._tlog, self._csv_fh):
            if fh is not None:
                fh.close()
        self._tlog = self._csv_fh = None


__all__ = ["DEFAULT_CSV_MESSAGES", "Recorder"]
