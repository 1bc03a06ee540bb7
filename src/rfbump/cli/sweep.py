"""``rfbump sweep SWEEP.toml``: many Monte Carlo runs on a process pool or a Dask cluster."""

from __future__ import annotations

import json
import math
import os
import pathlib
import tomllib
from collections.abc import Callable
from typing import Annotated, Any

import typer

from rfbump.errors import ScenarioError


def load_sweep(path: pathlib.Path) -> Any:
    """Read and validate a sweep file."""
    from rfbump.sim.sweep import parse_sweep

    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ScenarioError(f"cannot read: {exc.strerror}", file=str(path)) from exc
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"not valid TOML: {exc}", file=str(path)) from exc
    sweep = parse_sweep(data, source=str(path))
    # Validate every scenario and point before any work starts.
    from rfbump import scenarios
    from rfbump.sim.sweep import apply_point

    for name in sweep.scenarios:
        sc = scenarios.load(name)
        for point in sweep.points:
            apply_point(sc, dict(point), str(path))
    return sweep


def run_sweep(
    sweep: Any,
    *,
    workers: int,
    scheduler: str | None,
    on_row: Callable[[int, int], None] | None = None,
    rows_log: pathlib.Path | None = None,
) -> list[dict[str, Any]]:
    """Run every task; rows come back sorted by scenario, point and run.

    With ``rows_log``, each row is appended to that JSON-lines file as soon as
    its run finishes.
    """
    tasks = sweep.tasks()
    for t in tasks:
        t["source"] = sweep.source
    # Interleave scenarios and points, so that a sweep stopped early covers them all.
    tasks.sort(key=lambda t: (t["run"], t["point"], t["scenario"]))
    from rfbump.cli._tasks import run_tasks
    from rfbump.sim.sweep import run_task

    it = (
        row
        for _, row in run_tasks(
            run_task, [(t,) for t in tasks], workers=workers, scheduler=scheduler
        )
    )
    rows = []
    log = None
    if rows_log is not None:
        rows_log.parent.mkdir(parents=True, exist_ok=True)
        log = rows_log.open("a", encoding="utf-8")
    try:
        for i, row in enumerate(it, 1):
            rows.append(row)
            if log is not None:
                # One line per finished run, flushed: nothing is lost if the sweep stops.
                log.write(json.dumps(row) + "\n")
                log.flush()
            if on_row:
                on_row(i, len(tasks))
    finally:
        if log is not None:
            log.close()
    rows.sort(key=lambda r: (r["scenario"], r["point"], r["run"]))
    return rows


