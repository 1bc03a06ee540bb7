"""What a SUMO co-simulation runs: road, RSUs, demand, the physical bump.

Kept as one file (over 800 lines): the co-simulation's scenario dataclasses and their
parser are one contract, as in :mod:`rfbump.sim.scenario`.

The scenario is parsed and validated at the edge (here) into frozen
dataclasses; everything downstream (network and demand generation, the
runner) takes only these. Speeds are km/h in the file and m/s inside.

The file format is TOML::

    seed = 1

    [road]
    length_m = 1200.0          # straight two-way road, both carriageways
    lanes_per_direction = 2
    speed_limit_kmh = 100.0
    bump_position_m = 700.0    # bump site, from the west end
    physical_bump_length_m = 4.0
    # westbound_bump_position_m = 400.0   # optional: its own site for westbound

    [[rsu]]                    # one RSU per served carriageway
    carriageway = "eastbound"  # or "westbound"
    before_bump_m = 80.0       # paper: 80 m before the bump site
    zone_speed_kmh = 6.0
    zone_length_m = 20.0
    schedule = "always"        # the rf_school arm uses school_hours regardless
    height_m = 1.5
    antenna = "paper"          # or "yagi" (the 20-degree pattern with its floors)

    [demand]
    duration_s = 300.0
    eastbound_vph = 900.0      # Poisson arrivals per carriageway
    westbound_vph = 600.0
    penetration = 1.0          # share of vehicles with an IVU
    classes = [                # vehicle mix (shares sum to 1)
      { name = "car", share = 0.7 },
      { name = "minibus", share = 0.2 },
      { name = "truck", share = 0.1 },
    ]

    [physical_bump]
    crossing_speed_median_kmh = 12.0   # log-normal crossing speed
    crossing_speed_gsd = 1.4           # geometric standard deviation
    crossing_speed_min_kmh = 4.0
    crossing_speed_max_kmh = 30.0

    [schedule]
    start_clock = "13:58"      # simulated clock at t = 0 (local): school ends at 14:00
    school_hours = ["07:00-14:00"]

    [sumo]
    step_length_s = 0.1

    [ivu]                      # optional: the simulator's [ivu] table
    calibration = "site"       # the site table from a commissioning survey (the default)
    # survey = "site.toml"     # a survey file; else one is driven in the simulator

A simulator scenario (H5's ``scenarios/*.toml``) with a ``[sumo]`` table is
accepted too: see :func:`load_scenario`. The co-simulation positions by RSSI
(the simulator's ``positioning = "rssi"``); a simulator scenario asking for
``"marker"`` or ``"gnss"`` is refused.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import pathlib
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from rfbump import paper
from rfbump.errors import ParameterError, ScenarioError
from rfbump.units import kmh_to_mps

CARRIAGEWAYS = ("eastbound", "westbound")
SCHEDULES = ("always", "school")
#: The simulator's ``positioning`` modes the co-simulation models.
POSITIONING = ("rssi",)
# "paper": the full 15 dBi toward the vehicle, as the paper's eq. (4) assumes
# (no pattern floor); "yagi": rfbump's 20-degree yagi pattern with its
# front-to-back and side-lobe floors.
ANTENNAS = ("paper", "yagi")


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
        if not (0.0 <= self.share <= 1.0):
            raise ParameterError(f"demand.classes.{self.name}.share", self.share, "[0, 1]")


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
class Road:
    """The generated road: straight, two carriageways, one or more bump sites.

    The eastbound carriageway runs from x = 0 to ``length_m``; the westbound
    one back. A bump site spans x = ``bump_position_m`` to
    ``bump_position_m + physical_bump_length_m`` on both carriageways (a
    physical bump spans the road), unless ``westbound_bump_position_m`` puts
    the westbound one elsewhere; ``more_bump_positions_m`` adds further sites
    (west edges [m]) that span both carriageways, e.g. a second RSU's zone.
    """

    length_m: float = 1200.0
    lanes_per_direction: int = 2
    speed_limit_kmh: float = 100.0
    bump_position_m: float = 700.0
    physical_bump_length_m: float = 4.0
    westbound_bump_position_m: float | None = None
    lane_width_m: float = 3.2
    more_bump_positions_m: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "more_bump_positions_m", tuple(float(x) for x in self.more_bump_positions_m)
        )
        if not (2.5 <= self.lane_width_m <= 4.5):
            raise ParameterError("road.lane_width_m", self.lane_width_m, "[2.5, 4.5] m")
        if not (200.0 <= self.length_m <= 20000.0):
            raise ParameterError("road.length_m", self.length_m, "[200, 20000] m")
        if not (1 <= self.lanes_per_direction <= 4):
            raise ParameterError("road.lanes_per_direction", self.lanes_per_direction, "1..4")
        if not (20.0 <= self.speed_limit_kmh <= 150.0):
            raise ParameterError("road.speed_limit_kmh", self.speed_limit_kmh, "[20, 150] km/h")
        if not (0.5 <= self.physical_bump_length_m <= 10.0):
            raise ParameterError(
                "road.physical_bump_length_m", self.physical_bump_length_m, "[0.5, 10] m"
            )
        margin = 150.0
        lo, hi = margin, self.length_m - margin - self.physical_bump_length_m
        for name in ("bump_position_m", "westbound_bump_position_m"):
            value = getattr(self, name)
            if value is not None and not (lo <= value <= hi):
                raise ParameterError(f"road.{name}", value, f"[{lo:g}, {hi:g}] m")
        wb = self.westbound_bump_m
        if wb != self.bump_position_m and abs(wb - self.bump_position_m) < (
            self.physical_bump_length_m + 1.0
        ):
            raise ParameterError(
                "road.westbound_bump_position_m", wb, "the eastbound site or clear of it"
            )
        for value in self.more_bump_positions_m:
            if not (lo <= value <= hi):
                raise ParameterError("road.more_bump_positions_m", value, f"[{lo:g}, {hi:g}] m")
        for cw in ("eastbound", "westbound"):
            sites = self.sites_m(cw)
            gaps = [b - a for a, b in itertools.pairwise(sites)]
            if any(g < self.physical_bump_length_m + 1.0 for g in gaps):
                raise ParameterError(
                    "road.more_bump_positions_m",
                    self.more_bump_positions_m,
                    f"sites of the {cw} carriageway at least one bump length + 1 m apart, "
                    "none repeated",
                )

    def sites_m(self, carriageway: str) -> tuple[float, ...]:
        """West edges x of a carriageway's bump sites, ascending [m]."""
        first = self.bump_position_m if carriageway == "eastbound" else self.westbound_bump_m
        return tuple(sorted((first, *self.more_bump_positions_m)))

    @property
    def speed_limit_mps(self) -> float:
        """Road speed limit [m/s]."""
        return kmh_to_mps(self.speed_limit_kmh)

    @property
    def westbound_bump_m(self) -> float:
        """x of the west edge of the westbound carriageway's bump site [m]."""
        if self.westbound_bump_position_m is None:
            return self.bump_position_m
        return self.westbound_bump_position_m


