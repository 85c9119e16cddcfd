"""Default UDP ports and the ``-i N`` instance offset (PROTOCOL.md, "Ports").

Instance N adds N to every port, as PX4's multi-vehicle SITL does, so N
vehicles run side by side on one host.
"""

from __future__ import annotations

from dataclasses import dataclass

SIM_PORT = 4560  # autopilot listens; the SITL sends here
GCS_LOCAL_PORT = 18570  # autopilot sends from here ...
GCS_REMOTE_PORT = 14550  # ... to QGroundControl here
API_LOCAL_PORT = 14580  # autopilot sends from here ...
API_REMOTE_PORT = 14540  # ... to MAVSDK here
TRUTH_PORT = 19600  # the SITL offers its truth side stream here (sitl/truth_stream.py), to viewers that ask

SYSTEM_ID = 1
AUTOPILOT_COMPONENT_ID = 1
SITL_COMPONENT_ID = 200


@dataclass(frozen=True)
class Ports:
    """Every port of one vehicle instance."""

    instance: int = 0

    @property
    def sim(self) -> int:
        return SIM_PORT + self.instance

    @property
    def gcs_local(self) -> int:
        return GCS_LOCAL_PORT + self.instance

    @property
    def gcs_remote(self) -> int:
        return GCS_REMOTE_PORT + self.instance

    @property
    def api_local(self) -> int:
        return API_LOCAL_PORT + self.instance

    @property
    def api_remote(self) -> int:
        return API_REMOTE_PORT + self.instance

    @property
    def truth(self) -> int:
        return TRUTH_PORT + self.instance

    def all(self) -> tuple[int, ...]:
        return (self.sim, self.gcs_local, self.gcs_remote, self.api_local, self.api_remote, self.truth)

    def free(self, host: str = "127.0.0.1") -> bool:
        """True when every port of this instance can be bound on ``host`` now."""
        return all(udp_port_free(p, host) for p in self.all())


def udp_port_free(port: int, host: str = "127.0.0.1") -> bool:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True
