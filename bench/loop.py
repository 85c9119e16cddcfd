"""Closed-loop lockstep steps per second, beside a bare pymavlink ping-pong, in one run.

- closed loop: the real ``python -m autopilot -i N --no-gcs --goto 15,20,30``
  and ``python -m sitl -i N --speed max --duration D`` processes in lockstep
  over UDP loopback; the figure is the SITL's own "ran K steps ... in W s
  wall" line (its clock starts before the first tick; process start-up,
  which includes both sides' kernel warm-up, is not counted);
- ping-pong: two small processes, this one sending HIL_SENSOR with
  increasing time_usec and waiting for the HIL_ACTUATOR_CONTROLS answer,
  a child answering each one; pymavlink encode and decode on both sides,
  no physics, no estimator, no control. The floor of any lockstep link
  written with pymavlink in Python, waiting in ``select`` as such a link
  does: the issue's baseline;
- the same ping-pong waiting as our processes do (``mav6.link.waiting``: poll,
  then block), printed for reference, so that the gain the spin-wait gives
  is not mistaken for the rest of the work.

With ``--gcs``, the closed loop runs a second time with a ground station in a
third process (``gcs_client``: pymavlink on the QGroundControl port, a
HEARTBEAT a second, offboard setpoints at 20 Hz, every stream parsed), on the
same two cores, as a user runs it.

Prints steps/s of each, the real-time factor (steps/s ÷ 250 Hz), the
ratio, medians of ``--repeats`` repeats interleaved so both share the
machine's noise. Instance numbers start at 300 (free ports only).
"""

from __future__ import annotations

import argparse
import os
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run as a script from any directory

from procs import wait_listening  # noqa: E402 - bench/procs.py
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from mav6.link.ports import Ports  # noqa: E402
from mav6.link.waiting import DEFAULT_BUDGET_S as SPIN_BUDGET_S  # noqa: E402
from mav6.link.waiting import SpinWait  # noqa: E402

LOCKSTEP_RATE_HZ = 250.0
FIRST_INSTANCE = 300
GOTO = "15,20,30"
SITL_SUMMARY = re.compile(r"ran (\d+) steps .* in ([\d.]+) s wall, (\d+) resends")
PERIOD_US = int(round(1e6 / LOCKSTEP_RATE_HZ))
IMU_FIELDS_UPDATED = 0b111111  # accel + gyro bits of HIL_SENSOR fields_updated
ECHO_IDLE_EXIT_S = 5.0


def free_instances(count: int, start: int = FIRST_INSTANCE) -> list[int]:
    """``count`` instance numbers ≥ ``start`` whose sim and GCS ports are all free."""
    found = []
    n = start
    while len(found) < count:
        if Ports(n).free():
            found.append(n)
        n += 1
    return found


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONUNBUFFERED="1")


# --- closed loop ----------------------------------------------------------------

def closed_loop(instance: int, duration_s: float, timeout_s: float = 600.0,
                gcs: bool = False, block: bool = False) -> tuple[int, float, int, int]:
    """Run autopilot + SITL in lockstep; return (steps, wall seconds, resends) from the SITL's summary, and
    the messages the ground station parsed (``gcs``: one in a third process, see :func:`gcs_client`).
    ``block``: both processes block in ``select`` for every datagram (``--spin-us 0``), never spin."""
    spin = ["--spin-us", "0"] if block else []
    client = None
    with tempfile.TemporaryFile("w+") as ap_err:
        autopilot = subprocess.Popen(
            [sys.executable, "-m", "autopilot", "-i", str(instance), "--goto", GOTO] + ([] if gcs else ["--no-gcs"])
            + spin,
            cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL, stderr=ap_err, text=True)
        try:
            if gcs:
                client = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--gcs-client",
                                           str(Ports(instance).gcs_remote)], cwd=ROOT, env=_env(),
                                          stdout=subprocess.PIPE, text=True)
                if client.stdout.readline().strip() != "listening":
                    raise RuntimeError("the ground-station process did not start")
            wait_listening(autopilot, ap_err)
            sitl = subprocess.run(
                [sys.executable, "-m", "sitl", "-i", str(instance), "--speed", "max", "--duration", str(duration_s)]
                + spin,
                cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                timeout=timeout_s)
        finally:
            parsed = 0
            if client is not None:
                client.terminate()
                out, _ = client.communicate(timeout=10.0)
                counts = re.findall(r"parsed (\d+)", out)
                parsed = int(counts[-1]) if counts else 0
            if autopilot.poll() is None:
                autopilot.terminate()  # SIGTERM: SIGINT may be ignored in a background job
                autopilot.wait()
    m = SITL_SUMMARY.search(sitl.stderr)
    if m is None:
        raise RuntimeError(f"no summary line from the SITL: {sitl.stderr}")
    return int(m.group(1)), float(m.group(2)), int(m.group(3)), parsed


