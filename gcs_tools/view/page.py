"""The page: a viser scene and panel drawn from a :class:`~gcs_tools.view.state.FlightState`.

viser (``pyproject.toml`` says why) serves its own three.js client from the
installed wheel and keeps one scene per server: each update below is a
small websocket message, sent to every open page (none when none is open).
Frames: the scene is NED as the wire is (x north, y east, z down, viser's
up set to −z), so positions go in untouched; the vehicle is drawn from the
vehicle file's rotor table, enlarged ``VEHICLE_DRAW_SCALE`` times so it can
be seen across a 30 m flight.

For tests and scripts, the panel's status block carries the shown values
as ``data-*`` attributes of ``<div id="mav6-status">`` (phase, phases begun,
time, position, mode, armed); the page shows nothing it does not also write
there.
"""

from __future__ import annotations

import html
import math
import time

import numpy as np

from gcs_tools.view.state import AXES, AXIS_MODES, PHASE_NAMES, SEVERITY, FlightState
from mav6.quat import quat_from_euler
from mav6.vehicle import VehicleConfig

VEHICLE_DRAW_SCALE = 5.0
CW_RGB, CCW_RGB = (214, 39, 40), (31, 119, 180)  # spin seen from above: red clockwise, blue counter-clockwise
EST_RGB, TRUTH_RGB, SP_RGB, HOME_RGB, WP_RGB = (31, 119, 180), (44, 160, 44), (255, 127, 14), (23, 190, 207), \
    (148, 103, 189)
CHARTS = (("x", "x (north), m", 1.0), ("y", "y (east), m", 1.0), ("h", "h (height), m", 1.0),
          ("roll", "φ (roll), °", 180 / math.pi), ("pitch", "θ (pitch), °", 180 / math.pi),
          ("yaw", "ψ (yaw), °", 180 / math.pi))
FOLLOW_OFFSET_M = np.array([-9.0, -7.0, -5.0])  # the following camera's place from the vehicle, NED
TRAIL_PERIOD_S = 0.5
MAX_CHART_POINTS = 1200  # points sent per chart series per update (the rows are strided down to this)
LOG_LINES = 14


def _rgb_hex(c: tuple[int, int, int]) -> str:
    return "#{:02x}{:02x}{:02x}".format(*c)


def _fill(a: np.ndarray) -> np.ndarray | None:
    """NaN-free copy for uPlot (a NaN breaks its autoscale): held forward, the start back-filled;
    None when the source never said anything."""
    ok = np.isfinite(a)
    if not ok.any():
        return None
    idx = np.where(ok, np.arange(len(a)), 0)
    np.maximum.accumulate(idx, out=idx)
    out = a[idx]
    out[: int(np.argmax(ok))] = a[int(np.argmax(ok))]
    return out


