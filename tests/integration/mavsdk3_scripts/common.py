"""What the MAVSDK 3.x scripts share (each runs as a script, so this folder is on its sys.path)."""

from mavsdk import System

R = 6_371_000.0  # Earth radius for small north/east offsets in degrees, m


async def first(gen, cond):
    """The first item of a MAVSDK stream that satisfies ``cond``."""
    async for v in gen:
        if cond(v):
            return v


async def connected(a) -> System:
    """A System on its own mavsdk_server (``--grpc-port``), connected to the vehicle on ``--udp-port``."""
    drone = System(port=a.grpc_port)
    await drone.connect(system_address=f"udpin://0.0.0.0:{a.udp_port}")
    await first(drone.core.connection_state(), lambda s: s.is_connected)
    return drone


async def armable(tel) -> None:
    """Until the vehicle has a global position and home, and may be armed."""
    await first(tel.health(), lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable)
