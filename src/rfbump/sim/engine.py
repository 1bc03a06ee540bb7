"""The simulation engine: radio, IVU controller and vehicle dynamics, chunk by chunk.

Kept as one file (over 800 lines): the arrays a run shares with its workers, the
chunking and the merge of their results are one data layout.

One tick (fixed step :math:`\\Delta t`, 0.1 s by default), for every vehicle
on the road (structure of arrays):

1. vehicles whose arrival time has come enter their carriageway;
2. each enabled RSU that sends a beacon in this tick is evaluated only against
   the vehicles within its radio range (:func:`rfbump.radio.channel.radio_range_m`;
   farther links are skipped, not computed, and counted apart): the median
   link from the RSU's :class:`~rfbump.radio.channel.LinkTable` (path loss,
   yagi gain, geometry), Gudmundson shadowing advanced by the distance moved,
   fading, blockage; the frame is detected (RSSI measured) and decoded (PER draw);
3. each vehicle keeps at most one frame: from the RSU its IVU tracks, else the
   strongest;
4. the IVU controller :func:`rfbump.ivu.controller.step` (the same function
   the runtime daemon and the SUMO co-simulation call) turns the frames into a
   speed limit;
5. dynamics: IDM car-following capped by the limiter, first-order actuator,
   braking bounded by the brakes and the tyre-road friction
   (:mod:`rfbump.physics.vehicle`);
6. book-keeping: zone crossings, braking onsets (trigger or false braking),
   releases, exits, traces and events.

Steps 2, 3, 5 and 6 are fused loops (:mod:`rfbump.sim.kernels`, compiled by
Numba when the ``sim`` extra is installed); step 4 is the controller's own
NumPy code. Vehicles are simulated in chunks of a few thousand (whole lanes of
car-following vehicles together), each chunk from the first tick to the last,
so that the controller's arrays stay in the cache; chunks may run in several
processes (:attr:`RunOptions.workers`). Vehicles that left the road are moved
out of the chunk's window, so the controller is called only for vehicles on it.

Everything random comes from :class:`numpy.random.Generator` objects seeded by
the scenario's seed: traffic from the seed itself, each chunk's radio draws
from the seed and the chunk's number. A run is reproducible from its seed and
does not depend on the number of workers.

Traffic runs may hold ``replicas`` independent copies of the road (the same
geometry, separate traffic), so that many approaches advance together;
vehicles interact (IDM) only with the leader in their own lane of their own copy.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from rfbump import paper
from rfbump.errors import ParameterError, ScenarioError
from rfbump.ivu import controller as ivu
from rfbump.physics.vehicle import sample_speed_kmh
from rfbump.protocol.frame import MARKER_LEAD_M
from rfbump.radio.channel import (
    ChannelParams,
    Transmitter,
    blockage_std_db,
    link_table,
    radio_range_m,
)
from rfbump.radio.fading import fading_db_quantile
from rfbump.sim import draws
from rfbump.sim.scenario import FlowSpec, RsuSpec, Scenario
from rfbump.units import kmh_to_mps

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

from rfbump.sim.chunk import (  # noqa: E402 - re-exported names of the engine's tables
    EVENT_CODE,
    EVENT_KEYS,
    EVENT_NAMES,
    FRAME_KEYS,
    RANGING_BIN_M,
    RANGING_MAX_M,
    TRACE_KEYS,
    Chunk,
)

__all__ = ["EVENT_CODE", "EVENT_NAMES", "FRAME_KEYS", "RANGING_BIN_M", "TRACE_KEYS"]


@dataclass
class SimResult:
    """Everything a run produced, per vehicle and per vehicle-RSU pair.

    Shapes: ``(n,)`` per vehicle, ``(n, r)`` per vehicle and RSU.
    Speeds in m/s, positions in m (road axis), times in s; NaN where a value
    never occurred (a vehicle that never crossed a zone).
    """

    scenario: Scenario
    direction: IntArray
    class_index: IntArray
    class_names: tuple[str, ...]
    exempt: BoolArray
    desired_mps: FloatArray
    entry_m: FloatArray
    spawn_s: FloatArray
    exit_s: FloatArray
    path_m: FloatArray
    final_limit_mps: FloatArray
    final_speed_mps: FloatArray
    final_state: IntArray
    limited_at_end: BoolArray
    peak_decel_mps2: FloatArray
    peak_demand_decel_mps2: FloatArray
    peak_jerk_mps3: FloatArray
    collided: BoolArray
    false_brakings: IntArray
    served: BoolArray
    zone_speed_mps: FloatArray
    zone_max_speed_mps: FloatArray
    zone_entry_s: FloatArray
    trigger_m: FloatArray
    trigger_speed_mps: FloatArray
    trigger_error_m: FloatArray
    ranging_hist: IntArray
    ivu_zone_error_m: FloatArray
    steps: int
    vehicle_rsu_steps: int
    events: dict[str, npt.NDArray[Any]]
    traces: dict[str, npt.NDArray[Any]] | None
    state_names: dict[int, str] = field(default_factory=dict)
    skipped_vehicle_rsu_steps: int = 0
    frames: dict[str, npt.NDArray[Any]] | None = None
    #: The run's vehicle number of each row (``RunOptions.only`` simulates a few).
    vehicle_ids: IntArray | None = None

    @property
    def vehicles(self) -> int:
        """Number of vehicles in the run."""
        return int(self.direction.shape[0])


def make_ivu_params(scenario: Scenario, survey: Any = None) -> Any:
    """Build the controller's ``IvuParams``: its site table, then the ``[ivu]`` table.

    ``[ivu] calibration = "site"`` (the default): the site table from a
    commissioning survey of the site (:func:`rfbump.ivu.sitetable.from_survey`):
    the ``survey`` given (a :class:`rfbump.sim.survey.SiteSurvey`), else the
    file named by ``[ivu] survey``, else a survey of the scenario itself
    driven now (:func:`survey_of`: three drives with their own seed).
    ``"ground_truth"``: an oracle's table, read from the simulator's channel
    (for comparison only); ``"none"``: no table, every RSU the generic model.
    Other keys of ``[ivu]`` are fields of :class:`rfbump.ivu.controller.IvuParams`.
    """
    given = dict(scenario.ivu)
    mode = given.pop("calibration", "site")
    survey_file = given.pop("survey", None)
    if mode not in CALIBRATIONS:
        raise ScenarioError(
            f"{mode!r} is not allowed; allowed: {', '.join(CALIBRATIONS)}", key="ivu.calibration"
        )
    from rfbump.ivu import sitetable

    tables = sitetable.generic_only()
    if mode == "site":
        if survey is None and survey_file is not None:
            from rfbump.sim.survey import load_survey

            if not isinstance(survey_file, str):
                raise ScenarioError(f"expected a file name, got {survey_file!r}", key="ivu.survey")
            survey = load_survey(survey_file)
        if survey is None:
            survey = survey_of(scenario)
        tables = sitetable.from_survey(survey)
    elif mode == "ground_truth":
        tables = sitetable.from_survey(ground_truth_survey(scenario))
    kwargs: dict[str, Any] = {"tables": tables, **_fleet_braking(scenario)}
    allowed = {f.name for f in fields(ivu.IvuParams)} - {"tables"}
    for key, value in given.items():
        if key not in allowed:
            raise ScenarioError(
                f"unknown key; allowed: {', '.join(sorted(allowed))}", key=f"ivu.{key}"
            )
        kwargs[key] = value
    try:
        return ivu.IvuParams(**kwargs)
    except ParameterError as exc:
        raise ScenarioError(
            f"{exc.value!r} is out of range: allowed {exc.allowed}", key=f"ivu.{exc.name}"
        ) from exc


def _fleet_braking(scenario: Scenario) -> dict[str, Any]:
    """The limiter's lag the IVU allows for: the slowest actuator of the classes it limits.

    (Each IVU is fitted to a vehicle and configured for its brakes; the
    simulator fits one configuration to the fleet, the slowest one.)
    """
    limited = set()
    for flow in (scenario.forward, scenario.reverse):
        if flow.share > 0:
            limited |= {c for c, share in flow.mix if share > 0}
    classes = [scenario.classes[c] for c in sorted(limited) if not scenario.classes[c].exempt]
    lag = max((c.actuator_lag_s for c in classes), default=0.0)
    return {"limiter_lag_s": min(lag + scenario.limiter_tau_s, 5.0)}


def ground_truth_survey(scenario: Scenario) -> Any:
    """An oracle survey: the site table a perfect survey would give, read from the simulator.

    For comparison only (``calibration = "ground_truth"``): many noise-free
    drives of the scenario's mean channel (its fixed shadowing included),
    with the channel's own shadowing and fading figures put in as the noise.
    """
    from rfbump.sim.survey import survey_site

    quiet = replace(
        scenario,
        channel=replace(
            scenario.channel,
            shadowing_db=0.0,
            fading=replace(scenario.channel.fading, model="none"),
        ),
    )
    sv = survey_site(quiet, drives=2, seed=1)
    ch = scenario.channel
    rsus = tuple(
        replace(
            r,
            shadow_db=max(ch.shadowing_db, 0.5),
            decorrelation_m=ch.decorrelation_m,
            fade_db=4.0 if ch.fading.model != "none" else 0.5,
        )
        for r in sv.rsus
    )
    return replace(sv, rsus=rsus)


#: The ``[ivu] calibration`` modes (see :func:`make_ivu_params`).
CALIBRATIONS = ("site", "ground_truth", "none")
#: Seed salt of the survey driven for a scenario that names none.
SURVEY_SALT = 0x5A17E


_SURVEYS: dict[str, Any] = {}


def survey_of(scenario: Scenario, drives: int = 3) -> Any:
    """A survey of ``scenario`` itself (``drives`` drives, seeded from its seed; cached).

    What ``calibration = "site"`` uses when no survey is given: the site as
    it is now, surveyed by cars other than the run's own.
    """
    from rfbump.sim.survey import survey_site
    from rfbump.sim.toml_out import scenario_toml

    key = f"{drives}:{scenario_toml(replace(scenario, ivu={}, vehicles=1))}"
    got = _SURVEYS.get(key)
    if got is None:
        if len(_SURVEYS) > 64:
            _SURVEYS.clear()
        got = _SURVEYS[key] = survey_site(
            scenario, drives=drives, seed=(scenario.seed ^ SURVEY_SALT) % 2**62
        )
    return got


def _state_names() -> dict[int, str]:
    names = {int(m.value): str(m.name) for m in ivu.IvuMode}
    return {c: names.get(c, str(c)) for c in range(max(names) + 1)}


# --- traffic generation ----------------------------------------------------------


@dataclass(frozen=True)
class _Fleet:
    direction: IntArray
    lane_y: FloatArray
    entry: FloatArray
    exit: FloatArray
    spawn: FloatArray
    leader: IntArray
    cls: IntArray
    desired: FloatArray


def _generate(scenario: Scenario, rng: np.random.Generator, replicas: int) -> _Fleet:
    names = tuple(scenario.classes)
    n = scenario.vehicles
    total_share = scenario.forward.share + scenario.reverse.share
    n_fwd = round(n * scenario.forward.share / total_share) if total_share > 0 else 0
    parts: list[dict[str, Any]] = []
    for flow, lanes, d, count in (
        (scenario.forward, scenario.lanes_forward_m, 1, n_fwd),
        (scenario.reverse, scenario.lanes_reverse_m, -1, n - n_fwd),
    ):
        if count == 0:
            continue
        parts.append(_generate_flow(scenario, flow, lanes, d, count, replicas, names, rng))
    keys = ("direction", "lane_y", "entry", "exit", "spawn", "stream", "cls", "desired")
    cat = {k: np.concatenate([p[k] for p in parts]) for k in keys}
    # Streams of the two directions must not collide.
    offset = 0
    streams = []
    for p in parts:
        streams.append(p["stream"] + offset)
        offset += int(p["stream"].max()) + 1
    cat["stream"] = np.concatenate(streams)
    order = np.lexsort((cat["stream"], cat["spawn"]))
    for k in keys:
        cat[k] = cat[k][order]
    leader = np.full(n, -1, dtype=np.int64)
    # Leader: previous vehicle (in spawn order) of the same stream.
    s = cat["stream"]
    by_stream = np.lexsort((np.arange(n), s))
    same = s[by_stream][1:] == s[by_stream][:-1]
    leader[by_stream[1:][same]] = by_stream[:-1][same]
    return _Fleet(
        direction=cat["direction"].astype(np.int64),
        lane_y=cat["lane_y"],
        entry=cat["entry"],
        exit=cat["exit"],
        spawn=cat["spawn"],
        leader=leader,
        cls=cat["cls"].astype(np.int64),
        desired=cat["desired"],
    )


def _generate_flow(
    scenario: Scenario,
    flow: FlowSpec,
    lanes: tuple[float, ...],
    d: int,
    count: int,
    replicas: int,
    names: tuple[str, ...],
    rng: np.random.Generator,
) -> dict[str, Any]:
    n_streams = replicas * len(lanes)
    stream = np.arange(count) % n_streams
    lane_index = stream % len(lanes)
    mean_h = 3600.0 / flow.flow_vph
    headway = flow.min_headway_s + rng.exponential(max(mean_h - flow.min_headway_s, 1e-9), count)
    # Cumulative headway within each stream (vehicles of a stream in index order).
    order = np.lexsort((np.arange(count), stream))
    cum = np.empty(count)
    h_sorted = headway[order]
    s_sorted = stream[order]
    csum = np.cumsum(h_sorted)
    first = np.r_[True, s_sorted[1:] != s_sorted[:-1]]
    base = np.maximum.accumulate(np.where(first, csum - h_sorted, 0.0))
    cum[order] = csum - base
    shares = np.array([w for _, w in flow.mix])
    cls_local = rng.choice(len(shares), size=count, p=shares / shares.sum())
    cls = np.array([names.index(flow.mix[i][0]) for i in range(len(flow.mix))])[cls_local]
    desired = np.empty(count)
    if flow.speed_kmh is not None:
        desired[:] = kmh_to_mps(flow.speed_kmh)
    else:
        for ci in np.unique(cls):
            sel = cls == ci
            c = scenario.classes[names[ci]]
            desired[sel] = kmh_to_mps(sample_speed_kmh(c, int(sel.sum()), rng))
    entry_default = 0.0 if d > 0 else scenario.road_length_m
    entry = np.full(count, flow.entry_m if flow.entry_m is not None else entry_default)
    exit_ = np.full(count, scenario.road_length_m if d > 0 else 0.0)
    return {
        "direction": np.full(count, d),
        "lane_y": np.asarray(lanes)[lane_index],
        "entry": entry,
        "exit": exit_,
        "spawn": cum,
        "stream": stream,
        "cls": cls,
        "desired": desired,
    }


# --- the run -----------------------------------------------------------------------


@dataclass(frozen=True)
class RunOptions:
    """How to run (not what): replicas, traces, chunks, processes.

    Attributes
    ----------
    replicas
        Independent copies of the road stepped together (traffic mode).
    trace_vehicles
        Number of vehicles (the first ones) whose every tick on the road is
        traced; -1: all.
    trace_ids
        Further vehicles to trace, by number (the ``vehicle`` column of the
        events and of a sweep's failing approaches): the way to look inside one
        approach of a large run without tracing all before it.
    independent
        Every vehicle alone on its own copy of the road, all starting at t = 0
        (no car following): the fastest way to many approaches.
    chunk_vehicles
        Vehicles are simulated in chunks of about this many (whole lanes of
        interacting vehicles stay together), each from start to end with its
        own random stream (seeded from the scenario's seed and the chunk's
        number), so that the controller's arrays stay in the cache. Results
        depend on the chunk size, never on ``workers``.
    workers
        Processes that simulate chunks in parallel (1: in this process).
    jit
        Use the Numba-compiled kernels (:mod:`rfbump.sim.kernels`) when Numba
        is installed; ``False`` runs the same kernels as plain Python (same
        results, much slower).
    record_frames
        Also record every frame the traced vehicles detect, from every RSU
        (:data:`FRAME_KEYS`, :attr:`SimResult.frames`): a survey drive's log.
    oracle
        Drive every vehicle with the oracle IVU instead of the controller
        (:func:`rfbump.sim.kernels.oracle`: the same braking plan from the
        true distance to the zone; no radio): the floor of the time lost.
    only
        With ``independent``, simulate only these vehicles (by number) of the
        run's fleet: each gives exactly the drive it has in the full run
        (every draw is keyed by vehicle, :mod:`rfbump.sim.draws`).
    """

    replicas: int = 1
    trace_vehicles: int = 0
    trace_ids: tuple[int, ...] = ()
    independent: bool = False
    chunk_vehicles: int = 8192
    workers: int = 1
    jit: bool = True
    record_frames: bool = False
    only: tuple[int, ...] = ()
    oracle: bool = False


@dataclass(frozen=True)
class _Shared:
    """Everything a chunk needs that is the same for every chunk (picklable)."""

    scenario: Scenario
    params: Any
    trace_mask: BoolArray  # (n,): vehicle traced
    max_steps: int
    beacons: BoolArray  # (max_steps + 1, r): RSU r sends a beacon in tick k
    rsu_x: FloatArray
    ranges: FloatArray
    rsu_ids: IntArray
    rsu_cw: IntArray
    zone_start: FloatArray
    zone_end: FloatArray
    zone_speed_kmh: FloatArray
    zone_length_m: FloatArray
    zone_offset_m: FloatArray
    zone_speed_mps: FloatArray
    marker_offset_m: FloatArray  # (r,): announced marker-to-zone distance (NaN: none)
    bearing_deg: FloatArray  # (r,): of the direction each serves
    zone_lat_deg: FloatArray
    zone_lon_deg: FloatArray
    tab_u0: FloatArray
    tab_du: FloatArray
    tab_scale: FloatArray
    tab_xtx: FloatArray
    tab_vals: FloatArray
    tab_npts: IntArray
    per_lo_dbm: float
    per_step_db: float
    per_tab: FloatArray
    block_std_db: float
    release_mps: float
    base_seed: int
    chunk_count: int
    jit: bool
    site_field: FloatArray  # (r, lanes, nodes): the site's fixed shadowing [dB]
    site_x0_m: float
    site_step_m: float
    node_m: float
    fade_db_table: FloatArray
    record_frames: bool
    oracle: bool
    oracle_plan_mps2: float
    oracle_lag_s: float
    # Markers simulated (positioning "marker"): position, the detector's key, the RSU
    # and whether it is its group's lead, rate, earshot, link tables, channel.
    marker_x: FloatArray
    marker_ids: IntArray
    marker_rsu: IntArray
    marker_lead: npt.NDArray[np.bool_]
    # What each transmitter's frames announce: the zone start beyond it, its speed, length.
    marker_distance: FloatArray
    marker_zone_speed_kmh: FloatArray
    marker_zone_length_m: FloatArray
    marker_rate: FloatArray
    marker_range: FloatArray
    mtab_u0: FloatArray
    mtab_du: FloatArray
    mtab_scale: FloatArray
    mtab_vals: FloatArray
    mtab_npts: IntArray
    marker_sigma: FloatArray
    marker_decorr: FloatArray
    marker_fade: FloatArray
    outage_lo: FloatArray
    outage_hi: FloatArray


_PER_STEP_DB = 0.01
_TABLE_MARGIN_M = 50.0
# Shadowing nodes are this share of the decorrelation distance apart (and at least 0.25 m).
_NODES_PER_DECORRELATION = 8.0


def scenario_lanes(scenario: Scenario) -> FloatArray:
    """Lateral positions of every lane of the road, sorted [m] (the engine's lane index)."""
    return np.unique(np.asarray(scenario.lanes_forward_m + scenario.lanes_reverse_m, dtype=float))


def shadow_node_m(decorrelation_m: float) -> float:
    """Spacing of the keyed shadowing's nodes [m] for a decorrelation distance [m]."""
    return max(decorrelation_m / _NODES_PER_DECORRELATION, 0.5)


def site_field(
    scenario: Scenario, lanes_y_m: FloatArray, x_lo_m: float, x_hi_m: float
) -> tuple[FloatArray, float, float]:
    """The site's fixed shadowing per RSU and lane: ``(field, x0_m, step_m)``.

    A first-order autoregression along the road (nodes ``step_m`` apart from
    ``x0_m``, correlation :math:`e^{-\\Delta/d_c}` between neighbours, deviation
    ``site_shadowing_db``), keyed by the channel's ``site_seed``, the RSU's
    index and the lane's index: every vehicle in a lane meets the same values.
    With ``site_changed`` = c, the field is :math:`\\sqrt{1-c}F_0 + \\sqrt{c}F_1`
    (:math:`F_1` from a second seed), so a survey of the site before the
    change saw :math:`F_0`. Shape ``(rsus, lanes, nodes)``; ``(rsus, lanes, 1)``
    of zeros when off.
    """
    ch = scenario.channel
    nr = len(scenario.rsus)
    nl = max(int(np.asarray(lanes_y_m).size), 1)
    if ch.site_shadowing_db <= 0.0 or nr == 0:
        return np.zeros((max(nr, 1), nl, 1)), 0.0, 1.0
    step = shadow_node_m(ch.decorrelation_m)
    n = int(np.ceil((x_hi_m - x_lo_m) / step)) + 2
    rho = float(np.exp(-step / ch.decorrelation_m))
    c = float(ch.site_changed)
    idx = np.arange(n)
    out = np.zeros((nr, nl, n))
    from scipy.signal import lfilter

    for r in range(nr):
        for k in range(nl):
            total = np.zeros(n)
            for seed, weight in (
                (ch.site_seed, np.sqrt(1.0 - c)),
                (ch.site_seed ^ 0x5EED5EED, np.sqrt(c)),
            ):
                if weight == 0.0:
                    continue
                z = draws.normals(seed, idx, draws.P_SITE + draws.N_PURPOSES * r, k)
                # AR(1): y[0] stationary, y[j] = rho y[j-1] + sqrt(1 - rho^2) z[j].
                z[1:] *= np.sqrt(1.0 - rho * rho)
                total += weight * lfilter([1.0], [1.0, -rho], z)
            out[r, k] = ch.site_shadowing_db * total
    return out, float(x_lo_m), float(step)


# The window of a chunk is compacted once this many (and a quarter) of its
# vehicles have left the road.
_COMPACT_MIN = 256


def base_seed(scenario: Scenario, replicas: int = 1) -> int:
    """The root of the keyed draws (:mod:`rfbump.sim.draws`) that :func:`run` uses for ``scenario``.

    The same generator calls as :func:`run` (the fleet, then the beacons'
    phases in :func:`_shared`), so that a driver outside the engine (the HIL
    rig) can give its vehicle the sensors' errors the simulator's vehicle 0
    has: its odometer scale, its GNSS receiver's errors.
    """
    rng = np.random.default_rng(scenario.seed)
    _generate(scenario, rng, replicas)
    rng.uniform(0.0, 1.0 / scenario.channel.beacon_rate_hz, len(scenario.rsus))
    return int(rng.integers(0, 2**63))


def _shared(
    scenario: Scenario,
    params: Any,
    fleet: _Fleet,
    rng: np.random.Generator,
    trace_mask: BoolArray,
    chunk_count: int,
    jit: bool,
    record_frames: bool = False,
    oracle: bool = False,
) -> _Shared:
    ch = scenario.channel
    dt = scenario.dt_s
    rsus = list(scenario.rsus)
    nr = len(rsus)
    ranges = np.array([radio_range_m(ch, r.tx) if r.enabled else 0.0 for r in rsus])
    phase = rng.uniform(0.0, 1.0 / ch.beacon_rate_hz, nr)  # (base_seed() repeats these draws)
    max_steps = int(np.ceil(scenario.max_time_s / dt))
    k = np.arange(max_steps + 1, dtype=np.float64)[:, None]
    t = k * dt
    beacons = np.floor((t - phase[None, :]) * ch.beacon_rate_hz) != np.floor(
        (t - dt - phase[None, :]) * ch.beacon_rate_hz
    )
    beacons &= np.array([r.enabled for r in rsus], dtype=bool)[None, :]
    lanes = scenario_lanes(scenario)
    x_lo = min(float(min(fleet.entry.min(), fleet.exit.min())), 0.0) - _TABLE_MARGIN_M
    x_hi = max(float(max(fleet.entry.max(), fleet.exit.max())), scenario.road_length_m)
    x_hi += _TABLE_MARGIN_M
    tables = [link_table(ch, r.tx, lanes, x_lo, x_hi) for r in rsus]
    npts = np.array([tb.values.shape[1] for tb in tables], dtype=np.int64)
    vals = np.zeros((nr, lanes.size, int(npts.max()) if nr else 2, 3))
    for i, tb in enumerate(tables):
        vals[i, :, : tb.values.shape[1]] = tb.values
    field, field_x0, field_step = site_field(scenario, lanes, x_lo, x_hi)
    per_lo = ch.detect_dbm - 1.0
    per_grid = per_lo + _PER_STEP_DB * np.arange(
        int(np.ceil((ch.frame.sensitivity_dbm + 31.0 - per_lo) / _PER_STEP_DB)) + 1
    )
    payload = _payload(scenario)
    markers = _markers(scenario, lanes, x_lo, x_hi)
    outages = np.array(scenario.gnss.outages, dtype=np.float64).reshape(-1, 2)
    return _Shared(
        scenario=scenario,
        params=params,
        trace_mask=trace_mask,
        max_steps=max_steps,
        beacons=beacons,
        rsu_x=np.array([r.tx.x_m for r in rsus]),
        ranges=ranges,
        rsu_ids=np.array([r.rsu_id for r in rsus], dtype=np.int64),
        rsu_cw=np.array([r.carriageway for r in rsus], dtype=np.int64),
        zone_start=np.array([r.zone_start_m for r in rsus]),
        zone_end=np.array([r.zone_end_m for r in rsus]),
        zone_speed_kmh=np.array([float(r.zone_speed_kmh) for r in rsus]),
        zone_length_m=np.array([float(r.zone_length_m) for r in rsus]),
        zone_offset_m=np.array([float(r.payload_offset_m) for r in rsus]),
        zone_speed_mps=np.array([kmh_to_mps(float(r.zone_speed_kmh)) for r in rsus]),
        tab_u0=np.array([tb.u0 for tb in tables]),
        tab_du=np.array([tb.du for tb in tables]),
        tab_scale=np.array([tb.scale_m for tb in tables]),
        tab_xtx=np.array([tb.x_tx_m for tb in tables]),
        tab_vals=vals,
        tab_npts=npts,
        per_lo_dbm=per_lo,
        per_step_db=_PER_STEP_DB,
        per_tab=np.asarray(ch.frame.per(per_grid.astype(np.float64)), dtype=np.float64),
        block_std_db=blockage_std_db(ch),
        release_mps=kmh_to_mps(scenario.release_speed_kmh),
        base_seed=int(rng.integers(0, 2**63)),
        chunk_count=chunk_count,
        jit=jit,
        site_field=field,
        site_x0_m=field_x0,
        site_step_m=field_step,
        node_m=shadow_node_m(ch.decorrelation_m),
        fade_db_table=(
            np.zeros(1)
            if ch.fading.model == "none"
            else draws.quantile_table(lambda u: fading_db_quantile(ch.fading, u))
        ),
        record_frames=record_frames,
        oracle=oracle,
        oracle_plan_mps2=float(getattr(params, "plan_decel_mps2", paper.COMFORT_DECEL_MPS2)),
        oracle_lag_s=float(getattr(params, "limiter_lag_s", 0.5)),
        outage_lo=np.ascontiguousarray(outages[:, 0]),
        outage_hi=np.ascontiguousarray(outages[:, 1]),
        **payload,
        **markers,
    )


def _payload(scenario: Scenario) -> dict[str, npt.NDArray[Any]]:
    """What each RSU's beacon announces beyond its zone: marker, bearing, the zone start's place."""
    from rfbump.ivu.geometry import offset

    rsus = scenario.rsus
    use_markers = scenario.positioning == "marker"
    marker = np.array(
        [r.marker.distance_m if (use_markers and r.marker is not None) else np.nan for r in rsus]
    )
    bearing = np.array(
        [(scenario.bearing_deg + (0.0 if r.carriageway > 0 else 180.0)) % 360.0 for r in rsus]
    )
    lat = np.zeros(len(rsus))
    lon = np.zeros(len(rsus))
    for i, r in enumerate(rsus):
        lanes = scenario.lanes_forward_m if r.carriageway > 0 else scenario.lanes_reverse_m
        y = float(np.mean(lanes)) if lanes else 0.0
        lat[i], lon[i] = offset(
            scenario.site_lat_deg, scenario.site_lon_deg, scenario.bearing_deg, r.zone_start_m, -y
        )
    return {"marker_offset_m": marker, "bearing_deg": bearing, "zone_lat_deg": lat,
            "zone_lon_deg": lon}  # fmt: skip


#: A marker frame is simulated for vehicles this close to the marker along the road [m].
MARKER_EARSHOT_M = 120.0


def marker_radio(
    scenario: Scenario, rsu: RsuSpec, lead: bool = False
) -> tuple[ChannelParams, Transmitter]:
    """The channel and transmitter of ``rsu``'s marker (it must have one), or of its group's lead.

    Its own channel (log-distance, exponent 2; Rician fading of the marker's
    K factor) with the scenario's receiver; the transmitter beside the served
    carriageway, aimed across the road at its traffic. The simulator's
    markers and the HIL rig's emulated marker link use this one model.
    """
    from rfbump.radio.antenna import YagiPattern
    from rfbump.radio.fading import FadingParams
    from rfbump.radio.pathloss import PathlossParams

    m = rsu.marker
    if m is None:
        raise ParameterError("rsu.marker", None, f"a marker on RSU {rsu.rsu_id}")
    if lead and not m.lead:
        raise ParameterError("rsu.marker.lead", False, f"a lead marker on RSU {rsu.rsu_id}")
    ch = scenario.channel
    mch = ChannelParams(
        pathloss=PathlossParams(model="log_distance", exponent=2.0),
        fading=FadingParams(model="rician", k_factor_db=m.k_factor_db),
        frame=ch.frame,
        detect_margin_db=ch.detect_margin_db,
        rx_gain_dbi=ch.rx_gain_dbi,
        rx_loss_db=ch.rx_loss_db,
        other_losses_db=ch.other_losses_db,
        rx_height_m=ch.rx_height_m,
        freq_hz=ch.freq_hz,
    )
    tx = Transmitter(
        x_m=rsu.lead_marker_x_m if lead else rsu.marker_x_m,
        y_m=-rsu.carriageway * m.lateral_m,
        height_m=m.height_m,
        boresight_deg=90.0 if rsu.carriageway > 0 else -90.0,
        tilt_deg=0.0,
        tx_power_dbm=m.tx_power_dbm,
        tx_loss_db=0.0,
        antenna=YagiPattern(
            gain_dbi=m.gain_dbi,
            beamwidth_deg=m.beamwidth_deg,
            vertical_beamwidth_deg=max(m.beamwidth_deg, 60.0),
            front_to_back_db=m.front_to_back_db,
        ),
    )
    return mch, tx


def _markers(
    scenario: Scenario, lanes: FloatArray, x_lo: float, x_hi: float
) -> dict[str, npt.NDArray[Any]]:
    """The markers a run simulates (``positioning = "marker"``): their radio and link tables."""
    specs = [
        r for r in scenario.rsus
        if scenario.positioning == "marker" and r.marker is not None and r.enabled
    ]  # fmt: skip
    # Every transmitter: each marker, then its group's lead (if it has one).
    rows = [(r, False) for r in specs] + [(r, True) for r in specs if r.marker and r.marker.lead]
    tables, sig, dec, xs = [], [], [], []
    fade = np.zeros(1)
    for r, lead in rows:
        m = r.marker
        assert m is not None
        mch, tx = marker_radio(scenario, r, lead)
        lo = max(x_lo, tx.x_m - MARKER_EARSHOT_M - 20.0)
        hi = min(x_hi, tx.x_m + MARKER_EARSHOT_M + 20.0)
        tables.append(link_table(mch, tx, lanes, lo, hi, scale_m=2.0))
        sig.append(m.shadowing_db)
        dec.append(m.decorrelation_m)
        xs.append(tx.x_m)
        fade = draws.quantile_table(lambda u, f=mch.fading: fading_db_quantile(f, u))
    nm = len(rows)
    npts = np.array([tb.values.shape[1] for tb in tables], dtype=np.int64)
    vals = np.zeros((nm, lanes.size, int(npts.max()) if nm else 2, 3))
    for i, tb in enumerate(tables):
        vals[i, :, : tb.values.shape[1]] = tb.values
    return {
        "marker_x": np.array(xs),
        # The pass detector's key of each transmitter: its row; its RSU, and
        # whether it is its group's lead.
        "marker_ids": np.arange(nm, dtype=np.int64),
        "marker_rsu": np.array([r.rsu_id for r, _ in rows], dtype=np.int64),
        "marker_lead": np.array([lead for _, lead in rows], dtype=np.bool_),
        "marker_distance": np.array(
            [r.marker.distance_m + (MARKER_LEAD_M if lead else 0.0) for r, lead in rows if r.marker]
        ),
        "marker_zone_speed_kmh": np.array([r.zone_speed_kmh for r, _ in rows]),
        "marker_zone_length_m": np.array([r.zone_length_m for r, _ in rows]),
        "marker_rate": np.array([r.marker.rate_hz for r, _ in rows if r.marker is not None]),
        "marker_range": np.full(nm, MARKER_EARSHOT_M),
        "mtab_u0": np.array([tb.u0 for tb in tables]),
        "mtab_du": np.array([tb.du for tb in tables]),
        "mtab_scale": np.array([tb.scale_m for tb in tables]),
        "mtab_vals": vals,
        "mtab_npts": npts,
        "marker_sigma": np.array(sig),
        "marker_decorr": np.array(dec),
        "marker_fade": fade,
    }


def _chunks(leader: IntArray, size: int) -> list[IntArray]:
    """Vehicle indices of each chunk: whole chains of leaders, about ``size`` vehicles."""
    n = leader.shape[0]
    root = np.where(leader >= 0, leader, np.arange(n))
    while True:  # pointer jumping to the first vehicle of each chain
        nxt = root[root]
        if np.array_equal(nxt, root):
            break
        root = nxt
    _, comp, counts = np.unique(root, return_inverse=True, return_counts=True)
    start = np.cumsum(counts) - counts
    chunk_of_comp = start // max(size, 1)
    _, chunk_of_comp = np.unique(chunk_of_comp, return_inverse=True)
    chunk = chunk_of_comp[comp]
    order = np.argsort(chunk, kind="stable")
    bounds = np.flatnonzero(np.diff(chunk[order])) + 1
    return [np.asarray(c, dtype=np.int64) for c in np.split(order, bounds)]


def _chunk_input(
    idx: IntArray,
    fleet: _Fleet,
    spawn: FloatArray,
    leader: IntArray,
    per_vehicle: dict[str, npt.NDArray[Any]],
    served: BoolArray,
    lanes: FloatArray,
) -> dict[str, Any]:
    """The per-vehicle data of one chunk (its vehicles in index order)."""
    local = np.full(leader.shape[0], -1, dtype=np.int64)
    local[idx] = np.arange(idx.size)
    ld = leader[idx]
    return {
        "gid": idx,
        "entry": fleet.entry[idx],
        "exit": fleet.exit[idx],
        "direction": fleet.direction[idx].astype(np.float64),
        "lane": np.searchsorted(lanes, fleet.lane_y[idx]).astype(np.int64),
        "lane_y": fleet.lane_y[idx],
        "desired": fleet.desired[idx],
        "spawn": spawn[idx],
        "leader": np.where(ld >= 0, local[np.maximum(ld, 0)], -1),
        "served": served[idx],
        **{k: v[idx] for k, v in per_vehicle.items()},
    }


def _run_chunk(
    sh: _Shared,
    ci: dict[str, Any],
    chunk_no: int,
    progress: Callable[[float], None] | None = None,
) -> dict[str, Any]:
    """Simulate one chunk of vehicles from the first tick to the last (:class:`Chunk`)."""
    return Chunk(sh, ci).run(progress)


_WORKER_SHARED: _Shared | None = None


def _worker_init(sh: _Shared) -> None:
    global _WORKER_SHARED
    _WORKER_SHARED = sh


def _worker_chunk(args: tuple[dict[str, Any], int]) -> dict[str, Any]:
    assert _WORKER_SHARED is not None
    return _run_chunk(_WORKER_SHARED, args[0], args[1])


def _joined(
    results: list[dict[str, Any]], name: str, keys: tuple[str, ...], by: tuple[str, ...]
) -> dict[str, Any]:
    """The chunks' ``name`` tables as one, sorted by ``by`` (the last key first)."""
    parts = [r[name] for r in results if r[name] is not None]
    table = {k: np.concatenate([p[k] for p in parts]) for k in keys}
    order = np.lexsort(tuple(table[k] for k in by))
    return {k: v[order] for k, v in table.items()}


def _merge_chunks(
    results: list[dict[str, Any]], n: int, nr: int, release_mps: float, max_steps: int,
    n_trace: int, record_frames: bool,
) -> dict[str, Any]:  # fmt: skip
    """The chunks' outputs as whole-run arrays (each vehicle belongs to exactly one chunk)."""
    # Each chunk's per-vehicle "F" and "I" fields, and their value for a vehicle no
    # chunk ran (the dtype follows the fill: float, int64 or bool).
    fills: dict[str, Any] = {
        "exit_s": np.nan, "final_limit": np.nan, "final_speed": np.nan, "limit": release_mps,
        "peak_decel": 0.0, "peak_demand": 0.0, "peak_jerk": 0.0, "final_state": -1,
        "false_brakings": 0, "collided": False, "done": False, "active": False,
    }  # fmt: skip
    out = {k: np.full(n, v) for k, v in fills.items()}
    per_rsu = {k: np.full((n, nr), np.nan) for k in ("zone_v", "zone_vmax", "zone_t")}
    per_rsu.update({k: np.full((n, nr), np.nan) for k in ("trig_x", "trig_v", "ivu_err")})
    hist = np.zeros(int(RANGING_MAX_M / RANGING_BIN_M) + 1, dtype=np.int64)
    ticks = np.zeros(max(max_steps, 0), dtype=bool)
    pair_steps = 0
    skipped_steps = 0
    for res in results:
        g = res["gid"]
        for part in ("F", "I"):
            for key, arr in res[part].items():
                out[key][g] = arr
        for key, arr in res["R"].items():
            per_rsu[key][g] = arr
        hist += res["hist"]
        ticks |= res["active_ticks"]
        pair_steps += int(res["pairs"])
        skipped_steps += int(res["skipped"])
    events = _joined(results, "events", EVENT_KEYS, ("vehicle", "phase", "time_s"))
    events.pop("phase")
    traces = _joined(results, "traces", TRACE_KEYS, ("vehicle", "time_s")) if n_trace else None
    frames = None
    if record_frames and n_trace:
        frames = _joined(results, "frames", FRAME_KEYS, ("rsu_id", "vehicle", "time_s"))

    return {
        **out,
        "per_rsu": per_rsu,
        "hist": hist,
        "ticks": ticks,
        "pair_steps": pair_steps,
        "skipped_steps": skipped_steps,
        "events": events,
        "traces": traces,
        "frames": frames,
    }


def _per_vehicle(scenario: Scenario, fleet: Any, dt: float) -> dict[str, Any]:
    """Each vehicle's class figures (mass, drag, power, limits, actuator lag, exemption)."""
    names = tuple(scenario.classes)
    classes = [scenario.classes[c] for c in names]
    cls = fleet.cls

    def per_class(attr: str) -> FloatArray:
        values: FloatArray = np.array([float(getattr(c, attr)) for c in classes])[cls]
        return values

    lag = per_class("actuator_lag_s")
    with np.errstate(divide="ignore"):
        alpha = np.where(lag > 0, -np.expm1(-dt / np.where(lag > 0, lag, 1.0)), 1.0)
    return {
        "mass": per_class("mass_kg"),
        "cda": per_class("drag_area_m2"),
        "crr": per_class("rolling_resistance"),
        "power_w": per_class("power_kw") * 1e3,
        "a_max": per_class("max_accel_mps2"),
        "alpha": alpha,
        "length": per_class("length_m"),
        "brake_max": np.minimum(per_class("max_decel_mps2"), scenario.friction * paper.G_MPS2),
        "exempt": np.array([c.exempt for c in classes])[cls],
    }


def _trace_mask(n: int, opts: RunOptions) -> npt.NDArray[np.bool_]:
    """The vehicles traced tick by tick: the first ``trace_vehicles`` and ``trace_ids``."""
    trace_mask = np.zeros(n, dtype=np.bool_)
    trace_mask[: n if opts.trace_vehicles < 0 else min(opts.trace_vehicles, n)] = True
    for vid in opts.trace_ids:
        if not 0 <= int(vid) < n:
            raise ParameterError("trace_ids", vid, f"vehicle numbers 0..{n - 1}")
        trace_mask[int(vid)] = True
    return trace_mask


def _run_chunks(
    sh: Any, inputs: Any, n_chunks: int, workers: int, progress: Callable[[float], None] | None
) -> list[dict[str, Any]]:
    """Step every chunk, here or in ``workers`` spawned processes (in order either way)."""
    results: list[dict[str, Any]] = []
    if workers == 1 or n_chunks == 1:
        for c, (ci, _) in enumerate(inputs):

            def sub_progress(f: float, c: int = c) -> None:
                assert progress is not None
                progress((c + f) / n_chunks)

            results.append(_run_chunk(sh, ci, c, sub_progress if progress else None))
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(
            max_workers=min(workers, n_chunks),
            mp_context=mp.get_context("spawn"),
            initializer=_worker_init,
            initargs=(sh,),
        ) as pool:
            for res in pool.map(_worker_chunk, inputs):
                results.append(res)
                if progress is not None:
                    progress(len(results) / n_chunks)

    return results


def _trigger_error(
    trig_x: FloatArray, trig_v: FloatArray, zone_start: FloatArray, zone_speed: FloatArray,
    d: FloatArray, design_decel: float,
) -> FloatArray:  # fmt: skip
    """Room left at each braking start beyond what braking at ``design_decel`` needs [m]."""
    with np.errstate(invalid="ignore"):
        need = np.where(
            np.isfinite(trig_v) & (trig_v > zone_speed[None, :]),
            (trig_v**2 - np.minimum(zone_speed, 1e9)[None, :] ** 2) / (2.0 * design_decel),
            0.0,
        )
        avail = (zone_start[None, :] - trig_x) * d[:, None]
        trig_err: FloatArray = np.where(np.isfinite(trig_x), avail - need, np.nan)
    return trig_err


def run(
    scenario: Scenario,
    options: RunOptions | None = None,
    progress: Callable[[float], None] | None = None,
    survey: Any = None,
) -> SimResult:
    """Simulate one scenario; see the module docstring for the tick.

    Vehicles are split into chunks (:attr:`RunOptions.chunk_vehicles`; whole
    chains of car-following vehicles stay together), each simulated from the
    first tick to the last with its own random stream; ``workers`` processes
    share the chunks. Events are ordered by time, then by their place in the
    tick, then by vehicle, so the result does not depend on the number of
    workers.

    Parameters
    ----------
    scenario
        What to simulate.
    options
        How (replicas, traces, independent approaches, chunks, workers).
    progress
        Called now and then with the share of the run done, in [0, 1].
    survey
        The site survey the IVU is calibrated from (``calibration = "site"``;
        default: the scenario's ``[ivu] survey`` file, else one driven now).
    """
    opts = options or RunOptions()
    if opts.replicas < 1:
        raise ParameterError("replicas", opts.replicas, ">= 1")
    if opts.chunk_vehicles < 1:
        raise ParameterError("chunk_vehicles", opts.chunk_vehicles, ">= 1")
    if opts.workers < 1:
        raise ParameterError("workers", opts.workers, ">= 1")
    dt = scenario.dt_s
    ch = scenario.channel
    if ch.beacon_rate_hz * dt > 1.0 + 1e-9:
        raise ScenarioError(
            f"beacon_rate_hz * dt_s = {ch.beacon_rate_hz * dt:g}: at most one beacon per tick; "
            "lower the rate or the step",
            key="channel.beacon_rate_hz",
        )
    rng = np.random.default_rng(scenario.seed)
    params = make_ivu_params(scenario, survey)
    fleet = _generate(scenario, rng, opts.replicas)
    n = fleet.direction.shape[0]
    if opts.independent:
        spawn = np.zeros(n)
        leader = np.full(n, -1, dtype=np.int64)
    else:
        spawn = fleet.spawn
        leader = fleet.leader
    names = tuple(scenario.classes)
    cls = fleet.cls
    per_vehicle = _per_vehicle(scenario, fleet, dt)
    exempt = per_vehicle["exempt"]
    rsus = list(scenario.rsus)
    nr = len(rsus)
    rsu_cw = np.array([r.carriageway for r in rsus], dtype=np.int64)
    zone_end = np.array([r.zone_end_m for r in rsus])
    zone_start = np.array([r.zone_start_m for r in rsus])
    zone_speed = np.array([kmh_to_mps(r.zone_speed_kmh) for r in rsus])
    d = fleet.direction.astype(np.float64)
    # A vehicle is served by an RSU when it travels the RSU's carriageway and
    # enters before the RSU's zone ends.
    served = (fleet.direction[:, None] == rsu_cw[None, :]) & (
        (zone_end[None, :] - fleet.entry[:, None]) * d[:, None] > 0
    )
    release_mps = kmh_to_mps(scenario.release_speed_kmh)
    design_decel = paper.MU * paper.G_MPS2
    trace_mask = _trace_mask(n, opts)
    only = np.unique(np.asarray(opts.only, dtype=np.int64))
    if only.size:
        if not opts.independent:
            raise ParameterError("only", tuple(opts.only), "only with independent vehicles")
        if only[0] < 0 or only[-1] >= n:
            raise ParameterError("only", tuple(opts.only), f"vehicle numbers 0..{n - 1}")
        chunk_idx = [only]
    else:
        chunk_idx = _chunks(leader, opts.chunk_vehicles)
    n_trace = int(trace_mask[only].sum()) if only.size else int(trace_mask.sum())
    lanes = scenario_lanes(scenario)
    sh = _shared(scenario, params, fleet, rng, trace_mask, len(chunk_idx), opts.jit,
                 opts.record_frames, opts.oracle)  # fmt: skip
    inputs = (
        (_chunk_input(idx, fleet, spawn, leader, per_vehicle, served, lanes), c)
        for c, idx in enumerate(chunk_idx)
    )

    results = _run_chunks(sh, inputs, len(chunk_idx), opts.workers, progress)

    # Merge the chunks (each vehicle belongs to exactly one).
    m = _merge_chunks(results, n, nr, release_mps, sh.max_steps, n_trace, opts.record_frames)
    exit_s, final_limit, final_state = m["exit_s"], m["final_limit"], m["final_state"]
    limit, done, active, per_rsu = m["limit"], m["done"], m["active"], m["per_rsu"]

    # Vehicles still on the road at the end: their state as it is.
    still = ~done
    limited_at_end = final_limit < np.minimum(release_mps, fleet.desired) - kmh_to_mps(1.0)
    limited_at_end |= still & active & (limit < np.minimum(release_mps, fleet.desired) - 0.3)
    limited_at_end &= active
    trig_v = per_rsu["trig_v"]
    trig_x = per_rsu["trig_x"]
    trig_err = _trigger_error(trig_x, trig_v, zone_start, zone_speed, d, design_decel)
    if progress is not None:
        progress(1.0)
    path = np.where(np.isfinite(exit_s), np.abs(fleet.exit - fleet.entry), np.nan)
    result = SimResult(
        scenario=scenario,
        direction=fleet.direction,
        class_index=cls,
        class_names=names,
        exempt=exempt,
        desired_mps=fleet.desired,
        entry_m=fleet.entry,
        spawn_s=spawn,
        exit_s=exit_s,
        path_m=path,
        final_limit_mps=final_limit,
        final_speed_mps=m["final_speed"],
        final_state=final_state,
        limited_at_end=limited_at_end,
        peak_decel_mps2=m["peak_decel"],
        peak_demand_decel_mps2=m["peak_demand"],
        peak_jerk_mps3=m["peak_jerk"],
        collided=m["collided"],
        false_brakings=m["false_brakings"],
        served=served,
        zone_speed_mps=per_rsu["zone_v"],
        zone_max_speed_mps=per_rsu["zone_vmax"],
        zone_entry_s=per_rsu["zone_t"],
        trigger_m=trig_x,
        trigger_speed_mps=trig_v,
        trigger_error_m=trig_err,
        ranging_hist=m["hist"],
        ivu_zone_error_m=per_rsu["ivu_err"],
        steps=int(m["ticks"].sum()),
        vehicle_rsu_steps=m["pair_steps"],
        events=m["events"],
        traces=m["traces"],
        state_names=_state_names(),
        skipped_vehicle_rsu_steps=m["skipped_steps"],
        frames=m["frames"],
    )
    return _subset(result, only) if only.size else result


def _subset(result: SimResult, ids: IntArray) -> SimResult:
    """The result restricted to vehicles ``ids`` (per-vehicle arrays indexed by them)."""
    n = result.vehicles
    changes: dict[str, Any] = {"vehicle_ids": ids}
    for f in fields(result):
        v = getattr(result, f.name)
        if (
            isinstance(v, np.ndarray)
            and v.ndim >= 1
            and v.shape[0] == n
            and f.name not in ("ranging_hist",)
        ):
            changes[f.name] = v[ids]
    return replace(result, **changes)
