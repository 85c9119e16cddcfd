"""The autopilot's own log: estimate, setpoint, phase and commands at every tick.

CSV with 17 significant digits. Beside the SITL's truth log (same
``time_s`` column, simulated time) it shows estimation error and what the
law was asked to do. Columns are listed in :data:`COLUMNS`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

COLUMNS = ["time_s", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "roll_rad", "pitch_rad", "yaw_rad",
           "sp_x_m", "sp_y_m", "sp_z_m", "sp_yaw_rad", "phase", "axmode", "armed", "flying", "thrust_n",
           "attitude_ok", "position_ok"]


class FlightLog:
    def __init__(self, path: str | Path, n_rotors: int) -> None:
        self.path = Path(path)
        self.columns = COLUMNS + [f"cmd{i + 1}" for i in range(n_rotors)]
        self._fh = open(self.path, "w")  # noqa: SIM115 - open for the whole run
        self._fh.write(",".join(self.columns) + "\n")
        self._rows: list[str] = []
        self._row_fmt = ",".join(["%.17g"] * len(self.columns))

    def record(self, time_us: int, est, sp, phase: int, armed: bool, flying: bool, thrust_n: float,
               motor_cmd: np.ndarray, axmode: int = 0) -> None:
        vals = np.concatenate((
            (time_us * 1e-6,), est.pos_ned_m[0], est.vel_ned_m_s[0], est.euler_rad[0], sp.pos_ned_m[0],
            sp.yaw_rad[:1], (phase, axmode, float(armed), float(flying), thrust_n, float(est.attitude_ok[0]),
                             float(est.position_ok[0])), motor_cmd))
        self._rows.append(self._row_fmt % tuple(vals.tolist()))  # as .17g each, in one format
        if len(self._rows) >= 500:
            self.flush()

    def flush(self) -> None:
        if self._rows:
            self._fh.write("\n".join(self._rows) + "\n")
            self._rows.clear()
            self._fh.flush()

    def close(self) -> None:
        self.flush()
        self._fh.close()
