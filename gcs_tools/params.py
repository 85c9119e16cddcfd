"""``params list|get|set|save|load|diff``: the vehicle's parameters over MAVLink.

Values travel as PX4 sends them: REAL32 as a float32, INT32 bytewise (its
four bytes in the float field). A float32 is shown and saved in its
shortest exact form (``0.1``, not ``0.100000001``), so a saved file loads
back to the very same values.

Files are QGroundControl's parameter format (``#`` comments, then
``vehicle-id  component-id  name  value  type`` tab separated; MAV_PARAM_TYPE
6 = INT32, 9 = REAL32); plain ``NAME VALUE`` lines load too. ``diff``
compares with the defaults of this autopilot's parameter registry
(``autopilot.registry.build_registry()``, built in-process: no vehicle
needed for the defaults), or with a saved file.
"""

from __future__ import annotations

import fnmatch
import struct
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

from gcs_tools.connect import M, ToolError, Vehicle, open_vehicle
from gcs_tools.ui import err_console, say
from mav6.param_file import ParamFileError, parse_param_file

INT_TYPES = {M.MAV_PARAM_TYPE_UINT8: "<B", M.MAV_PARAM_TYPE_INT8: "<b", M.MAV_PARAM_TYPE_UINT16: "<H",
             M.MAV_PARAM_TYPE_INT16: "<h", M.MAV_PARAM_TYPE_UINT32: "<I", M.MAV_PARAM_TYPE_INT32: "<i"}


@dataclass(frozen=True)
class Param:
    name: str
    value: float
    type: int  # MAV_PARAM_TYPE

    @property
    def is_int(self) -> bool:
        return self.type in INT_TYPES

    def text(self) -> str:
        return format_value(self.value, self.is_int)


def format_value(value: float, is_int: bool) -> str:
    if is_int:
        return str(int(value))
    return str(np.float32(value))  # shortest text that reads back as the same float32


def decode(wire: float, ptype: int) -> float:
    fmt = INT_TYPES.get(ptype)
    if fmt is None:
        return float(np.float32(wire))
    raw = struct.pack("<f", wire)
    return float(struct.unpack(fmt, raw[:struct.calcsize(fmt)])[0])


def encode(value: float, ptype: int) -> float:
    fmt = INT_TYPES.get(ptype)
    if fmt is None:
        return float(value)
    raw = struct.pack(fmt, int(value)).ljust(4, b"\0")
    return struct.unpack("<f", raw)[0]


def _name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\0", 1)[0]


def same_value(a: float, b: float) -> bool:
    return bool(np.float32(a) == np.float32(b))


# --- over the link --------------------------------------------------------------
def fetch_all(v: Vehicle) -> dict[str, Param]:
    """Every parameter (PARAM_REQUEST_LIST, then PARAM_REQUEST_READ for any the list lost)."""
    mav = v.master.mav
    got: dict[int, Param] = {}
    total = None
    v.send(mav.param_request_list_encode(v.target_system, v.target_component))
    with Progress(TextColumn("reading parameters"), BarColumn(), MofNCompleteColumn(), console=err_console,
                  transient=True, disable=not err_console.is_terminal) as bar:
        task = bar.add_task("", total=None)
        quiet_since = time.monotonic()
        rereads = 0
        while total is None or len(got) < total:
            m = v.pump()
            now = time.monotonic()
            if m is not None and m.get_type() == "PARAM_VALUE":
                total = m.param_count
                got[m.param_index] = Param(_name(m.param_id), decode(m.param_value, m.param_type), m.param_type)
                bar.update(task, total=total, completed=len(got))
                quiet_since = now
            elif now - quiet_since > 1.0:
                if total is None:
                    if rereads >= 2:
                        raise ToolError("the vehicle did not answer the parameter list request")
                    v.send(mav.param_request_list_encode(v.target_system, v.target_component))
                else:
                    if rereads >= 5:
                        raise ToolError(f"the vehicle sent {len(got)} of {total} parameters and no more")
                    for i in sorted(set(range(total)) - set(got))[:20]:
                        v.send(mav.param_request_read_encode(v.target_system, v.target_component, b"", i))
                rereads += 1
                quiet_since = now
    return {p.name: p for p in sorted(got.values(), key=lambda p: p.name)}


def get(v: Vehicle, name: str, timeout_s: float = 1.0) -> Param:
    mav = v.master.mav
    for _ in range(3):
        v.send(mav.param_request_read_encode(v.target_system, v.target_component, name.encode("ascii"), -1))
        try:
            m = v.wait("PARAM_VALUE", lambda m: _name(m.param_id) == name, timeout_s)
        except ToolError:
            continue
        return Param(name, decode(m.param_value, m.param_type), m.param_type)
    raise ToolError(f"the vehicle has no parameter named {name}")


