"""``python -m gcs_tools``: the toolbox (see ``--help`` of each subcommand).

argparse, kept: the standard library's parser already gives every
subcommand its own ``--help``, and the tool needs no more than that.
Heavy imports (pymavlink, numpy, matplotlib) happen inside each command, so
``--help`` is instant.
"""

from __future__ import annotations

import argparse
import sys
import textwrap

EPILOG = """\
Quick start (two terminals):
  gcs_tools stack --speed 4          # SITL + autopilot, 4x real time
  gcs_tools goto 15 20 30 --tlog flight.tlog
  gcs_tools plot flight.tlog         # flight.png (Fig. 5) and flight_path.png
  gcs_tools view --api               # the flight live on http://127.0.0.1:8080
Or all of it in one command: gcs_tools demo
"""


def _connection(p: argparse.ArgumentParser, api_help: bool = True) -> None:
    g = p.add_argument_group("connection")
    g.add_argument("-i", "--instance", type=int, default=0, metavar="N",
                   help="vehicle instance (the stack's -i): listens on UDP 14550+N (default 0)")
    g.add_argument("--connect", metavar="URL", default=None,
                   help="pymavlink URL instead (udpin:0.0.0.0:14550, udpout:HOST:PORT, tcp:HOST:PORT, …)")
    if api_help:
        g.add_argument("--api", action="store_true",
                       help="use the API/MAVSDK port 14540+N instead of QGroundControl's 14550+N (to run "
                            "beside another tool or QGroundControl)")
    g.add_argument("--sysid", type=int, default=None, metavar="S",
                   help="the vehicle with system id S (several vehicles on one port: gcs_tools stack --count K "
                        "sends them all to the first instance's port, instance N as system N+1); default: "
                        "the first vehicle heard")
    g.add_argument("--timeout", type=float, default=10.0, metavar="S",
                   help="seconds (wall clock) to wait for the vehicle's first heartbeat (default 10)")


