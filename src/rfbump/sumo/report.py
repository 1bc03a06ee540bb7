"""Report of a co-simulation run: summary table, plots, HTML and Markdown."""

from __future__ import annotations

import json
import math
import pathlib
from typing import Any

from rfbump.report.document import Document, matplotlib_agg, write_text_atomic
from rfbump.sumo.runner import ArmResult, Prepared

ARM_LABEL = {
    "none": "no bump",
    "physical": "physical bump",
    "rf": "RF bump (always on)",
    "rf_school": "RF bump (school hours)",
}
ARM_COLOR = {"none": "#7f7f7f", "physical": "#d62728", "rf": "#1f77b4", "rf_school": "#2ca02c"}


def served_groups(prep: Prepared) -> tuple[str, str]:
    """(served, other) vehicle groups: carriageways on the generated road."""
    if prep.site is not None:
        return ("served", "other")
    first = prep.scenario.rsus[0].carriageway
    other = "westbound" if first == "eastbound" else "eastbound"
    return (first, other)


def summary_rows(
    results: dict[str, ArmResult], groups: tuple[str, str] = ("eastbound", "westbound")
) -> list[tuple[str, list[Any]]]:
    """(metric, value per arm) rows of the comparison table."""
    served, other = groups

    def get(r: ArmResult, *keys: str) -> Any:
        v: Any = r.metrics
        for k in keys:
            v = v.get(k, math.nan) if isinstance(v, dict) else math.nan
        return v

    def served_bump(r: ArmResult) -> float:
        return float(get(r, "bump_site_speed_kmh", served, "all", "mean"))

    spec: list[tuple[str, Any]] = [
        (
            "trips completed / demand",
            lambda r: f"{get(r, 'vehicles', 'arrived')} / {get(r, 'vehicles', 'demand')}",
        ),
        ("mean travel time [s]", lambda r: get(r, "travel_time_s", "mean")),
        ("p95 travel time [s]", lambda r: get(r, "travel_time_s", "p95")),
        (
            "extra travel time vs no bump [s/veh]",
            lambda r: get(r, "extra_travel_time_vs_none_s", "mean"),
        ),
        (
            "extra travel time vs no bump [veh h]",
            lambda r: get(r, "extra_travel_time_vs_none_s", "total_veh_h"),
        ),
        ("SUMO timeLoss [s/veh] (see note)", lambda r: get(r, "delay_s", "mean")),
        ("throughput [veh/h]", lambda r: get(r, "throughput_vph")),
        (
            f"max queue at the site, {served} [m]",
            lambda r: get(r, "queue_m", "by_carriageway", served, "max_m"),
        ),
        (
            f"mean queue at the site, {served} [m]",
            lambda r: get(r, "queue_m", "by_carriageway", served, "mean_m"),
        ),
        (
            f"max queue at the site, {other} [m]",
            lambda r: get(r, "queue_m", "by_carriageway", other, "max_m"),
        ),
        ("fuel [kg]", lambda r: get(r, "fuel_kg")),
        ("CO2 [kg]", lambda r: get(r, "co2_kg")),
        ("NOx [g]", lambda r: get(r, "nox_g")),
        ("hard-braking events (< -3 m/s²)", lambda r: get(r, "hard_braking", "events")),
        ("vehicles that braked hard", lambda r: get(r, "hard_braking", "vehicles")),
        ("SSM conflicts TTC < 3 s", lambda r: get(r, "ssm", "ttc_conflicts")),
        ("min TTC [s]", lambda r: get(r, "ssm", "min_ttc_s")),
        ("SSM conflicts DRAC > 3.35 m/s²", lambda r: get(r, "ssm", "drac_conflicts")),
        ("max DRAC [m/s²]", lambda r: get(r, "ssm", "max_drac_mps2")),
        (f"mean speed at bump site, {served} [km/h]", served_bump),
        (
            f"mean speed at bump site, {other} [km/h]",
            lambda r: get(r, "bump_site_speed_kmh", other, "all", "mean"),
        ),
        (
            "IVU: max zone speed, served equipped [km/h]",
            lambda r: get(r, "ivu", "zone_max_speed_kmh", "max"),
        ),
        (
            "IVU: served equipped vehicles > 12 km/h in zone",
            lambda r: get(r, "ivu", "over_bump_max_kmh"),
        ),
        ("IVU: vehicles never released", lambda r: get(r, "ivu", "not_released")),
    ]
    arms = list(results)
    return [(name, [fn(results[a]) for a in arms]) for name, fn in spec]


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return "–"
        return f"{v:.2f}" if abs(v) < 100 else f"{v:.0f}"
    return str(v)


