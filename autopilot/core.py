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

from autopilot.allocation import N_WRENCH, AllocationResult, Allocator, _fast_kernel
from autopilot.control import (
    AxisOverrides,
    ControlLaw,
    LawGains,
    LawOutput,
    PhaseConfig,
    Phases,
    Setpoint,
)
from autopilot.control.law import K_AZ1, K_AZ2, K_AZ_I_MAX, K_INT_GAIN, K_MG, K_TILT_CMIN, N_CHAINS, _law_kernel
from autopilot.control.law import K_COLUMNS as LAW_COLUMNS
from autopilot.control.phases import PHASE_ALT, PHASE_OFF, PHASE_PITCH_X, _phases_kernel
from autopilot.fault_detection import FD_PARAMS, DetectorConfig, MotorFailureDetector, MotorHealth, _detector_kernel
from autopilot.fault_detection import K_COLUMNS as DET_COLUMNS
from autopilot.messages import EstimatedState
from autopilot.params import ParamDef
from mav6.arena import SlotArena, field, rows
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


# --- the core's arrays, in three arenas (mav6.arena): what its one kernel call takes ------------------------
# (name, shape): "n" is the number of vehicles, "r" of rotors. Constants (copied in again by configure()),
# the decision (written by prepare()), the state the kernel reads and writes back, and the outputs, which are
# slotted: a step writes one set, and the set the step before wrote keeps its values for its readers.
F_FIELDS: tuple[tuple[str, tuple], ...] = (
    ("law_k", (LAW_COLUMNS,)), ("levels", (4, N_CHAINS)), ("inertia", (3,)), ("tol", (6,)),
    ("det_k", (DET_COLUMNS,)), ("det_b", (N_WRENCH, "r")), ("det_weights", (N_WRENCH,)), ("informed_n", (2, "r")),
    ("pu", ("r",)), ("pt", (3, "r")), ("f_half", ("r",)), ("f_max", ("r",)), ("inv_f_max", ("r",)),
    ("scalars", (2,)),
    ("sp_pos", ("n", 3)), ("sp_vel", ("n", 3)), ("sp_yaw", ("n",)), ("tilt_sp", ("n", N_CHAINS)),
    ("yaw_rate_sp", ("n",)), ("thrust_sp", ("n",)),
    ("prev_pos", ("n", 3)), ("prev_yaw", ("n",)), ("thrust_prev", ("n",)), ("alt_int", ("n",)),
    ("dist", ("n", N_CHAINS)), ("xyi", ("n", N_CHAINS)), ("dist_arm", ("n", 3)), ("prev_omega", ("n", 3)),
    ("applied_torque", ("n", 3)), ("prev_u", ("n",)), ("rotor_w", ("n", "r")), ("prev_w2", ("n", "r")),
    ("det_prev_omega", ("n", 3)), ("prev_fz", ("n",)), ("r_f", ("n", N_WRENCH)), ("g_f", ("n", N_WRENCH, "r")),
    ("f_f", ("n", "r")), ("w_gr", ("n", "r")), ("w_gg", ("n", "r")), ("h", ("n", "r")), ("last_cmd", ("n", "r")),
    ("ai", ("n",)), ("u", ("n",)), ("torque_law", ("n", 3)), ("tau", ("n", 3)), ("d1", ("n",)),
    ("alt_int_out", ("n",)), ("dist_out", ("n", N_CHAINS)), ("xyi_out", ("n", N_CHAINS)), ("arm_out", ("n", 3)),
    ("d_hat", ("n", "r")), ("torque", ("n", 3)), ("f_out", ("n", "r")), ("alloc_cmd", ("n", "r")),
    ("cmd", ("n", "r")), ("h_out", ("n", "r")),
)
(F_LAW_K, F_LEVELS, F_INERTIA, F_TOL, F_DET_K, F_DET_B, F_DET_WEIGHTS, F_INFORMED_N, F_PU, F_PT, F_F_HALF, F_F_MAX,
 F_INV_F_MAX, F_SCALARS,
 F_SP_POS, F_SP_VEL, F_SP_YAW, F_TILT_SP, F_YAW_RATE_SP, F_THRUST_SP,
 F_PREV_POS, F_PREV_YAW, F_THRUST_PREV, F_ALT_INT, F_DIST, F_XYI, F_DIST_ARM, F_PREV_OMEGA, F_APPLIED_TORQUE,
 F_PREV_U, F_ROTOR_W, F_PREV_W2, F_DET_PREV_OMEGA, F_PREV_FZ, F_R_F, F_G_F, F_F_F, F_W_GR, F_W_GG, F_H,
 F_LAST_CMD,
 F_AI, F_U, F_TORQUE_LAW, F_TAU, F_D1, F_ALT_INT_OUT, F_DIST_OUT, F_XYI_OUT, F_ARM_OUT, F_D_HAT, F_TORQUE,
 F_F_OUT, F_ALLOC_CMD, F_CMD, F_H_OUT) = range(len(F_FIELDS))
