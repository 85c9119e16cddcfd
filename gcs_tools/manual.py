"""``gcs_tools manual``: a scripted stick session over RC_CHANNELS_OVERRIDE.

A script is a small text file, one step a line::

    # simulated seconds the step lasts, then what changes (the rest stays)
    1.0  roll_sw=semi
    2.0  roll=2000
    6.0  roll=1500
    3.0  alt_sw=manual throttle=1560
    5.0  release

Sticks ``roll pitch throttle yaw`` take µs (1000-2000, 1500 centre); switches
``alt_sw yaw_sw roll_sw pitch_sw`` take ``auto``, ``semi``, ``manual`` or µs
(PROTOCOL.md "RC"); ``release`` sends 0 on every channel (back to the flight
mode) and ``stop`` stops sending (the RC timeout then acts). Durations count
the vehicle's own clock (time_boot_ms: simulated time in the SITL), so a
session means the same thing at any ``--speed``; overrides are sent at a
steady wall-clock rate, as a ground station's joystick does. The same steps
can come from the command line (``--step "2.0 roll=2000"``, repeatable).

What the vehicle did is recorded to CSV: its clock, the channels sent
(``ch1``-``ch8``), the channels the vehicle follows (``rc1``-``rc8``, from its
RC_CHANNELS, asked for at 20 Hz for the session), the per-axis modes (AXMODE),
the Table I phase, position and attitude. The two sets differ for as long as an
override takes to arrive, and a step's true length on the vehicle is best read
from ``rc*``: when the simulator runs much faster than real time and this
process falls behind the vehicle's messages, a step ends late by however far
behind it is (run such sessions at ``--speed`` 1 to 4).
"""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass, field
from pathlib import Path

from gcs_tools.connect import ToolError, open_vehicle
from gcs_tools.ui import LiveLine, say, statustext_printer

STICKS = {"roll": 0, "pitch": 1, "throttle": 2, "yaw": 3}
SWITCHES = {"alt_sw": 4, "yaw_sw": 5, "roll_sw": 6, "pitch_sw": 7}
SWITCH_US = {"auto": 1000, "semi": 1500, "manual": 2000}
UINT16_MAX = 65535  # RC_CHANNELS_OVERRIDE: "leave this channel unchanged"
MAV_CMD_SET_MESSAGE_INTERVAL, MSG_ID_RC_CHANNELS = 511, 65
RC_CHANNELS_INTERVAL_US = 50_000  # 20 Hz of vehicle time during a session (5 Hz by default)
AXES = ("alt", "yaw", "roll/y", "pitch/x")
MODES = ("auto", "semi", "manual", "?")


@dataclass
class Step:
    duration_s: float
    channels: list[int]  # channels 1-8 in µs (0 = released); empty = stop sending
    line: str = ""


@dataclass
class Script:
    steps: list[Step] = field(default_factory=list)


def parse_steps(lines: list[str], source: str) -> Script:
    """Parse script lines; a bad line is a ToolError naming it."""
    current = [1500, 1500, 1500, 1500, 0, 0, 0, 0]  # sticks centred, switches released
    script = Script()
    for lineno, raw in enumerate(lines, 1):
        text = raw.split("#", 1)[0].strip()
        if not text:
            continue
        where = f"{source} line {lineno}"
        words = text.split()
        try:
            duration = float(words[0])
        except ValueError:
            raise ToolError(f"{where}: a step starts with its duration in seconds, not {words[0]!r}") from None
        if not duration > 0:
            raise ToolError(f"{where}: the duration must be positive")
        channels = list(current)
        stop = False
        for w in words[1:]:
            if w == "release":
                channels = [0] * 8
                continue
            if w == "stop":
                stop = True
                continue
            name, sep, value = w.partition("=")
            if not sep:
                raise ToolError(f"{where}: expected NAME=VALUE, release or stop, not {w!r}")
            if name in SWITCHES and value in SWITCH_US:
                channels[SWITCHES[name]] = SWITCH_US[value]
                continue
            if name not in STICKS and name not in SWITCHES:
                raise ToolError(f"{where}: unknown channel {name!r} (sticks: {', '.join(STICKS)}; switches: "
                                f"{', '.join(SWITCHES)})")
            try:
                us = int(value)
            except ValueError:
                raise ToolError(f"{where}: {name} takes µs{' or auto/semi/manual' if name in SWITCHES else ''}, "
                                f"not {value!r}") from None
            if us != 0 and not 800 <= us <= 2200:
                raise ToolError(f"{where}: {name}={us} µs is outside 800-2200 (0 releases)")
            channels[(STICKS | SWITCHES)[name]] = us
        current = channels
        script.steps.append(Step(duration, [] if stop else channels, text))
    if not script.steps:
        raise ToolError(f"{source}: no steps")
    return script


