"""Fault injection: a schedule of timed events, and how each one changes the world.

Pure: parsing and the schedule touch no socket and no clock; the runner
calls :meth:`FaultSchedule.apply_due` at the start of every tick, so an
event takes effect at the first tick whose simulated time is ≥ its ``t``
(the sensors of that tick and the physics after it see it). Same seed and
same schedule: the same flight, bit for bit.

Grammar of one event (``--fault SPEC``, words separated by spaces)::

    t=SECONDS WHAT [for=SECONDS]

``WHAT`` is one of:

| words | effect |
| --- | --- |
| ``motor=N thrust=F`` | motor N (1..n): F = 0 stops it (it spins down with the motor lag); |
| | 0 < F < 1: a damaged propeller giving F of its thrust; F = 1: healthy again |
| ``gps=off`` / ``gps=on`` | the GPS stops sending fixes / sends again |
| ``baro_step_hpa=X`` | the barometer reads X hPa too high from now on (0 clears) |
| ``mag_bias_gauss=X,Y,Z`` | a body-frame magnetometer bias in gauss (0,0,0 clears) |
| ``gust=N,E,D`` | extra wind in m/s, NED (0,0,0 clears) |
| ``battery_sag_v=V`` | a bad cell: the pack's open-circuit voltage drops V volts (0 clears) |
| ``imu=freeze`` / ``imu=ok`` | the IMU repeats its last sample / runs again |

``for=S`` undoes the effect S seconds later (a gust of 2 s: ``t=10 gust=5,0,0 for=2``).

A scenario file (``--faults FILE``, TOML) is a list of the same events with
``t_s`` for the time and TOML values (``mag_bias_gauss = [0.1, 0, 0]``)::

    [[event]]
    t_s = 15.0
    motor = 1
    thrust = 0.5
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

KINDS = ("motor", "gps", "baro_step_hpa", "mag_bias_gauss", "gust", "battery_sag_v", "imu")


class FaultSpecError(ValueError):
    """A bad fault spec or scenario file; the message is one sentence."""


@dataclass(frozen=True)
class FaultEvent:
    t_us: int
    kind: str  # one of KINDS
    value: tuple[float, ...]  # motor: (thrust,); gps/imu: (1.0 = off/frozen, 0.0 = on/ok); others: the numbers
    motor: int = -1  # 0-based motor index for kind "motor"

    def undo(self, t_us: int) -> FaultEvent:
        healthy = {"motor": (1.0,), "gps": (0.0,), "imu": (0.0,), "baro_step_hpa": (0.0,),
                   "battery_sag_v": (0.0,), "mag_bias_gauss": (0.0, 0.0, 0.0), "gust": (0.0, 0.0, 0.0)}
        return FaultEvent(t_us, self.kind, healthy[self.kind], self.motor)

    def describe(self) -> str:
        t = f"t = {self.t_us * 1e-6:g} s"
        if self.kind == "motor":
            return f"{t}: motor {self.motor + 1} thrust {self.value[0]:g}"
        if self.kind in ("gps", "imu"):
            word = {"gps": ("on", "off"), "imu": ("ok", "freeze")}[self.kind][int(self.value[0])]
            return f"{t}: {self.kind} {word}"
        return f"{t}: {self.kind} " + ",".join(f"{v:g}" for v in self.value)


def _number(text, what: str) -> float:
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise FaultSpecError(f"{what} must be a number, not {text!r}") from None
    if isinstance(text, bool) or not math.isfinite(v):
        raise FaultSpecError(f"{what} must be a finite number, not {text!r}")
    return v


def _vector(value, what: str) -> tuple[float, float, float]:
    parts = value.split(",") if isinstance(value, str) else value
    if not isinstance(parts, list | tuple) or len(parts) != 3:
        raise FaultSpecError(f"{what} wants three numbers X,Y,Z, not {value!r}")
    return tuple(_number(p, what) for p in parts)  # type: ignore[return-value]


def build_events(fields: dict[str, object], n_rotors: int, time_key: str = "t") -> list[FaultEvent]:
    """The event(s) of one spec given as key → value (a ``for`` gives two); raises FaultSpecError."""
    fields = dict(fields)
    if time_key not in fields:
        raise FaultSpecError(f"the time {time_key}= is missing")
    t_s = _number(fields.pop(time_key), time_key)
    if t_s < 0:
        raise FaultSpecError(f"{time_key} must not be negative, not {t_s:g}")
    duration = _number(fields.pop("for"), "for") if "for" in fields else None
    if duration is not None and duration <= 0:
        raise FaultSpecError(f"for must be positive, not {duration:g}")
    whats = [k for k in fields if k in KINDS]
    unknown = [k for k in fields if k not in KINDS and k != "thrust"]
    if unknown:
        raise FaultSpecError(f"unknown key {unknown[0]!r} (known: {time_key}, for, thrust, {', '.join(KINDS)})")
    if len(whats) != 1:
        raise FaultSpecError(f"one event says one thing: give exactly one of {', '.join(KINDS)}, not "
                             f"{len(whats)}")
    kind = whats[0]
    if "thrust" in fields and kind != "motor":
        raise FaultSpecError("thrust= belongs to a motor= event")
    t_us = int(round(t_s * 1e6))
    raw = fields[kind]
    motor = -1
    if kind == "motor":
        m = _number(raw, "motor")
        if m != int(m) or not 1 <= m <= n_rotors:
            raise FaultSpecError(f"motor must be a whole number 1..{n_rotors}, not {raw!r}")
        motor = int(m) - 1
        thrust = _number(fields.get("thrust", 0.0), "thrust")
        if not 0.0 <= thrust <= 1.0:
            raise FaultSpecError(f"thrust must be in [0, 1], not {thrust:g}")
        value: tuple[float, ...] = (thrust,)
    elif kind in ("gps", "imu"):
        words = {"gps": {"off": 1.0, "on": 0.0}, "imu": {"freeze": 1.0, "ok": 0.0}}[kind]
        if not isinstance(raw, str) or raw.lower() not in words:
            raise FaultSpecError(f"{kind} must be {' or '.join(words)}, not {raw!r}")
        value = (words[raw.lower()],)
    elif kind in ("mag_bias_gauss", "gust"):
        value = _vector(raw, kind)
    else:
        v = _number(raw, kind)
        if kind == "battery_sag_v" and v < 0:
            raise FaultSpecError(f"battery_sag_v must not be negative, not {v:g}")
        value = (v,)
    event = FaultEvent(t_us, kind, value, motor)
    if duration is None:
        return [event]
    return [event, event.undo(t_us + int(round(duration * 1e6)))]


def parse_spec(text: str, n_rotors: int, default_t_s: float | None = None) -> list[FaultEvent]:
    """``"t=15 motor=1 thrust=0"`` → events (``default_t_s`` stands in for a missing t=)."""
    fields: dict[str, object] = {}
    for word in text.split():
        key, eq, value = word.partition("=")
        if not eq or not key or not value:
            raise FaultSpecError(f"--fault {text!r}: {word!r} is not KEY=VALUE")
        if key in fields:
            raise FaultSpecError(f"--fault {text!r}: {key} is given twice")
        fields[key] = value
    if "t" not in fields and default_t_s is not None:
        fields["t"] = default_t_s
    try:
        return build_events(fields, n_rotors)
    except FaultSpecError as e:
        raise FaultSpecError(f"--fault {text!r}: {e}") from None


def _event_lines(text: str) -> list[int]:
    """1-based line numbers of the ``[[event]]`` headers."""
    return [i + 1 for i, line in enumerate(text.splitlines()) if re.match(r"\s*\[\[\s*event\s*\]\]", line)]


def load_scenario(path: str | Path, n_rotors: int) -> list[FaultEvent]:
    """Events of a TOML scenario file; a bad file raises one sentence naming the line and field."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise FaultSpecError(f"cannot read the fault scenario {p}: {e.strerror}") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise FaultSpecError(f"{p}: not valid TOML ({e})") from None
    extra = [k for k in doc if k != "event"]
    if extra:
        raise FaultSpecError(f"{p}: unknown top-level key {extra[0]!r}; a scenario is a list of [[event]] tables")
    events = doc.get("event", [])
    if not isinstance(events, list) or not all(isinstance(e, dict) for e in events):
        raise FaultSpecError(f"{p}: 'event' must be a list of [[event]] tables")
    lines = _event_lines(text)
    out: list[FaultEvent] = []
    for i, ev in enumerate(events):
        line = lines[i] if i < len(lines) else 0
        try:
            out.extend(build_events(ev, n_rotors, time_key="t_s"))
        except FaultSpecError as e:
            where = f"line {line}, event {i + 1}" if line else f"event {i + 1}"
            field_line = _field_line(text, line, str(e))
            if field_line:
                where = f"line {field_line}, event {i + 1}"
            raise FaultSpecError(f"{p}, {where}: {e}") from None
    return out


