"""``python -m sitl``: the 3P-MAV6 physics process (see ``--help``)."""

from __future__ import annotations

import argparse
import math
import sys

from mav6.geo import GeoOrigin
from mav6.link.ports import Ports
from mav6.link.process import release_llvm_pages, run_stoppable
from mav6.link.urls import AddressError, parse_udp_url
from mav6.vehicle import DEFAULT_VEHICLE, VehicleFileError, load_vehicle


def parse_speed(text: str) -> float:
    if text.strip().lower() == "max":
        return math.inf
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"speed must be a number or 'max', not {text!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"speed must be positive, not {text!r}")
    return v


FAULT_HELP = """\
fault injection (--fault SPEC, repeatable; --faults FILE):
  SPEC is "t=SECONDS WHAT [for=SECONDS]", applied at the first step whose
  simulated time is >= t (for=S undoes it S seconds later). WHAT is one of:
    motor=N thrust=F        motor N (1..6): F=0 stops it (it spins down),
                            0<F<1 a damaged propeller giving F of its thrust,
                            F=1 healthy again
    gps=off | gps=on        the GPS stops / resumes sending fixes
    baro_step_hpa=X         the barometer reads X hPa high (0 clears)
    mag_bias_gauss=X,Y,Z    magnetometer bias, body frame, gauss (0,0,0 clears)
    gust=N,E,D              extra wind, NED, m/s (0,0,0 clears)
    battery_sag_v=V         a bad cell: the pack loses V volts (0 clears)
    imu=freeze | imu=ok     the IMU repeats its last sample / runs again
  examples: --fault "t=15 motor=1 thrust=0"   --fault "t=10 gust=5,0,0 for=2"
  FILE is TOML, a list of [[event]] tables with the same keys and t_s for
  the time, e.g.
    [[event]]
    t_s = 15.0
    motor = 1
    thrust = 0.5
  A ground station's MAV_CMD_INJECT_FAILURE (with the autopilot's
  SYS_FAILURE_EN = 1) reaches the SITL through the autopilot and applies at
  the next step.
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sitl",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=FAULT_HELP,
        description="Physics of the 3P-MAV6 hexarotor in lockstep with an autopilot over MAVLink "
                    "(HIL_SENSOR/HIL_GPS out, HIL_ACTUATOR_CONTROLS in). The SITL is the clock: it "
                    "advances only when the autopilot has answered the current step.",
    )
    p.add_argument("--vehicle", default=str(DEFAULT_VEHICLE),
                   help="vehicle file (TOML) with mass, inertia, rotor table, sensors, home "
                        "(default: the 3P-MAV6, sitl/vehicles/mav6.toml)")
    p.add_argument("--autopilot", metavar="URL", default=None,
                   help="where the autopilot listens, pymavlink style (default udpout:127.0.0.1:4560, "
                        "plus the instance number)")
    p.add_argument("--port", type=int, default=0, metavar="P",
                   help="local UDP port of the SITL's own socket, which the autopilot answers (default 0: "
                        "any free port); only HIL_ACTUATOR_CONTROLS from the --autopilot address are used")
    p.add_argument("-i", "--instance", type=int, default=0, metavar="N",
                   help="instance number: adds N to every port, to run N vehicles side by side")
    p.add_argument("--rate", type=float, default=250.0, metavar="HZ",
                   help="sensor and lockstep rate in Hz of simulated time (default 250)")
    p.add_argument("--physics-rate", type=float, default=500.0, metavar="HZ",
                   help="integrator rate in Hz, a whole multiple of --rate (default 500)")
    p.add_argument("--speed", type=parse_speed, default=1.0, metavar="1|N|max",
                   help="pacing: 1 = real time (for a person with QGroundControl), N = N times faster, "
                        "max = as fast as lockstep allows (default 1). A ceiling: over 0.1 s behind it (a "
                        "loaded machine, a stalled autopilot), the pace starts again from then, no burst")
    p.add_argument("--seed", type=int, default=0, help="seed of the one random generator (sensor noise, "
                                                       "turbulence); same seed and inputs, same flight")
    p.add_argument("--wind", default=None, metavar="SPEED[,FROM_DEG[,TURB]]",
                   help="steady wind in m/s blowing from FROM_DEG (0 = from the north), plus turbulence "
                        "standard deviation in m/s (default: no wind)")
    p.add_argument("--duration", type=float, default=0.0, metavar="S",
                   help="stop after S seconds of simulated time (default: run until stopped)")
    p.add_argument("--log", default=None, metavar="FILE",
                   help="write truth and motor commands at every step to FILE (.csv or .npz)")
    p.add_argument("--resend-ms", type=float, default=20.0, metavar="MS",
                   help="wall-clock wait before resending an unanswered step, at most 100 (default 20)")
    p.add_argument("--spin-us", type=float, default=1000.0, metavar="US",
                   help="when not pacing (--speed max, or behind), poll for the answer up to US microseconds "
                        "before blocking: faster lockstep for a busy core; 0 never spins (default 1000)")
    p.add_argument("--truth-port", type=int, default=None, metavar="P",
                   help="UDP port on 127.0.0.1 where viewers ask for the truth side stream (default 19600 plus "
                        "the instance number, skipped with a warning when busy; 0 = none); it never slows the lockstep "
                        "(sitl/truth_stream.py)")
    p.add_argument("--no-ground", action="store_true", help="no ground contact (free fall checks)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help='a timed fault, e.g. "t=15 motor=1 thrust=0" (repeatable; grammar below)')
    p.add_argument("--faults", default=None, metavar="FILE",
                   help="a scenario file (TOML) of timed [[event]] faults (format below)")
    return p


def main(argv: list[str] | None = None) -> int:
    return run_stoppable("sitl", _run, build_parser().parse_args(argv))


def _run(args) -> int:
    # imports that compile or allocate come after argument parsing, so --help is instant
    from sitl.environment import WindConfig
    from sitl.faults import FaultSchedule, FaultSpecError, load_scenario, parse_spec
    from sitl.hil_link import HilLink
    from sitl.log import TruthLog
    from sitl.runner import RunConfig, run_lockstep, warm_up
    from sitl.sensors import SensorRateError
    from sitl.simulation import SimConfig, Simulation

    def fail(msg: str) -> int:
        print(f"sitl: error: {msg}", file=sys.stderr)
        return 2

    if args.instance < 0 or args.instance > 1000:
        return fail(f"-i must be between 0 and 1000, not {args.instance}")
    if not 0 <= args.port < 65536:
        return fail(f"--port must be between 0 and 65535, not {args.port}")
    if not 0 < args.resend_ms <= 100:
        return fail(f"--resend-ms must be in (0, 100], not {args.resend_ms:g}")
    if args.duration < 0:
        return fail("--duration must not be negative")
    try:
        vehicle = load_vehicle(args.vehicle)
        wind = WindConfig.parse(args.wind) if args.wind else WindConfig()
        url = args.autopilot or f"udpout:127.0.0.1:{Ports(args.instance).sim}"
        address = parse_udp_url(url, default_mode="out")
        sim = Simulation(vehicle, SimConfig(sensor_rate_hz=args.rate, physics_rate_hz=args.physics_rate,
                                            seed=args.seed, wind=wind, ground=not args.no_ground))
        events = load_scenario(args.faults, sim.model.n_rotors) if args.faults else []
        for spec in args.fault:
            events += parse_spec(spec, sim.model.n_rotors)
        faults = FaultSchedule(events)
        log = TruthLog(args.log, sim.model.n_rotors) if args.log else None
    except FaultSpecError as e:
        return fail(str(e))
    except (VehicleFileError, AddressError, SensorRateError, ValueError) as e:
        return fail(str(e))
    except OSError as e:
        return fail(f"cannot open {args.log}: {e.strerror}")
    try:
        link = HilLink(address, GeoOrigin(vehicle.home.lat_deg, vehicle.home.lon_deg, vehicle.home.alt_amsl_m),
                       bind_port=args.port, spin_budget_s=max(args.spin_us, 0.0) * 1e-6)
    except OSError as e:
        return fail(f"cannot open the simulator socket on UDP port {args.port}: {e.strerror}")
    truth = None
    truth_port = Ports(args.instance).truth if args.truth_port is None else args.truth_port
    if truth_port:
        from sitl.truth_stream import TruthStream

        try:
            truth = TruthStream(truth_port)
        except OSError as e:
            if args.truth_port is not None:  # asked for by name: a start-up error
                link.close()
                return fail(f"cannot open the truth side stream on UDP port {truth_port}: {e.strerror}")
            # the default port: a side service only, so two SITLs sharing an instance still fly
            print(f"sitl: no truth side stream (UDP port {truth_port}: {e.strerror})", file=sys.stderr)
    config = RunConfig(speed=args.speed, duration_s=args.duration, resend_s=args.resend_ms / 1000.0)
    try:
        from mav6.kernels import SITL, cold_kernels, say_progress

        say_progress("sitl", cold_kernels(SITL), lambda t: print(t, file=sys.stderr, flush=True))
        warm_up(vehicle, sim.config)
        release_llvm_pages()  # every per-tick kernel is loaded: LLVM is not needed again
        stats = run_lockstep(sim, link, config, log, faults=faults, on_tick=truth.on_tick if truth else None,
                             on_tick_due=truth.next_turn_wall_s if truth else None)
        print(f"sitl: ran {stats.ticks} steps ({stats.ticks * sim.period_us * 1e-6:.1f} s simulated) in "
              f"{stats.wall_s:.2f} s wall, {stats.resends} resends, {stats.looped} in the compiled loop"
              + (f", behind the pace by over {config.pace_slack_s:g} s {stats.pace_restarts} "
                 f"time{'s' if stats.pace_restarts > 1 else ''} (paced again from then)" if stats.pace_restarts
                 else ""), file=sys.stderr)
    except KeyboardInterrupt:
        print(f"sitl: stopped at t = {sim.time_us * 1e-6:.3f} s", file=sys.stderr)
    finally:
        if log is not None:
            log.close()
        link.close()
        if truth is not None:
            truth.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
