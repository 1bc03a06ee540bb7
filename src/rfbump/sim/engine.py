"""The simulation engine: radio, IVU controller and vehicle dynamics, chunk by chunk.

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
from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from rfbump import paper
from rfbump.errors import ParameterError, ScenarioError
from rfbump.ivu import controller as ivu
from rfbump.physics.vehicle import sample_speed_kmh
from rfbump.radio.channel import blockage_std_db, link_table, radio_range_m
from rfbump.radio.fading import fading_db_quantile
from rfbump.sim import draws, kernels
from rfbump.sim.scenario import FlowSpec, Scenario
from rfbump.units import kmh_to_mps, mps_to_kmh

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

# A limit this far below the speed makes the limiter brake the vehicle [m/s].
BINDING_MARGIN_MPS = 0.3
# While braking or in a zone, a limit this far below the speed acts [m/s].
LIMIT_AT_SPEED_MPS = 0.05
# Ranging errors are histogrammed in bins of this width up to RANGING_MAX_M [m].
RANGING_BIN_M = 0.25
RANGING_MAX_M = 2000.0

EVENT_NAMES = (
    "entered",
    "ivu_zone",
    "first_frame",
    "first_decode",
    "direction_decided",
    "trigger",
    "false_braking",
    "zone_entered",
    "zone_left",
    "released",
    "exited",
)
EVENT_CODE = {name: i for i, name in enumerate(EVENT_NAMES)}

_MODE = ivu.IvuMode
# The RSU an IVU brakes for wins over stronger ones; before braking the
# strongest frame goes to the IVU, which decides whether to switch to a nearer
# RSU (IvuParams.switch_margin_db).
_TRACKING_MODES = np.array([_MODE.BRAKING, _MODE.ZONE])
_IGNORING_MODES = np.array([_MODE.DEPARTING, _MODE.IGNORING, _MODE.RELEASED])
_LIMITING_MODES = np.array([_MODE.BRAKING, _MODE.ZONE])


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


# --- helpers over the controller's structure-of-arrays state ----------------------
# The controller's state is a (nested) dataclass of arrays, one row per vehicle
# along some axis (H4's IvuState has (n,), (k, n) and (n, k) arrays). Which axis
# is the vehicle axis is found once by allocating states of two sizes.


def _axis_map(a: Any, b: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(va, np.ndarray) and isinstance(vb, np.ndarray) and va.ndim == vb.ndim:
            diff = [i for i in range(va.ndim) if va.shape[i] != vb.shape[i]]
            if len(diff) == 1:
                out[f.name] = diff[0]
        elif is_dataclass(va) and not isinstance(va, type):
            out[f.name] = _axis_map(va, vb)
    return out


def state_axes(params: Any) -> dict[str, Any]:
    """Vehicle axis of every array in the controller's state (nested dict by field)."""
    return _axis_map(ivu.init_state(3, params), ivu.init_state(4, params))


def _index(axis: int, sl: slice) -> tuple[slice, ...]:
    return (slice(None),) * axis + (sl,)


def _slice_state(state: Any, sl: slice, axes: dict[str, Any]) -> Any:
    """Rows ``sl`` of the state, as views (the controller updates them in place)."""
    values = {}
    for f in fields(state):
        v = getattr(state, f.name)
        ax = axes.get(f.name)
        if isinstance(ax, int):
            values[f.name] = v[_index(ax, sl)]
        elif isinstance(ax, dict):
            values[f.name] = _slice_state(v, sl, ax)
        else:
            values[f.name] = v
    return type(state)(**values)


def _store_state(full: Any, sl: slice, sub: Any, axes: dict[str, Any]) -> None:
    """Write back rows ``sl`` of ``sub`` where the controller replaced an array."""
    for f in fields(full):
        ax = axes.get(f.name)
        v = getattr(full, f.name)
        s = getattr(sub, f.name)
        if isinstance(ax, int):
            if not np.shares_memory(v, s):
                v[_index(ax, sl)] = s
        elif isinstance(ax, dict):
            _store_state(v, sl, s, ax)