def _field_line(text: str, header_line: int, message: str) -> int:
    """The line of the field an error names, searched in the event starting at ``header_line``."""
    if not header_line:
        return 0
    m = re.match(r"(?:unknown key ')?([a-z_]+)", message)
    if not m:
        return 0
    key = m.group(1)
    lines = text.splitlines()
    for j in range(header_line, len(lines)):
        if re.match(r"\s*\[", lines[j]):
            break
        if re.match(rf"\s*{re.escape(key)}\s*=", lines[j]):
            return j + 1
    return 0


@dataclass
class FaultSchedule:
    """Events in time order (stable for equal times: the order given); applied once each."""

    events: list[FaultEvent] = field(default_factory=list)
    applied: list[FaultEvent] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.events = sorted(self.events, key=lambda e: e.t_us)

    def add(self, events: list[FaultEvent]) -> None:
        self.events = sorted(self.events + list(events), key=lambda e: e.t_us)

    def due(self, time_us: int) -> list[FaultEvent]:
        """Pop the events with ``t_us ≤ time_us``."""
        k = 0
        while k < len(self.events) and self.events[k].t_us <= time_us:
            k += 1
        now, self.events = self.events[:k], self.events[k:]
        self.applied.extend(now)
        return now

    def pending_at(self, time_us: int) -> bool:
        """Is an event due at or before ``time_us`` still to be applied?"""
        return bool(self.events) and self.events[0].t_us <= time_us

    def apply_due(self, sim) -> list[FaultEvent]:
        """Apply to ``sim`` (a :class:`sitl.simulation.Simulation`) every event due at its time."""
        now = self.due(sim.time_us)
        for e in now:
            apply_event(sim, e)
        return now