@dataclass(frozen=True)
class Rsu:
    """An RSU serving one carriageway, ``before_bump_m`` ahead of the bump site.

    Attributes
    ----------
    lateral_offset_m
        Distance from the edge of the rightmost lane to the antenna [m].
    height_m
        Antenna height [m] (paper: in line with the vehicle's antenna).
    antenna
        ``"paper"`` (15 dBi toward every vehicle, eq. (4)) or ``"yagi"``
        (20 degree pattern with floors, :mod:`rfbump.radio.antenna`).
    bump_position_m
        West edge x of the bump site it protects [m], one of the road's
        sites of its carriageway; ``None``: the carriageway's first site
        (``road.bump_position_m`` or ``road.westbound_bump_position_m``).
    """

    carriageway: str = "eastbound"
    before_bump_m: float = paper.RSU_BEFORE_BUMP_M
    zone_speed_kmh: float = paper.BUMP_SPEED_KMH
    zone_length_m: float = paper.ZONE_LENGTH_M
    schedule: str = "always"
    lateral_offset_m: float = 1.0
    height_m: float = 1.5
    antenna: str = "paper"
    bump_position_m: float | None = None

    def __post_init__(self) -> None:
        if self.carriageway not in CARRIAGEWAYS:
            raise ParameterError("rsu.carriageway", self.carriageway, " or ".join(CARRIAGEWAYS))
        if not (10.0 <= self.before_bump_m <= 500.0):
            raise ParameterError("rsu.before_bump_m", self.before_bump_m, "[10, 500] m")
        if not (1.0 <= self.zone_speed_kmh <= paper.BUMP_SPEED_MAX_KMH):
            raise ParameterError(
                "rsu.zone_speed_kmh", self.zone_speed_kmh, f"[1, {paper.BUMP_SPEED_MAX_KMH}] km/h"
            )
        if not (5.0 <= self.zone_length_m <= 200.0):
            raise ParameterError("rsu.zone_length_m", self.zone_length_m, "[5, 200] m")
        if self.schedule not in SCHEDULES:
            raise ParameterError("rsu.schedule", self.schedule, " or ".join(SCHEDULES))
        if self.antenna not in ANTENNAS:
            raise ParameterError("rsu.antenna", self.antenna, " or ".join(ANTENNAS))
        if not (0.3 <= self.height_m <= 20.0):
            raise ParameterError("rsu.height_m", self.height_m, "[0.3, 20] m")
        if not (0.0 <= self.lateral_offset_m <= 20.0):
            raise ParameterError("rsu.lateral_offset_m", self.lateral_offset_m, "[0, 20] m")


