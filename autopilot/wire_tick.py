"""The flight process's tick in ONE compiled call: the SITL's datagram in, the answer's bytes out.

Issue 14 ("one compiled call per side per tick"). At ``--speed 1`` a tick's CPU was mostly the
interpreter between the kernels: the typed samples decoded from the parsed arrays, the estimator's
and the core's Python around their one call each, the answer's packing (README "Performance").
:func:`wire_tick` makes the critical path one call on the arrays those steps already share:

1. the datagram parsed into the link's arrays (``hil_frames.parse_tick``);
2. the lockstep's checks (a new tick from the SITL: a resend is the general path's, answered from its store);
3. the pipeline's control step (``pipeline.tick_dt_s``), the estimator's magnetometer and barometer
   samples taken (``Estimator._take_mag``, ``_take_baro``), its clock (``Estimator._tick``), its prediction,
   fusions and read-out (``eskf_kernels.tick``) into the arrays of the next estimate;
4. the flight core (``core._core_step``) on that estimate;
5. the HIL_ACTUATOR_CONTROLS packed (``hil_frames.pack_answer``).

Each is the very kernel the general path calls, on the same arrays, in the same order, so the numbers are
the same (the reference flights' logs are byte for byte those of the general path,
tests/unit/test_wire_tick.py). The scalars the Python methods keep (the link's last tick, the estimator's
clock, the pipeline's step) live in small arrays both paths read and write (``SimLink.clock``,
``Estimator.clock``, ``TickPipeline.clock``).

:class:`WireTick` calls it when the general path would run nothing else on the tick: the estimator
aligned, no parameter changed, the core prepared for the commanders' decision and its failure detector
for the tick's step. It declines (:data:`BAIL`, before anything is written but the parsed arrays, which the
general path parses again) a datagram the compiled parser refuses, a tick with a new GPS fix (its fusion
is Python, one tick in 25), a resend, a first tick, and a step the detector is not prepared for; then the
general path (``SimLink.tick_from``, ``TickPipeline.fly``) takes the same datagram. A tick whose
wrench the fast allocation cannot serve (a saturated or failed rotor) comes back as :data:`ALLOC` after the
core's kernel: the general allocator (numpy) completes it in Python, as ``FlightCore.run`` does.

What the answer does not wait for (the commanders, at their rate; the log) runs after it, from the typed
records built from the same arrays (``SimLink.samples``, ``EstimatedState``), as before.
"""

from __future__ import annotations

import numba
import numpy as np
from numba.extending import register_jitable

from autopilot import hil_frames as F
from autopilot.core import F_CMD
from autopilot.core import _core_step as core_step
from autopilot.estimation import eskf, eskf_kernels
from autopilot.estimation.eskf_kernels import _F_ACCEL, _F_ALT_IN, _F_GYRO, _F_MAG_IN, BARO, MAG, PREDICT, STATE
from autopilot.hil_link import ARMED_FLAG, CLK_FLAGS, CLK_LAST_GPS_US, CLK_LAST_TIME_US, LOCKSTEP_FLAG, MODE_CUSTOM
from autopilot.messages import EstimatedState
from autopilot.pipeline import DT_DEFAULT_S, DT_MAX_S, DT_MIN_S, TickResult
from mav6 import atmosphere

BAIL = 0  # not served: nothing done but the parse, the general path takes the datagram
ALLOC = -1  # estimated and the core's kernel run, but the general allocator must complete the step

_NEVER_US = eskf._NEVER_US
_altitude_m = register_jitable(atmosphere.altitude_m_float)  # (the estimator's own function, compiled here too)


