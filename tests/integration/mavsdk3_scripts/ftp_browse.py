"""MAVSDK 3.x: browse the vehicle's files over MAVLink FTP as a user's script does (list, download, remove,
make a directory); prints what each call returned or the FtpResult it failed with."""

import argparse
import asyncio
import json

from common import connected
from mavsdk.ftp import FtpError


async def main(a):
    drone = await connected(a)
    out = {}
    listing = await drone.ftp.list_directory("/")
    out["list"] = [list(listing.dirs), list(listing.files)]

    async def download():
        async for _ in drone.ftp.download("/fs/microsd/log.ulg", a.out, False):
            pass

    for name, call in (("download", download), ("remove", lambda: drone.ftp.remove_file("/fs/microsd/log.ulg")),
                       ("mkdir", lambda: drone.ftp.create_directory("/new"))):
        try:
            await call()
            out[name] = "accepted"
        except FtpError as e:
            out[name] = str(e).split(":", 1)[0]  # "<FtpResult.Result>: '<text>'; ..."
    print(json.dumps(out))


p = argparse.ArgumentParser()
p.add_argument("--grpc-port", type=int, required=True)
p.add_argument("--udp-port", type=int, required=True)
p.add_argument("--out", required=True)
asyncio.run(asyncio.wait_for(main(p.parse_args()), 60))
