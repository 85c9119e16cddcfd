"""``gcs_tools view``: the flight in the browser, live or from a recording.

Live: listen on the vehicle's ground-station port (or the API port), ask the
SITL for its truth side stream, and serve a page on http://127.0.0.1:PORT
(viser) that redraws the 3-D scene ``SCENE_HZ`` and the Fig. 5 charts
``CHART_HZ`` times a wall-clock second, only when something changed. The
viewer is a separate process from the lockstep pair and lowers its own CPU
priority, so neither it nor a slow, hidden or closed tab can hold the clock
(bench/view_overhead.py measures it). Replay: the whole file is read first,
then a time slider (and play) picks the moment shown.
"""

from __future__ import annotations

import collections
import contextlib
import copy
import errno
import io
import math
import os
import socket
import sys
import time
from pathlib import Path

from gcs_tools.connect import ToolError
from gcs_tools.ui import say

SCENE_HZ = 10.0
CHART_HZ = 1.0
SNAPSHOT_S = 0.1  # replay: the scene is kept every this many simulated seconds
# The viewer's CPU priority: a little below the flight's. It needs ~5 % of a core while a page is open;
# at nice 10 a loaded machine (load 6 on 2 cores) starved it for seconds and a page missed whole phases.
NICE = 2


def default_http_port(instance: int) -> int:
    return 8080 + instance


def _check_tcp_free(port: int) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server binds it
        try:
            s.bind(("127.0.0.1", port))
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                raise ToolError(f"port {port} (the page's HTTP port) is already in use: another gcs_tools view? "
                                "pick another with --port") from None
            raise ToolError(f"cannot serve on 127.0.0.1:{port}: {e.strerror}") from None


def open_server(port: int):
    """A viser server on exactly 127.0.0.1:port (viser itself would move to the next free port)."""
    _check_tcp_free(port)
    import viser

    with contextlib.redirect_stdout(io.StringIO()):  # viser prints a banner; we print one line
        server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    if port and server.get_port() != port:  # taken between the check and the bind (0: any free port)
        stop_server(server)
        raise ToolError(f"port {port} (the page's HTTP port) is already in use: pick another with --port")
    return server


def stop_server(server) -> None:
    with contextlib.redirect_stdout(io.StringIO()):
        server.stop()


def _lower_priority() -> None:
    try:
        os.nice(NICE)
    except OSError:
        pass


def _vehicle(path: str | None):
    from mav6.vehicle import DEFAULT_VEHICLE, VehicleFileError, load_vehicle

    try:
        return load_vehicle(path or DEFAULT_VEHICLE)
    except (VehicleFileError, OSError) as e:
        raise ToolError(str(e)) from None


def cmd_view(args) -> int:
    if args.file:
        return run_replay(args)
    return run_live(args)


def _udpin(args) -> tuple[str, int]:
    from mav6.link.ports import Ports

    if args.connect:
        if not args.connect.startswith("udpin:"):
            raise ToolError(f"view listens only: --connect takes udpin:HOST:PORT, not {args.connect!r}")
        host, _, port = args.connect[len("udpin:"):].rpartition(":")
        try:
            return host or "0.0.0.0", int(port)
        except ValueError:
            raise ToolError(f"bad connection URL {args.connect!r}: expected udpin:HOST:PORT") from None
    p = Ports(args.instance)
    return "0.0.0.0", p.api_remote if args.api else p.gcs_remote


def run_live(args) -> int:
    from gcs_tools.view.feed import LiveFeed
    from gcs_tools.view.state import FlightState
    from mav6.link.ports import Ports
    from mav6.link.process import sigterm_as_interrupt

    sigterm_as_interrupt()  # stopped by gcs_tools stack / demo as by Ctrl-C
    _lower_priority()
    port = args.port if args.port is not None else default_http_port(args.instance)
    _check_tcp_free(port)
    host, udp_port = _udpin(args)
    truth = None if args.no_truth else ("127.0.0.1", args.truth_port or Ports(args.instance).truth)
    feed = LiveFeed(host, udp_port, truth)
    state = FlightState()
    try:
        server = open_server(port)
        try:
            from gcs_tools.view.page import Page

            page = Page(server, _vehicle(args.vehicle), f"vehicle on {feed.url}")
            page.waiting(feed.url)
            say(f"view: http://127.0.0.1:{server.get_port()} (waiting for the vehicle on {feed.url}); Ctrl-C stops")
            sys.stdout.flush()
            feed.wait_vehicle(state, args.timeout)
            page.title = f"vehicle {feed.system_id} on {feed.url}"
            _live_loop(feed, state, page)
        finally:
            stop_server(server)
    except KeyboardInterrupt:
        return 0
    finally:
        feed.close()
    return 0


