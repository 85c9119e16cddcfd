"""Vehicle files: one TOML per airframe (``sitl/vehicles/*.toml``).

The SITL takes every number from here; the autopilot takes only the rotor
*table* (azimuth, spin, layer: the airframe's shape), while the magnitudes
its law uses (mass, inertia, k, b, ...) are its own parameters, so a test can
fly with a model that is wrong on purpose. Both build their matrices from
the same table (STYLE.md §4).

A missing or nonsensical field is a :class:`VehicleFileError` whose message
is one sentence naming the file and the field.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_VEHICLE = Path(__file__).resolve().parent.parent / "sitl" / "vehicles" / "mav6.toml"

CW = 1  # spin seen from above; a CW rotor's drag torque yaws the body CCW (negative FRD yaw)
CCW = -1


class VehicleFileError(ValueError):
    """A vehicle file that cannot be used; the message names the file and field."""


@dataclass(frozen=True)
class RotorSpec:
    """One row of the rotor table."""

    name: str
    angle_deg: float  # arm azimuth from body forward, clockwise seen from above
    spin: int  # CW (+1) or CCW (-1) seen from above
    layer: str  # "top" or "bottom"
    dz_m: float = 0.0  # rotor plane below (+) the centre of mass

    def position_frd_m(self, arm_length_m: float) -> np.ndarray:
        a = math.radians(self.angle_deg)
        return np.array([arm_length_m * math.cos(a), arm_length_m * math.sin(a), self.dz_m])


@dataclass(frozen=True)
class BodySpec:
    mass_kg: float
    inertia_kg_m2: np.ndarray  # (3, 3), body FRD, about the centre of mass
    arm_length_m: float
    drag_linear_n_s_m: np.ndarray  # (3,) body FRD
    drag_angular_n_m_s_rad: np.ndarray  # (3,) body FRD


@dataclass(frozen=True)
class RotorModel:
    thrust_coeff_n_s2: float
    drag_coeff_n_m_s2: float
    lower_efficiency: float
    omega_max_rad_s: float
    motor_time_constant_s: float


@dataclass(frozen=True)
class BatterySpec:
    cells: int
    capacity_mah: float
    cell_full_v: float
    cell_empty_v: float
    internal_resistance_ohm: float
    avionics_current_a: float
    motor_current_max_a: float


@dataclass(frozen=True)
class SensorSpec:
    gyro_noise_density_rad_s_sqrt_hz: float
    gyro_bias_random_walk_rad_s2_sqrt_hz: float
    gyro_bias_initial_rad_s: float
    accel_noise_density_m_s2_sqrt_hz: float
    accel_bias_random_walk_m_s3_sqrt_hz: float
    accel_bias_initial_m_s2: float
    mag_rate_hz: float
    mag_noise_gauss: float
    baro_rate_hz: float
    baro_noise_hpa: float
    gps_rate_hz: float
    gps_delay_s: float
    gps_noise_horizontal_m: float
    gps_noise_vertical_m: float
    gps_noise_velocity_m_s: float
    gps_satellites: int


@dataclass(frozen=True)
class HomeSpec:
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    mag_field_ned_gauss: np.ndarray  # (3,)


@dataclass(frozen=True)
class VehicleConfig:
    name: str
    path: Path
    body: BodySpec
    rotors: tuple[RotorSpec, ...]
    rotor: RotorModel
    battery: BatterySpec
    sensors: SensorSpec
    home: HomeSpec

    @property
    def n_rotors(self) -> int:
        return len(self.rotors)

    def rotor_positions_frd_m(self) -> np.ndarray:
        """(n_rotors, 3) rotor hub positions."""
        return np.array([r.position_frd_m(self.body.arm_length_m) for r in self.rotors])

    def rotor_spins(self) -> np.ndarray:
        return np.array([r.spin for r in self.rotors], dtype=float)

    def rotor_thrust_coeffs(self) -> np.ndarray:
        """(n_rotors,) k_i: k on top rotors, η·k on bottom ones."""
        return thrust_coeffs(self.rotors, self.rotor.thrust_coeff_n_s2, self.rotor.lower_efficiency)


def thrust_coeffs(rotors: tuple[RotorSpec, ...], k: float, lower_efficiency: float) -> np.ndarray:
    return np.array([k * (lower_efficiency if r.layer == "bottom" else 1.0) for r in rotors])


# --- loading ------------------------------------------------------------------

class _Reader:
    """Reads typed, checked fields from one parsed TOML table, naming them in errors."""

    def __init__(self, path: Path, data: dict[str, Any], section: str) -> None:
        self.path, self.section = path, section
        self.table = data.get(section)
        if not isinstance(self.table, dict):
            self.fail(None, "is missing (a [" + section + "] table is required)")

    def fail(self, key: str | None, what: str) -> None:
        name = self.section if key is None else f"{self.section}.{key}"
        raise VehicleFileError(f"vehicle file {self.path}: {name} {what}")

    def number(self, key: str, *, positive: bool = False, nonneg: bool = False,
               lo: float | None = None, hi: float | None = None) -> float:
        if key not in self.table:
            self.fail(key, "is missing")
        v = self.table[key]
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            self.fail(key, f"must be a finite number, got {v!r}")
        if positive and v <= 0:
            self.fail(key, f"must be positive, got {v}")
        if nonneg and v < 0:
            self.fail(key, f"must not be negative, got {v}")
        if lo is not None and v < lo or hi is not None and v > hi:
            self.fail(key, f"must be within [{lo}, {hi}], got {v}")
        return float(v)

    def vector(self, key: str, shape: tuple[int, ...], *, nonneg: bool = False) -> np.ndarray:
        if key not in self.table:
            self.fail(key, "is missing")
        try:
            arr = np.array(self.table[key], dtype=float)
        except (TypeError, ValueError):
            self.fail(key, f"must be an array of numbers of shape {shape}")
        if arr.shape != shape or not np.all(np.isfinite(arr)):
            self.fail(key, f"must be an array of finite numbers of shape {shape}, got {self.table[key]!r}")
        if nonneg and np.any(arr < 0):
            self.fail(key, "must not have negative entries")
        arr.setflags(write=False)
        return arr


def load_vehicle(path: str | Path | None = None) -> VehicleConfig:
    """Load and check a vehicle file (the default 3P-MAV6 when ``path`` is None)."""
    p = Path(path) if path is not None else DEFAULT_VEHICLE
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise VehicleFileError(f"vehicle file {p} does not exist") from None
    except OSError as e:
        raise VehicleFileError(f"vehicle file {p} cannot be read: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise VehicleFileError(f"vehicle file {p} is not valid TOML: {e}") from None

    b = _Reader(p, data, "body")
    inertia = b.vector("inertia_kg_m2", (3, 3))
    if not np.allclose(inertia, inertia.T) or np.any(np.linalg.eigvalsh(inertia) <= 0):
        b.fail("inertia_kg_m2", "must be symmetric positive definite")
    body = BodySpec(
        mass_kg=b.number("mass_kg", positive=True),
        inertia_kg_m2=inertia,
        arm_length_m=b.number("arm_length_m", positive=True),
        drag_linear_n_s_m=b.vector("drag_linear_n_s_m", (3,), nonneg=True),
        drag_angular_n_m_s_rad=b.vector("drag_angular_n_m_s_rad", (3,), nonneg=True),
    )

    rows = data.get("rotors")
    if not isinstance(rows, list) or not rows:
        raise VehicleFileError(f"vehicle file {p}: rotors is missing (one [[rotors]] table per motor)")
    rotors = []
    for i, row in enumerate(rows):
        r = _Reader(p, {f"rotors[{i}]": row}, f"rotors[{i}]")
        spin = r.table.get("spin")
        if spin not in ("cw", "ccw"):
            r.fail("spin", f"must be \"cw\" or \"ccw\", got {spin!r}")
        layer = r.table.get("layer")
        if layer not in ("top", "bottom"):
            r.fail("layer", f"must be \"top\" or \"bottom\", got {layer!r}")
        rotors.append(RotorSpec(
            name=str(r.table.get("name", f"M{i + 1}")),
            angle_deg=r.number("angle_deg", lo=-360.0, hi=360.0),
            spin=CW if spin == "cw" else CCW,
            layer=layer,
            dz_m=r.number("dz_m") if "dz_m" in r.table else 0.0,
        ))

    m = _Reader(p, data, "rotor")
    rotor = RotorModel(
        thrust_coeff_n_s2=m.number("thrust_coeff_n_s2", positive=True),
        drag_coeff_n_m_s2=m.number("drag_coeff_n_m_s2", positive=True),
        lower_efficiency=m.number("lower_efficiency", lo=0.1, hi=1.0),
        omega_max_rad_s=m.number("omega_max_rad_s", positive=True),
        motor_time_constant_s=m.number("motor_time_constant_s", nonneg=True),
    )

    t = _Reader(p, data, "battery")
    battery = BatterySpec(
        cells=int(t.number("cells", lo=1, hi=14)),
        capacity_mah=t.number("capacity_mah", positive=True),
        cell_full_v=t.number("cell_full_v", positive=True),
        cell_empty_v=t.number("cell_empty_v", positive=True),
        internal_resistance_ohm=t.number("internal_resistance_ohm", nonneg=True),
        avionics_current_a=t.number("avionics_current_a", nonneg=True),
        motor_current_max_a=t.number("motor_current_max_a", positive=True),
    )
    if battery.cell_empty_v >= battery.cell_full_v:
        t.fail("cell_empty_v", "must be below cell_full_v")

    s = _Reader(p, data, "sensors")
    sensors = SensorSpec(
        gyro_noise_density_rad_s_sqrt_hz=s.number("gyro_noise_density_rad_s_sqrt_hz", nonneg=True),
        gyro_bias_random_walk_rad_s2_sqrt_hz=s.number("gyro_bias_random_walk_rad_s2_sqrt_hz", nonneg=True),
        gyro_bias_initial_rad_s=s.number("gyro_bias_initial_rad_s", nonneg=True),
        accel_noise_density_m_s2_sqrt_hz=s.number("accel_noise_density_m_s2_sqrt_hz", nonneg=True),
        accel_bias_random_walk_m_s3_sqrt_hz=s.number("accel_bias_random_walk_m_s3_sqrt_hz", nonneg=True),
        accel_bias_initial_m_s2=s.number("accel_bias_initial_m_s2", nonneg=True),
        mag_rate_hz=s.number("mag_rate_hz", positive=True),
        mag_noise_gauss=s.number("mag_noise_gauss", nonneg=True),
        baro_rate_hz=s.number("baro_rate_hz", positive=True),
        baro_noise_hpa=s.number("baro_noise_hpa", nonneg=True),
        gps_rate_hz=s.number("gps_rate_hz", positive=True),
        gps_delay_s=s.number("gps_delay_s", nonneg=True, hi=1.0),
        gps_noise_horizontal_m=s.number("gps_noise_horizontal_m", nonneg=True),
        gps_noise_vertical_m=s.number("gps_noise_vertical_m", nonneg=True),
        gps_noise_velocity_m_s=s.number("gps_noise_velocity_m_s", nonneg=True),
        gps_satellites=int(s.number("gps_satellites", lo=0, hi=60)),
    )

    h = _Reader(p, data, "home")
    home = HomeSpec(
        lat_deg=h.number("lat_deg", lo=-89.0, hi=89.0),
        lon_deg=h.number("lon_deg", lo=-180.0, hi=180.0),
        alt_amsl_m=h.number("alt_amsl_m", lo=-400.0, hi=9000.0),
        mag_field_ned_gauss=h.vector("mag_field_ned_gauss", (3,)),
    )
    return VehicleConfig(
        name=str(data.get("name", p.stem)), path=p, body=body, rotors=tuple(rotors),
        rotor=rotor, battery=battery, sensors=sensors, home=home,
    )
