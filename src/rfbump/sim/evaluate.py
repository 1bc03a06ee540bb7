"""Held-out evaluation: how the IVU does on sites it was never tuned on.

For each site drawn from a site spec (:mod:`rfbump.sim.sites`), one task
(:func:`evaluate_site`):

1. survey the site as it was commissioned (:mod:`rfbump.sim.survey`, the
   IVU's only knowledge of it);
2. drive independent vehicles through the site as it is today, with the
   IVU calibrated from that survey: enough of them for about ``approaches``
   approaches (:func:`vehicles_for`; a vehicle makes one approach per zone
   it is served by);
3. drive the same vehicles (the same fleet, the same radio draws) with the
   oracle IVU (:func:`rfbump.sim.kernels.oracle`: exactly where the zone
   is, the same braking plan), the floor of the time any IVU can lose;
4. book each vehicle's time lost against both, and against a physical bump
   of each zone it crosses (:func:`rfbump.sim.metrics.physical_bump_time_lost_s`:
   brake at the comfortable 3.4 m/s^2 to the zone speed, cross the zone,
   accelerate back).

:func:`site_metrics` gives a site's row; :func:`pooled` the figures over
all sites (the keys of ``rfbump evaluate --json``). Safety counts use the
highest speed inside each zone (a vehicle that enters slowly and speeds up
in the zone crossed it fast).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from rfbump import paper
from rfbump.sim import engine
from rfbump.sim.metrics import physical_bump_time_lost_s
from rfbump.sim.sites import Choice, Site, SiteSpec, draw_site, parse_site_spec
from rfbump.sim.survey import SiteSurvey, survey_error, survey_site
from rfbump.units import kmh_to_mps, mps_to_kmh

FloatArray = npt.NDArray[np.float64]

#: The safety bound of the paper: no zone crossed above this [km/h].
LIMIT_KMH = paper.BUMP_SPEED_MAX_KMH
#: Salt of the survey's own seed (its cars are not the run's).
SURVEY_SALT = 0x5E4E7
#: Vehicles a site's run steps together (the results do not depend on it: each
#: vehicle's draws are its own). A chunk's IVU state stays in the cache at
#: this size; ``benchmarks/bench_evaluate.py`` measures the choice.
CHUNK_VEHICLES = 256


@dataclass(frozen=True)
class SiteOutcome:
    """One site's row and its per-vehicle figures (for pooling)."""

    row: dict[str, Any]
    time_lost_s: FloatArray
    bump_time_lost_s: FloatArray
    oracle_time_lost_s: FloatArray
    held_before_m: FloatArray
    zone_max_kmh: FloatArray


def _pct(values: FloatArray, q: float) -> float | None:
    v = values[np.isfinite(values)]
    return float(np.percentile(v, q)) if v.size else None


def _bump_lost(result: engine.SimResult) -> FloatArray:
    """Per vehicle: the time a physical bump at each of its zones would cost [s]."""
    sc = result.scenario
    a_max = np.array([sc.classes[c].max_accel_mps2 for c in result.class_names])[result.class_index]
    total = np.zeros(result.vehicles)
    for r, rsu in enumerate(sc.rsus):
        served = result.served[:, r] & ~result.exempt
        if not served.any():
            continue
        lost = physical_bump_time_lost_s(
            result.desired_mps,
            a_max,
            bump_speed_mps=kmh_to_mps(rsu.zone_speed_kmh),
            length_m=rsu.zone_length_m,
        )
        total += np.where(served, lost, 0.0)
    return total


def _lost(result: engine.SimResult) -> FloatArray:
    """Per vehicle: travel time less the free-flow time at its desired speed [s] (NaN: still on)."""
    return np.asarray(
        (result.exit_s - result.spawn_s) - result.path_m / result.desired_mps, dtype=np.float64
    )