def gcs_client(port: int) -> int:
    """A pymavlink ground station as a user's script is one: on ``port`` (the autopilot's QGroundControl
    link), a HEARTBEAT a second, an offboard position setpoint 20 times a second (wall clock), and every
    message the autopilot streams parsed. Prints how many it parsed when terminated."""
    import signal

    from pymavlink import mavutil

    master = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    parsed = [0]

    def stop(*_):
        print(f"parsed {parsed[0]}", flush=True)
        raise SystemExit(0)

    signal.signal(signal.SIGTERM, stop)
    print("listening", flush=True)
    next_hb = next_sp = 0.0
    while True:
        now = time.monotonic()
        if master.address is not None and now >= next_hb:  # (udpin: the peer is known once it sent)
            master.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            next_hb = now + 1.0
        if master.address is not None and now >= next_sp:
            master.mav.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b1101_1111_1000,
                                                          15.0, 20.0, -30.0, 0, 0, 0, 0, 0, 0, 0, 0)
            next_sp = now + 0.05
        if master.recv_match(blocking=True, timeout=0.01) is not None:
            parsed[0] += 1


# --- ping-pong -------------------------------------------------------------------

def _codec(component_id: int) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=component_id)
    mav.robust_parsing = True
    return mav


def _decode(mav: mavlink.MAVLink, data: bytes) -> list:
    mav.buf, mav.buf_index = bytearray(), 0
    return mav.parse_buffer(data) or []


