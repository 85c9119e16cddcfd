"""Per-flight logs in PX4's ULog format, and the folder that keeps them (issue 18).

ULog (PX4's format: https://docs.px4.io/main/en/dev_log/ulog_file_format.html)
because it is what users' tools already read: pyulog, PlotJuggler, Flight
Review, QGroundControl's log download. A log opens at arming and closes at
disarming, as PX4's default SDLOG_MODE; each is ``log_NNN.ulg`` in the log
folder. Topics use PX4's names and fields where PX4 has them:

* ``vehicle_local_position`` (x, y, z, vx, vy, vz: the estimate, NED about home),
* ``vehicle_attitude`` (q, [w, x, y, z] body FRD → NED),
* ``vehicle_local_position_setpoint`` (x, y, z, yaw: what the law was asked),
* ``actuator_outputs`` (the six motor commands, 0..1),
* ``mav6_phase`` (the Table I phase and the per-axis mode, this autopilot's own),

at ``ULOG_RATE_HZ`` of simulated time, with every parameter and the
identity (sys_name, ver_sw) in the header. Timestamps are µs of simulated time.

:class:`FlightUlog` has the CSV log's ``record`` signature, so the flight
process feeds both the same way (``TeeLog``).
"""

from __future__ import annotations

import struct
import time
from pathlib import Path

import numpy as np

ULOG_MAGIC = b"ULog\x01\x12\x35"
ULOG_VERSION = 1
ULOG_RATE_HZ = 50.0
LOG_NAME = "log_{:03d}.ulg"


class _Writer:
    """The ULog message layer: header, definitions, then data (no padding, little endian)."""

    def __init__(self, path: Path, t0_us: int) -> None:
        self.fh = open(path, "wb")  # noqa: SIM115 - open for the whole flight
        self.fh.write(ULOG_MAGIC + bytes([ULOG_VERSION]) + struct.pack("<Q", t0_us))
        self._msg(b"B", bytes(8) + bytes(8) + struct.pack("<3Q", 0, 0, 0))  # flag bits: nothing appended
        self._ids: dict[str, tuple[int, struct.Struct]] = {}

    def _msg(self, kind: bytes, payload: bytes) -> None:
        self.fh.write(struct.pack("<HB", len(payload), kind[0]) + payload)

    def info(self, key: str, value: str) -> None:
        v = value.encode()
        k = f"char[{len(v)}] {key}".encode()
        self._msg(b"I", bytes([len(k)]) + k + v)

    def parameter(self, name: str, value: float, is_int: bool) -> None:
        k = f"{'int32_t' if is_int else 'float'} {name}".encode()
        self._msg(b"P", bytes([len(k)]) + k + (struct.pack("<i", int(value)) if is_int else struct.pack("<f", value)))

    def topic(self, name: str, fields: list[tuple[str, str, str]]) -> None:
        """Define a topic: fields (ulog type, name, struct code), timestamp first."""
        spec = ";".join(f"{t} {n}" for t, n, _ in [("uint64_t", "timestamp", "Q"), *fields]) + ";"
        self._msg(b"F", f"{name}:{spec}".encode())
        self._ids[name] = (len(self._ids), struct.Struct("<HQ" + "".join(c for _, _, c in fields)))

    def start_data(self) -> None:
        """End of the definitions: subscribe every topic (the first 'A' message opens the data section)."""
        for name, (msg_id, _) in self._ids.items():
            self._msg(b"A", struct.pack("<BH", 0, msg_id) + name.encode())

    def data(self, name: str, t_us: int, *values) -> None:
        msg_id, st = self._ids[name]
        self._msg(b"D", st.pack(msg_id, t_us, *values))

    def row_format(self, names: tuple[str, ...]) -> tuple[struct.Struct, tuple[tuple[int, int, int], ...]]:
        """One struct for a data message of each of ``names``, back to back, and each one's (size, kind, id)
        header: :meth:`data` of each, in one pack and one write (the same bytes)."""
        heads, codes = [], "<"
        for name in names:
            msg_id, st = self._ids[name]
            heads.append((st.size, ord("D"), msg_id))
            codes += "HB" + st.format.lstrip("<")
        return struct.Struct(codes), tuple(heads)

    def write(self, data: bytes) -> None:
        self.fh.write(data)

    def close(self) -> None:
        self.fh.close()