class Page:
    def __init__(self, server, vehicle: VehicleConfig, title: str, replay: bool = False) -> None:
        self.server, self.vehicle, self.replay = server, vehicle, replay
        sc, gui = server.scene, server.gui
        gui.configure_theme(control_width="large", show_logo=False, show_share_button=False)
        sc.set_up_direction("-z")
        server.initial_camera.position = (-30.0, -22.0, -28.0)
        server.initial_camera.look_at = (8.0, 10.0, -12.0)
        sc.add_grid("/ground", width=120.0, height=120.0, plane="xy", cell_size=1.0, section_size=10.0,
                    fade_distance=250.0)
        self._build_vehicle(sc)
        self.truth_frame = sc.add_frame("/truth", axes_length=0.6, axes_radius=0.03, visible=False)
        self.setpoint = sc.add_icosphere("/setpoint", radius=0.35, color=SP_RGB, visible=False)
        self.setpoint_label = sc.add_label("/setpoint/label", "setpoint", visible=False)
        self.home = sc.add_cylinder("/home", radius=0.8, height=0.02, color=HOME_RGB, visible=False)
        self.home_label = sc.add_label("/home/label", "home", visible=False)
        # made now, degenerate, so the browser compiles their shaders while it loads, not mid-flight
        still = np.zeros((1, 2, 3))
        self.trail = sc.add_line_segments("/trail", still, colors=EST_RGB, thickness=0.06)
        self.truth_trail = sc.add_line_segments("/truth_trail", still, colors=TRUTH_RGB, thickness=0.06)
        self.mission_nodes: list = []
        self._mission_drawn: tuple = ()
        self._trail_len = self._truth_trail_len = 0
        self._next_trail = 0.0

        self.follow = gui.add_checkbox("camera follows the vehicle", initial_value=False)
        self.status = gui.add_html("<div id='mav6-status'>waiting for the vehicle…</div>")
        self.fig5 = gui.add_folder("Fig. 5: x, y, h, φ, θ, ψ against simulated time")
        self.charts: dict = {}  # made again when a source joins or is missing (a new series layout)
        self._chart_sources: dict[str, tuple[str, ...]] = {}
        zeros = np.zeros(2)
        for order, (key, label, _) in enumerate(CHARTS):
            self._make_chart(key, label, order, (zeros,) * 5, tuple(
                [{"label": "t, s"}] + [self._series(n) for n in ("estimate", "setpoint", "truth", "phase")]))
        # one element per phase change, never updated: a page that falls behind skips superseded status
        # updates (viser keeps the latest of each element), but it gets every one of these
        self.phase_log = gui.add_folder("Table I phase changes")
        self._phase_logged = 0
        with gui.add_folder("STATUSTEXT"):
            self.log = gui.add_html("<div id='mav6-log'></div>")
        self.title = title
        # Pages open now, counted at the websocket: viser's own get_clients() lists a page only after its
        # first camera message, which a headless page may send late or never.
        self.pages_open = 0
        ws = server._websock_server  # (viser 1.1's infra server; pyproject pins viser < 2)

        def opened(_conn) -> None:
            self.pages_open += 1

        def closed(_conn) -> None:
            self.pages_open -= 1

        ws.on_client_connect(opened)
        ws.on_client_disconnect(closed)

    # --- building -----------------------------------------------------------------
    def _build_vehicle(self, sc) -> None:
        s = VEHICLE_DRAW_SCALE
        self.body = sc.add_frame("/vehicle", show_axes=False)
        arm = self.vehicle.body.arm_length_m * s
        rotors = self.vehicle.rotors
        pairs = sorted({round(r.angle_deg, 6) for r in rotors})
        segs = []
        for a in pairs:
            tip = (arm * math.cos(math.radians(a)), arm * math.sin(math.radians(a)), 0.0)
            segs.append(((0.0, 0.0, 0.0), tip))
        sc.add_line_segments("/vehicle/arms", np.array(segs), colors=(60, 60, 60), thickness=0.06 * s)
        sc.add_box("/vehicle/hub", dimensions=(0.12 * s, 0.12 * s, 0.05 * s), color=(60, 60, 60))
        sc.add_line_segments("/vehicle/nose", np.array([((0.0, 0.0, 0.0), (arm * 0.7, 0.0, 0.0))]),
                             colors=(255, 200, 0), thickness=0.03 * s)
        self.rotor_bars, self.rotor_labels, self.rotor_pos = [], [], []
        prop_r = arm * 0.33
        for i, r in enumerate(rotors):
            a = math.radians(r.angle_deg)
            p = (arm * math.cos(a), arm * math.sin(a), r.dz_m * s)
            self.rotor_pos.append(p)
            rgb = CW_RGB if r.spin > 0 else CCW_RGB
            sc.add_cylinder(f"/vehicle/rotor{i + 1}", radius=prop_r, height=0.01 * s, color=rgb, opacity=0.75,
                            position=p)
            # the command as a bar from the rotor (up from a top one, down from a bottom one), its length ∝ the command
            self.rotor_bars.append(sc.add_box(f"/vehicle/cmd{i + 1}", dimensions=(0.04 * s, 0.04 * s, 1.0),
                                              color=rgb, position=p, scale=(1.0, 1.0, 1e-3)))
            side = 1.0 if r.layer == "top" else -1.0
            self.rotor_labels.append(sc.add_label(
                f"/vehicle/label{i + 1}", f"M{i + 1}", font_screen_scale=0.7,
                position=(p[0] * 1.25, p[1] * 1.25, p[2] - side * 0.25 * s),
                anchor="bottom-center" if side > 0 else "top-center"))

    # --- drawing ------------------------------------------------------------------
    def waiting(self, url: str) -> None:
        self.status.content = (f"<div id='mav6-status' data-waiting='1'>waiting for the vehicle's heartbeat on "
                               f"{html.escape(url)}…</div>")

    def draw_scene(self, st: FlightState, every_trail: bool = False) -> None:
        sc = self.server.scene
        if st.est_pos is not None:
            self.body.position = st.est_pos
            if self.follow.value:
                p = np.asarray(st.est_pos)
                for client in self.server.get_clients().values():
                    client.camera.look_at = tuple(p.tolist())
                    client.camera.position = tuple((p + FOLLOW_OFFSET_M).tolist())
            self.body.wxyz = tuple(quat_from_euler(*st.est_eul).tolist())
        cmds = st.motor_cmd
        for i, (bar, lab, p) in enumerate(zip(self.rotor_bars, self.rotor_labels, self.rotor_pos, strict=True)):
            c = cmds[i] if i < len(cmds) else 0.0
            length = max(c, 1e-3) * 0.5 * VEHICLE_DRAW_SCALE
            up = 1.0 if self.vehicle.rotors[i].layer == "top" else -1.0  # a bottom rotor's bar hangs below it
            bar.scale = (1.0, 1.0, length)
            bar.position = (p[0], p[1], p[2] - up * length / 2)
            text = f"M{i + 1} {c:.2f}"
            if lab.text != text:
                lab.text = text
        if st.truth_pos is not None:
            self.truth_frame.visible = True
            self.truth_frame.position = st.truth_pos
            self.truth_frame.wxyz = st.truth_q
        if st.sp_pos is not None:
            self.setpoint.visible = self.setpoint_label.visible = True
            self.setpoint.position = st.sp_pos
            self.setpoint_label.text = f"setpoint ({st.sp_pos[0]:.1f}, {st.sp_pos[1]:.1f}, h {-st.sp_pos[2]:.1f})"
        if st.home_ned is not None:
            self.home.visible = self.home_label.visible = True
            self.home.position = st.home_ned
        now = time.monotonic()
        if every_trail or now >= self._next_trail:  # the whole polyline goes each time: 2 Hz is plenty live
            self._next_trail = now + TRAIL_PERIOD_S
            self.trail, self._trail_len = self._polyline(sc, "/trail", self.trail, st.trail, self._trail_len,
                                                         EST_RGB)
            self.truth_trail, self._truth_trail_len = self._polyline(sc, "/truth_trail", self.truth_trail,
                                                                     st.truth_trail, self._truth_trail_len,
                                                                     TRUTH_RGB)
        self._draw_mission(sc, st)

    def _polyline(self, sc, name, handle, pts, drawn, rgb):
        if len(pts) < 2 or len(pts) == drawn:
            return handle, drawn
        p = np.asarray(pts, dtype=float)
        segs = np.stack([p[:-1], p[1:]], axis=1)
        handle.points = segs
        return handle, len(pts)

    def _draw_mission(self, sc, st: FlightState) -> None:
        items = tuple(sorted((k, v[1]) for k, v in st.mission.items() if v[1] is not None))
        if items == self._mission_drawn:
            return
        for n in self.mission_nodes:
            n.remove()
        self.mission_nodes = []
        for seq, ned in items:
            self.mission_nodes.append(sc.add_icosphere(f"/mission/wp{seq}", radius=0.3, color=WP_RGB, position=ned))
            self.mission_nodes.append(sc.add_label(f"/mission/wp{seq}/label", f"WP {seq}"))
        if len(items) >= 2:
            p = np.array([ned for _, ned in items], dtype=float)
            self.mission_nodes.append(sc.add_line_segments("/mission/legs", np.stack([p[:-1], p[1:]], axis=1),
                                                           colors=WP_RGB, thickness=0.05))
        self._mission_drawn = items

    def draw_panel(self, st: FlightState, until_t: float | None = None) -> None:
        self.status.content = self._status_html(st)
        if not self.replay:
            for t, p in st.phase_changes[self._phase_logged:]:
                with self.phase_log:
                    name = PHASE_NAMES.get(p, "before take-off")
                    self.server.gui.add_html(f"<div class='mav6-phase-change' data-t='{t:.3f}' data-phase='{p}'>"
                                             f"t = {t:.1f} s: phase {p} ({name})</div>", order=t)
            self._phase_logged = len(st.phase_changes)
        lines = [(t, sev, text) for t, sev, text in st.statustexts if until_t is None or t <= until_t]
        self.log.content = "<div id='mav6-log' style='font-family:monospace;font-size:0.8em'>" + "<br>".join(
            f"{t:7.1f} s {html.escape(SEVERITY.get(sev, str(sev)))}: {html.escape(text)}"
            for t, sev, text in lines[-LOG_LINES:]) + "</div>"

    def _status_html(self, st: FlightState) -> str:
        begun = sorted(st.begun)
        phase = st.phase
        cells = []
        for k in range(1, 5):
            on = k in st.begun
            t = f"{st.begun[k]:.1f} s" if on else "—"
            style = "background:#2ca02c;color:white" if k == phase else ("background:#b7e4b7" if on else "")
            cells.append(f"<td style='padding:2px 6px;{style}'>{k} {PHASE_NAMES[k]}<br><small>{t}</small></td>")
        modes = [AXIS_MODES[(st.axmode >> (2 * i)) & 3] for i in range(len(AXES))]
        pos = st.est_pos or (math.nan,) * 3
        batt = "—" if math.isnan(st.battery_v) else f"{st.battery_v:.2f} V"
        if not math.isnan(st.battery_pct):
            batt += f", {st.battery_pct:.0f} %"
        wind = "— (no truth stream)" if st.wind_ned is None else \
            "{:.1f} m/s (N {:.1f}, E {:.1f}, D {:.1f})".format(math.hypot(*st.wind_ned), *st.wind_ned)
        attrs = {
            "phase": phase, "begun": ",".join(map(str, begun)), "t": f"{st.t_s:.2f}",
            "pos-t": f"{st.est_pos_t_s:.3f}", "x": f"{pos[0]:.3f}", "y": f"{pos[1]:.3f}", "h": f"{-pos[2]:.3f}",
            "mode": st.mode,
            "armed": int(st.armed), "axmode": ",".join(modes), "truth": int(st.truth_pos is not None),
        }
        data = " ".join(f'data-{k}="{html.escape(str(v))}"' for k, v in attrs.items())
        rotor_cells = []
        for i, r in enumerate(self.vehicle.rotors):
            c = st.motor_cmd[i] if i < len(st.motor_cmd) else math.nan
            w = st.rotor_speed[i] if i < len(st.rotor_speed) else math.nan
            rgb = _rgb_hex(CW_RGB if r.spin > 0 else CCW_RGB)
            rotor_cells.append(f"<td style='padding:0 3px;color:{rgb};white-space:nowrap'>M{i + 1} "
                               f"{'CW' if r.spin > 0 else 'CCW'}<br>{c:.2f}<br>"
                               + ("—" if math.isnan(w) else f"{w:.2f}") + "</td>")
        sp = "—" if st.sp_pos is None else f"x {st.sp_pos[0]:.1f}, y {st.sp_pos[1]:.1f}, h {-st.sp_pos[2]:.1f} m"
        title = html.escape(self.title)
        return (f"<div id='mav6-status' {data} style='font-size:0.85em'>"
                f"<b>{title}</b> · t = {st.t_s:.1f} s (simulated)<br>"
                f"<b>{html.escape(st.mode)}</b> · {'ARMED' if st.armed else 'disarmed'} · {html.escape(st.landed)}"
                f"<br>Table I phase <b id='mav6-phase'>{phase}</b>"
                f"{' (' + PHASE_NAMES[phase] + ')' if phase in PHASE_NAMES else ' (before take-off)'}"
                f"<table style='border-collapse:collapse;margin:2px 0'><tr>{''.join(cells)}</tr></table>"
                "axes: " + ", ".join(f"{a} <b>{m}</b>" for a, m in zip(AXES, modes, strict=True)) + "<br>"
                f"estimate x {pos[0]:.2f}, y {pos[1]:.2f}, h {-pos[2]:.2f} m · setpoint {sp}<br>"
                f"<table style='border-collapse:collapse;font-size:0.9em'><tr><td style='white-space:nowrap'>rotor"
                f"<br>command<br>true ω/ω<sub>max</sub></td>{''.join(rotor_cells)}</tr></table>"
                f"battery {batt} · wind {wind}<br>"
                f"<small>blue: estimate (vehicle drawn ×{VEHICLE_DRAW_SCALE:g}), green: truth, orange: setpoint, "
                "rotors red CW / blue CCW, bar = command (top rotors up, bottom down)</small></div>")

    def draw_charts(self, st: FlightState, until_t: float | None = None) -> None:
        a = st.chart_arrays()
        t = a["t_s"]
        if until_t is not None:
            n = int(np.searchsorted(t, until_t, side="right"))
            a = {k: v[:n] for k, v in a.items()}
            t = a["t_s"]
        if len(t) < 2:
            return
        stride = max(1, int(math.ceil(len(t) / MAX_CHART_POINTS)))
        idx = np.unique(np.concatenate([np.arange(0, len(t), stride), [len(t) - 1]]))
        changes = [(tc, p) for tc, p in st.phase_changes if until_t is None or tc <= until_t]
        for order, (key, label, k) in enumerate(CHARTS):
            data, series = [t[idx]], [{"label": "t, s"}]
            for prefix, name in (("est", "estimate"), ("sp", "setpoint"), ("tru", "truth")):
                col = a.get(f"{prefix}_{key}")
                v = _fill(col[idx] * k) if col is not None else None
                if v is not None:
                    data.append(v)
                    series.append(self._series(name))
            # the Table I phase as a step line on its own right-hand scale: each step is a phase change
            ph = np.zeros(len(idx))
            for tc, p in changes:
                ph[t[idx] >= tc] = p
            data.append(ph)
            series.append(self._series("phase"))
            names = tuple(s["label"] for s in series)
            if self._chart_sources.get(key) == names:
                self.charts[key].data = tuple(data)
            else:
                self._make_chart(key, label, order, tuple(data), tuple(series))

    @staticmethod
    def _series(name: str) -> dict:
        rgb, dash = {"estimate": (EST_RGB, None), "setpoint": (SP_RGB, [6, 4]), "truth": (TRUTH_RGB, [2, 2])}.get(
            name, ((127, 127, 127), [1, 3]))
        s = {"label": name, "stroke": _rgb_hex(rgb), "width": 1.5 if name != "phase" else 1.0,
             "scale": "phase" if name == "phase" else "y"}
        if dash:
            s["dash"] = dash
        return s

    def _make_chart(self, key: str, label: str, order: int, data: tuple, series: tuple) -> None:
        old = self.charts.get(key)
        if old is not None:
            old.remove()
        with self.fig5:
            self.charts[key] = self.server.gui.add_uplot(
                data, series, title=label, order=float(order), aspect=2.4,
                scales={"x": {"time": False}, "y": {"auto": True}, "phase": {"range": [0, 4.5]}},
                axes=({}, {"scale": "y"}, {"side": 1, "scale": "phase", "grid": {"show": False}, "size": 30}))
        self._chart_sources[key] = tuple(s["label"] for s in series)
