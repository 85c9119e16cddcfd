"""One simulated world of N vehicles, with no I/O: the loop a runner drives.

The runner (lockstep over MAVLink, or a batch in-process) calls, per tick::

    frame = sim.sense()            # sensors at the current time t_k
    ...                            # the autopilot answers with motor commands
    sim.advance(motor_cmd)         # physics t_k → t_k + 1/sensor_rate

so the commands computed from the readings at t_k act over [t_k, t_k+1),
exactly as one lockstep exchange. Time is counted in integer microseconds
of simulated time, so every run with the same seed and inputs is
bit-identical whatever the wall clock does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from mav6.vehicle import VehicleConfig
from sitl.battery import Battery
from sitl.dynamics import BodyArrays, RigidBodyModel, StateLayout, initial_state, step_period
from sitl.environment import Wind, WindConfig
from sitl.sensors import SensorFrame, SensorRateError, SensorSuite


@dataclass(frozen=True)
class SimConfig:
    sensor_rate_hz: float = 250.0  # HIL_SENSOR / lockstep rate
    physics_rate_hz: float = 500.0  # integrator rate, a multiple of the sensor rate
    seed: int = 0
    wind: WindConfig = WindConfig()
    ground: bool = True

    def substeps(self) -> int:
        ratio = self.physics_rate_hz / self.sensor_rate_hz
        if self.sensor_rate_hz <= 0 or ratio < 1 or abs(ratio - round(ratio)) > 1e-9:
            raise SensorRateError(
                f"the physics rate {self.physics_rate_hz:g} Hz must be a whole multiple of the "
                f"sensor rate {self.sensor_rate_hz:g} Hz")
        period_us = 1e6 / self.sensor_rate_hz
        if abs(period_us - round(period_us)) > 1e-9:
            raise SensorRateError(f"the sensor rate {self.sensor_rate_hz:g} Hz must give a whole "
                                  "number of microseconds per tick")
        return int(round(ratio))


@numba.njit(cache=True)
def _sanitize_commands(cmd_in, stopped, cmd_out):
    """``cmd_out = where(stopped, 0, clip(nan_to_num(cmd_in), 0, 1))`` element by element, bit for bit.

    As numpy's pair does: NaN → +0, +inf → 1, −inf → 0, anything in
    [0, 1] (−0.0 included) unchanged; a stopped motor's command is +0
    whatever it was told (``stopped`` has the shape of the commands).
    """
    flat_in = cmd_in.ravel()
    flat_stop = stopped.ravel()
    flat_out = cmd_out.ravel()
    for i in range(flat_in.size):
        c = flat_in[i]
        if flat_stop[i] or c != c:
            c = 0.0
        elif c < 0.0:
            c = 0.0
        elif c > 1.0:
            c = 1.0
        flat_out[i] = c


class Simulation:
    def __init__(self, vehicle: VehicleConfig, config: SimConfig = SimConfig(), n: int = 1) -> None:
        self.vehicle, self.config, self.n = vehicle, config, n
        self.substeps = config.substeps()
        self.period_us = int(round(1e6 / config.sensor_rate_hz))
        self.dt_s = 1.0 / config.physics_rate_hz
        self.model = RigidBodyModel.from_vehicle(vehicle)
        self.body = BodyArrays.of(self.model, n)  # per-vehicle mass and inertia (a batch disperses them)
        self.layout = StateLayout(self.model.n_rotors)
        self.rng = np.random.default_rng(config.seed)  # the one generator for every random number
        self.x = initial_state(self.model, n)
        self.wind = Wind(config.wind, n)
        self.sensors = SensorSuite(vehicle.sensors, vehicle.home, n, config.sensor_rate_hz, self.rng)
        self.battery = Battery(vehicle.battery, n)
        self.thrust_scale = np.ones((n, self.model.n_rotors))  # fault injection: 1 healthy, 0 no thrust
        self.motor_stopped = np.zeros((n, self.model.n_rotors), dtype=bool)  # fault: the ESC drives it no more
        self.motor_cmd = np.zeros((n, self.model.n_rotors))
        self.accel_ned_m_s2 = np.zeros((n, 3))
        self.level_rate_frd_rad_s = np.zeros((n, 3))  # the gear's levelling at touchdown, for the gyro
        self._levelled = False  # in the last period (the gyro then adds level_rate_frd_rad_s)
        self.on_ground = np.ones(n, dtype=bool)
        self.wind_ned_m_s = np.ascontiguousarray(np.broadcast_to(self.wind.step(0.0, self.rng), (n, 3)))
        self.tick = 0

    @property
    def time_us(self) -> int:
        return self.tick * self.period_us

    # --- named views of the truth -------------------------------------------
    @property
    def pos_ned_m(self) -> np.ndarray:
        return self.x[:, self.layout.pos]

    @property
    def vel_ned_m_s(self) -> np.ndarray:
        return self.x[:, self.layout.vel]

    @property
    def q_ned_frd(self) -> np.ndarray:
        return self.x[:, self.layout.quat]

    @property
    def omega_frd_rad_s(self) -> np.ndarray:
        return self.x[:, self.layout.omega]

    @property
    def rotor_omega_rad_s(self) -> np.ndarray:
        return self.x[:, self.layout.rotors]

    def sense(self) -> SensorFrame:
        omega = self.omega_frd_rad_s
        if self._levelled:  # the touchdown's levelling, which the state's jump does not show (step_period)
            omega = omega + self.level_rate_frd_rad_s
        return self.sensors.sample(self.time_us, self.pos_ned_m, self.vel_ned_m_s, self.q_ned_frd,
                                   omega, self.accel_ned_m_s2, self.model.gravity_m_s2, self.rng)

    def advance(self, motor_cmd: np.ndarray) -> None:
        """Integrate one sensor period under ``motor_cmd`` (N, n) in [0, 1]."""
        cmd = np.empty(self.motor_cmd.shape)  # a new array each tick: callers may keep the last one
        # a stopped motor spins down with its lag whatever it is told: its command is 0
        _sanitize_commands(np.ascontiguousarray(np.asarray(motor_cmd, dtype=float).reshape(cmd.shape)),
                           self.motor_stopped, cmd)
        self.motor_cmd = cmd
        period_s = self.period_us * 1e-6
        wind = self.wind.step(period_s, self.rng)
        if wind.shape != (self.n, 3):  # steady wind alone is (3,): one value for every vehicle
            wind = np.broadcast_to(wind, (self.n, 3))
        self.wind_ned_m_s = np.ascontiguousarray(wind)
        self._levelled = step_period(self.model, self.x, cmd, self.wind_ned_m_s, self.thrust_scale, self.dt_s,
                                     self.substeps, self.config.ground, self.on_ground, self.accel_ned_m_s2,
                                     self.body, self.level_rate_frd_rad_s)
        self.battery.step(cmd, period_s)
        self.tick += 1
