"""The batch (in-process, vectorised, no sockets) flies the very same flight as the
real SITL and autopilot processes in lockstep over MAVLink.

Stated tolerance: none. With the same seed and no dispersion, the batch
applies the wire's roundings (mav6.hil_wire) and runs the same functions, so
the truth trajectories are equal bit for bit; and so with the batch's vectorised
scripted goto (autopilot.pipeline.ScriptedGotos) as with one real commander
per vehicle (autopilot.pipeline.Commanders).
"""

from __future__ import annotations

import re

import numpy as np

from gcs_tools.batch import BatchConfig, run_batch
from sitl.log import read_log
from tests.support import free_instance, start, stop

DURATION_S = 30.0  # take-off, Table I phases 1-3 and most of the y leg


def _lockstep_flight(tmp_path, speed: str, duration_s: float) -> tuple[dict, str]:
    """The real processes' ``--goto 15,20,30`` flight (seed 4): the SITL's truth log, the autopilot's stderr."""
    n = free_instance()
    log = tmp_path / f"lockstep-{speed}.csv"
    autopilot = start("autopilot", "-i", str(n), "--no-gcs", "--goto", "15,20,30")
    sitl = start("sitl", "-i", str(n), "--speed", speed, "--duration", str(duration_s), "--seed", "4",
                 "--log", str(log))
    try:
        sitl.wait(timeout=300)
    finally:
        _, sitl_err = stop(sitl)
        _, autopilot_err = stop(autopilot)
    assert sitl.returncode == 0, sitl_err
    return read_log(log), autopilot_err


def test_batch_flight_equals_the_lockstep_mavlink_flight(tmp_path):
    truth, _ = _lockstep_flight(tmp_path, "max", DURATION_S)
    lockstep = np.stack([truth["x_m"], truth["y_m"], truth["z_m"]], axis=1)
    lockstep_att = np.stack([truth["qw"], truth["qx"], truth["qy"], truth["qz"]], axis=1)

    batch = run_batch(BatchConfig(n=1, duration_s=DURATION_S, seed=4, record_every=1))
    assert batch.pos_ned_m.shape[0] == len(lockstep) == int(DURATION_S * 250)
    assert np.max(np.abs(lockstep[:, 2])) > 20.0  # it really flew
    np.testing.assert_array_equal(batch.pos_ned_m[:, 0], lockstep)
    from mav6.quat import quat_to_euler

    np.testing.assert_array_equal(batch.euler_rad[:, 0], quat_to_euler(lockstep_att))

    # the same flight through the one tick pipeline with the real commander (one per vehicle) instead of
    # its vectorised scripted goto: the commander's modes, failsafes and actions run, and decide the same
    real = run_batch(BatchConfig(n=1, duration_s=DURATION_S, seed=4, record_every=1, commander="real"))
    np.testing.assert_array_equal(real.pos_ned_m[:, 0], lockstep)


def test_a_paced_flight_through_the_compiled_loop_equals_the_batch(tmp_path):
    """At --speed 4 (a tick a wall millisecond, the SITL pacing) the autopilot serves the ticks between two of
    the commanders' decisions in its compiled loop (autopilot.wire_tick.serve_ticks: it waits, reads, flies
    and answers in compiled code), the others in one compiled call or the general path: the flight is the
    batch's, bit for bit, and the loop served most of it (the autopilot's last line says how)."""
    duration_s = 12.0
    truth, autopilot_err = _lockstep_flight(tmp_path, "4", duration_s)
    lockstep = np.stack([truth["x_m"], truth["y_m"], truth["z_m"]], axis=1)
    batch = run_batch(BatchConfig(n=1, duration_s=duration_s, seed=4, record_every=1))
    assert len(lockstep) == int(duration_s * 250) and np.max(np.abs(lockstep[:, 2])) > 5.0
    np.testing.assert_array_equal(batch.pos_ned_m[:, 0], lockstep)
    said = re.search(r"([\d,]+) ticks flown: ([\d,]+) in one compiled call \(([\d,]+) of them in its loop\)",
                     autopilot_err)
    assert said, autopilot_err[-2000:]
    flown, one_call, looped = (int(g.replace(",", "")) for g in said.groups())
    assert flown == len(lockstep)
    assert looped > 0.6 * flown  # four ticks in five between two decisions at 50 Hz, but GPS fixes and take-off
    assert one_call > 0.9 * flown