def _recording(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("recording")
    g.add_argument("--tlog", metavar="FILE", default=None,
                   help="record every message, both ways, to FILE (.tlog, replayable in QGroundControl/MAVProxy)")
    g.add_argument("--csv", metavar="FILE", default=None,
                   help="record position, attitude, phase and heartbeat fields to FILE (CSV)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gcs_tools", formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG,
        description="Ground-station tools for the 3P-MAV6 SITL and autopilot (PX4 identity, MAVLink over UDP). "
                    "Each command has its own --help.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("stack", help="start the SITL and the autopilot together (Ctrl-C stops both)",
                       description="Start the SITL and the autopilot, ready for QGroundControl on UDP 14550 and "
                                   "MAVSDK on 14540 (+N for instance N). Stops both on Ctrl-C, or as soon as "
                                   "either dies, returning its error.")
    s.add_argument("--speed", default="1", help="1 = real time (default), N = N times faster, max")
    s.add_argument("--seed", type=int, default=0, help="random seed of the first vehicle (+k for vehicle k)")
    s.add_argument("--vehicle", default=None, help="vehicle file (default: the 3P-MAV6)")
    s.add_argument("-i", "--instance", type=int, default=0, metavar="N", help="first instance number")
    s.add_argument("--count", type=int, default=1, metavar="N", help="number of vehicles, one port set each")
    s.add_argument("--params", metavar="FILE", default=None,
                   help="autopilot parameter file (loaded at start, saved on every change)")
    s.add_argument("--log", metavar="FILE", default=None,
                   help="the autopilot's per-tick CSV log (estimate, setpoint, phase) to FILE")
    _view_option(s)

    g = sub.add_parser("goto", help="arm, take off and fly to a local NED point (offboard), then hold",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="PX4's offboard sequence: stream SET_POSITION_TARGET_LOCAL_NED, switch to "
                                   "OFFBOARD, arm, keep streaming until the vehicle has arrived and held, then "
                                   "switch to Hold. Shows distance, Table I phase and attitude while flying; "
                                   "ends with the arrival time (simulated seconds after arming), the final "
                                   "error and the largest tilt.",
                       epilog="The paper's scenario: gcs_tools goto 15 20 30")
    g.add_argument("x", type=float, help="north of the local origin, m")
    g.add_argument("y", type=float, help="east of the local origin, m")
    g.add_argument("h", type=float, help="height above the local origin (home), m")
    g.add_argument("--yaw", type=float, default=0.0, metavar="DEG", help="heading, degrees (default 0: north)")
    g.add_argument("--radius", type=float, default=0.5, metavar="M", help="arrival radius (default 0.5 m)")
    g.add_argument("--tilt", type=float, default=2.0, metavar="DEG",
                   help="arrived only with |roll|, |pitch| under this (default 2°)")
    g.add_argument("--hold", type=float, default=5.0, metavar="S",
                   help="simulated seconds to hold inside the radius before done (default 5)")
    g.add_argument("--max-time", type=float, default=120.0, metavar="S",
                   help="give up after S simulated seconds (default 120)")
    g.add_argument("--then", default="LOITER", metavar="MODE",
                   help="mode to switch to when arrived (default LOITER = Hold; '' stays in OFFBOARD, "
                        "which fails safe to Hold when the stream stops)")
    _connection(g)
    _recording(g)

    for name, text in (("arm", "arm (after waiting for the pre-arm checks)"), ("disarm", "disarm"),
                       ("land", "land where it is (NAV_LAND)"), ("rtl", "return to launch and land")):
        c = sub.add_parser(name, help=text, description=text[0].upper() + text[1:] + ".")
        if name == "disarm":
            c.add_argument("--force", action="store_true", help="disarm in the air too (the vehicle falls)")
        _connection(c)
    c = sub.add_parser("mode", help="switch flight mode (POSCTL, LOITER/HOLD, MISSION, RTL, LAND, OFFBOARD, …)",
                       description="Switch to a PX4 flight mode (DO_SET_MODE), confirmed by the heartbeat.")
    c.add_argument("name", help="MANUAL, STABILIZED, ALTCTL, POSCTL, TAKEOFF, LOITER (HOLD), MISSION, RTL, LAND, "
                                "OFFBOARD")
    _connection(c)

    mi = sub.add_parser("mission", help="upload, download, run or clear a mission (.plan or .waypoints)",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        description="Missions in QGroundControl's files: a .plan (JSON, mission.items of "
                                    "SimpleItem) or a .waypoints (QGC WPL 110 text; line 0 is the planned home, "
                                    "the mission is lines 1..N). Files are checked before upload; an error "
                                    "names the item or line.")
    msub = mi.add_subparsers(dest="action", required=True, metavar="ACTION")
    for name, text in (("upload", "check FILE and upload it"), ("download", "download the mission into FILE"),
                       ("run", "upload FILE, arm, fly it (AUTO.MISSION) and wait for the end"),
                       ("clear", "delete the vehicle's mission"), ("check", "check FILE only (no vehicle)")):
        c = msub.add_parser(name, help=text, description=text[0].upper() + text[1:] + ".")
        if name != "clear":
            c.add_argument("file", help=".plan or .waypoints file")
        if name != "check":
            _connection(c)
        if name == "run":
            c.add_argument("--max-time", type=float, default=600.0, metavar="S",
                           help="give up after S simulated seconds (default 600)")
            _recording(c)

    pa = sub.add_parser("params", help="list, get, set, save, load, diff the autopilot's parameters",
                        description="The vehicle's parameters over MAVLink (PARAM_REQUEST_LIST / READ / SET). Files "
                                    "are QGroundControl's parameter format (tab separated: vehicle id, component "
                                    "id, name, value, type), which QGroundControl, MAVProxy and the autopilot's "
                                    "--params read.")
    psub = pa.add_subparsers(dest="action", required=True, metavar="ACTION")
    c = psub.add_parser("list", help="all parameters (or those matching PATTERN)")
    c.add_argument("pattern", nargs="?", default=None, help="shell pattern such as 'CTL_*'")
    c = psub.add_parser("get", help="one parameter's value")
    c.add_argument("name")
    c = psub.add_parser("set", help="set one parameter (checked against its range first)")
    c.add_argument("name")
    c.add_argument("value")
    c = psub.add_parser("save", help="save every parameter to FILE")
    c.add_argument("file")
    c = psub.add_parser("load", help="set every parameter of FILE that differs from the vehicle's")
    c.add_argument("file")
    c = psub.add_parser("diff", help="parameters that differ from the defaults (or from FILE)")
    c.add_argument("--against", metavar="FILE", default=None,
                   help="a saved parameter file (default: this autopilot's built-in defaults)")
    for c in psub.choices.values():
        _connection(c)

    lg = sub.add_parser("log", help="record a flight to a .tlog (and CSV) until Ctrl-C, a duration or landing",
                        description="Record every message of the link to a .tlog (pymavlink's format, which "
                                    "QGroundControl and MAVProxy replay) and chosen fields to a CSV. Run it on the "
                                    "API port (--api) beside goto/mission/QGroundControl on the GCS port.")
    lg.add_argument("tlog", help="output .tlog file")
    lg.add_argument("--csv", metavar="FILE", default=None, help="also write chosen fields to FILE (CSV)")
    lg.add_argument("--messages", default=None, metavar="LIST",
                    help="comma-separated messages for the CSV (default LOCAL_POSITION_NED,ATTITUDE,"
                         "NAMED_VALUE_INT.PHASE,HEARTBEAT)")
    lg.add_argument("--duration", type=float, default=None, metavar="S",
                    help="stop after S seconds of the vehicle's (simulated) clock")
    lg.add_argument("--until-landed", action="store_true",
                    help="stop when the vehicle, having armed, is disarmed again")
    lg.add_argument("--rate", type=float, default=None, metavar="HZ",
                    help="ask for LOCAL_POSITION_NED and ATTITUDE at HZ (wall clock) on this link")
    _connection(lg)

    pl = sub.add_parser("plot", help="the paper's Fig. 5 (x, y, h, φ, θ, ψ against time) and the path, as PNG",
                        description="Plot a flight from a .tlog (LOCAL_POSITION_NED, ATTITUDE, NAMED_VALUE_INT "
                                    "PHASE, SET_POSITION_TARGET_LOCAL_NED / POSITION_TARGET_LOCAL_NED) or from "
                                    "the autopilot's --log CSV: x, y, h and φ, θ, ψ against simulated time with "
                                    "the setpoints and the phase changes marked (Fig. 5), and the path top-down "
                                    "and in 3-D.")
    pl.add_argument("file", help=".tlog, or the autopilot's --log .csv")
    pl.add_argument("-o", "--output", metavar="PNG", default=None, help="Fig. 5 file (default FILE with .png)")
    pl.add_argument("--path", metavar="PNG", default=None, help="path figure (default FILE_path.png)")

    de = sub.add_parser("demo", help="the reference flight end to end: stack, goto 15 20 30, log, plot, stop",
                        description="Start the stack on a free instance in lockstep at a speed-up, fly the paper's "
                                    "scenario (goto 15 20 30), record the .tlog, the telemetry CSV and the "
                                    "autopilot's per-tick log, plot Fig. 5 and the path, print the arrival time "
                                    "and errors, and stop the stack.")
    de.add_argument("--out", metavar="DIR", default="demo", help="output directory (default ./demo)")
    de.add_argument("--speed", default="max", help="lockstep pacing: N times real time, or max (default)")
    de.add_argument("-i", "--instance", type=int, default=None, metavar="N",
                    help="instance to use (default: the first free one from 0)")
    de.add_argument("--seed", type=int, default=0, help="simulator seed (default 0)")
    _view_option(de)
    pi = sub.add_parser("pilot", help="fly it yourself: a terminal cockpit (keys or a gamepad, per-axis "
                                      "auto/semi/manual)",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        description="A terminal cockpit (Textual). Keys fly spring-centred sticks (a released "
                                    "key is back at centre within 1 s), flip each axis between auto, semi and "
                                    "manual, and arm, take off, land, return or hold. The panel shows per axis "
                                    "its mode, setpoint and estimate, the Table I phase, flight mode, armed "
                                    "state, battery and the vehicle's messages. Sticks go out at a steady "
                                    "rate whatever the screen does. Quitting (q) releases everything and "
                                    "leaves the vehicle holding.",
                        epilog="Keys: " + "arrows roll/pitch, w/s throttle, a/d yaw (shift: full stick); "
                               "1-4 cycle the switch of alt, yaw, roll/y, pitch/x (auto, semi, manual), 0 "
                               "releases them (the flight mode decides); t take off, g arm, k disarm, l land, "
                               "r return, h hold, p position mode; q quit.")
    pi.add_argument("--send", choices=("manual", "rc"), default="manual",
                    help="MANUAL_CONTROL (default, what QGroundControl's joystick sends) or RC_CHANNELS_OVERRIDE")
    pi.add_argument("--rate", type=float, default=25.0, metavar="HZ", help="stick rate, wall clock (default 25)")
    pi.add_argument("--gamepad", action="store_true",
                    help="add a gamepad's sticks to the keys' (needs the gamepad extra: pygame)")
    pi.add_argument("--gamepad-axes", default="3,-4,-1,0", metavar="R,P,T,Y",
                    help="the pad's axis numbers for roll, pitch, throttle, yaw; '-' inverts (default 3,-4,-1,0: "
                         "Mode 2 on an Xbox-style pad under Linux)")
    _connection(pi)

    ma = sub.add_parser("manual", help="a scripted stick session (RC_CHANNELS_OVERRIDE), recording what the "
                                       "vehicle did",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        description="Send a timed script of stick and axis-mode-switch positions as "
                                    "RC_CHANNELS_OVERRIDE at a steady rate, print each step, and record the "
                                    "vehicle's clock, axis modes, phase, position and attitude.",
                        epilog="Script lines: DURATION_S then NAME=VALUE ... (sticks roll pitch throttle yaw in "
                               "µs; switches alt_sw yaw_sw roll_sw pitch_sw = auto|semi|manual or µs), or "
                               "'release' (0 on every channel) or 'stop' (send nothing). Example:\n"
                               "  1.0 roll_sw=semi\n  2.0 roll=2000\n  6.0 roll=1500\n  3.0 stop")
    ma.add_argument("script", nargs="?", default=None, help="script file (see below)")
    ma.add_argument("--step", action="append", metavar='"S NAME=VALUE ..."',
                    help="a script line on the command line (repeatable; after the file's steps)")
    ma.add_argument("--rate", type=float, default=25.0, metavar="HZ",
                    help="override rate, wall clock (default 25)")
    ma.add_argument("--csv", metavar="FILE", default=None,
                    help="record what the vehicle did to FILE (ch1-ch8 the channels sent, rc1-rc8 those the "
                         "vehicle follows; a step's length on the vehicle is read from rc*)")
    _connection(ma)
    add_batch_parser(sub)
    add_campaign_parser(sub)
    add_view_parser(sub)
    return p


def add_campaign_parser(sub) -> None:
    c = sub.add_parser("campaign", help="fly a campaign file (sweeps, dispersions, missions) on Dask, rows as Parquet",
                       description="Fly the campaign a TOML file describes (README \"Campaigns\") in chunks on a "
                                   "Dask cluster: this machine's cores by default, or --scheduler. Writes "
                                   "OUT/flights.parquet (a row per flight), OUT/summary.csv (per sweep point) and "
                                   "OUT/campaign.png; started again with the same --out it flies only what is "
                                   "missing.")
    c.add_argument("file", help="the campaign file (.toml)")
    c.add_argument("--out", default=None, help="results folder (default: the file's name without .toml)")
    c.add_argument("--workers", type=int, default=2, help="local worker processes, one per core (default 2)")
    c.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                   help="an existing Dask scheduler instead of a local cluster (its workers need this package)")
    c.add_argument("--quiet", action="store_true", help="no progress bar")


