"""Files of an evaluation: per-site rows (Parquet), plots, the HTML report, the worst sites.

Not part of the pure core: this writes files. :func:`write_evaluation`
produces, in the output folder,

- ``rows.parquet``: one row per site (every figure of
  :func:`rfbump.sim.evaluate.site_metrics`, the site's traits and drift);
- ``summary.json``: the pooled figures (``rfbump evaluate --json``);
- ``crossing_speed.png``: the fastest zone crossing of every site, against
  12 km/h; ``time_lost.png``: the distribution of time lost against the
  physical bump and the oracle IVU; ``worst_site.png``: speed against distance
  on the worst site, for its fastest approaches and a sample of the rest,
  with the oracle's drive of the same vehicles;
- ``sites/``: the worst sites' scenarios and surveys, so that each reruns
  with ``rfbump simulate --scenario-file sites/<name>.toml``;
- ``report.html`` and ``report.md``.
"""

from __future__ import annotations

import json
import pathlib
from collections.abc import Sequence
from typing import Any

import numpy as np

from rfbump import paper
from rfbump.report.document import Document, matplotlib_agg, write_text_atomic

#: How many of the worst sites are written out (scenario and survey).
WORST_WRITTEN = 5


def _f(v: Any, fmt: str = ".1f") -> str:
    return "-" if v is None else format(v, fmt)


def headline_rows(summary: dict[str, Any]) -> list[tuple[str, str]]:
    """What a road authority asks first, as (label, value) rows."""
    tl, bl, ol = (
        summary["time_lost_s"],
        summary["physical_bump_time_lost_s"],
        summary["oracle_time_lost_s"],
    )
    held = summary["zone_speed_held_before_zone_m"]
    share = summary["share_at_or_below_12kmh"]
    fastest = _f(summary["max_zone_speed_kmh"])
    return [
        ("sites / approaches", f"{summary['sites']} / {summary['approaches']:,}"),
        ("at or below 12 km/h in the zone", "-" if share is None else f"{100 * share:.4f} %"),
        ("over 12 km/h (fastest)", f"{summary['over_12kmh']} ({fastest} km/h)"),
        ("false brakings / never released",
         f"{summary['false_brakings']} / {summary['never_released']}"),
        ("peak deceleration / tyre limit", f"{summary['max_decel_ratio']:.3f}"),
        ("time lost p50 / p95 [s]", f"{_f(tl['p50'])} / {_f(tl['p95'])}"),
        ("physical bump p50 / p95 [s]", f"{_f(bl['p50'])} / {_f(bl['p95'])}"),
        ("oracle IVU p50 / p95 [s]", f"{_f(ol['p50'])} / {_f(ol['p95'])}"),
        ("time lost p50 / bump p50", _f(summary["time_lost_ratio_p50"], ".2f")),
        ("time lost p50 / oracle p50", _f(summary["time_lost_vs_oracle_p50"], ".2f")),
        ("zone speed first held before the zone p50 / p95 [m]",
         f"{_f(held['p50'])} / {_f(held['p95'])}"),
    ]  # fmt: skip


def _rows_table(outcomes: Sequence[Any]) -> dict[str, Any]:
    rows = [o.row for o in outcomes]
    keys: list[str] = []
    for r in rows:
        for k, v in r.items():
            if k not in keys and not isinstance(v, list | dict):
                keys.append(k)
    cols: dict[str, Any] = {}
    for k in keys:
        vals = [r.get(k) for r in rows]
        if all(isinstance(v, str) or v is None for v in vals):
            cols[k] = np.array(["" if v is None else v for v in vals], dtype=object)
        elif all(isinstance(v, bool) or v is None for v in vals):
            cols[k] = np.array([bool(v) for v in vals])
        else:
            cols[k] = np.array([np.nan if v is None else float(v) for v in vals])
    return cols