@numba.njit(cache=True)
def wire_tick(rx, payload, values, ints, link_clock, ef, efo, ei, eio, eb, ebo, buf_t, est_clock, est_const, cf, ci,
              cb, n_rotors, pipe_clock, pipe_dt, tx, hil_flags, sysid, compid,
              cfo, cio, cbo, n_bytes, state_f, state_b, det_dt, armed, mode, seq):
    """One tick of the flight process (see the module docstring): returns the answer's length in ``tx``,
    :data:`BAIL` or :data:`ALLOC`. ``ef``/``efo`` … the estimator's arenas, ``state_f``/``state_b`` the buffers of
    the next estimate's arrays (``eskf._state_arrays``), ``cf``/``cfo`` … the core's with the offset rows of the
    slot this step writes; ``det_dt`` the step the failure detector's scalars are made for; ``armed``, ``mode``,
    ``hil_flags``, ``seq``, ``sysid``, ``compid`` the answer's. (The arguments up to ``compid`` are the same from
    tick to tick: :class:`WireTick` passes them as one tuple.)

    (The number of vehicles, one, is the estimate's buffer's length over its fields', and the answer's flags an
    argument: a constant passed to another kernel is typed as a literal, which would make numba compile that
    kernel again for it, here, and cache a second copy: the core's 23 s.)"""
    n = state_b.shape[0] // eskf.STATE_BOOLS
    flags = F.parse_tick(rx, n_bytes, payload, values, ints)
    if flags == F.NOT_FAST or not flags & F.SENSOR or not flags & F.IMU_OK:
        return BAIL
    t = ints[F.T_SENSOR]
    if t <= link_clock[CLK_LAST_TIME_US]:
        return BAIL
    if flags & F.GPS_OK and ints[F.T_GPS] != link_clock[CLK_LAST_GPS_US]:
        return BAIL
    t_est = est_clock[eskf.CLK_T_US]
    if t_est == _NEVER_US or t <= t_est:
        return BAIL
    last = pipe_clock[0]
    dt_s = DT_DEFAULT_S if last < 0 else min(max((t - last) * 1e-6, DT_MIN_S), DT_MAX_S)
    if dt_s != det_dt:
        return BAIL
    # ---- the tick is ours from here: SimLink._accept, TickPipeline.fly
    link_clock[CLK_LAST_TIME_US] = t
    link_clock[CLK_FLAGS] = flags
    pipe_clock[0] = t
    pipe_dt[0] = dt_s
    # Estimator.step: the samples taken (_take_mag, _take_baro), then _tick's clock and its one call
    stages = PREDICT | STATE
    if flags & F.MAG_OK and t != est_clock[eskf.CLK_LAST_MAG_US]:
        est_clock[eskf.CLK_LAST_MAG_US] = t
        for j in range(3):
            ef[efo[_F_MAG_IN] + j] = values[F.V_MAG + j]
        stages |= MAG
    if flags & F.BARO_OK and t != est_clock[eskf.CLK_LAST_BARO_US]:
        est_clock[eskf.CLK_LAST_BARO_US] = t
        ef[efo[_F_ALT_IN]] = _altitude_m(values[F.V_PRESSURE])
        stages |= BARO
    for j in range(3):
        ef[efo[_F_ACCEL] + j] = values[F.V_ACC + j]
        ef[efo[_F_GYRO] + j] = values[F.V_GYR + j]
    est_clock[eskf.CLK_HAVE_IMU] = 1
    dt_est = min((t - t_est) * 1e-6, eskf._DT_MAX_S)
    est_clock[eskf.CLK_T_US] = t
    h = est_clock[eskf.CLK_BUF_HEAD]
    n_buf = buf_t.shape[0]
    buf_t[h] = t
    est_clock[eskf.CLK_BUF_HEAD] = (h + 1) % n_buf
    fake_due = t - est_clock[eskf.CLK_T_FAKE_US] >= eskf._FAKE_POS_PERIOD_US
    if fake_due:
        est_clock[eskf.CLK_T_FAKE_US] = t
    # (the views eskf._state_arrays makes)
    pos, vel, q = state_f[:3 * n].reshape((n, 3)), state_f[3 * n:6 * n].reshape((n, 3)), \
        state_f[6 * n:10 * n].reshape((n, 4))
    eul, omega = state_f[10 * n:13 * n].reshape((n, 3)), state_f[13 * n:16 * n].reshape((n, 3))
    acc, bg = state_f[16 * n:19 * n].reshape((n, 3)), state_f[19 * n:].reshape((n, 3))
    eskf_kernels.tick(ef, efo, ei, eio, eb, ebo, n, n_buf, stages, est_const[eskf.CON_GRAVITY_D], dt_est, h, fake_due,
                      t, est_clock[eskf.CLK_AID_TOUT_US], est_const[eskf.CON_NOAID_VAR],
                      est_const[eskf.CON_TILT_ALIGN_VAR], t, t, est_clock[eskf.CLK_RESET_TOUT_US], pos, vel, q, eul,
                      omega, acc, bg, state_b[:n], state_b[n:2 * n], state_b[2 * n:3 * n], state_b[3 * n:])
    # FlightCore.run
    if not core_step(t, dt_s, pos, vel, q, eul, omega, acc, cf, cfo, ci, cio, cb, cbo, n, n_rotors):
        return ALLOC
    cmd = cf[cfo[F_CMD]:cfo[F_CMD] + n_rotors]
    return F.pack_answer(tx, payload, t, cmd, armed, mode, hil_flags, seq, sysid, compid)