def set_param(v: Vehicle, name: str, value: float, ptype: int) -> Param:
    """PARAM_SET, confirmed by the echoed PARAM_VALUE; ToolError with the vehicle's reason if refused."""
    mav = v.master.mav
    start = time.monotonic()
    for _ in range(3):
        v.send(mav.param_set_encode(v.target_system, v.target_component, name.encode("ascii"),
                                    encode(value, ptype), ptype))
        try:
            m = v.wait("PARAM_VALUE", lambda m: _name(m.param_id) == name, 1.0)
        except ToolError:
            continue
        p = Param(name, decode(m.param_value, m.param_type), m.param_type)
        if not same_value(p.value, value):
            raise ToolError(f"the vehicle refused {name} = {format_value(value, p.is_int)} (kept {p.text()})"
                            + v._reason_since(start))
        return p
    raise ToolError(f"the vehicle did not confirm {name} (no PARAM_VALUE after 3 tries)")


# --- files -------------------------------------------------------------------
def read_file(path: str | Path) -> dict[str, tuple[float, int | None]]:
    """name → (value, MAV_PARAM_TYPE or None) from a parameter file (``mav6.param_file``, the parser the
    autopilot uses too); ToolError names the bad line."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise ToolError(f"cannot read {p}: {e.strerror}") from None
    try:
        lines = parse_param_file(text, str(p))
    except ParamFileError as e:
        raise ToolError(str(e)) from None
    return {ln.name: (ln.value, ln.type) for ln in lines}


def write_file(path: str | Path, params: dict[str, Param], sysid: int, compid: int) -> None:
    lines = [f"# Onboard parameters for Vehicle {sysid}", "#", "# Vehicle-Id Component-Id Name Value Type"]
    lines += [f"{sysid}\t{compid}\t{p.name}\t{p.text()}\t{p.type}" for p in params.values()]
    try:
        Path(path).write_text("\n".join(lines) + "\n")
    except OSError as e:
        raise ToolError(f"cannot write {path}: {e.strerror}") from None


def defaults() -> dict[str, tuple[float, str, str]]:
    """name → (default, unit, description) of this autopilot (pure: no pymavlink, no vehicle)."""
    from autopilot.registry import build_registry

    reg = build_registry()
    return {n: (reg.definition(n).default, reg.definition(n).unit, reg.definition(n).description) for n in reg}


def check_locally(name: str, value: float) -> None:
    """Refuse a value this autopilot would refuse, before sending it (same rules, same sentence)."""
    from autopilot.params import ParamError
    from autopilot.registry import build_registry

    reg = build_registry()
    if name in reg:
        try:
            reg.definition(name).check(value)
        except ParamError as e:
            raise ToolError(str(e)) from None


def cmd_params(args) -> int:
    with open_vehicle(args) as v:
        if args.action == "list":
            info = defaults()
            for p in fetch_all(v).values():
                if args.pattern and not fnmatch.fnmatchcase(p.name, args.pattern.upper()):
                    continue
                unit, desc = info.get(p.name, (0, "", ""))[1:]
                say(f"{p.name:<16} {p.text():>12} {unit:<6} {desc}".rstrip())
        elif args.action == "get":
            say(f"{args.name} = {get(v, args.name).text()}")
        elif args.action == "set":
            cur = get(v, args.name)
            try:
                value = float(args.value)
            except ValueError:
                raise ToolError(f"{args.name}: {args.value!r} is not a number") from None
            check_locally(args.name, value)
            p = set_param(v, args.name, value, cur.type)
            say(f"{args.name} = {p.text()} (was {cur.text()})")
        elif args.action == "save":
            params = fetch_all(v)
            write_file(args.file, params, v.target_system, v.target_component)
            say(f"saved {len(params)} parameters to {args.file}")
        elif args.action == "load":
            wanted = read_file(args.file)
            params = fetch_all(v)
            unknown = [n for n in wanted if n not in params]
            changed, refused = 0, []
            for name, (value, _) in wanted.items():
                if name in params and not same_value(params[name].value, value):
                    try:  # a value the vehicle cannot honour is refused with its reason; the rest still load
                        p = set_param(v, name, value, params[name].type)
                    except ToolError as e:
                        say(f"refused: {e}")
                        refused.append(name)
                        continue
                    say(f"{name} = {p.text()} (was {params[name].text()})")
                    changed += 1
            equal = len(wanted) - changed - len(refused) - len(unknown)
            say(f"loaded {args.file}: {changed} changed, {equal} already equal"
                + (f", {len(refused)} refused ({', '.join(refused[:5])})" if refused else "")
                + (f", {len(unknown)} unknown to the vehicle ({', '.join(unknown[:5])})" if unknown else ""))
            if refused:
                return 1
        elif args.action == "diff":
            params = fetch_all(v)
            if args.against:
                ref = {n: val for n, (val, _) in read_file(args.against).items()}
                label = args.against
            else:
                ref = {n: d[0] for n, d in defaults().items()}
                label = "default"
            n = 0
            for p in params.values():
                if p.name in ref and not same_value(p.value, ref[p.name]):
                    say(f"{p.name:<16} {p.text():>12}   {label} {format_value(ref[p.name], p.is_int)}")
                    n += 1
            missing = sorted(set(ref) - set(params))
            say(f"{n} of {len(params)} parameters differ from {label}"
                + (f"; {len(missing)} in {label} but not on the vehicle" if missing else ""))
    return 0