def markdown_table(
    results: dict[str, ArmResult], groups: tuple[str, str] = ("eastbound", "westbound")
) -> str:
    """The comparison as a Markdown table (for the README)."""
    arms = list(results)
    lines = ["| metric | " + " | ".join(ARM_LABEL.get(a, a) for a in arms) + " |"]
    lines.append("|---|" + "|".join("---:" for _ in arms) + "|")
    for name, values in summary_rows(results, groups):
        lines.append(f"| {name} | " + " | ".join(_fmt(v) for v in values) + " |")
    return "\n".join(lines)


def _plots(
    prep: Prepared, results: dict[str, ArmResult], out: pathlib.Path
) -> list[tuple[pathlib.Path, str]]:
    plt = matplotlib_agg()
    figs: list[tuple[pathlib.Path, str]] = []
    arms = list(results)
    served, _other = served_groups(prep)

    # 1. Mean speed profile along the served carriageway.
    fig, ax = plt.subplots(figsize=(9.0, 5.0))
    for a in arms:
        prof = results[a].profile[served]
        ax.plot(
            prof["rel_m"],
            prof["speed_kmh"],
            label=ARM_LABEL.get(a, a),
            color=ARM_COLOR.get(a),
            lw=1.8,
        )
    ax.axvline(0.0, color="k", ls="--", lw=1.0)
    ax.text(5, 5, "bump site", fontsize=9)
    rsu0 = prep.scenario.rsus[0]
    ax.axvline(-rsu0.before_bump_m, color="#1f77b4", ls=":", lw=1.0)
    ax.text(-rsu0.before_bump_m + 5, 15, "RSU", fontsize=9, color="#1f77b4")
    sites = prep.sites_along_m(served) if prep.layout is not None else (0.0,)
    for x in sites[1:]:
        ax.axvline(x - sites[0], color="k", ls="--", lw=1.0)
        ax.text(x - sites[0] + 5, 5, "bump site", fontsize=9)
    first = "first " if len(sites) > 1 else ""
    ax.set_xlabel(f"distance from the {first}bump site along the path, {served} vehicles [m]")
    ax.set_ylabel("mean speed of all vehicles [km/h]")
    ax.set_title(f"Speed profile, {served} (the RSU's served direction)")
    ax.set_ylim(bottom=0)
    ax.legend(loc="lower left")
    p = out / "speed_profile.png"
    fig.tight_layout()
    fig.savefig(p)
    plt.close(fig)
    figs.append((p, f"Mean speed of all {served} vehicles against position, per arm."))

    # 2. Speed at the bump site, served group, per vehicle.
    fig, ax = plt.subplots(figsize=(9.0, 5.0))
    bins = list(range(0, 130, 4))
    for a in arms:
        vals = [
            v
            for vid, v in results[a].bump_speed_kmh.items()
            if prep.vehicles.get(vid) is not None and prep.vehicles[vid].carriageway == served
        ]
        ax.hist(
            vals,
            bins=bins,
            histtype="step",
            lw=1.8,
            label=ARM_LABEL.get(a, a),
            color=ARM_COLOR.get(a),
        )
    ax.axvline(12, color="k", ls="--", lw=1.0)
    ax.text(13, ax.get_ylim()[1] * 0.9, "12 km/h", fontsize=9)
    ax.set_xlabel("highest speed on the bump site [km/h]")
    ax.set_ylabel("vehicles")
    ax.set_title(f"Speed at the bump site, {served}, every vehicle")
    ax.legend()
    p = out / "bump_speed_hist.png"
    fig.tight_layout()
    fig.savefig(p)
    plt.close(fig)
    figs.append((p, f"Distribution of the speed at which {served} vehicles cross the bump site."))

    # 3. Costs per arm: delay, fuel, CO2, NOx relative to no bump.
    keys = [
        ("travel", "extra travel time [veh h]"),
        ("fuel_kg", "fuel [kg]"),
        ("co2_kg", "CO2 [kg]"),
        ("nox_g", "NOx [g]"),
    ]
    fig, axes = plt.subplots(1, 4, figsize=(12.0, 4.2))
    for ax, (k, label) in zip(axes, keys, strict=True):
        if k == "travel":
            vals = [
                float(
                    results[a]
                    .metrics.get("extra_travel_time_vs_none_s", {})
                    .get("total_veh_h", math.nan)
                )
                for a in arms
            ]
        else:
            vals = [float(results[a].metrics.get(k, math.nan)) for a in arms]
        ax.bar(range(len(arms)), vals, color=[ARM_COLOR.get(a) for a in arms])
        ax.set_xticks(range(len(arms)))
        ax.set_xticklabels(
            [ARM_LABEL.get(a, a).replace(" (", "\n(") for a in arms],
            fontsize=8,
            rotation=30,
            ha="right",
        )
        ax.set_title(label)
    fig.suptitle("Costs per arm (all vehicles, both carriageways)")
    p = out / "costs.png"
    fig.tight_layout()
    fig.savefig(p)
    plt.close(fig)
    figs.append(
        (p, "Total delay, fuel, CO2 and NOx per arm (SUMO tripinfo, HBEFA4 emission device).")
    )

    # 4. Safety per arm.
    safety_keys = [
        (("hard_braking", "events"), "hard-braking events"),
        (("ssm", "ttc_conflicts"), "TTC < 3 s conflicts"),
        (("ssm", "drac_conflicts"), "DRAC > 3.35 m/s² conflicts"),
    ]
    fig, axes = plt.subplots(1, 3, figsize=(11.0, 4.2))
    for ax, (path, label) in zip(axes, safety_keys, strict=True):
        vals = [float(results[a].metrics[path[0]][path[1]]) for a in arms]
        ax.bar(range(len(arms)), vals, color=[ARM_COLOR.get(a) for a in arms])
        ax.set_xticks(range(len(arms)))
        ax.set_xticklabels(
            [ARM_LABEL.get(a, a).replace(" (", "\n(") for a in arms],
            fontsize=8,
            rotation=30,
            ha="right",
        )
        ax.set_title(label)
    fig.suptitle("Safety surrogates per arm")
    p = out / "safety.png"
    fig.tight_layout()
    fig.savefig(p)
    plt.close(fig)
    figs.append((p, "Hard braking (SUMO accelerations) and SSM-device conflicts per arm."))
    return figs