def _view_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--view", nargs="?", type=int, const=-1, default=None, metavar="PORT",
                   help="also serve the live page (gcs_tools view) on http://127.0.0.1:PORT (default 8080+N); it "
                        "listens on the API port 14540+N, leaving QGroundControl's 14550+N free")


def add_view_parser(sub) -> None:
    v = sub.add_parser("view", help="the flight live in the browser (3-D vehicle, Fig. 5, phases), or a replay",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description=textwrap.fill(
                                   "Serve a page on http://127.0.0.1:PORT showing the vehicle in 3-D as its rotor "
                                   "table draws it (rotors coloured by spin, each one's command), its trail, the "
                                   "setpoint, home and the mission; the paper's Fig. 5 as live charts (estimate, "
                                   "setpoint, truth, Table I phase); phase, axis modes, flight mode, battery, wind "
                                   "and STATUSTEXT. Live, it listens on the ground-station port and asks the SITL "
                                   "for its truth side stream; it sends no command. With FILE (.tlog, or the "
                                   "autopilot's --log CSV) it replays the flight with a time slider.", 79),
                       epilog="Examples:\n  gcs_tools view                 # the stack of instance 0, page on :8080\n"
                              "  gcs_tools view --api -i 2      # instance 2 beside gcs_tools goto -i 2\n"
                              "  gcs_tools view demo/flight.tlog")
    v.add_argument("file", nargs="?", default=None, help="a .tlog or the autopilot's --log .csv to replay")
    v.add_argument("--port", type=int, default=None, metavar="PORT",
                   help="the page's HTTP port on 127.0.0.1 (default 8080+N; 0: any free port)")
    v.add_argument("--vehicle", default=None, help="vehicle file to draw (default: the 3P-MAV6)")
    v.add_argument("--truth-port", type=int, default=None, metavar="P",
                   help="the SITL's truth side stream (default UDP 19600+N on 127.0.0.1)")
    v.add_argument("--no-truth", action="store_true", help="do not ask the SITL for truth")
    _connection(v)