I_FIELDS: tuple[tuple[str, tuple], ...] = (
    ("group", ("r",)), ("flags", (8,)), ("since_us", ("n",)), ("cand", ("n",)), ("recover_until_us", ("n",)),
    ("phase", ("n",)), ("phase_out", ("n",)),
)
I_GROUP, I_FLAGS, I_SINCE_US, I_CAND, I_RECOVER_UNTIL_US, I_PHASE, I_PHASE_OUT = range(len(I_FIELDS))
B_FIELDS: tuple[tuple[str, tuple], ...] = (
    ("flying", ("n",)), ("armed", ("n",)), ("force_loops", ("n", 4)), ("no_position", ("n",)),
    ("tilt_on", ("n", N_CHAINS)), ("yaw_rate_on", ("n",)), ("thrust_on", ("n",)), ("detecting", ("n",)),
    ("avail", ("n", "r")),
    ("thrust_manual", ("n",)), ("thrust_limited", ("n",)), ("primed", ("n",)), ("failed", ("n", "r")),
    ("d1_limited", ("n",)), ("thrust_clamped", ("n",)), ("chain_saturated", ("n", N_CHAINS)),
    ("dist_limited", ("n",)), ("newly", ("n", "r")), ("failed_out", ("n", "r")),
)
(B_FLYING, B_ARMED, B_FORCE_LOOPS, B_NO_POSITION, B_TILT_ON, B_YAW_RATE_ON, B_THRUST_ON, B_DETECTING, B_AVAIL,
 B_THRUST_MANUAL, B_THRUST_LIMITED, B_PRIMED, B_FAILED,
 B_D1_LIMITED, B_THRUST_CLAMPED, B_CHAIN_SATURATED, B_DIST_LIMITED, B_NEWLY, B_FAILED_OUT) = range(len(B_FIELDS))
SLOTTED = ("ai", "u", "torque_law", "tau", "d1", "alt_int_out", "dist_out", "xyi_out", "arm_out", "d_hat", "torque",
           "f_out", "alloc_cmd", "cmd", "phase_out", "d1_limited", "thrust_clamped", "chain_saturated",
           "dist_limited", "newly", "h_out", "failed_out")
# "flags": whether a step ran before (the setpoint-jump test has a previous setpoint), the phases are on, and
# which parts of the decision are given; then FD_REC_TIME in µs. "scalars": FD_REC_DAMP, MOT_SPIN_ARM.
FL_HAS_PREV, FL_PHASED, FL_USE_FORCE, FL_USE_NOPOS, FL_USE_OV, FL_USE_AVAIL, FL_REC_US = range(7)
SC_REC_DAMP, SC_IDLE_CMD = range(2)


def _arena(dtype, fields, n: int, r: int) -> SlotArena:
    dims = {"n": n, "r": r}
    shapes = {name: tuple(dims.get(d, d) for d in shape) for name, shape in fields}
    return SlotArena(dtype, shapes, tuple(name for name in SLOTTED if name in shapes))


