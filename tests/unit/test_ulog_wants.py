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