@dataclass(frozen=True)
class Demand:
    """Arrival process and mix: Poisson arrivals per carriageway."""

    duration_s: float = 300.0
    eastbound_vph: float = 900.0
    westbound_vph: float = 600.0
    penetration: float = 1.0
    classes: tuple[VehicleClass, ...] = field(
        default_factory=lambda: tuple(DEFAULT_CLASSES[n] for n in ("car", "minibus", "truck"))
    )

    def __post_init__(self) -> None:
        if not (10.0 <= self.duration_s <= 86400.0):
            raise ParameterError("demand.duration_s", self.duration_s, "[10, 86400] s")
        for name in ("eastbound_vph", "westbound_vph"):
            value = getattr(self, name)
            if not (0.0 <= value <= 4000.0):
                raise ParameterError(f"demand.{name}", value, "[0, 4000] veh/h")
        if not (0.0 <= self.penetration <= 1.0):
            raise ParameterError("demand.penetration", self.penetration, "[0, 1]")
        if not self.classes:
            raise ParameterError("demand.classes", [], "at least one class")
        total = sum(c.share for c in self.classes)
        if not math.isclose(total, 1.0, abs_tol=1e-6):
            raise ParameterError("demand.classes (sum of shares)", total, "1.0")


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
                "physical_bump.crossing_speed_median_kmh",
                self.crossing_speed_median_kmh,
                "[2, 40] km/h",
            )
        if not (1.0 <= self.crossing_speed_gsd <= 3.0):
            raise ParameterError(
                "physical_bump.crossing_speed_gsd", self.crossing_speed_gsd, "[1, 3]"
            )
        if not (
            1.0
            <= self.crossing_speed_min_kmh
            <= self.crossing_speed_median_kmh
            <= self.crossing_speed_max_kmh
            <= 60.0
        ):
            raise ParameterError(
                "physical_bump.crossing_speed_min_kmh/max_kmh",
                (self.crossing_speed_min_kmh, self.crossing_speed_max_kmh),
                "1 <= min <= median <= max <= 60 km/h",
            )


@dataclass(frozen=True)
class Schedule:
    """Clock of the simulation and the school-hours windows (local time)."""

    start_clock_s: float = 13.0 * 3600.0 + 58.0 * 60.0
    school_hours: tuple[tuple[float, float], ...] = ((7.0 * 3600.0, 14.0 * 3600.0),)

    def __post_init__(self) -> None:
        if not (0.0 <= self.start_clock_s < 86400.0):
            raise ParameterError("schedule.start_clock", self.start_clock_s, "00:00..23:59")
        for start, end in self.school_hours:
            if not (0.0 <= start < end <= 86400.0):
                raise ParameterError("schedule.school_hours", (start, end), "start < end")

    def active(self, time_s: float) -> bool:
        """Whether simulated time ``time_s`` [s from t = 0] falls in school hours."""
        clock = (self.start_clock_s + time_s) % 86400.0
        return any(start <= clock < end for start, end in self.school_hours)