def _live_loop(feed, state, page) -> None:
    feed.on_phase_change = lambda: page.draw_panel(state)
    next_scene = next_chart = 0.0
    drawn_scene = drawn_chart = -1
    while True:
        feed.poll(state, 0.02)
        now = time.monotonic()
        if not page.pages_open:  # no page open: keep the state, draw nothing (a page that opens gets it
            drawn_scene = drawn_chart = -1  # all at the next frame; the phase log is kept up regardless)
            continue
        if now >= next_scene and state.revision != drawn_scene:
            next_scene, drawn_scene = now + 1.0 / SCENE_HZ, state.revision
            page.draw_scene(state)
            page.draw_panel(state)
        if now >= next_chart and state.revision != drawn_chart:
            next_chart, drawn_chart = now + 1.0 / CHART_HZ, state.revision
            page.draw_charts(state)


def run_replay(args) -> int:
    from gcs_tools.view.replay import read_recording
    from gcs_tools.view.state import FlightState

    _lower_priority()
    port = args.port if args.port is not None else default_http_port(args.instance)
    _check_tcp_free(port)
    rec = read_recording(args.file)
    full = FlightState(max_rows=10**7)
    full.statustexts = collections.deque()  # all of them: the slider may go back to any
    snaps: list[tuple[float, FlightState, int, int]] = []
    next_t = 0.0

    def snapshot() -> None:
        s = copy.copy(full)
        s.begun, s.mission = dict(full.begun), dict(full.mission)
        snaps.append((full.t_s, s, len(full.trail), len(full.truth_trail)))

    for item in rec.items:
        if isinstance(item, dict):
            full.ingest_csv_row(item)
        else:
            full.ingest(item)
        if full.t_s >= next_t:
            snapshot()
            next_t = math.floor(full.t_s / SNAPSHOT_S) * SNAPSHOT_S + SNAPSHOT_S
    snapshot()
    if not full.used:
        raise ToolError(f"{rec.path}: nothing the viewer can show ({rec.skipped(full.skipped_summary())})")
    t0, t1 = snaps[0][0], snaps[-1][0]
    used = sum(full.used.values())
    say(f"{rec.path}: playing {used} {'rows' if rec.kind == 'csv' else 'messages'} over t = {t0:.1f} to "
        f"{t1:.1f} s")
    skipped = rec.skipped(full.skipped_summary() if rec.kind == "tlog" else "")
    if skipped:
        say(f"{rec.path}: skipped {skipped}")
    server = open_server(port)
    try:
        from gcs_tools.view.page import Page

        page = Page(server, _vehicle(args.vehicle), f"replay of {Path(rec.path).name}", replay=True)
        gui = server.gui
        with gui.add_folder("Replay", order=-1):
            slider = gui.add_slider("time, s", min=round(t0, 1), max=max(round(t1, 1), round(t0, 1) + 0.1),
                                    step=0.1, initial_value=round(t0, 1))
            playing = gui.add_checkbox("play", initial_value=False)
            speed = gui.add_dropdown("speed", ("1x", "4x", "16x"), initial_value="4x")
        say(f"view: http://127.0.0.1:{server.get_port()} (replay of {rec.path}); Ctrl-C stops")
        sys.stdout.flush()
        import bisect

        times = [s[0] for s in snaps]
        shown, last_chart, last_wall = None, -1.0, time.monotonic()
        while True:
            time.sleep(0.05)  # the replay's frame clock (nothing to wait for: the file is in memory)
            now = time.monotonic()
            if playing.value:
                t = slider.value + (now - last_wall) * float(speed.value.rstrip("x"))
                if t >= t1:
                    t, playing.value = t1, False
                slider.value = round(t, 1)
            last_wall = now
            t = float(slider.value)
            if t == shown:
                continue
            k = max(bisect.bisect_right(times, t) - 1, 0)
            _, snap, n_trail, n_truth = snaps[k]
            snap.trail, snap.truth_trail = full.trail[:n_trail], full.truth_trail[:n_truth]
            snap.statustexts = full.statustexts
            page.draw_scene(snap, every_trail=True)
            page.draw_panel(snap, until_t=t)
            if abs(t - last_chart) >= 1.0 or not playing.value:
                page.draw_charts(full, until_t=t)
                last_chart = t
            shown = t
    except KeyboardInterrupt:
        return 0
    finally:
        stop_server(server)
