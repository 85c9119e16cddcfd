"""A first start on an empty numba cache: the vehicle is seen at once and says why it is not ready.

The autopilot runs here with ``NUMBA_CACHE_DIR`` pointing at an empty folder,
as on a fresh clone, so it really compiles its kernels (``mav6.kernels``).
"""

from __future__ import annotations

from pymavlink import mavutil

from mav6.link.ports import Ports
from tests.support import free_instance, start, stop

M = mavutil.mavlink


def test_cold_autopilot_heartbeats_while_compiling_then_flies_ready(tmp_path):
    n = free_instance()
    ports = Ports(n)
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports.gcs_remote}", source_system=255)
    ap = start("autopilot", "-i", str(n), env={"NUMBA_CACHE_DIR": str(tmp_path / "numba")})
    try:
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=30)
        assert hb is not None and hb.autopilot == M.MAV_AUTOPILOT_PX4
        texts = []
        while not any(t.startswith("Flight kernels ready") for t in texts):
            m = gcs.recv_match(type="STATUSTEXT", blocking=True, timeout=120)
            assert m is not None, f"no 'Flight kernels ready' after {texts}"
            texts.append(m.text)
        not_ready = [t for t in texts if t.startswith("Not ready: compiling flight kernels")]
        assert not_ready, texts  # said while compiling, before ready
        # parameters are served while the kernels compile, and after
        gcs.mav.param_request_read_send(hb.get_srcSystem(), 1, b"MPC_XY_CRUISE", -1)
        assert gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=10) is not None
    finally:
        _, err = stop(ap)
        gcs.close()
    assert "compiling flight kernels, first start only" in err
    assert "flight kernels ready" in err and "listening for the SITL" in err