class FlightCore:
    def __init__(self, rotors: tuple[RotorSpec, ...], params: Mapping[str, float], n: int = 1) -> None:
        self.rotors, self.n = tuple(rotors), n
        self.law = ControlLaw(LawGains.from_params(params, self.rotors), n)
        self.phases = Phases(PhaseConfig.from_params(params), n)
        self.allocator = Allocator.from_params(self.rotors, params)
        self.detector = MotorFailureDetector(self.allocator, float(params["MDL_OMEGA_MAX"]),
                                             DetectorConfig.from_params(params), n)
        r = self.n_rotors = self.allocator.n_rotors
        self._prev_sp: Setpoint | None = None  # the last step's setpoint (_jumped, for tests)
        # Every array the kernel reads or writes lives in these arenas; the law's, the phases', the detector's
        # and the allocator's attributes of the same names are views into them (adopted below: their values
        # copied in, the attribute then the view), so those objects still show the state, and the core never
        # rebinds them (its kernel writes them in place).
        self._f, self._i, self._b = (_arena(np.float64, F_FIELDS, n, r), _arena(np.int64, I_FIELDS, n, r),
                                     _arena(np.bool_, B_FIELDS, n, r))
        f, i, b = self._f.view, self._i.view, self._b.view
        law, det = self.law, self.detector
        for attr, name in (("alt_int_n", "alt_int"), ("dist_ned_m_s2", "dist"), ("xy_int_ned_m_s", "xyi"),
                           ("dist_arm_frd_m", "dist_arm"), ("prev_omega_frd_rad_s", "prev_omega"),
                           ("applied_torque_frd_n_m", "applied_torque"), ("prev_thrust_n", "prev_u")):
            _adopt(law, attr, f(name))
        for attr, name in (("_rotor_w", "rotor_w"), ("_prev_w2", "prev_w2"), ("_prev_omega", "det_prev_omega"),
                           ("_prev_fz", "prev_fz"), ("_r", "r_f"), ("_g", "g_f"), ("_f", "f_f"), ("_w_gr", "w_gr"),
                           ("_w_gg", "w_gg"), ("h", "h"), ("weights", "det_weights")):
            _adopt(det, attr, f(name))
        for attr, name in (("_since_us", "since_us"), ("_cand", "cand")):
            _adopt(det, attr, i(name))
        for attr, name in (("_primed", "primed"), ("failed", "failed")):
            _adopt(det, attr, b(name))
        _adopt(self.phases, "phase", i("phase"))
        self._recover_until_us = i("recover_until_us")
        self._recover_until_us[:] = -1
        self._tol = f("tol")  # the phase tolerances, packed for the kernel
        self._tol_of = None  # the PhaseConfig _tol was packed from
        self._flags, self._scalars = i("flags"), f("scalars")
        self._generation = 0  # counts configure() calls: a preparation made before one is stale
        self._adopt_constants(params)
        self._dec = _Decision(*(f(k) for k in ("sp_pos", "sp_vel", "sp_yaw", "tilt_sp", "yaw_rate_sp", "thrust_sp")),
                              *(b(k) for k in ("flying", "armed", "force_loops", "no_position", "tilt_on",
                                               "yaw_rate_on", "thrust_on", "detecting", "avail")))
        self._all_avail = np.ones((1, r), dtype=np.bool_)
        self._thrust_limited = b("thrust_limited")  # (the general allocator's flag, written back after it)
        # the two slots of the outputs: a step's outputs keep their values through the next step (its readers: the
        # commander, the log), and the step after it writes the same arrays again
        self._slots = tuple(_Slot.new(s, self._f, self._i, self._b) for s in (0, 1))
        self._slot = 0  # the set the next step writes
        self._prep: _Prepared | None = None  # the next run's decision (prepare)
        self._ran: tuple | None = None  # what finish() completes (run)

    def _adopt_constants(self, params: Mapping[str, float]) -> None:
        """The law's, the detector's and the allocator's constants (new objects after a parameter change)
        into the arenas, and the scalars of the recovery and of the idle spin."""
        f = self._f.view
        law, det, alloc = self.law, self.detector, self.allocator
        for obj, attr, name in ((law, "_k", "law_k"), (law, "_levels", "levels"), (law, "_inertia", "inertia"),
                                (det, "_k", "det_k"), (det, "_b", "det_b"), (det, "_informed_n", "informed_n"),
                                (alloc, "_pu", "pu"), (alloc, "_pt", "pt"), (alloc, "_f_half", "f_half"),
                                (alloc, "f_max_n", "f_max"), (alloc, "_inv_f_max", "inv_f_max")):
            _adopt(obj, attr, f(name))
        _adopt(det, "group", self._i.view("group"))
        det.f_max_n = alloc.f_max_n  # (the detector's reference to the allocator's array, now the view)
        self.idle_cmd = float(params["MOT_SPIN_ARM"])
        self._scalars[SC_REC_DAMP], self._scalars[SC_IDLE_CMD] = float(params["FD_REC_DAMP"]), self.idle_cmd
        self._flags[FL_REC_US] = int(round(params["FD_REC_TIME"] * 1e6))

    def configure(self, params: Mapping[str, float]) -> None:
        """Rebuild gains, tolerances and the allocator after a parameter change (in flight too)."""
        self.law.set_gains(LawGains.from_params(params, self.rotors))
        self.phases.config = PhaseConfig.from_params(params)
        self.allocator = Allocator.from_params(self.rotors, params)
        self.detector.configure(self.allocator, float(params["MDL_OMEGA_MAX"]), DetectorConfig.from_params(params))
        self._adopt_constants(params)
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
        """One control step: ONE compiled call (``_core_step``) for the phases, the law, the failure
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
    # autopilot.pipeline). prepare() copies the decision into the core's arenas once the commanders have
    # decided; run() makes ONE compiled call with the estimate and the arenas (``_core_step``: the phases, the
    # law, the detector, the allocation, the motor commands, and the state the step leaves, written in place)
    # and returns the motor commands; finish() makes the step's records (CoreOutput, views of the slot it
    # wrote) once the answer is out. step() is run() then finish(): the same numbers whichever way a caller
    # steps.

    def prepare(self, sp: Setpoint, flying: np.ndarray, armed: np.ndarray, overrides: AxisOverrides | None = None,
                available: np.ndarray | None = None, force_loops: np.ndarray | None = None,
                no_position: np.ndarray | None = None, ground_contact: np.ndarray | None = None) -> None:
        """Get the next :meth:`run` with this decision ready (see above): its values copied into the arenas.
        A run with another decision, or after :meth:`configure`, prepares itself again."""
        if self._ran is not None:  # the last step's outputs are not handed out before its finish()
            self.finish()
        d, fl = self._dec, self._flags
        d.sp_pos[...] = sp.pos_ned_m
        d.sp_vel[...] = sp.vel_ned_m_s
        d.sp_yaw[...] = sp.yaw_rad
        d.flying[...] = flying
        d.armed[...] = armed
        d.detecting[...] = flying
        if ground_contact is not None:
            d.detecting &= ~_bool(ground_contact)
        # (a part of the decision that is not given is not read by the kernel: its flag says so)
        if force_loops is not None:
            d.force_loops[...] = force_loops
        if no_position is not None:
            d.no_position[...] = no_position
        if overrides is not None:
            d.tilt_sp[...], d.tilt_on[...] = overrides.tilt_sp_rad, overrides.tilt_on
            d.yaw_rate_sp[...], d.yaw_rate_on[...] = overrides.yaw_rate_sp_rad_s, overrides.yaw_rate_on
            d.thrust_sp[...], d.thrust_on[...] = overrides.thrust_n, overrides.thrust_on
        if available is not None:
            d.avail[...] = available
        c = self.phases.config
        if c is not self._tol_of:  # packed once per configuration (a test may set phases.config itself)
            self._tol[:] = (c.alt_tol_m, c.vz_tol_m_s, c.yaw_tol_rad, c.yaw_rate_tol_rad_s, c.y_tol_m, c.vy_tol_m_s)
            self._tol_of = c
        fl[FL_PHASED] = bool(c.phased)
        fl[FL_USE_FORCE] = force_loops is not None
        fl[FL_USE_NOPOS] = no_position is not None
        fl[FL_USE_OV] = overrides is not None
        fl[FL_USE_AVAIL] = available is not None
        self._prep = _Prepared((sp, flying, armed, overrides, available, force_loops, no_position, ground_contact),
                               self._generation, bool(d.armed.all()) if self.n > 1 else bool(d.armed[0]), available)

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
        # (the preparation stays: the kernel only reads the decision's arena fields, so a run with the same
        # decision again, as the pipeline makes between two of the commanders' decisions, needs none)
        det = self.detector
        if not p.all_armed:
            det.reset(~self._dec.armed)  # a failure stays latched until disarmed
        det.prepare(dt_s)  # the detector's scalars for this dt, in its arena field
        o = self._slots[self._slot]  # (a run never finished is overwritten: its outputs were never handed out)
        asc = np.ascontiguousarray  # (as _f64, without a Python call each)
        est_omega = asc(est.omega_frd_rad_s, _F8)
        f, i, b = self._f.buffer, self._i.buffer, self._b.buffer
        fast = _core_step(int(est.time_us), dt_s, asc(est.pos_ned_m, _F8), asc(est.vel_ned_m_s, _F8),
                          asc(est.q_ned_frd, _F8), asc(est.euler_rad, _F8), est_omega, asc(est.accel_ned_m_s2, _F8),
                          f, o.f_off, i, o.i_off, b, o.b_off, self.n, self.n_rotors)
        health = result = None
        if not fast:
            health, result = self.general_allocation(o, p, est_omega)
        self._ran = (o, sp, health, result)
        return o.cmd

    def general_allocation(self, o: _Slot, p: _Prepared, est_omega: np.ndarray) -> tuple[MotorHealth, AllocationResult]:
        """What a run does when ``_core_step`` returned False: the general allocator (numpy), then the motor
        commands and the state the step leaves (also the flight process's compiled tick's, autopilot.wire_tick)."""
        d = self._dec
        health = self.detector.health(o.newly, o.d_hat)
        result = self.allocator.allocate(o.out.thrust_n, o.torque, p.available, health.effectiveness)
        use_avail = p.available is not None
        _command_kernel(d.flying, d.armed, _f64(result.command), self.idle_cmd, use_avail,
                        d.avail if use_avail else self._all_avail, o.cmd)
        _core_commit(est_omega, self._f.buffer, o.f_off, self._i.buffer, o.i_off, self._b.buffer, o.b_off, self.n,
                     self.n_rotors)
        self._thrust_limited[...] = result.thrust_limited
        return health, result

    def finish(self, kept: bool = True) -> CoreOutput:
        """The last :meth:`run`'s output (the state the next step starts from is already written). Kept (the
        default), its values stay through the next step and until another kept output is made (the next
        steps write the other slot); ``kept=False``, only until the next run (its slot is written again):
        the output of a tick between two of the commanders' decisions, read in its tick (the log, a batch),
        while the commander's last output stays as it was."""
        if self._ran is None:
            raise RuntimeError("FlightCore.finish() without a run()")
        (o, sp, health, result), self._ran = self._ran, None
        self._prev_sp = sp
        if kept:
            self._slot ^= 1  # the next steps write the other set: this step's outputs keep their values
        return CoreOutput(o.cmd, o.phase, o.out, o.fast_result if result is None else result,
                          o.health if health is None else health)