@dataclass(frozen=True)
class SumoScenario:
    """A complete co-simulation scenario (see the module docstring)."""

    name: str = "default"
    seed: int = 1
    road: Road = field(default_factory=Road)
    rsus: tuple[Rsu, ...] = field(default_factory=lambda: (Rsu(),))
    demand: Demand = field(default_factory=Demand)
    physical_bump: PhysicalBump = field(default_factory=PhysicalBump)
    schedule: Schedule = field(default_factory=Schedule)
    step_length_s: float = 0.1
    # The simulator's scenario of the same site (rfbump.sim.scenario.Scenario)
    # when the file is in the simulator's format; None: derived from this one
    # by site_scenario(). The IVU, the RSUs' radios and the channel are built
    # from it exactly as the simulator builds them.
    sim: Any = None
    # The [ivu] table: the simulator's [ivu] keys (calibration, survey and
    # the fields of rfbump.ivu.controller.IvuParams).
    ivu: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        positioning = getattr(self.sim, "positioning", "rssi")
        if positioning not in POSITIONING:
            raise ParameterError(
                "positioning",
                positioning,
                " | ".join(POSITIONING) + " (the co-simulation positions by RSSI only: "
                "it does not model markers or GNSS receivers)",
            )
        if not (0 <= self.seed < 2**31):
            raise ParameterError("seed", self.seed, "[0, 2^31)")
        if not (0.01 <= self.step_length_s <= 1.0):
            raise ParameterError("sumo.step_length_s", self.step_length_s, "[0.01, 1] s")
        seen = set()
        road = self.road
        for rsu in self.rsus:
            site = self.rsu_site_m(rsu)
            sites = road.sites_m(rsu.carriageway)
            if not any(math.isclose(site, x) for x in sites):
                raise ParameterError(
                    "rsu.bump_position_m",
                    site,
                    f"a bump site of the {rsu.carriageway} carriageway: {list(sites)}",
                )
            if (rsu.carriageway, site) in seen:
                raise ParameterError(
                    "rsu.bump_position_m", site, f"one RSU per bump site ({rsu.carriageway})"
                )
            seen.add((rsu.carriageway, site))
            room = (
                site
                if rsu.carriageway == "eastbound"
                else road.length_m - site - road.physical_bump_length_m
            )
            if rsu.before_bump_m + 20.0 > room:
                raise ParameterError(
                    "rsu.before_bump_m", rsu.before_bump_m, f"at most {room - 20.0:g} m (the road)"
                )

    def rsu_site_m(self, rsu: Rsu) -> float:
        """West edge x of the bump site ``rsu`` protects [m]."""
        if rsu.bump_position_m is not None:
            return rsu.bump_position_m
        road = self.road
        return road.bump_position_m if rsu.carriageway == "eastbound" else road.westbound_bump_m

    def with_seed(self, seed: int) -> SumoScenario:
        """The same scenario with another seed."""
        sim = None if self.sim is None else replace(self.sim, seed=seed)
        return replace(self, seed=seed, sim=sim)


# Vehicle classes of the co-simulation -> the simulator's class of the same kind.
SIM_CLASS = {
    "car": "car",
    "minibus": "bus",
    "bus": "bus",
    "truck": "truck",
    "motorcycle": "motorcycle",
    "emergency": "emergency",
}


