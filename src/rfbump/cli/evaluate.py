"""``rfbump evaluate``: the IVU on sites nobody tuned on, one million approaches at a time."""

from __future__ import annotations

import pathlib
import shlex
from typing import Annotated, Any

import typer

from rfbump.cli._common import check_range, print_json


def rerun_command(
    row: dict[str, Any],
    spec: pathlib.Path | None,
    out: str,
    positioning: str | None = None,
) -> str:
    """The commands that rerun one site of an evaluation (write it, then simulate it)."""
    spec_arg = f"{shlex.quote(str(spec))} " if spec is not None else ""
    if positioning is not None:
        spec_arg += f"--positioning {positioning} "
    sites_dir = f"{out}/sites"
    name = row["site"]
    return (
        f"rfbump sites {spec_arg}--seed {row['seed']} --first {row['index']} --sites 1 "
        f"--survey --out {sites_dir} && rfbump simulate --scenario-file "
        f"{sites_dir}/{name}.toml --vehicles {row['vehicles']} --independent"
    )


def register(app: typer.Typer) -> None:
    """Add ``evaluate`` to the ``rfbump`` command."""

    @app.command("evaluate")
    def evaluate_cmd(
        spec: Annotated[
            pathlib.Path | None,
            typer.Argument(help="Site spec (sites.toml); default: the shipped one."),
        ] = None,
        sites: Annotated[int, typer.Option("--sites", help="Sites to draw.")] = 20,
        approaches: Annotated[
            int,
            typer.Option(
                "--approaches",
                help="Approaches per site, about (a vehicle makes one per zone it is "
                "served by; both carriageways).",
            ),
        ] = 500,
        seed: Annotated[int, typer.Option("--seed", help="Seed that chooses the sites.")] = 1,
        first: Annotated[int, typer.Option("--first", help="Index of the first site.")] = 0,
        workers: Annotated[int, typer.Option("--workers", help="Local processes.")] = 1,
        scheduler: Annotated[
            str | None, typer.Option("--scheduler", help="Dask scheduler address.")
        ] = None,
        survey_drives: Annotated[
            int, typer.Option("--survey-drives", help="Survey drives per site.")
        ] = 3,
        out: Annotated[
            pathlib.Path | None,
            typer.Option("--out", help="Write rows.parquet, report.html and plots here."),
        ] = None,
        as_json: Annotated[bool, typer.Option("--json", help="Print the figures as JSON.")] = False,
        positioning: Annotated[
            str | None,
            typer.Option(
                "--positioning",
                help="How the IVUs place zones: rssi (the paper's), marker, gnss; "
                "default: the spec's.",
            ),
        ] = None,
    ) -> None:
        """Survey, then drive, each drawn site: safety, time lost against a bump and an oracle."""
        from rfbump.sim.evaluate import pooled, spec_mapping
        from rfbump.sim.sites import load_site_spec, with_positioning

        check_range("--sites", sites, 1, 100_000, low_open=False)
        check_range("--approaches", approaches, 1, 10_000_000, low_open=False)
        check_range("--seed", seed, 0, 2**63 - 1, low_open=False)
        check_range("--first", first, 0, 1e9, low_open=False)
        check_range("--workers", workers, 1, 1024, low_open=False)
        check_range("--survey-drives", survey_drives, 1, 50, low_open=False)
        if out is not None and out.exists() and not out.is_dir():
            from rfbump.errors import ParameterError

            raise ParameterError("--out", str(out), "a directory (this is a file)")
        sp = with_positioning(load_site_spec(spec), positioning)
        data = spec_mapping(sp)
        tasks = [
            (data, seed, i, approaches, survey_drives, None, sp.source)
            for i in range(first, first + sites)
        ]
        outcomes = _run(tasks, workers, scheduler, out)
        outcomes.sort(key=lambda o: o.row["index"])
        summary = pooled(outcomes)
        summary["seed"] = seed
        summary["spec"] = sp.source
        summary["positioning"] = sp.positioning
        out_s = str(out) if out is not None else "out/eval"
        for w in summary["worst"]:
            w["rerun"] = rerun_command({**w, "seed": seed}, spec, out_s, positioning)
        if out is not None:
            from rfbump.report.evaluation import write_evaluation

            paths = write_evaluation(outcomes, summary, sp, seed, approaches, survey_drives, out)
            summary["report"] = str(paths["report"])
        if as_json:
            print_json(summary)
            return
        _print(summary, sites, approaches, seed)

    def _print(summary: dict[str, Any], sites: int, approaches: int, seed: int) -> None:
        from rich.console import Console
        from rich.table import Table

        from rfbump.report.evaluation import headline_rows

        console = Console()
        table = Table(
            title=f"rfbump evaluate: {sites} sites x ~{approaches} approaches, seed {seed}, "
            f"positioning {summary.get('positioning', 'rssi')}"
        )
        table.add_column("figure")
        table.add_column("value", justify="right")
        for label, value in headline_rows(summary):
            table.add_row(label, value)
        console.print(table)
        worst = Table(title="worst sites")
        for col in ("site", "over 12 km/h", "fastest [km/h]", "false/unreleased", "x oracle"):
            worst.add_column(col, justify="right")
        for w in summary["worst"][:5]:
            ratio = w["time_lost_vs_oracle_p50"]
            worst.add_row(
                w["site"],
                str(w["over_12kmh"]),
                f"{w['max_zone_speed_kmh']:.1f}" if w["max_zone_speed_kmh"] is not None else "-",
                f"{w['false_brakings']}/{w['never_released']}",
                f"{ratio:.2f}" if ratio is not None else "-",
            )
        console.print(worst)
        if summary["worst"]:
            console.print("rerun the worst:", summary["worst"][0]["rerun"], soft_wrap=True)
        if "report" in summary:
            print(f"report: {summary['report']}")


def _run(
    tasks: list[tuple[Any, ...]], workers: int, scheduler: str | None, out: pathlib.Path | None
) -> list[Any]:
    """Run the site tasks with a progress bar; each finished row goes to ``out/rows.jsonl``."""
    import json

    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from rfbump.cli._tasks import run_tasks
    from rfbump.sim.evaluate import evaluate_site

    log = None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        log = (out / "rows.jsonl").open("w", encoding="utf-8")
    outcomes = []
    try:
        with Progress(
            TextColumn("evaluating"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=Console(stderr=True),
            transient=True,
        ) as progress:
            bar = progress.add_task("sites", total=len(tasks))
            for _, outcome in run_tasks(evaluate_site, tasks, workers=workers, scheduler=scheduler):
                outcomes.append(outcome)
                if log is not None:
                    log.write(json.dumps(outcome.row) + "\n")
                    log.flush()
                progress.advance(bar)
    finally:
        if log is not None:
            log.close()
    return outcomes
