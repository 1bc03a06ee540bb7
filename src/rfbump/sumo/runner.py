"""Run one arm of the co-simulation in-process through libsumo.

Arms, all on the same network, demand and seeds:

``none``
    No bump: SUMO's own car following (Krauss) on the open road.
``physical``
    A physical bump on both carriageways, modelled with SUMO's means: the
    bump is its own short edge (``road.physical_bump_length_m``) whose lane
    speed limit is the largest crossing speed; each vehicle's crossing speed
    :math:`v_i` is drawn from the log-normal of
    :class:`~rfbump.sumo.scenario.PhysicalBump`, and from its braking point
    its SUMO speed factor is :math:`v_i / v_{lane}` (restored once its rear
    has left the bump). SUMO's
    look-ahead then brakes it to the bump's speed before the bump (at the
    vType's ``decel``, emergency braking if it must) and it accelerates
    after, like a driver who knows the bump.
``rf``
    The RF bump: every equipped vehicle runs the IVU controller
    (:func:`rfbump.ivu.controller.step`) each step with the RSSI of each RSU
    from rfbump's channel models at SUMO's positions; the commanded limit
    reaches SUMO through ``vehicle.setMaxSpeed`` (see below).
``rf_school``
    As ``rf`` with the RSUs transmitting only in school hours.

Why ``setMaxSpeed``: the IVU commands a speed *limiter*, an upper bound.
``setMaxSpeed`` is exactly that in SUMO: the vehicle keeps its own car
following, gaps and dawdling below the bound, brakes (up to its emergency
deceleration) when the bound drops below its speed, and returns to normal
driving when the bound is lifted. ``setSpeed`` instead imposes a speed
(the vehicle tries to *reach* it, and keeps it until released with -1,
overriding the driver model), and ``slowDown`` is a timed ramp after which
the vehicle resumes normal driving (eclipse-sumo/sumo#9235), so it would
have to be reissued every step and it overshoots its duration by a step
(eclipse-sumo/sumo#7361).
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import pathlib
import sys
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from rfbump import paper
from rfbump.errors import BackendUnavailableError, ParameterError, ScenarioError
from rfbump.sumo import metrics as sm
from rfbump.sumo.network import (
    QUEUE_UPSTREAM_M,
    DemandVehicle,
    RoadNetwork,
    draw_demand,
    sumo_binary,
    write_network,
    write_queue_detectors,
    write_routes,
)
from rfbump.sumo.scenario import SumoScenario, VehicleClass, site_scenario
from rfbump.units import kmh_to_mps, mps_to_kmh

ARMS = ("none", "physical", "rf", "rf_school")
HARD_BRAKE_MPS2 = 3.0  # about 0.3 g, the usual telematics threshold
TTC_THRESHOLD_S = 3.0
DRAC_THRESHOLD_MPS2 = 3.35  # Archer (2005)
MAX_DRAIN_S = 1800.0
# Queue detectors (E2): a vehicle counts as halting below 15 km/h (SUMO's
# default, 5 km/h, would miss the RF zone's 6 km/h crawl), halting vehicles
# less than 10 m apart form one queue (SUMO's default jam gap).
QUEUE_SPEED_MPS = 15.0 / 3.6
QUEUE_GAP_M = 10.0
PROFILE_BIN_M = 5.0
PROFILE_RANGE_M = 600.0
RELEASE_TOL = 0.999
CW_CODE = {"eastbound": 0, "westbound": 1, "served": 0, "other": 1}
FloatArray = npt.NDArray[np.float64]


def _libsumo() -> Any:
    # libsumo warns on stdout at import when pyarrow's version differs from
    # the one it was built against (it only matters for Parquet outputs, which
    # rfbump does not use); keep stdout clean for --json.
    try:
        with contextlib.redirect_stdout(sys.stderr):
            import libsumo
    except ImportError as exc:
        raise BackendUnavailableError(
            "libsumo is not installed: pip install 'rfbump[sumo]'"
        ) from exc
    return libsumo


@dataclass(frozen=True)
class Prepared:
    """Network, demand and layout shared by every arm of one run."""

    scenario: SumoScenario
    out_dir: pathlib.Path
    layout: RoadNetwork | None
    routes_file: pathlib.Path
    vehicles: dict[str, DemandVehicle]
    net_file: pathlib.Path | None = None
    site: UserSite | None = None

    @property
    def carriageways(self) -> tuple[str, str]:
        """Labels of the two vehicle groups: the generated road's carriageways,
        or, on a user network, vehicles whose route passes the RSU's edge and the rest."""
        return ("eastbound", "westbound") if self.site is None else ("served", "other")

    @property
    def network_file(self) -> pathlib.Path:
        """The ``.net.xml`` SUMO runs on."""
        if self.layout is not None:
            return self.layout.net_file
        assert self.net_file is not None
        return self.net_file

    @property
    def bump_length_m(self) -> float:
        """Length of the bump site counted as "on the bump" [m]."""
        return self.scenario.road.physical_bump_length_m

    def vclass(self, name: str) -> VehicleClass:
        """The scenario's vehicle class of that name."""
        for c in self.scenario.demand.classes:
            if c.name == name:
                return c
        raise ParameterError("vehicle class", name, "a class of the scenario's demand")

    def along_m(self, carriageway: str, x_m: float) -> float:
        """Distance along a carriageway from its start [m]."""
        return x_m if carriageway == "eastbound" else self.scenario.road.length_m - x_m

    def sites_along_m(self, carriageway: str) -> tuple[float, ...]:
        """Starts of a carriageway's bump sites along it, in driving order [m].

        On a user network: the one site on the RSU's edge, at 0 (positions
        there are measured from it).
        """
        lay = self.layout
        if lay is None:
            return (0.0,)
        length = self.scenario.road.length_m
        if carriageway == "eastbound":
            return tuple(lo for lo, _ in lay.bump_x_m[carriageway])
        return tuple(length - hi for _, hi in lay.bump_x_m[carriageway])

    def bump_along_m(self, carriageway: str) -> float:
        """Start of a carriageway's first bump site along it [m]."""
        return self.sites_along_m(carriageway)[0]

    def site_table(self) -> tuple[FloatArray, FloatArray]:
        """Sites (by carriageway code) and the zone length of each site's RSU.

        Returns ``(starts, zones)``, shapes ``(2, s)``: each carriageway's site
        starts along it in driving order [m], padded with +inf, and the zone
        length [m] of the RSU protecting that site (NaN: none).
        """
        sc = self.scenario
        groups = self.carriageways
        sites = [self.sites_along_m(cw) for cw in groups]
        width = max(len(x) for x in sites)
        starts = np.full((2, width), np.inf)
        zones = np.full((2, width), np.nan)
        for code, xs in enumerate(sites):
            starts[code, : len(xs)] = xs
        if self.site is not None:
            zones[0, 0] = sc.rsus[0].zone_length_m
            return starts, zones
        length = sc.road.length_m
        for r in sc.rsus:
            code = CW_CODE[r.carriageway]
            lo = sc.rsu_site_m(r)
            along = lo if r.carriageway == "eastbound" else length - lo - self.bump_length_m
            j = int(np.argmin(np.abs(starts[code] - along)))
            zones[code, j] = r.zone_length_m
        return starts, zones


