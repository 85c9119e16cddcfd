"""The SITL's simulation and the autopilot's flight process coupled in one process, no UDP.

For closed-loop checks that need the real physics, sensors, estimator and core but not the
link (fast: no sockets, no second process). The sensor frame is handed over as the
autopilot's typed samples (without the wire's roundings), so a flight here is close to,
not bit-identical with, the lockstep MAVLink flight.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from autopilot.hil_link import SimTick
from autopilot.messages import BaroSample, GpsSample, ImuSample, MagSample
from autopilot.registry import build_registry
from autopilot.runner import FlightProcess
from mav6.vehicle import load_vehicle
from sitl.faults import FaultSchedule
from sitl.sensors import SensorFrame
from sitl.simulation import SimConfig, Simulation


def to_tick(f: SensorFrame) -> SimTick:
    imu = ImuSample(f.time_us, f.imu.accel_frd_m_s2[:1].copy(), f.imu.gyro_frd_rad_s[:1].copy())
    mag = MagSample(f.time_us, f.mag_frd_gauss[:1].copy()) if f.mag_updated else None
    baro = BaroSample(f.time_us, f.pressure_hpa[:1].copy(), f.temperature_c[:1].copy()) if f.baro_updated else None
    gps = None
    if f.gps is not None:
        g = f.gps
        gps = GpsSample(f.time_us, g.lat_deg[:1], g.lon_deg[:1], g.alt_amsl_m[:1], g.vel_ned_m_s[:1],
                        np.array([g.fix_type]), np.array([g.satellites]), np.array([g.eph_m]), np.array([g.epv_m]))
    return SimTick(imu, mag, baro, gps, None, None)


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
        cmd, armed = fp.step(to_tick(frame), sim.time_us * 1e-6)
        cmd = cmd if armed else np.zeros_like(cmd)
        rows.append(np.concatenate(([sim.time_us * 1e-6], sim.pos_ned_m[0], sim.q_ned_frd[0], cmd,
                                    sim.rotor_omega_rad_s[0])))
        sim.advance(cmd[None, :])
        events += fp.commander.drain_events()
    return np.array(rows), fp, events
