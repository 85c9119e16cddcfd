"""The SITL over real UDP, driven by a stand-in autopilot written with pymavlink."""

from __future__ import annotations

import random
import re
import select
import socket
from typing import NamedTuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from mav6.geo import GeoOrigin, lla_to_ned
from mav6.link.ports import Ports
from mav6.vehicle import load_vehicle
from tests.support import free_instance, start, stop

VEHICLE = load_vehicle()
HOVER_CMD = float(np.sqrt(VEHICLE.body.mass_kg * 9.80665 / 6 / VEHICLE.rotor.thrust_coeff_n_s2)
                  / VEHICLE.rotor.omega_max_rad_s)


def reply(mav, msg, cmd: float) -> bytes:
    controls = [cmd] * 6 + [0.0] * 10
    return mav.hil_actuator_controls_encode(msg.time_usec, controls, 1 | 128, 1).pack(mav)


def standin_autopilot(port: int, sitl: object, policy, silent=None) -> dict:
    """Answer every HIL_SENSOR until the SITL exits; return what was received (and, as "first_wall_s", when
    each HIL_SENSOR's time_usec first arrived, ``time.monotonic``).

    ``policy(msg) -> command`` must depend on the message only, so a repeated
    time_usec gets the same answer (PROTOCOL.md). ``silent(msg, now) -> bool``: leave it unanswered.
    """
    import time

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.robust_parsing = True
    # The other messages are kept by the tick (its HIL_SENSOR's time) they came with: a tick the SITL
    # resent because this stand-in answered late (a loaded machine) counts once.
    seen = {"HIL_SENSOR": {}, "HIL_GPS": {}, "HIL_STATE_QUATERNION": set(), "HEARTBEAT": set(),
            "BATTERY_STATUS": set(), "first_wall_s": {}}
    try:
        while sitl.poll() is None:
            r, _, _ = select.select([sock], [], [], 0.2)
            if not r:
                continue
            data, addr = sock.recvfrom(65536)
            now = time.monotonic()
            mav.buf, mav.buf_index = bytearray(), 0
            msgs = mav.parse_buffer(data) or []
            tick_us = next((m.time_usec for m in msgs if m.get_type() == "HIL_SENSOR"), None)
            for msg in msgs:
                t = msg.get_type()
                if t == "HIL_SENSOR":
                    seen["HIL_SENSOR"][msg.time_usec] = msg
                    seen["first_wall_s"].setdefault(msg.time_usec, now)
                    if silent is None or not silent(msg, now):
                        sock.sendto(reply(mav, msg, policy(msg)), addr)
                elif t == "HIL_GPS":
                    seen["HIL_GPS"][msg.time_usec] = msg
                elif t in seen:
                    seen[t].add(tick_us)
    finally:
        sock.close()
    return {k: len(v) if isinstance(v, set) else v for k, v in seen.items()}


def test_sensor_stream_rates_units_signs_and_gps_at_home():
    n = free_instance()
    sitl = start("sitl", "-i", str(n), "--speed", "max", "--duration", "3", "--seed", "7")
    seen = standin_autopilot(Ports(n).sim, sitl, lambda msg: HOVER_CMD)
    _, err = stop(sitl)
    assert sitl.returncode == 0, err
    sensors = seen["HIL_SENSOR"]
    times = np.array(sorted(sensors))
    # 250 Hz of simulated time: one HIL_SENSOR every 4000 µs, none missing
    assert len(times) == 750
    assert set(np.diff(times)) == {4000}
    first = sensors[times[0]]
    # at rest, level: specific force points up, so the FRD accelerometer reads z ≈ -g
    assert abs(first.zacc + 9.81) < 0.1 and abs(first.xacc) < 0.2 and abs(first.yacc) < 0.2
    assert abs(first.xgyro) < 0.05
    # ISA at 488 m: 1013.25·(1 − 0.0065·488/288.15)^5.2559 = 955.97 hPa
    assert abs(first.abs_pressure - 955.97) < 0.1
    # level and facing north, the magnetometer reads the home field: 0.215 N, 0.011 E, 0.430 down (gauss)
    assert abs(first.xmag - 0.2147) < 0.02 and abs(first.ymag - 0.0113) < 0.02 and abs(first.zmag - 0.4296) < 0.02
    # magnetometer and barometer at 50 Hz: every 5th message says updated
    mag_updates = [sensors[t].fields_updated & (0b111 << 6) != 0 for t in times]
    assert sum(mag_updates) == 150
    # GPS at 10 Hz of simulated time, at home within its noise
    gps = seen["HIL_GPS"]
    assert len(gps) == 30
    home = GeoOrigin(VEHICLE.home.lat_deg, VEHICLE.home.lon_deg, VEHICLE.home.alt_amsl_m)
    for g in list(gps.values())[:5]:  # before the hover command lifts it off
        ned = lla_to_ned(home, g.lat * 1e-7, g.lon * 1e-7, g.alt * 1e-3)
        assert np.hypot(ned[0], ned[1]) < 3.0 and abs(ned[2]) < 4.0
        assert g.fix_type == 3 and g.satellites_visible >= 6
    # HEARTBEAT at 1 Hz, truth every tick, the pack at 10 Hz (sitl/runner.py BATTERY_RATE_HZ)
    assert seen["HEARTBEAT"] == 3 and seen["HIL_STATE_QUATERNION"] == 750 and seen["BATTERY_STATUS"] == 30


