"""``python -m gcs_tools``: the toolbox (see ``--help`` of each subcommand)."""

from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gcs_tools", description="Tools for the 3P-MAV6 SITL and autopilot.")
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("stack", help="start the SITL and the autopilot together (Ctrl-C stops both)",
                       description="Start the SITL and the autopilot on their defaults, ready for "
                                   "QGroundControl on UDP 14550 and MAVSDK on 14540.")
    s.add_argument("--speed", default="1", help="1 = real time (default), N = N times faster, max")
    s.add_argument("--seed", type=int, default=0, help="random seed of the first vehicle (+k for vehicle k)")
    s.add_argument("--vehicle", default=None, help="vehicle file (default: the 3P-MAV6)")
    s.add_argument("-i", "--instance", type=int, default=0, metavar="N", help="first instance number")
    s.add_argument("--count", type=int, default=1, metavar="N", help="number of vehicles, one port set each")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "stack":
        from gcs_tools.stack import run_stack

        if args.count < 1:
            print("gcs_tools: error: --count must be at least 1", file=sys.stderr)
            return 2
        return run_stack(args.count, args.instance, args.speed, args.seed, args.vehicle)
    return 2


if __name__ == "__main__":
    sys.exit(main())
