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

import bisect
import contextlib
import hashlib
import itertools
import math
import pathlib
import sys
import time
from dataclasses import dataclass, field, replace
from typing import Any, cast

import numpy as np
import numpy.typing as npt

from rfbump import paper
from rfbump.errors import BackendUnavailableError, ParameterError, ScenarioError
from rfbump.sumo import kernels as kn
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
# A new limit goes to SUMO (setMaxSpeed, see kernels.commands) when it is
# lower than the last one sent by more than SET_MAX_SPEED_TOL_MPS, when the
# limit is lifted, and, while it rises (the release ramp after the zone), once
# it has risen by SET_MAX_SPEED_RISE_MPS (1.8 km/h): SUMO's maximum speed is
# never above the IVU's limit, at most 0.5 m/s below it during the ramp. The
# ramp rises 0.1-0.3 m/s per 0.1 s tick and was 90 % of all commands; this
# sends about a third of those.
SET_MAX_SPEED_TOL_MPS = 1e-3
SET_MAX_SPEED_RISE_MPS = 0.5
CW_CODE = {"eastbound": 0, "westbound": 1, "served": 0, "other": 1}
FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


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
    """Per-vehicle tables for every vehicle of the run, indexed by an integer.

    Static facts (carriageway code, equipped, class limits) and the running
    observations (maximum speed on the bump site and in the zone, hard
    braking, the IVU's bookkeeping) live in two tables, ``FF`` (float) and
    ``FI`` (int), one row per quantity (:mod:`rfbump.sumo.kernels`) and one
    column per vehicle, which the step's kernels update in one pass; the
    properties below are their rows.
    """

    def __init__(self, prep: Prepared) -> None:
        self.prep = prep
        self.index: dict[str, int] = {}
        self.ids: list[str] = []
        self._n = 0
        cap = max(len(prep.vehicles), 64)
        self.FF: FloatArray = np.empty((kn.FF_ROWS, 0))
        self.FI: IntArray = np.empty((kn.FI_ROWS, 0), dtype=np.int64)
        self.decel_mps2 = np.empty(0)
        self.length_m = np.empty(0)
        self.anchor_m = np.empty(0)
        self._grow(cap)
        for vid, dv in prep.vehicles.items():
            self._add(vid, dv)

    def _grow(self, cap: int) -> None:
        old = self.FF.shape[1]
        FF = np.empty((kn.FF_ROWS, cap))
        FF[:] = np.asarray(_FF_FILL)[:, None]
        FF[:, :old] = self.FF
        FI = np.empty((kn.FI_ROWS, cap), dtype=np.int64)
        FI[:] = np.asarray(_FI_FILL, dtype=np.int64)[:, None]
        FI[:, :old] = self.FI
        self.FF, self.FI = FF, FI

        def grown(a: FloatArray, fill: float) -> FloatArray:
            new = np.full(cap, fill)
            new[:old] = a
            return new

        self.decel_mps2 = grown(self.decel_mps2, 4.5)
        self.length_m = grown(self.length_m, 5.0)
        self.anchor_m = grown(self.anchor_m, np.nan)

    # Rows of the tables (views; the bool ones are copies, for reading).
    @property
    def cw(self) -> npt.NDArray[np.int64]:
        """Carriageway code (:data:`CW_CODE`)."""
        return cast(IntArray, self.FI[kn.FI_CW])

    @property
    def row(self) -> npt.NDArray[np.int64]:
        """IVU pool row (-1: none)."""
        return cast(IntArray, self.FI[kn.FI_ROW])

    @property
    def episodes(self) -> npt.NDArray[np.int64]:
        """Times the IVU's limit was lifted (one per zone served)."""
        return cast(IntArray, self.FI[kn.FI_EPISODES])

    @property
    def equipped(self) -> npt.NDArray[np.bool_]:
        """Carries an IVU."""
        return cast(BoolArray, self.FI[kn.FI_EQUIPPED] != 0)

    @property
    def hard_any(self) -> npt.NDArray[np.bool_]:
        """Braked hard at least once."""
        return cast(BoolArray, self.FI[kn.FI_HARD_ANY] != 0)

    @property
    def limited_any(self) -> npt.NDArray[np.bool_]:
        """Limited by its IVU at least once."""
        return cast(BoolArray, self.FI[kn.FI_LIMITED_ANY] != 0)

    @property
    def limited_now(self) -> npt.NDArray[np.bool_]:
        """Limited by its IVU now."""
        return cast(BoolArray, self.FI[kn.FI_LIMITED_NOW] != 0)

    @property
    def bump_kmh(self) -> FloatArray:
        """Highest speed on a bump site [km/h] (-1: never on one)."""
        return cast(FloatArray, self.FF[kn.FF_BUMP_KMH])

    @property
    def zone_kmh(self) -> FloatArray:
        """Highest speed in a zone [km/h] (-1: never in one; RF arms, equipped only)."""
        return cast(FloatArray, self.FF[kn.FF_ZONE_KMH])

    @property
    def min_limit_kmh(self) -> FloatArray:
        """Lowest limit commanded [km/h] (inf: never limited)."""
        return cast(FloatArray, self.FF[kn.FF_MIN_LIMIT_KMH])

    @property
    def release_start_m(self) -> FloatArray:
        """Where the limit started to rise, relative to the bump site [m] (NaN: never)."""
        return cast(FloatArray, self.FF[kn.FF_RELEASE_START_M])

    @property
    def released_after_m(self) -> FloatArray:
        """Where the limit was last lifted, relative to the bump site [m] (NaN: never)."""
        return cast(FloatArray, self.FF[kn.FF_RELEASED_AFTER_M])

    def _add(self, vid: str, dv: DemandVehicle) -> int:
        i = self._n
        if i >= self.FF.shape[1]:
            self._grow(2 * self.FF.shape[1])
        self.index[vid] = i
        self.ids.append(vid)
        self._n += 1
        self.FI[kn.FI_CW, i] = CW_CODE.get(dv.carriageway, 1)
        self.FI[kn.FI_EQUIPPED, i] = int(dv.equipped)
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


