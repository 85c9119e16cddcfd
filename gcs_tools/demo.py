"""``demo``: the reference flight end to end in one command.

Starts the stack on a free instance in lockstep (``--speed max`` unless told),
flies the paper's scenario ``goto 15 20 30`` over MAVLink as any ground
station would, records ``flight.tlog`` and ``flight.csv`` on the link and the
autopilot's per-tick ``autopilot.csv``, stops the stack, and plots Fig. 5 and
the path from the per-tick log (250 rows a simulated second; the link's
telemetry is paced in wall-clock time, so it is sparser at a speed-up).
"""

from __future__ import annotations

import time
from pathlib import Path

from gcs_tools.connect import ToolError, Vehicle, default_url
from gcs_tools.fly import fly_to, summary_lines
from gcs_tools.plot import plot_files
from gcs_tools.record import Recorder
from gcs_tools.stack import exit_status, start_stack, start_viewer, stop_stack
from gcs_tools.ui import say, statustext_printer
from mav6.link.ports import Ports

SCENARIO = (15.0, 20.0, 30.0)  # MODEL.md "The paper's scenario": (x, y, h, ψ) = (15, 20, 30, 0)


def free_instance(start: int = 0) -> int:
    for n in range(start, start + 200):
        if Ports(n).free():
            return n
    raise ToolError("no free instance: every port set from 0 to 199 is in use")


def cmd_demo(args) -> int:
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ToolError(f"cannot create {out}: {e.strerror}") from None
    instance = args.instance if args.instance is not None else free_instance()
    ap_log, tlog, tcsv = out / "autopilot.csv", out / "flight.tlog", out / "flight.csv"
    say(f"demo: stack on instance {instance} at speed {args.speed}, the paper's scenario goto "
        f"{SCENARIO[0]:g} {SCENARIO[1]:g} {SCENARIO[2]:g}")
    wall0 = time.monotonic()
    members = start_stack(1, instance, args.speed, args.seed, extra_autopilot=["--log", str(ap_log)], quiet=True)
    viewer = start_viewer(instance, args.view) if getattr(args, "view", None) is not None else None

    def watchdog() -> None:
        for m in members:
            if m.proc.poll() is not None:
                raise ToolError(exit_status(m)[1])

    try:
        rec = Recorder(tlog, tcsv)
        try:
            v = Vehicle(default_url(instance), 30.0, rec)
        except ToolError:
            watchdog()  # a member that died says why better than a missing heartbeat
            raise
        with v:
            v.watchdog = watchdog
            v.on_statustext = statustext_printer(lambda: v.time_s)
            res = fly_to(v, *SCENARIO)
    except BaseException:
        if viewer is not None:
            stop_stack([viewer])
        raise
    finally:
        stop_stack(members)
    wall = time.monotonic() - wall0
    fd, _, _, (f5, fp) = plot_files(ap_log, out / "fig5.png", out / "path.png")
    for line in summary_lines(res):
        say(line)
    phases = ", ".join(f"{p} at {t:.1f} s" for t, p in fd.phase_changes)
    say(f"phases began: {phases}")
    say(f"flown in {wall:.0f} s of wall-clock time")
    say(f"wrote {tlog}, {tcsv}, {ap_log}, {f5}, {fp}")
    if viewer is not None:
        if viewer.proc.poll() is not None:
            raise ToolError(exit_status(viewer)[1])
        say("the page stays up with the flight's end; Ctrl-C stops it")
        from mav6.link.process import sigterm_as_interrupt

        sigterm_as_interrupt()  # a `kill` stops the page too
        try:
            viewer.proc.wait()
        except KeyboardInterrupt:
            pass
        finally:
            stop_stack([viewer])
    return 0
