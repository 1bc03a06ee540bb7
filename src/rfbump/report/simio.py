"""Files of a simulation run: Parquet tables, PNG plots and the HTML report.

Not part of the pure core: this module writes files. The engine
(:mod:`rfbump.sim.engine`) and the metrics (:mod:`rfbump.sim.metrics`)
produce arrays and dicts; this turns them into what an engineer opens.
"""

from __future__ import annotations

import json
import math
import pathlib
from typing import Any

import numpy as np

from rfbump import paper
from rfbump.errors import BackendUnavailableError
from rfbump.report.document import Document, matplotlib_agg, write_text_atomic
from rfbump.sim.engine import EVENT_NAMES, SimResult
from rfbump.units import mps_to_kmh


def _pyarrow() -> Any:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as exc:  # pragma: no cover - the sim extra is installed in CI
        raise BackendUnavailableError(
            "Parquet output needs pyarrow: pip install 'rfbump[sim]'"
        ) from exc
    return pa, pq


def write_parquet(path: pathlib.Path, columns: dict[str, Any]) -> pathlib.Path:
    """Write a dict of equal-length arrays as one Parquet table (via a temp file)."""
    pa, pq = _pyarrow()
    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.table({k: np.asarray(v) for k, v in columns.items()})
    tmp = path.with_name(f".{path.name}.tmp")
    pq.write_table(table, tmp)
    tmp.replace(path)
    return path


def events_columns(result: SimResult) -> dict[str, Any]:
    """The events table: vehicle, time, position, event name, RSU id, value."""
    ev = result.events
    names = np.array(EVENT_NAMES, dtype=object)
    codes = ev["event"].astype(np.int64) if ev["event"].size else np.zeros(0, np.int64)
    return {
        "vehicle": ev["vehicle"].astype(np.int64),
        "time_s": ev["time_s"].astype(np.float64),
        "x_m": ev["x_m"].astype(np.float64),
        "event": names[codes].astype(str) if codes.size else np.zeros(0, dtype=str),
        "rsu_id": ev["rsu_id"].astype(np.int64),
        "value": ev["value"].astype(np.float64),
    }


def traces_columns(result: SimResult) -> dict[str, Any]:
    """Per-tick traces with the IVU state's name beside its code."""
    tr = dict(result.traces or {})
    if tr:
        names = np.array(
            [
                result.state_names.get(int(c), str(int(c)))
                for c in range(max(result.state_names) + 1)
            ]
        )
        tr["state_name"] = names[tr["state"].astype(np.int64)]
    return tr


# --- plots ---------------------------------------------------------------------------


def _target(result: SimResult, vid: int) -> int | None:
    served = np.flatnonzero(result.served[vid])
    return int(served[0]) if served.size else None


