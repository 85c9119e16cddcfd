"""Physics + sensors steps per second: our SITL against RotorPy, in one run.

What one "physics step" includes on each side (sensors at 250 Hz, so one
sensor sample per two physics steps at the default 500 Hz physics rate):

- ours: ``Simulation.sense()`` (IMU, magnetometer, barometer, GPS with its
  delay line, every random draw) + ``Simulation.advance()`` (command clip,
  wind, 2 RK4 steps with ground contact and the end-of-period acceleration,
  battery) per 250 Hz tick, counted as 2 physics steps;
- RotorPy: ``Multirotor.step`` (scipy ``solve_ivp`` RK45 over one 2 ms step,
  aero on, ground off) every physics step, plus ``Multirotor.statedot`` and
  ``Imu.measurement`` (its only sensor model with noise: accelerometer and
  gyroscope) every second step, as ``rotorpy.simulate`` calls them but at
  our 250 Hz sensor rate.

Both vehicles hover at 10 m with their hover rotor speeds. Each repeat runs
``--seconds`` of simulated time; the figures are medians over ``--repeats``
repeats interleaved ours/RotorPy so that the two share the machine's noise.
The physics-only figures (no sensors on either side) are printed too.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script from any directory

from mav6.vehicle import load_vehicle  # noqa: E402
from sitl.dynamics import StateLayout  # noqa: E402
from sitl.simulation import SimConfig, Simulation  # noqa: E402

PHYSICS_RATE_HZ = 500.0
SENSOR_RATE_HZ = 250.0
HOVER_HEIGHT_M = 10.0


def _our_hover(sim: Simulation) -> np.ndarray:
    """Put ``sim`` at 10 m with rotors at hover speed; return the hover command (1, n)."""
    m = sim.model
    omega = np.sqrt(m.mass_kg * m.gravity_m_s2 / m.wrench_per_omega2[0].sum())
    cmd = np.full((1, m.n_rotors), omega / m.omega_max_rad_s)
    layout = StateLayout(m.n_rotors)
    sim.x[:, layout.pos.start + 2] = -HOVER_HEIGHT_M
    sim.x[:, layout.rotors] = omega
    sim.on_ground[:] = False
    return cmd


def bench_ours(seconds: float, with_sensors: bool) -> float:
    """Physics steps per wall-clock second of our Simulation."""
    sim = Simulation(load_vehicle(), SimConfig(sensor_rate_hz=SENSOR_RATE_HZ, physics_rate_hz=PHYSICS_RATE_HZ))
    cmd = _our_hover(sim)
    sim.sense()
    sim.advance(cmd)  # compile / warm up
    ticks = int(round(seconds * SENSOR_RATE_HZ))
    t0 = time.perf_counter()
    if with_sensors:
        for _ in range(ticks):
            sim.sense()
            sim.advance(cmd)
    else:
        for _ in range(ticks):
            sim.advance(cmd)
    wall = time.perf_counter() - t0
    return ticks * sim.substeps / wall


def _rotorpy_setup():
    from rotorpy.sensors.imu import Imu
    from rotorpy.vehicles.crazyflie_params import quad_params
    from rotorpy.vehicles.multirotor import Multirotor

    hover = np.sqrt(quad_params["mass"] * 9.81 / (quad_params["num_rotors"] * quad_params["k_eta"]))
    state = {"x": np.array([0.0, 0.0, HOVER_HEIGHT_M]), "v": np.zeros(3), "q": np.array([0.0, 0.0, 0.0, 1.0]),
             "w": np.zeros(3), "wind": np.zeros(3), "rotor_speeds": np.full(quad_params["num_rotors"], hover)}
    vehicle = Multirotor(quad_params, initial_state=copy.deepcopy(state))
    imu = Imu(sampling_rate=SENSOR_RATE_HZ)
    control = {"cmd_motor_speeds": np.full(quad_params["num_rotors"], hover)}
    return vehicle, imu, state, control


def bench_rotorpy(seconds: float, with_sensors: bool) -> float:
    """Physics steps per wall-clock second of RotorPy's Multirotor (crazyflie params)."""
    vehicle, imu, state, control = _rotorpy_setup()
    dt = 1.0 / PHYSICS_RATE_HZ
    every = int(round(PHYSICS_RATE_HZ / SENSOR_RATE_HZ))
    steps = int(round(seconds * PHYSICS_RATE_HZ))
    t0 = time.perf_counter()
    for k in range(steps):
        if with_sensors and k % every == 0:
            imu.measurement(state, vehicle.statedot(state, control, dt), with_noise=True)
        state = vehicle.step(state, control, dt)
    wall = time.perf_counter() - t0
    return steps / wall


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=4.0, help="simulated seconds per repeat (default 4)")
    p.add_argument("--repeats", type=int, default=5, help="repeats; medians are printed (default 5)")
    args = p.parse_args(argv)
    rotorpy_seconds = args.seconds / 4  # RotorPy is slow; its rate does not depend on the run length
    results: dict[str, list[float]] = {"ours": [], "rotorpy": [], "ours_phys": [], "rotorpy_phys": []}
    for _ in range(args.repeats):
        results["ours"].append(bench_ours(args.seconds, True))
        results["rotorpy"].append(bench_rotorpy(rotorpy_seconds, True))
        results["ours_phys"].append(bench_ours(args.seconds, False))
        results["rotorpy_phys"].append(bench_rotorpy(rotorpy_seconds, False))
    med = {k: statistics.median(v) for k, v in results.items()}
    print(f"physics steps/s at {PHYSICS_RATE_HZ:g} Hz physics, sensors at {SENSOR_RATE_HZ:g} Hz "
          f"(median of {args.repeats}):")
    print(f"  ours     physics+sensors {med['ours']:10.0f}   physics only {med['ours_phys']:10.0f}")
    print(f"  rotorpy  physics+sensors {med['rotorpy']:10.0f}   physics only {med['rotorpy_phys']:10.0f}")
    print(f"  ratio    physics+sensors {med['ours'] / med['rotorpy']:9.1f}x   "
          f"physics only {med['ours_phys'] / med['rotorpy_phys']:9.1f}x")
    print(f"  ours per 250 Hz tick: {2e6 / med['ours']:.1f} us (physics {2e6 / med['ours_phys']:.1f} us, "
          f"sensors {2e6 / med['ours'] - 2e6 / med['ours_phys']:.1f} us)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
