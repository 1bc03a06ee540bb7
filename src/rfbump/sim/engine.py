"""The vectorized simulation engine: radio, IVU controller and vehicle dynamics.

One tick (fixed step :math:`\\Delta t`, 0.1 s by default), for every vehicle
on the road at once (structure of arrays):

1. vehicles whose arrival time has come enter their carriageway;
2. each enabled RSU that sends a beacon in this tick is evaluated only against
   the vehicles within its radio range (:func:`rfbump.radio.channel.radio_range_m`;
   farther links are skipped, not computed): geometry, path loss, yagi gain,
   Gudmundson shadowing advanced by the distance moved, fading, blockage; the
   frame is detected (RSSI measured) and decoded (PER draw);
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

Everything random comes from one :class:`numpy.random.Generator` seeded by the
scenario's seed, drawn in a fixed order: a run is reproducible from its seed.

Traffic runs may hold ``replicas`` independent copies of the road (the same
geometry, separate traffic), so that many approaches advance in one vectorized
step; vehicles interact (IDM) only with the leader in their own lane of their
own copy.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from rfbump import paper
from rfbump.errors import ParameterError, ScenarioError
from rfbump.ivu import controller as ivu
from rfbump.physics.idm import idm_accel_mps2
from rfbump.physics.vehicle import actuate, available_accel_mps2, sample_speed_kmh
from rfbump.radio.channel import blockage_db, mean_rx_power_dbm, radio_range_m
from rfbump.radio.fading import fading_db
from rfbump.radio.shadowing import correlation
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


def make_ivu_params(scenario: Scenario) -> Any:
    """Build the controller's ``IvuParams``: the site's calibration, then the ``[ivu]`` table.

    ``[ivu] calibration = "site"`` (the default) starts from what a
    commissioning survey of the scenario's RSU sites measures
    (:func:`rfbump.sim.calibration.site_survey`: path loss fitted to the site's
    channel, where the yagi's RSSI peaks, the fleet's braking on this surface);
    ``"none"`` starts from the paper's defaults (free space, mu g). Keys given
    in ``[ivu]`` (and ``[ivu.pathloss]``/``[ivu.fit]`` fields) win over both.
    """
    from rfbump.sim.calibration import CALIBRATIONS, site_survey

    given = dict(scenario.ivu)
    mode = given.pop("calibration", "site")
    if mode not in CALIBRATIONS:
        raise ScenarioError(
            f"{mode!r} is not allowed; allowed: {', '.join(CALIBRATIONS)}", key="ivu.calibration"
        )
    kwargs: dict[str, Any] = site_survey(scenario) if mode == "site" else {}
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
    """How to run (not what): replicas, traces, progress.

    Attributes
    ----------
    replicas
        Independent copies of the road stepped together (traffic mode).
    trace_vehicles
        Number of vehicles (the first ones) whose every tick is traced; -1: all.
    independent
        Every vehicle alone on its own copy of the road, all starting at t = 0
        (no car following): the fastest way to many approaches.
    """

    replicas: int = 1
    trace_vehicles: int = 0
    independent: bool = False


def run(
    scenario: Scenario,
    options: RunOptions | None = None,
    progress: Callable[[float], None] | None = None,
) -> SimResult:
    """Simulate one scenario; see the module docstring for the tick.

    Parameters
    ----------
    scenario
        What to simulate.
    options
        How (replicas, traces, independent approaches).
    progress
        Called now and then with the share of simulated time done, in [0, 1].
    """
    opts = options or RunOptions()
    if opts.replicas < 1:
        raise ParameterError("replicas", opts.replicas, ">= 1")
    dt = scenario.dt_s
    ch = scenario.channel
    if ch.beacon_rate_hz * dt > 1.0 + 1e-9:
        raise ScenarioError(
            f"beacon_rate_hz * dt_s = {ch.beacon_rate_hz * dt:g}: at most one beacon per tick; "
            "lower the rate or the step",
            key="channel.beacon_rate_hz",
        )
    rng = np.random.default_rng(scenario.seed)
    params = make_ivu_params(scenario)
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

    mass = per_class("mass_kg")
    cda = per_class("drag_area_m2")
    crr = per_class("rolling_resistance")
    power_w = per_class("power_kw") * 1e3
    a_max = per_class("max_accel_mps2")
    lag = per_class("actuator_lag_s")
    length = per_class("length_m")
    brake_max = np.minimum(per_class("max_decel_mps2"), scenario.friction * paper.G_MPS2)
    exempt = np.array([c.exempt for c in classes])[cls]

    rsus = [r for r in scenario.rsus]
    nr = len(rsus)
    rsu_x = np.array([r.tx.x_m for r in rsus])
    rsu_cw = np.array([r.carriageway for r in rsus], dtype=np.int64)
    ranges = np.array([radio_range_m(ch, r.tx) if r.enabled else 0.0 for r in rsus])
    zone_start = np.array([r.zone_start_m for r in rsus])
    zone_end = np.array([r.zone_end_m for r in rsus])
    zone_speed = np.array([kmh_to_mps(r.zone_speed_kmh) for r in rsus])
    phase = rng.uniform(0.0, 1.0 / ch.beacon_rate_hz, nr)
    d = fleet.direction.astype(np.float64)
    # A vehicle is served by an RSU when it travels the RSU's carriageway and
    # enters before the RSU's zone ends.
    served = (fleet.direction[:, None] == rsu_cw[None, :]) & (
        (zone_end[None, :] - fleet.entry[:, None]) * d[:, None] > 0
    )
    release_mps = kmh_to_mps(scenario.release_speed_kmh)
    design_decel = paper.MU * paper.G_MPS2

    # Vehicle state.
    x = fleet.entry.copy()
    y = fleet.lane_y
    v = fleet.desired.copy()
    a = np.zeros(n)
    odo = np.zeros(n)
    active = np.zeros(n, dtype=bool)
    done = np.zeros(n, dtype=bool)
    limit = np.full(n, release_mps)
    binding = np.zeros(n, dtype=bool)
    shadow = np.zeros((n, nr))
    shadow_x = np.full((n, nr), np.nan)
    state = ivu.init_state(n, params)
    axes = state_axes(params)

    # Outputs.
    exit_s = np.full(n, np.nan)
    final_limit = np.full(n, np.nan)
    final_speed = np.full(n, np.nan)
    final_state = np.full(n, -1, dtype=np.int64)
    peak_decel = np.zeros(n)
    peak_demand = np.zeros(n)
    peak_jerk = np.zeros(n)
    collided = np.zeros(n, dtype=bool)
    false_brakings = np.zeros(n, dtype=np.int64)
    zone_v = np.full((n, nr), np.nan)
    zone_vmax = np.full((n, nr), np.nan)
    zone_t = np.full((n, nr), np.nan)
    trig_x = np.full((n, nr), np.nan)
    trig_v = np.full((n, nr), np.nan)
    seen_frame = np.zeros(n, dtype=bool)
    seen_decode = np.zeros(n, dtype=bool)
    seen_dir = np.zeros(n, dtype=bool)
    hist = np.zeros(int(RANGING_MAX_M / RANGING_BIN_M) + 1, dtype=np.int64)
    prev_code = np.full(n, -1, dtype=np.int64)
    # Where the IVU starts holding a zone, against the true zone: (n, r), > 0 early.
    ivu_zone_err = np.full((n, nr), np.nan)
    ev: dict[str, list[npt.NDArray[Any]]] = {
        k: [] for k in ("vehicle", "time_s", "x_m", "event", "rsu_id", "value")
    }
    n_trace = n if opts.trace_vehicles < 0 else min(opts.trace_vehicles, n)
    tr: dict[str, list[npt.NDArray[Any]]] = {
        k: []
        for k in (
            "time_s",
            "vehicle",
            "x_m",
            "speed_mps",
            "accel_mps2",
            "limit_mps",
            "rssi_dbm",
            "decoded",
            "distance_estimate_m",
            "true_distance_m",
            "direction",
            "state",
        )
    }
    rsu_ids = np.array([r.rsu_id for r in rsus], dtype=np.int64)

    def emit(
        idx: IntArray,
        t: float,
        name: str,
        rsu: IntArray | int = -1,
        value: FloatArray | float = np.nan,
    ) -> None:
        if idx.size == 0:
            return
        ev["vehicle"].append(idx.astype(np.int64))
        ev["time_s"].append(np.full(idx.size, t))
        ev["x_m"].append(x[idx].copy())
        ev["event"].append(np.full(idx.size, EVENT_CODE[name], dtype=np.int8))
        ev["rsu_id"].append(np.broadcast_to(np.asarray(rsu, dtype=np.int64), idx.shape).copy())
        ev["value"].append(np.broadcast_to(np.asarray(value, dtype=np.float64), idx.shape).copy())

    lo = 0
    hi = 0
    steps = 0
    pair_steps = 0
    max_steps = int(np.ceil(scenario.max_time_s / dt))
    last_report = -1.0
    order_spawn = spawn  # sorted ascending by construction
    for k in range(1, max_steps + 1):
        t = k * dt
        # 1. arrivals
        new_hi = int(np.searchsorted(order_spawn, t, side="right"))
        if new_hi > hi:
            new = np.arange(hi, new_hi)
            ld = leader[new]
            has = (ld >= 0) & active[np.maximum(ld, 0)] & ~done[np.maximum(ld, 0)]
            if has.any():
                li = ld[has]
                ni = new[has]
                gap = (x[li] - x[ni]) * d[ni] - length[li]
                close = gap < scenario.idm.jam_distance_m + v[ni] * scenario.idm.time_headway_s
                v[ni[close]] = np.minimum(v[ni[close]], v[li[close]])
            active[new] = True
            emit(new, t, "entered")
            hi = new_hi
        while lo < hi and done[lo]:
            lo += 1
        if lo >= hi:
            if hi >= n:
                break
            continue
        sl = slice(lo, hi)
        m = hi - lo
        steps += 1
        xs = x[sl].copy()
        live = ~done[sl]
        # 2. radio
        best = np.full(m, -np.inf)
        best_r = np.full(m, -1, dtype=np.int64)
        best_dec = np.zeros(m, dtype=bool)
        # The RSU each IVU tracks (state.rsu_id, -1 if none) wins over stronger ones.
        # An RSU the IVU ignores (departing, other carriageway, passed) comes last.
        tracked_w = state.rsu_id[sl]
        mode_w = state.mode[sl]
        tracking_w = np.isin(mode_w, _TRACKING_MODES)
        ignoring_w = np.isin(mode_w, _IGNORING_MODES)
        for r, spec in enumerate(rsus):
            if not spec.enabled:
                continue
            t_prev = t - dt
            if np.floor((t - phase[r]) * ch.beacon_rate_hz) == np.floor(
                (t_prev - phase[r]) * ch.beacon_rate_hz
            ):
                continue
            cand = np.nonzero(live & (np.abs(xs - rsu_x[r]) < ranges[r]))[0]
            if cand.size == 0:
                continue
            gi = cand + lo
            pair_steps += cand.size
            mean = mean_rx_power_dbm(ch, spec.tx, x[gi], y[gi])
            if ch.shadowing_db > 0:
                prev = shadow_x[gi, r]
                fresh = np.isnan(prev)
                rho = np.where(
                    fresh, 0.0, correlation(np.where(fresh, 0.0, x[gi] - prev), ch.decorrelation_m)
                )
                s_new = rho * shadow[gi, r] + ch.shadowing_db * np.sqrt(
                    1.0 - rho * rho
                ) * rng.standard_normal(cand.size)
                shadow[gi, r] = s_new
                shadow_x[gi, r] = x[gi]
                mean = mean + s_new
            if ch.fading.model != "none":
                mean = mean + fading_db(ch.fading, cand.size, rng)
            if ch.pathloss.model == "3gpp_highway":
                dist = np.hypot(
                    np.hypot(x[gi] - spec.tx.x_m, y[gi] - spec.tx.y_m),
                    ch.rx_height_m - spec.tx.height_m,
                )
                mean = mean - blockage_db(ch, dist, rng)
            rx = mean
            received = rx >= ch.detect_dbm
            decoded = received & ch.frame.decoded(rx, rng)
            score = np.where(received, rx, -np.inf)
            mine = (tracked_w[cand] == spec.rsu_id) & received
            score = score + np.where(mine & tracking_w[cand], 1e6, 0.0)
            score = score - np.where(mine & ignoring_w[cand], 1e6, 0.0)
            cur = np.where(best_r[cand] >= 0, best[cand], -np.inf)
            take = score > cur
            ti = cand[take]
            best[ti] = score[take]
            best_r[ti] = r
            best_dec[ti] = decoded[take]
            # Keep the RSSI itself (not the tracking bonus).
            best[ti] = rx[take]
        got = best_r >= 0
        rsel = np.maximum(best_r, 0)
        rssi = np.where(got, best, np.nan)
        wi = np.arange(lo, hi)
        if nr:
            zs_k = np.where(got, np.array([r.zone_speed_kmh for r in rsus])[rsel], np.nan)
            zl = np.where(got, np.array([r.zone_length_m for r in rsus])[rsel], np.nan)
            zo = np.where(got, np.array([r.payload_offset_m for r in rsus])[rsel], np.nan)
            rid = np.where(got, rsu_ids[rsel], -1)
            served_dir = got & (rsu_cw[rsel] == fleet.direction[sl])
        else:
            zs_k = zl = zo = np.full(m, np.nan)
            rid = np.full(m, -1, dtype=np.int64)
            served_dir = np.zeros(m, dtype=bool)
        # 3-4. the IVU controller
        inputs = ivu.TickInputs(
            time_s=np.full(m, t),
            speed_mps=v[sl].copy(),
            odometer_m=odo[sl].copy(),
            frame_received=got,
            rssi_dbm=rssi,
            zone_speed_kmh=zs_k,
            zone_length_m=zl,
            zone_offset_m=zo,
            rsu_id=rid,
            decoded=got & best_dec,
            verified=got & best_dec,
            served_direction=served_dir,
            exempt=exempt[sl],
        )
        if lo == 0 and hi == n:
            state, cmd = ivu.step(state, inputs, params)
        else:
            sub = _slice_state(state, sl, axes)
            sub, cmd = ivu.step(sub, inputs, params)
            _store_state(state, sl, sub, axes)
        lim = np.where(live, np.asarray(cmd.limit_mps, dtype=np.float64), limit[sl])
        limit[sl] = lim
        est = np.asarray(cmd.distance_estimate_m, dtype=np.float64)
        direction_est = np.asarray(cmd.direction)
        code = np.asarray(cmd.state)

        # Events from the radio and the controller.
        newf = live & got & ~seen_frame[sl]
        emit(wi[newf], t, "first_frame", rid[newf], rssi[newf])
        seen_frame[sl] |= newf
        newd = live & got & best_dec & ~seen_decode[sl]
        emit(wi[newd], t, "first_decode", rid[newd], rssi[newd])
        seen_decode[sl] |= newd
        newdir = live & (direction_est != 0) & ~seen_dir[sl]
        emit(
            wi[newdir],
            t,
            "direction_decided",
            rid[newdir],
            direction_est[newdir].astype(np.float64),
        )
        seen_dir[sl] |= newdir

        # The zone each vehicle is approaching (nearest served zone not yet left).
        ds = d[sl]
        if nr:
            ahead = (zone_end[None, :] - xs[:, None]) * ds[:, None] > 0
            cand_z = served[sl] & ahead
            dist_z = np.where(cand_z, (zone_start[None, :] - xs[:, None]) * ds[:, None], np.inf)
            target = np.argmin(dist_z, axis=1)
            tdist = dist_z[np.arange(m), target]
            has_target = np.isfinite(tdist) & (tdist <= ranges[target])
        else:
            target = np.zeros(m, dtype=np.int64)
            tdist = np.full(m, np.inf)
            has_target = np.zeros(m, dtype=bool)
        # Ranging error against the true distance to the zone's start.
        ok = live & has_target & np.isfinite(est) & (tdist > 0)
        if ok.any():
            err = np.abs(est[ok] - tdist[ok])
            hist += np.bincount(
                np.minimum((err / RANGING_BIN_M).astype(np.int64), hist.size - 1),
                minlength=hist.size,
            )

        # Where the IVU believes the zone starts: true distance left when it
        # enters ZONE (positive: it holds the zone speed that far too early).
        into_zone = live & (code == _MODE.ZONE) & (prev_code[sl] != _MODE.ZONE) & has_target
        if into_zone.any():
            zi = np.nonzero(into_zone)[0]
            first_z = np.isnan(ivu_zone_err[wi[zi], target[zi]])
            zi = zi[first_z]
            ivu_zone_err[wi[zi], target[zi]] = tdist[zi]
            emit(wi[zi], t, "ivu_zone", rsu_ids[target[zi]] if nr else -1, tdist[zi])
        prev_code[sl] = code

        # 5. dynamics
        vs = v[sl].copy()
        lead = leader[sl]
        has_lead = (lead >= 0) & active[np.maximum(lead, 0)] & ~done[np.maximum(lead, 0)]
        li = np.maximum(lead, 0)
        gap = np.where(has_lead, (x[li] - xs) * ds - length[li], np.inf)
        lead_v = np.where(has_lead, v[li], 0.0)
        a_idm = idm_accel_mps2(vs, fleet.desired[sl], gap, lead_v, a_max[sl], scenario.idm)
        a_lim = (lim - vs) / scenario.limiter_tau_s
        demand = np.minimum(a_idm, a_lim)
        a_hi = available_accel_mps2(vs, a_max[sl], power_w[sl], mass[sl], cda[sl], crr[sl])
        # Keep cruising possible: traction can always hold the desired speed.
        cmd_a = np.clip(demand, -brake_max[sl], np.maximum(a_hi, 0.0))
        a_old = a[sl].copy()
        a_new = actuate(a_old, cmd_a, lag[sl], dt)
        a_new = np.maximum(a_new, -brake_max[sl])
        v_new = np.maximum(vs + a_new * dt, 0.0)
        a_new = np.where(live, (v_new - vs) / dt, 0.0)
        v_new = np.where(live, v_new, vs)
        # Trapezoidal: exact for the constant acceleration within a step.
        x_new = np.where(live, xs + ds * 0.5 * (vs + v_new) * dt, xs)
        peak_decel[sl] = np.maximum(peak_decel[sl], np.where(live, -a_new, 0.0))
        peak_demand[sl] = np.maximum(peak_demand[sl], np.where(live, -demand, 0.0))
        peak_jerk[sl] = np.maximum(peak_jerk[sl], np.where(live, np.abs(a_new - a_old) / dt, 0.0))
        collided[sl] |= live & (gap < 0)
        odo[sl] += np.abs(x_new - xs)

        # 6. book-keeping: braking onsets, zone crossings, releases, exits.
        # A braking episode: the IVU brakes or holds a zone, or its limit holds
        # the vehicle below the speed it had.
        limiting = np.isin(code, _LIMITING_MODES)
        acting = (limiting & (lim < vs - LIMIT_AT_SPEED_MPS)) | (lim < vs - BINDING_MARGIN_MPS)
        now_binding = live & (acting | (binding[sl] & limiting))
        onset = now_binding & ~binding[sl]
        if onset.any():
            legit = onset & has_target
            false = onset & ~has_target
            fi = wi[false]
            false_brakings[fi] += 1
            emit(fi, t, "false_braking", -1, mps_to_kmh(vs[false]))
            li_ = np.nonzero(legit)[0]
            tr_r = target[li_]
            first = np.isnan(trig_x[wi[li_], tr_r])
            li_ = li_[first]
            tr_r = tr_r[first]
            trig_x[wi[li_], tr_r] = xs[li_]
            trig_v[wi[li_], tr_r] = vs[li_]
            emit(wi[li_], t, "trigger", rsu_ids[tr_r] if nr else -1, tdist[li_])
        released = live & binding[sl] & ~now_binding
        emit(wi[released], t, "released", -1, mps_to_kmh(lim[released]))
        binding[sl] = now_binding
        for r in range(nr):
            srv = served[sl, r] & live
            s0 = (xs - zone_start[r]) * ds
            s1 = (x_new - zone_start[r]) * ds
            cross = srv & (s0 < 0) & (s1 >= 0)
            if cross.any():
                frac = -s0[cross] / np.maximum(s1[cross] - s0[cross], 1e-12)
                vz = vs[cross] + (v_new[cross] - vs[cross]) * frac
                zone_v[wi[cross], r] = vz
                zone_t[wi[cross], r] = t - dt + frac * dt
                emit(wi[cross], t, "zone_entered", int(rsu_ids[r]), mps_to_kmh(vz))
            e1 = (x_new - zone_end[r]) * ds
            inside = srv & (s1 >= 0) & (e1 <= 0)
            if inside.any():
                ii = wi[inside]
                zone_vmax[ii, r] = np.fmax(zone_vmax[ii, r], v_new[inside])
            e0 = (xs - zone_end[r]) * ds
            left = srv & (e0 < 0) & (e1 >= 0)
            emit(wi[left], t, "zone_left", int(rsu_ids[r]))
        x[sl] = x_new
        v[sl] = v_new
        a[sl] = a_new
        out = live & ((x_new - fleet.exit[sl]) * ds >= 0)
        if out.any():
            oi = wi[out]
            done[oi] = True
            exit_s[oi] = t
            final_limit[oi] = lim[out]
            final_speed[oi] = v_new[out]
            final_state[oi] = code[out]
            emit(oi, t, "exited", -1, mps_to_kmh(lim[out]))
        if n_trace and lo < n_trace:
            tsel = np.nonzero(wi < n_trace)[0]
            tr["time_s"].append(np.full(tsel.size, t))
            tr["vehicle"].append(wi[tsel])
            # What the controller saw at the start of the tick, and what it commanded.
            tr["x_m"].append(xs[tsel].copy())
            tr["speed_mps"].append(vs[tsel].copy())
            tr["accel_mps2"].append(a_old[tsel].copy())
            tr["limit_mps"].append(lim[tsel])
            tr["rssi_dbm"].append(rssi[tsel])
            tr["decoded"].append((got & best_dec)[tsel])
            tr["distance_estimate_m"].append(est[tsel])
            tr["true_distance_m"].append(np.where(has_target, tdist, np.nan)[tsel])
            tr["direction"].append(direction_est[tsel].astype(np.int8))
            tr["state"].append(code[tsel].astype(np.int16))
        if progress is not None and t / scenario.max_time_s - last_report >= 0.01:
            last_report = t / scenario.max_time_s
            progress(min(1.0, max(last_report, hi / max(n, 1) * 0.0)))
        if hi >= n and bool(done.all()):
            break

    # Vehicles still on the road at the end: their state as it is.
    still = ~done
    final_limit[still] = limit[still]
    final_speed[still] = v[still]
    if still.any():
        final_state[still] = -1
    limited_at_end = final_limit < np.minimum(release_mps, fleet.desired) - kmh_to_mps(1.0)
    limited_at_end |= still & active & (limit < np.minimum(release_mps, fleet.desired) - 0.3)
    limited_at_end &= active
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
    events = {k: (np.concatenate(vals) if vals else np.zeros(0)) for k, vals in ev.items()}
    traces = None
    if n_trace:
        traces = {k: (np.concatenate(vals) if vals else np.zeros(0)) for k, vals in tr.items()}
    return SimResult(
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
        zone_speed_mps=zone_v,
        zone_max_speed_mps=zone_vmax,
        zone_entry_s=zone_t,
        trigger_m=trig_x,
        trigger_speed_mps=trig_v,
        trigger_error_m=trig_err,
        ranging_hist=hist,
        ivu_zone_error_m=ivu_zone_err,
        steps=steps,
        vehicle_rsu_steps=pair_steps,
        events=events,
        traces=traces,
        state_names=_state_names(),
    )
