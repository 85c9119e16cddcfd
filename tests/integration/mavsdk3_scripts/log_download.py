"""MAVSDK 3.x: list the vehicle's logs and download the newest (the test parses it with pyulog)."""

import argparse
import asyncio
import json

from mavsdk import System


async def main(a):
    drone = System(port=a.grpc_port)
    await drone.connect(system_address=f"udpin://0.0.0.0:{a.udp_port}")
    async for s in drone.core.connection_state():
        if s.is_connected:
            break
    entries = await drone.log_files.get_entries()
    last = entries[-1]
    async for _ in drone.log_files.download_log_file(last, a.out):
        pass
    print(json.dumps({"ids": [e.id for e in entries], "size": last.size_bytes}))


p = argparse.ArgumentParser()
p.add_argument("--grpc-port", type=int, required=True)
p.add_argument("--udp-port", type=int, required=True)
p.add_argument("--out", required=True)
asyncio.run(asyncio.wait_for(main(p.parse_args()), 120))