def echo(port: int, spin: bool = False) -> int:
    """Answer every HIL_SENSOR on ``port`` with a HIL_ACTUATOR_CONTROLS of its time_usec."""
    mav = _codec(1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.setblocking(False)
    waiter = SpinWait(SPIN_BUDGET_S if spin else 0.0)
    print("listening", flush=True)
    controls = [0.5] * 6 + [0.0] * 10
    while True:
        if not waiter.wait([sock.fileno()], ECHO_IDLE_EXIT_S):
            return 0
        data, addr = sock.recvfrom(65536)
        for msg in _decode(mav, data):
            if msg.get_type() == "HIL_SENSOR":
                sock.sendto(mav.hil_actuator_controls_encode(msg.time_usec, controls, 1 | 128, 1).pack(mav), addr)


def ping_pong(port: int, exchanges: int, spin: bool = False) -> float:
    """Exchanges per second of HIL_SENSOR → HIL_ACTUATOR_CONTROLS with a child echo process
    (``spin``: both sides wait as the lockstep processes do, polling before they block)."""
    child = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--echo", str(port)]
                             + (["--spin"] if spin else []),
                             cwd=ROOT, env=_env(), stdout=subprocess.PIPE, text=True)
    try:
        if child.stdout.readline().strip() != "listening":
            raise RuntimeError("echo process did not start")
        mav = _codec(200)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setblocking(False)
        waiter = SpinWait(SPIN_BUDGET_S if spin else 0.0)
        dest = ("127.0.0.1", port)
        t0 = None
        for k in range(exchanges + 1):  # exchange 0 is a warm-up, not timed
            if k == 1:
                t0 = time.perf_counter()
            t_us = k * PERIOD_US
            datagram = mav.hil_sensor_encode(t_us, 0.01, -0.02, -9.81, 0.001, -0.002, 0.003, 0.21, 0.01, 0.43,
                                             955.0, 0.0, 488.0, 12.0, IMU_FIELDS_UPDATED, 0).pack(mav)
            sock.sendto(datagram, dest)
            answered = False
            while not answered:
                if not waiter.wait([sock.fileno()], 0.02):
                    sock.sendto(datagram, dest)  # lost: resend, as the SITL does
                    continue
                data, _ = sock.recvfrom(65536)
                answered = any(m.get_type() == "HIL_ACTUATOR_CONTROLS" and m.time_usec == t_us
                               for m in _decode(mav, data))
        wall = time.perf_counter() - t0
        sock.close()
        return exchanges / wall
    finally:
        child.terminate()
        child.wait()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=40.0,
                   help="simulated seconds per closed-loop run (default 40; the SITL prints wall time to 0.1 s)")
    p.add_argument("--exchanges", type=int, default=5000, help="ping-pong exchanges per repeat (default 5000)")
    p.add_argument("--repeats", type=int, default=5, help="repeats; medians are printed (default 5)")
    p.add_argument("--gcs", action="store_true",
                   help="also run the closed loop with a pymavlink ground station in a third process")
    p.add_argument("--block", action="store_true",
                   help="also fly the closed loop (and with --gcs, the GCS run) with both processes blocking in "
                        "select instead of spinning (--spin-us 0): spin against block on this machine")
    p.add_argument("--echo", type=int, default=None, metavar="PORT", help=argparse.SUPPRESS)
    p.add_argument("--gcs-client", type=int, default=None, metavar="PORT", help=argparse.SUPPRESS)
    p.add_argument("--spin", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.echo is not None:
        return echo(args.echo, args.spin)
    if args.gcs_client is not None:
        return gcs_client(args.gcs_client)
    loop_rates, gcs_rates, ping_rates, spin_rates, resends, parsed = [], [], [], [], 0, []
    block_rates, block_gcs_rates = [], []
    for _ in range(args.repeats):
        loop_instance, ping_instance, spin_instance = free_instances(3)
        steps, wall, n_resends, _ = closed_loop(loop_instance, args.duration)
        loop_rates.append(steps / wall)
        resends += n_resends
        if args.gcs:
            g_steps, g_wall, g_resends, n_parsed = closed_loop(free_instances(1)[0], args.duration, gcs=True)
            gcs_rates.append(g_steps / g_wall)
            resends += g_resends
            parsed.append(n_parsed)
            print(f"  repeat: with a ground station {gcs_rates[-1]:8.0f} steps/s ({n_parsed} messages parsed by it)",
                  file=sys.stderr)
        if args.block:
            b_steps, b_wall, b_resends, _ = closed_loop(free_instances(1)[0], args.duration, block=True)
            block_rates.append(b_steps / b_wall)
            resends += b_resends
            if args.gcs:
                b_steps, b_wall, b_resends, _ = closed_loop(free_instances(1)[0], args.duration, gcs=True, block=True)
                block_gcs_rates.append(b_steps / b_wall)
                resends += b_resends
            with_gcs = f", blocking with a ground station {block_gcs_rates[-1]:8.0f}" if args.gcs else ""
            print(f"  repeat: blocking {block_rates[-1]:8.0f} steps/s{with_gcs}", file=sys.stderr)
        ping_rates.append(ping_pong(Ports(ping_instance).sim, args.exchanges))
        spin_rates.append(ping_pong(Ports(spin_instance).sim, args.exchanges, spin=True))
        print(f"  repeat: closed loop {steps / wall:8.0f} steps/s ({steps} steps, {wall:.2f} s wall, "
              f"{n_resends} resends); ping-pong {ping_rates[-1]:8.0f} exchanges/s, spinning {spin_rates[-1]:8.0f}",
              file=sys.stderr)
    loop_med, ping_med, spin_med = (statistics.median(r) for r in (loop_rates, ping_rates, spin_rates))
    print(f"lockstep steps/s (median of {args.repeats}):")
    print(f"  closed loop (sitl + autopilot) {loop_med:8.0f}   real-time factor {loop_med / LOCKSTEP_RATE_HZ:6.1f}x"
          f"   {1e6 / loop_med:7.0f} us per step   ({resends} resends in all)")
    print(f"  bare pymavlink ping-pong       {ping_med:8.0f}   real-time factor {ping_med / LOCKSTEP_RATE_HZ:6.1f}x"
          f"   {1e6 / ping_med:7.0f} us per step")
    print(f"  ratio closed loop / ping-pong  {loop_med / ping_med:8.2f}   (the target: >= 0.5)")
    if gcs_rates:
        g_med = statistics.median(gcs_rates)
        print(f"  closed loop, a ground station connected {g_med:8.0f}   real-time factor "
              f"{g_med / LOCKSTEP_RATE_HZ:6.1f}x   {1e6 / g_med:7.0f} us per step   (it parsed a median of "
              f"{statistics.median(parsed):.0f} messages)")
        print(f"  ratio with a ground station / ping-pong {g_med / ping_med:5.2f}   (the target: >= 0.4)")
    for label, rates, spun in (("closed loop, blocking (--spin-us 0)", block_rates, loop_med),
                               ("with a ground station, blocking", block_gcs_rates,
                                statistics.median(gcs_rates) if gcs_rates else None)):
        if rates and spun is not None:
            b_med = statistics.median(rates)
            print(f"  {label} {b_med:8.0f}   {1e6 / b_med:7.0f} us per step   "
                  f"ratio to ping-pong {b_med / ping_med:5.2f}   spinning / blocking {spun / b_med:5.2f}")
    print(f"  for reference, the ping-pong waiting as the lockstep processes do (spin, then block):\n"
          f"  spinning pymavlink ping-pong   {spin_med:8.0f}   real-time factor {spin_med / LOCKSTEP_RATE_HZ:6.1f}x"
          f"   {1e6 / spin_med:7.0f} us per step   ratio closed loop / it {loop_med / spin_med:5.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