def write_report(
    prep: Prepared, results: dict[str, ArmResult], out: pathlib.Path, command: str
) -> tuple[pathlib.Path, ...]:
    """Write report.html, report.md and metrics.json into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    sc = prep.scenario
    doc = Document(f"SUMO co-simulation: {sc.name}")
    if prep.site is None:
        doc.para(
            f"Road {sc.road.length_m:g} m, {sc.road.lanes_per_direction} lanes per carriageway, "
            f"limit {sc.road.speed_limit_kmh:g} km/h, bump site at {sc.road.bump_position_m:g} m. "
            f"Demand: {len(prep.vehicles)} vehicles over {sc.demand.duration_s:g} s "
            f"(eastbound {sc.demand.eastbound_vph:g} veh/h, "
            f"westbound {sc.demand.westbound_vph:g} veh/h), "
            f"IVU penetration {sc.demand.penetration:.0%}, seed {sc.seed}. RSUs serve: "
            + ", ".join(r.carriageway for r in sc.rsus)
            + "."
        )
    else:
        site = prep.site
        n_served = sum(1 for v in prep.vehicles.values() if v.carriageway == "served")
        doc.para(
            f"User network {prep.network_file.name}, routes {prep.routes_file.name}: RSU on edge "
            f"{site.edge} at {site.rsu_pos_m:g} m, bump site at {site.bump_pos_m:g} m on the "
            f"same edge; 'served' are the {n_served} "
            f"vehicles whose route contains that edge. IVU penetration "
            f"{sc.demand.penetration:.0%}, seed {sc.seed}."
        )
    doc.code(command)
    doc.heading("Results per arm")
    arms = list(results)
    doc.table(
        ["metric", *[ARM_LABEL.get(a, a) for a in arms]],
        [[n, *[_fmt(v) for v in vals]] for n, vals in summary_rows(results, served_groups(prep))],
    )
    for path, caption in _plots(prep, results, out):
        doc.figure(path, caption)
    doc.heading("How the arms are modelled")
    doc.bullets(
        [
            "none: SUMO's Krauss car following on the open road.",
            "physical: the bump is a short edge whose lane speed is the largest crossing speed; "
            "each vehicle's crossing speed is drawn log-normal and applied as its SUMO speed "
            "factor from its braking point until its rear has left the bump.",
            "rf: every equipped vehicle runs the IVU controller step each SUMO step with the "
            "frames of rfbump's channel model at SUMO's positions (the simulator's radio "
            "kernels) and its odometer, positioning by RSSI, its site table from a "
            "commissioning survey of the site (as rfbump simulate builds it); the limit "
            "reaches SUMO via setMaxSpeed.",
            "rf_school: as rf, with the RSU on air only in school hours.",
            "Delay: SUMO's timeLoss is measured against each vehicle's own maximum speed, which "
            "setMaxSpeed lowers, so it understates the RF bump's cost; the paired extra travel "
            "time against the same vehicle in the no-bump arm is the fair comparison.",
        ]
    )
    paths = doc.write(out, "report")
    payload = json_safe(
        {"scenario": sc.name, "seed": sc.seed, "arms": {a: r.metrics for a, r in results.items()}}
    )
    write_text_atomic(out / "metrics.json", json.dumps(payload, indent=2))
    return (*paths, out / "metrics.json")


def json_safe(value: Any) -> Any:
    """Replace NaN and infinities by None, recursively (strict JSON)."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
