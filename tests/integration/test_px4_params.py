"""PX4 parameter compatibility and "saved when echoed" (issue 18), against the real autopilot over UDP.

The autopilot runs alone (no SITL): parameters are served from the first
moment, as PX4's are, and a set must be on disk by the time it is echoed.

* pymavlink: a set echoed then SIGTERM at once leaves the value in the file;
  PX4's values are taken (NAV_RCL_ACT = 2, PX4's default), a value of PX4's
  range this vehicle cannot honour is refused with a STATUSTEXT naming the
  parameter and why, and the PARAM_VALUE echo (old value) still comes at once.
* MAVSDK 4.x and 3.x: a PX4 parameter file uploaded whole, line by line as a
  user's script does; what is honoured lands, the rest is refused with reason.
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import struct
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from autopilot.params import ParamRegistry  # noqa: E402
from autopilot.registry import ALL_PARAMS  # noqa: E402
from mav6.link.ports import Ports  # noqa: E402
from tests.integration.mavsdk3 import run_mavsdk3  # noqa: E402
from tests.support import ROOT, free_instance, start, stop  # noqa: E402

M = mavutil.mavlink
PX4_FILE = ROOT / "tests" / "data" / "px4_hexa_coax.params"
# In that file: what this vehicle cannot honour (PX4's RC_MAP_* default 0: our sticks are on fixed
# channels) and what it does not declare (PX4's rate-controller gains: ignored, as PX4 ignores a set of
# an unknown name).
REFUSED = {"RC_MAP_ROLL", "RC_MAP_PITCH"}
UNKNOWN = {"MC_ROLL_P", "MC_PITCH_P"}


def px4_file_rows() -> list[tuple[str, float, int]]:
    rows = []
    for line in PX4_FILE.read_text().splitlines():
        f = line.split("\t")
        if not line.startswith("#") and len(f) >= 5:
            rows.append((f[2], float(f[3]), int(f[4])))
    return rows


def saved_values(path: Path) -> dict[str, float]:
    reg = ParamRegistry(ALL_PARAMS)
    reg.load(path)
    return reg.values()


class Alone:
    """``python -m autopilot`` with no SITL, a pymavlink ground station on its GCS port."""

    def __init__(self, tmp_path: Path, connect: bool = True) -> None:
        self.instance = free_instance()
        self.ports = Ports(self.instance)
        self.params_file = tmp_path / "params.txt"
        self.proc = start("autopilot", "-i", str(self.instance), "--params", str(self.params_file))
        self.master = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.ports.gcs_remote}", source_system=255,
                                                 source_component=190) if connect else None

    def wait(self, type_: str, cond=lambda m: True, timeout_s: float = 30.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.master.recv_match(blocking=True, timeout=0.1)
            if m is not None and m.get_type() == type_ and m.get_srcComponent() == 1 and cond(m):
                return m
            assert self.proc.poll() is None, "the autopilot stopped"
        raise AssertionError(f"no {type_} within {timeout_s} s")

    def set(self, name: str, value: float, int32: bool = False) -> tuple[float, list[str]]:
        """PARAM_SET; (the echoed value, the STATUSTEXTs that came before the echo)."""
        sysid = self.wait("HEARTBEAT").get_srcSystem()
        wire = struct.unpack("<f", struct.pack("<i", int(value)))[0] if int32 else float(value)
        self.master.mav.param_set_send(sysid, 1, name.encode(), wire,
                                       M.MAV_PARAM_TYPE_INT32 if int32 else M.MAV_PARAM_TYPE_REAL32)
        texts: list[str] = []

        def echo(m) -> bool:
            if m.get_type() == "STATUSTEXT":
                texts.append(m.text)
            return m.get_type() == "PARAM_VALUE" and m.param_id == name

        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            m = self.master.recv_match(type=["PARAM_VALUE", "STATUSTEXT"], blocking=True, timeout=0.1)
            if m is not None and echo(m):
                v = m.param_value
                return (struct.unpack("<i", struct.pack("<f", v))[0] if int32 else v), texts
        raise AssertionError(f"no PARAM_VALUE echo of {name}")

    def close(self) -> str:
        if self.master is not None:
            self.master.close()
        return stop(self.proc)[1]


def test_set_saved_when_echoed_then_sigterm_without_sitl(tmp_path):
    ap = Alone(tmp_path)
    try:
        # PX4's values, PX4's behaviour
        assert ap.set("NAV_RCL_ACT", 2, int32=True) == (2, [])
        assert ap.set("COM_OBL_RC_ACT", 0, int32=True)[0] == 0
        assert ap.set("SYS_VEHICLE_RESP", -1.0)[0] == -1.0  # a float in PX4, so here
        # a value of PX4's range this vehicle cannot honour: refused with the reason, echo at once
        value, texts = ap.set("SYS_AUTOSTART", 4001, int32=True)
        assert value == 11001
        assert any("SYS_AUTOSTART=4001 cannot be honoured" in t for t in texts), texts
        value, texts = ap.set("NAV_RCL_ACT", 4, int32=True)
        assert value == 2 and any(t.startswith("NAV_RCL_ACT=4") for t in texts), texts
        # saved when echoed: SIGTERM the moment the echo arrives
        assert ap.set("MPC_XY_CRUISE", 4.25)[0] == 4.25
        ap.proc.send_signal(signal.SIGTERM)
        ap.proc.wait(10.0)
    finally:
        err = ap.close()
    assert "Traceback" not in err
    saved = saved_values(ap.params_file)
    assert saved["MPC_XY_CRUISE"] == 4.25 and saved["NAV_RCL_ACT"] == 2 and saved["COM_OBL_RC_ACT"] == 0
    assert saved["SYS_AUTOSTART"] == 11001


def _judge_upload(results: dict[str, str], saved: dict[str, float]) -> None:
    rows = px4_file_rows()
    for name, value, _ in rows:
        if name in REFUSED or name in UNKNOWN:
            assert results[name] != "ok", f"{name} = {value:g} should have been refused"
            continue
        assert results[name] == "ok", f"{name} = {value:g}: {results[name]}"
        assert math.isclose(saved[name], value, rel_tol=1e-6), (name, saved[name], value)
    assert saved["RC_MAP_ROLL"] == 1 and "MC_ROLL_P" not in saved


def test_px4_file_uploaded_whole_mavsdk4(tmp_path):
    ap = Alone(tmp_path, connect=False)
    results: dict[str, str] = {}

    async def main():
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as m:
            await m.add_any_connection(f"udpin://0.0.0.0:{ap.ports.api_remote}")
            system = await m.first_autopilot(30.0)
            assert system is not None
            par = ParamAsync(system)
            for name, value, ptype in px4_file_rows():
                try:
                    if ptype == M.MAV_PARAM_TYPE_INT32:
                        await par.set_param_int(name, int(value))
                    else:
                        await par.set_param_float(name, value)
                    results[name] = "ok"
                except Exception as e:  # MAVSDK's own error for a refused set: judged below
                    results[name] = f"{type(e).__name__}: {e}"
            results["_read_NAV_RCL_ACT"] = str(await par.get_param_int("NAV_RCL_ACT"))

    try:
        asyncio.run(asyncio.wait_for(main(), 120.0))
    finally:
        err = ap.close()
    assert "Traceback" not in err
    assert results["_read_NAV_RCL_ACT"] == "2"
    _judge_upload(results, saved_values(ap.params_file))


def test_px4_file_uploaded_whole_mavsdk3(tmp_path):
    ap = Alone(tmp_path, connect=False)
    try:
        out = run_mavsdk3("params_upload.py", "--udp-port", str(ap.ports.api_remote), "--file", str(PX4_FILE))
    finally:
        err = ap.close()
    assert "Traceback" not in err
    assert out["NAV_RCL_ACT"] == 2
    print({k: v for k, v in out['set'].items() if v != 'ok'})
    _judge_upload(out["set"], saved_values(ap.params_file))
