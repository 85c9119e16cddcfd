"""``python -m autopilot``: the 3P-MAV6 flight process (see ``--help``)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from mav6.link.ports import Ports
from mav6.link.process import release_llvm_pages, run_stoppable
from mav6.link.urls import AddressError, parse_udp_url
from mav6.vehicle import DEFAULT_VEHICLE, VehicleFileError, load_vehicle


def parse_goto(text: str) -> tuple[float, float, float, float]:
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--goto wants X,Y,H[,YAW_DEG] in numbers, not {text!r}") from None
    if len(v) not in (3, 4) or not all(math.isfinite(x) for x in v):
        raise argparse.ArgumentTypeError(f"--goto wants X,Y,H[,YAW_DEG], not {text!r}")
    return v[0], v[1], v[2], (v[3] if len(v) == 4 else 0.0)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m autopilot",
        description="Flight software of the 3P-MAV6: estimation from the HIL sensors, the paper's phased "
                    "control law, allocation to six motors, PX4-style modes and the MAVLink link to ground "
                    "stations (QGroundControl on UDP 14550, MAVSDK on 14540).")
    p.add_argument("-i", "--instance", type=int, default=0, metavar="N",
                   help="instance number: adds N to every port, to run N vehicles side by side")
    p.add_argument("--sim", metavar="URL", default=None,
                   help="where to listen for the SITL (default udpin:127.0.0.1:4560 + N)")
    p.add_argument("--gcs", metavar="URL", default=None,
                   help="ground station (QGroundControl) address (default udpout:127.0.0.1:14550 + N)")
    p.add_argument("--api", metavar="URL", default=None,
                   help="API/offboard client (MAVSDK) address (default udpout:127.0.0.1:14540 + N)")
    p.add_argument("--params", metavar="FILE", default=None,
                   help="parameter file: loaded at start, saved on every change; a missing file means "
                        "defaults, then saved there")
    p.add_argument("--estimator", choices=("ekf", "truth"), default="ekf",
                   help="ekf (default): estimate from HIL_SENSOR/HIL_GPS; truth: use the SITL's ground truth "
                        "(debugging only)")
    p.add_argument("--vehicle", default=str(DEFAULT_VEHICLE),
                   help="vehicle file whose rotor table the allocator uses (model constants are parameters)")
    p.add_argument("--goto", type=parse_goto, default=None, metavar="X,Y,H[,YAW_DEG]",
                   help="scripted flight: arm as soon as the estimator is ready and fly to local NED x, y "
                        "(m) at height H (m) above home, heading YAW_DEG (reproducible in simulated time)")
    p.add_argument("--log", metavar="FILE", default=None,
                   help="write the estimate, setpoint, Table I phase and motor commands of every tick to "
                        "FILE (CSV, simulated time; compare with the SITL's --log truth)")
    p.add_argument("--log-dir", metavar="DIR", default=None,
                   help="folder of the per-flight ULog logs (one per armed period, served by the MAVLink log "
                        "protocol; default ~/.local/state/mav6/logs/instance-N)")
    p.add_argument("--spin-us", type=float, default=1000.0, metavar="US",
                   help="while the SITL runs flat out (--speed max: its next tick follows our answer within "
                        "US/2), poll for the next tick up to US microseconds before blocking; 0 never spins "
                        "(default 1000)")
    p.add_argument("--no-gcs", action="store_true", help="no ground-station or API link (simulator only)")
    p.add_argument("--no-one-call", action="store_true",
                   help="fly every tick through the general path (typed samples, a kernel call per stage) "
                        "instead of one compiled call a tick: the same numbers, more CPU (for comparison)")
    p.add_argument("--signing-key", metavar="FILE", default=None,
                   help="MAVLink 2 signing on the ground-station and API links with the 32-byte secret in "
                        "FILE (64 hex digits or 32 raw bytes): outgoing frames signed, unsigned commands, "
                        "parameter sets, missions, mode changes, setpoints and RC overrides refused "
                        "(README \"Signing\"); default: no signing")
    return p


def main(argv: list[str] | None = None) -> int:
    return run_stoppable("autopilot", _run, build_parser().parse_args(argv))


def _run(args) -> int:
    from autopilot.hil_link import SimLink, SimLinkError
    from autopilot.params import ParamError
    from autopilot.registry import build_registry
    from autopilot.runner import FlightProcess, prepare_kernels, run

    def fail(msg: str) -> int:
        print(f"autopilot: error: {msg}", file=sys.stderr)
        return 2

    if not 0 <= args.instance <= 1000:
        return fail(f"-i must be between 0 and 1000, not {args.instance}")
    ports = Ports(args.instance)
    try:
        vehicle = load_vehicle(args.vehicle)
        sim_addr = parse_udp_url(args.sim or f"udpin:127.0.0.1:{ports.sim}", default_mode="in")
        gcs_addr = parse_udp_url(args.gcs or f"udpout:127.0.0.1:{ports.gcs_remote}", default_mode="out")
        api_addr = parse_udp_url(args.api or f"udpout:127.0.0.1:{ports.api_remote}", default_mode="out")
    except (VehicleFileError, AddressError) as e:
        return fail(str(e))
    params = build_registry()
    # PX4's multi-vehicle rule: instance N is system N+1 unless the parameter file says MAV_SYS_ID (issue 18)
    params.set_default("MAV_SYS_ID", min(args.instance + 1, int(params.definition("MAV_SYS_ID").max)))
    params_file = Path(args.params) if args.params else None
    if params_file is not None:
        if params_file.exists():
            try:
                for w in params.load(params_file):
                    print(f"autopilot: warning: {w}", file=sys.stderr)
            except ParamError as e:
                return fail(str(e))
            try:  # written back whole: the file then lists every parameter, as a missing one would
                params.save(params_file)
            except OSError as e:
                print(f"autopilot: warning: cannot write parameter file {params_file}: {e.strerror}", file=sys.stderr)
        else:
            try:
                params.save(params_file)
            except OSError as e:
                return fail(f"cannot write parameter file {params_file}: {e.strerror}")
    from autopilot.flight_log import FlightLog
    from autopilot.ulog import FlightUlog, LogStore, tee

    try:
        log = FlightLog(args.log, len(vehicle.rotors)) if args.log else None
        log_dir = Path(args.log_dir) if args.log_dir else \
            Path.home() / ".local" / "state" / "mav6" / "logs" / f"instance-{args.instance}"
        log_store = LogStore(log_dir)
    except OSError as e:
        return fail(f"cannot write log {e.filename}: {e.strerror}")
    log = tee(log, FlightUlog(log_store, params, len(vehicle.rotors)))  # per-flight ULog (issue 18)
    process = FlightProcess(vehicle.rotors, params, args.estimator, params_file, log)  # runs no kernel yet
    if args.goto is not None:
        x, y, h, yaw = args.goto
        process.commander.script_goto((x, y, -h), math.radians(yaw))
    links = None
    if not args.no_gcs:
        from autopilot.gcs.link import GcsLink, GcsLinkSet
        from autopilot.gcs.transport import LinkError, load_signing_key

        opened: list[GcsLink] = []
        try:
            key = load_signing_key(args.signing_key) if args.signing_key else None
            sysid = int(params["MAV_SYS_ID"])
            opened.append(GcsLink(process.commander, ("0.0.0.0", ports.gcs_local), gcs_addr.sockaddr, name="gcs",
                                  sysid=sysid, signing_key=key, signing_link_id=0, log_store=log_store))
            opened.append(GcsLink(process.commander, ("0.0.0.0", ports.api_local), api_addr.sockaddr, name="api",
                                  sysid=sysid, signing_key=key, signing_link_id=1, log_store=log_store))
        except LinkError as e:
            for link in opened:
                link.close()
            return fail(str(e))
        links = GcsLinkSet(process.commander, opened)
    try:
        # the ground stations see the vehicle (and why it is not ready) while the kernels load
        prepare_kernels(process, links, vehicle.rotors, params)
        release_llvm_pages()  # every per-tick kernel is loaded: LLVM is not needed again
        sim = SimLink(sim_addr, want_truth=args.estimator == "truth")
    except BaseException as e:
        if links is not None:
            links.close()
        if isinstance(e, SimLinkError):
            return fail(str(e))
        raise
    print(f"autopilot: listening for the SITL on udp {sim_addr.host}:{sim_addr.port}; "
          f"ground station {gcs_addr.host}:{gcs_addr.port}, API {api_addr.host}:{api_addr.port}",
          file=sys.stderr, flush=True)
    try:
        run(process, sim, links, spin_budget_s=max(args.spin_us, 0.0) * 1e-6, one_call=not args.no_one_call)
    except KeyboardInterrupt:
        print("autopilot: stopped", file=sys.stderr)
    finally:
        sim.close()
        if links is not None:
            links.close()
        if log is not None:
            log.close()
        w = process.wire
        if process.ticks:
            how = f": {w.ticks:,} in one compiled call ({w.looped:,} of them in its loop), the rest by the " \
                  "general path" if w is not None else " by the general path"
            print(f"autopilot: {process.ticks:,} ticks flown{how}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
