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
from autopilot.messages import BaroSample, EstimatedState, MagSample
from autopilot.pipeline import DT_DEFAULT_S, DT_MAX_S, DT_MIN_S, TickResult
from mav6 import atmosphere
from mav6.link import libc

BAIL = 0  # not served: nothing done but the parse, the general path takes the datagram
ALLOC = -1  # estimated and the core's kernel run, but the general allocator must complete the step

_NEVER_US = eskf._NEVER_US
_HELD = F.MAG_OK | F.BARO_OK | F.BATTERY  # the samples a tick between two decisions holds for the next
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


# serve_ticks' out array and why it returned
(OUT_SERVED, OUT_WHY, OUT_BYTES, OUT_SEQ, OUT_HELD, OUT_T_MAG, OUT_T_BARO, OUT_T_BATTERY, OUT_RING,
 OUT_SIZE) = range(10)
WHY_DONE = 0  # the ticks asked for are served (the next decides)
WHY_TIME = 1  # the deadline came (the links' service) or poll() returned nothing or an error
WHY_LINKS = 2  # a ground-station link's socket is readable
WHY_DATAGRAM = 3  # a datagram the loop does not serve is in the buffer (OUT_BYTES long; from the peer or not)
WHY_ALLOC = 4  # a tick estimated and run by the core needs the general allocator (its datagram OUT_BYTES long)
RING = 64  # answers kept for resends (SimLink keeps 64 too)


