"""The commanders decide at COM_RATE_HZ, the estimator and the core at every tick (autopilot.pipeline).

In process, the real physics, estimator, core and commander (tests/inprocess.py): which ticks decide,
that nothing a tick between two decisions brought is lost to the commander (a GPS fix, a magnetometer
or barometer sample, a motor failure the detector declares), and that the core flies a decision it
prepared once as it flies one prepared at every tick.
"""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.pipeline import decision_period_ticks
from sitl.faults import FaultSchedule, parse_spec
from tests.inprocess import fly

TICK_US = 4000
N_ROTORS = 6


def test_decision_period_in_ticks():
    assert decision_period_ticks(50.0, 0.004) == 5
    assert decision_period_ticks(250.0, 0.004) == 1
    assert decision_period_ticks(1000.0, 0.004) == 1  # above the tick rate: every tick
    assert decision_period_ticks(10.0, 0.004) == 25
    assert decision_period_ticks(50.0, 0.002) == 10  # a faster SITL: the same 50 Hz


def _watch(calls: dict):
    """An ``each`` hook for fly(): records the sim time of every commander decision and every tick flown."""
    def each(sim, fp):
        if "on_estimate" in vars(fp.commander):
            return
        real_decide, real_fly = fp.commander.on_estimate, fp.pipeline.fly

        def on_estimate(est, *args, **kwargs):
            calls["decided"].append(int(est.time_us))
            return real_decide(est, *args, **kwargs)

        def fly_tick(tick):
            calls["ticks"].append(tick)
            return real_fly(tick)

        fp.commander.on_estimate, fp.pipeline.fly = on_estimate, fly_tick
    return each


@pytest.mark.parametrize(("rate_hz", "every"), [(50.0, 5), (125.0, 2), (250.0, 1)])
def test_the_commander_decides_every_period_of_sim_time(rate_hz, every):
    calls = {"decided": [], "ticks": []}
    fly(2.0, params={"COM_RATE_HZ": rate_hz}, each=_watch(calls))
    t_ticks = [int(t.imu.time_us) for t in calls["ticks"]]
    decided = calls["decided"]
    assert decided[0] == t_ticks[0]  # the first tick decides (nothing to fly before)
    assert decided == t_ticks[::every]
    assert np.all(np.diff(decided) == every * TICK_US)


def test_samples_between_two_decisions_reach_the_next_decision():
    """Every GPS fix, magnetometer and barometer sample a tick brought is in the tick the commander next
    decides on (the same sample objects): none is lost on the ticks where it does not decide."""
    seen = {"gps": [], "mag": [], "baro": []}
    calls = {"decided": [], "ticks": []}

    def each(sim, fp):
        _watch(calls)(sim, fp)
        if "decide" in vars(fp.pipeline.commanders):
            return
        real = fp.pipeline.commanders.decide

        def decide(tick, *args, **kwargs):
            for name in seen:
                if getattr(tick, name) is not None:
                    seen[name].append(getattr(tick, name))
            return real(tick, *args, **kwargs)

        fp.pipeline.commanders.decide = decide

    # every fourth tick (62.5 Hz): the SITL's sensor rates (GPS 10 Hz, every 25th tick) fall between decisions
    fly(3.0, params={"COM_RATE_HZ": 62.5}, each=each)
    assert len(calls["decided"]) * 4 == pytest.approx(len(calls["ticks"]), abs=4)
    decided = set(calls["decided"])
    for name, got in seen.items():
        came = [getattr(t, name) for t in calls["ticks"] if getattr(t, name) is not None]
        assert len(came) > 10, name
        assert any(int(s.time_us) not in decided for s in came), name  # some came between two decisions
        # each one that came reaches a decision, unless a newer one of its kind came before that decision
        newest_by_decision = []
        last = None
        for t in calls["ticks"]:
            if getattr(t, name) is not None:
                last = getattr(t, name)
            if int(t.imu.time_us) in decided and last is not None:
                newest_by_decision.append(last)
                last = None
        assert [id(s) for s in got] == [id(s) for s in newest_by_decision], name
        if name == "gps":  # at 10 Hz, never two between two decisions: every fix reaches one
            assert len(got) >= len(came) - 1


def _stop_a_motor(offset_ticks: int) -> bool:
    """Fly, stop motor 3 at 5 s + ``offset_ticks`` ticks; check the commander heard of the failure at the first
    decision from the tick that declared it, once, and acted; return whether that tick did not decide."""
    declared_at: list[int] = []
    decided: list[int] = []

    def each(sim, fp):
        if not declared_at and fp.core.detector.failed.any():
            declared_at.append(sim.time_us)  # (before this tick is flown: the tick before declared it)
        if "on_estimate" not in vars(fp.commander):
            real = fp.commander.on_estimate

            def on_estimate(est, *args, **kwargs):
                decided.append(int(est.time_us))
                return real(est, *args, **kwargs)

            fp.commander.on_estimate = on_estimate

    t_stop_s = 5.0 + offset_ticks * TICK_US * 1e-6
    _, fp, events = fly(6.0, faults=FaultSchedule(parse_spec(f"t={t_stop_s} motor=3 thrust=0", N_ROTORS)), each=each)
    texts = [e.text for e in events if hasattr(e, "text")]
    detected = [t for t in texts if "failure detected" in t]
    assert len(detected) == 1 and detected[0].startswith("Motor 3 failure detected"), texts
    assert "Motor failure: land" in texts
    assert declared_at, "the detector declared nothing"
    t_declared_us = declared_at[0] - TICK_US  # the tick that declared it
    after = [t for t in decided if t >= t_declared_us]
    assert after and after[0] - t_declared_us < 5 * TICK_US  # heard at the first decision from then
    return t_declared_us not in decided


def test_a_motor_failure_declared_between_two_decisions_is_acted_on_at_the_next():
    """The detector may declare a failure at any tick; the commander hears of it at the next decision (from
    the latched set), once, and acts (COM_ACT_FAIL_ACT 2: land). The motor stops at five successive ticks,
    so that some declaration falls between two decisions (a decision every fifth tick)."""
    between = [_stop_a_motor(k) for k in range(5)]
    assert any(between)