def _fill(rows: int, pairs: dict[int, float]) -> list[float]:
    out = [0.0] * rows
    for r, v in pairs.items():
        out[r] = v
    return out


_FF_FILL = _fill(
    kn.FF_ROWS,
    {
        kn.FF_BUMP_KMH: -1.0,
        kn.FF_ZONE_KMH: -1.0,
        kn.FF_V_PREV: np.nan,
        kn.FF_ALONG0: np.nan,
        kn.FF_MIN_LIMIT_KMH: np.inf,
        kn.FF_RELEASE_START_M: np.nan,
        kn.FF_RELEASED_AFTER_M: np.nan,
    },
)
_FI_FILL = _fill(kn.FI_ROWS, {kn.FI_CW: 1, kn.FI_ROW: -1})


class _Recorder:
    """Per-step observations of the vehicles in the network (:func:`rfbump.sumo.kernels.observe`).

    Positions are relative to the start of the last bump site each vehicle
    has reached along its path, or of the first one before it reaches any
    (negative before it), and, for the speed profile, to its carriageway's
    first site: the mean speed profile in :data:`PROFILE_BIN_M` bins, each
    vehicle's highest speed on the bump site and in its carriageway's zone,
    and hard-braking events (an event starts when a vehicle's acceleration
    drops below ``-HARD_BRAKE_MPS2``).
    """

    def __init__(self, prep: Prepared, fleet: _Fleet) -> None:
        self.prep = prep
        self.fleet = fleet
        self.lo = -PROFILE_RANGE_M
        self.n_bins = math.ceil(2 * PROFILE_RANGE_M / PROFILE_BIN_M)
        self.speed_sum = np.zeros(2 * self.n_bins)
        self.speed_n = np.zeros(2 * self.n_bins)
        self.hard_events = 0
        # Site starts and the zone length of each (carriageway code, site) (NaN: no RSU there).
        self.starts, self.zone_len = prep.site_table()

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