def _adopt(owner: object, attr: str, view: np.ndarray) -> None:
    """``owner.attr``'s values into ``view``, and ``owner.attr`` the view from now on."""
    view[...] = getattr(owner, attr)
    setattr(owner, attr, view)


@dataclass(slots=True, eq=False)
class _Decision:
    """The decision's fields in the core's arenas (written by :meth:`FlightCore.prepare`)."""

    sp_pos: np.ndarray
    sp_vel: np.ndarray
    sp_yaw: np.ndarray
    tilt_sp: np.ndarray
    yaw_rate_sp: np.ndarray
    thrust_sp: np.ndarray
    flying: np.ndarray
    armed: np.ndarray
    force_loops: np.ndarray
    no_position: np.ndarray
    tilt_on: np.ndarray
    yaw_rate_on: np.ndarray
    thrust_on: np.ndarray
    detecting: np.ndarray
    avail: np.ndarray


@dataclass(slots=True, eq=False)
class _Slot:
    """One set of the arrays a step's kernel writes (views into the arenas), and the offset rows that
    make the kernel write them."""

    f_off: np.ndarray
    i_off: np.ndarray
    b_off: np.ndarray
    out: LawOutput
    phase: np.ndarray
    newly: np.ndarray
    d_hat: np.ndarray
    torque: np.ndarray
    f: np.ndarray
    alloc_cmd: np.ndarray
    cmd: np.ndarray
    fast_result: AllocationResult  # what a step the fast allocation served delivered (always these arrays)
    health: MotorHealth  # the detector's belief after the step (the latched state copied into the slot)

    @staticmethod
    def new(s: int, fa: SlotArena, ia: SlotArena, ba: SlotArena) -> _Slot:
        f, b = (lambda k: fa.view(k, s)), (lambda k: ba.view(k, s))
        out = LawOutput(thrust_n=f("u"), torque_frd_n_m=f("torque_law"), tau_tilde=f("tau"), d1_n=f("d1"),
                        alt_int_n=f("alt_int_out"), d1_limited=b("d1_limited"), thrust_clamped=b("thrust_clamped"),
                        chain_saturated=b("chain_saturated"), dist_ned_m_s2=f("dist_out"),
                        xy_int_ned_m_s=f("xyi_out"), dist_limited=b("dist_limited"), dist_arm_frd_m=f("arm_out"))
        return _Slot(fa.offsets[s], ia.offsets[s], ba.offsets[s], out, ia.view("phase_out", s), b("newly"),
                     f("d_hat"), f("torque"), f("f_out"), f("alloc_cmd"), f("cmd"),
                     Allocator.fast_result(f("alloc_cmd"), f("f_out"), out.thrust_n, f("torque")),
                     MotorHealth(f("h_out"), b("failed_out"), b("newly"), f("d_hat")))


