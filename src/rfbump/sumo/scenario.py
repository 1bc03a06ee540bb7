"""The SUMO co-simulation's view of a scenario: its road, RSUs and demand.

The co-simulation reads the same scenario files as the simulator and the
hardware-in-the-loop rig (:mod:`rfbump.sim.scenario`, loaded by
:func:`rfbump.scenarios.load`), with an optional ``[sumo]`` table for what
only it needs (the share of vehicles with an IVU, SUMO's step, the demand's
duration and vehicle types, the physical bump, the school-hours clock:
:mod:`rfbump.sim.cosim`). :func:`cosim_plan` derives from that one scenario
the frozen plan the network builder and the runner take
(:class:`SumoScenario`): a straight two-way road with both carriageways
(forward = eastbound, reverse = westbound), its bump sites, the RSUs at
them and Poisson demand per carriageway. The radios, the channel and the
IVU stay the scenario's own (``SumoScenario.sim``), built exactly as
``rfbump simulate`` builds them. Speeds are km/h in files and m/s inside.

:func:`two_way_road` goes the other way for code (tests, benchmarks): it
writes a generated road (a :class:`Road`, its :class:`Rsu` s and a
:class:`Demand`) as one scenario, and ``cosim_plan(two_way_road(...))``
gives that road back.

The co-simulation positions by RSSI (the simulator's ``positioning =
"rssi"``); a scenario asking for ``"marker"`` or ``"gnss"`` is refused.
"""

from __future__ import annotations

import itertools
import math
import pathlib
from dataclasses import dataclass, field, replace
from typing import Any

from rfbump import paper
from rfbump.errors import ParameterError, ScenarioError
from rfbump.sim.cosim import DEFAULT_CLASSES, CosimSpec, PhysicalBump, Schedule, VehicleClass
from rfbump.sim.scenario import Scenario
from rfbump.units import kmh_to_mps

__all__ = [
    "DEFAULT_CLASSES",
    "Demand",
    "PhysicalBump",
    "Road",
    "Rsu",
    "Schedule",
    "SumoScenario",
    "VehicleClass",
    "cosim_plan",
    "load_scenario",
    "two_way_road",
]

