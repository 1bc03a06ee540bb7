"""Metrics of a run: what an engineer asks first about an RF speed bump.

All figures come from :class:`rfbump.sim.engine.SimResult`; speeds are
reported in km/h (an edge), distances in m, times in s.

- *Speed at the zone*: each served approach (a non-exempt vehicle on an RSU's
  carriageway that enters before the zone ends), interpolated at the moment
  its front crosses the zone's start.
- *Trigger error*: distance available at the braking onset minus the distance
  needed to brake from the speed at onset to the zone speed at the design
  deceleration :math:`\\mu g` (paper: 7 m/s^2): positive means the braking
  started early enough (margin), negative means too late.
- *Ranging error*: :math:`|\\hat d - d|` between the IVU's distance estimate
  and the true distance to the zone's start, over every tick of every
  approach that had an estimate.
- *False braking*: a braking onset (the limiter's limit falls below the speed)
  while the vehicle approaches no zone it is served by: departing vehicles,
  the other carriageway, roads with no RSU, and vehicles that already passed
  their zone (``after_passing_zone``: the IVU still believed it ahead).
- *Never released*: a vehicle that leaves the road (or is still on it at the
  end) with its limit below what its driver wants.
- *IVU zone start error*: the true distance still to go when the IVU starts
  holding the zone speed (positive: too early); *early zone holds* count
  those more than 50 m early (a car crawling far before the site).
- *Time lost*: travel time minus the free-flow time at the driver's desired
  speed; compared with a physical bump of the paper's zone (brake at the
  comfortable 3.4 m/s^2 to the zone speed, cross the 20 m zone, accelerate
  back at the class's maximum acceleration).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from rfbump import paper
from rfbump.sim.engine import EVENT_CODE, RANGING_BIN_M, SimResult
from rfbump.units import kmh_to_mps, mps_to_kmh

FloatArray = npt.NDArray[np.float64]

# An IVU that starts holding the zone speed farther than this before the real
# zone stops traffic where nobody expects it (a rear-end risk) [m].
EARLY_ZONE_M = 50.0


def _pct(values: FloatArray, qs: tuple[int, ...] = (50, 95)) -> dict[str, float | None]:
    v = values[np.isfinite(values)]
    out: dict[str, float | None] = {}
    for q in qs:
        out[f"p{q}"] = float(np.percentile(v, q)) if v.size else None
    out["max"] = float(v.max()) if v.size else None
    out["min"] = float(v.min()) if v.size else None
    out["mean"] = float(v.mean()) if v.size else None
    return out


def hist_percentile(
    hist: npt.NDArray[np.int64], q: float, bin_m: float = RANGING_BIN_M
) -> float | None:
    """Percentile ``q`` [%] of a histogram of bins ``bin_m`` wide (upper bin edge)."""
    total = int(hist.sum())
    if total == 0:
        return None
    idx = int(np.searchsorted(np.cumsum(hist), q / 100.0 * total))
    return float((idx + 1) * bin_m)


def physical_bump_time_lost_s(
    speed_mps: FloatArray,
    accel_mps2: FloatArray,
    bump_speed_mps: float = kmh_to_mps(paper.BUMP_SPEED_KMH),
    length_m: float = paper.ZONE_LENGTH_M,
    decel_mps2: float = paper.COMFORT_DECEL_MPS2,
) -> FloatArray:
    """Time lost [s] to a physical bump crossed at ``bump_speed_mps`` over ``length_m``.

    .. math::
        \\Delta t = \\frac{u - v_b}{b} + \\frac{L}{v_b} + \\frac{u - v_b}{a}
            - \\frac{(u^2 - v_b^2)/(2b) + L + (u^2 - v_b^2)/(2a)}{u}
    """
    u = np.maximum(np.asarray(speed_mps, dtype=np.float64), bump_speed_mps)
    a = np.asarray(accel_mps2, dtype=np.float64)
    dv = u - bump_speed_mps
    dd = u * u - bump_speed_mps**2
    t = dv / decel_mps2 + length_m / bump_speed_mps + dv / a
    s = dd / (2.0 * decel_mps2) + length_m + dd / (2.0 * a)
    return np.asarray(t - s / u)


def summarize(result: SimResult) -> dict[str, Any]:
    """The run's figures as a JSON-ready dict (keys documented in docs/design/simulator.md)."""
    sc = result.scenario
    n = result.vehicles
    served = result.served & ~result.exempt[:, None]
    zone_v = result.zone_speed_mps[served]
    crossed = np.isfinite(zone_v)
    zone_kmh = mps_to_kmh(zone_v[crossed])
    zone_speeds = [r.zone_speed_kmh for r in sc.rsus]
    zs_matrix = np.broadcast_to(np.asarray(zone_speeds, dtype=np.float64), result.served.shape)[
        served
    ]
    zs_crossed = zs_matrix[crossed]
    approaches = int(served.sum())
    n_cross = int(crossed.sum())
    vmax_kmh = mps_to_kmh(result.zone_max_speed_mps[served][crossed])

    # False brakings by cause.
    ev = result.events
    is_false = ev["event"] == EVENT_CODE["false_braking"] if ev["event"].size else np.zeros(0, bool)
    fv = ev["vehicle"][is_false].astype(np.int64) if is_false.size else np.zeros(0, np.int64)
    carriageways = {r.carriageway for r in sc.rsus if r.enabled}
    cause = {"departing": 0, "other_carriageway": 0, "no_rsu": 0, "after_passing_zone": 0}
    for vid in fv:
        if not carriageways:
            cause["no_rsu"] += 1
        elif bool(result.served[vid].any()):
            # Served, passed its zone(s), then braked: the IVU still believed a
            # zone lay ahead (a ranging error), not a departure decision.
            cause["after_passing_zone"] += 1
        elif int(result.direction[vid]) in carriageways:
            cause["departing"] += 1
        else:
            cause["other_carriageway"] += 1

    trig = result.trigger_error_m[served]
    exited = np.isfinite(result.exit_s)
    lost = (result.exit_s - result.spawn_s) - result.path_m / result.desired_mps
    a_max = np.array([sc.classes[c].max_accel_mps2 for c in result.class_names])[result.class_index]
    n_zones = served.sum(axis=1)
    bump_lost = physical_bump_time_lost_s(result.desired_mps, a_max) * n_zones
    has_zone = exited & (n_zones > 0) & ~result.exempt
    decel_limit = sc.friction * paper.G_MPS2
    ranging_total = int(result.ranging_hist.sum())
    ivu_states: dict[str, int] = {}
    for code in np.unique(result.final_state):
        name = result.state_names.get(int(code), "on_road" if code < 0 else str(int(code)))
        ivu_states[name] = int((result.final_state == code).sum())
    return {
        "scenario": sc.name,
        "seed": sc.seed,
        "vehicles": n,
        "served_approaches": approaches,
        "zone_crossings": n_cross,
        "approaches_not_reaching_zone": approaches - n_cross,
        "speed_at_zone_kmh": _pct(zone_kmh),
        "max_speed_in_zone_kmh": _pct(vmax_kmh),
        "share_at_or_below_zone_speed": (
            float(np.mean(zone_kmh <= zs_crossed + 1e-6)) if n_cross else None
        ),
        "share_at_or_below_12kmh": (
            float(np.mean(zone_kmh <= paper.BUMP_SPEED_MAX_KMH + 1e-6)) if n_cross else None
        ),
        "over_12kmh": int(np.sum(zone_kmh > paper.BUMP_SPEED_MAX_KMH + 1e-6)),
        "false_brakings": int(fv.size),
        "false_brakings_by_cause": cause,
        "vehicles_with_false_braking": int(np.unique(fv).size),
        "never_released": int(result.limited_at_end.sum()),
        "still_on_road": int((~exited).sum()),
        "max_decel_mps2": float(result.peak_decel_mps2.max()) if n else 0.0,
        "max_demanded_decel_mps2": float(result.peak_demand_decel_mps2.max()) if n else 0.0,
        "decel_limit_mps2": decel_limit,
        "decel_within_limit": bool(n == 0 or result.peak_decel_mps2.max() <= decel_limit + 1e-9),
        "jerk_mps3": _pct(result.peak_jerk_mps3),
        "collisions": int(result.collided.sum()),
        "trigger_error_m": _pct(trig),
        "late_triggers": int(np.sum(trig < 0)),
        "approaches_without_trigger": int(np.sum(np.isnan(trig))),
        "ranging_error_m": {
            "samples": ranging_total,
            "p50": hist_percentile(result.ranging_hist, 50),
            "p95": hist_percentile(result.ranging_hist, 95),
        },
        "ivu_zone_start_error_m": _pct(result.ivu_zone_error_m[served]),
        "early_zone_holds": int(np.sum(result.ivu_zone_error_m[served] > EARLY_ZONE_M)),
        "time_lost_s": _pct(lost[has_zone]),
        "physical_bump_time_lost_s": _pct(bump_lost[has_zone]),
        "final_ivu_states": ivu_states,
        "steps": result.steps,
        "vehicle_rsu_steps": result.vehicle_rsu_steps,
    }
