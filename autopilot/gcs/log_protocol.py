"""The MAVLink log protocol over the per-flight ULog folder (``autopilot.ulog.LogStore``), as PX4 serves it.

LOG_REQUEST_LIST → one LOG_ENTRY per log in [start, end] (ids 0..n-1, oldest
first; with no logs one LOG_ENTRY with num_logs = 0). LOG_REQUEST_DATA →
LOG_DATA chunks of 90 bytes from ``ofs`` for ``count`` bytes (0xFFFFFFFF: to the
end), paced per tick; a request at or past the end gets one LOG_DATA with
count 0 (end of file). LOG_REQUEST_END stops a transfer; LOG_ERASE deletes
every finished log. A log id that does not exist is answered by a STATUSTEXT
naming it, and nothing is sent.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from autopilot.gcs.interface import Severity
from autopilot.gcs.transport import Address
from autopilot.ulog import LogStore

M = mavlink
CHUNK = 90  # LOG_DATA.data
CHUNKS_PER_TICK = 20  # pacing: ~1.8 kB per link tick


class LogServer:
    def __init__(self, mav: mavlink.MAVLink, store: LogStore | None,
                 send: Callable[[mavlink.MAVLink_message, Address | None], None],
                 statustext: Callable[[Severity, str], None], armed: Callable[[], bool]) -> None:
        self._mav, self._store, self._send, self._statustext, self._armed = mav, store, send, statustext, armed
        self._xfer: tuple[int, Path, int, int, Address] | None = None  # id, path, next offset, end, client

    def _files(self) -> list[Path]:
        return self._store.files() if self._store is not None else []

    def handle_request_list(self, msg, sender: Address) -> None:
        files = self._files()
        n = len(files)
        if n == 0:
            self._send(self._mav.log_entry_encode(0, 0, 0, 0, 0), sender)
            return
        last = min(msg.end, n - 1)
        for i in range(min(msg.start, n), last + 1):
            st = files[i].stat()
            self._send(self._mav.log_entry_encode(i, n, n - 1, int(st.st_mtime), st.st_size), sender)

    def handle_request_data(self, msg, sender: Address) -> None:
        files = self._files()
        if not 0 <= msg.id < len(files):
            self._statustext(Severity.WARNING, f"Log {msg.id} does not exist ({len(files)} logs)")
            return
        path = files[msg.id]
        size = path.stat().st_size
        if msg.ofs >= size:
            self._send(self._mav.log_data_encode(msg.id, msg.ofs, 0, [0] * CHUNK), sender)
            self._xfer = None
            return
        end = size if msg.count == 0xFFFFFFFF else min(size, msg.ofs + msg.count)
        self._xfer = (msg.id, path, msg.ofs, end, sender)

    def handle_request_end(self, msg, sender: Address) -> None:
        self._xfer = None

    def handle_erase(self, msg, sender: Address) -> None:
        if self._store is None:
            return
        if self._armed():
            self._statustext(Severity.WARNING, "Log erase refused: armed (a log is being written)")
            return
        self._xfer = None
        self._store.erase()

    @property
    def busy(self) -> bool:
        """A log is being sent (paced by :meth:`tick`)."""
        return self._xfer is not None

    def tick(self) -> None:
        if self._xfer is None:
            return
        log_id, path, ofs, end, to = self._xfer
        try:
            with open(path, "rb") as fh:
                fh.seek(ofs)
                data = fh.read(min(end - ofs, CHUNK * CHUNKS_PER_TICK))
        except OSError:
            self._statustext(Severity.WARNING, f"Log {log_id} cannot be read")
            self._xfer = None
            return
        for k in range(0, len(data), CHUNK):
            part = data[k:k + CHUNK]
            self._send(self._mav.log_data_encode(log_id, ofs + k, len(part), list(part.ljust(CHUNK, b"\0"))), to)
        ofs += len(data)
        self._xfer = None if ofs >= end or not data else (log_id, path, ofs, end, to)
