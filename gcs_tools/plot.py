"""``plot``: the paper's Fig. 5 (x, y, h and φ, θ, ψ against time) and the flight path, as PNG.

Reads a ``.tlog`` (LOCAL_POSITION_NED, ATTITUDE, NAMED_VALUE_INT ``PHASE``,
and the setpoints: SET_POSITION_TARGET_LOCAL_NED a ground station sent, or
POSITION_TARGET_LOCAL_NED the vehicle reported), the autopilot's ``--log``
CSV (estimate, setpoint and phase at every tick), or a ``gcs_tools`` CSV.
Time is the vehicle's clock (``time_boot_ms``; simulated seconds in the SITL).
matplotlib with the Agg backend: no display needed.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs_tools.connect import ToolError

PHASE_LABELS = {1: "1 altitude", 2: "2 yaw", 3: "3 roll/y", 4: "4 pitch/x"}


@dataclass
class FlightData:
    """Series of one flight; positions NED (m), angles rad, times s on the vehicle's clock."""

    source: str
    t_pos: np.ndarray
    pos_ned_m: np.ndarray  # (N, 3)
    t_att: np.ndarray
    euler_rad: np.ndarray  # (N, 3) roll, pitch, yaw
    t_sp: np.ndarray
    sp_ned_m: np.ndarray  # (K, 3)
    sp_yaw_rad: np.ndarray  # (K,)
    phase_changes: list[tuple[float, int]]


def _phase_changes(t: np.ndarray, phase: np.ndarray) -> list[tuple[float, int]]:
    out, last = [], 0
    for ti, p in zip(t, phase, strict=True):
        if int(p) != last:
            out.append((float(ti), int(p)))
            last = int(p)
    return out


def load_tlog(path: Path) -> FlightData:
    from pymavlink import mavutil

    try:
        mlog = mavutil.mavlink_connection(str(path))
    except OSError as e:
        raise ToolError(f"cannot read {path}: {e.strerror}") from None
    pos, att, sp, phase = [], [], [], []
    types = ["LOCAL_POSITION_NED", "ATTITUDE", "NAMED_VALUE_INT", "SET_POSITION_TARGET_LOCAL_NED",
             "POSITION_TARGET_LOCAL_NED"]
    try:
        while True:
            m = mlog.recv_match(type=types)
            if m is None:
                break
            t = m.get_type()
            ts = m.time_boot_ms / 1000.0
            if t == "LOCAL_POSITION_NED":
                pos.append((ts, m.x, m.y, m.z))
            elif t == "ATTITUDE":
                att.append((ts, m.roll, m.pitch, m.yaw))
            elif t == "NAMED_VALUE_INT" and m.name == "PHASE":
                phase.append((ts, m.value))
            elif t in ("SET_POSITION_TARGET_LOCAL_NED", "POSITION_TARGET_LOCAL_NED") and not (m.type_mask & 0b111):
                sp.append((ts, m.x, m.y, m.z, m.yaw if not m.type_mask & (1 << 10) else math.nan))
    finally:
        mlog.close()
    if not pos or not att:
        raise ToolError(f"{path}: no LOCAL_POSITION_NED and ATTITUDE messages to plot (is it a flight's .tlog?)")
    pos_a, att_a = np.array(sorted(pos)), np.array(sorted(att))
    sp_a = np.array(sorted(sp)) if sp else np.zeros((0, 5))
    ph = np.array(sorted(phase)) if phase else np.zeros((0, 2))
    return FlightData(str(path), pos_a[:, 0], pos_a[:, 1:4], att_a[:, 0], att_a[:, 1:4], sp_a[:, 0], sp_a[:, 1:4],
                      sp_a[:, 4], _phase_changes(ph[:, 0], ph[:, 1]))


