"""The SITL's simulation and the autopilot's flight process coupled in one process, no UDP.

For closed-loop checks that need the real physics, sensors, estimator and core but not the
link (fast: no sockets, no second process). The sensor frame reaches the autopilot's tick
pipeline as the batch hands it over (``gcs_tools.batch.wire_samples``: the wire's roundings
applied), through the same FlightProcess as the flight process's.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from autopilot.registry import build_registry
from autopilot.runner import FlightProcess
from gcs_tools.batch import wire_samples
from mav6.vehicle import load_vehicle
from sitl.faults import FaultSchedule
from sitl.simulation import SimConfig, Simulation


def fly(t_end_s: float, goto_ned_m=(0.0, 0.0, -10.0), faults: FaultSchedule | None = None,
        params: dict[str, float] | None = None, seed: int = 0,
        each: Callable[[Simulation, FlightProcess], None] | None = None):
    """Fly ``--goto`` in process; returns (truth rows (T, 1+3+4+n+n): t, pos, q, cmd, ω), process, events)."""
    vehicle = load_vehicle()
    sim = Simulation(vehicle, SimConfig(seed=seed))
    reg = build_registry()
    for k, v in (params or {}).items():
        reg.set(k, v)
    fp = FlightProcess(vehicle.rotors, reg)
    fp.commander.script_goto(goto_ned_m, 0.0)
    faults = faults if faults is not None else FaultSchedule()
    rows, events = [], []
    while sim.time_us < int(round(t_end_s * 1e6)):
        faults.apply_due(sim)
        if each is not None:
            each(sim, fp)
        frame = sim.sense()
        cmd, armed = fp.step(wire_samples(frame, frame.time_us), sim.time_us * 1e-6)
        cmd = cmd if armed else np.zeros_like(cmd)
        rows.append(np.concatenate(([sim.time_us * 1e-6], sim.pos_ned_m[0], sim.q_ned_frd[0], cmd,
                                    sim.rotor_omega_rad_s[0])))
        sim.advance(cmd[None, :])
        events += fp.commander.drain_events()
    return np.array(rows), fp, events
