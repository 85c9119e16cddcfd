"""The compiled motor-failure detector and the allocator's compiled fast path, by their properties.

The detector runs on seeded synthetic flights (N = 1 and N = 4, 4 s at 250 Hz): hover-like
estimates with noise, motor commands that follow a wandering wrench through the allocator, a rotor
that loses all, half or none of its thrust part-way (its effect shows in the measured body rate and
specific force), take-off thresholds crossed, and a disarm that resets part of the batch. A loss is
declared for the right motor, FD_ACT_TIME after the loss (within three ticks), with its effectiveness; a healthy
flight never is. (These replaced a frozen copy of the numpy detector the kernel replaced: README
"Design notes", one definition per formula.) The allocator's fast path is compared with its own
general path, which still runs whenever the fast path declines.
"""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.allocation import Allocator
from autopilot.fault_detection import (
    G_M_S2,
    DetectorConfig,
    MotorFailureDetector,
    MotorHealth,
)
from autopilot.registry import build_registry
from mav6.quat import quat_from_euler, quat_to_dcm
from mav6.vehicle import load_vehicle

RTOL = 1e-9
DT_S = 0.004
VEHICLE = load_vehicle()


def _params() -> dict[str, float]:
    return build_registry().values()


def _setup(n: int):
    params = _params()
    alloc = Allocator.from_params(VEHICLE.rotors, params)
    cfg = DetectorConfig.from_params(params)
    w_max = float(params["MDL_OMEGA_MAX"])
    return alloc, cfg, w_max, MotorFailureDetector(alloc, w_max, cfg, n)


def _close(a, b, what):
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype == bool or np.issubdtype(a.dtype, np.integer):
        np.testing.assert_array_equal(a, b, err_msg=what)
    else:
        scale = max(float(np.max(np.abs(b), initial=0.0)), 1e-300)
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=RTOL * 1e-3 * scale, err_msg=what)


def _flight(n: int, motor: int, thrust: float, seed: int, ticks: int = 1000):
    """Seeded closed-ish loop: the allocator turns a wandering wrench into commands; the
    'measured' body rate and specific force follow what the rotors (one of them weakened from
    tick 300 on) deliver, plus noise. Yields the detector inputs per tick."""
    alloc, cfg, w_max, det = _setup(n)
    rng = np.random.default_rng(seed)
    inertia = cfg.inertia_kg_m2
    omega = np.zeros((n, 3))
    eul = np.zeros((n, 3))
    cmd = np.zeros((n, alloc.n_rotors))
    rotor_w = np.zeros((n, alloc.n_rotors))
    for t in range(ticks):
        time_us = 1_000_000 + t * int(DT_S * 1e6)
        climb = min(1.0, t / 100.0)  # spin-up: crosses ACTIVE_THRUST_FRAC
        hover = cfg.mass_kg * G_M_S2 * (0.3 + 0.75 * climb)
        thrust_n = hover + 0.5 * rng.standard_normal(n)
        torque = 0.01 * rng.standard_normal((n, 3)) - inertia * 5.0 * omega
        h = np.ones((n, alloc.n_rotors))
        health_h = det.h if t > 0 else h
        res = alloc.allocate(thrust_n, torque, effectiveness=health_h.copy())
        eff = np.ones((n, alloc.n_rotors))
        if t >= 300:
            eff[:, motor] = thrust
        rotor_w += (1.0 - np.exp(-DT_S / 0.03)) * (w_max * cmd - rotor_w)
        f_del = (rotor_w / w_max) ** 2 * alloc.f_max_n * eff
        w = f_del @ alloc.B.T
        domega = (w[:, 1:] - np.cross(omega, inertia * omega)) / inertia
        omega = omega + DT_S * domega + 1e-3 * rng.standard_normal((n, 3))
        eul = eul + DT_S * omega
        q = quat_from_euler(eul[:, 0], eul[:, 1], eul[:, 2])
        spec_frd = np.zeros((n, 3))
        spec_frd[:, 2] = -w[:, 0] / cfg.mass_kg + 0.2 * rng.standard_normal(n)
        accel_ned = np.einsum("vij,vj->vi", quat_to_dcm(q), spec_frd) + np.array([0.0, 0.0, G_M_S2])
        flying = np.full(n, t > 20)
        armed = np.ones(n, dtype=bool)
        if t == 800 and n > 1:
            armed[1] = False
        yield time_us, q, accel_ned, omega, cmd.copy(), flying, armed, det
        cmd = res.command.copy()