def make_ivu_params(scenario: Scenario, survey: Any = None) -> Any:
    """Build the controller's ``IvuParams``: the site's calibration, then the ``[ivu]`` table.

    ``[ivu] calibration = "site"`` (the default) starts from a commissioning
    survey of the site (:func:`rfbump.sim.calibration.from_survey`): the
    ``survey`` given (a :class:`rfbump.sim.survey.SiteSurvey`), else the file
    named by ``[ivu] survey``, else a survey of the scenario itself driven now
    (:func:`survey_of`: three drives with their own seed). ``"ground_truth"``
    is the former calibration that reads the simulator's channel (an oracle,
    for comparison); ``"none"`` starts from the paper's defaults (free space,
    mu g). Keys given in ``[ivu]`` (and ``[ivu.pathloss]``/``[ivu.fit]``
    fields) win over all of these.
    """
    from rfbump.sim.calibration import CALIBRATIONS, from_survey, ground_truth_calibration

    given = dict(scenario.ivu)
    mode = given.pop("calibration", "site")
    survey_file = given.pop("survey", None)
    if mode not in CALIBRATIONS:
        raise ScenarioError(
            f"{mode!r} is not allowed; allowed: {', '.join(CALIBRATIONS)}", key="ivu.calibration"
        )
    kwargs: dict[str, Any] = {}
    if mode == "site":
        if survey is None and survey_file is not None:
            from rfbump.sim.survey import load_survey

            if not isinstance(survey_file, str):
                raise ScenarioError(f"expected a file name, got {survey_file!r}", key="ivu.survey")
            survey = load_survey(survey_file)
        if survey is None:
            survey = survey_of(scenario)
        kwargs = from_survey(scenario, survey)
    elif mode == "ground_truth":
        kwargs = ground_truth_calibration(scenario)
    for key, value in given.items():
        if isinstance(value, dict) and isinstance(kwargs.get(key), dict):
            kwargs[key] = {**kwargs[key], **value}
        else:
            kwargs[key] = value
    # Nested tables build the controller's nested parameter dataclasses
    # ([ivu.pathloss] -> PathLossModel, [ivu.fit] -> FitParams).
    defaults = ivu.IvuParams()
    for key, value in list(kwargs.items()):
        current = getattr(defaults, key, None)
        if isinstance(value, dict) and is_dataclass(current) and not isinstance(current, type):
            try:
                kwargs[key] = type(current)(**value)
            except TypeError as exc:
                allowed = ", ".join(f.name for f in fields(current))
                raise ScenarioError(f"{exc}; allowed: {allowed}", key=f"ivu.{key}") from exc
            except ParameterError as exc:
                raise ScenarioError(
                    f"{exc.value!r} is out of range: allowed {exc.allowed}",
                    key=f"ivu.{key}.{exc.name}",
                ) from exc
    try:
        return ivu.IvuParams(**kwargs)
    except TypeError as exc:
        allowed = ", ".join(f.name for f in fields(ivu.IvuParams))
        raise ScenarioError(f"{exc}; allowed: {allowed}", key="ivu") from exc
    except ParameterError as exc:
        raise ScenarioError(
            f"{exc.value!r} is out of range: allowed {exc.allowed}", key=f"ivu.{exc.name}"
        ) from exc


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
    return {int(m.value): str(m.name) for m in ivu.IvuMode}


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


# Modes (codes) the engine treats specially when it picks a frame and books
# braking episodes.
_N_MODES = max(int(m) for m in ivu.IvuMode) + 1


def _mode_table(modes: npt.NDArray[Any]) -> BoolArray:
    table = np.zeros(_N_MODES, dtype=np.bool_)
    table[np.asarray(modes, dtype=np.int64)] = True
    return table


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


_PER_STEP_DB = 0.01
_TABLE_MARGIN_M = 50.0
# Shadowing nodes are this share of the decorrelation distance apart (and at least 0.25 m).
_NODES_PER_DECORRELATION = 2.0


def scenario_lanes(scenario: Scenario) -> FloatArray:
    """Lateral positions of every lane of the road, sorted [m] (the engine's lane index)."""
    return np.unique(np.asarray(scenario.lanes_forward_m + scenario.lanes_reverse_m, dtype=float))


def shadow_node_m(decorrelation_m: float) -> float:
    """Spacing of the keyed shadowing's nodes [m] for a decorrelation distance [m]."""
    return max(decorrelation_m / _NODES_PER_DECORRELATION, 0.25)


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
    phase = rng.uniform(0.0, 1.0 / ch.beacon_rate_hz, nr)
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
    )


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


#: Columns of :attr:`SimResult.frames`: every frame a traced vehicle detected
#: (``RunOptions.record_frames``), whichever frame its IVU kept.
FRAME_KEYS = ("time_s", "vehicle", "x_m", "lane", "direction", "rsu_id", "rssi_dbm", "decoded")

_EVENT_KEYS = ("vehicle", "time_s", "x_m", "event", "rsu_id", "value", "phase")
_TRACE_KEYS = (
    "time_s",
    "vehicle",
    "x_m",
    "speed_mps",
    "accel_mps2",
    "limit_mps",
    "rssi_dbm",
    "decoded",
    "frame_rsu_id",
    "tracked_rsu_id",
    "distance_estimate_m",
    "true_distance_m",
    "direction",
    "state",
    # The IVU's own state after the tick, to explain a decision: the odometer it
    # counts in, the RSU's position and bounds on that odometer, the pass
    # detector's smoothed RSSI, its maximum and where that was, the near-peak
    # cap and the pass point (NaN: none).
    "odometer_m",
    "ivu_rsu_m",
    "ivu_rsu_low_m",
    "ivu_rsu_high_m",
    "ivu_smooth_dbm",
    "ivu_max_dbm",
    "ivu_max_at_m",
    "ivu_near_cap_m",
    "ivu_passed_m",
)