@numba.njit(cache=True, nogil=True)  # (the GIL released while it waits: another thread may run)
def serve_ticks(rx, payload, values, ints, link_clock, ef, efo, ei, eio, eb, ebo, buf_t, est_clock, est_const, cf, ci,
                cb, n_rotors, pipe_clock, pipe_dt, tx, hil_flags, sysid, compid,
                cfo, cio, cbo, state_f, state_b, det_dt, armed, mode, seq,
                fds, sim_fd, peer, src, src_len, timespec, deadline_ns, max_ticks, ring_t, ring_n, ring, out):
    """Up to ``max_ticks`` ticks between two of the commanders' decisions, each as :func:`wire_tick` flies it,
    waiting for their datagrams and sending their answers here (``poll``, ``recvfrom``, ``sendto``:
    :mod:`mav6.link.libc`), until ``deadline_ns`` (``time.monotonic``'s clock). ``fds``: the simulator's socket,
    then the links' (``libc.pollfds``); ``peer``: the SITL's address. Each answer is kept in the ring (time,
    length, bytes; ``out[OUT_RING]`` the next row) for a resend. ``out``: the ticks served, why it returned
    (``WHY_*``), the length of a datagram left in ``rx`` for Python, the sequence number after, and the samples
    the ticks brought for the next decision (their flags OR-ed, the last magnetometer's, barometer's and
    battery's tick times). The estimate of each tick is written in ``state_f``/``state_b`` (the scratch set:
    nobody keeps it)."""
    out[OUT_SERVED] = 0
    out[OUT_BYTES] = 0
    out[OUT_WHY] = WHY_DONE
    nfds = fds.shape[0] // 4
    served = 0
    while served < max_ticks:
        now = libc.monotonic_ns(timespec)
        if now >= deadline_ns:
            out[OUT_WHY] = WHY_TIME
            break
        ready = libc.poll(fds, nfds, (deadline_ns - now + 999_999) // 1_000_000)
        if ready <= 0:
            out[OUT_WHY] = WHY_TIME
            break
        links = False
        for k in range(1, nfds):
            if fds[4 * k + 3] != 0:
                links = True
        if links:
            out[OUT_WHY] = WHY_LINKS
            break
        src_len[0] = src.shape[0]
        n = libc.recvfrom(sim_fd, rx, libc.MSG_DONTWAIT, src, src_len)
        if n < 0:
            out[OUT_WHY] = WHY_TIME
            break
        got = BAIL if not libc.same_address(src, peer, False) else wire_tick(
            rx, payload, values, ints, link_clock, ef, efo, ei, eio, eb, ebo, buf_t, est_clock, est_const, cf, ci,
            cb, n_rotors, pipe_clock, pipe_dt, tx, hil_flags, sysid, compid, cfo, cio, cbo, n, state_f, state_b,
            det_dt, armed, mode, seq)
        if got <= 0:
            out[OUT_BYTES] = n
            out[OUT_WHY] = WHY_DATAGRAM if got == BAIL else WHY_ALLOC
            break
        libc.sendto(sim_fd, tx, got, 0, peer)  # (an error: the SITL resends, as SimLink._send lets it)
        h = out[OUT_RING]
        ring_t[h] = ints[F.T_SENSOR]
        ring_n[h] = got
        ring[h, :got] = tx[:got]
        out[OUT_RING] = (h + 1) % ring_t.shape[0]
        seq = (seq + 1) % 256
        flags = link_clock[CLK_FLAGS]
        out[OUT_HELD] |= flags & _HELD
        t = ints[F.T_SENSOR]
        if flags & F.MAG_OK:
            out[OUT_T_MAG] = t
        if flags & F.BARO_OK:
            out[OUT_T_BARO] = t
        if flags & F.BATTERY:
            out[OUT_T_BATTERY] = t
        served += 1
        out[OUT_WHY] = WHY_DONE
    out[OUT_SERVED] = served
    out[OUT_SEQ] = seq
    return served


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
        self.ticks = 0  # counters: ticks served here (of which completed by the general allocator; in the
        self.allocated = 0  # compiled loop), declined
        self.looped = 0
        self.declined = 0
        # serve(): its buffers, the peer's address and the descriptors it polls, what it served and left
        self._out = np.zeros(OUT_SIZE, dtype=np.int64)
        self._src, self._src_len, self._timespec = np.zeros(16, np.uint8), np.zeros(1, np.int32), np.zeros(2, np.int64)
        self._peer, self._peer_sockaddr = None, None
        self._fds_of, self._fds = None, None
        self._alloc = None
        self.served = 0
        self.left: tuple[int, tuple[str, int]] | None = None

    def _prepared(self):
        """The core's preparation when the compiled call can fly the commanders' current decision (see the
        module docstring), else None."""
        process = self.process
        pipe, ekf, core = process.pipeline, process.ekf, process.core
        if not ekf._all_aligned or pipe.params.version != pipe._param_version:
            return None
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
                return None
            self._ready = (p, d, core._generation, prepared)
            self._static = self._static_args()  # (an arena rebuilt by a configuration: a new generation too)
            self._armed = armed = bool(d.armed[0])
            self._mode = MODE_CUSTOM | (ARMED_FLAG if armed else 0)
            self._det_dt = np.nan if prepared[0] is None else prepared[0]
        return p

    def fly(self, n_bytes: int) -> bool:
        """Fly and answer the SITL's datagram of ``n_bytes`` in the link's receive buffer (then :meth:`after`);
        False when the general path must take it (nothing done)."""
        p = self._prepared()
        if p is None:
            self.declined += 1
            return False
        ekf, core = self.process.ekf, self.process.core
        if not p.all_armed:
            core.detector.reset(~core._dec.armed)  # (as FlightCore.run; the same again if the kernel declines)
        arrays = ekf._next_state
        if arrays is None:
            ekf.prepare_state()
            arrays = ekf._next_state
        o = core._slots[core._slot]
        got = wire_tick(*self._static, o.f_off, o.i_off, o.b_off, n_bytes, arrays[0].base, arrays[7].base,
                        self._det_dt, self._armed, self._mode, self.link.mav.seq)
        if got == BAIL:
            self.declined += 1
            return False
        self._answer(got, p, o, arrays)
        return True

    def _answer(self, got: int, p, o, arrays) -> None:
        """The answer of a tick the kernel flew (``got``: its length, or :data:`ALLOC`: the general allocator
        completes the step first), sent and kept for a resend; what :meth:`after` needs of the tick."""
        process, link = self.process, self.link
        core, d = process.core, process.pipeline.decision
        self.ticks += 1
        process.ekf._next_state = None  # (taken, as Estimator._tick takes it)
        t_us = int(link._ints[F.T_SENSOR])
        health = result = None
        if got == ALLOC:
            self.allocated += 1
            health, result = core.general_allocation(o, p, arrays[4])
            mav = link.mav
            got = F.pack_answer(link._tx, link._payload, t_us, o.cmd[0], self._armed, self._mode, LOCKSTEP_FLAG,
                                mav.seq, mav.srcSystem, mav.srcComponent)
        core._ran = (o, d.setpoint, health, result)
        commander = process.commander
        link.send_answer(t_us, got, commander.take_sim_injections() if commander.sim_injections else ())
        self._flown = (t_us, arrays, o, d, self._armed)

    def serve(self, deadline_wall_s: float, link_fds: list[int]) -> int | None:
        """The ticks up to the commanders' next decision in one compiled loop (:func:`serve_ticks`: it waits
        for each datagram itself, until ``deadline_wall_s`` of ``time.monotonic``), when it can: a decision
        the compiled call flies, every vehicle armed, the log wanting no row of a tick between two decisions,
        nothing for the SITL (an INJECT_FAILURE) to send first (and, the runner's part, no event for the
        links). Returns why it stopped
        (``WHY_*``: a datagram it leaves in the buffer is :attr:`left`, (length, sender); a tick of
        ``WHY_ALLOC`` is answered by :meth:`complete` and then :meth:`after`), or None when it cannot run; the
        ticks it served are :attr:`served` and are done (held samples, the next estimate's arrays)."""
        self.served = 0
        process, link = self.process, self.link
        pipe, ekf, core, commander = process.pipeline, process.ekf, process.core, process.commander
        ttd = pipe._ticks_to_decision
        if ttd <= 1 or link.peer is None or commander.sim_injections \
                or ekf._next_state is not ekf._scratch_state:
            return None
        p = self._prepared()
        if p is None or not p.all_armed or process.log_wants(link.last_time_us, self._armed, False):
            return None
        o = core._slots[core._slot]
        served = self._loop(o, link_fds, int(deadline_wall_s * 1e9), ttd - 1)
        out = self._out
        why = int(out[OUT_WHY])
        if served:
            self.served = served
            self.ticks += served
            self.looped += served
            process.ticks += served
            held = int(out[OUT_HELD])
            core._ran = (o, pipe.decision.setpoint, None, None)
            pipe.between_decisions(
                MagSample(int(out[OUT_T_MAG]), link._mag) if held & F.MAG_OK else None,
                BaroSample(int(out[OUT_T_BARO]), link._pressure, link._temp) if held & F.BARO_OK else None, None,
                link.samples(F.BATTERY, int(out[OUT_T_BATTERY]), False).battery if held & F.BATTERY else None,
                ticks=served)
        if why == WHY_ALLOC:
            self._alloc = (p, o, ekf._next_state)
        if why in (WHY_DATAGRAM, WHY_ALLOC):
            self.left = (int(out[OUT_BYTES]), libc.address_of(self._src))
        return why

    def _loop(self, o, link_fds: list[int], deadline_ns: int, max_ticks: int) -> int:
        """:func:`serve_ticks` on the core's slot ``o`` and the estimator's scratch estimate (see :meth:`serve`)."""
        link = self.link
        if self._peer is not link.peer:
            self._peer, self._peer_sockaddr = link.peer, libc.sockaddr_in(*link.peer)
        if self._fds_of != link_fds:
            self._fds_of, self._fds = list(link_fds), libc.pollfds([link.fileno(), *link_fds])
        arrays = self.process.ekf._scratch_state
        out = self._out
        out[OUT_HELD] = 0
        served = serve_ticks(*self._static, o.f_off, o.i_off, o.b_off, arrays[0].base, arrays[7].base, self._det_dt,
                             self._armed, self._mode, link.mav.seq, self._fds, link.fileno(), self._peer_sockaddr,
                             self._src, self._src_len, self._timespec, deadline_ns, max_ticks, link.ring_t,
                             link.ring_n, link.ring, out)
        link.mav.seq = int(out[OUT_SEQ])
        return served

    def warm_up_loop(self) -> None:
        """:func:`serve_ticks` called once to serve nothing (max_ticks 0), with the argument types of
        :meth:`serve` (numba loads or compiles it before the clock starts)."""
        if self.link.peer is None:
            self.link.peer = ("127.0.0.1", 9)
        self._static = self._static or self._static_args()
        self._loop(self.process.core._slots[0], [], 0, 0)

    def complete(self) -> None:
        """Answer the tick :meth:`serve` stopped at with ``WHY_ALLOC`` (the general allocator first)."""
        p, o, arrays = self._alloc
        self._alloc = None
        self._answer(ALLOC, p, o, arrays)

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
        # (the commanders do not decide after this tick; read without a call: each costs most at --speed 1)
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


__all__ = ["ALLOC", "BAIL", "WireTick", "wire_tick"]