def site_scenario(scenario: SumoScenario) -> Any:
    """The simulator's scenario (:class:`rfbump.sim.scenario.Scenario`) of this site.

    For a file in the simulator's format it is that file's own scenario; for
    the co-simulation's format it is derived: the same road (the simulator's
    x along the road, y lateral, forward = eastbound with lanes at
    :math:`y = -(i + 1/2) w`), each RSU's transmitter where the SUMO network
    puts it (``lateral_offset_m`` beyond the outer lane, ``before_bump_m``
    before its bump site, the yagi facing the traffic it serves), the
    default channel, the demand's flows and mix, and ``[ivu]`` as the
    simulator's ``[ivu]`` table. The co-simulation builds the IVU's
    parameters from it with :func:`rfbump.sim.engine.make_ivu_params` (the
    site table from a commissioning survey of this scenario, by default), so
    both drivers give the same site the same IVU.
    """
    if scenario.sim is not None:
        return scenario.sim
    from rfbump.radio.antenna import YagiPattern
    from rfbump.radio.channel import ChannelParams, Transmitter
    from rfbump.sim.scenario import FlowSpec, RsuSpec
    from rfbump.sim.scenario import Scenario as SimScenario

    road = scenario.road
    w = road.lane_width_m
    n = road.lanes_per_direction
    specs = []
    for k, rsu in enumerate(scenario.rsus):
        east = rsu.carriageway == "eastbound"
        cw = 1 if east else -1
        site = scenario.rsu_site_m(rsu)
        if east:
            x = site - rsu.before_bump_m
        else:
            x = site + road.physical_bump_length_m + rsu.before_bump_m
        pattern = (
            YagiPattern(front_to_back_db=0.0, side_lobe_db=0.0)
            if rsu.antenna == "paper"
            else YagiPattern()
        )
        tx = Transmitter(
            x_m=x,
            y_m=-cw * (n * w + rsu.lateral_offset_m),
            height_m=rsu.height_m,
            boresight_deg=180.0 if east else 0.0,
            antenna=pattern,
        )
        specs.append(
            RsuSpec(
                rsu_id=k + 1,
                carriageway=cw,
                tx=tx,
                zone_speed_kmh=rsu.zone_speed_kmh,
                zone_length_m=rsu.zone_length_m,
                zone_offset_m=rsu.before_bump_m,
            )
        )
    demand = scenario.demand
    mix = tuple((SIM_CLASS.get(c.name, "car"), c.share) for c in demand.classes if c.share > 0.0)
    total_vph = demand.eastbound_vph + demand.westbound_vph

    def flow(vph: float) -> FlowSpec:
        share = vph / total_vph if total_vph > 0 else 0.0
        return FlowSpec(share=share, flow_vph=max(vph / n, 1.0), mix=mix or (("car", 1.0),))

    return SimScenario(
        name=scenario.name,
        seed=scenario.seed,
        dt_s=scenario.step_length_s,
        max_time_s=demand.duration_s,
        road_length_m=road.length_m,
        lanes_forward_m=tuple(-(i + 0.5) * w for i in range(n)),
        lanes_reverse_m=tuple((i + 0.5) * w for i in range(n)),
        rsus=tuple(specs),
        channel=ChannelParams(),
        vehicles=round(total_vph * demand.duration_s / 3600.0),
        forward=flow(demand.eastbound_vph),
        reverse=flow(demand.westbound_vph),
        release_speed_kmh=paper.MAX_SPEED_KMH,
        ivu=dict(scenario.ivu),
    )


def _clock_s(text: str, key: str, file: str) -> float:
    try:
        hours, minutes = text.split(":")
        value = int(hours) * 3600.0 + int(minutes) * 60.0
    except ValueError as exc:
        raise ScenarioError(f"expected HH:MM, got {text!r}", file=file, key=key) from exc
    if not (0.0 <= value <= 86400.0):
        raise ScenarioError(f"expected HH:MM within a day, got {text!r}", file=file, key=key)
    return value


def _table(data: dict[str, Any], key: str, file: str) -> dict[str, Any]:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise ScenarioError("expected a table", file=file, key=key)
    return value


def _build(cls: type, table: dict[str, Any], key: str, file: str) -> Any:
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - names)
    if unknown:
        raise ScenarioError(f"unknown key(s) {', '.join(unknown)}", file=file, key=key)
    try:
        return cls(**table)
    except TypeError as exc:
        raise ScenarioError(str(exc), file=file, key=key) from exc