class _Events:
    """Event rows of one chunk; ``phase`` orders events within a tick (see ``run``)."""

    def __init__(self) -> None:
        self.cols: dict[str, list[npt.NDArray[Any]]] = {k: [] for k in _EVENT_KEYS}

    def add(
        self,
        gid: IntArray,
        t: float,
        x: FloatArray,
        name: str,
        phase: int,
        rsu: IntArray | int = -1,
        value: FloatArray | float = np.nan,
    ) -> None:
        if gid.size == 0:
            return
        c = self.cols
        c["vehicle"].append(gid.astype(np.int64))
        c["time_s"].append(np.full(gid.size, t))
        c["x_m"].append(np.asarray(x, dtype=np.float64).copy())
        c["event"].append(np.full(gid.size, EVENT_CODE[name], dtype=np.int8))
        c["rsu_id"].append(np.broadcast_to(np.asarray(rsu, dtype=np.int64), gid.shape).copy())
        c["value"].append(np.broadcast_to(np.asarray(value, dtype=np.float64), gid.shape).copy())
        c["phase"].append(np.full(gid.size, phase, dtype=np.int16))

    def arrays(self) -> dict[str, npt.NDArray[Any]]:
        dtypes = {"vehicle": np.int64, "event": np.int8, "rsu_id": np.int64, "phase": np.int16}
        return {
            k: (np.concatenate(v) if v else np.zeros(0, dtype=dtypes.get(k, np.float64)))
            for k, v in self.cols.items()
        }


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
        "desired": fleet.desired[idx],
        "spawn": spawn[idx],
        "leader": np.where(ld >= 0, local[np.maximum(ld, 0)], -1),
        "served": served[idx],
        **{k: v[idx] for k, v in per_vehicle.items()},
    }


def _permute_state(state: Any, lo: int, hi: int, order: IntArray, axes: dict[str, Any]) -> None:
    """Reorder rows [lo, hi) of the controller's state in place (row lo + j <- ``order[j]``)."""
    for f in fields(state):
        ax = axes.get(f.name)
        v = getattr(state, f.name)
        if isinstance(ax, int):
            v[_index(ax, slice(lo, hi))] = np.take(v, order, axis=ax)
        elif isinstance(ax, dict):
            _permute_state(v, lo, hi, order, ax)