def plot_speed_vs_distance(result: SimResult, path: pathlib.Path, sample: int = 30) -> pathlib.Path:
    """Speed against distance to the zone's start for a sample of traced vehicles."""
    plt = matplotlib_agg()
    tr = result.traces or {}
    fig, ax = plt.subplots(figsize=(9, 5.2))
    shown = 0
    for vid in np.unique(tr.get("vehicle", np.zeros(0, np.int64)))[:sample]:
        r = _target(result, int(vid))
        if r is None or result.exempt[vid]:
            continue
        sel = tr["vehicle"] == vid
        zs = result.scenario.rsus[r].zone_start_m
        dist = (tr["x_m"][sel] - zs) * result.direction[vid]
        ax.plot(dist, mps_to_kmh(tr["speed_mps"][sel]), lw=1.0, alpha=0.75)
        shown += 1
    ax.axvspan(
        0,
        result.scenario.rsus[0].zone_length_m if result.scenario.rsus else 20,
        color="0.85",
        label="near-zero zone",
    )
    ax.axhline(paper.BUMP_SPEED_KMH, color="green", ls="--", lw=1, label="zone speed 6 km/h")
    ax.axhline(paper.BUMP_SPEED_MAX_KMH, color="red", ls="--", lw=1, label="ceiling 12 km/h")
    ax.set_xlim(-600, 200)
    ax.set_ylim(0, 130)
    ax.set_xlabel("distance past the start of the zone [m] (negative: before it)")
    ax.set_ylabel("speed [km/h]")
    ax.set_title(f"{result.scenario.name}: speed of {shown} served vehicles against distance")
    ax.legend(loc="lower left")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_rssi(result: SimResult, path: pathlib.Path, sample: int = 8) -> pathlib.Path:
    """RSSI against distance to the zone, the braking onset marked, for a few vehicles."""
    plt = matplotlib_agg()
    tr = result.traces or {}
    fig, ax = plt.subplots(figsize=(9, 5.2))
    shown = 0
    for vid in np.unique(tr.get("vehicle", np.zeros(0, np.int64))):
        r = _target(result, int(vid))
        if r is None or result.exempt[vid] or shown >= sample:
            continue
        sel = tr["vehicle"] == vid
        zs = result.scenario.rsus[r].zone_start_m
        dist = (tr["x_m"][sel] - zs) * result.direction[vid]
        (line,) = ax.plot(dist, tr["rssi_dbm"][sel], ".", ms=2.5, alpha=0.7)
        tx = result.trigger_m[vid, r]
        if np.isfinite(tx):
            d0 = (tx - zs) * result.direction[vid]
            ax.axvline(d0, color=line.get_color(), lw=1, ls=":")
        shown += 1
    ax.axhline(paper.REFERENCE_RSSI_DBM, color="k", ls="--", lw=1, label="paper's trigger -48 dBm")
    ax.axhline(
        result.scenario.channel.frame.sensitivity_dbm,
        color="0.5",
        ls="-.",
        lw=1,
        label="receiver sensitivity",
    )
    ax.set_xlim(-900, 200)
    ax.set_xlabel("distance past the start of the zone [m]")
    ax.set_ylabel("RSSI of received beacons [dBm]")
    ax.set_title(f"{result.scenario.name}: RSSI of {shown} vehicles (dotted: braking onset)")
    ax.legend(loc="upper left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_distributions(
    result: SimResult, summary: dict[str, Any], path: pathlib.Path
) -> pathlib.Path:
    """Histograms: speed at the zone's start, and trigger error."""
    plt = matplotlib_agg()
    served = result.served & ~result.exempt[:, None]
    v = mps_to_kmh(result.zone_speed_mps[served])
    v = v[np.isfinite(v)]
    te = result.trigger_error_m[served]
    te = te[np.isfinite(te)]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.6))
    if v.size:
        a1.hist(v, bins=np.arange(0, max(15.0, float(v.max()) + 2.0), 1.0), color="tab:blue")
    a1.axvline(paper.BUMP_SPEED_KMH, color="green", ls="--", lw=1, label="6 km/h")
    a1.axvline(paper.BUMP_SPEED_MAX_KMH, color="red", ls="--", lw=1, label="12 km/h")
    share = summary.get("share_at_or_below_12kmh")
    a1.set_title(f"speed at the zone ({v.size} approaches; {fmt_share(share)} at or below 12 km/h)")
    a1.set_xlabel("speed at the start of the zone [km/h]")
    a1.set_ylabel("approaches")
    a1.legend()
    if te.size:
        a2.hist(te, bins=40, color="tab:orange")
    a2.axvline(0, color="k", lw=1)
    a2.set_title("braking onset: margin left [m] (< 0: too late)")
    a2.set_xlabel("distance available minus distance needed at mu*g [m]")
    a2.set_ylabel("approaches")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


# --- everything ----------------------------------------------------------------------

