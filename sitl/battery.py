"""Battery: charge counting, open-circuit voltage, and sag with current.

Current is the avionics draw plus each motor's share, which grows with the
cube of its command (shaft power ∝ ω³ for a fixed propeller). Terminal
voltage = cells · (linear open-circuit curve of the state of charge) − R·I.
A cell fault (``sag_v``) lowers the open-circuit voltage, as a damaged cell.
"""

from __future__ import annotations

import numba
import numpy as np

from mav6.vehicle import BatterySpec


@numba.njit(cache=True)
def _battery_kernel(motor_cmd, dt_s, consumed_in, sag_v, avionics_a, motor_max_a, capacity_mah, cells,
                    cell_empty_v, cell_span_v, resistance_ohm, current_out, consumed_out, voltage_out):
    """The arithmetic of :meth:`Battery.step` per vehicle.

    Each command's cube is ``c * c * c`` here, compiled (it was numpy's ``cmd ** 3``, a libm or SIMD
    ``pow`` that rounds once, and costs a fifth of this step's time at N = 500 in numpy): the current may
    differ from that older code in its last bit, never from one run or machine to another.
    """
    for v in range(motor_cmd.shape[0]):
        cube_sum = 0.0
        for i in range(motor_cmd.shape[1]):
            c = motor_cmd[v, i]
            cube_sum += c * c * c
        current = avionics_a + motor_max_a * cube_sum
        consumed = consumed_in[v] + current * dt_s / 3.6
        remaining = 1.0 - consumed / capacity_mah
        if remaining < 0.0:  # np.clip(…, 0, 1)
            remaining = 0.0
        elif remaining > 1.0:
            remaining = 1.0
        volts = cells * (cell_empty_v + cell_span_v * remaining) - sag_v[v] - resistance_ohm * current
        if not volts > 0.0 and volts == volts:  # np.maximum(…, 0): NaN stays NaN, −0.0 becomes +0.0
            volts = 0.0
        current_out[v] = current
        consumed_out[v] = consumed
        voltage_out[v] = volts


class Battery:
    def __init__(self, spec: BatterySpec, n: int) -> None:
        self.spec = spec
        self.consumed_mah = np.zeros(n)
        self.current_a = np.full(n, spec.avionics_current_a)
        self.voltage_v = np.full(n, spec.cells * spec.cell_full_v)
        self.sag_v = np.zeros(n)  # fault: open-circuit voltage lost by a bad cell

    @property
    def remaining(self) -> np.ndarray:
        """State of charge in [0, 1]."""
        return np.clip(1.0 - self.consumed_mah / self.spec.capacity_mah, 0.0, 1.0)

    def step(self, motor_cmd: np.ndarray, dt_s: float) -> None:
        """Draw ``motor_cmd`` (N, n) for ``dt_s``: new current, charge and voltage arrays."""
        s = self.spec
        cmd = np.ascontiguousarray(motor_cmd, dtype=np.float64)
        n = cmd.shape[0]
        current, consumed, voltage = np.empty(n), np.empty(n), np.empty(n)
        _battery_kernel(cmd, dt_s, self.consumed_mah, self.sag_v, s.avionics_current_a, s.motor_current_max_a,
                        s.capacity_mah, s.cells, s.cell_empty_v, s.cell_full_v - s.cell_empty_v,
                        s.internal_resistance_ohm, current, consumed, voltage)
        self.current_a, self.consumed_mah, self.voltage_v = current, consumed, voltage