class LossyRelay:
    """Forwards datagrams between the SITL and an autopilot, dropping a seeded 5% each way."""

    def __init__(self, listen_port: int, autopilot_port: int, loss: float, seed: int) -> None:
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", listen_port))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self.autopilot = ("127.0.0.1", autopilot_port)
        self.sitl_addr = None
        self.loss, self.rng = loss, random.Random(seed)
        self.dropped = [0, 0]

    def pump(self, timeout: float) -> None:
        r, _, _ = select.select([self.front, self.back], [], [], timeout)
        for s in r:
            data, addr = s.recvfrom(65536)
            up = s is self.front
            if up:
                self.sitl_addr = addr
            if self.rng.random() < self.loss:
                self.dropped[0 if up else 1] += 1
                continue
            if up:
                self.back.sendto(data, self.autopilot)
            elif self.sitl_addr is not None:
                self.front.sendto(data, self.sitl_addr)


def feedback_policy(msg) -> float:
    """A command that depends on what was sensed, so any lost or repeated
    sensor message that changed the flight would show in the log."""
    return HOVER_CMD * (1.0 + 0.02 * np.tanh(-(msg.zacc + 9.80665))) + 1e-3 * np.sin(msg.time_usec * 1e-6)


class Flight(NamedTuple):
    log: bytes  # the SITL's truth log (b"" without one)
    dropped: list[int]  # datagrams the relay dropped, up and down
    seen: dict  # what the stand-in autopilot received (standin_autopilot)
    err: str  # the SITL's stderr


def run_flight(tmp_path, name: str, loss: float, speed: str = "max", duration_s: float = 4.0, log: bool = True,
               sitl_args: tuple[str, ...] = ()) -> Flight:
    import threading

    n = free_instance()
    ports = Ports(n)
    log_path = tmp_path / f"{name}.csv"
    relay = None
    target = ports.sim
    if loss > 0:
        relay = LossyRelay(ports.sim, ports.sim + 1, loss, seed=3)  # the autopilot listens one port up
        target = ports.sim + 1
    sitl = start("sitl", "--autopilot", f"udpout:127.0.0.1:{ports.sim}", "--speed", speed,
                 "--duration", f"{duration_s:g}", "--seed", "11", "--resend-ms", "5",
                 *(("--log", str(log_path)) if log else ()), *sitl_args)
    if relay is not None:
        done = threading.Event()

        def pump():
            while not done.is_set():
                relay.pump(0.05)

        th = threading.Thread(target=pump, daemon=True)
        th.start()
    try:
        seen = standin_autopilot(target, sitl, feedback_policy)
    finally:
        if relay is not None:
            done.set()
            th.join()
    _, err = stop(sitl)
    assert sitl.returncode == 0, err
    return Flight(log_path.read_bytes() if log else b"", relay.dropped if relay else [0, 0], seen, err)


def test_five_percent_loss_each_way_gives_a_bit_identical_flight(tmp_path):
    clean, _, _, _ = run_flight(tmp_path, "clean", 0.0)
    lossy, dropped, _, _ = run_flight(tmp_path, "lossy", 0.05)
    assert dropped[0] > 20 and dropped[1] > 20  # losses really happened, both ways
    assert len(clean.splitlines()) == 1001  # header + 1000 ticks
    assert lossy == clean


def test_paced_with_loss_each_way_flies_the_flat_out_flight(tmp_path):
    """Paced, the SITL reads each answer at the next tick's deadline (one wake-up a tick): at --speed 2
    with 5 % of the datagrams lost each way (each loss resent after 5 ms) the flight is bit for bit the
    one flown flat out without loss."""
    clean, _, _, _ = run_flight(tmp_path, "flat_out", 0.0, duration_s=1.5)
    paced, dropped, _, _ = run_flight(tmp_path, "paced", 0.05, speed="2", duration_s=1.5)
    assert dropped[0] > 5 and dropped[1] > 5  # losses really happened, both ways
    assert len(clean.splitlines()) == 376  # header + 375 ticks
    assert paced == clean


