"""Battery: charge counting, open-circuit voltage, and sag with current.

Current is the avionics draw plus each motor's share, which grows with the
cube of its command (shaft power ∝ ω³ for a fixed propeller). Terminal
voltage = cells · (linear open-circuit curve of the state of charge) − R·I.
A cell fault (``sag_v``) lowers the open-circuit voltage, as a damaged cell.
"""

from __future__ import annotations

import numpy as np

from mav6.vehicle import BatterySpec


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
        s = self.spec
        self.current_a = s.avionics_current_a + s.motor_current_max_a * np.sum(motor_cmd**3, axis=1)
        self.consumed_mah = self.consumed_mah + self.current_a * dt_s / 3.6
        ocv_cell = s.cell_empty_v + (s.cell_full_v - s.cell_empty_v) * self.remaining
        self.voltage_v = np.maximum(
            s.cells * ocv_cell - self.sag_v - s.internal_resistance_ohm * self.current_a, 0.0)
