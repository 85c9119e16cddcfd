"""The flight process's tick in one compiled call (autopilot.wire_tick) answers as the general path does.

Two flight processes fly the same in-process SITL, datagram for datagram: one through ``WireTick.fly``
(the general path only where it declines, as the runner does), one through the general path alone
(``SimLink.tick_from``, ``FlightProcess.fly``, ``SimLink.answer``). Every answer's bytes, and at the end the
estimator's and the core's whole state, must be the same; and the compiled call must have served the
ticks it is for (most of them, a stopped rotor's through the general allocator), declining the others
(the first ticks, the GPS fixes).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.hil_link import SimLink
from autopilot.registry import build_registry
from autopilot.runner import FlightProcess
from autopilot.wire_tick import WireTick
from mav6.geo import GeoOrigin
from mav6.link.urls import UdpAddress, parse_udp_url
from mav6.vehicle import DEFAULT_VEHICLE, load_vehicle
from sitl.environment import WindConfig
from sitl.faults import FaultSchedule, parse_spec
from sitl.hil_link import HilLink
from sitl.lockstep_tick import Answer, LockstepTick
from sitl.simulation import SimConfig, Simulation

SITL_ADDR = ("127.0.0.1", 9)  # the answers' peer: nobody reads it (the test hands the bytes over itself)


def _process(rotors):
    params = build_registry()
    process = FlightProcess(rotors, params, "ekf")
    process.commander.script_goto((3.0, -2.0, -6.0), math.radians(135.0))
    link = SimLink(UdpAddress("in", "127.0.0.1", 0), want_truth=False)
    return process, link


def _general(process: FlightProcess, link: SimLink, n: int) -> None:
    tick = link.tick_from(n, SITL_ADDR)
    assert tick is not None
    cmd, armed = process.fly(tick)
    link.answer(tick.imu.time_us, cmd, armed)


@pytest.fixture(scope="module")
def flown():
    v = load_vehicle(DEFAULT_VEHICLE)
    sim = Simulation(v, SimConfig(seed=7, wind=WindConfig(speed_m_s=3.0, from_deg=60.0, turbulence_m_s=0.5)))
    sitl = HilLink(parse_udp_url("udpout:127.0.0.1:9", default_mode="out"),
                   GeoOrigin(v.home.lat_deg, v.home.lon_deg, v.home.alt_amsl_m))
    faults = FaultSchedule(parse_spec("t=9 motor=2 thrust=0", len(v.rotors)))
    (wired, wlink), (general, glink) = _process(v.rotors), _process(v.rotors)
    wire = WireTick(wired, wlink)
    assert wire.usable
    differing = []
    try:
        tick = LockstepTick(sim, sitl)
        tick.sense()
        for _ in range(3000):  # 12 s
            t_us = sim.time_us
            data = bytes(tick.datagram)
            for link in (wlink, glink):
                link._rx[:len(data)] = data
            if wlink.peer is not None and wire.fly(len(data)):
                wire.after(0.0)
            else:
                _general(wired, wlink, len(data))
                wired.after(0.0)
            _general(general, glink, len(data))
            general.after(0.0)
            a, b = wlink._answers[t_us], glink._answers[t_us]
            if a != b:
                differing.append(t_us)
            tick.rx[:len(a)] = a
            ok, time_us, mode = tick.parse(len(a))
            assert ok and time_us == t_us
            answer = Answer(bool(mode & 128))
            if faults.pending_at(t_us + sim.period_us):
                tick.advance(answer)
                faults.apply_due(sim)
                tick.sense()
            else:
                tick.step(answer)
        yield wire, wired, general, differing, sim
    finally:
        for link in (wlink, glink):
            link.close()
        sitl.close()


def test_every_answer_is_the_general_paths(flown):
    wire, wired, general, differing, sim = flown
    assert differing == []
    assert wired.commander.armed and general.commander.armed
    assert -sim.x[0, 2] > 2.0  # (NED down) it took off, and flew on through the stopped rotor


def test_the_state_after_is_the_general_paths(flown):
    _, wired, general, _, _ = flown
    for a, b in ((wired.ekf._f.buffer, general.ekf._f.buffer), (wired.ekf._i.buffer, general.ekf._i.buffer),
                 (wired.ekf.clock, general.ekf.clock), (wired.core._f.buffer, general.core._f.buffer),
                 (wired.core._i.buffer, general.core._i.buffer), (wired.core._b.buffer, general.core._b.buffer),
                 (wired.pipeline.clock, general.pipeline.clock)):
        np.testing.assert_array_equal(a, b)
    assert wired.commander.mode == general.commander.mode


def test_the_compiled_call_served_the_ticks_it_is_for(flown):
    wire, wired, _, _, _ = flown
    total = wire.ticks + wire.declined
    assert wire.ticks > 0.9 * total  # all but the first ticks and the GPS fixes (one in 25)
    assert wire.declined >= total // 25
    assert wire.allocated > 0  # the stopped rotor: the general allocator completed those ticks
    assert wired.core.detector.failed[0].tolist() == [False, True, False, False, False, False]  # motor=2: 1..n