def _rsu_lanes_y(prep: Prepared, ls: Any) -> list[float]:
    """On a user network: the RSU edge's lane centres in the RSU's road frame [m].

    Lane 0 (the rightmost) is the frame's origin; each lane to its left is
    half its own width plus half its right neighbour's farther left.
    """
    assert prep.site is not None
    edge = prep.site.edge
    widths = [ls.lane.getWidth(f"{edge}_{i}") for i in range(ls.edge.getLaneNumber(edge))]
    ys = [0.0]
    for i in range(1, len(widths)):
        ys.append(ys[-1] + 0.5 * (widths[i - 1] + widths[i]))
    return ys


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
    channel from the scenario, the simulator's channel kernels and its rules
    for which RSU's frame a vehicle gets in a tick
    (:class:`rfbump.sumo.radio_link.RadioLinks`). The controller is stepped
    only in ticks where some equipped vehicle has a frame or is not idle
    (LISTENING with no frame is the controller's fixed point: nothing
    changes).

    Per controller row, ``PF``/``PI`` (:mod:`rfbump.sumo.kernels`) hold what
    :func:`rfbump.sumo.kernels.observe` fills from SUMO (road-frame position,
    lane, speed, odometer, position relative to the bump site, present or
    not) and the limiter's state (what SUMO was last told, the vehicle type's
    own maximum speed).
    """

    def __init__(self, prep: Prepared, ls: Any, fleet: _Fleet, school_only: bool) -> None:
        from rfbump.ivu.controller import BoundStep, IvuMode, TickInputs
        from rfbump.sim.engine import make_ivu_params
        from rfbump.sumo.ivu_pool import IvuPool
        from rfbump.sumo.radio_link import RadioLinks, user_lanes_y_m

        self._TickInputs = TickInputs
        self._BoundStep = BoundStep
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
        if prep.site is None:
            specs = list(sim.rsus)
            # the generated network is the simulator's road frame
            self.frame = np.array([0.0, 0.0, 1.0, 0.0])
            lanes = np.unique(np.array(sim.lanes_forward_m + sim.lanes_reverse_m))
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
            self.frame = np.array([x0, y0, math.cos(heading), math.sin(heading)])
            lanes = user_lanes_y_m(_rsu_lanes_y(prep, ls))
        phases = [float(self.rng.uniform(0.0, 1.0 / channel.beacon_rate_hz)) for _ in specs]
        self.links = RadioLinks(specs, channel, self.pool.capacity, lanes, phases)
        self.lanes_y = self.links.lanes_y_m
        self._tracking, self._ignoring = _selection_modes()
        self._listening = int(IvuMode.LISTENING)
        self._releasing = int(IvuMode.RELEASING)
        self.steps_skipped = 0
        self.step_s = 0.0  # wall time in the controller's step (benchmarks)
        self.skip_idle = True
        self.commands: list[tuple[float, str, float]] = []
        self._no_frames = True  # the frame buffers hold no frame
        self._cap = 0
        self.PF: FloatArray = np.zeros((kn.PF_ROWS, 0))
        self.PI: IntArray = np.zeros((kn.PI_ROWS, 0), dtype=np.int64)
        self._alloc(self.pool.capacity)

    def _alloc(self, n: int) -> None:
        """(Re)allocate the per-row tables and the controller's input buffers."""
        old = self._cap

        def grow(a: npt.NDArray[Any] | None, fill: Any, dtype: Any) -> npt.NDArray[Any]:
            new = np.full(n, fill, dtype=dtype)
            if a is not None:
                new[: a.shape[0]] = a
            return new

        PF = np.zeros((kn.PF_ROWS, n))
        PF[kn.PF_COMMANDED] = np.nan
        PF[kn.PF_TYPE_MAX] = np.nan
        PI = np.zeros((kn.PI_ROWS, n), dtype=np.int64)
        PI[kn.PI_GI] = -1
        PI[kn.PI_ABSENT] = 1
        if old:
            PF[:, :old] = self.PF
            PI[:, :old] = self.PI
        self.PF, self.PI = PF, PI
        g = getattr
        self.row_exempt = grow(g(self, "row_exempt", None), False, bool)
        # Input buffers, refilled in place every tick.
        self.b_time = np.zeros(n)
        self.b_received = np.zeros(n, dtype=bool)
        self.b_rssi = np.full(n, np.nan)
        self.b_zs = np.full(n, np.nan)
        self.b_zl = np.full(n, np.nan)
        self.b_zo = np.full(n, np.nan)
        self.b_rid = np.full(n, -1, dtype=np.int64)
        self.b_decoded = np.zeros(n, dtype=bool)
        self.b_served = np.zeros(n, dtype=bool)
        self.b_rssi2 = np.full(n, np.nan)
        self.b_rid2 = np.full(n, -1, dtype=np.int64)
        self.b_zs2 = np.full(n, np.nan)
        self.b_zl2 = np.full(n, np.nan)
        self.b_zo2 = np.full(n, np.nan)
        self._frames = (
            self.b_received,
            self.b_rssi,
            self.b_decoded,
            self.b_zs,
            self.b_zl,
            self.b_zo,
            self.b_rid,
            self.b_served,
            self.b_rssi2,
            self.b_rid2,
            self.b_zs2,
            self.b_zl2,
            self.b_zo2,
        )
        self._no_frames = True
        self.inputs = self._TickInputs(
            time_s=self.b_time,
            speed_mps=self.PF[kn.PF_SPEED],
            odometer_m=self.PF[kn.PF_ODO],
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
            rssi2_dbm=self.b_rssi2,
            rsu2_id=self.b_rid2,
            zone_speed2_kmh=self.b_zs2,
            zone_length2_m=self.b_zl2,
            zone_offset2_m=self.b_zo2,
        )
        self.out_row = np.zeros(n, dtype=np.int64)
        self.out_speed = np.zeros(n)
        self.links.resize(n)
        self._cap = n
        self._bind()

    def _bind(self) -> None:
        """Bind the radio, the controller and the commands kernel to this tick's arrays.

        Their argument lists (some 150 arrays) are built here, once per
        (re)allocation of the pool or of the fleet's tables, not every tick.
        """
        st = self.pool.state
        self.links.bind(
            self.PF[kn.PF_X],
            self.PI[kn.PI_ABSENT],
            self.PI[kn.PI_LANE],
            self.PI[kn.PI_DIR],
            st.rsu_id,
            st.mode,
            self._tracking,
            self._ignoring,
            self._frames,
        )
        self.step_bound = self._BoundStep(st, self.inputs, self.params)
        f = self.fleet
        # The controller's limit and mode after its step are what step()'s
        # Commands would copy (limit_mps, state).
        self._cmd_args = (
            st.limit_mps,
            st.mode,
            self._releasing,
            self.release_mps * RELEASE_TOL,
            SET_MAX_SPEED_TOL_MPS,
            SET_MAX_SPEED_RISE_MPS,
            self.PF,
            self.PI,
            f.FF,
            f.FI,
            self.out_row,
            self.out_speed,
        )
        self._fleet_tables = (f.FF, f.FI)

    def warm_up(self) -> None:
        """Compile (or load from Numba's cache) the kernels of a tick, outside the timed loop.

        With no vehicle present the radio computes no link and the commands
        kernel sends nothing; the controller is stepped on a throwaway
        one-row state. Nothing of the run's state or random stream changes.
        """
        from rfbump.ivu.controller import warm_up

        self.links.beacons(0.0, self.dt_s)
        beacon = np.arange(len(self.links.specs), dtype=np.int64)
        self.links.receive_bound(beacon, np.random.default_rng(0))
        warm_up(self.params)
        kn.commands(
            np.zeros(self._cap),
            np.zeros(self._cap, dtype=np.int8),
            *self._cmd_args[2:],
        )

    def depart(self, vid: str, gi: int) -> None:
        row = self.pool.add(vid)
        if self.pool.capacity != self._cap:
            self._alloc(self.pool.capacity)
        self.links.reset_row(row)
        self.fleet.row[gi] = row
        PF, PI = self.PF, self.PI
        PI[kn.PI_GI, row] = gi
        PI[kn.PI_DIR, row] = 1 if self.fleet.cw[gi] == 0 else -1
        PI[kn.PI_RELEASE_SEEN, row] = 0
        self.row_exempt[row] = self.ls.vehicle.getVehicleClass(vid) == "emergency"
        type_max = self.ls.vehicle.getMaxSpeed(vid)
        PF[kn.PF_TYPE_MAX, row] = type_max
        PF[kn.PF_COMMANDED, row] = type_max

    def arrive(self, vid: str) -> None:
        row = self.pool.row_of.get(vid)
        if row is not None:
            gi = self.PI[kn.PI_GI, row]
            if gi >= 0:
                self.fleet.row[gi] = -1
            self.PI[kn.PI_GI, row] = -1
        self.pool.remove(vid)

    def tick(self, time_s: float, busy: int) -> None:
        """One controller tick for the equipped vehicles present now.

        :func:`rfbump.sumo.kernels.observe` has filled their rows this step;
        ``busy`` of them are not LISTENING.
        """
        got = False
        on_air = not self.school_only or self.prep.scenario.schedule.active(time_s)
        beacon = self.links.beacons(time_s, self.dt_s) if on_air else None
        if beacon is not None and beacon.size:
            n_links = self.links.receive_bound(beacon, self.rng)
            got = n_links > 0 and int(np.count_nonzero(self.b_received)) > 0
            self._no_frames = not got
        elif not self._no_frames:
            self.b_received.fill(False)
            self.b_decoded.fill(False)
            self.b_served.fill(False)
            self.b_rssi.fill(np.nan)
            self.b_zs.fill(np.nan)
            self.b_zl.fill(np.nan)
            self.b_zo.fill(np.nan)
            self.b_rid.fill(-1)
            self.b_rssi2.fill(np.nan)
            self.b_rid2.fill(-1)
            self._no_frames = True
        if self.skip_idle and not (got or busy):
            self.steps_skipped += 1
            return
        self.b_time.fill(time_s)
        t0 = time.perf_counter()
        self.step_bound()
        self.step_s += time.perf_counter() - t0
        f = self.fleet
        if f.FF is not self._fleet_tables[0] or f.FI is not self._fleet_tables[1]:
            self._bind()  # the fleet's tables grew (user networks)
        n = kn.commands(*self._cmd_args)
        if n:
            set_max = self.ls.vehicle.setMaxSpeed
            vehicle_of = self.pool.vehicle_of
            speeds = self.out_speed[:n].tolist()
            for row, speed in zip(self.out_row[:n].tolist(), speeds, strict=True):
                vid = vehicle_of[row]
                set_max(vid, speed)
                self.commands.append((time_s, vid, speed))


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
    user = prep.site is not None
    # Position and speed only: on the generated (straight) road the distance
    # along the carriageway is the position, the odometer its change since
    # the first step, the acceleration the change of speed (see
    # kernels.observe). They are read with libsumo's getters after each step,
    # not subscribed: a subscription costs SUMO time inside every step
    # (it looks each vehicle up and stores its results) and its results
    # still have to be converted, while a getter reads the same value from
    # the same state once (bench_sumo.py: 0.15-0.25 s less CPU on its short
    # road, some 5 % of SUMO's own cost).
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
        road_len = sc.road.length_m
        starts, zone_len = rec.starts, rec.zone_len
        dt = sc.step_length_s
        bump_len = prep.bump_length_m
        if rf is not None:
            PF, PI, frame, lanes_y = rf.PF, rf.PI, rf.frame, rf.lanes_y
        else:
            PF, PI = np.zeros((kn.PF_ROWS, 0)), np.zeros((kn.PI_ROWS, 0), dtype=np.int64)
            frame, lanes_y = np.array([0.0, 0.0, 1.0, 0.0]), np.zeros(1)
        no_mode = np.zeros(0, dtype=np.int8)
        listening = rf._listening if rf is not None else 0
        observe = kn.observe
        veh = ls.vehicle
        get_p, get_s = veh.getPosition, veh.getSpeed
        get_d, get_road, get_lane_pos = veh.getDistance, veh.getRoadID, veh.getLanePosition
        chain = itertools.chain.from_iterable
        nan1 = np.full(1, np.nan)
        gidx = np.zeros(0, dtype=np.int64)
        mode0 = rf.pool.state.mode if rf is not None else no_mode
        # Compile or load the kernels before the clock starts (no vehicle: no effect).
        args = (gidx, np.zeros(0), np.zeros(0), nan1, nan1, not user, road_len, dt)
        observe(0, *args, fleet.FF, fleet.FI, starts, zone_len, bump_len, rec.lo,
                PROFILE_BIN_M, rec.speed_sum, rec.speed_n, HARD_BRAKE_MPS2, rf is not None,
                PF, PI, frame, lanes_y, mode0, listening)  # fmt: skip
        if rf is not None:
            rf.warm_up()
        in_sumo_s = 0.0
        in_sumo_cpu_s = 0.0
        clock, cpu_clock = time.perf_counter, time.process_time
        steps = 0
        veh_steps = 0
        wall0 = time.perf_counter()
        cpu0 = time.process_time()
        # The vehicles in the network (departed, not arrived), sorted by id:
        # the order SUMO's subscription results came in, which the float sums
        # of the speed profile depend on.
        ids: list[str] = []
        index = fleet.index
        equipped = fleet.FI[kn.FI_EQUIPPED]
        obs_tail: tuple[Any, ...] | None = None
        while True:
            t0, c0 = clock(), cpu_clock()
            ls.simulationStep()
            in_sumo_s += clock() - t0
            in_sumo_cpu_s += cpu_clock() - c0
            steps += 1
            t = ls.simulation.getTime()
            departed = ls.simulation.getDepartedIDList()
            for vid in departed:
                bisect.insort(ids, vid)
                gi = fleet.depart(ls, vid, t)
                equipped = fleet.FI[kn.FI_EQUIPPED]  # (the fleet grows on user networks)
                if rf is not None and equipped[gi]:
                    rf.depart(vid, gi)
            arrived = ls.simulation.getArrivedIDList()
            for vid in arrived:
                del ids[bisect.bisect_left(ids, vid)]
            if rf is not None:
                for vid in arrived:
                    rf.arrive(vid)
                PF, PI = rf.PF, rf.PI  # (the pool grows as vehicles depart)
            k = len(ids)
            veh_steps += k
            if not k:
                if ls.simulation.getMinExpectedNumber() <= 0 or t >= end_s:
                    break
                continue
            if departed or arrived or k != gidx.shape[0]:
                gidx = np.fromiter(map(index.__getitem__, ids), dtype=np.int64, count=k)
            xy = np.fromiter(chain(map(get_p, ids)), dtype=np.float64, count=2 * k)
            v = np.fromiter(map(get_s, ids), dtype=np.float64, count=k)
            if user:
                odo = np.fromiter(map(get_d, ids), dtype=np.float64, count=k)
                on = np.fromiter((r == site_edge for r in map(get_road, ids)), dtype=bool, count=k)
                if on.any():
                    lane_pos = np.array([get_lane_pos(ids[i]) for i in np.flatnonzero(on)])
                    fleet.anchor_m[gidx[on]] = odo[on] - lane_pos + site_bump
                along = odo - fleet.anchor_m[gidx]  # NaN until it reaches the RSU's edge
            else:
                along = odo = nan1
            if departed or obs_tail is None:
                # The fleet's tables and the pool may have grown: observe's
                # arguments after the step's own (built once, not every step).
                obs_tail = (
                    not user,
                    road_len,
                    dt,
                    fleet.FF,
                    fleet.FI,
                    starts,
                    zone_len,
                    bump_len,
                    rec.lo,
                    PROFILE_BIN_M,
                    rec.speed_sum,
                    rec.speed_n,
                    HARD_BRAKE_MPS2,
                    rf is not None,
                    PF,
                    PI,
                    frame,
                    lanes_y,
                    rf.pool.state.mode if rf is not None else no_mode,
                    listening,
                )
            hard, present, busy = observe(k, gidx, xy, v, along, odo, *obs_tail)
            rec.hard_events += hard
            if rf is not None and present:
                rf.tick(t, busy)
            if phys is not None:
                cw = fleet.cw[gidx]
                if not user:
                    along = np.where(cw == 0, xy[0::2], road_len - xy[0::2])
                phys.control(ids, gidx, cw, along, v)
            if ls.simulation.getMinExpectedNumber() <= 0 or t >= end_s:
                break
    finally:
        ls.close()
    loop_s = time.perf_counter() - wall0
    loop_cpu_s = time.process_time() - cpu0
    result = _collect(prep, arm, arm_dir, rec, fleet, rf, phys, ssm)
    # Wall-clock split of the loop, for benchmarks/bench_sumo.py only (not a
    # metric: it differs between runs).
    result.timing_s = {
        "loop_s": loop_s,
        # this process's CPU time in the loop: what other jobs on a shared
        # machine do not inflate (they still share its caches)
        "loop_cpu_s": loop_cpu_s,
        "in_sumo_s": in_sumo_s,
        "in_rfbump_s": loop_s - in_sumo_s,
        "in_sumo_cpu_s": in_sumo_cpu_s,
        "in_rfbump_cpu_s": loop_cpu_s - in_sumo_cpu_s,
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
