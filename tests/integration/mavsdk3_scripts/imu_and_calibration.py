"""MAVSDK 3.x: IMU at a requested rate, then a gyro calibration, as a user's script does."""

import argparse
import asyncio
import json
import time

from mavsdk import System


async def main(a):
    drone = System(port=a.grpc_port)
    await drone.connect(system_address=f"udpin://0.0.0.0:{a.udp_port}")
    async for state in drone.core.connection_state():
        if state.is_connected:
            break
    await drone.telemetry.set_rate_imu(a.rate)
    n, t0, acc_z, temp = 0, None, [], []
    async for imu in drone.telemetry.imu():
        now = time.monotonic()
        if t0 is None:
            t0 = now
            continue
        n += 1
        acc_z.append(imu.acceleration_frd.down_m_s2)
        temp.append(imu.temperature_degc)
        if now - t0 >= a.seconds:
            break
    rate = n / (time.monotonic() - t0)
    progress = []
    async for p in drone.calibration.calibrate_gyro():
        progress.append([p.has_progress, p.progress, p.has_status_text, p.status_text])
    print(json.dumps({"rate_hz": rate, "acc_z": sum(acc_z) / len(acc_z), "temp_c": temp[-1],
                      "calibration": progress}))


p = argparse.ArgumentParser()
p.add_argument("--grpc-port", type=int, required=True)
p.add_argument("--udp-port", type=int, required=True)
p.add_argument("--rate", type=float, required=True)
p.add_argument("--seconds", type=float, required=True)
asyncio.run(asyncio.wait_for(main(p.parse_args()), 120))