def _plot_crossings(outcomes: Sequence[Any], path: pathlib.Path) -> None:
    plt = matplotlib_agg()
    rows = sorted((o.row for o in outcomes), key=lambda r: r["max_zone_speed_kmh"] or 0.0)
    fig, ax = plt.subplots()
    top = [r["max_zone_speed_kmh"] or 0.0 for r in rows]
    p95 = [float(np.percentile(o.zone_max_kmh, 95)) if o.zone_max_kmh.size else 0.0 for o in
           sorted(outcomes, key=lambda o: o.row["max_zone_speed_kmh"] or 0.0)]  # fmt: skip
    x = np.arange(len(rows))
    ax.plot(x, top, "o", ms=3, color="#c0392b", label="fastest crossing of the site")
    ax.plot(x, p95, ".", ms=3, color="#2c3e50", label="95th percentile of the site")
    ax.axhline(paper.BUMP_SPEED_MAX_KMH, color="k", lw=1, ls="--", label="12 km/h")
    ax.set_xlabel("sites, sorted by their fastest crossing")
    ax.set_ylabel("highest speed inside a zone [km/h]")
    ax.set_title("Speed through the zone, site by site")
    ax.legend(loc="upper left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _plot_time_lost(outcomes: Sequence[Any], path: pathlib.Path) -> None:
    plt = matplotlib_agg()
    fig, ax = plt.subplots()
    for name, label, color in (
        ("time_lost_s", "this IVU", "#c0392b"),
        ("oracle_time_lost_s", "oracle IVU (knows where the zone is)", "#27ae60"),
        ("bump_time_lost_s", "physical bump", "#2c3e50"),
    ):
        v = np.concatenate([np.asarray(getattr(o, name), dtype=float) for o in outcomes])
        v = np.sort(v[np.isfinite(v)])
        if v.size:
            ax.plot(v, np.linspace(0, 1, v.size), color=color, label=label)
    ax.set_xscale("log")
    ax.set_xlabel("time lost per vehicle [s] (log scale)")
    ax.set_ylabel("share of vehicles")
    ax.set_title("Time lost to the zone(s) of a site, every vehicle of every site")
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _plot_worst(row: dict[str, Any], spec: Any, seed: int, drives: int, path: pathlib.Path) -> None:
    """Speed against distance on the worst site: its fastest approaches and a sample."""
    from rfbump.sim import engine
    from rfbump.sim.evaluate import prepare, survey_for
    from rfbump.sim.sites import draw_site

    site = draw_site(spec, seed, int(row["index"]))
    sc = prepare(site, int(row["vehicles"]))
    survey = survey_for(site, drives)
    ids = tuple(sorted(set(row["fastest_vehicles"]) | set(row["sample_vehicles"])))
    opts = engine.RunOptions(independent=True, only=ids, trace_ids=ids)
    ivu = engine.run(sc, opts, survey=survey)
    orc = engine.run(sc, engine.RunOptions(independent=True, only=ids, trace_ids=ids, oracle=True))
    plt = matplotlib_agg()
    fig, axes = plt.subplots(2, 1, figsize=(9.0, 7.5), sharex=True)
    fastest = set(row["fastest_vehicles"])
    for ax, cw in zip(axes, (1, -1), strict=True):
        zones = sorted(
            ((r.zone_start_m, r.zone_end_m) for r in sc.rsus if r.carriageway == cw),
            key=lambda z: z[0] * cw,
        )
        if not zones:
            continue
        ref = zones[0][0]
        for res, style in ((orc, dict(color="#27ae60", lw=0.8, alpha=0.7)), (ivu, None)):
            tr = res.traces
            if tr is None:
                continue
            rows = list(res.vehicle_ids if res.vehicle_ids is not None else ids)
            for vid in ids:
                sel = tr["vehicle"] == vid
                if not sel.any() or res.direction[rows.index(vid)] != cw:
                    continue
                d = (tr["x_m"][sel] - ref) * cw
                v = tr["speed_mps"][sel] * 3.6
                if style is not None:
                    ax.plot(d, v, **style)
                else:
                    hot = vid in fastest
                    ax.plot(d, v, color="#c0392b" if hot else "#34495e",
                            lw=1.3 if hot else 0.7, alpha=0.95 if hot else 0.6)  # fmt: skip
        for z0, z1 in zones:
            a, b = sorted(((z0 - ref) * cw, (z1 - ref) * cw))
            ax.axvspan(a, b, color="#f1c40f", alpha=0.35)
        ax.axhline(paper.BUMP_SPEED_MAX_KMH, color="k", lw=0.8, ls="--")
        ax.set_ylabel("speed [km/h]")
        ax.set_title(f"{'forward' if cw > 0 else 'reverse'} carriageway")
        ax.set_xlim(-1200, max((z1 - ref) * cw for _, z1 in zones) + 300)
    axes[-1].set_xlabel("distance past the first zone's start [m] (zones shaded)")
    fig.suptitle(
        f"{row['site']}: red the fastest approaches, dark a sample, green the oracle IVU",
        fontsize=11,
    )
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_evaluation(
    outcomes: Sequence[Any],
    summary: dict[str, Any],
    spec: Any,
    seed: int,
    approaches: int,
    drives: int,
    out: pathlib.Path,
) -> dict[str, pathlib.Path]:
    """Write every file of an evaluation into ``out`` (see the module docstring)."""
    from rfbump.report.simio import write_parquet
    from rfbump.sim.sites import draw_site

    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, pathlib.Path] = {}
    paths["rows"] = write_parquet(out / "rows.parquet", _rows_table(outcomes))
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    paths["crossings"] = out / "crossing_speed.png"
    _plot_crossings(outcomes, paths["crossings"])
    paths["time_lost"] = out / "time_lost.png"
    _plot_time_lost(outcomes, paths["time_lost"])
    by_index = {o.row["index"]: o.row for o in outcomes}
    worst = [by_index[w["index"]] for w in summary["worst"]]
    for w in worst[:WORST_WRITTEN]:
        write_site(
            draw_site(spec, seed, int(w["index"])), out / "sites", survey=True, drives=drives
        )
    if worst:
        paths["worst"] = out / "worst_site.png"
        _plot_worst(worst[0], spec, seed, drives, paths["worst"])
    doc = Document(f"rfbump evaluate: {summary['sites']} held-out sites, seed {seed}")
    doc.para(
        f"Sites drawn from `{spec.source}` with seed {seed}; each surveyed by {drives} drives "
        f"as it was commissioned, then driven as it is today (after drift) by enough "
        f"independent vehicles for about {approaches:,} approaches (a vehicle makes one per "
        "zone it is served by), and by the same vehicles with the oracle IVU, which knows where "
        "the zone is and brakes on the same plan. Safety counts take the highest speed inside "
        "each zone."
    )
    doc.heading("What a road authority asks first")
    doc.table(["figure", "value"], headline_rows(summary))
    doc.figure(paths["crossings"], "Highest speed inside a zone, site by site, against 12 km/h.")
    doc.figure(paths["time_lost"], "Time lost per vehicle: this IVU, the oracle, a physical bump.")
    if "worst" in paths:
        doc.figure(paths["worst"], f"Speed against distance on the worst site, {worst[0]['site']}.")
    doc.heading("The worst sites")
    doc.table(
        ["site", "over 12 km/h", "fastest [km/h]", "false brakings", "never released",
         "x oracle (p50)", "rerun"],
        [
            [w["site"], w["over_12kmh"], _f(w["max_zone_speed_kmh"]), w["false_brakings"],
             w["never_released"], _f(w["time_lost_vs_oracle_p50"], ".2f"), w.get("rerun", "")]
            for w in summary["worst"]
        ],
    )  # fmt: skip
    doc.heading("Every site")
    cols = ("site", "approaches", "over_12kmh", "max_zone_speed_kmh", "false_brakings",
            "never_released", "time_lost_p50_s", "oracle_time_lost_p50_s",
            "physical_bump_time_lost_p50_s", "held_before_zone_p95_m",
            "trait_pathloss", "trait_surface", "drift_tx_power_lost_db")  # fmt: skip
    doc.table(
        list(cols),
        [[_f(o.row.get(c), ".1f") if isinstance(o.row.get(c), float) else o.row.get(c)
          for c in cols] for o in outcomes],
    )  # fmt: skip
    md, page = doc.write(out, "report")
    paths["report"] = page
    paths["markdown"] = md
    return paths