def add_batch_parser(sub) -> None:
    """The ``batch`` subcommand's options (kept here so ``--help`` imports nothing heavy)."""
    b = sub.add_parser("batch", help="fly many seeded flights in-process, vectorised (no sockets)",
                       description="Fly N copies of the reference flight (or a goto) in-process with the same "
                                   "physics, sensors, estimator, control law and allocation as the two processes, "
                                   "vectorised over N, under seeded dispersions; print a summary table and draw "
                                   "the spread.")
    b.add_argument("--count", type=int, default=1000, help="number of flights (default 1000)")
    b.add_argument("--duration", type=float, default=60.0, help="simulated seconds per flight (default 60)")
    b.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    b.add_argument("--workers", type=int, default=2, help="worker processes, one per core (default 2)")
    b.add_argument("--chunk", type=int, default=None,
                   help="flights per chunk (default gcs_tools.batch.CHUNK_FLIGHTS, 500); chunk k flies with seed "
                        "(SEED, k), so the results do not depend on --workers")
    b.add_argument("--target", nargs=3, type=float, default=(15.0, 20.0, 30.0), metavar=("X", "Y", "H"),
                   help="goto target: x north, y east, H above home, m (default 15 20 30)")
    b.add_argument("--mass-sigma", type=float, default=0.05, help="relative 1-sigma of the true mass (0.05)")
    b.add_argument("--inertia-sigma", type=float, default=0.05, help="relative 1-sigma of the inertia (0.05)")
    b.add_argument("--wind-max", type=float, default=3.0, help="steady wind up to this speed, m/s (3)")
    b.add_argument("--turbulence", type=float, default=0.0, help="turbulence 1-sigma per axis, m/s (0)")
    b.add_argument("--random-heading", action="store_true", help="each flight's heading uniform in (-180°, 180°]")
    b.add_argument("--target-radius", type=float, default=0.0, metavar="R",
                   help="each target drawn uniformly within R m of home horizontally, at height H (0: --target)")
    b.add_argument("--arrival-radius", type=float, default=0.5, help="arrived: this close to the target, m (0.5)")
    b.add_argument("--compare-paper", action="store_true",
                   help="fly the same campaign again with CTL_PAPER=1 (MODEL.md's law) and print both side by side")
    b.add_argument("--envelope", action="store_true",
                   help="the envelope campaign of the README: mass and inertia 1-sigma 5 %% (clipped ±10 %%), wind "
                        "0-8 m/s from any direction with 1 m/s turbulence, random heading, targets within 50 m at "
                        "30 m, 150 s, arrival within 1 m (holding, any tilt), defaults against CTL_PAPER=1")
    b.add_argument("--motor-fail-prob", type=float, default=0.0,
                   help="probability that a flight loses one motor between 10 and 40 s (0)")
    b.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="an autopilot parameter for every flight, e.g. CTL_HOLD_VEL=1 (repeatable)")
    b.add_argument("--mission", default=None, metavar="FILE",
                   help="fly this QGroundControl .plan or .waypoints mission instead of the goto (take-off, items, "
                        "RTL or land; implies --commander real)")
    b.add_argument("--commander", choices=("vectorised", "real"), default=None,
                   help="vectorised: the scripted goto over N at once (fast, default for a goto); real: one real "
                        "commander per vehicle, so modes, failsafes and the motor-failure action run (~80 µs a "
                        "vehicle-tick; default for --mission)")
    b.add_argument("--plot", default="batch_spread.png", help="PNG of the spread ('' for none)")
    b.add_argument("--save", default=None, help="write per-flight figures to this .npz")
    b.add_argument("--quiet", action="store_true", help="no progress bar")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from gcs_tools.connect import ToolError
    from gcs_tools.ui import fail

    try:
        return dispatch(args)
    except ToolError as e:
        return fail(str(e))
    except KeyboardInterrupt:
        return fail("interrupted")


