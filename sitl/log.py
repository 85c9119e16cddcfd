"""Truth-and-command log of a SITL run, one row per lockstep tick.

``.csv`` (text, floats written with 17 significant digits so a file
compares bit-exactly) or ``.npz`` (numpy arrays by column name). Columns:
``time_s``, truth ``x_m y_m z_m`` (NED), ``vx_m_s vy_m_s vz_m_s``,
``qw qx qy qz`` (q_ned_frd), ``roll_rad pitch_rad yaw_rad``,
``p_rad_s q_rad_s r_rad_s`` (FRD), ``omega1_rad_s``… (rotor speeds),
``cmd1``… (motor commands in [0, 1] applied over the next tick), ``armed``,
``on_ground``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mav6.quat import quat_to_euler


def log_columns(n_rotors: int) -> list[str]:
    return (["time_s", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "qw", "qx", "qy", "qz",
             "roll_rad", "pitch_rad", "yaw_rad", "p_rad_s", "q_rad_s", "r_rad_s"]
            + [f"omega{i + 1}_rad_s" for i in range(n_rotors)]
            + [f"cmd{i + 1}" for i in range(n_rotors)] + ["armed", "on_ground"])


class TruthLog:
    def __init__(self, path: str | Path, n_rotors: int) -> None:
        self.path = Path(path)
        if self.path.suffix not in (".csv", ".npz"):
            raise ValueError(f"--log {path}: the file must end in .csv or .npz")
        self.columns = log_columns(n_rotors)
        # one %-format per row: the same bytes as formatting each value with .17g, twice as fast
        self._row_fmt = ",".join(["%.17g"] * len(self.columns)) + "\n"
        self._rows: list[np.ndarray] = []
        self._fh = None
        if self.path.suffix == ".csv":
            self._fh = open(self.path, "w")  # noqa: SIM115 - kept open for the run
            self._fh.write(",".join(self.columns) + "\n")

    def record(self, time_us: int, x: np.ndarray, motor_cmd: np.ndarray, armed: bool, on_ground: bool) -> None:
        """One row from the packed state of vehicle 0 (see :mod:`sitl.dynamics`)."""
        euler = quat_to_euler(x[6:10])
        row = np.concatenate(((time_us * 1e-6,), x[0:10], euler, x[10:], motor_cmd, (float(armed), float(on_ground))))
        self._rows.append(row)
        if self._fh is not None and len(self._rows) >= 500:
            self._flush_csv()

    def _flush_csv(self) -> None:
        assert self._fh is not None
        self._fh.write("".join(self._row_fmt % tuple(r.tolist()) for r in self._rows))
        self._rows.clear()

    def close(self) -> None:
        if self._fh is not None:
            self._flush_csv()
            self._fh.close()
            self._fh = None
        elif self.path.suffix == ".npz":
            data = np.array(self._rows).reshape(-1, len(self.columns))
            np.savez(self.path, **{c: data[:, i] for i, c in enumerate(self.columns)})


def read_log(path: str | Path) -> dict[str, np.ndarray]:
    """A log back as column name → array."""
    p = Path(path)
    if p.suffix == ".npz":
        with np.load(p) as z:
            return {k: z[k] for k in z.files}
    data = np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2)
    names = p.open().readline().strip().split(",")
    return {c: data[:, i] for i, c in enumerate(names)}