def run_session(vehicle, script: Script, rate_hz: float, csv_path: Path | None) -> list[dict]:
    """Send the script; return the recorded rows (one per received position or attitude)."""
    rows: list[dict] = []
    state = {"axmode": 0, "phase": 0, "sent": [0] * 8, "rc": [0] * 8}
    last = {}

    def record(m) -> None:
        t = m.get_type()
        if t == "NAMED_VALUE_INT":
            name = m.name.rstrip("\x00") if isinstance(m.name, str) else m.name.decode().rstrip("\x00")
            if name == "AXMODE":
                state["axmode"] = m.value
            elif name == "PHASE":
                state["phase"] = m.value
        elif t == "RC_CHANNELS":
            state["rc"] = [getattr(m, f"chan{i + 1}_raw") for i in range(8)]
        elif t in ("LOCAL_POSITION_NED", "ATTITUDE"):
            last[t] = m
            p, a = last.get("LOCAL_POSITION_NED"), last.get("ATTITUDE")
            if p is not None and a is not None:
                sent = {f"ch{i + 1}": v for i, v in enumerate(state["sent"])}
                seen = {f"rc{i + 1}": v for i, v in enumerate(state["rc"])}
                rows.append({"time_s": m.time_boot_ms / 1000.0, **sent, **seen,
                             "axmode": state["axmode"], "phase": state["phase"], "x_m": p.x, "y_m": p.y,
                             "z_m": p.z, "roll_rad": a.roll, "pitch_rad": a.pitch, "yaw_rad": a.yaw})

    vehicle.add_handler(record)
    vehicle.command(MAV_CMD_SET_MESSAGE_INTERVAL, MSG_ID_RC_CHANNELS, RC_CHANNELS_INTERVAL_US, check=False)
    t0 = vehicle.wait_clock()
    period = 1.0 / rate_hz
    next_send = 0.0
    with LiveLine() as live:
        for k, step in enumerate(script.steps):
            say(f"  t = {vehicle.time_s:6.1f} s  step {k + 1}: {step.line}")
            end = vehicle.time_s + step.duration_s
            next_send = 0.0  # a step's sticks go at once (as a ground station sends a moved stick), then steadily
            while vehicle.time_s < end:
                now = time.monotonic()
                if step.channels and now >= next_send:
                    vehicle.send(vehicle.master.mav.rc_channels_override_encode(
                        vehicle.target_system, vehicle.target_component, *step.channels, *([UINT16_MAX] * 10)))
                    state["sent"] = list(step.channels)
                    next_send = now + period
                elif not step.channels:
                    state["sent"] = [0] * 8
                vehicle.pump(0.01)
                vehicle.check_clock()
                ax = state["axmode"]
                modes = ", ".join(f"{a} {MODES[(ax >> 2 * i) & 3]}" for i, a in enumerate(AXES))
                live.update(f"t = {vehicle.time_s - t0:6.1f} s   {modes}   phase {state['phase']}")
    if csv_path is not None:
        with open(csv_path, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else ["time_s"])
            w.writeheader()
            w.writerows(rows)
    return rows


def cmd_manual(args) -> int:
    lines: list[str] = []
    source = "--step"
    if args.script:
        try:
            lines = Path(args.script).read_text().splitlines()
        except OSError as e:
            raise ToolError(f"cannot read {args.script}: {e.strerror}") from None
        source = args.script
    lines += list(args.step or [])
    if not lines:
        raise ToolError("give a script file or at least one --step")
    script = parse_steps(lines, source)
    if not 1.0 <= args.rate <= 100.0:
        raise ToolError("--rate must be between 1 and 100 Hz")
    vehicle = open_vehicle(args, on_statustext=None)
    vehicle.on_statustext = statustext_printer(lambda: vehicle.time_s)
    try:
        total = sum(s.duration_s for s in script.steps)
        say(f"stick session: {len(script.steps)} steps, {total:g} s of vehicle time, overrides at {args.rate:g} Hz")
        rows = run_session(vehicle, script, args.rate, Path(args.csv) if args.csv else None)
        if rows:
            first, last = rows[0], rows[-1]
            say(f"moved x {last['x_m'] - first['x_m']:+.2f} m, y {last['y_m'] - first['y_m']:+.2f} m, "
                f"h {first['z_m'] - last['z_m']:+.2f} m over {last['time_s'] - first['time_s']:.1f} s")
        if args.csv:
            say(f"recorded {len(rows)} rows to {args.csv}")
    finally:
        vehicle.close()
    return 0


__all__ = ["Script", "Step", "cmd_manual", "parse_steps", "run_session"]
