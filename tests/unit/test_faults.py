"""Fault injection in the SITL (sitl/faults.py) and the INJECT_FAILURE table (mav6/failures.py)."""

from __future__ import annotations

import numpy as np
import pytest

from mav6.failures import InjectedFault, map_inject_failure
from mav6.vehicle import load_vehicle
from sitl.faults import FaultSchedule, FaultSpecError, load_scenario, parse_spec
from sitl.simulation import SimConfig, Simulation

N_ROT = 6


def test_spec_grammar():
    (e,) = parse_spec("t=15 motor=1 thrust=0", N_ROT)
    assert (e.t_us, e.kind, e.motor, e.value) == (15_000_000, "motor", 0, (0.0,))
    (e,) = parse_spec("t=2.5 mag_bias_gauss=0.1,0,-0.2", N_ROT)
    assert e.kind == "mag_bias_gauss" and e.value == (0.1, 0.0, -0.2)
    on, off = parse_spec("t=10 gust=5,0,0 for=2", N_ROT)
    assert (on.t_us, on.value, off.t_us, off.value) == (10_000_000, (5.0, 0.0, 0.0), 12_000_000, (0.0, 0.0, 0.0))
    (e,) = parse_spec("t=1 gps=off", N_ROT)
    assert e.value == (1.0,)


@pytest.mark.parametrize("spec, words", [
    ("t=15 motor=7", "1..6"),
    ("t=15 motor=1 thrust=1.5", "thrust must be in [0, 1]"),
    ("motor=1", "t= is missing"),
    ("t=1 gps=maybe", "gps must be off or on"),
    ("t=1 motor=1 gps=off", "exactly one"),
    ("t=1 wobble=3", "unknown key 'wobble'"),
    ("t=1 gust=1,2", "three numbers"),
    ("t=-1 imu=freeze", "must not be negative"),
    ("t=1 thrust", "not KEY=VALUE"),
])
def test_spec_errors_are_one_sentence(spec, words):
    with pytest.raises(FaultSpecError) as e:
        parse_spec(spec, N_ROT)
    assert words in str(e.value) and "\n" not in str(e.value)


def test_scenario_file_and_its_errors(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text('[[event]]\nt_s = 15.0\nmotor = 1\nthrust = 0.5\n\n[[event]]\nt_s = 3\n'
                    'mag_bias_gauss = [0.1, 0, 0]\n')
    events = load_scenario(good, N_ROT)
    assert [(e.kind, e.t_us) for e in events] == [("motor", 15_000_000), ("mag_bias_gauss", 3_000_000)]
    bad = tmp_path / "bad.toml"
    bad.write_text('[[event]]\nt_s = 1\ngps = "off"\n\n[[event]]\nt_s = 2\nmotor = 9\n')
    with pytest.raises(FaultSpecError, match=r"line 7, event 2: motor must be a whole number 1\.\.6"):
        load_scenario(bad, N_ROT)
    broken = tmp_path / "broken.toml"
    broken.write_text("[[event]\nt_s = 1\n")
    with pytest.raises(FaultSpecError, match="not valid TOML"):
        load_scenario(broken, N_ROT)
    nofield = tmp_path / "nofield.toml"
    nofield.write_text('[[event]]\nmotor = 1\n')
    with pytest.raises(FaultSpecError, match="line 1, event 1: the time t_s= is missing"):
        load_scenario(nofield, N_ROT)


def test_events_apply_at_the_first_tick_at_or_after_their_time():
    sim = Simulation(load_vehicle(), SimConfig())  # 250 Hz: ticks every 4000 µs
    sched = FaultSchedule(parse_spec("t=0.010 motor=2 thrust=0", N_ROT) + parse_spec("t=0.008 gps=off", N_ROT)
                          + parse_spec("t=0.011 motor=3 thrust=0.5", N_ROT))
    applied_at = {}
    for _ in range(5):
        for e in sched.apply_due(sim):
            applied_at[(e.kind, e.motor)] = sim.time_us
        sim.advance(np.full((1, N_ROT), 0.5))
    assert applied_at == {("gps", -1): 8000, ("motor", 1): 12000, ("motor", 2): 12000}
    assert sim.motor_stopped[0].tolist() == [False, True, False, False, False, False]
    assert sim.thrust_scale[0].tolist() == [1.0, 1.0, 0.5, 1.0, 1.0, 1.0]
    assert sim.sensors.faults.gps_silent


def test_a_stopped_motor_spins_down_whatever_it_is_told():
    sim = Simulation(load_vehicle(), SimConfig(ground=False))
    for _ in range(10):
        sim.advance(np.full((1, N_ROT), 0.6))
    FaultSchedule(parse_spec("t=0 motor=1 thrust=0", N_ROT)).apply_due(sim)
    for _ in range(50):  # 0.2 s ≫ the 30 ms motor lag
        sim.advance(np.full((1, N_ROT), 0.6))
    w = sim.rotor_omega_rad_s[0]
    assert w[0] < 1.0 and np.all(w[1:] > 600.0)


def test_every_other_fault_reaches_its_model():
    sim = Simulation(load_vehicle(), SimConfig())
    specs = ["t=0 baro_step_hpa=1.5", "t=0 mag_bias_gauss=0.1,0,0", "t=0 gust=3,0,0", "t=0 battery_sag_v=2",
             "t=0 imu=freeze"]
    FaultSchedule([e for s in specs for e in parse_spec(s, N_ROT)]).apply_due(sim)
    f = sim.sensors.faults
    assert f.baro_offset_hpa == 1.5 and f.mag_bias_gauss.tolist() == [0.1, 0, 0] and f.freeze_imu
    assert sim.wind.gust_ned_m_s[0].tolist() == [3, 0, 0] and sim.battery.sag_v[0] == 2.0


def test_same_schedule_same_world_bit_for_bit():
    def run():
        sim = Simulation(load_vehicle(), SimConfig(seed=3))
        sched = FaultSchedule(parse_spec("t=0.1 motor=4 thrust=0.3", N_ROT) + parse_spec("t=0.05 gust=2,1,0", N_ROT))
        for _ in range(100):
            sched.apply_due(sim)
            sim.sense()
            sim.advance(np.full((1, N_ROT), 0.62))
        return sim.x.copy()
    assert np.array_equal(run(), run())


def test_inject_failure_table():
    assert map_inject_failure(101, 1, 1, N_ROT) == InjectedFault("motor=1 thrust=0", "motor 1 off")
    assert map_inject_failure(101, 4, 6, N_ROT).spec == "motor=6 thrust=0.5"
    assert map_inject_failure(4, 1, 0, N_ROT).spec == "gps=off"
    assert map_inject_failure(3, 4, 0, N_ROT).spec == "baro_step_hpa=1"
    for args in [(101, 1, 0), (101, 1, 7), (101, 3, 1), (105, 1, 0), (4, 3, 0)]:
        assert isinstance(map_inject_failure(*args, N_ROT), str)
    for args in [(101, 1, 2), (4, 0, 0), (2, 4, 0), (0, 2, 0), (100, 4, 0)]:  # every spec parses
        parse_spec("t=0 " + map_inject_failure(*args, N_ROT).spec, N_ROT)
