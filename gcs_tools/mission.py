"""``mission upload|download|run|clear|check``: QGroundControl mission files over MAVLink.

Two file formats, both QGroundControl's:

- ``.plan`` (JSON): ``{"fileType": "Plan", "version": 1, "mission": {"version": 2,
  "items": [{"type": "SimpleItem", "command": 22, "frame": 3, "params": [p1, p2, p3, p4,
  lat_deg, lon_deg, alt_m], "autoContinue": true, "doJumpId": 1}, …],
  "plannedHomePosition": [lat, lon, alt_amsl]}, "geoFence": …, "rallyPoints": …}``;
  ``null`` in params is NaN. Complex items (surveys) are refused: QGC must
  fly those itself.
- ``.waypoints`` (``QGC WPL 110`` text): one item a line, 12 tab-separated
  fields ``index current frame command p1 p2 p3 p4 lat lon alt autocontinue``.
  Line 0 (index 0) is the planned home, as QGC and ArduPilot write it; the
  mission is lines 1..N, uploaded as items 0..N-1 (PX4 keeps no home item).

A file is checked with the autopilot's own rules (``autopilot.mission``)
before anything is sent; the error names the item or the line.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

from autopilot.mission import MAX_MISSION_ITEMS, MavCmd, MissionItem, check_item, deg_to_e7
from gcs_tools.connect import M, ToolError, Vehicle, open_vehicle
from gcs_tools.record import Recorder
from gcs_tools.ui import LiveLine, err_console, say, statustext_printer

WPL_HEADER = "QGC WPL 110"
MISSION_RESULT_NAMES = {v: k.replace("MAV_MISSION_", "") for k, v in vars(M).items()
                        if k.startswith("MAV_MISSION_") and isinstance(v, int) and "TYPE" not in k}
TRANSFER_TIMEOUT_S = 3.0


@dataclass
class MissionFile:
    items: list[MissionItem]
    home: tuple[float, float, float] | None  # lat deg, lon deg, alt AMSL m
    where: list[str]  # per item: where it sits in the file ("FILE line 4", "FILE mission.items[2]")


def _num(v, where: str) -> float:
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ToolError(f"{where}: {v!r} is not a number")
    return float(v)


def _e7(deg: float) -> int:
    return deg_to_e7(deg) if math.isfinite(deg) else 0


def _item(seq: int, frame: int, command: int, autocontinue: int, p: list[float]) -> MissionItem:
    return MissionItem(seq=seq, frame=frame, command=command, current=0, autocontinue=autocontinue,
                       param1=p[0], param2=p[1], param3=p[2], param4=p[3], x=_e7(p[4]), y=_e7(p[5]),
                       z=p[6] if math.isfinite(p[6]) else math.nan)


def read_plan(path: Path) -> MissionFile:
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ToolError(f"{path} line {e.lineno}: not valid JSON ({e.msg})") from None
    if not isinstance(data, dict) or data.get("fileType") != "Plan":
        raise ToolError(f"{path}: not a QGroundControl plan (no \"fileType\": \"Plan\")")
    mission = data.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise ToolError(f"{path}: the plan has no mission.items list")
    items, wheres = [], []
    for k, it in enumerate(mission["items"]):
        where = f"{path} mission.items[{k}]"
        if not isinstance(it, dict):
            raise ToolError(f"{where}: not an object")
        if it.get("type") != "SimpleItem":
            raise ToolError(f"{where}: a {it.get('type')!r} item; only SimpleItem is supported "
                            "(QGroundControl flies surveys and corridors itself)")
        for key in ("command", "frame", "params"):
            if key not in it:
                raise ToolError(f"{where}: missing \"{key}\"")
        params = it["params"]
        if not isinstance(params, list) or len(params) != 7:
            raise ToolError(f"{where}: \"params\" must be a list of 7 values")
        p = [_num(v, f"{where} params[{i}]") for i, v in enumerate(params)]
        command, frame = _num(it["command"], f"{where} command"), _num(it["frame"], f"{where} frame")
        if not (command.is_integer() and frame.is_integer()):
            raise ToolError(f"{where}: command and frame must be integers")
        items.append(_item(len(items), int(frame), int(command), 1 if it.get("autoContinue", True) else 0, p))
        wheres.append(where)
    home = mission.get("plannedHomePosition")
    home_t = None
    if isinstance(home, list) and len(home) == 3 and all(isinstance(v, (int, float)) for v in home):
        home_t = (float(home[0]), float(home[1]), float(home[2]))
    return MissionFile(items, home_t, wheres)


def read_waypoints(path: Path) -> MissionFile:
    lines = path.read_text().splitlines()
    if not lines or not lines[0].strip().startswith("QGC WPL"):
        raise ToolError(f"{path} line 1: expected the header '{WPL_HEADER}'")
    if lines[0].split()[-1] != "110":
        raise ToolError(f"{path} line 1: version {lines[0].split()[-1]} is not supported, only 110")
    rows = []
    for ln, raw in enumerate(lines[1:], 2):
        if not raw.strip():
            continue
        f = raw.split("\t") if "\t" in raw else raw.split()
        if len(f) != 12:
            raise ToolError(f"{path} line {ln}: expected 12 tab-separated fields, found {len(f)}")
        try:
            vals = [float(v) for v in f]
        except ValueError:
            bad = next(v for v in f if not _is_float(v))
            raise ToolError(f"{path} line {ln}: {bad!r} is not a number") from None
        for i, name in ((0, "index"), (2, "frame"), (3, "command"), (11, "autocontinue")):
            if not vals[i].is_integer():
                raise ToolError(f"{path} line {ln}: {name} {f[i]} must be an integer")
        if int(vals[0]) != len(rows):
            raise ToolError(f"{path} line {ln}: index {int(vals[0])}, expected {len(rows)}")
        rows.append((ln, vals))
    if not rows:
        return MissionFile([], None, [])
    home_vals = rows[0][1]
    home = (home_vals[8], home_vals[9], home_vals[10])
    items, wheres = [], []
    for ln, v in rows[1:]:
        items.append(_item(len(items), int(v[2]), int(v[3]), int(v[11]), v[4:11]))
        wheres.append(f"{path} line {ln}")
    return MissionFile(items, home, wheres)


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def read_mission(path: str | Path) -> MissionFile:
    """Read and check a ``.plan`` or ``.waypoints`` file; ToolError names the bad line or item."""
    p = Path(path)
    if not p.exists():
        raise ToolError(f"{p}: no such file")
    if p.suffix == ".plan":
        mf = read_plan(p)
    elif p.suffix in (".waypoints", ".txt", ".mission"):
        mf = read_waypoints(p)
    else:
        raise ToolError(f"{p}: unknown mission format (want .plan or .waypoints)")
    if len(mf.items) > MAX_MISSION_ITEMS:
        raise ToolError(f"{p}: {len(mf.items)} items, the vehicle stores at most {MAX_MISSION_ITEMS}")
    errors = []
    for item, where in zip(mf.items, mf.where, strict=True):
        issue = check_item(item)
        if issue is not None:
            errors.append(f"{where}: {issue.text}")
    if errors:
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise ToolError(errors[0] + more)
    return mf


def _nan_to_none(v: float):
    return None if not math.isfinite(v) else (int(v) if float(v).is_integer() else float(v))


def write_mission(path: str | Path, items: list[MissionItem], home: tuple[float, float, float] | None) -> None:
    p = Path(path)
    if p.suffix == ".plan":
        plan = {
            "fileType": "Plan", "groundStation": "gcs_tools", "version": 1,
            "geoFence": {"circles": [], "polygons": [], "version": 2},
            "rallyPoints": {"points": [], "version": 2},
            "mission": {
                "version": 2, "firmwareType": M.MAV_AUTOPILOT_PX4, "vehicleType": M.MAV_TYPE_HEXAROTOR,
                "cruiseSpeed": 15, "hoverSpeed": 5, "globalPlanAltitudeMode": 1,
                "plannedHomePosition": list(home) if home else [0, 0, 0],
                "items": [{
                    "type": "SimpleItem", "command": it.command, "frame": it.frame, "doJumpId": it.seq + 1,
                    "autoContinue": bool(it.autocontinue),
                    "params": [_nan_to_none(v) for v in (it.param1, it.param2, it.param3, it.param4)]
                    + [it.x / 1e7, it.y / 1e7, _nan_to_none(it.z)],
                } for it in items],
            },
        }
        text = json.dumps(plan, indent=4) + "\n"
    elif p.suffix in (".waypoints", ".txt", ".mission"):
        lat, lon, alt = home or (0.0, 0.0, 0.0)
        rows = [WPL_HEADER, "\t".join(["0", "1", "0", "16", "0", "0", "0", "0", f"{lat:.7f}", f"{lon:.7f}",
                                       f"{alt:.6g}", "1"])]
        for it in items:
            rows.append("\t".join([str(it.seq + 1), "0", str(it.frame), str(it.command)]
                                  + [f"{v:.8g}" for v in (it.param1, it.param2, it.param3, it.param4)]
                                  + [f"{it.x / 1e7:.7f}", f"{it.y / 1e7:.7f}", f"{it.z:.8g}", str(it.autocontinue)]))
        text = "\n".join(rows) + "\n"
    else:
        raise ToolError(f"{p}: unknown mission format (want .plan or .waypoints)")
    try:
        p.write_text(text)
    except OSError as e:
        raise ToolError(f"cannot write {p}: {e.strerror}") from None


# --- the mission protocol ----------------------------------------------------------
def _progress(label: str) -> Progress:
    return Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(), console=err_console, transient=True,
                    disable=not err_console.is_terminal)


def _refused(vehicle: Vehicle, what: str, result: int, since_s: float) -> ToolError:
    return ToolError(f"the vehicle refused the {what} ({MISSION_RESULT_NAMES.get(result, result)})"
                     + vehicle._reason_since(since_s))


def upload(vehicle: Vehicle, items: list[MissionItem]) -> None:
    v, mav = vehicle, vehicle.master.mav
    start = time.monotonic()
    v.send(mav.mission_count_encode(v.target_system, v.target_component, len(items), M.MAV_MISSION_TYPE_MISSION))
    sent: set[int] = set()
    with _progress("uploading") as bar:
        task = bar.add_task("", total=len(items))
        deadline = time.monotonic() + TRANSFER_TIMEOUT_S
        while time.monotonic() < deadline:
            m = v.pump()
            if m is None:
                continue
            t = m.get_type()
            if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and m.mission_type == M.MAV_MISSION_TYPE_MISSION:
                if not 0 <= m.seq < len(items):
                    raise ToolError(f"the vehicle asked for mission item {m.seq} of {len(items)}")
                it = items[m.seq]
                if t == "MISSION_REQUEST_INT":
                    msg = mav.mission_item_int_encode(v.target_system, v.target_component, it.seq, it.frame,
                                                      it.command, 0, it.autocontinue, it.param1, it.param2,
                                                      it.param3, it.param4, it.x, it.y, it.z, 0)
                else:
                    msg = mav.mission_item_encode(v.target_system, v.target_component, it.seq, it.frame,
                                                  it.command, 0, it.autocontinue, it.param1, it.param2, it.param3,
                                                  it.param4, it.x / 1e7, it.y / 1e7, it.z, 0)
                v.send(msg)
                sent.add(m.seq)
                bar.update(task, completed=len(sent))
                deadline = time.monotonic() + TRANSFER_TIMEOUT_S
            elif t == "MISSION_ACK" and m.mission_type == M.MAV_MISSION_TYPE_MISSION:
                if m.type != M.MAV_MISSION_ACCEPTED:
                    raise _refused(v, "mission", m.type, start)
                return
    raise ToolError(f"the mission upload stalled: no request or acknowledgement for {TRANSFER_TIMEOUT_S:g} s")


def download(vehicle: Vehicle) -> list[MissionItem]:
    v, mav = vehicle, vehicle.master.mav
    start = time.monotonic()
    count_msg = None
    for _ in range(3):
        v.send(mav.mission_request_list_encode(v.target_system, v.target_component, M.MAV_MISSION_TYPE_MISSION))
        try:
            count_msg = v.wait("MISSION_COUNT", lambda m: m.mission_type == M.MAV_MISSION_TYPE_MISSION, 1.0)
            break
        except ToolError:
            continue
    if count_msg is None:
        raise ToolError("the vehicle did not answer the mission download (no MISSION_COUNT)")
    items: list[MissionItem] = []
    with _progress("downloading") as bar:
        task = bar.add_task("", total=count_msg.count)
        for seq in range(count_msg.count):
            got = None
            for _ in range(5):
                v.send(mav.mission_request_int_encode(v.target_system, v.target_component, seq, 0))
                deadline = time.monotonic() + 1.0
                while time.monotonic() < deadline and got is None:
                    m = v.pump()
                    if m is None:
                        continue
                    if m.get_type() == "MISSION_ITEM_INT" and m.seq == seq and m.mission_type == 0:
                        got = m
                    elif m.get_type() == "MISSION_ACK" and m.mission_type == 0 and m.type != 0:
                        raise _refused(v, "mission download", m.type, start)
                if got is not None:
                    break
            if got is None:
                raise ToolError(f"the vehicle did not send mission item {seq} of {count_msg.count}")
            items.append(MissionItem(seq=got.seq, frame=got.frame, command=got.command, current=0,
                                     autocontinue=got.autocontinue, param1=got.param1, param2=got.param2,
                                     param3=got.param3, param4=got.param4, x=int(got.x), y=int(got.y), z=got.z))
            bar.update(task, completed=seq + 1)
    v.send(mav.mission_ack_encode(v.target_system, v.target_component, M.MAV_MISSION_ACCEPTED, 0))
    return items


def clear(vehicle: Vehicle) -> None:
    v = vehicle
    start = time.monotonic()
    v.send(v.master.mav.mission_clear_all_encode(v.target_system, v.target_component, M.MAV_MISSION_TYPE_MISSION))
    ack = v.wait("MISSION_ACK", lambda m: m.mission_type == M.MAV_MISSION_TYPE_MISSION, TRANSFER_TIMEOUT_S,
                 what="MISSION_ACK for the clear")
    if ack.type != M.MAV_MISSION_ACCEPTED:
        raise _refused(v, "mission clear", ack.type, start)


def home_of(vehicle: Vehicle) -> tuple[float, float, float] | None:
    """The vehicle's home (HOME_POSITION on request), or None before it has one."""
    r = vehicle.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION, name="request HOME_POSITION",
                        check=False)
    if r != M.MAV_RESULT_ACCEPTED:
        return None
    try:
        h = vehicle.wait("HOME_POSITION", timeout_s=2.0)
    except ToolError:
        return None
    return (h.latitude / 1e7, h.longitude / 1e7, h.altitude / 1000.0)


