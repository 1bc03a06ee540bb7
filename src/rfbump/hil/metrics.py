"""The rig's figures, with the simulator's keys and definitions (:mod:`rfbump.sim.metrics`).

One vehicle, one approach: each percentile table holds the one value. The
definitions are the simulator's: the speed at the zone when the front
crosses its start; the trigger error as the distance available at the
braking onset (the limit falling :data:`rfbump.sim.chunk.BINDING_MARGIN_MPS`
below the speed) minus the distance needed to brake from the onset's speed
to the zone speed at :math:`\\mu g`; the IVU's zone start error as the true
distance still to go when the IVU first enters ``ZONE`` (the zone speed
first held; positive: early); the time lost as the travel time minus the
free-flow time at the desired speed, against a physical bump's
(:func:`rfbump.sim.metrics.physical_bump_time_lost_s`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rfbump import paper
from rfbump.sim.chunk import LIMIT_AT_SPEED_MPS
from rfbump.sim.kernels import HELD_TOL_MPS
from rfbump.sim.metrics import EARLY_ZONE_M, physical_bump_time_lost_s
from rfbump.units import kmh_to_mps, mps_to_kmh

from .site import HilSite


@dataclass
class Trace:
    """Per-tick record of the run."""

    t_s: list[float] = field(default_factory=list)
    x_m: list[float] = field(default_factory=list)
    v_mps: list[float] = field(default_factory=list)
    limit_mps: list[float] = field(default_factory=list)
    accel_mps2: list[float] = field(default_factory=list)

    def add(self, t: float, x: float, v: float, limit: float, a: float) -> None:
        """Append one tick."""
        for name, value in zip(
            ("t_s", "x_m", "v_mps", "limit_mps", "accel_mps2"), (t, x, v, limit, a), strict=True
        ):
            getattr(self, name).append(value)

    def arrays(self) -> dict[str, np.ndarray]:
        """The trace as arrays."""
        return {k: np.asarray(getattr(self, k)) for k in ("t_s", "x_m", "v_mps", "limit_mps",
                                                          "accel_mps2")}  # fmt: skip


def pct(values: list[float]) -> dict[str, float | None]:
    """The simulator's percentile table of ``values`` (NaN dropped)."""
    arr = np.asarray([x for x in values if math.isfinite(x)], dtype=np.float64)
    if not arr.size:
        return {"p50": None, "p95": None, "max": None, "min": None, "mean": None}
    return {
        "p50": float(np.percentile(arr, 50)),
        "p95": float(np.percentile(arr, 95)),
        "max": float(arr.max()),
        "min": float(arr.min()),
        "mean": float(arr.mean()),
    }


def _speed_at(x: np.ndarray, v: np.ndarray, at_m: float) -> float:
    """The speed when ``x`` first reaches ``at_m``, interpolated between ticks [m/s]."""
    i = int(np.argmax(x >= at_m))
    if i == 0:
        return float(v[0])
    f = (at_m - x[i - 1]) / max(x[i] - x[i - 1], 1e-9)
    return float(v[i - 1] + (v[i] - v[i - 1]) * f)


def zone_start_error_m(site: HilSite, tr: Trace) -> float:
    """Distance still to go to the zone when the limit first holds the zone speed [m].

    The simulator's definition: the limit within :data:`HELD_TOL_MPS` of the
    zone speed, the zone's end still ahead (NaN: never).
    """
    a_ = tr.arrays()
    x, lim = a_["x_m"], a_["limit_mps"]
    vz = kmh_to_mps(float(site.rsu.zone_speed_kmh))
    held = np.flatnonzero((lim <= vz + HELD_TOL_MPS) & (x < site.zone_end_m))
    if not held.size:
        return math.nan
    i = int(held[0])
    # (The simulator measures it at the position the tick's command met, before it moved.)
    x_at = x[i - 1] if i > 0 else x[i]
    return float(site.zone_start_m - x_at)


def zone_mode_entry_m(site: HilSite, x0_m: float, ivu_events: list[dict[str, Any]]) -> float:
    """Distance still to go to the zone when the IVU agent first entered ``ZONE`` [m]."""
    for e in ivu_events:
        if e.get("event") == "transition" and e.get("to_state") == "ZONE":
            return site.zone_start_m - (x0_m + float(e["odometer_m"]))
    return math.nan


