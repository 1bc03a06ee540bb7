"""Run one arm of the co-simulation in-process through libsumo.

Kept as one file (over 800 lines): every arm runs the same loop over libsumo, with the
same detectors and figures; the arms differ only in how they command speed.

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
from rfbump.sumo.scenario import SumoScenario, VehicleClass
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
# limit is lifted, and, while it rises (a belief that moves the zone away, the
# step up to the bump's bound near the zone's end), once it has risen by
# SET_MAX_SPEED_RISE_MPS (1.8 km/h): SUMO's maximum speed is never above the
# IVU's limit, at most 0.5 m/s below it while it rises. (With the controller
# of sessions 1-4, whose release was a ramp of 0.1-0.3 m/s per tick, this sent
# about a third of its commands.)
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
            lo = sc.road.site_of(r)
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


class _RfControl:
    """The IVU of every equipped vehicle, fed by the channel models.

    Built from the site's simulator scenario (``SumoScenario.sim``) exactly
    as the simulator builds it: the controller's parameters, the site table
    from a commissioning survey included, from
    :func:`rfbump.sim.engine.make_ivu_params` (``[ivu] calibration``: by
    default a survey of the site driven in the simulator,
    :func:`rfbump.sim.engine.survey_of`; never the channel's ground truth
    unless the scenario asks for that oracle), the RSUs' transmitters and the
    channel from the scenario, the simulator's radio kernels
    (:class:`rfbump.sumo.radio_link.RadioLinks`: every frame heard goes to
    the controller) and its wheel odometry's scale error
    (:func:`rfbump.sim.sensors.odometer_scale`). Each SUMO step is a
    controller tick (:func:`rfbump.ivu.controller.step` on the whole pool of
    rows); it is skipped only when no equipped vehicle has a frame and
    every row is *idle*: no RSU tracked and LISTENING (or EXEMPT), the
    controller's fixed point, where a tick with no frame changes nothing.

    Per controller row, ``PF``/``PI`` (:mod:`rfbump.sumo.kernels`) hold what
    :func:`rfbump.sumo.kernels.observe` fills from SUMO (road-frame position,
    lane, speed, odometer, position relative to the bump site, present or
    not) and the limiter's state (what SUMO was last told, the vehicle type's
    own maximum speed).
    """

    def __init__(self, prep: Prepared, ls: Any, fleet: _Fleet, school_only: bool) -> None:
        from rfbump.ivu import controller as ivu
        from rfbump.ivu import slots as ivu_slots
        from rfbump.radio.channel import radio_range_m
        from rfbump.sim import engine
        from rfbump.sumo.ivu_pool import IvuPool
        from rfbump.sumo.radio_link import TABLE_MARGIN_M, RadioLinks, user_lanes_y_m

        self._ivu = ivu
        self.prep = prep
        self.ls = ls
        self.fleet = fleet
        self.school_only = school_only
        sim = prep.scenario.sim
        if sim.positioning != "rssi":  # (SumoScenario refuses it already)
            raise ScenarioError(
                f"{sim.positioning!r} is not modelled in the co-simulation; allowed: rssi",
                key="positioning",
            )
        self.params = engine.make_ivu_params(sim)
        self.release_mps = self.params.release_limit_mps
        self.pool = IvuPool(self.params, capacity=64)
        self.rng = np.random.default_rng([prep.scenario.seed, 3])
        self.dt_s = prep.scenario.step_length_s
        self.generated = prep.site is None
        self.odometer_sd = float(sim.odometer_scale_sd)
        channel = sim.channel
        if self.generated:
            specs = list(sim.rsus)
            # the generated network is the simulator's road frame
            self.frame = np.array([0.0, 0.0, 1.0, 0.0])
            lanes = engine.scenario_lanes(sim)
            # The tables and the site's fixed shadowing over the road, as the
            # simulator lays them out for vehicles driving all of it.
            lo, hi = -TABLE_MARGIN_M, sim.road_length_m + TABLE_MARGIN_M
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
            reach = float(radio_range_m(channel, specs[0].tx)) + TABLE_MARGIN_M
            lo, hi = -reach, reach
        # (The site's fixed shadowing is drawn on these lanes: on a user's
        # network, on its own lines, not on the surveyed twin's lanes.)
        site = engine.site_field(replace(sim, rsus=tuple(specs)), lanes, lo, hi)
        self.radio_seed = int(self.rng.integers(0, 2**63))
        phases = [float(self.rng.uniform(0.0, 1.0 / channel.beacon_rate_hz)) for _ in specs]
        self.links = RadioLinks(
            specs, channel, self.pool.capacity, lanes, phases, self.radio_seed, (lo, hi), site
        )
        self.lanes_y = self.links.lanes_y_m
        # Each zone's speed as its payload announces it, for the book-keeping
        # of the hold (kernels.commands); the fallback zone's too.
        self.zone_ids = np.append(self.links.rsu_ids, ivu_slots.FALLBACK_ID).astype(np.int64)
        self.zone_mps = kmh_to_mps(
            np.append(self.links.zone_speed_kmh, paper.FALLBACK_ZONE_SPEED_KMH)
        )
        self.steps_skipped = 0
        self.step_s = 0.0  # wall time in the controller's step (benchmarks)
        self.skip_idle = True
        self.commands: list[tuple[float, str, float]] = []
        self._cap = 0
        self.PF: FloatArray = np.zeros((kn.PF_ROWS, 0))
        self.PI: IntArray = np.zeros((kn.PI_ROWS, 0), dtype=np.int64)
        self.exempt: BoolArray = np.zeros(0, dtype=np.bool_)
        self.idle: BoolArray = np.zeros(0, dtype=np.bool_)
        self._alloc(self.pool.capacity)

    def _alloc(self, n: int) -> None:
        """(Re)allocate the per-row tables and the controller's input buffers."""
        old = self._cap
        PF = np.zeros((kn.PF_ROWS, n))
        PF[kn.PF_COMMANDED] = np.nan
        PF[kn.PF_TYPE_MAX] = np.nan
        PF[kn.PF_DIR] = 1.0
        PF[kn.PF_ODO_SCALE] = 1.0
        PI = np.zeros((kn.PI_ROWS, n), dtype=np.int64)
        PI[kn.PI_GI] = -1
        PI[kn.PI_ABSENT] = 1
        exempt = np.zeros(n, dtype=np.bool_)
        idle = np.ones(n, dtype=np.bool_)
        if old:
            PF[:, :old] = self.PF
            PI[:, :old] = self.PI
            exempt[:old] = self.exempt
            idle[:old] = self.idle
        self.PF, self.PI = PF, PI
        self.exempt, self.idle = exempt, idle
        ivu = self._ivu
        # The controller's inputs, refilled in place every tick (frames: new
        # views of the radio's buffers). Neither GNSS nor markers, nor a
        # heading: positioning by RSSI.
        self.inputs = ivu.TickInputs.make(
            n, time_s=0.0, speed_mps=0.0, odometer_m=0.0, exempt=self.exempt
        )
        self.inputs.speed_mps = self.PF[kn.PF_SPEED]
        self.inputs.odometer_m = self.PF[kn.PF_ODO]
        self.inputs.exempt = self.exempt
        self._no_frames = ivu.Frames.empty()
        self.out_row = np.zeros(n, dtype=np.int64)
        self.out_speed = np.zeros(n)
        self.links.resize(n)
        self.links.bind(
            self.PF[kn.PF_X], self.PI[kn.PI_ABSENT], self.PI[kn.PI_LANE], self.PI[kn.PI_GI],
            self.PF[kn.PF_DIR],
        )  # fmt: skip
        self._cap = n
        self._bind()

    def _bind(self) -> None:
        """Bind the commands kernel's argument list (once per (re)allocation, not every tick)."""
        f = self.fleet
        self._cmd_tail = (
            self.zone_ids,
            self.zone_mps,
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

    def compile(self) -> None:
        """Compile (or load from Numba's cache) the kernels of a tick, outside the timed loop.

        With no vehicle present the radio computes no link and the commands
        kernel sends nothing; the controller is stepped on a throwaway
        one-row state with one frame. Nothing of the run's state or random
        stream changes.
        """
        from rfbump.sim.sensors import odometer_scale

        ivu = self._ivu
        self.links.compile()
        odometer_scale(np.zeros(0, dtype=np.int64), self.radio_seed, self.odometer_sd, np.zeros(0))
        frames = ivu.Frames.make([0], rssi_dbm=-70.0)
        inputs = ivu.TickInputs.make(1, time_s=0.0, speed_mps=10.0, odometer_m=0.0, frames=frames)
        ivu.step(ivu.init_state(1, self.params), inputs, self.params)
        nothing = np.zeros(self._cap, dtype=np.int64)
        kn.commands(np.zeros(self._cap), nothing, *self._cmd_tail)

    def depart(self, vid: str, gi: int) -> None:
        from rfbump.sim.sensors import odometer_scale

        row = self.pool.add(vid)
        if self.pool.capacity != self._cap:
            self._alloc(self.pool.capacity)
        self.links.reset_row(row)
        # A fresh row listens from the vehicle's departure (odometer 0); on
        # the generated road no RSU stands before its start (as the
        # simulator's road): both make the fresh row the controller's fixed
        # point until a frame comes.
        fresh = self.pool.state.rows(row, row + 1)
        fresh.listening_since(0.0)
        if self.generated:
            fresh.no_pole_before(0.0)
        self.idle[row] = True
        self.fleet.row[gi] = row
        PF, PI = self.PF, self.PI
        PI[kn.PI_GI, row] = gi
        PI[kn.PI_HELD, row] = 0
        PI[kn.PI_RELEASE_SEEN, row] = 0
        PF[kn.PF_DIR, row] = 1.0 if self.fleet.cw[gi] == 0 else -1.0
        scale = np.zeros(1)
        odometer_scale(np.array([gi], dtype=np.int64), self.radio_seed, self.odometer_sd, scale)
        PF[kn.PF_ODO_SCALE, row] = scale[0]
        self.exempt[row] = self.ls.vehicle.getVehicleClass(vid) == "emergency"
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
            self.idle[row] = True
        self.pool.remove(vid)

    def tick(self, time_s: float, tick: int, busy: int) -> None:
        """One controller tick (number ``tick``) for the equipped vehicles present now.

        :func:`rfbump.sumo.kernels.observe` has filled their rows this step;
        ``busy`` of them are not idle.
        """
        on_air = not self.school_only or self.prep.scenario.schedule.active(time_s)
        beacon = self.links.beacons(time_s, self.dt_s) if on_air else None
        frames = self._no_frames
        if beacon is not None and beacon.size:
            frames, _ = self.links.receive(beacon, tick)
        if self.skip_idle and not (frames.vehicle.size or busy):
            self.steps_skipped += 1
            return
        inputs = self.inputs
        inputs.frames = frames
        inputs.time_s.fill(time_s)
        t0 = time.perf_counter()
        _, cmd = self._ivu.step(self.pool.state, inputs, self.params)
        self.step_s += time.perf_counter() - t0
        self.pool.idle(cmd.state, self.idle)
        f = self.fleet
        if f.FF is not self._fleet_tables[0] or f.FI is not self._fleet_tables[1]:
            self._bind()  # the fleet's tables grew (user networks)
        n = kn.commands(cmd.limit_mps, cmd.rsu_id, *self._cmd_tail)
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


def _check_arm(prep: Prepared, arm: str) -> None:
    """Refuse an unknown arm, and the physical bump on a user's network (it has no bump edge)."""
    if arm not in ARMS:
        raise ParameterError("arm", arm, " | ".join(ARMS))
    if arm == "physical" and prep.site is not None:
        raise ParameterError(
            "--arm",
            arm,
            "none | rf | rf_school on a user network (the physical bump "
            "needs the generated road's bump edge)",
        )


def _along_site(
    ls: Any, ids: list[str], gidx: IntArray, odo: FloatArray, fleet: _Fleet, edge: str,
    bump_m: float,
) -> FloatArray:  # fmt: skip
    """On a user's network: each vehicle's distance past the bump site (NaN before its edge).

    A vehicle on the site's edge anchors its odometer there (its lane position
    against the bump's); from then on its odometer, less the anchor, is the
    distance along the carriageway.
    """
    k = len(ids)
    get_road = ls.vehicle.getRoadID
    on = np.fromiter((r == edge for r in map(get_road, ids)), dtype=bool, count=k)
    if on.any():
        lane_pos = np.array([ls.vehicle.getLanePosition(ids[i]) for i in np.flatnonzero(on)])
        fleet.anchor_m[gidx[on]] = odo[on] - lane_pos + bump_m
    along: FloatArray = odo - fleet.anchor_m[gidx]
    return along


def _timing(
    loop_s: float, loop_cpu_s: float, in_sumo_s: float, in_sumo_cpu_s: float, steps: int,
    veh_steps: int, rf: _RfControl | None,
) -> dict[str, float]:  # fmt: skip
    """The wall-clock split of an arm's loop, for benchmarks/bench_sumo.py only.

    (Not a metric: it differs between runs. ``loop_cpu_s``: this process's CPU
    time in the loop, which other jobs on a shared machine do not inflate.)
    """
    return {
        "loop_s": loop_s,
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
    _check_arm(prep, arm)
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
        no_rows = np.zeros(0, dtype=np.bool_)
        observe = kn.observe
        veh = ls.vehicle
        get_p, get_s = veh.getPosition, veh.getSpeed
        get_d = veh.getDistance
        chain = itertools.chain.from_iterable
        nan1 = np.full(1, np.nan)
        gidx = np.zeros(0, dtype=np.int64)
        idle0 = rf.idle if rf is not None else no_rows
        # Compile or load the kernels before the clock starts (no vehicle: no effect).
        args = (gidx, np.zeros(0), np.zeros(0), nan1, nan1, not user, road_len, dt)
        observe(0, *args, fleet.FF, fleet.FI, starts, zone_len, bump_len, rec.lo,
                PROFILE_BIN_M, rec.speed_sum, rec.speed_n, HARD_BRAKE_MPS2, rf is not None,
                PF, PI, frame, lanes_y, idle0)  # fmt: skip
        if rf is not None:
            rf.compile()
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
                along = _along_site(ls, ids, gidx, odo, fleet, site_edge, site_bump)
            else:
                along = odo = nan1
            if departed or obs_tail is None:
                # The fleet's tables and the pool may have grown: observe's
                # arguments after the step's own (built once, not every step).
                obs_tail = (not user, road_len, dt, fleet.FF, fleet.FI, starts, zone_len,
                            bump_len, rec.lo, PROFILE_BIN_M, rec.speed_sum, rec.speed_n,
                            HARD_BRAKE_MPS2, rf is not None, PF, PI, frame, lanes_y,
                            rf.idle if rf is not None else no_rows)  # fmt: skip
            hard, present, busy = observe(k, gidx, xy, v, along, odo, *obs_tail)
            rec.hard_events += hard
            if rf is not None and present:
                rf.tick(t, round(t / dt), busy)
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
    result.timing_s = _timing(loop_s, loop_cpu_s, in_sumo_s, in_sumo_cpu_s, steps, veh_steps, rf)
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