def _cmd_name(command: int) -> str:
    try:
        return MavCmd(command).name
    except ValueError:
        return str(command)


def run(vehicle: Vehicle, items: list[MissionItem], max_time_s: float = 600.0) -> float:
    """Upload, start (MISSION_START), arm, and follow to the end; returns the simulated seconds flown."""
    v = vehicle
    upload(v, items)
    say(f"uploaded {len(items)} items")
    last = len(items) - 1
    ends_on_ground = items[-1].command in (MavCmd.NAV_LAND, MavCmd.NAV_RETURN_TO_LAUNCH)
    with LiveLine() as live:
        live.update("waiting for the vehicle to be ready to arm (estimator, GPS)…")
        v.wait_clock()
        v.wait_ready()
        was_armed = v.state.armed
        v.command(M.MAV_CMD_MISSION_START, 0, last, name="MISSION_START")
        v.arm()
        t_arm = v.time_s
        say(f"  t = {t_arm:6.1f} s  {'' if was_armed else 'armed, '}mission started at item 0 "
            f"({_cmd_name(items[0].command)})")
        current, reached, was_airborne = 0, set(), False
        while True:
            m = v.pump()
            v.check_clock()
            st = v.state
            if m is not None:
                t = m.get_type()
                if t == "MISSION_CURRENT" and m.seq != current and m.seq <= last:
                    current = m.seq
                    say(f"  t = {v.time_s:6.1f} s  item {current} ({_cmd_name(items[current].command)}) current")
                elif t == "MISSION_ITEM_REACHED" and m.seq not in reached:
                    reached.add(m.seq)
                    say(f"  t = {v.time_s:6.1f} s  item {m.seq} reached")
                elif t == "EXTENDED_SYS_STATE" and m.landed_state in (2, 4):
                    was_airborne = True
            if last in reached and (not ends_on_ground or (not st.armed and was_airborne)):
                break
            if not st.armed and v.time_s > t_arm + 1.0 and not (ends_on_ground and last in reached):
                raise ToolError(f"the vehicle disarmed at t = {v.time_s:.1f} s before the end of the mission")
            if v.time_s - t_arm > max_time_s:
                raise ToolError(f"the mission did not end within {max_time_s:g} s of simulated time")
            pos = st.last.get("LOCAL_POSITION_NED")
            h = -pos.z if pos is not None else math.nan
            live.update(f"t {v.time_s:6.1f} s  item {current}/{last} "
                        f"({_cmd_name(items[current].command)})  h {h:5.1f} m  {st.mode}  "
                        f"{'armed' if st.armed else 'disarmed'}")
    return v.time_s - t_arm