def load_csv(path: Path) -> FlightData:
    try:
        with open(path, newline="") as fh:
            header = next(csv.reader(fh))
    except (OSError, StopIteration) as e:
        raise ToolError(f"cannot read {path}: {getattr(e, 'strerror', None) or 'empty file'}") from None
    if "sp_x_m" in header:  # the autopilot's --log
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        c = {n: data[:, i] for i, n in enumerate(header)}
        t = c["time_s"]
        pos = np.stack([c["x_m"], c["y_m"], c["z_m"]], axis=1)
        eul = np.stack([c["roll_rad"], c["pitch_rad"], c["yaw_rad"]], axis=1)
        flying = c["armed"] > 0.5
        sp = np.stack([c["sp_x_m"], c["sp_y_m"], c["sp_z_m"]], axis=1)
        return FlightData(str(path), t, pos, t, eul, t[flying], sp[flying], c["sp_yaw_rad"][flying],
                          _phase_changes(t, c["phase"]))
    if "LOCAL_POSITION_NED.x" in header and "ATTITUDE.roll" in header:  # gcs_tools log --csv
        rows = list(csv.DictReader(open(path, newline="")))

        def series(msg: str, cols: list[str]) -> np.ndarray:
            return np.array([[float(r["time_s"])] + [float(r[k]) for k in cols] for r in rows if r["msg"] == msg]
                            or np.zeros((0, len(cols) + 1)))

        p = series("LOCAL_POSITION_NED", ["LOCAL_POSITION_NED.x", "LOCAL_POSITION_NED.y", "LOCAL_POSITION_NED.z"])
        a = series("ATTITUDE", ["ATTITUDE.roll", "ATTITUDE.pitch", "ATTITUDE.yaw"])
        ph = series("NAMED_VALUE_INT.PHASE", ["NAMED_VALUE_INT.PHASE"]) if "NAMED_VALUE_INT.PHASE" in header \
            else np.zeros((0, 2))
        return FlightData(str(path), p[:, 0], p[:, 1:], a[:, 0], a[:, 1:], np.zeros(0), np.zeros((0, 3)),
                          np.zeros(0), _phase_changes(ph[:, 0], ph[:, 1]))
    raise ToolError(f"{path}: not a flight CSV (want the autopilot's --log or gcs_tools log --csv)")


def load_flight(path: str | Path) -> FlightData:
    p = Path(path)
    if not p.exists():
        raise ToolError(f"{p}: no such file")
    if p.suffix == ".tlog":
        return load_tlog(p)
    if p.suffix == ".csv":
        return load_csv(p)
    raise ToolError(f"{p}: unknown log format (want .tlog or .csv)")


def _mark_phases(ax, fd: FlightData, label: bool) -> None:
    for t, p in fd.phase_changes:
        ax.axvline(t, color="0.5", linestyle=":", linewidth=1.0, label=f"phase {p}", gid=f"phase{p}")
        if label:
            ax.annotate(PHASE_LABELS.get(p, str(p)), (t, 1.0), xycoords=("data", "axes fraction"),
                        rotation=90, va="top", ha="right", fontsize=7, color="0.35")