def write_sweep(
    sweep: Any, rows: list[dict[str, Any]], totals: dict[str, Any], out: pathlib.Path
) -> pathlib.Path:
    """Write sweep.parquet, summary.json, the plots and report.html; return the report."""
    import numpy as np

    from rfbump.report.document import Document, matplotlib_agg, write_text_atomic
    from rfbump.report.simio import fmt_share, write_parquet

    out.mkdir(parents=True, exist_ok=True)
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    cols = {k: [r.get(k) for r in rows] for k in keys}
    for k, vals in cols.items():
        if any(isinstance(v, float) for v in vals):
            cols[k] = [np.nan if v is None else v for v in vals]
    write_parquet(out / "sweep.parquet", cols)
    write_text_atomic(out / "summary.json", json.dumps(totals, indent=2) + "\n")
    doc = Document(f"rfbump sweep: {sweep.name}")
    doc.para(
        f"{len(rows)} runs over scenarios {', '.join(sweep.scenarios)}; axes: "
        f"{', '.join(sweep.axes) or 'none'}; {totals['zone_crossings']} served approaches."
    )
    doc.table(("figure", "value"), [(k, v) for k, v in totals.items() if k != "by_scenario"])
    per = totals.get("by_scenario") or {}
    if per:
        figs = [k for k in next(iter(per.values()))]
        doc.table(("figure", *per), [(k, *(per[n][k] for n in per)) for k in figs])
    plt = matplotlib_agg()
    speed_key = "param_speed_kmh"
    if any(speed_key in r for r in rows):
        est_key = "param_positioning"
        shadow_key = "param_shadowing_db"
        ests = sorted({str(r.get(est_key, "default")) for r in rows})
        fig, axes = plt.subplots(1, len(ests), figsize=(5.5 * len(ests), 4.6), squeeze=False)
        for ax, est in zip(axes[0], ests, strict=True):
            sub = [r for r in rows if str(r.get(est_key, "default")) == est]
            for sh in sorted({r.get(shadow_key, 0.0) for r in sub}):
                pts: dict[float, list[int]] = {}
                for r in sub:
                    if r.get(shadow_key, 0.0) != sh:
                        continue
                    acc = pts.setdefault(float(r[speed_key]), [0, 0])
                    acc[0] += int(r["at_or_below_12kmh"])
                    acc[1] += int(r["zone_crossings"])
                xs = sorted(pts)
                ys = [100.0 * pts[x][0] / pts[x][1] if pts[x][1] else np.nan for x in xs]
                ax.plot(xs, ys, "o-", label=f"shadowing {sh:g} dB")
            ax.set_title(f"positioning: {est}")
            ax.set_xlabel("initial speed [km/h]")
            ax.set_ylabel("approaches at or below 12 km/h at the zone [%]")
            ax.set_ylim(-2, 102)
            ax.legend(loc="best")
        fig.suptitle(f"{sweep.name}: share reaching the zone speed ceiling")
        fig.tight_layout()
        png = out / "share_vs_speed.png"
        fig.savefig(png)
        plt.close(fig)
        doc.figure(png, "Share of approaches at or below 12 km/h at the zone.")
    else:
        fig, ax = plt.subplots(figsize=(9, 4.6))
        labels: list[str] = []
        shares: list[float] = []
        texts: list[str] = []
        for sc, pi in sorted({(r["scenario"], r["point"]) for r in rows}):
            sub = [r for r in rows if r["scenario"] == sc and r["point"] == pi]
            c = sum(int(r["zone_crossings"]) for r in sub)
            ok = sum(int(r["at_or_below_12kmh"]) for r in sub)
            labels.append(f"{sc} #{pi}")
            shares.append(100.0 * ok / c if c else math.nan)
            texts.append(f"{fmt_share(ok / c)}\n{c - ok} over" if c else "n/a")
        bars = ax.bar(range(len(shares)), shares)
        # The shares of interest lie within a few percent of 100: print each
        # (floored, so that a failure never reads 100 %, with the count over
        # 12 km/h), and start the axis just below the lowest so the differences show.
        ax.bar_label(bars, labels=texts, padding=2)
        ax.set_xticks(range(len(shares)), labels, rotation=30, ha="right")
        finite = [v for v in shares if math.isfinite(v)]
        low = max(0.0, math.floor(min(finite) - 1.0)) if finite else 0.0
        ax.set_ylabel("approaches at or below 12 km/h [%]")
        ax.set_ylim(low, 100.5)
        ax.set_title(f"{sweep.name}: share at or below 12 km/h per scenario and point")
        fig.tight_layout()
        png = out / "share_per_point.png"
        fig.savefig(png)
        plt.close(fig)
        doc.figure(png, "Share of approaches at or below 12 km/h, per scenario and point.")
    _, html = doc.write(out, "report")
    return html


def register(app: typer.Typer) -> None:
    """Add ``sweep`` to the ``rfbump`` command."""

    @app.command("sweep")
    def sweep_cmd(
        sweep_file: Annotated[pathlib.Path, typer.Argument(help="Sweep TOML file.")],
        out: Annotated[
            pathlib.Path | None,
            typer.Option("--out", help="Write sweep.parquet, summary.json and report.html here."),
        ] = None,
        workers: Annotated[
            int, typer.Option("--workers", help="Local worker processes (default: CPU count).")
        ] = 0,
        scheduler: Annotated[
            str | None,
            typer.Option("--scheduler", help="Dask scheduler address, e.g. tcp://host:8786."),
        ] = None,
        as_json: Annotated[bool, typer.Option("--json", help="Print the totals as JSON.")] = False,
        positioning: Annotated[
            str | None,
            typer.Option(
                "--positioning",
                help="Every point with this positioning: rssi (the paper's), marker, gnss.",
            ),
        ] = None,
    ) -> None:
        """Run a grid or random sample of scenario parameters as many Monte Carlo runs."""
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
        )

        from rfbump.sim.sweep import totals as sweep_totals
        from rfbump.sim.sweep import with_positioning

        sweep = load_sweep(sweep_file)
        if positioning is not None:
            sweep = with_positioning(sweep, positioning)
        n_workers = workers or (os.cpu_count() or 1)
        with Progress(
            TextColumn(f"sweep {sweep.name}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=Console(stderr=True),
            transient=True,
        ) as progress:
            task = progress.add_task("runs", total=len(sweep.tasks()))
            rows = run_sweep(
                sweep,
                workers=n_workers,
                scheduler=scheduler,
                on_row=lambda i, n: progress.update(task, completed=i),
                rows_log=None if out is None else out / "rows.jsonl",
            )
        totals = sweep_totals(rows)
        if out is not None:
            totals["report"] = str(write_sweep(sweep, rows, totals, out))
        if as_json:
            print(json.dumps(totals, indent=2))
        else:
            from rfbump.cli.simulate import print_summary

            Console().print_json(json.dumps(totals))
            _ = print_summary