def site_metrics(
    ivu: engine.SimResult, oracle: engine.SimResult | None, site: Site | None = None
) -> SiteOutcome:
    """A site's figures from its IVU run and (optionally) its oracle run of the same vehicles."""
    sc = ivu.scenario
    served = ivu.served & ~ivu.exempt[:, None]
    zone_max = ivu.zone_max_speed_mps[served]
    crossed = np.isfinite(zone_max)
    zone_kmh = mps_to_kmh(zone_max[crossed])
    over = int(np.sum(zone_kmh > LIMIT_KMH + 1e-6))
    has_zone = served.any(axis=1) & np.isfinite(ivu.exit_s)
    lost = np.where(has_zone, _lost(ivu), np.nan)
    bump = np.where(has_zone, _bump_lost(ivu), np.nan)
    if oracle is not None:
        olost = np.where(served.any(axis=1) & np.isfinite(oracle.exit_s), _lost(oracle), np.nan)
    else:
        olost = np.full(ivu.vehicles, np.nan)
    held = ivu.ivu_zone_error_m[served]
    tyre = sc.friction * paper.G_MPS2
    limited = ~ivu.exempt
    peak = float(ivu.peak_decel_mps2[limited].max()) if limited.any() else 0.0
    row: dict[str, Any] = {
        "site": sc.name,
        "vehicles": ivu.vehicles,
        "approaches": int(served.sum()),
        "crossed": int(crossed.sum()),
        "not_reaching_zone": int(served.sum() - crossed.sum()),
        "share_at_or_below_12kmh": (
            float(np.mean(zone_kmh <= LIMIT_KMH + 1e-6)) if crossed.any() else None
        ),
        "over_12kmh": over,
        "max_zone_speed_kmh": float(zone_kmh.max()) if zone_kmh.size else None,
        "false_brakings": int(ivu.false_brakings.sum()),
        "never_released": int(ivu.limited_at_end.sum()),
        "collisions": int(ivu.collided.sum()),
        "max_decel_mps2": peak,
        "tyre_limit_mps2": tyre,
        "max_decel_ratio": peak / tyre,
        "time_lost_p50_s": _pct(lost, 50),
        "time_lost_p95_s": _pct(lost, 95),
        "physical_bump_time_lost_p50_s": _pct(bump, 50),
        "physical_bump_time_lost_p95_s": _pct(bump, 95),
        "oracle_time_lost_p50_s": _pct(olost, 50),
        "oracle_time_lost_p95_s": _pct(olost, 95),
        "held_before_zone_p50_m": _pct(held, 50),
        "held_before_zone_p95_m": _pct(held, 95),
        "held_before_zone_max_m": _pct(held, 100),
    }
    p50, b50, o50 = (
        row["time_lost_p50_s"],
        row["physical_bump_time_lost_p50_s"],
        row["oracle_time_lost_p50_s"],
    )
    row["time_lost_ratio_p50"] = p50 / b50 if p50 is not None and b50 else None
    row["time_lost_vs_oracle_p50"] = p50 / o50 if p50 is not None and o50 else None
    if site is not None:
        row["index"] = site.index
        row["seed"] = site.seed
        row["run_seed"] = sc.seed
        row.update({f"trait_{k}": v for k, v in site.traits.items()})
        row.update({f"drift_{k}": float(v) for k, v in site.drift.items()})
    flat = ivu.zone_max_speed_mps[served]
    # The approaches to look at: the fastest through a zone, and a spread of the rest.
    ids = ivu.vehicle_ids if ivu.vehicle_ids is not None else np.arange(ivu.vehicles)
    fastest = np.where(served, ivu.zone_max_speed_mps, -np.inf).max(axis=1)
    order = np.argsort(-np.where(np.isfinite(fastest), fastest, -np.inf), kind="stable")
    row["fastest_vehicles"] = [int(ids[k]) for k in order[:5] if np.isfinite(fastest[k])]
    row["sample_vehicles"] = [int(ids[k]) for k in np.linspace(0, ivu.vehicles - 1, 12).astype(int)]
    return SiteOutcome(
        row=row,
        time_lost_s=lost[np.isfinite(lost)].astype(np.float32),
        bump_time_lost_s=bump[np.isfinite(bump)].astype(np.float32),
        oracle_time_lost_s=olost[np.isfinite(olost)].astype(np.float32),
        held_before_m=held[np.isfinite(held)].astype(np.float32),
        zone_max_kmh=mps_to_kmh(flat[np.isfinite(flat)]).astype(np.float32),
    )