FAULT_TICK = 300  # _flight weakens the motor from this tick on
FAULT_US = 1_000_000 + FAULT_TICK * int(DT_S * 1e6)
TICK_US = int(DT_S * 1e6)


@pytest.mark.parametrize("n", [1, 4])
@pytest.mark.parametrize("motor, thrust", [(0, 0.0), (3, 0.5), (4, 0.5), (1, 1.0)])
def test_a_lost_motor_is_declared_in_time_and_a_healthy_flight_never(n, motor, thrust):
    """Every vehicle loses the same motor's thrust down to ``thrust`` at FAULT_TICK (1.0: healthy).
    A loss is declared for that motor alone, in every vehicle, no sooner than FD_ACT_TIME after the
    fault (the persistence) and at most three ticks later, with its effectiveness estimated; a healthy flight is
    never declared; a disarm forgets the failure of that vehicle only."""
    persist_us = int(round(_setup(1)[1].persist_s * 1e6))
    declared_us = np.full(n, -1)
    for time_us, q, accel, omega, cmd, flying, armed, det in _flight(n, motor, thrust, seed=11 + 7 * motor + n):
        if (~armed).any():
            assert det.failed[1].any() == (thrust < 1.0)
            det.reset(~armed)
            assert not det.failed[1].any() and det.failed[0].any() == (thrust < 1.0)
        health = det.update(time_us, q, accel, omega, cmd, DT_S, flying)
        assert isinstance(health, MotorHealth)
        newly = health.newly_failed.any(axis=1)
        declared_us = np.where(newly & (declared_us < 0), time_us, declared_us)
    if thrust == 1.0:
        assert (declared_us < 0).all() and not det.failed.any()
        return
    delay_us = declared_us - FAULT_US
    assert (delay_us >= persist_us).all() and (delay_us <= persist_us + 3 * TICK_US).all(), delay_us  # 8 ms seen
    expect = np.zeros(6, dtype=bool)
    expect[motor] = True
    keep = [v for v in range(n) if v != 1]  # vehicle 1 was disarmed (and reset) after its declaration
    np.testing.assert_array_equal(det.failed[keep], np.tile(expect, (len(keep), 1)))
    np.testing.assert_allclose(det.h[keep, motor], thrust, atol=0.1)


@pytest.mark.parametrize("n", [1, 4])
def test_allocator_fast_path_matches_the_general_path(n):
    """The compiled unsaturated fast path of Allocator.allocate gives the numpy path's result (the
    code that runs when ``_allocate_fast`` declines, unchanged), on seeded wrenches that are in
    range, saturated, with weak or unavailable rotors, with and without the optional arguments."""
    alloc = Allocator.from_params(VEHICLE.rotors, _params())
    general = Allocator.from_params(VEHICLE.rotors, _params())
    general._allocate_fast = lambda *args: None
    rng = np.random.default_rng(5 + n)
    hover = VEHICLE.body.mass_kg * G_M_S2
    fast_used = 0
    for t in range(400):
        thrust_n = hover * (1.0 + (0.2 if t % 5 else 1.5) * rng.standard_normal(n))
        torque = (0.05 if t % 7 else 1.0) * rng.standard_normal((n, 3))
        h = np.ones((n, alloc.n_rotors))
        avail = np.ones((n, alloc.n_rotors), dtype=bool)
        if t % 11 == 0:
            h[rng.integers(n), rng.integers(alloc.n_rotors)] = rng.choice([0.0, 0.5, 1.2])
        if t % 13 == 0:
            avail[rng.integers(n), rng.integers(alloc.n_rotors)] = False
        kwargs = ({}, {"effectiveness": h}, {"available": avail}, {"available": avail, "effectiveness": h})[t % 4]
        a = alloc.allocate(thrust_n, torque, **kwargs)
        b = general.allocate(thrust_n, torque, **kwargs)
        fast_used += alloc._allocate_fast(thrust_n, torque, kwargs.get("available"),
                                          kwargs.get("effectiveness")) is not None
        for name in a.__dataclass_fields__:
            _close(getattr(a, name), getattr(b, name), f"{name} at {t}")
    assert 100 < fast_used < 400
