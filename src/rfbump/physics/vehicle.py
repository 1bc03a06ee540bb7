"""Vehicle classes and longitudinal dynamics with a speed limiter.

A vehicle's commanded acceleration is the smaller of what its driver wants
(IDM, :mod:`rfbump.physics.idm`) and what the speed limiter allows; the
actuator follows the command with a first-order lag, within the class's and
the road's limits:

.. math::
    a_{cmd} = \\min\\left(a_{IDM},\\; \\frac{v_{lim} - v}{\\tau_{lim}}\\right),
    \\qquad a_{cmd} \\in [-\\min(b_{max}, \\mu_{road} g),\\; a_{avail}(v)]

.. math::
    a_{avail}(v) = \\min\\left(a_{max}, \\frac{P}{m v}\\right)
        - \\frac{\\tfrac12 \\rho C_d A v^2 + C_{rr} m g}{m}

.. math::
    a_{k+1} = a_k + (a_{cmd} - a_k)(1 - e^{-\\Delta t/\\tau_{act}}), \\quad
    v_{k+1} = \\max(0, v_k + a_{k+1} \\Delta t)

The resistances also give the coast-down deceleration a fuel-cut limiter
achieves without brakes (:func:`coast_decel_mps2`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from rfbump import paper
from rfbump.errors import ParameterError

FloatArray = npt.NDArray[np.float64]

AIR_DENSITY_KGPM3 = 1.225

# Tyre-road friction coefficients by surface (paper's mu = 0.7 for dry).
# Wet asphalt about 0.4: AASHTO Green Book, braking friction on wet pavement.
# Loose gravel 0.5: the middle of the 0.4-0.7 usually tabulated for accident
# reconstruction (a typical value, not a measurement of this project's).
SURFACE_FRICTION = {"dry": paper.MU, "wet": 0.4, "gravel": 0.5}


@dataclass(frozen=True)
class VehicleClass:
    """One class of vehicle.

    Attributes
    ----------
    name
        ``car``, ``bus``, ``truck``, ``motorcycle``, ``emergency`` or custom.
    mass_kg, drag_area_m2, rolling_resistance, power_kw
        Mass, :math:`C_d A` [m^2], :math:`C_{rr}` [-], engine power [kW].
    max_decel_mps2
        Largest braking deceleration the vehicle's brakes give [m/s^2].
    max_accel_mps2
        IDM's :math:`a` [m/s^2].
    actuator_lag_s
        First-order lag :math:`\\tau_{act}` of the braking/limiter actuator [s].
    length_m
        Length [m] (car following).
    speed_mean_kmh, speed_std_kmh, speed_min_kmh, speed_max_kmh
        Desired (and initial) speed: normal, truncated to [min, max] [km/h].
    exempt
        The IVU lets this class pass unlimited (emergency vehicles).
    """

    name: str
    mass_kg: float = 1400.0
    drag_area_m2: float = 0.7
    rolling_resistance: float = 0.012
    power_kw: float = 90.0
    max_decel_mps2: float = 9.0
    max_accel_mps2: float = 2.0
    actuator_lag_s: float = 0.2
    length_m: float = 4.5
    speed_mean_kmh: float = 100.0
    speed_std_kmh: float = 12.0
    speed_min_kmh: float = 40.0
    speed_max_kmh: float = paper.MAX_SPEED_KMH
    exempt: bool = False

    def __post_init__(self) -> None:
        p = f"vehicles.{self.name}"
        checks = (
            ("mass_kg", 50.0, 60_000.0),
            ("drag_area_m2", 0.1, 15.0),
            ("rolling_resistance", 0.0, 0.05),
            ("power_kw", 1.0, 1000.0),
            ("max_decel_mps2", 0.5, 15.0),
            ("max_accel_mps2", 0.1, 10.0),
            ("actuator_lag_s", 0.0, 3.0),
            ("length_m", 1.0, 25.0),
            ("speed_mean_kmh", 1.0, 200.0),
            ("speed_std_kmh", 0.0, 60.0),
            ("speed_min_kmh", 1.0, 200.0),
            ("speed_max_kmh", 1.0, 200.0),
        )
        for name, lo, hi in checks:
            v = getattr(self, name)
            if not (lo <= v <= hi) or v != v:
                raise ParameterError(f"{p}.{name}", v, f"[{lo:g}, {hi:g}]")
        if self.speed_min_kmh > self.speed_max_kmh:
            raise ParameterError(
                f"{p}.speed_min_kmh", self.speed_min_kmh, f"<= speed_max_kmh ({self.speed_max_kmh})"
            )


# Typical values (order of magnitude; not from the paper): a mid-size car, a
# 12 m coach, a loaded articulated truck, a 125 cc motorcycle, an ambulance.
DEFAULT_CLASSES: dict[str, VehicleClass] = {
    "car": VehicleClass("car"),
    "bus": VehicleClass(
        "bus",
        mass_kg=15_000.0,
        drag_area_m2=6.0,
        rolling_resistance=0.008,
        power_kw=250.0,
        max_decel_mps2=6.0,
        max_accel_mps2=1.0,
        actuator_lag_s=0.4,
        length_m=12.0,
        speed_mean_kmh=85.0,
        speed_std_kmh=8.0,
        speed_min_kmh=40.0,
        speed_max_kmh=100.0,
    ),
    "truck": VehicleClass(
        "truck",
        mass_kg=30_000.0,
        drag_area_m2=7.0,
        rolling_resistance=0.007,
        power_kw=350.0,
        max_decel_mps2=5.0,
        max_accel_mps2=0.6,
        actuator_lag_s=0.5,
        length_m=16.0,
        speed_mean_kmh=75.0,
        speed_std_kmh=8.0,
        speed_min_kmh=40.0,
        speed_max_kmh=90.0,
    ),
    "motorcycle": VehicleClass(
        "motorcycle",
        mass_kg=250.0,
        drag_area_m2=0.5,
        rolling_resistance=0.015,
        power_kw=10.0,
        max_decel_mps2=7.0,
        max_accel_mps2=2.5,
        actuator_lag_s=0.2,
        length_m=2.0,
        speed_mean_kmh=80.0,
        speed_std_kmh=12.0,
        speed_min_kmh=30.0,
        speed_max_kmh=110.0,
    ),
    "emergency": VehicleClass(
        "emergency", mass_kg=3500.0, drag_area_m2=2.5, power_kw=150.0, exempt=True
    ),
}


def sample_speed_kmh(cls: VehicleClass, n: int, rng: np.random.Generator) -> FloatArray:
    """Draw ``n`` desired speeds [km/h] from the class's truncated normal, shape (n,)."""
    if cls.speed_std_kmh == 0 or cls.speed_min_kmh == cls.speed_max_kmh:
        return np.full(n, float(np.clip(cls.speed_mean_kmh, cls.speed_min_kmh, cls.speed_max_kmh)))
    out = rng.normal(cls.speed_mean_kmh, cls.speed_std_kmh, n)
    bad = (out < cls.speed_min_kmh) | (out > cls.speed_max_kmh)
    while bad.any():  # rejection keeps the shape of a truncated normal
        out[bad] = rng.normal(cls.speed_mean_kmh, cls.speed_std_kmh, int(bad.sum()))
        bad = (out < cls.speed_min_kmh) | (out > cls.speed_max_kmh)
    return out