def dispatch(args) -> int:
    if args.command == "stack":
        from gcs_tools.stack import run_stack

        if args.count < 1:
            print("gcs_tools: error: --count must be at least 1", file=sys.stderr)
            return 2
        if args.count > 1 and (args.params or args.log):
            print("gcs_tools: error: --params and --log are for one vehicle (--count 1)", file=sys.stderr)
            return 2
        extra = (["--params", args.params] if args.params else []) + (["--log", args.log] if args.log else [])
        return run_stack(args.count, args.instance, args.speed, args.seed, args.vehicle, extra, view=args.view)
    if args.command == "goto":
        from gcs_tools.fly import cmd_goto

        return cmd_goto(args)
    if args.command in ("mode", "arm", "disarm", "land", "rtl"):
        from gcs_tools.fly import cmd_simple

        return cmd_simple(args)
    if args.command == "mission":
        from gcs_tools.mission import cmd_mission

        return cmd_mission(args)
    if args.command == "params":
        from gcs_tools.params import cmd_params

        return cmd_params(args)
    if args.command == "log":
        from gcs_tools.telemetry import cmd_log

        return cmd_log(args)
    if args.command == "plot":
        from gcs_tools.plot import cmd_plot

        return cmd_plot(args)
    if args.command == "demo":
        from gcs_tools.demo import cmd_demo

        return cmd_demo(args)
    if args.command == "pilot":
        from gcs_tools.pilot import cmd_pilot

        return cmd_pilot(args)
    if args.command == "manual":
        from gcs_tools.manual import cmd_manual

        return cmd_manual(args)
    if args.command == "view":
        from gcs_tools.view import cmd_view

        return cmd_view(args)
    if args.command == "campaign":
        from gcs_tools.campaign import cmd_campaign

        if args.workers < 1:
            print("gcs_tools: error: --workers must be at least 1", file=sys.stderr)
            return 2
        return cmd_campaign(args)
    if args.command == "batch":
        from gcs_tools.batch import main_batch

        if args.count < 1 or args.duration <= 0 or args.workers < 1 or (args.chunk is not None and args.chunk < 1):
            print("gcs_tools: error: --count, --workers and --chunk must be at least 1 and --duration positive",
                  file=sys.stderr)
            return 2
        return main_batch(args)
    return 2


if __name__ == "__main__":
    sys.exit(main())