CARRIAGEWAYS = ("eastbound", "westbound")
#: The simulator's ``positioning`` modes the co-simulation models.
POSITIONING = ("rssi",)
# "paper": the full 15 dBi toward the vehicle, as the paper's eq. (4) assumes
# (no pattern floor); "yagi": rfbump's 20-degree yagi pattern with its
# front-to-back and side-lobe floors.
ANTENNAS = ("paper", "yagi")
SUMO_LANE_WIDTH_M = 3.2  # netconvert's default lane width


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

    def site_of(self, rsu: Rsu) -> float:
        """West edge x of the bump site ``rsu`` protects [m]."""
        if rsu.bump_position_m is not None:
            return rsu.bump_position_m
        return self.bump_position_m if rsu.carriageway == "eastbound" else self.westbound_bump_m

    def check_rsus(self, rsus: tuple[Rsu, ...]) -> None:
        """Each RSU at one of its carriageway's bump sites, one per site, with room before it.

        Raises
        ------
        ParameterError
            Naming the RSU's key.
        """
        seen = set()
        for rsu in rsus:
            site = self.site_of(rsu)
            sites = self.sites_m(rsu.carriageway)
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
                else self.length_m - site - self.physical_bump_length_m
            )
            if rsu.before_bump_m + 20.0 > room:
                raise ParameterError(
                    "rsu.before_bump_m", rsu.before_bump_m, f"at most {room - 20.0:g} m (the road)"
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
        expected = (self.eastbound_vph + self.westbound_vph) * self.duration_s / 3600.0
        if round(expected) < 1:
            raise ParameterError(
                "demand: vehicles in all, (eastbound_vph + westbound_vph) x duration_s / 3600",
                expected,
                "at least one (above 0.5)",
            )
        if not (0.0 <= self.penetration <= 1.0):
            raise ParameterError("demand.penetration", self.penetration, "[0, 1]")
        if not self.classes:
            raise ParameterError("demand.classes", [], "at least one class")
        total = sum(c.share for c in self.classes)
        if not math.isclose(total, 1.0, abs_tol=1e-6):
            raise ParameterError("demand.classes (sum of shares)", total, "1.0")


@dataclass(frozen=True)
class SumoScenario:
    """The co-simulation's plan of one scenario (see the module docstring).

    Built by :func:`cosim_plan`, never read from a file: ``sim`` is the
    scenario, ``road``, ``rsus`` and ``demand`` what SUMO is given of it.
    """

    sim: Scenario
    road: Road = field(default_factory=Road)
    rsus: tuple[Rsu, ...] = field(default_factory=lambda: (Rsu(),))
    demand: Demand = field(default_factory=Demand)

    def __post_init__(self) -> None:
        if self.sim.positioning not in POSITIONING:
            raise ParameterError(
                "positioning",
                self.sim.positioning,
                " | ".join(POSITIONING) + " (the co-simulation positions by RSSI only: "
                "it does not model markers or GNSS receivers)",
            )
        if not (0 <= self.seed < 2**31):
            raise ParameterError("seed", self.seed, "[0, 2^31)")
        self.road.check_rsus(self.rsus)

    @property
    def name(self) -> str:
        """The scenario's name."""
        return self.sim.name

    @property
    def seed(self) -> int:
        """The scenario's seed (demand, radio, IVU draws)."""
        return self.sim.seed

    @property
    def physical_bump(self) -> PhysicalBump:
        """The physical bump's crossing speeds (``[sumo]``)."""
        return self.sim.sumo.bump

    @property
    def schedule(self) -> Schedule:
        """The clock and school hours of the ``rf_school`` arm (``[sumo]``)."""
        return self.sim.sumo.schedule

    @property
    def step_length_s(self) -> float:
        """SUMO's step [s] (``[sumo] step_length_s``, else the scenario's ``dt_s``)."""
        step = self.sim.sumo.step_length_s
        return self.sim.dt_s if step is None else step

    def with_seed(self, seed: int) -> SumoScenario:
        """The same scenario with another seed."""
        return cosim_plan(replace(self.sim, seed=seed))

    def with_penetration(self, share: float) -> SumoScenario:
        """The same scenario with another share of vehicles with an IVU, in [0, 1]."""
        return cosim_plan(replace(self.sim, sumo=replace(self.sim.sumo, penetration=share)))


# Vehicle classes of the co-simulation -> the simulator's class of the same kind.
SIM_CLASS = {
    "car": "car",
    "minibus": "bus",
    "bus": "bus",
    "truck": "truck",
    "motorcycle": "motorcycle",
    "emergency": "emergency",
}


def two_way_road(
    *,
    name: str = "default",
    seed: int = 1,
    road: Road | None = None,
    rsus: tuple[Rsu, ...] | None = None,
    demand: Demand | None = None,
    physical_bump: PhysicalBump | None = None,
    schedule: Schedule | None = None,
    step_length_s: float = 0.1,
    ivu: dict[str, Any] | None = None,
) -> Scenario:
    """A generated two-way road as one scenario (the inverse of :func:`cosim_plan`).

    The simulator's x along the road, y lateral, forward = eastbound with
    lanes at :math:`y = -(i + 1/2) w`; each RSU's transmitter
    ``lateral_offset_m`` beyond the outer lane, ``before_bump_m`` before its
    bump site, the yagi facing the traffic it serves; the default channel;
    the demand's flows and mix; what only SUMO needs in ``[sumo]``.
    """
    from rfbump.radio.antenna import YagiPattern
    from rfbump.radio.channel import ChannelParams, Transmitter
    from rfbump.sim.scenario import FlowSpec, RsuSpec

    road = road or Road()
    rsus = (Rsu(),) if rsus is None else rsus
    demand = demand or Demand()
    w = road.lane_width_m
    n = road.lanes_per_direction
    road.check_rsus(rsus)
    specs = []
    for k, rsu in enumerate(rsus):
        east = rsu.carriageway == "eastbound"
        cw = 1 if east else -1
        site = road.site_of(rsu)
        x = (
            site - rsu.before_bump_m
            if east
            else site + road.physical_bump_length_m + rsu.before_bump_m
        )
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
    mix = tuple((SIM_CLASS.get(c.name, "car"), c.share) for c in demand.classes if c.share > 0.0)
    total_vph = demand.eastbound_vph + demand.westbound_vph

    def flow(vph: float) -> FlowSpec:
        share = vph / total_vph if total_vph > 0 else 0.0
        return FlowSpec(share=share, flow_vph=max(vph / n, 1.0), mix=mix or (("car", 1.0),))

    return Scenario(
        name=name,
        seed=seed,
        dt_s=step_length_s,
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
        ivu=dict(ivu or {}),
        sumo=CosimSpec(
            penetration=demand.penetration,
            step_length_s=step_length_s,
            speed_limit_kmh=road.speed_limit_kmh,
            duration_s=demand.duration_s,
            classes=tuple(demand.classes),
            physical_bump_length_m=road.physical_bump_length_m,
            bump=physical_bump or PhysicalBump(),
            schedule=schedule or Schedule(),
        ),
    )


def _classes(spec: CosimSpec, mix: dict[str, float], file: str) -> tuple[VehicleClass, ...]:
    """SUMO's vehicle types: ``[sumo] classes``, else the traffic mix's counterparts."""
    if spec.classes:
        return spec.classes
    out = []
    for name, share in sorted(mix.items()):
        if name not in DEFAULT_CLASSES:
            raise ScenarioError(
                f"class {name!r} has no SUMO counterpart (known: {', '.join(DEFAULT_CLASSES)});"
                " name SUMO's types in [sumo] classes",
                file=file,
                key="traffic.mix",
            )
        out.append(replace(DEFAULT_CLASSES[name], share=share))
    return tuple(out)


def _rsus_and_road(sim: Scenario, file: str) -> tuple[list[Rsu], Road]:
    """Each RSU's bump site (its zone start) and the road carrying them."""
    spec = sim.sumo
    lanes = max(len(sim.lanes_forward_m), len(sim.lanes_reverse_m), 1)
    # SUMO's lanes where the simulator's are: lane centres at (i + 1/2) w.
    offsets = [abs(y) for y in sim.lanes_forward_m + sim.lanes_reverse_m]
    lane_width = min(max(2.0 * min(offsets), 2.5), 4.5) if offsets else SUMO_LANE_WIDTH_M
    bump_len = spec.physical_bump_length_m
    rsus: list[Rsu] = []
    bump_x: dict[str, list[float]] = {"eastbound": [], "westbound": []}
    for rs in sim.rsus:
        cw = "eastbound" if rs.carriageway > 0 else "westbound"
        start = rs.zone_start_m
        site = start if cw == "eastbound" else start - bump_len
        if any(math.isclose(site, x) for x in bump_x[cw]):
            same = ", ".join(
                str(r.rsu_id)
                for r in sim.rsus
                if r.carriageway == rs.carriageway and math.isclose(r.zone_start_m, start)
            )
            raise ScenarioError(
                f"RSUs {same} announce the same zone on one carriageway", file=file, key="rsus"
            )
        bump_x[cw].append(site)
        lateral = max(abs(rs.tx.y_m) - lanes * lane_width, 0.0)
        pattern = rs.tx.antenna
        flat = pattern.front_to_back_db == 0.0 and pattern.side_lobe_db == 0.0
        rsus.append(
            Rsu(
                carriageway=cw,
                before_bump_m=rs.zone_offset_m,
                zone_speed_kmh=rs.zone_speed_kmh,
                zone_length_m=rs.zone_length_m,
                lateral_offset_m=min(lateral, 20.0),
                height_m=min(max(rs.tx.height_m, 0.3), 20.0),
                antenna="paper" if flat else "yagi",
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
    limit = spec.speed_limit_kmh
    road = Road(
        length_m=sim.road_length_m,
        lanes_per_direction=lanes,
        speed_limit_kmh=limit if limit is not None else (max(speeds) if speeds else 100.0),
        bump_position_m=east,
        physical_bump_length_m=bump_len,
        westbound_bump_position_m=None if west == east else west,
        lane_width_m=lane_width,
        more_bump_positions_m=tuple(more),
    )
    return rsus, road


def cosim_plan(sim: Scenario, *, file: str = "<scenario>") -> SumoScenario:
    """The co-simulation's plan of a scenario (the module docstring says what it takes).

    - road length and lanes per carriageway (the larger of the two), forward
      = eastbound, reverse = westbound;
    - each RSU's bump site is its zone start (``x_m`` plus or minus
      ``zone_offset_m``): a carriageway's first site is its own, further
      sites (a second RSU on a carriageway, as in ``two_rsus.toml``) span the
      road (a physical bump there on both carriageways);
    - the demand: the flow per lane times the lanes, per carriageway, for
      ``[sumo] duration_s`` or as long as it takes to send ``vehicles``
      vehicles on average; ``[sumo] classes``, else the class mix of both
      carriageways weighted by their shares.

    Raises
    ------
    ScenarioError
        What the co-simulation cannot represent (two RSUs announcing the same
        zone, a class with no SUMO counterpart, a mode other than RSSI), or a
        plan out of range, named with ``file``.
    """
    if sim.positioning not in POSITIONING:
        raise ScenarioError(
            f"{sim.positioning!r} is not modelled in the co-simulation, which positions by "
            f"RSSI only; allowed: {', '.join(POSITIONING)}",
            file=file,
            key="positioning",
        )
    try:
        rsus, road = _rsus_and_road(sim, file)
        n_f = len(sim.lanes_forward_m)
        n_r = len(sim.lanes_reverse_m)
        east_vph = sim.forward.flow_vph * n_f if sim.forward.share > 0 else 0.0
        west_vph = sim.reverse.flow_vph * n_r if sim.reverse.share > 0 else 0.0
        total_vph = east_vph + west_vph
        if total_vph <= 0.0:
            raise ScenarioError("no traffic on either carriageway", file=file, key="traffic")
        duration = sim.sumo.duration_s
        if duration is None:
            duration = max(10.0, sim.vehicles / total_vph * 3600.0)
        mix: dict[str, float] = {}
        for flow, vph in ((sim.forward, east_vph), (sim.reverse, west_vph)):
            total = sum(w for _, w in flow.mix) or 1.0
            for name, w in flow.mix:
                mix[name] = mix.get(name, 0.0) + vph / total_vph * w / total
        demand = Demand(
            duration_s=duration,
            eastbound_vph=east_vph,
            westbound_vph=west_vph,
            penetration=sim.sumo.penetration,
            classes=_classes(sim.sumo, mix, file),
        )
        return SumoScenario(sim=sim, road=road, rsus=tuple(rsus), demand=demand)
    except ParameterError as exc:
        raise ScenarioError(
            f"{exc.value!r} is out of range for the co-simulation: allowed {exc.allowed}",
            file=file,
            key=exc.name,
        ) from exc


# Top-level tables of the co-simulation's former file format (before the one scenario format).
_FORMER_KEYS = ("rsu", "demand", "physical_bump", "schedule")


def load_scenario(path: str | pathlib.Path) -> SumoScenario:
    """Read a scenario (a file, or a shipped scenario's name) and plan its co-simulation.

    Raises
    ------
    ScenarioError
        The file is missing, not TOML, does not validate, or cannot be co-simulated.
    """
    from rfbump.scenarios import load
    from rfbump.sim.engine import make_ivu_params

    try:
        sim = load(path)
    except ScenarioError as exc:
        top = (exc.key or "").split(".")[0]
        if top in _FORMER_KEYS:
            raise ScenarioError(
                "a table of the co-simulation's former file format; rfbump sumo now reads "
                "the simulator's scenario format, with a [sumo] table for SUMO's own keys (see "
                "docs/guide/sumo.md and src/rfbump/sumo/scenarios/highway.toml)",
                file=exc.file,
                key=exc.key,
            ) from exc
        raise
    plan_ = cosim_plan(sim, file=str(path))
    try:
        make_ivu_params(sim)  # validates [ivu] as the simulator does
    except ScenarioError as exc:
        if exc.file is not None:
            raise
        raise ScenarioError(str(exc), file=str(path)) from exc
    return plan_