def apply_event(sim, e: FaultEvent) -> None:
    """Change the world of every vehicle in ``sim`` as ``e`` says."""
    if e.kind == "motor":
        thrust = e.value[0]
        sim.motor_stopped[:, e.motor] = thrust == 0.0
        sim.thrust_scale[:, e.motor] = thrust if thrust > 0.0 else 1.0  # a stopped rotor gives nothing anyway
    elif e.kind == "gps":
        sim.sensors.faults.gps_silent = bool(e.value[0])
    elif e.kind == "imu":
        sim.sensors.faults.freeze_imu = bool(e.value[0])
    elif e.kind == "baro_step_hpa":
        sim.sensors.faults.baro_offset_hpa = e.value[0]
    elif e.kind == "mag_bias_gauss":
        bias = np.array(e.value, dtype=float)
        sim.sensors.faults.mag_bias_gauss = bias if np.any(bias) else None
    elif e.kind == "gust":
        sim.wind.gust_ned_m_s = np.array(e.value, dtype=float)
    elif e.kind == "battery_sag_v":
        sim.battery.sag_v[:] = e.value[0]
    else:  # pragma: no cover - build_events only makes the kinds above
        raise ValueError(f"unknown fault kind {e.kind!r}")


__all__ = ["FaultEvent", "FaultSchedule", "FaultSpecError", "KINDS", "apply_event", "build_events",
           "load_scenario", "parse_spec"]