def _run_chunk(
    sh: _Shared,
    ci: dict[str, Any],
    chunk_no: int,
    progress: Callable[[float], None] | None = None,
) -> dict[str, Any]:
    """Simulate one chunk of vehicles from the first tick to the last."""
    sc = sh.scenario
    ch = sc.channel
    dt = sc.dt_s
    params = sh.params
    use_jit = sh.jit and kernels.HAVE_NUMBA
    k_pairs: Any = kernels.select_pairs if use_jit else _py(kernels.select_pairs)
    k_links: Any = kernels.links if use_jit else _py(kernels.links)
    k_pick: Any = kernels.pick_frames if use_jit else _py(kernels.pick_frames)
    k_post: Any = kernels.post_tick if use_jit else _py(kernels.post_tick)
    k_oracle: Any = kernels.oracle if use_jit else _py(kernels.oracle)
    m = int(ci["gid"].shape[0])
    nr = sh.rsu_x.shape[0]
    K = kernels
    F = np.zeros((K.F_ROWS, m))
    I = np.zeros((K.I_ROWS, m), dtype=np.int64)  # noqa: E741
    R = np.zeros((K.R_ROWS, nr, m))
    F[K.F_X] = ci["entry"]
    F[K.F_V] = ci["desired"]
    F[K.F_LIMIT] = sh.release_mps
    F[K.F_DESIRED] = ci["desired"]
    F[K.F_EXIT] = ci["exit"]
    F[K.F_DIR] = ci["direction"]
    for row, key in (
        (K.F_MASS, "mass"),
        (K.F_CDA, "cda"),
        (K.F_CRR, "crr"),
        (K.F_POWER, "power_w"),
        (K.F_AMAX, "a_max"),
        (K.F_ALPHA, "alpha"),
        (K.F_LENGTH, "length"),
        (K.F_BRAKE, "brake_max"),
    ):
        F[row] = ci[key]
    F[K.F_SPAWN] = ci["spawn"]
    F[[K.F_EXIT_S, K.F_FINAL_LIMIT, K.F_FINAL_SPEED, K.F_TDIST]] = np.nan
    I[K.I_GID] = ci["gid"]
    I[K.I_LANE] = ci["lane"]
    I[K.I_LEADER] = ci["leader"]
    I[K.I_FINAL_STATE] = -1
    I[K.I_PREV_CODE] = -1
    R[[K.R_SH_K, K.R_SHADOW_X, K.R_ZONE_V, K.R_ZONE_VMAX, K.R_ZONE_T, K.R_TRIG_X, K.R_TRIG_V]] = (
        np.nan
    )
    R[K.R_IVU_ERR] = np.nan
    R[K.R_SERVED] = ci["served"].T
    exempt = np.asarray(ci["exempt"], dtype=np.bool_).copy()
    zbits = np.zeros((nr, m), dtype=np.int8)
    state = ivu.init_state(m, params)
    axes = state_axes(params)
    # Buffers the kernels fill every tick (slot-indexed).
    tin_t = np.zeros(m)
    tin_v = np.zeros(m)
    tin_s = np.zeros(m)
    got = np.zeros(m, dtype=np.bool_)
    rssi = np.full(m, np.nan)
    dec = np.zeros(m, dtype=np.bool_)
    ver = np.zeros(m, dtype=np.bool_)
    zs = np.full(m, np.nan)
    zl = np.full(m, np.nan)
    zo = np.full(m, np.nan)
    rid = np.full(m, -1, dtype=np.int64)
    served_dir = np.zeros(m, dtype=np.bool_)
    score = np.zeros(m)
    best_r = np.zeros(m, dtype=np.int64)
    top_r = np.zeros((m, 2), dtype=np.int64)
    top_rx = np.zeros((m, 2))
    rssi2 = np.full(m, np.nan)
    rid2 = np.full(m, -1, dtype=np.int64)
    zs2 = np.full(m, np.nan)
    zl2 = np.full(m, np.nan)
    zo2 = np.full(m, np.nan)
    pair_v = np.zeros(max(m * nr, 1), dtype=np.int64)
    pair_r = np.zeros(max(m * nr, 1), dtype=np.int64)
    o_limit = np.zeros(m)
    o_state = np.zeros(m, dtype=np.int8)
    o_est = np.zeros(m)
    o_dir = np.zeros(m, dtype=np.int8)
    pair_rssi = np.zeros(max(m * nr, 1))
    pair_dec = np.zeros(max(m * nr, 1), dtype=np.bool_)
    tracking_tab = _mode_table(_TRACKING_MODES)
    ignoring_tab = _mode_table(_IGNORING_MODES)
    limiting_tab = _mode_table(_LIMITING_MODES)
    sigma = float(ch.shadowing_db)
    idm = sc.idm
    hist = np.zeros(int(RANGING_MAX_M / RANGING_BIN_M) + 1, dtype=np.int64)
    ev = _Events()
    traced = bool(sh.trace_mask[ci["gid"]].any())
    tr: dict[str, list[npt.NDArray[Any]]] = {k: [] for k in _TRACE_KEYS}
    record: dict[str, list[npt.NDArray[Any]]] | None = (
        {k: [] for k in FRAME_KEYS} if traced and sh.record_frames else None
    )
    active_ticks = np.zeros(sh.max_steps, dtype=np.bool_)
    zone_phase = 8
    exit_phase = zone_phase + 2 * nr

    lo = 0
    hi = 0
    n_done = 0
    pairs = 0
    skipped = 0
    last_report = -1.0
    for k in range(1, sh.max_steps + 1):
        t = k * dt
        # 1. arrivals
        new_hi = hi + int(np.searchsorted(F[K.F_SPAWN, hi:], t, side="right"))
        if new_hi > hi:
            new = np.arange(hi, new_hi)
            ld = I[K.I_LEADER, new]
            ldc = np.maximum(ld, 0)
            has = (ld >= 0) & (ld < hi) & (I[K.I_DONE, ldc] == 0)
            if has.any():
                li = ld[has]
                ni = new[has]
                gap = (F[K.F_X, li] - F[K.F_X, ni]) * F[K.F_DIR, ni] - F[K.F_LENGTH, li]
                jam = idm.jam_distance_m
                close = gap < jam + F[K.F_V, ni] * idm.time_headway_s
                # Inserted close behind its leader, a vehicle enters no faster
                # than the leader and than the speed whose IDM safe gap fits,
                # and, were the leader's rear still within the jam distance of
                # the entry, that much behind the entry (session 13's trace of
                # the highway's one collision in traffic: a car spawned 1.1 s
                # after a 16 m truck at 53 km/h entered 0.4 m behind its rear
                # at 51 km/h and hit it).
                ci, cl = ni[close], li[close]
                room = np.maximum(gap[close] - jam, 0.0)
                F[K.F_V, ci] = np.minimum(
                    np.minimum(F[K.F_V, ci], F[K.F_V, cl]), room / idm.time_headway_s
                )
                F[K.F_X, ci] -= F[K.F_DIR, ci] * np.maximum(jam - gap[close], 0.0)
            ev.add(I[K.I_GID, new], t, F[K.F_X, new], "entered", 0)
            hi = new_hi
        while lo < hi and I[K.I_DONE, lo] != 0:
            lo += 1
        if lo >= hi:
            if hi >= m:
                break
            continue
        active_ticks[k - 1] = True
        sl = slice(lo, hi)
        if sh.oracle:
            k_oracle(
                lo,
                hi,
                F,
                I,
                R,
                sh.zone_start,
                sh.zone_end,
                sh.zone_speed_mps,
                sh.oracle_plan_mps2,
                sh.oracle_lag_s,
                sh.release_mps,
                int(_MODE.BRAKING),
                int(_MODE.ZONE),
                int(_MODE.RELEASED),
                o_limit,
                o_state,
                o_est,
                o_dir,
            )
            w = hi - lo
            cmd_limit, cmd_state, cmd_est, cmd_dir = o_limit[:w], o_state[:w], o_est[:w], o_dir[:w]
        else:
            # 2. radio: the links in range, their draws, the frame each IVU keeps
            beacon = np.flatnonzero(sh.beacons[k]).astype(np.int64)
            n_pairs, n_skip = k_pairs(
                lo, hi, F[K.F_X], I[K.I_DONE], beacon, sh.rsu_x, sh.ranges, pair_v, pair_r
            )
            pairs += n_pairs
            skipped += n_skip
            k_links(
                n_pairs,
                pair_v,
                pair_r,
                F[K.F_X],
                I[K.I_LANE],
                I[K.I_GID],
                F[K.F_DIR],
                k,
                sh.base_seed,
                sh.tab_u0,
                sh.tab_du,
                sh.tab_scale,
                sh.tab_xtx,
                sh.tab_vals,
                sh.tab_npts,
                sh.site_field,
                sh.site_x0_m,
                sh.site_step_m,
                R,
                sigma,
                float(ch.decorrelation_m),
                sh.node_m,
                sh.fade_db_table,
                sh.block_std_db,
                float(ch.detect_dbm),
                sh.per_lo_dbm,
                sh.per_step_db,
                sh.per_tab,
                pair_rssi,
                pair_dec,
            )
            if record is not None and n_pairs:
                rec_p = np.flatnonzero(
                    sh.trace_mask[I[K.I_GID, pair_v[:n_pairs]]] & np.isfinite(pair_rssi[:n_pairs])
                )
                if rec_p.size:
                    pv = pair_v[rec_p]
                    record["time_s"].append(np.full(rec_p.size, t))
                    record["vehicle"].append(I[K.I_GID, pv].copy())
                    record["x_m"].append(F[K.F_X, pv].copy())
                    record["lane"].append(I[K.I_LANE, pv].copy())
                    record["direction"].append(F[K.F_DIR, pv].astype(np.int8))
                    record["rsu_id"].append(sh.rsu_ids[pair_r[rec_p]])
                    record["rssi_dbm"].append(pair_rssi[rec_p].copy())
                    record["decoded"].append(pair_dec[rec_p].copy())
            k_pick(
                lo,
                hi,
                n_pairs,
                pair_v,
                pair_r,
                pair_rssi,
                pair_dec,
                state.rsu_id,
                state.mode,
                tracking_tab,
                ignoring_tab,
                sh.rsu_ids,
                sh.zone_speed_kmh,
                sh.zone_length_m,
                sh.zone_offset_m,
                sh.rsu_cw,
                F[K.F_DIR],
                score,
                best_r,
                got,
                rssi,
                dec,
                zs,
                zl,
                zo,
                rid,
                served_dir,
                top_r,
                top_rx,
                rssi2,
                rid2,
                zs2,
                zl2,
                zo2,
            )
            # 3-4. the IVU controller (the one the daemon and SUMO call)
            tin_t[sl] = t
            tin_v[sl] = F[K.F_V, sl]
            tin_s[sl] = F[K.F_ODO, sl]
            ver[sl] = dec[sl]
            inputs = ivu.TickInputs(
                time_s=tin_t[sl],
                speed_mps=tin_v[sl],
                odometer_m=tin_s[sl],
                frame_received=got[sl],
                rssi_dbm=rssi[sl],
                zone_speed_kmh=zs[sl],
                zone_length_m=zl[sl],
                zone_offset_m=zo[sl],
                rsu_id=rid[sl],
                decoded=dec[sl],
                verified=ver[sl],
                served_direction=served_dir[sl],
                exempt=exempt[sl],
                rssi2_dbm=rssi2[sl],
                rsu2_id=rid2[sl],
                zone_speed2_kmh=zs2[sl],
                zone_length2_m=zl2[sl],
                zone_offset2_m=zo2[sl],
            )
            if lo == 0 and hi == m:
                state, cmd = ivu.step(state, inputs, params)
            else:
                sub = _slice_state(state, sl, axes)
                sub, cmd = ivu.step(sub, inputs, params)
                _store_state(state, sl, sub, axes)
            cmd_limit = np.asarray(cmd.limit_mps, dtype=np.float64)
            cmd_est = np.asarray(cmd.distance_estimate_m, dtype=np.float64)
            cmd_dir = np.asarray(cmd.direction)
            cmd_state = np.asarray(cmd.state)
        tsel = None
        if traced:
            tsel = lo + np.flatnonzero(sh.trace_mask[I[K.I_GID, sl]] & (I[K.I_DONE, sl] == 0))
        # 5-6. dynamics and book-keeping
        k_post(
            lo,
            hi,
            t,
            dt,
            F,
            I,
            R,
            zbits,
            cmd_limit,
            cmd_est,
            cmd_dir,
            cmd_state,
            got,
            dec,
            sh.zone_start,
            sh.zone_end,
            sh.ranges,
            limiting_tab,
            sh.zone_speed_mps,
            float(idm.time_headway_s),
            float(idm.jam_distance_m),
            float(idm.comfortable_decel_mps2),
            float(idm.delta),
            float(sc.limiter_tau_s),
            float(paper.G_MPS2),
            LIMIT_AT_SPEED_MPS,
            BINDING_MARGIN_MPS,
            hist,
            RANGING_BIN_M,
        )
        nz = np.flatnonzero(I[K.I_EVBITS, sl])
        if nz.size:
            s = lo + nz
            bits = I[K.I_EVBITS, s]
            gid = I[K.I_GID, s]
            xo = F[K.F_XOLD, s]

            def pick(bit: int, bits: IntArray = bits) -> BoolArray:
                return np.asarray((bits & bit) != 0)

            b = pick(K.EV_FIRST_FRAME)
            ev.add(gid[b], t, xo[b], "first_frame", 1, rid[s[b]], rssi[s[b]])
            b = pick(K.EV_FIRST_DECODE)
            ev.add(gid[b], t, xo[b], "first_decode", 2, rid[s[b]], rssi[s[b]])
            b = pick(K.EV_DIRECTION)
            ev.add(
                gid[b],
                t,
                xo[b],
                "direction_decided",
                3,
                rid[s[b]],
                cmd_dir[s[b] - lo].astype(np.float64),
            )
            target = I[K.I_TARGET, s]
            tdist = F[K.F_TDIST, s]
            b = pick(K.EV_IVU_ZONE)
            ev.add(gid[b], t, xo[b], "ivu_zone", 4, sh.rsu_ids[target[b]], tdist[b])
            b = pick(K.EV_FALSE_BRAKING)
            ev.add(gid[b], t, xo[b], "false_braking", 5, -1, mps_to_kmh(F[K.F_VOLD, s[b]]))
            b = pick(K.EV_TRIGGER)
            ev.add(gid[b], t, xo[b], "trigger", 6, sh.rsu_ids[target[b]], tdist[b])
            b = pick(K.EV_RELEASED)
            ev.add(gid[b], t, xo[b], "released", 7, -1, mps_to_kmh(F[K.F_LIMIT, s[b]]))
            b = pick(K.EV_ZONE)
            if b.any():
                zsl = s[b]
                for r in range(nr):
                    zb = zbits[r, zsl]
                    e = (zb & K.ZB_ENTERED) != 0
                    ev.add(
                        I[K.I_GID, zsl[e]],
                        t,
                        F[K.F_XOLD, zsl[e]],
                        "zone_entered",
                        zone_phase + 2 * r,
                        int(sh.rsu_ids[r]),
                        mps_to_kmh(R[K.R_ZONE_V, r, zsl[e]]),
                    )
                    e = (zb & K.ZB_LEFT) != 0
                    ev.add(
                        I[K.I_GID, zsl[e]],
                        t,
                        F[K.F_XOLD, zsl[e]],
                        "zone_left",
                        zone_phase + 2 * r + 1,
                        int(sh.rsu_ids[r]),
                    )
            b = pick(K.EV_EXITED)
            if b.any():
                n_done += int(b.sum())
                ev.add(
                    gid[b],
                    t,
                    F[K.F_X, s[b]],
                    "exited",
                    exit_phase,
                    -1,
                    mps_to_kmh(F[K.F_LIMIT, s[b]]),
                )
        if tsel is not None and tsel.size:
            j = tsel - lo
            tr["time_s"].append(np.full(tsel.size, t))
            tr["vehicle"].append(I[K.I_GID, tsel].copy())
            # What the controller saw at the start of the tick, and what it commanded.
            tr["x_m"].append(F[K.F_XOLD, tsel].copy())
            tr["speed_mps"].append(F[K.F_VOLD, tsel].copy())
            tr["accel_mps2"].append(F[K.F_AOLD, tsel].copy())
            tr["limit_mps"].append(F[K.F_LIMIT, tsel].copy())
            tr["rssi_dbm"].append(rssi[tsel].copy())
            tr["decoded"].append(dec[tsel].copy())
            # The frame handed to the IVU this tick (-1: none) and the RSU it tracks after it.
            tr["frame_rsu_id"].append(np.where(got[tsel], rid[tsel], -1))
            tr["tracked_rsu_id"].append(np.asarray(state.rsu_id)[tsel].astype(np.int64))
            tr["distance_estimate_m"].append(cmd_est[j].copy())
            tr["true_distance_m"].append(F[K.F_TDIST, tsel].copy())
            tr["direction"].append(cmd_dir[j].astype(np.int8))
            tr["state"].append(cmd_state[j].astype(np.int16))
            tr["odometer_m"].append(tin_s[tsel].copy())
            for key, arr in (
                ("ivu_rsu_m", state.rsu_pos_m),
                ("ivu_rsu_low_m", state.rsu_low_m),
                ("ivu_rsu_high_m", state.rsu_high_m),
                ("ivu_smooth_dbm", state.pass_smooth_dbm),
                ("ivu_max_dbm", state.pass_max_dbm),
                ("ivu_max_at_m", state.pass_max_s_m),
                ("ivu_near_cap_m", state.near_cap_m),
                ("ivu_passed_m", state.passed_m),
            ):
                tr[key].append(np.asarray(arr, dtype=np.float64)[tsel].copy())
        if progress is not None and t / sc.max_time_s - last_report >= 0.01:
            last_report = t / sc.max_time_s
            progress(min(1.0, last_report))
        if hi >= m and n_done >= m:
            break
        # Keep the window dense: move the vehicles that left to its front.
        done_in = n_done - lo
        if done_in >= max(_COMPACT_MIN, (hi - lo) // 4):
            d_w = I[K.I_DONE, sl] != 0
            order = lo + np.concatenate([np.flatnonzero(d_w), np.flatnonzero(~d_w)])
            F[:, sl] = F[:, order]
            I[:, sl] = I[:, order]
            R[:, :, sl] = R[:, :, order]
            exempt[sl] = exempt[order]
            _permute_state(state, lo, hi, order, axes)
            new_slot = np.arange(m)
            new_slot[order] = np.arange(lo, hi)
            ldr = I[K.I_LEADER]
            has_l = ldr >= 0
            ldr[has_l] = new_slot[ldr[has_l]]
            lo += done_in

    still = I[K.I_DONE] == 0
    F[K.F_FINAL_LIMIT, still] = F[K.F_LIMIT, still]
    F[K.F_FINAL_SPEED, still] = F[K.F_V, still]
    I[K.I_FINAL_STATE, still] = -1
    spawned = np.arange(m) < hi
    traces = (
        {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in tr.items()} if traced else None
    )
    frames = (
        {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in record.items()}
        if record is not None
        else None
    )
    return {
        "gid": I[K.I_GID].copy(),
        "F": {
            name: F[row].copy()
            for name, row in (
                ("exit_s", K.F_EXIT_S),
                ("final_limit", K.F_FINAL_LIMIT),
                ("final_speed", K.F_FINAL_SPEED),
                ("peak_decel", K.F_PEAK_DECEL),
                ("peak_demand", K.F_PEAK_DEMAND),
                ("peak_jerk", K.F_PEAK_JERK),
                ("limit", K.F_LIMIT),
            )
        },
        "I": {
            "final_state": I[K.I_FINAL_STATE].copy(),
            "false_brakings": I[K.I_FALSE_BRAKINGS].copy(),
            "collided": I[K.I_COLLIDED] != 0,
            "done": I[K.I_DONE] != 0,
            "active": spawned,
        },
        "R": {
            name: R[row].T.copy()
            for name, row in (
                ("zone_v", K.R_ZONE_V),
                ("zone_vmax", K.R_ZONE_VMAX),
                ("zone_t", K.R_ZONE_T),
                ("trig_x", K.R_TRIG_X),
                ("trig_v", K.R_TRIG_V),
                ("ivu_err", K.R_IVU_ERR),
            )
        },
        "hist": hist,
        "events": ev.arrays(),
        "traces": traces,
        "frames": frames,
        "pairs": pairs,
        "skipped": skipped,
        "active_ticks": active_ticks,
    }


def _py(fn: Any) -> Any:
    """The plain-Python function behind a Numba dispatcher (itself without Numba)."""
    return getattr(fn, "py_func", fn)


_WORKER_SHARED: _Shared | None = None


def _worker_init(sh: _Shared) -> None:
    global _WORKER_SHARED
    _WORKER_SHARED = sh


def _worker_chunk(args: tuple[dict[str, Any], int]) -> dict[str, Any]:
    assert _WORKER_SHARED is not None
    return _run_chunk(_WORKER_SHARED, args[0], args[1])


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
    classes = [scenario.classes[c] for c in names]
    cls = fleet.cls

    def per_class(attr: str) -> FloatArray:
        return np.array([float(getattr(c, attr)) for c in classes])[cls]

    lag = per_class("actuator_lag_s")
    with np.errstate(divide="ignore"):
        alpha = np.where(lag > 0, -np.expm1(-dt / np.where(lag > 0, lag, 1.0)), 1.0)
    per_vehicle = {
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
    trace_mask = np.zeros(n, dtype=np.bool_)
    trace_mask[: n if opts.trace_vehicles < 0 else min(opts.trace_vehicles, n)] = True
    for vid in opts.trace_ids:
        if not 0 <= int(vid) < n:
            raise ParameterError("trace_ids", vid, f"vehicle numbers 0..{n - 1}")
        trace_mask[int(vid)] = True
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
    sh = _shared(
        scenario,
        params,
        fleet,
        rng,
        trace_mask,
        len(chunk_idx),
        opts.jit,
        opts.record_frames,
        opts.oracle,
    )
    inputs = (
        (_chunk_input(idx, fleet, spawn, leader, per_vehicle, served, lanes), c)
        for c, idx in enumerate(chunk_idx)
    )

    results: list[dict[str, Any]] = []
    if opts.workers == 1 or len(chunk_idx) == 1:
        for c, (ci, _) in enumerate(inputs):

            def sub_progress(f: float, c: int = c) -> None:
                assert progress is not None
                progress((c + f) / len(chunk_idx))

            results.append(_run_chunk(sh, ci, c, sub_progress if progress else None))
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(
            max_workers=min(opts.workers, len(chunk_idx)),
            mp_context=mp.get_context("spawn"),
            initializer=_worker_init,
            initargs=(sh,),
        ) as pool:
            for res in pool.map(_worker_chunk, inputs):
                results.append(res)
                if progress is not None:
                    progress(len(results) / len(chunk_idx))

    # Merge the chunks (each vehicle belongs to exactly one).
    exit_s = np.full(n, np.nan)
    final_limit = np.full(n, np.nan)
    final_speed = np.full(n, np.nan)
    limit = np.full(n, release_mps)
    peak_decel = np.zeros(n)
    peak_demand = np.zeros(n)
    peak_jerk = np.zeros(n)
    final_state = np.full(n, -1, dtype=np.int64)
    false_brakings = np.zeros(n, dtype=np.int64)
    collided = np.zeros(n, dtype=bool)
    done = np.zeros(n, dtype=bool)
    active = np.zeros(n, dtype=bool)
    per_rsu = {k: np.full((n, nr), np.nan) for k in ("zone_v", "zone_vmax", "zone_t")}
    per_rsu.update({k: np.full((n, nr), np.nan) for k in ("trig_x", "trig_v", "ivu_err")})
    hist = np.zeros(int(RANGING_MAX_M / RANGING_BIN_M) + 1, dtype=np.int64)
    ticks = np.zeros(max(sh.max_steps, 0), dtype=bool)
    pair_steps = 0
    skipped_steps = 0
    for res in results:
        g = res["gid"]
        fl = res["F"]
        exit_s[g] = fl["exit_s"]
        final_limit[g] = fl["final_limit"]
        final_speed[g] = fl["final_speed"]
        limit[g] = fl["limit"]
        peak_decel[g] = fl["peak_decel"]
        peak_demand[g] = fl["peak_demand"]
        peak_jerk[g] = fl["peak_jerk"]
        it = res["I"]
        final_state[g] = it["final_state"]
        false_brakings[g] = it["false_brakings"]
        collided[g] = it["collided"]
        done[g] = it["done"]
        active[g] = it["active"]
        for key, arr in res["R"].items():
            per_rsu[key][g] = arr
        hist += res["hist"]
        ticks |= res["active_ticks"]
        pair_steps += int(res["pairs"])
        skipped_steps += int(res["skipped"])
    ev_parts = [r["events"] for r in results]
    events = {k: np.concatenate([p[k] for p in ev_parts]) for k in _EVENT_KEYS}
    order = np.lexsort((events["vehicle"], events["phase"], events["time_s"]))
    events = {k: v[order] for k, v in events.items() if k != "phase"}
    traces = None
    if n_trace:
        parts = [r["traces"] for r in results if r["traces"] is not None]
        traces = {k: np.concatenate([p[k] for p in parts]) for k in _TRACE_KEYS}
        order = np.lexsort((traces["vehicle"], traces["time_s"]))
        traces = {k: v[order] for k, v in traces.items()}
    frames = None
    if opts.record_frames and n_trace:
        fparts = [r["frames"] for r in results if r["frames"] is not None]
        frames = {k: np.concatenate([p[k] for p in fparts]) for k in FRAME_KEYS}
        order = np.lexsort((frames["rsu_id"], frames["vehicle"], frames["time_s"]))
        frames = {k: v[order] for k, v in frames.items()}

    # Vehicles still on the road at the end: their state as it is.
    still = ~done
    limited_at_end = final_limit < np.minimum(release_mps, fleet.desired) - kmh_to_mps(1.0)
    limited_at_end |= still & active & (limit < np.minimum(release_mps, fleet.desired) - 0.3)
    limited_at_end &= active
    trig_v = per_rsu["trig_v"]
    trig_x = per_rsu["trig_x"]
    with np.errstate(invalid="ignore"):
        need = np.where(
            np.isfinite(trig_v) & (trig_v > zone_speed[None, :]),
            (trig_v**2 - np.minimum(zone_speed, 1e9)[None, :] ** 2) / (2.0 * design_decel),
            0.0,
        )
        avail = (zone_start[None, :] - trig_x) * d[:, None]
        trig_err = np.where(np.isfinite(trig_x), avail - need, np.nan)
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
        final_speed_mps=final_speed,
        final_state=final_state,
        limited_at_end=limited_at_end,
        peak_decel_mps2=peak_decel,
        peak_demand_decel_mps2=peak_demand,
        peak_jerk_mps3=peak_jerk,
        collided=collided,
        false_brakings=false_brakings,
        served=served,
        zone_speed_mps=per_rsu["zone_v"],
        zone_max_speed_mps=per_rsu["zone_vmax"],
        zone_entry_s=per_rsu["zone_t"],
        trigger_m=trig_x,
        trigger_speed_mps=trig_v,
        trigger_error_m=trig_err,
        ranging_hist=hist,
        ivu_zone_error_m=per_rsu["ivu_err"],
        steps=int(ticks.sum()),
        vehicle_rsu_steps=pair_steps,
        events=events,
        traces=traces,
        state_names=_state_names(),
        skipped_vehicle_rsu_steps=skipped_steps,
        frames=frames,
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
