"""The one parameter registry (STYLE.md §5).

Every tunable number of the autopilot is a :class:`ParamDef` declared beside
the code that uses it (each module exports a ``PARAMS`` tuple), collected
here into one :class:`ParamRegistry`. The same registry answers the MAVLink
parameter protocol, loads and saves the parameter file, and refuses values
that are of the wrong type, NaN or out of range. The set of names never
changes after start-up.

Names follow MAVLink's limit of 16 characters; PX4 names are used where PX4
has the same meaning, since ground stations read them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

from mav6.param_file import ParamFileError, parse_param_file

PARAM_ID_MAX_LEN = 16


class ParamError(ValueError):
    """A parameter name or value was refused; the message is one sentence for a user."""


@dataclass(frozen=True)
class ParamDef:
    """Declaration of one parameter.

    ``kind`` is ``"float"`` (MAV_PARAM_TYPE_REAL32) or ``"int"``
    (MAV_PARAM_TYPE_INT32). ``unit`` is SI-style text shown to users.

    For a PX4 parameter, ``min``/``max`` are PX4's range, so a PX4 file
    is never refused as "out of range". The values this vehicle truly
    honours may be fewer: ``values`` (an enum's honoured values) or
    ``honoured`` (a sub-range); a value of PX4's range outside them is
    refused with ``why`` (one sentence, sent as STATUSTEXT).
    """

    name: str
    default: float
    min: float
    max: float
    unit: str
    description: str
    kind: str = "float"
    values: tuple[float, ...] | None = None
    honoured: tuple[float, float] | None = None
    why: str = ""

    def __post_init__(self) -> None:
        if not (0 < len(self.name) <= PARAM_ID_MAX_LEN):
            raise ValueError(f"parameter name {self.name!r} must be 1-16 characters")
        if self.kind not in ("float", "int"):
            raise ValueError(f"parameter {self.name}: kind must be 'float' or 'int'")
        if not (self.min <= self.default <= self.max):
            raise ValueError(f"parameter {self.name}: default {self.default} outside [{self.min}, {self.max}]")
        if not self.honours(self.default):
            raise ValueError(f"parameter {self.name}: default {self.default} is not a value it honours")
        if (self.values is not None or self.honoured is not None) and not self.why:
            raise ValueError(f"parameter {self.name}: say why the values it does not honour are refused")

    def honours(self, v: float) -> bool:
        """Is ``v`` (inside the range) a value this vehicle can really fly with?"""
        if self.values is not None and v not in self.values:
            return False
        return self.honoured is None or self.honoured[0] <= v <= self.honoured[1]

    def check(self, value: float) -> float:
        """Return ``value`` as this parameter's type, or raise :class:`ParamError`."""
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ParamError(f"{self.name}: {value!r} is not a number") from None
        if math.isnan(v) or math.isinf(v):
            raise ParamError(f"{self.name}: {value!r} is not a finite number")
        if self.kind == "int":
            if v != int(v):
                raise ParamError(f"{self.name} takes an integer, not {value!r}")
            v = float(int(v))
        if not (self.min <= v <= self.max):
            raise ParamError(f"{self.name}={value:g} is outside its range [{self.min:g}, {self.max:g}] {self.unit}")
        if not self.honours(v):
            raise ParamError(f"{self.name}={v:g} cannot be honoured: {self.why}")
        return v


Check = Callable[[Mapping[str, float]], "str | None"]


class ParamRegistry:
    """Name → value store over a fixed set of :class:`ParamDef`.

    Keeps a counter ``version`` that grows on every accepted change, so a
    loop can cache derived gains and rebuild them only when it moves.
    """

    def __init__(self, defs: Iterable[ParamDef], checks: Iterable[Check] = ()) -> None:
        """``checks``: rules across parameters (e.g. a gain set that would make a loop unstable);
        each returns the reason a candidate set of values is refused, or None."""
        self._checks = tuple(checks)
        self._defs: dict[str, ParamDef] = {}
        for d in defs:
            if d.name in self._defs:
                raise ValueError(f"parameter {d.name} declared twice")
            self._defs[d.name] = d
        self._order = sorted(self._defs)  # index order of PARAM_VALUE: stable, alphabetical
        self._values = {n: float(d.default) for n, d in self._defs.items()}
        # the name -> value dict itself, for per-tick readers (read it, never write it: changes go through set());
        # indexing it is C, the registry's [] a Python call. The same dict for the registry's life.
        self.table: Mapping[str, float] = self._values
        self.version = 0
        self.autosave_path: Path | None = None  # saved here at every accepted change (save_to)

    # --- lookup -------------------------------------------------------------
    def __contains__(self, name: str) -> bool:
        return name in self._defs

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __len__(self) -> int:
        return len(self._order)

    def __iter__(self) -> Iterator[str]:
        return iter(self._order)

    def definition(self, name: str) -> ParamDef:
        return self._defs[name]

    def index(self, name: str) -> int:
        return self._order.index(name)

    def name_at(self, index: int) -> str:
        return self._order[index]

    def values(self) -> dict[str, float]:
        return dict(self._values)

    def changed_from_default(self) -> dict[str, float]:
        return {n: v for n, v in self._values.items() if v != self._defs[n].default}

    # --- change -------------------------------------------------------------
    def set(self, name: str, value: float) -> float:
        """Set a known parameter; raises :class:`ParamError` (and changes nothing) when refused."""
        d = self._defs.get(name)
        if d is None:
            raise ParamError(f"no parameter named {name!r}")
        v = d.check(value)
        if v != self._values[name]:
            candidate = {**self._values, name: v}
            for check in self._checks:
                reason = check(candidate)
                if reason is not None:
                    raise ParamError(f"{name}={v:g} refused: {reason}")
            self._values[name] = v
            self.version += 1
            self._autosave()
        return v

    def set_default(self, name: str, value: float) -> None:
        """Change a parameter's default before anything is loaded (PX4's ``param set-default``:
        MAV_SYS_ID is the instance + 1 in multi-vehicle SITL). The value follows the default."""
        d = self._defs[name]
        v = d.check(value)
        self._defs[name] = ParamDef(d.name, v, d.min, d.max, d.unit, d.description, d.kind, d.values,
                                    d.honoured, d.why)
        self._values[name] = v

    def save_to(self, path: str | Path | None) -> None:
        """Save to ``path`` at every accepted change from now on (None: stop), atomically, so a
        value is on disk by the time its set is answered."""
        self.autosave_path = Path(path) if path is not None else None

    def _autosave(self) -> None:
        if self.autosave_path is None:
            return
        try:
            self.save(self.autosave_path)
        except OSError:
            pass  # a read-only file must not stop a flight; the value still applies

    def reset_defaults(self) -> None:
        self._values.update({n: float(d.default) for n, d in self._defs.items()})  # (in place: table)
        self.version += 1
        self._autosave()

    # --- file ---------------------------------------------------------------
    # The file is QGroundControl's parameter-file text (tab separated:
    # sysid, compid, name, value, type), which QGC and MAVProxy can load too.
    def save(self, path: str | Path, sysid: int = 1, compid: int = 1) -> None:
        lines = ["# 3P-MAV6 autopilot parameters", "# Vehicle-Id\tComponent-Id\tName\tValue\tType"]
        for n in self._order:
            d = self._defs[n]
            v = self._values[n]
            text = str(int(v)) if d.kind == "int" else repr(v)
            lines.append(f"{sysid}\t{compid}\t{n}\t{text}\t{6 if d.kind == 'int' else 9}")
        tmp = Path(str(path) + ".tmp")
        tmp.write_text("\n".join(lines) + "\n")
        tmp.replace(path)  # atomic: a crash mid-write never leaves half a file

    def load(self, path: str | Path) -> list[str]:
        """Load a parameter file (``mav6.param_file``: QGroundControl's format, or NAME VALUE lines);
        return warnings (unknown names are skipped, values out of range refused). Raises
        :class:`ParamError` if a line cannot be parsed at all."""
        warnings: list[str] = []
        try:
            text = Path(path).read_text()
        except OSError as e:
            raise ParamError(f"cannot read parameter file {path}: {e.strerror}") from None
        try:
            lines = parse_param_file(text, str(path))
        except ParamFileError as e:
            raise ParamError(str(e)) from None
        pending: dict[str, float] = {}
        for ln in lines:
            if ln.name not in self._defs:
                warnings.append(f"{path} line {ln.line}: unknown parameter {ln.name} ignored")
                continue
            try:
                pending[ln.name] = self._defs[ln.name].check(ln.value)
            except ParamError as e:
                warnings.append(f"{path} line {ln.line}: {e}")
        autosave, self.autosave_path = self.autosave_path, None  # one save after the whole file, not one per line
        try:
            for name, v in pending.items():
                self.set(name, v)
        finally:
            self.autosave_path = autosave
        if pending:
            self._autosave()
        return warnings