SUMMARY_ROWS = (
    ("vehicles", "vehicles"),
    ("served_approaches", "served approaches"),
    ("share_at_or_below_12kmh", "share at or below 12 km/h at the zone"),
    ("share_at_or_below_zone_speed", "share at or below the zone speed"),
    ("false_brakings", "false brakings"),
    ("never_released", "never released"),
    ("max_decel_mps2", "peak deceleration [m/s^2]"),
    ("decel_limit_mps2", "tyre-road limit mu*g [m/s^2]"),
    ("collisions", "collisions"),
    ("late_triggers", "braking started too late"),
    ("early_zone_holds", "zone speed held > 50 m before the zone"),
)


def _fmt1(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.1f}"


def fmt_share(x: float | None) -> str:
    """A share as a percentage that never rounds a failure up to 100 % (floored, 2 decimals)."""
    if x is None:
        return "n/a"
    if x >= 1.0:
        return "100 %"
    return f"{math.floor(x * 10000.0) / 100.0:.2f} %"


def summary_rows(summary: dict[str, Any]) -> list[tuple[str, Any]]:
    """(label, value) rows for a table of the headline figures (shares as percentages)."""
    rows: list[tuple[str, Any]] = []
    for key, label in SUMMARY_ROWS:
        value = summary.get(key)
        rows.append((label, fmt_share(value) if key.startswith("share_") else value))
    for key, label in (
        ("speed_at_zone_kmh", "speed at the zone [km/h]"),
        ("trigger_error_m", "braking margin [m]"),
        ("ranging_error_m", "ranging error [m]"),
        ("time_lost_s", "time lost vs free flow [s]"),
        ("physical_bump_time_lost_s", "time lost to a physical bump [s]"),
    ):
        d = summary.get(key) or {}
        p50, p95 = d.get("p50"), d.get("p95")
        text = f"p50 {_fmt1(p50)}, p95 {_fmt1(p95)}"
        if "max" in d:
            text += f", max {_fmt1(d['max'])}"
        rows.append((label, text))
    return rows


def write_run(
    result: SimResult, summary: dict[str, Any], out_dir: pathlib.Path, traces: bool = True
) -> dict[str, pathlib.Path]:
    """Write summary.json, events.parquet, traces.parquet, the PNGs and report.html."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: dict[str, pathlib.Path] = {}
    paths["summary"] = out_dir / "summary.json"
    write_text_atomic(paths["summary"], json.dumps(summary, indent=2) + "\n")
    paths["events"] = write_parquet(out_dir / "events.parquet", events_columns(result))
    if traces and result.traces:
        paths["traces"] = write_parquet(out_dir / "traces.parquet", traces_columns(result))
    doc = Document(f"rfbump simulation: {result.scenario.name}")
    doc.para(result.scenario.description or result.scenario.name)
    sc = result.scenario
    doc.para(
        f"Seed {sc.seed}; {sc.vehicles} vehicles; channel `{sc.channel.pathloss.model}`, "
        f"shadowing {sc.channel.shadowing_db:g} dB, fading `{sc.channel.fading.model}`; "
        f"road friction {sc.friction:g}; IVU estimator `{sc.ivu.get('estimator', 'fit')}`."
    )
    doc.heading("Headline figures")
    doc.table(("figure", "value"), summary_rows(summary))
    if result.traces:
        paths["speed_png"] = plot_speed_vs_distance(result, out_dir / "speed_vs_distance.png")
        doc.figure(paths["speed_png"], "Speed against distance to the zone (sample of vehicles).")
        paths["rssi_png"] = plot_rssi(result, out_dir / "rssi.png")
        doc.figure(paths["rssi_png"], "RSSI of received beacons; dotted lines: braking onset.")
    paths["dist_png"] = plot_distributions(result, summary, out_dir / "distributions.png")
    doc.figure(paths["dist_png"], "Speed at the zone and braking margin over all approaches.")
    doc.heading("All figures (JSON)")
    doc.code(json.dumps(summary, indent=2))
    md, html_path = doc.write(out_dir, "report")
    paths["report_md"] = md
    paths["report"] = html_path
    return paths
