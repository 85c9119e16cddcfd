"""Bad input on every socket of a flying stack changes nothing (issue 7, "Faults and failsafes").

Two scripted flights (``--goto 15,20,30``, SITL ``--seed 5 --speed 2
--duration 40``) run side by side. While one flies, a thread sends a fixed,
seeded set of datagrams (tests/fuzz_inputs.py: garbage, oversized up to
64 KiB, truncated, wrong CRC, unknown ids, valid frames of the wrong type
or with absurd values) to each of the four sockets: the autopilot's
simulator port (4560+N), the SITL's own socket (``--port``), the
ground-station port (18570+N) and the API port (14580+N). Both processes
must keep running and exit cleanly, and the SITL's truth log must equal
the undisturbed flight's bit for bit: lockstep makes the flight a function
of the seed and of what the autopilot accepted, so any accepted bad input
would show.
"""

from __future__ import annotations

import socket
import subprocess
import threading
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.registry import build_registry
from mav6.link.mavlink_io import new_codec, parse_datagram
from sitl.log import read_log
from tests.fuzz_inputs import Fuzzer, any_message, harmless_gcs_message
from tests.integration.harness import Stack

SEED = 5
DATAGRAMS_PER_PORT = 2000
# Paced at 2x: the fuzzing takes ~11 s of wall time and must end while the vehicle still flies
# (flat out the 40 s flight takes ~3 s). Pacing changes nothing of the flight (lockstep).
FLIGHT = dict(autopilot_args=("--goto", "15,20,30"), duration_s=40.0, connect=False, speed="2")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FuzzThread(threading.Thread):
    """Waits until the SITL and the autopilot are in lockstep, then fuzzes every port."""

    def __init__(self, stack: Stack, sitl_port: int) -> None:
        super().__init__(daemon=True)
        self.stack = stack
        p = stack.ports
        gcs = harmless_gcs_message(list(build_registry()))
        self.targets = [  # (name, address, fuzzer)
            ("autopilot sim", ("127.0.0.1", p.sim), Fuzzer(SEED, any_message)),
            ("sitl", ("127.0.0.1", sitl_port), Fuzzer(SEED + 1, any_message)),
            ("gcs", ("127.0.0.1", p.gcs_local), Fuzzer(SEED + 2, gcs)),
            ("api", ("127.0.0.1", p.api_local), Fuzzer(SEED + 3, gcs)),
        ]
        self.socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in self.targets]
        for s in self.socks:
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
        self.sent = [0] * len(self.targets)
        self.replies: list = []  # what the autopilot answered the fuzzers on its ground-station ports
        self.connected = False
        self.finished_while_flying = False

    def run(self) -> None:
        for line in self.stack.sitl.stderr:  # "sitl: autopilot connected at t = ..." once in lockstep
            if "autopilot connected" in line:
                self.connected = True
                break
        if not self.connected:
            return
        time.sleep(1.0)  # let the flight get going: --goto arms a few simulated seconds in
        codec = new_codec(255, 190)
        for i in range(DATAGRAMS_PER_PORT):
            for k, ((_, addr, fz), sock) in enumerate(zip(self.targets, self.socks, strict=True)):
                try:
                    sock.sendto(fz.datagram(), addr)
                    self.sent[k] += 1
                except OSError:  # buffer full, or ICMP unreachable from an earlier datagram
                    pass
            if i % 10 == 0:
                time.sleep(0.05)
                for sock in self.socks[2:]:
                    self._drain(sock, codec)
        self.finished_while_flying = self.stack.sitl.poll() is None
        for sock in self.socks[2:]:
            self._drain(sock, codec)

    def _drain(self, sock: socket.socket, codec) -> None:
        while True:
            try:
                data = sock.recv(65536)
            except OSError:
                return
            self.replies += parse_datagram(codec, data)

    def close(self) -> None:
        for s in self.socks:
            s.close()


def test_fuzz_on_every_socket_leaves_the_flight_bit_identical(tmp_path):
    t0 = time.monotonic()
    clean_dir, fuzz_dir = tmp_path / "clean", tmp_path / "fuzzed"
    clean_dir.mkdir()
    fuzz_dir.mkdir()
    sitl_port = free_udp_port()
    clean = Stack(clean_dir, sitl_args=("--seed", str(SEED)), **FLIGHT)
    fuzzed = Stack(fuzz_dir, sitl_args=("--seed", str(SEED), "--port", str(sitl_port)), **FLIGHT)
    fuzz = FuzzThread(fuzzed, sitl_port)
    fuzz.start()
    errors, stalled, died = {}, [], []
    try:
        for name, stack in (("clean", clean), ("fuzzed", fuzzed)):
            try:
                stack.sitl.wait(timeout=180)  # a hijacked autopilot stalls the lockstep: this times out
            except subprocess.TimeoutExpired:
                stalled.append(name)
            if stack.autopilot.poll() is not None:
                died.append(name)
        fuzz.join(timeout=30)
    finally:
        for name, stack in (("clean", clean), ("fuzzed", fuzzed)):
            errors[name] = stack.close()
        fuzz.close()
    assert not stalled and not died, f"stalled: {stalled}, autopilot stopped: {died}; stderr: {errors}"
    for name, stack in (("clean", clean), ("fuzzed", fuzzed)):
        sitl_err, ap_err = errors[name]
        assert stack.sitl.returncode == 0, sitl_err
        assert stack.autopilot.returncode == 0, ap_err
        assert "Traceback" not in sitl_err + ap_err and "error handling" not in ap_err, (sitl_err, ap_err)

    assert fuzz.connected and fuzz.sent == [DATAGRAMS_PER_PORT] * 4, fuzz.sent
    assert fuzz.finished_while_flying, "the fuzzing must happen while the vehicle flies"
    # the fuzz reached the ground-station handlers: unsupported commands were answered
    acks = [m for m in fuzz.replies if m.get_type() == "COMMAND_ACK"]
    assert any(m.result == mavlink.MAV_RESULT_UNSUPPORTED for m in acks)

    truth = read_log(clean.truth_log)
    assert len(truth["time_s"]) == 10000 and -truth["z_m"].min() > 25.0  # it flew, up to ~30 m
    assert np.all(np.diff(truth["time_s"]) > 0)
    assert fuzzed.truth_log.read_bytes() == clean.truth_log.read_bytes()
    print(f"fuzz test: {sum(fuzz.sent)} datagrams, {dict(fuzz.targets[2][2].counts)} on gcs, "
          f"{time.monotonic() - t0:.0f} s wall")