def vehicle_metrics(site: HilSite, tr: Trace, x0_m: float, dt_s: float) -> dict[str, Any]:
    """The simulator's per-approach figures of the rig's one vehicle."""
    sc = site.scenario
    a_ = tr.arrays()
    t, x, v, lim, acc = a_["t_s"], a_["x_m"], a_["v_mps"], a_["limit_mps"], a_["accel_mps2"]
    desired = kmh_to_mps(site.speed_kmh)
    mu_g = sc.friction * paper.G_MPS2
    in_zone = (x >= site.zone_start_m) & (x <= site.zone_end_m)
    crossed = bool(x.size and x.max() >= site.zone_start_m)
    speed_at_zone = mps_to_kmh(_speed_at(x, v, site.zone_start_m)) if crossed else math.nan
    vmax_zone = float(mps_to_kmh(v[in_zone].max())) if in_zone.any() else math.nan
    # (the simulator's onset: the limit below the speed while the zone is ahead)
    ahead = x < site.zone_end_m
    braking = np.flatnonzero((lim < v - LIMIT_AT_SPEED_MPS) & ahead) if x.size else np.zeros(0, int)
    trigger_error = math.nan
    false_braking = 0
    if braking.size:
        i = int(braking[0])
        vz = kmh_to_mps(float(site.rsu.zone_speed_kmh))
        need = max(v[i] ** 2 - vz**2, 0.0) / (2.0 * mu_g)
        trigger_error = float(site.zone_start_m - x[i] - need)
        false_braking = int(x[i] > site.zone_end_m)
    never_released = bool(lim.size and lim[-1] < desired - 0.05)
    jerk = np.abs(np.diff(acc)) / dt_s if acc.size > 1 else np.zeros(0)
    exited = bool(x.size and x[-1] >= sc.road_length_m)
    lost = (t[-1] + dt_s - (x[-1] - x0_m) / desired) if x.size else math.nan
    bump = physical_bump_time_lost_s(np.array([desired]), np.array([site.vehicle.max_accel_mps2]))
    ok12 = crossed and speed_at_zone <= paper.BUMP_SPEED_MAX_KMH + 1e-6
    return {
        "vehicles": 1,
        "served_approaches": 1,
        "zone_crossings": int(crossed),
        "approaches_not_reaching_zone": int(not crossed),
        "speed_at_zone_kmh": pct([speed_at_zone]),
        "max_speed_in_zone_kmh": pct([vmax_zone]),
        "share_at_or_below_zone_speed": (
            float(speed_at_zone <= float(site.rsu.zone_speed_kmh) + 1e-6) if crossed else None
        ),
        "share_at_or_below_12kmh": float(ok12) if crossed else None,
        "over_12kmh": int(crossed and not ok12),
        "false_brakings": false_braking,
        "false_brakings_by_cause": {
            "departing": false_braking,
            "other_carriageway": 0,
            "no_rsu": 0,
            "after_passing_zone": 0,
        },
        "vehicles_with_false_braking": false_braking,
        "never_released": int(never_released),
        "still_on_road": int(not exited),
        "max_decel_mps2": float(-acc.min()) if acc.size else 0.0,
        "max_demanded_decel_mps2": float(np.max(-np.diff(lim)) / dt_s) if lim.size > 1 else 0.0,
        "decel_limit_mps2": mu_g,
        "decel_within_limit": bool(not acc.size or -acc.min() <= mu_g + 1e-9),
        "jerk_mps3": pct([float(jerk.max())] if jerk.size else []),
        "collisions": 0,
        "trigger_error_m": pct([trigger_error]),
        "late_triggers": int(braking.size > 0 and trigger_error < 0),
        "approaches_without_trigger": int(braking.size == 0),
        "ranging_error_m": {"samples": 0, "p50": None, "p95": None},
        "time_lost_s": pct([lost] if exited else []),
        "physical_bump_time_lost_s": pct([float(bump[0])]),
    }


def max_limit_rise_mps2(tr: Trace, site: HilSite) -> float:
    """The limit's fastest rise over 1 s windows before the zone's end [m/s^2]."""
    a_ = tr.arrays()
    t, x, lim = a_["t_s"], a_["x_m"], a_["limit_mps"]
    if t.size < 2:
        return 0.0
    j = np.searchsorted(t, t + 1.0)
    ok = (j < t.size) & (x < site.zone_end_m)
    i = np.flatnonzero(ok)
    if not i.size:
        return 0.0
    rises = (lim[j[i]] - lim[i]) / (t[j[i]] - t[i])
    return float(rises.max())


def early_zone_hold(err_m: float) -> int:
    """Whether the IVU held the zone speed more than :data:`EARLY_ZONE_M` early."""
    return int(math.isfinite(err_m) and err_m > EARLY_ZONE_M)


__all__ = [
    "Trace",
    "early_zone_hold",
    "max_limit_rise_mps2",
    "pct",
    "vehicle_metrics",
    "zone_mode_entry_m",
    "zone_start_error_m",
]