def resistance_mps2(
    speed_mps: FloatArray, mass_kg: FloatArray, drag_area_m2: FloatArray, crr: FloatArray
) -> FloatArray:
    """Deceleration from aerodynamic drag and rolling resistance [m/s^2], shape (n,).

    .. math:: a_{res} = \\frac{\\tfrac12 \\rho C_d A v^2}{m} + C_{rr} g
    """
    v = np.asarray(speed_mps, dtype=np.float64)
    return np.asarray(0.5 * AIR_DENSITY_KGPM3 * drag_area_m2 * v * v / mass_kg + crr * paper.G_MPS2)


def coast_decel_mps2(cls: VehicleClass, speed_mps: float) -> float:
    """Deceleration [m/s^2] a fuel-cut limiter gives at ``speed_mps`` without brakes.

    Engine braking is not modelled (it adds roughly 0.5-1 m/s^2 in a low gear).
    """
    return float(
        resistance_mps2(
            np.asarray([speed_mps]),
            np.asarray(cls.mass_kg),
            np.asarray(cls.drag_area_m2),
            np.asarray(cls.rolling_resistance),
        )[0]
    )


def available_accel_mps2(
    speed_mps: FloatArray,
    max_accel_mps2: FloatArray,
    power_w: FloatArray,
    mass_kg: FloatArray,
    drag_area_m2: FloatArray,
    crr: FloatArray,
) -> FloatArray:
    """Largest forward acceleration [m/s^2]: traction (power-limited) minus resistances."""
    v = np.maximum(np.asarray(speed_mps, dtype=np.float64), 1.0)
    traction = np.minimum(max_accel_mps2, power_w / (mass_kg * v))
    return np.asarray(traction - resistance_mps2(speed_mps, mass_kg, drag_area_m2, crr))


def limiter_accel_mps2(speed_mps: FloatArray, limit_mps: FloatArray, tau_s: float) -> FloatArray:
    """Acceleration the speed limiter allows [m/s^2]: :math:`(v_{lim} - v)/\\tau_{lim}`."""
    return np.asarray((np.asarray(limit_mps) - np.asarray(speed_mps)) / tau_s)


def actuate(
    accel_mps2: FloatArray,
    command_mps2: FloatArray,
    lag_s: FloatArray,
    dt_s: float,
) -> FloatArray:
    """First-order actuator: new acceleration [m/s^2], exact for a constant command.

    .. math:: a_{k+1} = a_k + (a_{cmd} - a_k)(1 - e^{-\\Delta t/\\tau})

    A lag of 0 follows the command at once.
    """
    lag = np.asarray(lag_s, dtype=np.float64)
    with np.errstate(divide="ignore"):
        alpha = np.where(lag > 0, -np.expm1(-dt_s / np.where(lag > 0, lag, 1.0)), 1.0)
    return np.asarray(accel_mps2 + (command_mps2 - accel_mps2) * alpha)