@dataclass(slots=True, eq=False)  # compared by identity, as any object
class _Prepared:
    """What :meth:`FlightCore.prepare` made ready for one decision (see there)."""

    decision: tuple  # the objects it was made for (made_for)
    generation: int  # FlightCore._generation then
    all_armed: bool
    available: np.ndarray | None

    def made_for(self, sp, flying, armed, overrides, available, force_loops, no_position, ground_contact) -> bool:
        """Prepared for exactly these objects (a decision is a value: the pipeline makes a new one a tick)."""
        d = self.decision
        return (sp is d[0] and flying is d[1] and armed is d[2] and overrides is d[3] and available is d[4]
                and force_loops is d[5] and no_position is d[6] and ground_contact is d[7])


_F8 = np.float64


def _f64(a) -> np.ndarray:
    """``a`` as a C-contiguous float64 array (no copy when it already is one)."""
    return np.ascontiguousarray(a, dtype=np.float64)


def _bool(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.bool_)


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


@numba.njit(cache=True)
def _core_step(time_us, dt_s, pos, vel, q, eul, omega, accel, f, fo, i, io, b, bo, n, r):
    """:meth:`FlightCore.run`'s one call: ``_core_kernel`` on the arrays of the core's arenas (``f``, ``i``,
    ``b``: float64, int64, bool; ``fo``, ``io``, ``bo`` the offset rows of the slot this step writes), then,
    when the fast allocation served every vehicle, the state the step leaves (:func:`_core_commit`).
    Returns False when the general allocator must run (the caller allocates, commands and commits)."""
    fl = field(i, io, I_FLAGS, 8)
    sc = field(f, fo, F_SCALARS, 2)
    rows(b, bo, B_NEWLY, n, r)[:] = False  # (the detector only marks the rotors it declares)
    fast = _core_kernel(
        time_us, dt_s, pos, vel, q, eul, omega, accel,
        rows(f, fo, F_SP_POS, n, 3), rows(f, fo, F_SP_VEL, n, 3), field(f, fo, F_SP_YAW, n),
        field(b, bo, B_FLYING, n), field(b, bo, B_ARMED, n),
        fl[FL_HAS_PREV] != 0, rows(f, fo, F_PREV_POS, n, 3), field(f, fo, F_PREV_YAW, n),
        fl[FL_PHASED] != 0, field(f, fo, F_TOL, 6), field(i, io, I_PHASE, n),
        fl[FL_USE_FORCE] != 0, rows(b, bo, B_FORCE_LOOPS, n, 4),
        fl[FL_USE_NOPOS] != 0, field(b, bo, B_NO_POSITION, n),
        fl[FL_USE_OV] != 0, rows(f, fo, F_TILT_SP, n, N_CHAINS), rows(b, bo, B_TILT_ON, n, N_CHAINS),
        field(f, fo, F_YAW_RATE_SP, n), field(b, bo, B_YAW_RATE_ON, n), field(f, fo, F_THRUST_SP, n),
        field(b, bo, B_THRUST_ON, n),
        field(b, bo, B_THRUST_MANUAL, n), field(f, fo, F_THRUST_PREV, n), field(b, bo, B_THRUST_LIMITED, n),
        field(f, fo, F_LAW_K, LAW_COLUMNS), rows(f, fo, F_LEVELS, 4, N_CHAINS), field(f, fo, F_INERTIA, 3),
        field(f, fo, F_ALT_INT, n), rows(f, fo, F_DIST, n, N_CHAINS), rows(f, fo, F_XYI, n, N_CHAINS),
        rows(f, fo, F_DIST_ARM, n, 3), rows(f, fo, F_PREV_OMEGA, n, 3), rows(f, fo, F_APPLIED_TORQUE, n, 3),
        field(f, fo, F_PREV_U, n),
        field(f, fo, F_DET_K, DET_COLUMNS), field(b, bo, B_DETECTING, n), rows(f, fo, F_DET_B, N_WRENCH, r),
        field(f, fo, F_DET_WEIGHTS, N_WRENCH), rows(f, fo, F_INFORMED_N, 2, r), field(i, io, I_GROUP, r),
        rows(f, fo, F_ROTOR_W, n, r), rows(f, fo, F_PREV_W2, n, r), rows(f, fo, F_DET_PREV_OMEGA, n, 3),
        field(f, fo, F_PREV_FZ, n), field(b, bo, B_PRIMED, n), rows(f, fo, F_R_F, n, N_WRENCH),
        field(f, fo, F_G_F, n * N_WRENCH * r).reshape((n, N_WRENCH, r)), rows(f, fo, F_F_F, n, r),
        rows(f, fo, F_W_GR, n, r), rows(f, fo, F_W_GG, n, r), field(i, io, I_SINCE_US, n), field(i, io, I_CAND, n),
        rows(b, bo, B_FAILED, n, r), rows(f, fo, F_H, n, r), rows(f, fo, F_LAST_CMD, n, r),
        fl[FL_REC_US], field(i, io, I_RECOVER_UNTIL_US, n), sc[SC_REC_DAMP],
        fl[FL_USE_AVAIL] != 0, rows(b, bo, B_AVAIL, n, r), field(f, fo, F_PU, r), rows(f, fo, F_PT, 3, r),
        field(f, fo, F_F_HALF, r), field(f, fo, F_F_MAX, r), field(f, fo, F_INV_F_MAX, r), sc[SC_IDLE_CMD],
        field(f, fo, F_AI, n),
        field(i, io, I_PHASE_OUT, n), field(f, fo, F_U, n), rows(f, fo, F_TORQUE_LAW, n, 3), rows(f, fo, F_TAU, n, 3),
        field(f, fo, F_D1, n), field(f, fo, F_ALT_INT_OUT, n), field(b, bo, B_D1_LIMITED, n),
        field(b, bo, B_THRUST_CLAMPED, n), rows(b, bo, B_CHAIN_SATURATED, n, N_CHAINS),
        rows(f, fo, F_DIST_OUT, n, N_CHAINS), rows(f, fo, F_XYI_OUT, n, N_CHAINS), field(b, bo, B_DIST_LIMITED, n),
        rows(f, fo, F_ARM_OUT, n, 3), rows(b, bo, B_NEWLY, n, r), rows(f, fo, F_D_HAT, n, r),
        rows(f, fo, F_TORQUE, n, 3), rows(f, fo, F_F_OUT, n, r), rows(f, fo, F_ALLOC_CMD, n, r),
        rows(f, fo, F_CMD, n, r))
    if fast:
        _core_commit(omega, f, fo, i, io, b, bo, n, r)
    return fast


