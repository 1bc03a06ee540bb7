"""``rfbump simulate``: one Monte Carlo run of a scenario, figures and reports."""

from __future__ import annotations

import json
import pathlib
from typing import Annotated, Any

import typer


def run_scenario(
    scenario: Any,
    *,
    replicas: int = 1,
    independent: bool = False,
    trace: int = 0,
    trace_ids: tuple[int, ...] = (),
    show_progress: bool = True,
) -> tuple[Any, dict[str, Any]]:
    """Run a scenario with a rich progress bar (on stderr); return (result, summary)."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from rfbump.sim import engine
    from rfbump.sim.metrics import summarize

    opts = engine.RunOptions(
        replicas=replicas, trace_vehicles=trace, trace_ids=trace_ids, independent=independent
    )
    if not show_progress:
        res = engine.run(scenario, opts)
        return res, summarize(res)
    console = Console(stderr=True)
    with Progress(
        TextColumn(f"simulating {scenario.name}"),
        BarColumn(),
        TextColumn("{task.percentage:>3.0f}% of max time"),
        TimeElapsedColumn(),
        console=console,
        transient=True,
    ) as progress:
        task = progress.add_task("run", total=1.0)
        res = engine.run(scenario, opts, progress=lambda f: progress.update(task, completed=f))
    return res, summarize(res)


def print_summary(summary: dict[str, Any], title: str) -> None:
    """Print the headline figures as a rich table."""
    from rich.console import Console
    from rich.table import Table

    from rfbump.report.simio import summary_rows

    table = Table(title=title)
    table.add_column("figure")
    table.add_column("value", justify="right")
    for label, value in summary_rows(summary):
        if isinstance(value, float):
            value = f"{value:.3g}"
        table.add_row(label, str(value))
    Console().print(table)


def register(app: typer.Typer) -> None:
    """Add ``simulate`` to the ``rfbump`` command."""

    @app.command("simulate")
    def simulate_cmd(
        scenario_file: Annotated[
            str,
            typer.Option(
                "--scenario-file", help="Scenario TOML file, or a shipped scenario's name."
            ),
        ] = "paper",
        speed_kmh: Annotated[
            float | None, typer.Option("--speed-kmh", help="Every vehicle's speed [km/h].")
        ] = None,
        channel: Annotated[
            str | None,
            typer.Option(
                "--channel",
                help="Path loss: free_space, log_distance, two_ray, dual_slope, 3gpp_highway.",
            ),
        ] = None,
        shadowing_db: Annotated[
            float | None, typer.Option("--shadowing-db", help="Shadowing sigma [dB].")
        ] = None,
        vehicles: Annotated[int | None, typer.Option("--vehicles", help="Vehicles.")] = None,
        seed: Annotated[int | None, typer.Option("--seed", help="Random seed.")] = None,
        positioning: Annotated[
            str | None,
            typer.Option(
                "--positioning",
                help="How the IVU places zones: rssi (the paper's), marker, gnss.",
            ),
        ] = None,
        replicas: Annotated[
            int, typer.Option("--replicas", help="Copies of the road stepped together.")
        ] = 1,
        independent: Annotated[
            bool,
            typer.Option("--independent", help="Every vehicle alone, all at once (no traffic)."),
        ] = False,
        trace: Annotated[
            int | None,
            typer.Option("--trace", help="Vehicles to trace tick by tick (default 40 with --out)."),
        ] = None,
        trace_vehicle: Annotated[
            list[int] | None,
            typer.Option(
                "--trace-vehicle",
                help="Also trace this vehicle (its number in events.parquet); repeatable.",
            ),
        ] = None,
        out: Annotated[
            pathlib.Path | None,
            typer.Option("--out", help="Write Parquet tables, PNG plots and report.html here."),
        ] = None,
        as_json: Annotated[bool, typer.Option("--json", help="Print the figures as JSON.")] = False,
        list_scenarios: Annotated[
            bool, typer.Option("--list-scenarios", help="Print the shipped scenarios and exit.")
        ] = False,
    ) -> None:
        """Simulate vehicles approaching RF speed bumps; print the safety figures."""
        from rfbump import scenarios
        from rfbump.sim.scenario import override

        if list_scenarios:
            for name in scenarios.names():
                print(name)
            return
        sc = scenarios.load(scenario_file)
        for key, value in (
            ("speed_kmh", speed_kmh),
            ("channel", channel),
            ("shadowing_db", shadowing_db),
            ("vehicles", vehicles),
            ("seed", seed),
            ("positioning", positioning),
        ):
            if value is not None:
                sc = override(sc, key, value)
        n_trace = trace if trace is not None else (40 if out is not None else 0)
        res, summary = run_scenario(
            sc,
            replicas=replicas,
            independent=independent,
            trace=n_trace,
            trace_ids=tuple(trace_vehicle or ()),
            show_progress=True,
        )
        if out is not None:
            from rfbump.report.simio import write_run

            paths = write_run(res, summary, out)
            summary["report"] = str(paths["report"])
        if as_json:
            print(json.dumps(summary, indent=2))
        else:
            print_summary(summary, f"rfbump simulate: {sc.name}")
            if out is not None:
                print(f"report: {summary['report']}")