def site_survey_seed(site: Site) -> int:
    """The seed of a site's survey drives (never its run's)."""
    return (site.surveyed.seed ^ SURVEY_SALT) % 2**62


def evaluate_site(
    spec_data: Mapping[str, Any],
    seed: int,
    index: int,
    approaches: int,
    survey_drives: int = 3,
    overrides: Mapping[str, Any] | None = None,
    spec_source: str = "<sites>",
) -> SiteOutcome:
    """Survey, drive and book one site (a picklable task: the spec comes as its mapping)."""
    t0 = time.perf_counter()
    spec = parse_site_spec(spec_data, source=spec_source)
    site = draw_site(spec, seed, index)
    survey = survey_site(site.surveyed, drives=survey_drives, seed=site_survey_seed(site))
    today = prepare(site, vehicles_for(site.today, approaches), overrides)
    t1 = time.perf_counter()
    opts = engine.RunOptions(independent=True, chunk_vehicles=CHUNK_VEHICLES)
    ivu = engine.run(today, opts, survey=survey)
    t2 = time.perf_counter()
    orc = engine.RunOptions(independent=True, oracle=True, chunk_vehicles=CHUNK_VEHICLES)
    oracle = engine.run(today, orc, survey=survey)
    t3 = time.perf_counter()
    out = site_metrics(ivu, oracle, site)
    err = survey_error(survey, site.surveyed)
    out.row.update({f"survey_{k}": float(v) for k, v in err.items()})
    out.row["seconds_survey"] = t1 - t0
    out.row["seconds_ivu"] = t2 - t1
    out.row["seconds_oracle"] = t3 - t2
    return out


def zones_per_vehicle(scenario: Any) -> float:
    """The approaches a vehicle of ``scenario`` makes on average.

    A vehicle is one approach to each zone of its carriageway, unless its
    class is exempt from the limiter; the directions share the vehicles as
    :func:`rfbump.sim.engine.run` splits them (entries past a zone's end,
    which no drawn site has, are not subtracted).
    """
    classes = scenario.classes
    total = 0.0
    weight = 0.0
    for flow, cw in ((scenario.forward, 1), (scenario.reverse, -1)):
        zones = sum(1 for r in scenario.rsus if r.carriageway == cw)
        mix = sum(w for _, w in flow.mix)
        limited = sum(w for c, w in flow.mix if not classes[c].exempt) / mix if mix > 0 else 0.0
        total += flow.share * zones * limited
        weight += flow.share
    return total / weight if weight > 0 else 0.0


def vehicles_for(scenario: Any, approaches: int) -> int:
    """Vehicles for about ``approaches`` approaches of ``scenario`` (at least one)."""
    per = zones_per_vehicle(scenario)
    return max(1, math.ceil(approaches / per)) if per > 0 else max(1, int(approaches))


def prepare(site: Site, vehicles: int, overrides: Mapping[str, Any] | None = None) -> Any:
    """Today's scenario of ``site`` with ``vehicles`` vehicles (and any ``[ivu]`` overrides)."""
    from dataclasses import replace

    ivu = dict(site.today.ivu)
    ivu.update(overrides or {})
    return replace(site.today, vehicles=int(vehicles), ivu=ivu)


