"""The flight core: Table I phases, control law and allocation for N vehicles.

Pure: the runner (or a batch) hands it the estimate, the setpoint and what
the commander decided (who is flying, which motors are usable); it returns
motor commands. The same object serves the flight process (N = 1) and a
batch of N vehicles.

A setpoint *jump* larger than the phase tolerances (a new goto, the next
waypoint) restarts Table I's sequence for that vehicle; a setpoint that
moves smoothly (a landing descent, a semi-automatic stick, a streamed
trajectory) does not, so its loops stay closed.

Motor failures (:mod:`autopilot.fault_detection`): each step the detector
compares the previous step's commands with the wrench the estimate shows;
the allocator then uses its per-rotor effectiveness, so a weak rotor is
driven harder and a stopped one is left out (its partner and the other
pairs take its share). ``CoreOutput.motor_health`` tells the commander.
For ``FD_REC_TIME`` after a failure is declared, a body-rate damping torque
``-I·FD_REC_DAMP·ω`` is added to the law's torque: the paper's nested law
may command only ~2 rad/s² (its outer saturation), while the motor lag
(the partner spins up in ~30 ms) lets a lost rotor's torque build ~0.8 rad/s
of body rate first; the law alone would take ~0.5 s and ~15° to stop it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numba
import numpy as np

from autopilot.allocation import AllocationResult, Allocator, _fast_kernel
from autopilot.control import (
    AxisOverrides,
    ControlLaw,
    LawGains,
    LawOutput,
    PhaseConfig,
    Phases,
    Setpoint,
)
from autopilot.control.law import K_AZ1, K_AZ2, K_AZ_I_MAX, K_MG, K_TILT_CMIN, N_CHAINS, _law_kernel
from autopilot.control.phases import PHASE_ALT, PHASE_OFF, PHASE_PITCH_X, _phases_kernel
from autopilot.fault_detection import FD_PARAMS, DetectorConfig, MotorFailureDetector, MotorHealth, _detector_kernel
from autopilot.messages import EstimatedState
from autopilot.params import ParamDef
from mav6.kernel_math import wrap_pi
from mav6.records import record
from mav6.vehicle import RotorSpec

CORE_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("MOT_SPIN_ARM", 0.10, 0.0, 0.3, "", "Motor command while armed on the ground (idle spin)"),
    ParamDef("FD_REC_DAMP", 10.0, 0.0, 100.0, "1/s",
             "Body-rate damping added after a motor failure is declared (0: none)"),
    ParamDef("FD_REC_TIME", 2.0, 0.0, 30.0, "s", "How long the recovery damping stays after a motor failure"),
) + FD_PARAMS


@record
class CoreOutput:
    motor_cmd: np.ndarray  # (N, n) in [0, 1]
    phase: np.ndarray  # (N,) Table I phase, 0 when not flying
    law: LawOutput
    alloc: AllocationResult
    motor_health: MotorHealth


class FlightCore:
    def __init__(self, rotors: tuple[RotorSpec, ...], params: Mapping[str, float], n: int = 1) -> None:
        self.rotors, self.n = tuple(rotors), n
        self.law = ControlLaw(LawGains.from_params(params, self.rotors), n)
        self.phases = Phases(PhaseConfig.from_params(params), n)
        self.allocator = Allocator.from_params(self.rotors, params)
        self.idle_cmd = float(params["MOT_SPIN_ARM"])
        self._prev_sp: Setpoint | None = None
        self._thrust_limited = np.zeros(n, dtype=bool)
        self._thrust_n = np.zeros(n)
        self._thrust_manual = np.zeros(n, dtype=np.bool_)
        self.detector = MotorFailureDetector(self.allocator, float(params["MDL_OMEGA_MAX"]),
                                             DetectorConfig.from_params(params), n)
        self._last_cmd = np.zeros((n, self.allocator.n_rotors))
        self._recover_until_us = np.full(n, -1, dtype=np.int64)
        self._rec_damp = float(params["FD_REC_DAMP"])
        self._rec_us = int(round(params["FD_REC_TIME"] * 1e6))
        self._all_avail = np.ones((1, self.allocator.n_rotors), dtype=np.bool_)
        self._no_vehicle = np.zeros(n, dtype=np.bool_)  # (never written: a stand-in for "none")
        self._no_force = np.zeros((n, 4), dtype=np.bool_)
        self._tol = np.empty(6)  # the phase tolerances, packed for the kernel
        self._tol_of = None  # the PhaseConfig _tol was packed from
        # the arrays a step's kernel writes, two sets used in turn (_Slot): a step's outputs keep their values
        # through the next step, which reads them as its state, and are written again by the step after it
        self._slots = tuple(_Slot.new(self.law, n, self.allocator.n_rotors) for _ in range(2))
        self._slot = 0  # the set the next step writes
        self._prep: _Prepared | None = None  # the next run's arguments (prepare)
        self._ran: tuple | None = None  # what finish() completes (run)
        self._generation = 0  # counts configure() calls: a preparation made before one is stale

    def configure(self, params: Mapping[str, float]) -> None:
        """Rebuild gains, tolerances and the allocator after a parameter change (in flight too)."""
        self.law.set_gains(LawGains.from_params(params, self.rotors))
        self.phases.config = PhaseConfig.from_params(params)
        self.allocator = Allocator.from_params(self.rotors, params)
        self.idle_cmd = float(params["MOT_SPIN_ARM"])
        self.detector.configure(self.allocator, float(params["MDL_OMEGA_MAX"]), DetectorConfig.from_params(params))
        self._rec_damp = float(params["FD_REC_DAMP"])
        self._rec_us = int(round(params["FD_REC_TIME"] * 1e6))
        self._generation += 1

    def _jumped(self, sp: Setpoint) -> np.ndarray:
        """Which vehicles' setpoint jumped since the last step (the core kernel's own test, for tests)."""
        prev = self._prev_sp
        if prev is None:
            return np.ones(self.n, dtype=bool)
        c = self.phases.config
        out = np.empty(self.n, dtype=np.bool_)
        _jump_kernel(_f64(sp.pos_ned_m), _f64(prev.pos_ned_m), _f64(sp.yaw_rad), _f64(prev.yaw_rad),
                     float(c.alt_tol_m), float(c.y_tol_m), float(c.yaw_tol_rad), out)
        return out

    def step(self, est: EstimatedState, sp: Setpoint, flying: np.ndarray, armed: np.ndarray, dt_s: float,
             overrides: AxisOverrides | None = None, available: np.ndarray | None = None,
             force_loops: np.ndarray | None = None, no_position: np.ndarray | None = None,
             ground_contact: np.ndarray | None = None) -> CoreOutput:
        """One control step: ONE compiled call (``_core_kernel``) for the phases, the law, the failure
        detector, the recovery damping, the allocation and the motor commands, in that order; the
        general allocator (numpy) only where the fast one cannot serve (a saturated wrench, a weak or
        unavailable rotor). :meth:`run` then :meth:`finish`.

        Parameters
        ----------
        flying : (N,) bool — the law flies (else motors idle when armed, off when not).
        armed : (N,) bool
        available : (N, n) bool, motors the allocator may use (None = all).
        force_loops : (N, 4) bool, axes (altitude, yaw, roll/y, pitch/x) whose loops stay closed
            whatever the phase: the semi-automatic axes, whose coordinate the pilot flies.
        no_position : (N,) bool, vehicles without a horizontal position estimate: their x/y
            loops stay open (attitude held level), whatever the phase.
        ground_contact : (N,) bool, vehicles the land detector sees touching down (asked down, not
            moving): their motor-failure detector holds, as on the ground (the ground's push on one
            leg reads as a lost rotor's torque), while the law keeps flying.
        """
        self.run(est, sp, flying, armed, dt_s, overrides, available, force_loops, no_position, ground_contact)
        return self.finish()

    # A step in three parts, so that a tick's critical path is the kernel call alone (the flight process:
    # autopilot.pipeline). prepare() does what needs the decision but not the estimate (conversions, the
    # kernel's arguments with the output set it writes), once the commanders have decided; run() calls the
    # kernel with the estimate and returns the motor commands; finish() does what only the next step and
    # the commanders need (the law's and the phases' new state, the records of CoreOutput), once the
    # answer is out. step() is run() then finish(): the same operations in the same order, so the same
    # numbers, whichever way a caller steps.

    def prepare(self, sp: Setpoint, flying: np.ndarray, armed: np.ndarray, overrides: AxisOverrides | None = None,
                available: np.ndarray | None = None, force_loops: np.ndarray | None = None,
                no_position: np.ndarray | None = None, ground_contact: np.ndarray | None = None) -> None:
        """Get the next :meth:`run` with this decision ready (see above). A run with another decision,
        or after :meth:`configure`, prepares itself again."""
        if self._ran is not None:  # the last step's state is not final before its finish()
            self.finish()
        law, det, alloc, ph = self.law, self.detector, self.allocator, self.phases
        flying_b, armed_b = _bool(flying), _bool(armed)
        detecting = flying_b if ground_contact is None else flying_b & ~_bool(ground_contact)
        ov = overrides if overrides is not None else law._no_overrides
        prev = self._prev_sp if self._prev_sp is not None else sp
        c = ph.config
        tol = self._tol
        if c is not self._tol_of:  # packed once per configuration (a test may set phases.config itself)
            tol[:] = (c.alt_tol_m, c.vz_tol_m_s, c.yaw_tol_rad, c.yaw_rate_tol_rad_s, c.y_tol_m, c.vy_tol_m_s)
            self._tol_of = c
        slot = self._slots[self._slot]  # (configure() keeps the rotors, so the slots' shapes hold)
        out, phase, newly, d_hat, torque = slot.out, slot.phase, slot.newly, slot.d_hat, slot.torque
        f, alloc_cmd, cmd, alt_int_start = slot.f, slot.alloc_cmd, slot.cmd, slot.alt_int_start
        newly[:] = False  # (the detector only marks the rotors it declares)
        use_avail = available is not None
        avail = _bool(available) if use_avail else self._all_avail
        mid = (_f64(sp.pos_ned_m), _f64(sp.vel_ned_m_s), _f64(sp.yaw_rad), flying_b, armed_b,
               self._prev_sp is not None, _f64(prev.pos_ned_m), _f64(prev.yaw_rad),
               bool(c.phased), tol, _i64(ph.phase),
               force_loops is not None, self._no_force if force_loops is None else _bool(force_loops),
               no_position is not None, self._no_vehicle if no_position is None else _bool(no_position),
               overrides is not None, _f64(ov.tilt_sp_rad), _bool(ov.tilt_on), _f64(ov.yaw_rate_sp_rad_s),
               _bool(ov.yaw_rate_on), _f64(ov.thrust_n), _bool(ov.thrust_on),
               self._thrust_manual, self._thrust_n, self._thrust_limited,
               # (the law's state: arrays this core's kernel wrote, or the law's own, already float64)
               law._k, law._levels, law._inertia, law.alt_int_n, law.dist_ned_m_s2,
               law.xy_int_ned_m_s, law.dist_arm_frd_m, law.prev_omega_frd_rad_s,
               law.applied_torque_frd_n_m, law.prev_thrust_n)
        tail = (detecting, det._b, det.weights, det._informed_n, det.group, det._rotor_w, det._prev_w2,
                det._prev_omega, det._prev_fz, det._primed, det._r, det._g, det._f, det._w_gr, det._w_gg,
                det._since_us, det._cand, det.failed, det.h, self._last_cmd,
                self._rec_us, self._recover_until_us, self._rec_damp,
                use_avail, avail, alloc._pu, alloc._pt, alloc._f_half, alloc.f_max_n, alloc._inv_f_max, self.idle_cmd,
                alt_int_start, phase, out.thrust_n, out.torque_frd_n_m, out.tau_tilde, out.d1_n, out.alt_int_n,
                out.d1_limited, out.thrust_clamped, out.chain_saturated, out.dist_ned_m_s2, out.xy_int_ned_m_s,
                out.dist_limited, out.dist_arm_frd_m, newly, d_hat, torque, f, alloc_cmd, cmd)
        self._prep = _Prepared((sp, flying, armed, overrides, available, force_loops, no_position, ground_contact),
                               self._generation,
                               flying_b, armed_b, _all(armed_b), slot, use_avail, avail, available, mid, tail)

    def run(self, est: EstimatedState, sp: Setpoint, flying: np.ndarray, armed: np.ndarray, dt_s: float,
            overrides: AxisOverrides | None = None, available: np.ndarray | None = None,
            force_loops: np.ndarray | None = None, no_position: np.ndarray | None = None,
            ground_contact: np.ndarray | None = None) -> np.ndarray:
        """The step's motor commands (N, n) (arguments as :meth:`step`); :meth:`finish` gives the rest."""
        p = self._prep
        if p is None or p.generation != self._generation or not p.made_for(
                sp, flying, armed, overrides, available, force_loops, no_position, ground_contact):
            self.prepare(sp, flying, armed, overrides, available, force_loops, no_position, ground_contact)
            p = self._prep
        self._prep = None
        det = self.detector
        if not p.all_armed:
            det.reset(~p.armed_b)  # a failure stays latched until disarmed
        est_omega = _f64(est.omega_frd_rad_s)
        fast = _core_kernel(
            int(est.time_us), dt_s, _f64(est.pos_ned_m), _f64(est.vel_ned_m_s), _f64(est.q_ned_frd),
            _f64(est.euler_rad), est_omega, _f64(est.accel_ned_m_s2), *p.mid, det.prepare(dt_s), *p.tail)
        health = result = None
        if not fast:
            o = p.slot
            health = det.health(o.newly, o.d_hat)
            result = self.allocator.allocate(o.out.thrust_n, o.torque, p.available, health.effectiveness)
            _command_kernel(p.flying_b, p.armed_b, _f64(result.command), self.idle_cmd, p.use_avail, p.avail, o.cmd)
        self._ran = (p, sp, overrides, est_omega, health, result)
        return p.slot.cmd

    def finish(self) -> CoreOutput:
        """The last :meth:`run`'s output, and the state the next step starts from."""
        if self._ran is None:
            raise RuntimeError("FlightCore.finish() without a run()")
        (p, sp, overrides, est_omega, health, result), self._ran = self._ran, None
        self._prep = None  # prepared from the state before this finish: stale
        law, det, ph = self.law, self.detector, self.phases
        self._prev_sp = sp
        o = p.slot
        ph.phase = o.phase
        law.alt_int_n = o.alt_int_start  # (the bumpless preset stays the integral where CTL_AZ_I = 0 freezes it)
        law.commit(o.out, est_omega)
        law.applied_torque_frd_n_m = o.torque  # what the angular disturbance estimate compares next tick
        if health is None:
            health = det.health(o.newly, o.d_hat)
        if result is None:
            result = self.allocator.fast_result(o.alloc_cmd, o.f, o.out.thrust_n, o.torque)
        self._thrust_limited = result.thrust_limited
        if not _all(p.flying_b):
            law.reset(~p.flying_b)  # no integral wind-up on the ground
        self._thrust_n = o.out.thrust_n
        self._thrust_manual = _bool(overrides.thrust_on).copy() if overrides is not None else self._no_vehicle
        self._last_cmd = o.cmd
        self._slot ^= 1  # the next step writes the other set: this step's outputs are now the state it reads
        return CoreOutput(o.cmd, o.phase, o.out, result, health)


@dataclass(slots=True, eq=False)
class _Slot:
    """One set of the arrays a step's kernel writes (FlightCore keeps two and uses them in turn: allocating
    them anew each tick cost more than the rest of the preparation)."""

    out: LawOutput
    phase: np.ndarray
    newly: np.ndarray
    d_hat: np.ndarray
    torque: np.ndarray
    f: np.ndarray
    alloc_cmd: np.ndarray
    cmd: np.ndarray
    alt_int_start: np.ndarray

    @staticmethod
    def new(law: ControlLaw, n: int, n_rot: int) -> _Slot:
        return _Slot(law.new_output(), np.zeros(n, np.int64), np.zeros((n, n_rot), dtype=np.bool_),
                     np.zeros((n, n_rot)), np.zeros((n, 3)), np.zeros((n, n_rot)), np.zeros((n, n_rot)),
                     np.zeros((n, n_rot)), np.zeros(n))


@dataclass(slots=True, eq=False)  # compared by identity, as any object
class _Prepared:
    """What :meth:`FlightCore.prepare` made ready for one decision (see there)."""

    decision: tuple  # the objects it was made for (made_for)
    generation: int  # FlightCore._generation then
    flying_b: np.ndarray
    armed_b: np.ndarray
    all_armed: bool
    slot: _Slot  # the output arrays the step's kernel writes
    use_avail: bool
    avail: np.ndarray
    available: np.ndarray | None
    mid: tuple  # the kernel's arguments between the estimate's and the detector's step scalars
    tail: tuple  # ... and after those

    def made_for(self, sp, flying, armed, overrides, available, force_loops, no_position, ground_contact) -> bool:
        """Prepared for exactly these objects (a decision is a value: the pipeline makes a new one a tick)."""
        d = self.decision
        return (sp is d[0] and flying is d[1] and armed is d[2] and overrides is d[3] and available is d[4]
                and force_loops is d[5] and no_position is d[6] and ground_contact is d[7])


def _f64(a) -> np.ndarray:
    """``a`` as a C-contiguous float64 array (no copy when it already is one)."""
    return np.ascontiguousarray(a, dtype=np.float64)


def _bool(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.bool_)


def _all(a: np.ndarray) -> bool:
    """``a.all()`` of an (N,) bool array; one element read for the flight process's N = 1 (numpy's
    ``all`` costs ~2 µs a call there)."""
    return bool(a[0]) if a.shape[0] == 1 else bool(a.all())


def _i64(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.int64)


@numba.njit(cache=True)
def _jump_kernel(sp_pos, prev_pos, sp_yaw, prev_yaw, alt_tol, y_tol, yaw_tol, out):
    """:meth:`FlightCore._jumped` per vehicle: a setpoint step beyond the phase tolerances
    (heading difference wrapped to (-π, π])."""
    for v in range(out.shape[0]):
        d_yaw = wrap_pi(sp_yaw[v] - prev_yaw[v])
        out[v] = (abs(sp_pos[v, 2] - prev_pos[v, 2]) > alt_tol or abs(sp_pos[v, 0] - prev_pos[v, 0]) > y_tol
                  or abs(sp_pos[v, 1] - prev_pos[v, 1]) > y_tol or abs(d_yaw) > yaw_tol)


@numba.njit(cache=True)
def _recovery_kernel(newly_failed, time_us, rec_us, flying, recover_until_us, rec_damp, inertia, omega, torque,
                     torque_out):
    """Start the recovery window where a failure was just declared (``recover_until_us`` in place)
    and subtract the damping torque ``I·FD_REC_DAMP·ω`` from ``torque`` while it lasts."""
    for v in range(flying.shape[0]):
        for i in range(newly_failed.shape[1]):
            if newly_failed[v, i]:
                recover_until_us[v] = time_us + rec_us
        damp = flying[v] and time_us < recover_until_us[v] and rec_damp > 0
        for j in range(3):
            torque_out[v, j] = torque[v, j] - inertia[j] * rec_damp * omega[v, j] if damp else torque[v, j]


@numba.njit(cache=True)
def _command_kernel(flying, armed, alloc_cmd, idle_cmd, use_avail, available, cmd_out):
    """Motor commands: the allocator's when flying, idle spin when armed on the ground, else 0;
    unavailable motors 0."""
    for v in range(flying.shape[0]):
        for i in range(cmd_out.shape[1]):
            c = alloc_cmd[v, i] if flying[v] else (idle_cmd if armed[v] else 0.0)
            cmd_out[v, i] = c * available[v, i] if use_avail else c


@numba.njit(cache=True)
def _core_kernel(time_us, dt_s, pos, vel, q, eul, omega, accel, sp_pos, sp_vel, sp_yaw, flying, armed,
                 has_prev, prev_pos, prev_yaw, phased, tol, phase_in, use_force, force_loops, use_nopos, no_position,
                 use_ov, tilt_sp, tilt_on, yaw_rate_sp, yaw_rate_on, thrust_sp, thrust_on,
                 thrust_manual_prev, thrust_prev, thrust_limited, law_k, levels, inertia, alt_int, dist, xyi,
                 dist_arm, prev_omega, applied_torque, prev_u,
                 det_k, detecting, det_b, det_weights, informed_n, group, rotor_w, prev_w2, det_prev_omega, prev_fz,
                 primed,
                 r_f, g_f, f_f, w_gr, w_gg, since_us, cand_grp, failed, h, last_cmd,
                 rec_us, recover_until_us, rec_damp,
                 use_avail, available, pu, pt, f_half, f_max, inv_f_max, idle_cmd, ai,
                 phase_out, u_out, torque_law_out, tau_out, d1_out, alt_int_out, d1_lim_out, clamped_out, sat_out,
                 dist_out, xyi_out, dist_lim_out, arm_out, newly, d_hat, torque_out, f_out, alloc_cmd_out, cmd_out):
    """:meth:`FlightCore.step` for the N vehicles, in its order: a setpoint jump restarts Table I, the
    phases give the loops (plus the semi-automatic axes' and minus the x/y loops without a position), the
    altitude integral is preset where the pilot hands the thrust back (bumpless), the law, the failure
    detector on the last commands, the recovery damping, the fast allocation and the motor commands.
    Returns False when a vehicle needs the general allocator: ``alloc_cmd_out`` and ``cmd_out`` are then
    not written (the caller allocates and calls ``_command_kernel``). State arrays the caller owns
    (the detector's, ``recover_until_us``) change in place; the law's and the phases' come out in the
    ``*_out`` arrays (their inputs are left as they were)."""
    n = flying.shape[0]
    alt_tol, vz_tol, yaw_tol, yaw_rate_tol, y_tol, vy_tol = tol[0], tol[1], tol[2], tol[3], tol[4], tol[5]
    # Table I: back to phase 1 on a setpoint jump, then the phases
    phase = phase_in.copy()
    if has_prev:
        jumped = np.empty(n, dtype=np.bool_)
        _jump_kernel(sp_pos, prev_pos, sp_yaw, prev_yaw, alt_tol, y_tol, yaw_tol, jumped)
    else:
        jumped = np.ones(n, dtype=np.bool_)
    for v in range(n):
        if jumped[v]:
            phase[v] = min(phase[v], PHASE_ALT)
    m_alt = np.empty(n, dtype=np.bool_)
    m_yaw = np.empty(n, dtype=np.bool_)
    m_lat = np.empty((n, N_CHAINS), dtype=np.bool_)
    if phased:
        _phases_kernel(pos, vel, eul, omega, sp_pos, sp_vel, sp_yaw, flying, phase, alt_tol, vz_tol, yaw_tol,
                       yaw_rate_tol, y_tol, vy_tol, phase_out, m_alt, m_yaw, m_lat)
    else:
        for v in range(n):
            phase_out[v] = PHASE_PITCH_X if flying[v] else PHASE_OFF
            m_alt[v] = m_yaw[v] = flying[v]
            for j in range(N_CHAINS):
                m_lat[v, j] = flying[v]
    for v in range(n):
        if use_force and flying[v]:
            m_yaw[v] = m_yaw[v] or force_loops[v, 1]
            for j in range(N_CHAINS):
                m_lat[v, j] = m_lat[v, j] or force_loops[v, 2 + j]
        if use_nopos and no_position[v]:
            for j in range(N_CHAINS):
                m_lat[v, j] = False
    # bumpless thrust: where the altitude leaves manual thrust for the law, the integral is preset so that
    # the law's first thrust is the pilot's last one (within the integral's bound); into ``ai``, the
    # integral the law starts from
    for v in range(n):
        ai[v] = alt_int[v]
        if thrust_manual_prev[v] and not (use_ov and thrust_on[v]):
            tilt_cos = max(math.cos(eul[v, 0]) * math.cos(eul[v, 1]), law_k[K_TILT_CMIN])
            d1_wanted = thrust_prev[v] * tilt_cos - law_k[K_MG]
            ez = pos[v, 2] - sp_pos[v, 2]
            evz = vel[v, 2] - sp_vel[v, 2]
            preset = d1_wanted - law_k[K_AZ1] * evz - law_k[K_AZ2] * ez
            ai[v] = min(max(preset, -law_k[K_AZ_I_MAX]), law_k[K_AZ_I_MAX])
    _law_kernel(eul, omega, pos, vel, accel, dist, xyi, sp_pos, sp_vel, sp_yaw, m_alt, m_yaw, m_lat, ai,
                thrust_limited, tilt_sp, tilt_on, yaw_rate_sp, yaw_rate_on, thrust_sp, thrust_on, use_ov, law_k,
                levels, inertia, dt_s, u_out, torque_law_out, tau_out, d1_out, alt_int_out, d1_lim_out, clamped_out,
                sat_out, dist_out, xyi_out, dist_lim_out, dist_arm, prev_omega, applied_torque, prev_u, arm_out)
    _detector_kernel(time_us, q, accel, omega, last_cmd, detecting, det_k, det_b, det_weights, informed_n, group,
                     rotor_w, prev_w2, det_prev_omega, prev_fz, primed, r_f, g_f, f_f, w_gr, w_gg, since_us,
                     cand_grp, failed, h, newly, d_hat)
    _recovery_kernel(newly, time_us, rec_us, flying, recover_until_us, rec_damp, inertia, omega, torque_law_out,
                     torque_out)
    if not _fast_kernel(u_out, torque_out, h, available, True, use_avail, pu, pt, f_half, f_max, inv_f_max,
                        f_out, alloc_cmd_out):
        return False
    _command_kernel(flying, armed, alloc_cmd_out, idle_cmd, use_avail, available, cmd_out)
    return True
