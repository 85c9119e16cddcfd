"""Environment: wind (steady + turbulence).

Gravity and the ground contact are in :mod:`sitl.dynamics`; the ISA atmosphere and the Earth
magnetic field are used by :mod:`sitl.sensors`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class WindConfig:
    """Steady wind plus first-order Gauss–Markov turbulence per NED axis.

    ``speed_m_s`` blows *from* ``from_deg`` (meteorological convention, 0 =
    from the north). Turbulence has standard deviation ``turbulence_m_s``
    and correlation time ``correlation_s`` (a Dryden-like low-pass of white
    noise; for a length scale L at airspeed V, correlation ≈ L/V).
    """

    speed_m_s: float = 0.0
    from_deg: float = 0.0
    turbulence_m_s: float = 0.0
    correlation_s: float = 2.0

    @cached_property
    def steady_ned_m_s(self) -> np.ndarray:
        """The steady wind vector (read-only; computed once: the wind adds it every tick)."""
        a = math.radians(self.from_deg)
        v = np.array([-self.speed_m_s * math.cos(a), -self.speed_m_s * math.sin(a), 0.0])
        v.setflags(write=False)
        return v

    @classmethod
    def parse(cls, text: str) -> WindConfig:
        """``SPEED[,FROM_DEG[,TURBULENCE]]`` in m/s, degrees, m/s (``--wind`` option)."""
        try:
            parts = [float(p) for p in text.split(",")]
        except ValueError:
            raise ValueError(f"--wind wants SPEED[,FROM_DEG[,TURBULENCE]] in numbers, got {text!r}") from None
        if not 1 <= len(parts) <= 3 or any(not math.isfinite(p) for p in parts):
            raise ValueError(f"--wind wants SPEED[,FROM_DEG[,TURBULENCE]], got {text!r}")
        if parts[0] < 0 or (len(parts) == 3 and parts[2] < 0):
            raise ValueError(f"--wind speed and turbulence must not be negative, got {text!r}")
        return cls(*parts)


class Wind:
    """Wind state for N vehicles; draws from the simulator's one random generator."""

    def __init__(self, config: WindConfig, n: int) -> None:
        self.config = config
        self._gust = np.zeros((n, 3))  # extra wind from gust faults
        self._turb = np.zeros((n, 3))
        self._calm: np.ndarray | None = None  # without turbulence: the wind, until the gust changes

    @property
    def gust_ned_m_s(self) -> np.ndarray:
        """(N, 3) extra wind (gust faults, a batch's dispersed wind), NED m/s; read-only: assign a new
        value (the steady wind is computed again only then)."""
        view = self._gust.view()
        view.flags.writeable = False
        return view

    @gust_ned_m_s.setter
    def gust_ned_m_s(self, value) -> None:
        self._gust = np.broadcast_to(np.asarray(value, dtype=float), self._gust.shape).copy()
        self._calm = None

    def step(self, dt_s: float, rng: np.random.Generator) -> np.ndarray:
        """Advance turbulence by ``dt_s``; return wind (N, 3) NED in m/s (do not write into it: without
        turbulence it is the same array every tick until the gust changes, ~8 µs a tick less)."""
        c = self.config
        if c.turbulence_m_s > 0:
            a = math.exp(-dt_s / c.correlation_s)
            self._turb = a * self._turb + c.turbulence_m_s * math.sqrt(1 - a * a) * rng.standard_normal(
                self._turb.shape)
            return c.steady_ned_m_s + self._turb + self._gust
        if self._calm is None:
            self._calm = c.steady_ned_m_s + self._turb + self._gust  # the expression above, once
        return self._calm