def _classes(items: Any, file: str) -> tuple[VehicleClass, ...]:
    if not isinstance(items, list) or not items:
        raise ScenarioError("expected a non-empty list of classes", file=file, key="demand.classes")
    out = []
    for item in items:
        if not isinstance(item, dict) or "name" not in item:
            raise ScenarioError("each class needs at least a name", file=file, key="demand.classes")
        base = DEFAULT_CLASSES.get(item["name"])
        fields = dict(item)
        if base is None:
            missing = sorted(set(VehicleClass.__dataclass_fields__) - set(fields) - {"exempt"})
            if missing:
                raise ScenarioError(
                    f"class {item['name']!r} is not built in; give {', '.join(missing)}",
                    file=file,
                    key="demand.classes",
                )
            out.append(_build(VehicleClass, fields, "demand.classes", file))
        else:
            unknown = sorted(set(fields) - set(VehicleClass.__dataclass_fields__))
            if unknown:
                raise ScenarioError(
                    f"unknown key(s) {', '.join(unknown)}", file=file, key="demand.classes"
                )
            out.append(replace(base, **fields))
    return tuple(out)


def parse_scenario(data: dict[str, Any], *, name: str, file: str = "<scenario>") -> SumoScenario:
    """Validate a parsed TOML document into a :class:`SumoScenario`.

    Raises
    ------
    ScenarioError
        A missing, unknown or ill-typed key (named in the message).
    ParameterError
        A value outside its allowed range (named in the message).
    """
    known = {"seed", "name", "road", "rsu", "demand", "physical_bump", "schedule", "sumo", "ivu"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ScenarioError(f"unknown key(s) {', '.join(unknown)}", file=file)
    road = _build(Road, _table(data, "road", file), "road", file)
    rsu_items = data.get("rsu", [{}])
    if not isinstance(rsu_items, list):
        raise ScenarioError("expected [[rsu]] tables", file=file, key="rsu")
    rsus = tuple(_build(Rsu, item, "rsu", file) for item in rsu_items)
    demand_table = dict(_table(data, "demand", file))
    if "classes" in demand_table:
        demand_table["classes"] = _classes(demand_table["classes"], file)
    demand = _build(Demand, demand_table, "demand", file)
    bump = _build(PhysicalBump, _table(data, "physical_bump", file), "physical_bump", file)
    sched_table = _table(data, "schedule", file)
    unknown = sorted(set(sched_table) - {"start_clock", "school_hours"})
    if unknown:
        raise ScenarioError(f"unknown key(s) {', '.join(unknown)}", file=file, key="schedule")
    sched_kwargs: dict[str, Any] = {}
    if "start_clock" in sched_table:
        sched_kwargs["start_clock_s"] = _clock_s(
            str(sched_table["start_clock"]), "schedule.start_clock", file
        )
    if "school_hours" in sched_table:
        windows = []
        for item in sched_table["school_hours"]:
            try:
                start, end = str(item).split("-")
            except ValueError as exc:
                raise ScenarioError(
                    f"expected HH:MM-HH:MM, got {item!r}", file=file, key="schedule.school_hours"
                ) from exc
            windows.append(
                (
                    _clock_s(start, "schedule.school_hours", file),
                    _clock_s(end, "schedule.school_hours", file),
                )
            )
        sched_kwargs["school_hours"] = tuple(windows)
    schedule = Schedule(**sched_kwargs)
    sumo_table = _table(data, "sumo", file)
    unknown = sorted(set(sumo_table) - {"step_length_s"})
    if unknown:
        raise ScenarioError(f"unknown key(s) {', '.join(unknown)}", file=file, key="sumo")
    ivu_table = dict(_table(data, "ivu", file))
    seed = data.get("seed", 1)
    if not isinstance(seed, int):
        raise ScenarioError("expected an integer", file=file, key="seed")
    return SumoScenario(
        name=str(data.get("name", name)),
        seed=seed,
        road=road,
        rsus=rsus,
        demand=demand,
        physical_bump=bump,
        schedule=schedule,
        step_length_s=float(sumo_table.get("step_length_s", 0.1)),
        ivu=ivu_table,
    )


def load_scenario(path: str | pathlib.Path) -> SumoScenario:
    """Read and validate a scenario TOML file.

    Raises
    ------
    ScenarioError
        The file is missing, not TOML, or does not validate.
    """
    p = pathlib.Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"cannot read: {exc.strerror}", file=str(p)) from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"not valid TOML: {exc}", file=str(p)) from exc
    if SIM_FORMAT_KEYS & set(data):
        scenario = from_sim_toml(data, file=str(p))
    else:
        scenario = parse_scenario(data, name=p.stem, file=str(p))
    check_ivu(scenario, file=str(p))
    return scenario