def figure5(fd: FlightData):
    """The Fig. 5 figure: left x, y, h (m); right φ, θ, ψ (deg); setpoints dashed, phases dotted."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 7.5), layout="constrained")
    axes = fig.subplots(3, 2, sharex=True)
    pos = [("x", "x (m)", fd.pos_ned_m[:, 0], fd.sp_ned_m[:, 0]),
           ("y", "y (m)", fd.pos_ned_m[:, 1], fd.sp_ned_m[:, 1]),
           ("h", "h (m)", -fd.pos_ned_m[:, 2], -fd.sp_ned_m[:, 2])]
    ang = [("φ", "φ roll (deg)", fd.euler_rad[:, 0], None),
           ("θ", "θ pitch (deg)", fd.euler_rad[:, 1], None),
           ("ψ", "ψ yaw (deg)", fd.euler_rad[:, 2], fd.sp_yaw_rad)]
    for row, (name, ylabel, y, sp) in enumerate(pos):
        ax = axes[row, 0]
        ax.plot(fd.t_pos, y, label=name, color="C0")
        if len(fd.t_sp):
            ax.step(fd.t_sp, sp, where="post", linestyle="--", color="C3", label=f"{name} setpoint")
        ax.set_ylabel(ylabel)
        ax.set_title(name, loc="left", fontsize=9)
        _mark_phases(ax, fd, row == 0)
    for row, (name, ylabel, y, sp) in enumerate(ang):
        ax = axes[row, 1]
        ax.plot(fd.t_att, np.degrees(y), label=name, color="C0")
        if sp is not None and len(fd.t_sp):
            ax.step(fd.t_sp, np.degrees(sp), where="post", linestyle="--", color="C3", label=f"{name} setpoint")
        elif len(fd.t_sp):
            ax.axhline(0.0, linestyle="--", color="C3", label=f"{name} setpoint")  # the law drives φ, θ to 0
        ax.set_ylabel(ylabel)
        ax.set_title(name, loc="left", fontsize=9)
        _mark_phases(ax, fd, row == 0)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    axes[0, 0].legend(handles=axes[0, 0].get_lines()[:2], fontsize=8, loc="lower right")
    fig.suptitle(f"Position and attitude (Fig. 5): {Path(fd.source).name}")
    return fig


def path_figure(fd: FlightData):
    """The path: top-down (east, north) and 3-D (east, north, h), setpoints marked."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 5), layout="constrained")
    top = fig.add_subplot(1, 2, 1)
    n, e, h = fd.pos_ned_m[:, 0], fd.pos_ned_m[:, 1], -fd.pos_ned_m[:, 2]
    top.plot(e, n, label="path", color="C0")
    top.plot(e[:1], n[:1], "o", color="C2", label="start")
    if len(fd.t_sp):
        top.plot(fd.sp_ned_m[:, 1], fd.sp_ned_m[:, 0], "x", color="C3", markersize=9, label="setpoint")
    top.set_xlabel("y east (m)")
    top.set_ylabel("x north (m)")
    top.set_title("top-down")
    top.set_aspect("equal", adjustable="datalim")
    top.legend(fontsize=8)
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    ax3.plot(e, n, h, color="C0", label="path")
    if len(fd.t_sp):
        ax3.scatter(fd.sp_ned_m[:, 1], fd.sp_ned_m[:, 0], -fd.sp_ned_m[:, 2], marker="x", color="C3", s=50,
                    label="setpoint")
    ax3.set_xlabel("y east (m)")
    ax3.set_ylabel("x north (m)")
    ax3.set_zlabel("h (m)")
    ax3.set_title("3-D")
    fig.suptitle(f"Flight path: {Path(fd.source).name}")
    return fig


def save(fig, path: str | Path) -> None:
    try:
        fig.savefig(path, dpi=110)
    except OSError as e:
        raise ToolError(f"cannot write {path}: {e.strerror}") from None


def plot_files(log: str | Path, fig5_png: str | Path | None = None, path_png: str | Path | None = None):
    """Read ``log``, write both PNGs; return (FlightData, Fig. 5 figure, path figure, png paths)."""
    p = Path(log)
    fd = load_flight(p)
    f5 = Path(fig5_png) if fig5_png else p.with_suffix(".png")
    fp = Path(path_png) if path_png else p.with_name(p.stem + "_path.png")
    fig, pfig = figure5(fd), path_figure(fd)
    save(fig, f5)
    save(pfig, fp)
    return fd, fig, pfig, (f5, fp)


def cmd_plot(args) -> int:
    from gcs_tools.ui import say

    fd, _, _, (f5, fp) = plot_files(args.file, args.output, args.path)
    phases = ", ".join(f"{p} at {t:.1f} s" for t, p in fd.phase_changes) or "none"
    say(f"{args.file}: {len(fd.t_pos)} positions, {len(fd.t_att)} attitudes, {len(fd.t_sp)} setpoints over "
        f"t = {fd.t_pos[0]:.1f} to {fd.t_pos[-1]:.1f} s; phases {phases}")
    say(f"wrote {f5} (Fig. 5) and {fp} (path)")
    return 0