class LogStore:
    """The log folder: ``log_NNN.ulg`` files, listed oldest first (their LOG_ENTRY ids are 0..n-1, as PX4)."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)

    def files(self) -> list[Path]:
        return sorted(self.folder.glob("log_*.ulg"))

    def next_path(self) -> Path:
        nums = [int(p.stem.split("_")[1]) for p in self.files() if p.stem.split("_")[1].isdigit()]
        return self.folder / LOG_NAME.format(max(nums, default=-1) + 1)

    def erase(self) -> None:
        for p in self.files():
            p.unlink(missing_ok=True)


_ROW_TOPICS = ("vehicle_local_position", "vehicle_attitude", "vehicle_local_position_setpoint", "actuator_outputs",
               "mav6_phase")  # a row's topics, in its order (FlightUlog.record)


class FlightUlog:
    """Writes one ULog per armed period into a :class:`LogStore` (the CSV log's ``record`` signature)."""

    def __init__(self, store: LogStore, params, n_rotors: int, sys_name: str = "3P-MAV6") -> None:
        self.store = store
        self.params = params
        self.n_rotors = n_rotors
        self.sys_name = sys_name
        self._w: _Writer | None = None
        self._next_us = 0
        self.current: Path | None = None  # the file being written (it is listed, and grows)

    def _open(self, t_us: int) -> None:
        self.current = self.store.next_path()
        w = _Writer(self.current, t_us)
        w.info("sys_name", self.sys_name)
        w.info("ver_sw", "mav6")
        w.info("sys_os_name", "3P-MAV6 SITL autopilot")
        w.info("time_ref_utc", str(int(time.time())))
        for name in self.params:
            d = self.params.definition(name)
            w.parameter(name, self.params[name], d.kind == "int")
        w.topic("vehicle_local_position", [("float", a, "f") for a in ("x", "y", "z", "vx", "vy", "vz")])
        w.topic("vehicle_attitude", [("float[4]", "q", "4f")])
        w.topic("vehicle_local_position_setpoint", [("float", a, "f") for a in ("x", "y", "z", "yaw")])
        w.topic("actuator_outputs", [("uint32_t", "noutputs", "I"), (f"float[{self.n_rotors}]", "output",
                                                                      f"{self.n_rotors}f")])
        w.topic("mav6_phase", [("uint8_t", "phase", "B"), ("uint8_t", "axmode", "B"), ("uint8_t", "flying", "B")])
        w.start_data()
        self._row, self._heads = w.row_format(_ROW_TOPICS)
        self._w = w
        self._next_us = t_us

    def wants(self, time_us: int, armed: bool, decided: bool = True) -> bool:
        """Would :meth:`record` do anything with this tick? (It writes at ULOG_RATE_HZ while armed: the
        caller then builds a row one tick in five, not every tick.) ``decided``: the commanders decided
        at this tick (autopilot.pipeline, COM_RATE_HZ); a row is written only then, when the tick's
        output is made anyway and the decision it records is new (at most ULOG_RATE_HZ)."""
        if self._w is None:
            return armed
        return not armed or (decided and time_us >= self._next_us)

    def record(self, time_us: int, est, sp, phase: int, armed: bool, flying: bool, thrust_n: float,
               motor_cmd: np.ndarray, axmode: int = 0) -> None:
        if not self.wants(time_us, armed):
            return
        if not armed:  # the armed period ended
            self.close()
            return
        if self._w is None:
            self._open(time_us)
        w = self._w
        self._next_us = time_us + int(1e6 / ULOG_RATE_HZ)
        # one data message a topic (_ROW_TOPICS), in one pack and one write (tolist: each array's numbers as
        # Python floats in one call)
        h = self._heads
        w.write(self._row.pack(
            *h[0], time_us, *est.pos_ned_m[0].tolist(), *est.vel_ned_m_s[0].tolist(),
            *h[1], time_us, *est.q_ned_frd[0].tolist(),
            *h[2], time_us, *sp.pos_ned_m[0].tolist(), float(sp.yaw_rad[0]),
            *h[3], time_us, self.n_rotors, *np.asarray(motor_cmd[: self.n_rotors], dtype=float).tolist(),
            *h[4], time_us, int(phase), int(axmode) & 0xFF, int(flying)))

    def flush(self) -> None:
        if self._w is not None:
            self._w.fh.flush()

    def close(self) -> None:
        if self._w is not None:
            self._w.close()
            self._w = None
            self.current = None


def tee(*logs):
    """The logs given (None: none) fed as one: the one log itself, or a :class:`TeeLog` of them."""
    present = [g for g in logs if g is not None]
    return present[0] if len(present) == 1 else TeeLog(*present)


class TeeLog:
    """Feeds every per-tick record to several logs (the CSV ``--log`` and the ULog folder)."""

    def __init__(self, *logs) -> None:
        self.logs = [g for g in logs if g is not None]
        # each log's own wants (None: one that cannot tell, which wants every tick), looked up once: this is asked
        # every tick, and each Python call costs most on the caches a 4 ms sleep left cold
        self._wants = [getattr(g, "wants", None) for g in self.logs]

    def wants(self, time_us: int, armed: bool, decided: bool = True) -> bool:
        for wants in self._wants:  # (a loop, not any() of a generator)
            if wants is None or wants(time_us, armed, decided):
                return True
        return False

    def record(self, *args, **kw) -> None:
        for g in self.logs:
            g.record(*args, **kw)

    def close(self) -> None:
        for g in self.logs:
            g.close()


def log_wants(log, time_us: int, armed: bool, decided: bool = True) -> bool:
    """``log.wants(...)`` for a log that can tell; a log that cannot (the CSV ``--log``) wants every tick."""
    wants = getattr(log, "wants", None)
    return True if wants is None else wants(time_us, armed, decided)


__all__ = ["FlightUlog", "LogStore", "TeeLog", "ULOG_RATE_HZ", "log_wants", "tee"]
