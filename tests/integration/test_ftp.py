"""MAVLink FTP from MAVSDK's Ftp plugin (its C++ client), 4.x and 3.x, against the real stack: the
vehicle's file system is empty and read-only (autopilot.gcs.ftp_protocol), and every request is
answered at once with what PX4 would say of a path it does not have. (MAVProxy's FTP: test_mavproxy.py.)"""

from __future__ import annotations

from mavsdk.asyncio.plugins.ftp import FtpAsync, FtpError

from tests.integration.harness import Stack
from tests.integration.mavsdk3 import run_mavsdk3
from tests.integration.mavsdk4 import fly_mavsdk4


async def _ftp_session(system) -> dict:
    ftp = FtpAsync(system)
    out: dict = {}
    listing = await ftp.list_directory("/")
    out["list"] = list(listing.entries)
    for name, call in (("download", lambda: _drain(ftp.download("/fs/microsd/log.ulg", "/tmp", False))),
                       ("remove", lambda: ftp.remove_file("/fs/microsd/log.ulg")),
                       ("mkdir", lambda: ftp.create_directory("/new"))):
        try:
            await call()
            out[name] = "accepted"
        except FtpError as e:
            out[name] = e.result.name
    return out


async def _drain(stream) -> None:
    async for _ in stream:
        pass


def test_mavsdk_ftp_sees_an_empty_read_only_file_system(tmp_path):
    stack = Stack(tmp_path, logs=False, duration_s=120.0, connect=False, speed="1")
    out = fly_mavsdk4(stack, _ftp_session, timeout_s=60.0)
    print(f"\nMAVSDK FTP: {out}")
    assert out["list"] == []
    assert out["download"] == "FILE_DOES_NOT_EXIST"
    assert out["remove"] == "FILE_DOES_NOT_EXIST"
    assert out["mkdir"] == "FILE_PROTECTED"


def test_mavsdk3_ftp_sees_an_empty_read_only_file_system(tmp_path):
    stack = Stack(tmp_path, logs=False, duration_s=120.0, connect=False, speed="1")
    try:
        out = run_mavsdk3("ftp_browse.py", "--udp-port", str(stack.ports.api_remote), "--out", str(tmp_path),
                          timeout_s=90.0)
    finally:
        _, err = stack.close()
    print(f"\nMAVSDK 3.x FTP: {out}")
    assert "Traceback" not in err, err[-3000:]
    assert out["list"] == [[], []]
    assert out["download"].endswith("FILE_DOES_NOT_EXIST")
    assert out["remove"].endswith("FILE_DOES_NOT_EXIST")
    assert out["mkdir"].endswith("FILE_PROTECTED")