@numba.njit(cache=True)
def _core_commit(omega, f, fo, i, io, b, bo, n, r):
    """The state a step leaves for the next one, from its outputs (the slot of ``fo``, ``io``, ``bo``) and
    its decision: the setpoint it flew (the next jump test's), the phases, the law's integrals and
    disturbance estimates (zeroed on the ground: no wind-up), what the torque-disturbance estimate compares
    next (this body rate, the torque applied with its damping, the thrust), the pilot's thrust flag and the
    motor commands (what the detector compares next); and the detector's latched state copied into the slot
    (its MotorHealth). The thrust-limited flag is False (the fast allocation limits nothing; the caller
    writes the general allocator's after this). (Element by element, on the buffers: numba's slice
    assignments made this 8 times the machine code, read cold each tick.)"""
    fl = field(i, io, I_FLAGS, 8)
    fl[FL_HAS_PREV] = 1
    integrate = f[fo[F_LAW_K] + K_INT_GAIN] > 0.0  # (CTL_AZ_I = 0 keeps the bumpless preset)
    use_ov = fl[FL_USE_OV] != 0
    for v in range(n):
        flying = b[bo[B_FLYING] + v]
        for j in range(3):
            f[fo[F_PREV_POS] + 3 * v + j] = f[fo[F_SP_POS] + 3 * v + j]
            f[fo[F_PREV_OMEGA] + 3 * v + j] = omega[v, j]
            f[fo[F_APPLIED_TORQUE] + 3 * v + j] = f[fo[F_TORQUE] + 3 * v + j]
            f[fo[F_DIST_ARM] + 3 * v + j] = f[fo[F_ARM_OUT] + 3 * v + j] if flying else 0.0
        for j in range(N_CHAINS):
            f[fo[F_DIST] + N_CHAINS * v + j] = f[fo[F_DIST_OUT] + N_CHAINS * v + j] if flying else 0.0
            f[fo[F_XYI] + N_CHAINS * v + j] = f[fo[F_XYI_OUT] + N_CHAINS * v + j] if flying else 0.0
        f[fo[F_PREV_YAW] + v] = f[fo[F_SP_YAW] + v]
        i[io[I_PHASE] + v] = i[io[I_PHASE_OUT] + v]
        if not flying:
            f[fo[F_ALT_INT] + v] = 0.0
        else:
            f[fo[F_ALT_INT] + v] = f[fo[F_ALT_INT_OUT] + v] if integrate else f[fo[F_AI] + v]
        u = f[fo[F_U] + v]
        f[fo[F_PREV_U] + v] = u
        f[fo[F_THRUST_PREV] + v] = u
        b[bo[B_THRUST_LIMITED] + v] = False
        b[bo[B_THRUST_MANUAL] + v] = use_ov and b[bo[B_THRUST_ON] + v]
        for k in range(r):
            f[fo[F_LAST_CMD] + r * v + k] = f[fo[F_CMD] + r * v + k]
            f[fo[F_H_OUT] + r * v + k] = f[fo[F_H] + r * v + k]  # (MotorHealth: the latched state, copied)
            b[bo[B_FAILED_OUT] + r * v + k] = b[bo[B_FAILED] + r * v + k]
