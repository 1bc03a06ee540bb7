"""A scenario's ``[sumo]`` table: what only the SUMO co-simulation reads.

One scenario file serves the simulator (``rfbump simulate``), the SUMO
co-simulation (``rfbump sumo``) and the hardware-in-the-loop rig
(``rfbump hil``). The road, the RSUs, the channel, the traffic and the IVU
are the simulator's (:mod:`rfbump.sim.scenario`); the co-simulation adds
what the simulator has no use for, all optional::

    [sumo]
    penetration = 0.7                  # share of vehicles with an IVU
    step_length_s = 0.1                # SUMO's step (default: the scenario's dt_s)
    speed_limit_kmh = 100.0            # SUMO's lane speed (default: the flows' speed, else 100)
    duration_s = 600.0                 # demand duration (default: as long as `vehicles` take)
    classes = [                        # SUMO's vehicle types (default: the traffic mix's)
      { name = "car", share = 0.7 },
      { name = "minibus", share = 0.2 },
      { name = "truck", share = 0.1 },
    ]
    physical_bump_length_m = 4.0
    crossing_speed_median_kmh = 12.0   # the physical bump's crossing speeds (log-normal)
    crossing_speed_gsd = 1.4
    crossing_speed_min_kmh = 4.0
    crossing_speed_max_kmh = 30.0
    start_clock = "13:58"              # the clock at t = 0; the rf_school arm is on air
    school_hours = ["07:00-14:00"]     #   in these windows only

The simulator and the rig ignore the table; :mod:`rfbump.sumo.scenario`
turns the whole scenario into the co-simulation's road and demand. The
vehicle types are SUMO's (:data:`DEFAULT_CLASSES`, or a class of your own
with every field of :class:`VehicleClass`), checked here like every key.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from rfbump.errors import ParameterError, ScenarioError


@dataclass(frozen=True)
class VehicleClass:
    """One class of the vehicle mix and how SUMO models it.

    Attributes
    ----------
    name
        Class name (``car``, ``minibus``, ``truck``, ``emergency``).
    share
        Share of the demand, in [0, 1].
    vclass
        SUMO vehicle class.
    emission_class
        SUMO emission class (HBEFA4, computed by the emission device).
    length_m, accel_mps2, decel_mps2, max_speed_kmh
        SUMO vType parameters [m], [m/s^2], [m/s^2], [km/h].
    exempt
        Emergency vehicles: the IVU does not limit them.
    """

    name: str
    share: float
    vclass: str
    emission_class: str
    length_m: float
    accel_mps2: float
    decel_mps2: float
    max_speed_kmh: float
    exempt: bool = False

    def __post_init__(self) -> None:
        if not self.name or not self.vclass or not self.emission_class:
            raise ParameterError("sumo.classes.name", self.name, "a name, vclass, emission_class")
        checks = (
            ("share", self.share, 0.0, 1.0),
            ("length_m", self.length_m, 0.5, 30.0),
            ("accel_mps2", self.accel_mps2, 0.1, 10.0),
            ("decel_mps2", self.decel_mps2, 0.1, 15.0),
            ("max_speed_kmh", self.max_speed_kmh, 5.0, 300.0),
        )
        for key, value, lo, hi in checks:
            if not (lo <= value <= hi):
                raise ParameterError(f"sumo.classes.{self.name}.{key}", value, f"[{lo:g}, {hi:g}]")


# Defaults for the classes a Nigerian highway carries: cars, minibuses (the
# 'danfo', a diesel light commercial van) and rigid trucks. Emission classes
# are HBEFA 4 as shipped with SUMO.
DEFAULT_CLASSES: dict[str, VehicleClass] = {
    "car": VehicleClass("car", 0.7, "passenger", "HBEFA4/PC_petrol_Euro-4", 4.5, 2.6, 4.5, 180.0),
    "minibus": VehicleClass(
        "minibus", 0.2, "bus", "HBEFA4/LCV_diesel_N1-III_Euro-4", 5.0, 1.8, 4.0, 110.0
    ),
    "truck": VehicleClass(
        "truck", 0.1, "truck", "HBEFA4/RT_gt20-26t_Euro-IV_EGR", 12.0, 1.3, 4.0, 100.0
    ),
    "emergency": VehicleClass(
        "emergency", 0.0, "emergency", "HBEFA4/PC_diesel_Euro-4", 5.0, 2.6, 4.5, 180.0, True
    ),
    "bus": VehicleClass(
        "bus", 0.0, "bus", "HBEFA4/Coach_Std_le18t_Euro-IV_SCR", 12.0, 1.2, 4.0, 100.0
    ),
    "motorcycle": VehicleClass(
        "motorcycle", 0.0, "motorcycle", "HBEFA4/MC_4S_le250cc_Euro-2", 2.2, 3.0, 6.0, 110.0
    ),
}


@dataclass(frozen=True)
class PhysicalBump:
    """The physical bump's crossing speed distribution.

    Each vehicle's crossing speed is log-normal,
    :math:`v = v_{50} \\cdot \\mathrm{gsd}^{Z}`, :math:`Z \\sim N(0, 1)`,
    clipped to ``[min, max]`` [km/h]. The defaults (median 12 km/h, 90 %
    between about 7 and 21 km/h) are an assumption for a steep, unsigned
    Nigerian road bump, below the 15-25 km/h reported for engineered humps.
    """

    crossing_speed_median_kmh: float = 12.0
    crossing_speed_gsd: float = 1.4
    crossing_speed_min_kmh: float = 4.0
    crossing_speed_max_kmh: float = 30.0

    def __post_init__(self) -> None:
        if not (2.0 <= self.crossing_speed_median_kmh <= 40.0):
            raise ParameterError(
                "sumo.crossing_speed_median_kmh", self.crossing_speed_median_kmh, "[2, 40] km/h"
            )
        if not (1.0 <= self.crossing_speed_gsd <= 3.0):
            raise ParameterError("sumo.crossing_speed_gsd", self.crossing_speed_gsd, "[1, 3]")
        if not (
            1.0
            <= self.crossing_speed_min_kmh
            <= self.crossing_speed_median_kmh
            <= self.crossing_speed_max_kmh
            <= 60.0
        ):
            raise ParameterError(
                "sumo.crossing_speed_min_kmh",
                (self.crossing_speed_min_kmh, self.crossing_speed_max_kmh),
                "1 <= min <= median <= max <= 60 km/h",
            )


@dataclass(frozen=True)
class Schedule:
    """Clock of the co-simulation and the school-hours windows (local time) [s of the day]."""

    start_clock_s: float = 13.0 * 3600.0 + 58.0 * 60.0
    school_hours: tuple[tuple[float, float], ...] = ((7.0 * 3600.0, 14.0 * 3600.0),)

    def __post_init__(self) -> None:
        if not (0.0 <= self.start_clock_s < 86400.0):
            raise ParameterError("sumo.start_clock", self.start_clock_s, "00:00..23:59")
        for start, end in self.school_hours:
            if not (0.0 <= start < end <= 86400.0):
                raise ParameterError("sumo.school_hours", (start, end), "start < end")

    def active(self, time_s: float) -> bool:
        """Whether simulated time ``time_s`` [s from t = 0] falls in school hours."""
        clock = (self.start_clock_s + time_s) % 86400.0
        return any(start <= clock < end for start, end in self.school_hours)


@dataclass(frozen=True)
class CosimSpec:
    """The ``[sumo]`` table (see the module docstring); ``None`` or ``()``: derived."""

    penetration: float = 1.0
    step_length_s: float | None = None
    speed_limit_kmh: float | None = None
    duration_s: float | None = None
    classes: tuple[VehicleClass, ...] = ()
    physical_bump_length_m: float = 4.0
    bump: PhysicalBump = field(default_factory=PhysicalBump)
    schedule: Schedule = field(default_factory=Schedule)

    def __post_init__(self) -> None:
        checks = (
            ("penetration", self.penetration, 0.0, 1.0, ""),
            ("step_length_s", self.step_length_s, 0.01, 1.0, " s"),
            ("speed_limit_kmh", self.speed_limit_kmh, 20.0, 150.0, " km/h"),
            ("duration_s", self.duration_s, 10.0, 86400.0, " s"),
            ("physical_bump_length_m", self.physical_bump_length_m, 0.5, 10.0, " m"),
        )
        for name, value, lo, hi, unit in checks:
            if value is not None and not (lo <= value <= hi):
                raise ParameterError(f"sumo.{name}", value, f"[{lo:g}, {hi:g}]{unit}")
        total = sum(c.share for c in self.classes)
        if self.classes and not math.isclose(total, 1.0, abs_tol=1e-6):
            raise ParameterError("sumo.classes (sum of shares)", total, "1.0")


_NUMBERS = (
    "penetration",
    "step_length_s",
    "speed_limit_kmh",
    "duration_s",
    "physical_bump_length_m",
)
_BUMP = (
    "crossing_speed_median_kmh",
    "crossing_speed_gsd",
    "crossing_speed_min_kmh",
    "crossing_speed_max_kmh",
)
KEYS = frozenset((*_NUMBERS, *_BUMP, "classes", "start_clock", "school_hours"))


def clock_s(text: Any, key: str, source: str) -> float:
    """``"HH:MM"`` as seconds of the day."""
    parts = text.split(":") if isinstance(text, str) else []
    ok = len(parts) == 2 and all(p.isascii() and p.isdigit() and len(p) <= 2 for p in parts)
    value = int(parts[0]) * 3600.0 + int(parts[1]) * 60.0 if ok else -1.0
    if not ok or int(parts[1]) >= 60 or not (0.0 <= value <= 86400.0):
        raise ScenarioError(f"expected HH:MM within a day, got {text!r}", file=source, key=key)
    return value


def _number(table: Mapping[str, Any], key: str, source: str) -> float:
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ScenarioError(f"expected a number, got {v!r}", file=source, key=f"sumo.{key}")
    return float(v)


def _classes(items: Any, source: str) -> tuple[VehicleClass, ...]:
    if not isinstance(items, list) or not items:
        raise ScenarioError(
            "expected a non-empty list of { name = ..., share = ... } tables",
            file=source,
            key="sumo.classes",
        )
    fields = {f.name: f for f in dataclasses.fields(VehicleClass)}
    out = []
    for i, item in enumerate(items):
        key = f"sumo.classes[{i}]"
        if not isinstance(item, Mapping) or not isinstance(item.get("name"), str):
            raise ScenarioError("each class is a table with at least a name", file=source, key=key)
        unknown = sorted(set(item) - set(fields))
        if unknown:
            raise ScenarioError(
                f"unknown key(s) {', '.join(unknown)}; allowed: {', '.join(fields)}",
                file=source,
                key=key,
            )
        for k, v in item.items():
            kind = str(fields[k].type)
            ok = (
                isinstance(v, str)
                if kind == "str"
                else isinstance(v, bool)
                if kind == "bool"
                else not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)
            )
            if not ok:
                raise ScenarioError(f"{k}: expected a {kind}, got {v!r}", file=source, key=key)
        base = DEFAULT_CLASSES.get(item["name"])
        if base is None:
            missing = sorted(set(fields) - set(item) - {"exempt"})
            if missing:
                raise ScenarioError(
                    f"class {item['name']!r} is not built in "
                    f"(built in: {', '.join(DEFAULT_CLASSES)}); give {', '.join(missing)}",
                    file=source,
                    key=key,
                )
            out.append(VehicleClass(**item))
        else:
            out.append(dataclasses.replace(base, **item))
    return tuple(out)


def parse_cosim(table: Mapping[str, Any], source: str) -> CosimSpec:
    """Validate a scenario's ``[sumo]`` table into a :class:`CosimSpec`.

    Raises
    ------
    rfbump.errors.ScenarioError
        An unknown key or a value of the wrong kind or out of range, named with the file.
    """
    unknown = sorted(set(table) - KEYS)
    if unknown:
        raise ScenarioError(
            f"unknown key(s) {', '.join(unknown)}; allowed: {', '.join(sorted(KEYS))}",
            file=source,
            key="sumo",
        )
    numbers = {k: _number(table, k, source) for k in _NUMBERS if k in table}
    bump_kw = {k: _number(table, k, source) for k in _BUMP if k in table}
    sched_kw: dict[str, Any] = {}
    if "start_clock" in table:
        sched_kw["start_clock_s"] = clock_s(table["start_clock"], "sumo.start_clock", source)
    if "school_hours" in table:
        windows = table["school_hours"]
        if not isinstance(windows, list):
            raise ScenarioError(
                'expected a list of "HH:MM-HH:MM"', file=source, key="sumo.school_hours"
            )
        pairs = []
        for w in windows:
            ends = w.split("-") if isinstance(w, str) else []
            if len(ends) != 2:
                raise ScenarioError(
                    f"expected HH:MM-HH:MM, got {w!r}", file=source, key="sumo.school_hours"
                )
            pairs.append(tuple(clock_s(e, "sumo.school_hours", source) for e in ends))
        sched_kw["school_hours"] = tuple(pairs)
    try:
        classes = _classes(table["classes"], source) if "classes" in table else ()
        return CosimSpec(
            bump=PhysicalBump(**bump_kw),
            schedule=Schedule(**sched_kw),
            classes=classes,
            **numbers,
        )
    except ParameterError as exc:
        raise ScenarioError(
            f"{exc.value!r} is out of range: allowed {exc.allowed}", file=source, key=exc.name
        ) from exc
