"""Scratch runs that make numba load (or, on a cold cache, compile) the autopilot's kernels.

Numba loads a cached kernel on its first call (about 0.4 s in all here), and
compiles it first when the cache is cold (``mav6.kernels``). Done before the
simulator link opens, the first real tick costs what every tick does. Each
function below runs on throw-away state: the real FlightProcess starts from
its own, and parameters are read, never written.

``estimator`` and ``core`` are the two groups that ``mav6.kernels`` compiles
in parallel processes, one per core (10.6–11.5 and 12.1–12.8 s of CPU on an empty cache,
AMD EPYC, 2026-12-18: the estimator's tick kernel made its group the larger
until its barometer update, which used to ride with the core, came back to it);
``everything`` is what the flight process itself runs once the cache is warm.
"""

from __future__ import annotations

import numpy as np

from autopilot.messages import BaroSample, EstimatedState, GpsSample, ImuSample, MagSample
from mav6.atmosphere import GRAVITY_M_S2


def _samples(t_us: int) -> tuple[ImuSample, MagSample, BaroSample, GpsSample]:
    one = np.ones(1)
    return (ImuSample(t_us, np.array([[0.0, 0.0, -GRAVITY_M_S2]]), np.zeros((1, 3))),
            MagSample(t_us, np.array([[0.21, 0.0, 0.43]])),
            BaroSample(t_us, 1013.25 * one, 15.0 * one),
            GpsSample(t_us, 47.0 * one, 8.0 * one, 500.0 * one, np.zeros((1, 3)), 3 * one.astype(int),
                      10 * one.astype(int), 0.5 * one, 0.8 * one))


def _estimator():
    from autopilot.estimation import Estimator, EstimatorConfig
    from autopilot.registry import build_registry

    return Estimator(1, EstimatorConfig.from_params(build_registry()))


def estimator() -> None:
    """The tick's prediction and read-out (one kernel, ``eskf_kernels.tick``) and the magnetometer, baro and
    GPS updates (they share their sub-kernels)."""
    ekf = _estimator()
    for k in (1, 2):
        imu, mag, baro, gps = _samples(k * 4000)
        ekf.predict(imu)
        ekf.fuse_mag(mag)
        ekf.fuse_baro(baro)
        ekf.fuse_gps(gps)
    ekf.state()


def core() -> None:
    """Phases, law, allocation, failure detector and the core's glue, on a vehicle hovering at rest."""
    from autopilot.commander import Commander
    from autopilot.core import FlightCore
    from autopilot.registry import build_registry
    from mav6.vehicle import DEFAULT_VEHICLE, load_vehicle

    params = build_registry()
    rotors = load_vehicle(DEFAULT_VEHICLE).rotors
    fc = FlightCore(rotors, params, 1)
    commander = Commander(params, len(rotors))
    z3, ok = np.zeros((1, 3)), np.ones(1, dtype=bool)
    est = EstimatedState(time_us=8000, pos_ned_m=z3, vel_ned_m_s=z3, q_ned_frd=np.array([[1.0, 0, 0, 0]]),
                         euler_rad=z3, omega_frd_rad_s=z3, accel_ned_m_s2=z3, gyro_bias_frd_rad_s=z3,
                         attitude_ok=ok, velocity_ok=ok, position_ok=ok, heading_ok=ok)
    decision = commander.on_estimate(est, None, 8000, 0.0)
    for _ in range(2):
        fc.step(est, decision.setpoint, ok, ok, 0.004, decision.overrides, decision.available,
                decision.force_loops, decision.no_position, decision.ground_contact)
    link_codec()


def everything(rotors, params) -> None:
    """Every per-tick kernel through the real FlightProcess.step, on a scratch vehicle."""
    from autopilot.hil_link import SimTick
    from autopilot.runner import FlightProcess

    scratch = FlightProcess(rotors, params, "ekf")
    for k in range(3):
        imu, mag, baro, gps = _samples((k + 1) * 4000)
        scratch.step(SimTick(imu, mag, baro, gps, None, None), 0.0)
    est = scratch.ekf.state()
    decision = scratch.commander.on_estimate(est, scratch._origin(), 4 * 4000, 0.0)
    yes = np.ones(1, dtype=bool)
    scratch.core.step(est, decision.setpoint, yes, yes, 0.004, decision.overrides, decision.available,
                      decision.force_loops, decision.no_position, decision.ground_contact)
    link_codec()
    _fly_wire(FlightProcess(rotors, params, "ekf"))


def wire() -> None:
    """The flight process's tick in one call (``autopilot.wire_tick``), which calls the estimator's and the
    core's kernels (compiled first: ``mav6.kernels``' "wire" group needs theirs)."""
    from autopilot.registry import build_registry
    from autopilot.runner import FlightProcess
    from mav6.vehicle import DEFAULT_VEHICLE, load_vehicle

    params = build_registry()
    _fly_wire(FlightProcess(load_vehicle(DEFAULT_VEHICLE).rotors, params, "ekf"))


def _fly_wire(scratch) -> None:
    """``WireTick.fly`` of a scratch flight process (made ready by a few ticks of the general path) on a
    SITL datagram in a real ``SimLink``'s buffer: the argument types the flight process passes. Its
    socket is bound to an ephemeral port and sends nothing (no SITL is its peer)."""
    from autopilot.hil_link import SimLink, SimTick
    from autopilot.wire_tick import WireTick
    from mav6.link.fast_mavlink import frame
    from mav6.link.urls import UdpAddress

    for k in range(3):
        scratch.step(SimTick(*_samples((k + 1) * 4000), None, None), 0.0)
    link = SimLink(UdpAddress("in", "127.0.0.1", 0), want_truth=False)
    try:
        link.last_time_us = 3 * 4000
        data = frame(link.mav, "HIL_SENSOR", 4 * 4000, 0.0, 0.0, -GRAVITY_M_S2, 0.0, 0.0, 0.0, 0.21, 0.0, 0.43,
                     1013.25, 0.0, 0.0, 15.0, 0x1FFF, 0)
        link._rx[:len(data)] = data
        wire = WireTick(scratch, link)
        wire.fly(len(data))
        wire.warm_up_loop()
    finally:
        link.close()


def link_codec() -> None:
    """The simulator link's compiled codec (``autopilot.hil_frames``) on a datagram as the SITL sends it,
    with the argument types ``SimLink`` passes (a bytearray's buffer, float64 motor commands)."""
    from autopilot import hil_frames
    from mav6.link.fast_mavlink import frame
    from mav6.link.mavlink_io import new_codec

    mav = new_codec(1, 200)
    data = bytearray(frame(mav, "HIL_SENSOR", 4000, *([0.0] * 13), 0, 0)
                     + frame(mav, "HIL_GPS", 4000, 3, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 9))
    payload = hil_frames.new_payload()
    hil_frames.parse_tick(np.frombuffer(data, dtype=np.uint8), len(data), payload, np.zeros(hil_frames.VALUES),
                          np.zeros(hil_frames.INTS, dtype=np.int64))
    hil_frames.pack_answer(np.zeros(hil_frames.MAX_PAYLOAD + 16, dtype=np.uint8), payload, 4000, np.zeros(6), True,
                           129, 1, 0, 1, 1)