@dataclass(frozen=True)
class UserSite:
    """Where the RSU and the bump site are on a user's network.

    Attributes
    ----------
    edge
        The edge the RSU stands beside (right of its lane 0).
    rsu_pos_m
        RSU position along ``edge`` [m].
    bump_pos_m
        Start of the bump site along ``edge`` [m]: ``rsu_pos_m`` plus the
        scenario RSU's ``before_bump_m``.
    """

    edge: str
    rsu_pos_m: float
    bump_pos_m: float


def prepare_user_network(
    scenario: SumoScenario,
    out_dir: pathlib.Path,
    net_file: pathlib.Path,
    routes_file: pathlib.Path,
    rsu_edge: str,
    rsu_pos_m: float,
) -> Prepared:
    """Use the user's network and routes, with the scenario's first RSU on ``rsu_edge``.

    The bump site is ``before_bump_m`` past the RSU on the same edge.
    Vehicles whose route contains ``rsu_edge`` are the served group; the
    demand, classes and flows of the scenario are not used (the routes
    are), its penetration rate, seed, RSU and IVU settings are.

    Raises
    ------
    ScenarioError
        A file is missing, the edge does not exist, or the bump site does not
        fit on the edge.
    """
    for path, what in ((net_file, "--net"), (routes_file, "--routes")):
        if not path.is_file():
            raise ScenarioError(f"{path}: no such file", key=what)
    try:
        import sumolib
    except ImportError as exc:
        raise BackendUnavailableError(
            "sumolib is not installed: pip install 'rfbump[sumo]'"
        ) from exc
    try:
        net = sumolib.net.readNet(str(net_file))
    except Exception as exc:  # sumolib raises plain exceptions on bad XML
        raise ScenarioError(f"cannot read the network: {exc}", file=str(net_file)) from exc
    if not net.hasEdge(rsu_edge):
        raise ScenarioError(f"no edge {rsu_edge!r} in the network", key="--rsu-edge")
    length = float(net.getEdge(rsu_edge).getLength())
    rsu = scenario.rsus[0]
    bump = rsu_pos_m + rsu.before_bump_m
    if not (rsu_pos_m >= 0.0 and bump <= length):
        raise ScenarioError(
            f"RSU at {rsu_pos_m:g} m plus {rsu.before_bump_m:g} m to the bump does not fit "
            f"on edge {rsu_edge!r} ({length:.1f} m)",
            key="--rsu-pos",
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    return Prepared(
        scenario=scenario,
        out_dir=out_dir,
        layout=None,
        routes_file=routes_file,
        vehicles={},
        net_file=net_file,
        site=UserSite(edge=rsu_edge, rsu_pos_m=rsu_pos_m, bump_pos_m=bump),
    )


def equipped_draw(seed: int, vehicle_id: str, penetration: float) -> bool:
    """Whether a vehicle carries an IVU: a uniform draw keyed by seed and id.

    Keyed rather than sequential so that the same vehicle is equipped in every
    arm whatever the order SUMO inserts vehicles in.
    """
    digest = hashlib.blake2b(f"{seed}:{vehicle_id}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big") / 2.0**64 < penetration


def prepare(scenario: SumoScenario, out_dir: pathlib.Path) -> Prepared:
    """Generate the network and the demand of ``scenario`` under ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    layout = write_network(scenario, out_dir)
    vehicles = draw_demand(scenario)
    routes = write_routes(scenario, vehicles, out_dir, layout)
    return Prepared(
        scenario=scenario,
        out_dir=out_dir,
        layout=layout,
        routes_file=routes,
        vehicles={v.vehicle_id: v for v in vehicles},
    )


@dataclass
class ArmResult:
    """Metrics (JSON-ready) and per-vehicle traces of one arm."""

    arm: str
    metrics: dict[str, Any]
    bump_speed_kmh: dict[str, float] = field(default_factory=dict)
    zone_max_kmh: dict[str, float] = field(default_factory=dict)
    min_limit_kmh: dict[str, float] = field(default_factory=dict)
    released_after_m: dict[str, float] = field(default_factory=dict)
    release_start_m: dict[str, float] = field(default_factory=dict)
    durations_s: dict[str, float] = field(default_factory=dict)
    timing_s: dict[str, float] = field(default_factory=dict)
    profile: dict[str, dict[str, list[float]]] = field(default_factory=dict)
    samples: dict[str, dict[str, list[float]]] = field(default_factory=dict)
    # The IVU's limiter commands as SUMO got them, (time [s], vehicle, max
    # speed [m/s]): benchmarks replay them to time SUMO on the same traffic.
    commands: list[tuple[float, str, float]] = field(default_factory=list)
    # RF arms: how many times each limited vehicle's limit was lifted (once
    # per zone it was slowed for); physical arm: bump sites crossed.
    episodes: dict[str, int] = field(default_factory=dict)


def _sumo_args(prep: Prepared, arm_dir: pathlib.Path, end_s: float, ssm: bool = True) -> list[str]:
    """SUMO's command line for one arm (``ssm=False`` only for benchmarks)."""
    sc = prep.scenario
    args = [
        sumo_binary("sumo"),
        "--net-file",
        str(prep.network_file),
        "--route-files",
        str(prep.routes_file),
        "--step-length",
        f"{sc.step_length_s:g}",
        "--seed",
        str(sc.seed),
        "--end",
        f"{end_s:g}",
        "--no-step-log",
        "true",
        "--no-warnings",
        "true",
        "--duration-log.disable",
        "true",
        "--tripinfo-output",
        str(arm_dir / "tripinfo.xml"),
        "--tripinfo-output.write-unfinished",
        "true",
        "--device.emissions.probability",
        "1",
        "--statistic-output",
        str(arm_dir / "statistics.xml"),
        "--collision.action",
        "warn",
    ]
    if ssm:
        args += [
            "--device.ssm.probability",
            "1",
            "--device.ssm.measures",
            "TTC DRAC",
            "--device.ssm.thresholds",
            f"{TTC_THRESHOLD_S:g} {DRAC_THRESHOLD_MPS2:g}",
            "--device.ssm.range",
            "50",
            "--device.ssm.file",
            str(arm_dir / "ssm.xml"),
        ]
    detectors = arm_dir / "queue.add.xml"
    if detectors.exists():
        args += ["--additional-files", str(detectors)]
    return args


def _queue_detectors(prep: Prepared, arm_dir: pathlib.Path) -> None:
    """Write the arm's E2 queue detectors (generated road, or the user's RSU edge)."""
    sc = prep.scenario
    if prep.layout is not None:
        write_queue_detectors(sc, prep.layout, arm_dir, QUEUE_SPEED_MPS, QUEUE_GAP_M)
        return
    import sumolib

    assert prep.site is not None
    site = prep.site
    edge = sumolib.net.readNet(str(prep.network_file)).getEdge(site.edge)
    start = max(site.bump_pos_m - QUEUE_UPSTREAM_M, 0.0)
    end = min(site.bump_pos_m + sc.rsus[0].zone_length_m, float(edge.getLength()) - 0.05)
    lines = ["<additional>"]
    for lane in range(edge.getLaneNumber()):
        lines.append(
            f'  <laneAreaDetector id="queue_served_{lane}" lane="{site.edge}_{lane}" '
            f'pos="{start:.2f}" endPos="{end:.2f}" period="1" file="queue_e2.xml" '
            f'timeThreshold="1" speedThreshold="{QUEUE_SPEED_MPS:.4f}" '
            f'jamThreshold="{QUEUE_GAP_M:g}"/>'
        )
    lines.append("</additional>")
    (arm_dir / "queue.add.xml").write_text("\n".join(lines) + "\n", encoding="utf-8")


class _Fleet:
    """Per-vehicle arrays for every vehicle of the run, indexed by an integer.

    Static facts (carriageway code, equipped, class limits) and the running
    observations (maximum speed on the bump site and in the zone, hard
    braking, the IVU's bookkeeping) live in arrays, so that each step's
    observations are a handful of vectorised operations over the vehicles in
    the network rather than a Python call per vehicle.
    """

    def __init__(self, prep: Prepared) -> None:
        self.prep = prep
        self.index: dict[str, int] = {}
        self.ids: list[str] = []
        self._n = 0
        cap = max(len(prep.vehicles), 64)
        self.cw = np.zeros(cap, dtype=np.int64)
        self.equipped = np.zeros(cap, dtype=bool)
        self.decel_mps2 = np.full(cap, 4.5)
        self.length_m = np.full(cap, 5.0)
        self.bump_kmh = np.full(cap, -1.0)
        self.zone_kmh = np.full(cap, -1.0)
        self.hard_now = np.zeros(cap, dtype=bool)
        self.hard_any = np.zeros(cap, dtype=bool)
        self.anchor_m = np.full(cap, np.nan)
        self.row = np.full(cap, -1, dtype=np.int64)  # IVU pool row (-1: none)
        # IVU bookkeeping: limited at all, limited now, lowest limit [km/h],
        # where the limit started to rise and where it was fully lifted
        # (relative to the bump site [m]).
        self.limited_any = np.zeros(cap, dtype=bool)
        self.limited_now = np.zeros(cap, dtype=bool)
        self.min_limit_kmh = np.full(cap, np.inf)
        self.release_start_m = np.full(cap, np.nan)
        self.released_after_m = np.full(cap, np.nan)
        self.episodes = np.zeros(cap, dtype=np.int64)  # limits lifted (one per zone served)
        for vid, dv in prep.vehicles.items():
            self._add(vid, dv)

    _ARRAYS = (
        "cw",
        "equipped",
        "decel_mps2",
        "length_m",
        "bump_kmh",
        "zone_kmh",
        "hard_now",
        "hard_any",
        "anchor_m",
        "row",
        "limited_any",
        "limited_now",
        "min_limit_kmh",
        "release_start_m",
        "released_after_m",
        "episodes",
    )

    def _add(self, vid: str, dv: DemandVehicle) -> int:
        i = self._n
        if i >= self.cw.shape[0]:
            for name in self._ARRAYS:
                a = getattr(self, name)
                setattr(self, name, np.concatenate([a, np.full(a.shape[0], _FILL[name], a.dtype)]))
        self.index[vid] = i
        self.ids.append(vid)
        self._n += 1
        self.cw[i] = CW_CODE.get(dv.carriageway, 1)
        self.equipped[i] = dv.equipped
        for c in self.prep.scenario.demand.classes:
            if c.name == dv.vclass:
                self.decel_mps2[i] = c.decel_mps2
                self.length_m[i] = c.length_m
        return i

    def depart(self, ls: Any, vid: str, time_s: float) -> int:
        """Index of a departing vehicle (a user network's vehicles are classified here)."""
        i = self.index.get(vid)
        if i is not None:
            return i
        prep = self.prep
        dv = _user_vehicle(ls, prep, vid, time_s) if prep.site is not None else None
        if dv is None:
            dv = DemandVehicle(vid, time_s, "other", "", False)
        prep.vehicles[vid] = dv
        return self._add(vid, dv)

    def as_dict(self, values: FloatArray, keep: npt.NDArray[np.bool_]) -> dict[str, float]:
        """``{vehicle id: value}`` where ``keep``."""
        return {self.ids[i]: float(values[i]) for i in np.flatnonzero(keep[: self._n])}


_FILL = {
    "cw": 1,
    "equipped": False,
    "decel_mps2": 4.5,
    "length_m": 5.0,
    "bump_kmh": -1.0,
    "zone_kmh": -1.0,
    "hard_now": False,
    "hard_any": False,
    "anchor_m": np.nan,
    "row": -1,
    "limited_any": False,
    "limited_now": False,
    "min_limit_kmh": np.inf,
    "release_start_m": np.nan,
    "released_after_m": np.nan,
    "episodes": 0,
}


class _Recorder:
    """Per-step observations, vectorised over the vehicles in the network.

    Positions are relative to the start of the last bump site each vehicle
    has reached along its path, or of the first one before it reaches any
    (``rel_m``; negative before it), and, for the speed profile, to its
    carriageway's first site (``rel_first_m``): the mean speed profile in
    :data:`PROFILE_BIN_M` bins, each vehicle's highest speed on the bump site
    and in its carriageway's zone, and hard-braking events (an event starts
    when a vehicle's acceleration drops below ``-HARD_BRAKE_MPS2``).
    """

    def __init__(self, prep: Prepared, fleet: _Fleet) -> None:
        self.prep = prep
        self.fleet = fleet
        self.lo = -PROFILE_RANGE_M
        self.n_bins = math.ceil(2 * PROFILE_RANGE_M / PROFILE_BIN_M)
        self.speed_sum = np.zeros(2 * self.n_bins)
        self.speed_n = np.zeros(2 * self.n_bins)
        self.hard_events = 0
        # Zone length of each (carriageway code, site) (NaN: no RSU there).
        _, self.zone_len = prep.site_table()

    def observe(
        self,
        gidx: npt.NDArray[np.int64],
        cw: npt.NDArray[np.int64],
        site: npt.NDArray[np.int64],
        rel_m: FloatArray,
        rel_first_m: FloatArray,
        speed_mps: FloatArray,
        accel_mps2: FloatArray,
        rf: bool,
    ) -> None:
        f = self.fleet
        b = np.floor((rel_first_m - self.lo) / PROFILE_BIN_M)
        ok = (b >= 0) & (b < self.n_bins)  # False where rel is NaN
        if ok.any():
            flat = (cw[ok] * self.n_bins + b[ok]).astype(np.int64)
            size = 2 * self.n_bins
            self.speed_sum += np.bincount(flat, weights=speed_mps[ok], minlength=size)
            self.speed_n += np.bincount(flat, minlength=size)
        kmh = speed_mps * 3.6
        on = (rel_m >= 0.0) & (rel_m < self.prep.bump_length_m)
        if on.any():
            np.maximum.at(f.bump_kmh, gidx[on], kmh[on])
        if rf:
            inz = f.equipped[gidx] & (rel_m >= 0.0) & (rel_m <= self.zone_len[cw, site])
            if inz.any():
                np.maximum.at(f.zone_kmh, gidx[inz], kmh[inz])
        hard = accel_mps2 < -HARD_BRAKE_MPS2
        new = hard & ~f.hard_now[gidx]
        if new.any():
            self.hard_events += int(new.sum())
            f.hard_any[gidx[new]] = True
        f.hard_now[gidx] = hard

    def profile(self) -> dict[str, dict[str, list[float]]]:
        out = {}
        for cw in self.prep.carriageways:
            k = CW_CODE[cw]
            n = self.speed_n[k * self.n_bins : (k + 1) * self.n_bins]
            s = self.speed_sum[k * self.n_bins : (k + 1) * self.n_bins]
            mean = np.where(n > 0, s / np.maximum(n, 1), np.nan)
            out[cw] = {
                "rel_m": list(self.lo + (np.arange(self.n_bins) + 0.5) * PROFILE_BIN_M),
                "speed_kmh": [float(v) for v in mps_to_kmh(mean)],
            }
        return out


def _rsu_frame(prep: Prepared, ls: Any) -> tuple[float, float, float, float]:
    """On a user network: the RSU's road frame and the antenna's lateral offset.

    Returns ``(x, y, heading, lateral)``: the origin (the centre of the RSU
    edge's lane 0 at the RSU's position, network coordinates [m]), the
    edge's direction there [rad], and the antenna's y in that frame [m]
    (negative: right of the lane, ``lateral_offset_m`` beyond its edge).
    """
    assert prep.site is not None
    rsu = prep.scenario.rsus[0]
    edge, pos = prep.site.edge, prep.site.rsu_pos_m
    lane = f"{edge}_0"
    length = ls.lane.getLength(lane)
    a = ls.simulation.convert2D(edge, max(pos - 0.5, 0.0), 0)
    b = ls.simulation.convert2D(edge, min(pos + 0.5, length), 0)
    heading = math.atan2(b[1] - a[1], b[0] - a[0])
    cx, cy = ls.simulation.convert2D(edge, pos, 0)
    lateral = -(ls.lane.getWidth(lane) / 2.0 + rsu.lateral_offset_m)
    return cx, cy, heading, lateral


def _selection_modes() -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """The simulator's rule for which RSU's frame an IVU gets, as mode lookup tables.

    The RSU an IVU tracks wins over stronger ones in the simulator's
    tracking modes; one it ignores comes last in its ignoring modes
    (:mod:`rfbump.sim.engine`, step 2). Taken from the engine itself, so
    that a change of the rule there (issue 5) holds here too.
    """
    from rfbump.ivu.controller import IvuMode
    from rfbump.sim import engine

    n_modes = max(int(m) for m in IvuMode) + 1
    tracking = np.zeros(n_modes, dtype=bool)
    tracking[np.asarray(engine._TRACKING_MODES, dtype=np.int64)] = True
    ignoring = np.zeros(n_modes, dtype=bool)
    ignoring[np.asarray(engine._IGNORING_MODES, dtype=np.int64)] = True
    return tracking, ignoring


class _RfControl:
    """The IVU of every equipped vehicle, fed by the channel models.

    Built from the site's simulator scenario (:func:`site_scenario`) exactly
    as the simulator builds it: the controller's parameters from
    :func:`rfbump.sim.engine.make_ivu_params`, the RSUs' transmitters and the
    channel from the scenario, and the simulator's rules for which RSU's frame
    a vehicle gets in a tick. The controller is stepped only in ticks where
    some equipped vehicle has a frame or is not idle (LISTENING with no
    frame is the controller's fixed point: nothing changes).
    """

    def __init__(self, prep: Prepared, ls: Any, fleet: _Fleet, school_only: bool) -> None:
        from rfbump.ivu.controller import IvuMode, TickInputs, step
        from rfbump.sim.engine import make_ivu_params
        from rfbump.sumo.ivu_pool import IvuPool
        from rfbump.sumo.radio_link import RadioLink

        self._TickInputs = TickInputs
        self._step = step
        self.prep = prep
        self.ls = ls
        self.fleet = fleet
        self.school_only = school_only
        sim = site_scenario(prep.scenario)
        self.params = make_ivu_params(sim)
        self.release_mps = self.params.release_limit_mps
        self.pool = IvuPool(self.params, capacity=64)
        self.rng = np.random.default_rng([prep.scenario.seed, 3])
        self.dt_s = prep.scenario.step_length_s
        channel = sim.channel
        self.links = []
        cw_codes = []
        if prep.site is None:
            specs = list(sim.rsus)
            frame = (0.0, 0.0, 0.0)  # the generated network is the simulator's road frame
            for spec in specs:
                cw_codes.append(CW_CODE["eastbound" if spec.carriageway > 0 else "westbound"])
        else:
            x0, y0, heading, lateral = _rsu_frame(prep, ls)
            spec0 = sim.rsus[0]
            specs = [
                replace(
                    spec0,
                    tx=replace(spec0.tx, x_m=0.0, y_m=lateral, boresight_deg=180.0),
                    carriageway=1,
                )
            ]
            frame = (x0, y0, heading)
            cw_codes.append(CW_CODE["served"])
        for spec in specs:
            phase = float(self.rng.uniform(0.0, 1.0 / channel.beacon_rate_hz))
            self.links.append(RadioLink(spec, channel, self.pool.capacity, frame, phase))
        self.rsu_cw_code = np.array(cw_codes, dtype=np.int64)
        self.rsu_ids = np.array([s.rsu_id for s in specs], dtype=np.int64)
        self.zone_speed_kmh = np.array([s.zone_speed_kmh for s in specs])
        self.zone_length_m = np.array([s.zone_length_m for s in specs])
        self.zone_offset_m = np.array([s.payload_offset_m for s in specs])
        self._tracking, self._ignoring = _selection_modes()
        self._listening = int(IvuMode.LISTENING)
        self._releasing = int(IvuMode.RELEASING)
        self.steps_skipped = 0
        self.step_s = 0.0  # wall time in the controller's step (benchmarks)
        self.skip_idle = True
        self.commands: list[tuple[float, str, float]] = []
        self._alloc(self.pool.capacity)

    def _alloc(self, n: int) -> None:
        """(Re)allocate the per-row arrays and the controller's input buffers."""

        def grow(a: npt.NDArray[Any] | None, fill: Any, dtype: Any) -> npt.NDArray[Any]:
            new = np.full(n, fill, dtype=dtype)
            if a is not None:
                new[: a.shape[0]] = a
            return new

        g = getattr
        self.row_cw = grow(g(self, "row_cw", None), -1, np.int64)
        self.row_gi = grow(g(self, "row_gi", None), -1, np.int64)
        self.row_exempt = grow(g(self, "row_exempt", None), False, bool)
        self.row_commanded = grow(g(self, "row_commanded", None), np.nan, np.float64)
        self.row_type_max = grow(g(self, "row_type_max", None), np.nan, np.float64)
        self.row_release_seen = grow(g(self, "row_release_seen", None), False, bool)
        # Input buffers, refilled every tick (no per-tick allocation of them).
        self.b_time = np.zeros(n)
        self.b_speed = np.zeros(n)
        self.b_odo = np.zeros(n)
        self.b_received = np.zeros(n, dtype=bool)
        self.b_rssi = np.full(n, np.nan)
        self.b_zs = np.full(n, np.nan)
        self.b_zl = np.full(n, np.nan)
        self.b_zo = np.full(n, np.nan)
        self.b_rid = np.full(n, -1, dtype=np.int64)
        self.b_decoded = np.zeros(n, dtype=bool)
        self.b_served = np.zeros(n, dtype=bool)
        for link in self.links:
            link.resize(n)
        self._cap = n

    def depart(self, vid: str, gi: int) -> None:
        row = self.pool.add(vid)
        if self.pool.capacity != self._cap:
            self._alloc(self.pool.capacity)
        for link in self.links:
            link.reset_rows(row)
        self.row_cw[row] = self.fleet.cw[gi]
        self.row_gi[row] = gi
        self.fleet.row[gi] = row
        self.row_exempt[row] = self.ls.vehicle.getVehicleClass(vid) == "emergency"
        type_max = self.ls.vehicle.getMaxSpeed(vid)
        self.row_type_max[row] = type_max
        self.row_commanded[row] = type_max
        self.row_release_seen[row] = False

    def arrive(self, vid: str) -> None:
        row = self.pool.row_of.get(vid)
        if row is not None:
            gi = self.row_gi[row]
            if gi >= 0:
                self.fleet.row[gi] = -1
            self.row_gi[row] = -1
            self.row_cw[row] = -1
        self.pool.remove(vid)

    def tick(
        self,
        time_s: float,
        ids: list[str],
        pos: npt.NDArray[np.int64],
        gidx: npt.NDArray[np.int64],
        x: FloatArray,
        y: FloatArray,
        speed_mps: FloatArray,
        odometer_m: FloatArray,
        rel_m: FloatArray,
    ) -> None:
        """One controller tick for the equipped vehicles present now.

        ``pos`` are their positions in ``ids`` (this step's vehicles),
        ``gidx`` their fleet indices; ``x, y, speed_mps, odometer_m, rel_m``
        their SUMO position [m], speed [m/s], distance driven [m] and
        position relative to the bump site along their path [m], shapes
        ``(k,)``.
        """
        st = self.pool.state
        k = pos.shape[0]
        rows = self.fleet.row[gidx]
        mode = st.mode[rows]
        busy = mode != self._listening
        got = np.zeros(k, dtype=bool)
        on_air = not self.school_only or self.prep.scenario.schedule.active(time_s)
        if on_air:
            best = np.full(k, -np.inf)
            best_score = np.full(k, -np.inf)  # with the tracking bonus (the engine's score)
            best_r = np.full(k, -1, dtype=np.int64)
            best_dec = np.zeros(k, dtype=bool)
            single = len(self.links) == 1
            if not single:
                tracked = st.rsu_id[rows]
                tracking = self._tracking[mode]
                ignoring = self._ignoring[mode]
            for r, link in enumerate(self.links):
                if not link.beacon_due(time_s, self.dt_s):
                    continue
                cand, rx, dec = link.receive(rows, x, y, self.rng)
                if cand.size == 0:
                    continue
                received = np.isfinite(rx)
                if single:
                    take = received  # one RSU: its frame is the only one
                else:
                    score = np.where(received, rx, -np.inf)
                    mine = (tracked[cand] == link.spec.rsu_id) & received
                    score = score + np.where(mine & tracking[cand], 1e6, 0.0)
                    score = score - np.where(mine & ignoring[cand], 1e6, 0.0)
                    # Compare with the best *score* so far (bonus included), as
                    # the engine does: the tracked RSU wins in whichever order
                    # the links come.
                    take = received & (score > best_score[cand])
                    best_score[cand[take]] = score[take]
                ti = cand[take]
                best[ti] = rx[take]  # the RSSI itself, not the tracking bonus
                best_r[ti] = r
                best_dec[ti] = dec[take]
            got = best_r >= 0
        if self.skip_idle and not (got.any() or busy.any()):
            self.steps_skipped += 1
            return
        # Inputs for the whole pool: rows without a vehicle or a frame get none.
        self.b_time.fill(time_s)
        self.b_received.fill(False)
        self.b_decoded.fill(False)
        self.b_served.fill(False)
        self.b_rssi.fill(np.nan)
        self.b_zs.fill(np.nan)
        self.b_zl.fill(np.nan)
        self.b_zo.fill(np.nan)
        self.b_rid.fill(-1)
        self.b_speed[rows] = speed_mps
        self.b_odo[rows] = odometer_m
        if got.any():
            gr = rows[got]
            sel = best_r[got]
            self.b_received[gr] = True
            self.b_rssi[gr] = best[got]
            self.b_decoded[gr] = best_dec[got]
            self.b_zs[gr] = self.zone_speed_kmh[sel]
            self.b_zl[gr] = self.zone_length_m[sel]
            self.b_zo[gr] = self.zone_offset_m[sel]
            self.b_rid[gr] = self.rsu_ids[sel]
            self.b_served[gr] = self.rsu_cw_code[sel] == self.row_cw[gr]
        inputs = self._TickInputs(
            time_s=self.b_time,
            speed_mps=self.b_speed,
            odometer_m=self.b_odo,
            frame_received=self.b_received,
            rssi_dbm=self.b_rssi,
            zone_speed_kmh=self.b_zs,
            zone_length_m=self.b_zl,
            zone_offset_m=self.b_zo,
            rsu_id=self.b_rid,
            decoded=self.b_decoded,
            verified=self.b_decoded,
            served_direction=self.b_served,
            exempt=self.row_exempt,
        )
        t0 = time.perf_counter()
        _, cmd = self._step(st, inputs, self.params)
        self.step_s += time.perf_counter() - t0
        lim = np.asarray(cmd.limit_mps)[rows]
        limited = lim < self.release_mps * RELEASE_TOL
        target = np.where(limited, lim, self.row_type_max[rows])
        change = np.abs(target - self.row_commanded[rows]) > 1e-3
        if change.any():
            set_max = self.ls.vehicle.setMaxSpeed
            for i in np.flatnonzero(change):
                vid = ids[pos[i]]
                speed = float(target[i])
                set_max(vid, speed)
                self.commands.append((time_s, vid, speed))
            self.row_commanded[rows[change]] = target[change]
        # Bookkeeping for the metrics, per vehicle.
        f = self.fleet
        releasing = (np.asarray(cmd.state)[rows] == self._releasing) & ~self.row_release_seen[rows]
        if releasing.any():
            f.release_start_m[gidx[releasing]] = rel_m[releasing]
            self.row_release_seen[rows[releasing]] = True
        was = f.limited_now[gidx]
        if limited.any():
            gl = gidx[limited]
            f.limited_any[gl] = True
            f.min_limit_kmh[gl] = np.minimum(f.min_limit_kmh[gl], lim[limited] * 3.6)
        lifted = was & ~limited
        if lifted.any():
            f.released_after_m[gidx[lifted]] = rel_m[lifted]
            f.episodes[gidx[lifted]] += 1
        f.limited_now[gidx] = limited


def add_extra_travel_time(results: dict[str, ArmResult]) -> None:
    """Per-vehicle travel time minus the same vehicle's in the ``none`` arm.

    SUMO's ``timeLoss`` is measured against the vehicle's own maximum
    speed, which ``setMaxSpeed`` lowers, so it understates what the IVU
    costs; the paired difference against the no-bump arm does not.
    """
    base = results.get("none")
    if base is None:
        return
    for r in results.values():
        diffs = [d - base.durations_s[v] for v, d in r.durations_s.items() if v in base.durations_s]
        stats = sm._stats(diffs)
        stats["total_veh_h"] = sum(diffs) / 3600.0
        r.metrics["extra_travel_time_vs_none_s"] = stats


def _user_vehicle(ls: Any, prep: Prepared, vid: str, time_s: float) -> DemandVehicle:
    """Classify a vehicle of the user's routes at its departure."""
    assert prep.site is not None
    served = prep.site.edge in ls.vehicle.getRoute(vid)
    return DemandVehicle(
        vehicle_id=vid,
        depart_s=time_s,
        carriageway="served" if served else "other",
        vclass=ls.vehicle.getTypeID(vid),
        equipped=equipped_draw(prep.scenario.seed, vid, prep.scenario.demand.penetration),
    )


class _Physical:
    """The physical bumps with SUMO's means (see the module docstring).

    At each bump site in turn, a vehicle's SUMO speed factor becomes
    :math:`f_i = v_i / v_{lane}` once the distance to the site falls to its
    braking distance :math:`(v^2 - v_i^2) / (2 b) + v \\cdot 1\\,\\mathrm{s}`
    (``b``: the vType's deceleration), so the approach is driven at the
    vehicle's own speed up to there; the original factor is restored when the
    vehicle's rear has left the bump. Crossing speeds are drawn per vehicle
    and site (the first site's from the stream the single-site runs used).
    """

    def __init__(self, prep: Prepared, ls: Any, fleet: _Fleet) -> None:
        sc = prep.scenario
        bump = sc.physical_bump
        self.lane_mps = kmh_to_mps(bump.crossing_speed_max_kmh)
        assert prep.layout is not None
        for edges in prep.layout.bump_edges.values():
            for edge in edges:
                for i in range(sc.road.lanes_per_direction):
                    ls.lane.setMaxSpeed(f"{edge}_{i}", self.lane_mps)
        self.starts, _ = prep.site_table()
        n_sites = self.starts.shape[1]
        ids_sorted = sorted(prep.vehicles, key=lambda v: prep.vehicles[v].depart_s)
        z = np.empty((len(ids_sorted), n_sites))
        z[:, 0] = np.random.default_rng([sc.seed, 2]).standard_normal(len(ids_sorted))
        for j in range(1, n_sites):
            z[:, j] = np.random.default_rng([sc.seed, 2, j]).standard_normal(len(ids_sorted))
        draws = bump.crossing_speed_median_kmh * bump.crossing_speed_gsd**z
        draws = np.clip(draws, bump.crossing_speed_min_kmh, bump.crossing_speed_max_kmh)
        self.crossing_kmh = {v: float(d) for v, d in zip(ids_sorted, draws[:, 0], strict=True)}
        n = fleet.cw.shape[0]
        self.crossing_mps = np.full((n, n_sites), self.lane_mps)
        for k, v in enumerate(ids_sorted):
            self.crossing_mps[fleet.index[v]] = kmh_to_mps(draws[k])
        self.all_crossing_kmh = [float(d) for d in draws.ravel()]
        self.site = np.zeros(n, dtype=np.int64)  # the site each vehicle handles next
        self.slowed = np.zeros(n, dtype=bool)
        self.factor0 = np.ones(n)
        self.fleet = fleet
        self.end_m = prep.bump_length_m
        self.ls = ls

    def control(
        self,
        ids: list[str],
        gidx: npt.NDArray[np.int64],
        cw: npt.NDArray[np.int64],
        along_m: FloatArray,
        v: FloatArray,
    ) -> None:
        j = self.site[gidx]
        n_sites = self.starts.shape[1]
        jj = np.minimum(j, n_sites - 1)
        rel = np.where(j < n_sites, along_m - self.starts[cw, jj], -np.inf)
        slowed = self.slowed[gidx]
        vi = self.crossing_mps[gidx, jj]
        brake = np.maximum(v * v - vi * vi, 0.0) / (2.0 * self.fleet.decel_mps2[gidx]) + v
        go = ~slowed & (rel >= -brake) & (rel < self.end_m)
        done = slowed & (rel >= self.end_m + self.fleet.length_m[gidx])
        veh = self.ls.vehicle
        for i in np.flatnonzero(go):
            g = gidx[i]
            self.factor0[g] = veh.getSpeedFactor(ids[i])
            veh.setSpeedFactor(ids[i], float(vi[i] / self.lane_mps))
            self.slowed[g] = True
        for i in np.flatnonzero(done):
            g = gidx[i]
            veh.setSpeedFactor(ids[i], float(self.factor0[g]))
            self.slowed[g] = False
            self.site[g] += 1


def run_arm(prep: Prepared, arm: str, *, ssm: bool = True, skip_idle: bool = True) -> ArmResult:
    """Run one arm to completion (every vehicle arrived, or the drain cap).

    ``ssm=False`` leaves SUMO's SSM device out (benchmarks only: no safety
    metrics then); ``skip_idle=False`` steps the IVU controller in every
    tick (tests check that skipping idle ticks changes nothing).

    Raises
    ------
    ParameterError
        Unknown arm.
    """
    if arm not in ARMS:
        raise ParameterError("arm", arm, " | ".join(ARMS))
    if arm == "physical" and prep.site is not None:
        raise ParameterError(
            "--arm",
            arm,
            "none | rf | rf_school on a user network (the physical bump "
            "needs the generated road's bump edge)",
        )
    ls = _libsumo()
    sc = prep.scenario
    arm_dir = prep.out_dir / arm
    arm_dir.mkdir(parents=True, exist_ok=True)
    _queue_detectors(prep, arm_dir)
    end_s = sc.demand.duration_s + MAX_DRAIN_S if prep.site is None else 86400.0
    ls.start(_sumo_args(prep, arm_dir, end_s, ssm=ssm))
    var = ls.constants
    P, S, A, D = var.VAR_POSITION, var.VAR_SPEED, var.VAR_ACCELERATION, var.VAR_DISTANCE
    R, LP = var.VAR_ROAD_ID, var.VAR_LANEPOSITION
    user = prep.site is not None
    sub_vars = [P, S, A, D] + ([R, LP] if user else [])
    fleet = _Fleet(prep)
    rec = _Recorder(prep, fleet)
    rf = None
    phys = None
    try:
        if arm.startswith("rf"):
            rf = _RfControl(prep, ls, fleet, school_only=(arm == "rf_school"))
            rf.skip_idle = skip_idle
        if arm == "physical":
            phys = _Physical(prep, ls, fleet)
        if user:
            assert prep.site is not None
            site_edge, site_bump = prep.site.edge, prep.site.bump_pos_m
        else:
            road_len = sc.road.length_m
        starts, _ = prep.site_table()
        in_sumo_s = 0.0
        steps = 0
        veh_steps = 0
        wall0 = time.perf_counter()
        subscribe = ls.vehicle.subscribe
        index = fleet.index
        while True:
            t0 = time.perf_counter()
            ls.simulationStep()
            in_sumo_s += time.perf_counter() - t0
            steps += 1
            t = ls.simulation.getTime()
            for vid in ls.simulation.getDepartedIDList():
                subscribe(vid, sub_vars)
                gi = fleet.depart(ls, vid, t)
                if rf is not None and fleet.equipped[gi]:
                    rf.depart(vid, gi)
            if rf is not None:
                for vid in ls.simulation.getArrivedIDList():
                    rf.arrive(vid)
            res = ls.vehicle.getAllSubscriptionResults()
            k = len(res)
            veh_steps += k
            if k:
                ids = list(res)
                vals = list(res.values())
                gidx = np.fromiter(map(index.__getitem__, ids), dtype=np.int64, count=k)
                obs = np.array([(r[P][0], r[P][1], r[S], r[A], r[D]) for r in vals])
                x, y, v, a, odo = obs[:, 0], obs[:, 1], obs[:, 2], obs[:, 3], obs[:, 4]
                cw = fleet.cw[gidx]
                if user:
                    on = np.fromiter((r[R] == site_edge for r in vals), dtype=bool, count=k)
                    if on.any():
                        lane_pos = np.array([vals[i][LP] for i in np.flatnonzero(on)])
                        fleet.anchor_m[gidx[on]] = odo[on] - lane_pos + site_bump
                    along = odo - fleet.anchor_m[gidx]  # NaN until it reaches the RSU's edge
                else:
                    along = np.where(cw == 0, x, road_len - x)
                # The last site reached (the first before any): rel to its start.
                st = starts[cw]
                site = np.maximum((along[:, None] >= st).sum(axis=1) - 1, 0)
                rel = along - st[np.arange(k), site]
                rec.observe(gidx, cw, site, rel, along - st[:, 0], v, a, rf is not None)
                if rf is not None:
                    eq = np.flatnonzero(fleet.equipped[gidx])
                    if eq.size:
                        rf.tick(t, ids, eq, gidx[eq], x[eq], y[eq], v[eq], odo[eq], rel[eq])
                if phys is not None:
                    phys.control(ids, gidx, cw, along, v)
            if ls.simulation.getMinExpectedNumber() <= 0 or t >= end_s:
                break
    finally:
        ls.close()
    loop_s = time.perf_counter() - wall0
    result = _collect(prep, arm, arm_dir, rec, fleet, rf, phys, ssm)
    # Wall-clock split of the loop, for benchmarks/bench_sumo.py only (not a
    # metric: it differs between runs).
    result.timing_s = {
        "loop_s": loop_s,
        "in_sumo_s": in_sumo_s,
        "in_rfbump_s": loop_s - in_sumo_s,
        "steps": float(steps),
        "vehicle_steps": float(veh_steps),
        "ivu_ticks_skipped": float(rf.steps_skipped if rf is not None else 0),
        "in_ivu_step_s": rf.step_s if rf is not None else 0.0,
    }
    if rf is not None:
        result.commands = list(rf.commands)
    return result


def _collect(
    prep: Prepared,
    arm: str,
    arm_dir: pathlib.Path,
    rec: _Recorder,
    fleet: _Fleet,
    rf: _RfControl | None,
    phys: _Physical | None,
    ssm: bool,
) -> ArmResult:
    sc = prep.scenario
    trips = sm.read_tripinfo(arm_dir / "tripinfo.xml")
    cw_of = {v: d.carriageway for v, d in prep.vehicles.items()}
    metrics: dict[str, Any] = {"vehicles": sm.statistics(arm_dir / "statistics.xml")}
    metrics["vehicles"]["demand"] = (
        len(prep.vehicles) if prep.site is None else metrics["vehicles"]["loaded"]
    )
    metrics["vehicles"]["arrived"] = sum(1 for t in trips if t["arrival_s"] >= 0)
    metrics.update(sm.trip_metrics(trips, cw_of))
    metrics["queue_m"] = sm.queue_metrics(arm_dir / "queue_e2.xml", prep.carriageways)
    metrics["hard_braking"] = {
        "events": rec.hard_events,
        "vehicles": int(fleet.hard_any.sum()),
        "threshold_mps2": HARD_BRAKE_MPS2,
    }
    if ssm:
        metrics["ssm"] = sm.ssm_metrics(arm_dir / "ssm.xml", TTC_THRESHOLD_S, DRAC_THRESHOLD_MPS2)
    served = {r.carriageway for r in sc.rsus} if prep.site is None else {"served"}
    n = len(fleet.ids)
    on_bump = fleet.bump_kmh[:n] >= 0.0
    bump: dict[str, Any] = {}
    for cw in prep.carriageways:
        mine = on_bump & (fleet.cw[:n] == CW_CODE[cw])
        eq = fleet.equipped[:n]
        groups = {
            "all": fleet.bump_kmh[:n][mine],
            "equipped": fleet.bump_kmh[:n][mine & eq],
            "unequipped": fleet.bump_kmh[:n][mine & ~eq],
        }
        bump[cw] = {g: sm._stats(list(v)) | {"n": int(v.size)} for g, v in groups.items()}
    metrics["bump_site_speed_kmh"] = bump
    if phys is not None:
        result_episodes = {fleet.ids[i]: int(phys.site[i]) for i in range(n)}
        metrics["physical_bump"] = {
            "drawn_crossing_speed_kmh": sm._stats(phys.all_crossing_kmh),
            "lane_speed_kmh": sc.physical_bump.crossing_speed_max_kmh,
        }
    result = ArmResult(
        arm=arm, metrics=metrics, bump_speed_kmh=fleet.as_dict(fleet.bump_kmh, on_bump)
    )
    result.durations_s = {t["id"]: t["duration_s"] for t in trips if t["arrival_s"] >= 0}
    result.profile = rec.profile()
    if phys is not None:
        result.episodes = result_episodes
    if rf is not None:
        served_codes = [CW_CODE[c] for c in served]
        eq_served = fleet.equipped[:n] & np.isin(fleet.cw[:n], served_codes)
        in_zone = fleet.zone_kmh[:n] >= 0.0
        zone_max = fleet.zone_kmh[:n][eq_served & in_zone]
        limited = fleet.limited_any[:n]
        metrics["ivu"] = {
            "equipped_served": int(eq_served.sum()),
            "limited": int(limited.sum()),
            "zone_max_speed_kmh": sm._stats(list(zone_max)) | {"n": int(zone_max.size)},
            "over_bump_max_kmh": int((zone_max > paper.BUMP_SPEED_MAX_KMH).sum()),
            "not_limited_served": int((eq_served & ~limited).sum()),
            "limited_unserved": int((limited & ~np.isin(fleet.cw[:n], served_codes)).sum()),
            "not_released": int(fleet.limited_now[:n].sum()),
            "release_starts_after_bump_m": sm._stats(
                list(fleet.release_start_m[:n][np.isfinite(fleet.release_start_m[:n])])
            ),
            "fully_released_after_bump_m": sm._stats(
                list(fleet.released_after_m[:n][np.isfinite(fleet.released_after_m[:n])])
            ),
            "schedule": "school" if arm == "rf_school" else "always",
        }
        result.zone_max_kmh = fleet.as_dict(fleet.zone_kmh, in_zone & fleet.equipped[:n])
        result.min_limit_kmh = fleet.as_dict(fleet.min_limit_kmh, limited)
        result.released_after_m = fleet.as_dict(
            fleet.released_after_m, np.isfinite(fleet.released_after_m[:n])
        )
        result.release_start_m = fleet.as_dict(
            fleet.release_start_m, np.isfinite(fleet.release_start_m[:n])
        )
        result.episodes = {fleet.ids[i]: int(fleet.episodes[i]) for i in np.flatnonzero(limited)}
    return result