def check_ivu(scenario: SumoScenario, file: str = "<scenario>") -> Any:
    """Build the IVU's parameters as the simulator does (and so validate ``[ivu]``).

    Raises
    ------
    ScenarioError
        ``[ivu]`` names an unknown field or a value out of range.
    """
    from rfbump.sim.engine import make_ivu_params

    try:
        return make_ivu_params(site_scenario(scenario))
    except ScenarioError as exc:
        if exc.file is not None:
            raise
        raise ScenarioError(str(exc), file=file) from exc


# Keys only the simulator's scenario format (rfbump.sim.scenario) has.
SIM_FORMAT_KEYS = {"rsus", "traffic", "channel", "dt_s", "max_time_s", "vehicles"}
_SIM_SUMO_KEYS = {
    "penetration",
    "step_length_s",
    "speed_limit_kmh",
    "start_clock",
    "school_hours",
    "crossing_speed_median_kmh",
    "crossing_speed_gsd",
    "physical_bump_length_m",
}


def from_sim_toml(data: dict[str, Any], *, file: str = "<scenario>") -> SumoScenario:
    """Map a simulator scenario (issue 5's format) onto a SUMO scenario.

    The simulator's own parser (:func:`rfbump.sim.scenario.parse_scenario`)
    validates the file; an optional ``[sumo]`` table adds what only the
    co-simulation needs (``penetration``, ``step_length_s``,
    ``speed_limit_kmh``, ``start_clock``, ``school_hours``, the physical
    bump's ``crossing_speed_median_kmh``, ``crossing_speed_gsd`` and
    ``physical_bump_length_m``). The mapping:

    - road length and lanes per carriageway (the larger of the two), forward
      = eastbound, reverse = westbound;
    - each RSU's bump site is its zone start (``x_m`` plus or minus
      ``zone_offset_m``): a carriageway's first site is its own, further
      sites (a second RSU on a carriageway, as in ``two_rsus.toml``) span the
      road (a physical bump there on both carriageways); the radios, the
      channel and the IVU stay the simulator's (:func:`site_scenario`);
    - the demand: the flow per lane times the lanes, per carriageway, for as
      long as it takes to send ``vehicles`` vehicles on average; the class mix
      of both carriageways weighted by their shares;
    - the ``[ivu]`` table goes to the controller's parameters unchanged.

    Raises
    ------
    ScenarioError
        The file does not validate, or uses what the co-simulation cannot
        represent (two RSUs announcing the same zone, an unknown class).
    """
    from rfbump.sim.scenario import parse_scenario as parse_sim

    doc = dict(data)
    extra = doc.pop("sumo", {})
    if not isinstance(extra, dict):
        raise ScenarioError("expected a table", file=file, key="sumo")
    unknown = sorted(set(extra) - _SIM_SUMO_KEYS)
    if unknown:
        raise ScenarioError(f"unknown key(s) {', '.join(unknown)}", file=file, key="sumo")
    sim = parse_sim(doc, source=file)
    if sim.positioning not in POSITIONING:
        raise ScenarioError(
            f"{sim.positioning!r} is not modelled in the co-simulation, which positions by "
            f"RSSI only; allowed: {', '.join(POSITIONING)}",
            file=file,
            key="positioning",
        )
    lanes = max(len(sim.lanes_forward_m), len(sim.lanes_reverse_m), 1)
    # SUMO's lanes where the simulator's are: lane centres at (i + 1/2) w.
    offsets = [abs(y) for y in sim.lanes_forward_m + sim.lanes_reverse_m]
    lane_width = min(max(2.0 * min(offsets), 2.5), 4.5) if offsets else SUMO_LANE_WIDTH_M
    bump_len = float(extra.get("physical_bump_length_m", 4.0))
    rsus: list[Rsu] = []
    bump_x: dict[str, list[float]] = {"eastbound": [], "westbound": []}
    for spec in sim.rsus:
        cw = "eastbound" if spec.carriageway > 0 else "westbound"
        start = spec.zone_start_m
        site = start if cw == "eastbound" else start - bump_len
        if any(math.isclose(site, x) for x in bump_x[cw]):
            same = ", ".join(
                str(r.rsu_id)
                for r in sim.rsus
                if r.carriageway == spec.carriageway and math.isclose(r.zone_start_m, start)
            )
            raise ScenarioError(
                f"RSUs {same} announce the same zone on one carriageway", file=file, key="rsus"
            )
        bump_x[cw].append(site)
        lateral = max(abs(spec.tx.y_m) - lanes * lane_width, 0.0)
        rsus.append(
            Rsu(
                carriageway=cw,
                before_bump_m=spec.zone_offset_m,
                zone_speed_kmh=spec.zone_speed_kmh,
                zone_length_m=spec.zone_length_m,
                lateral_offset_m=min(lateral, 20.0),
                height_m=min(max(spec.tx.height_m, 0.3), 20.0),
                bump_position_m=site,
            )
        )
    # Each carriageway's first site is its own; any further sites span the road.
    east_sites = sorted(bump_x["eastbound"])
    west_sites = sorted(bump_x["westbound"], reverse=True)  # first met driving west
    first_any = (east_sites or west_sites or [sim.road_length_m / 2.0])[0]
    east = east_sites[0] if east_sites else first_any
    west = west_sites[0] if west_sites else east
    more = sorted(set(east_sites[1:] + west_sites[1:]) - {east, west})
    speeds = [f.speed_kmh for f in (sim.forward, sim.reverse) if f.speed_kmh is not None]
    road = Road(
        length_m=sim.road_length_m,
        lanes_per_direction=lanes,
        speed_limit_kmh=float(extra.get("speed_limit_kmh", max(speeds) if speeds else 100.0)),
        bump_position_m=east,
        physical_bump_length_m=bump_len,
        westbound_bump_position_m=None if west == east else west,
        lane_width_m=lane_width,
        more_bump_positions_m=tuple(more),
    )
    n_f = len(sim.lanes_forward_m)
    n_r = len(sim.lanes_reverse_m)
    east_vph = sim.forward.flow_vph * n_f if sim.forward.share > 0 else 0.0
    west_vph = sim.reverse.flow_vph * n_r if sim.reverse.share > 0 else 0.0
    total_vph = east_vph + west_vph
    if total_vph <= 0.0:
        raise ScenarioError("no traffic on either carriageway", file=file, key="traffic")
    duration = max(10.0, sim.vehicles / total_vph * 3600.0)
    mix: dict[str, float] = {}
    for flow, vph in ((sim.forward, east_vph), (sim.reverse, west_vph)):
        total = sum(w for _, w in flow.mix) or 1.0
        for name, w in flow.mix:
            mix[name] = mix.get(name, 0.0) + vph / total_vph * w / total
    classes = []
    for name, share in sorted(mix.items()):
        if name not in DEFAULT_CLASSES:
            raise ScenarioError(
                f"class {name!r} has no SUMO counterpart (known: {', '.join(DEFAULT_CLASSES)})",
                file=file,
                key="traffic.mix",
            )
        classes.append(replace(DEFAULT_CLASSES[name], share=share))
    demand = Demand(
        duration_s=duration,
        eastbound_vph=east_vph,
        westbound_vph=west_vph,
        penetration=float(extra.get("penetration", 1.0)),
        classes=tuple(classes),
    )
    sched = parse_scenario(
        {
            "schedule": {k: extra[k] for k in ("start_clock", "school_hours") if k in extra},
        },
        name=sim.name,
        file=file,
    ).schedule
    bump = PhysicalBump(
        crossing_speed_median_kmh=float(extra.get("crossing_speed_median_kmh", 12.0)),
        crossing_speed_gsd=float(extra.get("crossing_speed_gsd", 1.4)),
    )
    return SumoScenario(
        name=sim.name,
        seed=sim.seed,
        road=road,
        rsus=tuple(rsus),
        demand=demand,
        physical_bump=bump,
        schedule=sched,
        step_length_s=float(extra.get("step_length_s", sim.dt_s)),
        sim=sim,
    )


SUMO_LANE_WIDTH_M = 3.2  # netconvert's default lane width