def pooled(outcomes: Sequence[SiteOutcome], worst: int = 10) -> dict[str, Any]:
    """The figures over every site (the JSON of ``rfbump evaluate``)."""
    rows = [o.row for o in outcomes]

    def cat(name: str) -> FloatArray:
        parts = [np.asarray(getattr(o, name), dtype=np.float64) for o in outcomes]
        return np.concatenate(parts) if parts else np.zeros(0)

    zone = cat("zone_max_kmh")
    lost, bump, orc, held = (
        cat("time_lost_s"),
        cat("bump_time_lost_s"),
        cat("oracle_time_lost_s"),
        cat("held_before_m"),
    )

    def two(v: FloatArray) -> dict[str, float | None]:
        return {"p50": _pct(v, 50), "p95": _pct(v, 95)}

    tl, bl, ol = two(lost), two(bump), two(orc)
    out: dict[str, Any] = {
        "sites": len(rows),
        "approaches": int(sum(r["approaches"] for r in rows)),
        "crossed": int(zone.size),
        "share_at_or_below_12kmh": (
            float(np.mean(zone <= LIMIT_KMH + 1e-6)) if zone.size else None
        ),
        "over_12kmh": int(sum(r["over_12kmh"] for r in rows)),
        "max_zone_speed_kmh": float(zone.max()) if zone.size else None,
        "false_brakings": int(sum(r["false_brakings"] for r in rows)),
        "never_released": int(sum(r["never_released"] for r in rows)),
        "collisions": int(sum(r["collisions"] for r in rows)),
        "max_decel_ratio": max((r["max_decel_ratio"] for r in rows), default=0.0),
        "time_lost_s": tl,
        "physical_bump_time_lost_s": bl,
        "time_lost_ratio_p50": (
            tl["p50"] / bl["p50"] if tl["p50"] is not None and bl["p50"] else None
        ),
        "oracle_time_lost_s": ol,
        "time_lost_vs_oracle_p50": (
            tl["p50"] / ol["p50"] if tl["p50"] is not None and ol["p50"] else None
        ),
        "zone_speed_held_before_zone_m": two(held),
        "worst": worst_sites(rows, worst),
    }
    return out


def badness(row: Mapping[str, Any]) -> tuple[float, ...]:
    """Sort key of a site's row: crossings over 12 km/h first, then the fastest, ..."""
    ratio = row.get("time_lost_vs_oracle_p50")
    return (
        float(row["over_12kmh"]),
        float(row["max_zone_speed_kmh"] or 0.0),
        float(row["false_brakings"] + row["never_released"]),
        float(ratio if ratio is not None and math.isfinite(ratio) else 0.0),
    )


def worst_sites(rows: Sequence[Mapping[str, Any]], n: int = 10) -> list[dict[str, Any]]:
    """The ``n`` worst sites, worst first, with what they did wrong."""
    keys = (
        "index",
        "site",
        "vehicles",
        "approaches",
        "over_12kmh",
        "max_zone_speed_kmh",
        "false_brakings",
        "never_released",
        "time_lost_p50_s",
        "oracle_time_lost_p50_s",
        "time_lost_vs_oracle_p50",
        "held_before_zone_p95_m",
    )
    ranked = sorted(rows, key=badness, reverse=True)[:n]
    return [{k: r.get(k) for k in keys} for r in ranked]


def spec_mapping(spec: SiteSpec) -> dict[str, Any]:
    """A spec as the mapping :func:`parse_site_spec` reads (to send it to workers)."""
    out: dict[str, Any] = {"name": spec.name, "positioning": spec.positioning}
    for table, entries in spec.draws.items():
        t: dict[str, Any] = {}
        for k, d in entries.items():
            if isinstance(d, Choice):
                t[k] = dict(zip(d.options, d.weights, strict=True))
            else:
                t[k] = [d.lo, d.hi] if d.lo != d.hi else d.lo
        out[table] = t
    return out


def survey_for(site: Site, drives: int = 3) -> SiteSurvey:
    """The survey :func:`evaluate_site` gives the IVU of ``site``."""
    return survey_site(site.surveyed, drives=drives, seed=site_survey_seed(site))
