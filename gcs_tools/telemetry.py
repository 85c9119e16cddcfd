"""``log``: record the link to a ``.tlog`` (and a CSV) until Ctrl-C, a duration or the end of a flight."""

from __future__ import annotations

from gcs_tools.connect import M, open_vehicle
from gcs_tools.record import DEFAULT_CSV_MESSAGES, Recorder
from gcs_tools.ui import LiveLine, say


def cmd_log(args) -> int:
    messages = [s for s in args.messages.split(",") if s.strip()] if args.messages else DEFAULT_CSV_MESSAGES
    rec = Recorder(args.tlog, args.csv, messages)
    with open_vehicle(args, rec) as v:
        if args.rate:
            for mid in (M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
                v.set_rate(mid, args.rate)
        t0 = v.wait_clock()
        stop = ("Ctrl-C" + (f", {args.duration:g} s of vehicle time" if args.duration else "")
                + (", landing (armed, then disarmed)" if args.until_landed else ""))
        say(f"recording {v.url} to {args.tlog}" + (f" and {args.csv}" if args.csv else "") + f" until {stop}")
        seen_armed = False
        try:
            with LiveLine() as live:
                while True:
                    v.pump()
                    if args.duration or args.until_landed:
                        v.check_clock()
                    if args.duration and v.time_s - t0 >= args.duration:
                        break
                    seen_armed |= v.state.armed
                    if args.until_landed and seen_armed and not v.state.armed:
                        break
                    live.update(f"t {v.time_s:7.1f} s  {rec.count} messages  {v.state.mode}  "
                                f"{'armed' if v.state.armed else 'disarmed'}")
        except KeyboardInterrupt:
            pass
        t_end = v.time_s
    say(f"recorded {rec.count} messages over {t_end - t0:.1f} s of vehicle time (t = {t0:.1f} to {t_end:.1f} s)")
    return 0
