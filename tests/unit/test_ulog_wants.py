"""FlightUlog.wants tells exactly the ticks its record() acts on (the flight process builds a row only then)."""

from __future__ import annotations

import numpy as np

from autopilot.control import Setpoint
from autopilot.registry import build_registry
from autopilot.ulog import FlightUlog, LogStore, TeeLog, log_wants
from tests.unit.test_core_glue import _est

TICK_US = 4000


def test_wants_is_true_exactly_when_record_opens_writes_or_closes(tmp_path):
    log = FlightUlog(LogStore(tmp_path), build_registry(), 6)
    sp = Setpoint(np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1))
    acted = []
    for k in range(200):
        t_us, armed = k * TICK_US, 20 <= k < 150  # disarmed, armed for 130 ticks, disarmed again
        wanted = log.wants(t_us, armed)
        before = (log._w, log._next_us, log.current)
        size = log.current.stat().st_size if log.current is not None and log._w is not None else None
        log.record(t_us, _est(1, t_us), sp, 4, armed, armed, 10.0, np.full(6, 0.5))
        if log._w is not None:
            log._w.fh.flush()
        grew = log.current is not None and log._w is not None and log.current.stat().st_size != size
        assert wanted == ((log._w, log._next_us, log.current) != before or grew), f"tick {k}"
        acted.append(wanted)
    assert acted[:20] == [False] * 20 and acted[150] and not any(acted[151:])
    assert sum(acted[20:150]) == 26  # at 50 Hz: one tick in five of the 130 armed ones
    assert len(LogStore(tmp_path).files()) == 1


def test_a_log_that_cannot_tell_wants_every_tick(tmp_path):
    class Csv:  # the CSV --log has no wants()
        def record(self, *args, **kwargs): ...

    ulog = FlightUlog(LogStore(tmp_path), build_registry(), 6)
    assert log_wants(Csv(), 0, False) and not log_wants(ulog, 0, False)
    assert TeeLog(Csv(), ulog).wants(0, False) and not TeeLog(ulog).wants(0, False)


def test_a_row_is_the_bytes_of_one_data_message_a_topic(tmp_path):
    """record() packs a row's five data messages in one write: the bytes of _Writer.data for each topic."""
    from autopilot.ulog import _ROW_TOPICS, _Writer

    log = FlightUlog(LogStore(tmp_path / "a"), build_registry(), 6)
    sp = Setpoint(np.array([[1.0, -2.0, -3.5]]), np.zeros((1, 3)), np.array([0.7]))
    est = _est(1, 8000, euler=(0.1, -0.2, 0.3), z=-3.0)
    cmd = np.linspace(0.1, 0.6, 6)
    log.record(4000, est, sp, 3, True, True, 10.0, cmd, 0b10010011)  # opens the log at its first armed tick
    log._w.fh.flush()
    start = log.current.stat().st_size
    log.record(24000, est, sp, 3, True, True, 10.0, cmd, 0b10010011)
    log._w.fh.flush()
    got = log.current.read_bytes()[start:]
    ref = _Writer(tmp_path / "ref.ulg", 0)
    ref._ids = log._w._ids
    ref.fh.flush()
    base = (tmp_path / "ref.ulg").stat().st_size
    values = {
        "vehicle_local_position": (*est.pos_ned_m[0].tolist(), *est.vel_ned_m_s[0].tolist()),
        "vehicle_attitude": tuple(est.q_ned_frd[0].tolist()),
        "vehicle_local_position_setpoint": (*sp.pos_ned_m[0].tolist(), 0.7),
        "actuator_outputs": (6, *cmd.tolist()),
        "mav6_phase": (3, 0b10010011, 1),
    }
    for name in _ROW_TOPICS:
        ref.data(name, 24000, *values[name])
    ref.close()
    assert got == (tmp_path / "ref.ulg").read_bytes()[base:] and len(got) > 100
