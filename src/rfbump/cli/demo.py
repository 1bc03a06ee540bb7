"""``rfbump demo``: the main job of ``make demo``.

1. the paper reproduced (``rfbump reproduce``) into ``OUT/reproduce/``;
2. the paper's scenario simulated (one car, 120 km/h, free space) into
   ``OUT/paper/``;
3. the realistic highway (both carriageways, 3GPP channel, mixed traffic)
   once per way the IVU places its zones, into ``OUT/highway-<mode>/``:
   ``marker`` (a marker 210 m before each zone), ``gnss`` (a consumer
   receiver) and ``rssi`` (the paper's GPS-free mode), and once with the
   oracle IVU (exactly where the zone is, the same braking plan);
4. ``OUT/report.html``: the modes side by side, leading with what a driver
   and a road authority ask first: the speed at the zone, the time lost
   against a physical bump and against the oracle, and how far before the
   zone the zone speed was first held.
"""

from __future__ import annotations

import pathlib
from typing import Annotated, Any

import typer

DEMO_HIGHWAY_VEHICLES = 400
MODES = ("marker", "gnss", "rssi")
MODE_LABEL = {
    "marker": "marker",
    "gnss": "GNSS",
    "rssi": "RSSI only (paper)",
}


def _f(v: Any, fmt: str = ".1f") -> str:
    return "n/a" if v is None else format(v, fmt)


def _rows(name: str, row: dict[str, Any]) -> tuple[str, ...]:
    """One mode's line of the headline table (from :func:`rfbump.sim.evaluate.site_metrics`)."""
    share = row["share_at_or_below_12kmh"]
    return (
        name,
        "n/a" if share is None else f"{100 * share:.2f} %",
        str(row["over_12kmh"]),
        _f(row["max_zone_speed_kmh"]),
        f"{_f(row['time_lost_p50_s'])}/{_f(row['time_lost_p95_s'])}",
        _f(row["physical_bump_time_lost_p50_s"]),
        _f(row["oracle_time_lost_p50_s"]),
        f"{_f(row['held_before_zone_p50_m'])}/{_f(row['held_before_zone_p95_m'])}",
        str(row["false_brakings"]),
        str(row["never_released"]),
    )


HEADER = (
    "zones placed by",
    "<= 12 km/h",
    "> 12 km/h",
    "fastest in zone, km/h",
    "time lost p50/p95, s",
    "physical bump p50, s",
    "oracle IVU p50, s",
    "zone speed held before zone p50/p95, m",
    "false brakings",
    "never released",
)


def run_demo(out: pathlib.Path, modes: tuple[str, ...] = MODES) -> pathlib.Path:
    """Run the whole demo into ``out`` (the highway in ``modes``); return the report's path."""
    from rich.console import Console
    from rich.table import Table

    from rfbump import scenarios
    from rfbump.cli.reproduce import run_reproduce
    from rfbump.cli.simulate import print_summary, run_scenario
    from rfbump.report.document import Document
    from rfbump.report.simio import write_run
    from rfbump.sim import engine
    from rfbump.sim.evaluate import site_metrics
    from rfbump.sim.metrics import summarize

    out.mkdir(parents=True, exist_ok=True)
    repro = run_reproduce(out / "reproduce", as_json=False)
    paper_sc = scenarios.load("paper")
    res, summary = run_scenario(paper_sc, trace=1)
    paper_report = write_run(res, summary, out / "paper")["report"]
    print_summary(summary, "the paper's scenario (one car, 120 km/h, free space)")

    hw = scenarios.load("highway").with_overrides(vehicles=DEMO_HIGHWAY_VEHICLES)
    # Each vehicle alone on the road: the IVU's own cost (traffic adds the
    # queue that any 6 km/h zone, bump or beacon, builds at 700 vehicles/h).
    oracle = engine.run(hw, engine.RunOptions(oracle=True, independent=True))
    lines = []
    reports = []
    for mode in modes:
        sc = hw.with_overrides(positioning=mode)
        res, summary = run_scenario(sc, independent=True, trace=60)
        reports.append((mode, write_run(res, summary, out / f"highway-{mode}")["report"]))
        lines.append(_rows(MODE_LABEL[mode], site_metrics(res, oracle).row))
    write_run(oracle, summarize(oracle), out / "highway-oracle", traces=False)

    title = f"the realistic highway: {DEMO_HIGHWAY_VEHICLES} vehicles, each alone on the road"
    table = Table(title=title)
    table.add_column("figure")
    for line in lines:
        table.add_column(line[0], justify="right")
    for j, h in enumerate(HEADER[1:], start=1):
        table.add_row(h, *(line[j] for line in lines))
    Console().print(table)

    doc = Document("rfbump demo: the paper's design, then a realistic highway")
    doc.para(
        "The paper reproduced (its numbers, Fig. 5-7 and where it is wrong): "
        f"`{repro.relative_to(out) if repro.is_relative_to(out) else repro}`. "
        f"The paper's own scenario, one car at 120 km/h: `{paper_report.relative_to(out)}`."
    )
    doc.para(
        "The realistic highway: two lanes each way, one RSU per carriageway with the "
        "yagi's 20-degree pattern, the 3GPP TR 37.885 highway channel with shadowing, "
        "blockage and Rician fading, a mixed fleet, each vehicle driven alone (traffic adds "
        "the queue any 6 km/h zone builds, bump or beacon). The IVU is the same "
        "in every row (one belief per RSU, one safety envelope); only what places the "
        "zone differs. The oracle IVU knows exactly where the zone is and brakes on the "
        "same plan: no IVU can lose less time. A physical bump costs the time of slowing "
        "to 6 km/h over it and back. Time lost is against the vehicle's free run."
    )
    doc.table(HEADER, lines)
    for mode, report in reports:
        doc.para(f"Full report, {MODE_LABEL[mode]}: `{report.relative_to(out)}`.")
        p = report.parent / "speed_vs_distance.png"
        if p.exists():
            doc.figure(p, f"{MODE_LABEL[mode]}: speed against distance")
    _, html = doc.write(out, "report")
    return html


def register(app: typer.Typer) -> None:
    """Add ``demo`` to the ``rfbump`` command."""

    @app.command("demo")
    def demo_cmd(
        out: Annotated[
            pathlib.Path, typer.Option("--out", help="Output directory.")
        ] = pathlib.Path("out/demo"),
        positioning: Annotated[
            str | None,
            typer.Option(
                "--positioning",
                help="Run the highway in this mode only: rssi (the paper's), marker, gnss.",
            ),
        ] = None,
    ) -> None:
        """Reproduce the paper, simulate its scenario and a realistic highway, write reports."""
        from rfbump.errors import ParameterError

        if positioning is not None and positioning not in MODES:
            raise ParameterError("--positioning", positioning, ", ".join(MODES))
        report = run_demo(out, MODES if positioning is None else (positioning,))
        print(f"open the report: {report.resolve()}")