class WireTick:
    """The flight process's ticks through :func:`wire_tick` when they can be (see the module docstring)."""

    def __init__(self, process, link) -> None:
        """``process``: the ``autopilot.runner.FlightProcess``; ``link``: its ``autopilot.hil_link.SimLink``."""
        self.process, self.link = process, link
        pipe = process.pipeline
        # one vehicle, the filter flying (the truth estimator reads HIL_STATE_QUATERNION: the general path's)
        self.usable = pipe.n == 1 and pipe.estimator_kind == "ekf" and not link.want_truth
        self._ready = None  # what fly() last found the core and its detector prepared for (see there)
        self._flown = None  # what after() needs of the tick fly() answered
        self._static = ()  # wire_tick's arguments that stay, and what the decision fly() checked makes them
        self._armed, self._mode, self._det_dt = False, 0, np.nan
        self.ticks = 0  # counters: ticks served here (of which completed by the general allocator), declined
        self.allocated = 0
        self.declined = 0

    def fly(self, n_bytes: int) -> bool:
        """Fly and answer the SITL's datagram of ``n_bytes`` in the link's receive buffer (then :meth:`after`);
        False when the general path must take it (nothing done)."""
        process = self.process
        pipe, ekf, core = process.pipeline, process.ekf, process.core
        if not ekf._all_aligned or pipe.params.version != pipe._param_version:
            self.declined += 1
            return False
        d = pipe.decision
        p = core._prep
        det = core.detector
        prepared = det._prepared
        ready = self._ready
        if ready is None or ready[0] is not p or ready[1] is not d or ready[2] != core._generation \
                or ready[3] is not prepared:
            # (checked once per decision: the identity tests of FlightCore.run's, and the detector's scalars
            # made for its configuration; the step is compared in the kernel)
            if p is None or p.generation != core._generation or not p.made_for(
                    d.setpoint, d.flying, d.armed, d.overrides, d.available, d.force_loops, d.no_position,
                    d.ground_contact) or prepared[1] is not det.config or prepared[2] is not det._k:
                self.declined += 1
                return False
            self._ready = (p, d, core._generation, prepared)
            self._static = self._static_args()  # (an arena rebuilt by a configuration: a new generation too)
            self._armed = armed = bool(d.armed[0])
            self._mode = MODE_CUSTOM | (ARMED_FLAG if armed else 0)
            self._det_dt = np.nan if prepared[0] is None else prepared[0]
        if not p.all_armed:
            det.reset(~core._dec.armed)  # (as FlightCore.run; the same again if the kernel declines)
        arrays = ekf._next_state
        if arrays is None:
            ekf.prepare_state()
            arrays = ekf._next_state
        o = core._slots[core._slot]
        link = self.link
        armed, mode = self._armed, self._mode
        got = wire_tick(*self._static, o.f_off, o.i_off, o.b_off, n_bytes, arrays[0].base, arrays[7].base,
                        self._det_dt, armed, mode, link.mav.seq)
        if got == BAIL:
            self.declined += 1
            return False
        self.ticks += 1
        ekf._next_state = None  # (taken, as Estimator._tick takes it)
        t_us = int(link._ints[F.T_SENSOR])
        health = result = None
        if got == ALLOC:
            self.allocated += 1
            health, result = core.general_allocation(o, p, arrays[4])
            mav = link.mav
            got = F.pack_answer(link._tx, link._payload, t_us, o.cmd[0], armed, mode, LOCKSTEP_FLAG, mav.seq,
                                mav.srcSystem, mav.srcComponent)
        core._ran = (o, d.setpoint, health, result)
        commander = process.commander
        link.send_answer(t_us, got, commander.take_sim_injections() if commander.sim_injections else ())
        self._flown = (t_us, arrays, o, d, armed)
        return True

    def _static_args(self) -> tuple:
        """:func:`wire_tick`'s arguments that stay from tick to tick (up to ``compid``)."""
        link, ekf, core, pipe = self.link, self.process.ekf, self.process.core, self.process.pipeline
        ef, ei, eb = ekf._f, ekf._i, ekf._b
        mav = link.mav
        return (link._rx_array, link._payload, link._values, link._ints, link.clock, ef.buffer, ef.offsets, ei.buffer,
                ei.offsets, eb.buffer, eb.offsets, ekf._buf_t, ekf.clock, ekf.constants, core._f.buffer,
                core._i.buffer, core._b.buffer, core.n_rotors, pipe.clock, pipe.dt, link._tx, LOCKSTEP_FLAG,
                mav.srcSystem, mav.srcComponent)

    def after(self, now_wall_s: float) -> None:
        """``FlightProcess.after`` for the tick :meth:`fly` answered. At a tick between two of the commanders'
        decisions whose row the log does not want (the ULog's are at the decisions) nothing of the records is
        made: the samples that came are held for the next decision (``TickPipeline.between_decisions``), as
        the general path does. Else the tick's records are made from the arrays (``SimLink.samples``, the
        estimate's views) and ``FlightProcess.after`` runs on them."""
        t_us, arrays, o, d, armed = self._flown
        process, link = self.process, self.link
        pipe = process.pipeline
        flags = int(link.clock[CLK_FLAGS])
        # (pipe.deciding_next, read here without its call: a Python call a tick costs most at --speed 1)
        if pipe._ticks_to_decision > 1 and not process.log_wants(t_us, armed, False):
            process._flown = None
            process.ticks += 1
            if flags & _HELD:
                tick = link.samples(flags, t_us, False)
                pipe.between_decisions(tick.mag, tick.baro, None, tick.battery)
            else:
                pipe.between_decisions(None, None, None, None)
            return
        process._flown = TickResult(o.cmd, d.armed.copy(), EstimatedState(t_us, *arrays), d,
                                    link.samples(flags, t_us, False), t_us)
        process.after(now_wall_s)


_HELD = F.MAG_OK | F.BARO_OK | F.BATTERY  # the samples a tick between two decisions holds for the next


__all__ = ["ALLOC", "BAIL", "WireTick", "wire_tick"]