def test_the_sitls_compiled_loop_sends_the_flat_out_flights_sensors(tmp_path):
    """Paced without a log, the SITL flies its ticks in runs through one compiled call (LockstepTick.serve),
    its random generator's draws taken for a run at once: at --speed 4 with 5 % of the datagrams lost each
    way (a run then stops at an unanswered tick, and the generator is put back by what it did not use),
    two faults on the way (the runs stop before them) and a GPS fix every 25th tick, every sensor message
    the stand-in autopilot received is the one the flat-out flight without loss sent, bit for bit."""
    faults = ("--fault", "t=0.9 motor=2 thrust=0.6", "--fault", "t=1.7 mag_bias_gauss=0.05,0,0")
    clean = run_flight(tmp_path, "flat_out", 0.0, duration_s=2.5, log=False, sitl_args=faults)
    looped = run_flight(tmp_path, "looped", 0.05, speed="4", duration_s=2.5, log=False, sitl_args=faults)
    assert looped.dropped[0] > 10 and looped.dropped[1] > 10  # losses really happened, both ways
    n_loop = re.search(r"(\d+) in the compiled loop", looped.err)
    assert n_loop and int(n_loop.group(1)) > 400, looped.err  # of 625 ticks; flat out, none:
    assert re.search(r" 0 in the compiled loop", clean.err), clean.err
    for kind in ("HIL_SENSOR", "HIL_GPS"):
        sent, got = clean.seen[kind], looped.seen[kind]
        assert len(sent) == (625 if kind == "HIL_SENSOR" else 25) and sorted(got) == sorted(sent), kind
        assert all(got[t].get_payload() == sent[t].get_payload() for t in sent), kind


def _real_flight(tmp_path, name: str, loss: float, speed: str, duration_s: float) -> tuple[bytes, list[int], str]:
    """The real autopilot (``--goto``) against the SITL, through the lossy relay when ``loss``: the SITL's
    truth log, the datagrams dropped each way, the autopilot's stderr."""
    import threading

    ports = Ports(free_instance())
    log = tmp_path / f"{name}.csv"
    autopilot_port = ports.sim + 1 if loss > 0 else ports.sim
    autopilot = start("autopilot", "--sim", f"udpin:127.0.0.1:{autopilot_port}", "--no-gcs", "--goto", "15,20,30")
    relay = LossyRelay(ports.sim, autopilot_port, loss, seed=5) if loss > 0 else None
    done = threading.Event()

    def pump():
        while not done.is_set():
            relay.pump(0.05)

    th = threading.Thread(target=pump, daemon=True)
    if relay is not None:
        th.start()
    sitl = start("sitl", "--autopilot", f"udpout:127.0.0.1:{ports.sim}", "--speed", speed, "--duration",
                 f"{duration_s:g}", "--seed", "11", "--log", str(log), "--resend-ms", "5")
    try:
        sitl.wait(timeout=300)
    finally:
        done.set()
        if relay is not None:
            th.join()
        _, sitl_err = stop(sitl)
        _, autopilot_err = stop(autopilot)
    assert sitl.returncode == 0, sitl_err
    return log.read_bytes(), (relay.dropped if relay else [0, 0]), autopilot_err


def test_the_autopilots_compiled_loop_under_loss_flies_the_lossless_flight(tmp_path):
    """The real autopilot, paced (--speed 4: its compiled loop serves the ticks between two decisions, and
    the SITL its send, sleep and read in one call), with 5 % of the datagrams lost each way: a lost answer's
    tick is resent and answered again from the loop's store (SimLink's ring), a lost tick's resend is served
    as the tick, and the flight is bit for bit the one flown flat out without loss."""
    clean, _, _ = _real_flight(tmp_path, "clean", 0.0, "max", 6.0)
    lossy, dropped, autopilot_err = _real_flight(tmp_path, "lossy", 0.05, "4", 6.0)
    assert dropped[0] > 20 and dropped[1] > 20  # losses really happened, both ways
    assert len(clean.splitlines()) == 1501  # header + 1500 ticks
    assert lossy == clean
    looped = re.search(r"\(([\d,]+) of them in its loop\)", autopilot_err)
    assert looped and int(looped.group(1).replace(",", "")) > 300, autopilot_err[-2000:]  # (~1,000 alone)


def test_a_stall_is_not_repaid_in_a_burst(tmp_path):
    """Paced (--speed 1), an autopilot silent for 1 s holds the clock (the SITL resends), and once it answers
    again the simulated time goes on at the pace from then, not flat out until it has caught up the second
    it lost (RunConfig.pace_slack_s): a pilot's sticks and a script's timers run on the wall clock.

    One-sided on the wall clock (a loaded machine is only slower): caught up, the half second of ticks
    after the stall took ~0.05 s."""
    ports = Ports(free_instance())
    sitl = start("sitl", "--autopilot", f"udpout:127.0.0.1:{ports.sim}", "--speed", "1", "--duration", "2",
                 "--seed", "11")
    stall_us, stall_s, silent_until = 1_000_000, 1.0, []

    def silent(msg, now: float) -> bool:
        if msg.time_usec == stall_us and not silent_until:
            silent_until.append(now + stall_s)
        return bool(silent_until) and now < silent_until[0]  # the SITL resends this tick meanwhile

    try:
        first_wall_s = standin_autopilot(ports.sim, sitl, lambda msg: HOVER_CMD, silent)["first_wall_s"]
    finally:
        _, err = stop(sitl)
    assert sitl.returncode == 0, err
    after = first_wall_s[stall_us + 500_000] - first_wall_s[stall_us + 4_000]
    before = first_wall_s[stall_us] - first_wall_s[stall_us - 496_000]
    print(f"\nthe half second of ticks before a 1 s stall took {before:.3f} s wall, after it {after:.3f} s")
    assert after > 0.4 and before > 0.4, (before, after)
    assert "behind the pace by over 0.1 s" in err, err
