"""MAVSDK 3.x: upload a PX4 parameter file whole, as a user's script does (set_param_int / _float per line)."""

import argparse
import asyncio
import json

from mavsdk import System


def read_px4_file(path):
    rows = []
    for line in open(path):
        f = line.strip().split("\t")
        if line.startswith("#") or len(f) < 5:
            continue
        rows.append((f[2], float(f[3]), int(f[4])))
    return rows


async def main(a):
    drone = System(port=a.grpc_port)
    await drone.connect(system_address=f"udpin://0.0.0.0:{a.udp_port}")
    async for state in drone.core.connection_state():
        if state.is_connected:
            break
    out = {}
    for name, value, ptype in read_px4_file(a.file):
        try:
            if ptype == 6:
                await drone.param.set_param_int(name, int(value))
            else:
                await drone.param.set_param_float(name, value)
            out[name] = "ok"
        except Exception as e:  # the script reports what MAVSDK said, the test judges it
            out[name] = f"{type(e).__name__}: {e}"
    print(json.dumps({"set": out, "NAV_RCL_ACT": await drone.param.get_param_int("NAV_RCL_ACT")}))


p = argparse.ArgumentParser()
p.add_argument("--grpc-port", type=int, required=True)
p.add_argument("--udp-port", type=int, required=True)
p.add_argument("--file", required=True)
asyncio.run(asyncio.wait_for(main(p.parse_args()), 120))