def cmd_mission(args) -> int:
    if args.action == "check":
        mf = read_mission(args.file)
        say(f"{args.file}: {len(mf.items)} items, all flyable")
        return 0
    if args.action in ("upload", "run"):
        mf = read_mission(args.file)  # before connecting: a bad file needs no vehicle
        if not mf.items and args.action == "run":
            raise ToolError(f"{args.file}: the mission is empty")
    rec = Recorder(args.tlog, args.csv) if args.action == "run" and (args.tlog or args.csv) else None
    with open_vehicle(args, rec) as v:
        if args.action == "upload":
            upload(v, mf.items)
            say(f"uploaded {len(mf.items)} items from {args.file}")
        elif args.action == "download":
            items = download(v)
            write_mission(args.file, items, home_of(v))
            say(f"downloaded {len(items)} items to {args.file}")
        elif args.action == "clear":
            clear(v)
            say("mission cleared")
        elif args.action == "run":
            v.on_statustext = statustext_printer(lambda: v.time_s)
            flown = run(v, mf.items, args.max_time)
            end = "landed and disarmed" if not v.state.armed else f"holding in {v.state.mode}"
            say(f"mission finished {flown:.1f} s after arming (simulated time), {end}")
    return 0


def same_items(a: list[MissionItem], b: list[MissionItem]) -> bool:
    """Equal as the wire carries them (params and altitude as float32)."""
    def norm(it: MissionItem) -> MissionItem:
        return replace(it, current=0, mission_type=0)

    def close(x: float, y: float) -> bool:
        return (math.isnan(x) and math.isnan(y)) or math.isclose(x, y, rel_tol=1e-6, abs_tol=1e-6)

    if len(a) != len(b):
        return False
    for p, q in zip(map(norm, a), map(norm, b), strict=True):
        key = ("seq", "frame", "command", "autocontinue", "x", "y")
        if any(getattr(p, k) != getattr(q, k) for k in key):
            return False
        if not all(close(getattr(p, f), getattr(q, f)) for f in ("param1", "param2", "param3", "param4", "z")):
            return False
    return True