def write_site(site: Any, out: pathlib.Path, *, survey: bool, drives: int = 3) -> dict[str, str]:
    """Write a drawn site: today's scenario, the surveyed one, and (``survey``) its survey.

    Today's scenario names the survey in ``[ivu] survey``, so that
    ``rfbump simulate --scenario-file <today>`` runs the IVU the evaluation ran.
    """
    from dataclasses import replace

    from rfbump.report.document import write_text_atomic
    from rfbump.sim.evaluate import survey_for
    from rfbump.sim.survey import survey_mapping
    from rfbump.sim.toml_out import dumps, scenario_toml

    out.mkdir(parents=True, exist_ok=True)
    name = site.name
    paths = {"today": str(out / f"{name}.toml"), "surveyed": str(out / f"{name}.surveyed.toml")}
    today = site.today
    if survey:
        sv = survey_for(site, drives)
        spath = out / f"{name}.survey.toml"
        write_text_atomic(
            spath,
            dumps(
                survey_mapping(sv),
                header=f"Site table of {name}: {drives} survey drives of the site as surveyed.",
            ),
        )
        paths["survey"] = str(spath)
        today = replace(today, ivu={**dict(today.ivu), "survey": spath.name})
    drift = ", ".join(f"{k} {v:.3g}" for k, v in site.drift.items())
    write_text_atomic(
        pathlib.Path(paths["today"]),
        scenario_toml(today, header=f"{today.description}.\nDrift since the survey: {drift}."),
    )
    write_text_atomic(
        pathlib.Path(paths["surveyed"]),
        scenario_toml(site.surveyed, header=f"{site.surveyed.description}."),
    )
    return paths
