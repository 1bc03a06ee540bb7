"""``rfbump demo``: the main job of ``make demo``.

1. the paper reproduced (``rfbump reproduce``) into ``OUT/reproduce/``;
2. the paper's scenario simulated (one car, 120 km/h, free space: the paper's
   road and channel, rfbump's improved IVU) into ``OUT/paper/``;
3. the same design on the realistic highway (both carriageways, 3GPP
   channel, mixed traffic, the default IVU) into ``OUT/highway/``;
4. ``OUT/report.html``: the two runs side by side, with links to each report.
"""

from __future__ import annotations

import pathlib
from typing import Annotated, Any

import typer

DEMO_HIGHWAY_VEHICLES = 240
DEMO_HIGHWAY_REPLICAS = 24

COMPARE = (
    ("served approaches", "served_approaches"),
    ("share at or below 12 km/h at the zone", "share_at_or_below_12kmh"),
    ("share at or below the zone speed", "share_at_or_below_zone_speed"),
    ("false brakings", "false_brakings"),
    ("never released", "never_released"),
    ("peak deceleration [m/s^2]", "max_decel_mps2"),
    ("collisions", "collisions"),
)


def _cell(summary: dict[str, Any], key: str) -> Any:
    from rfbump.simio import fmt_share

    v = summary.get(key)
    if key.startswith("share_"):
        return fmt_share(v)
    return "n/a" if v is None else v


def run_demo(out: pathlib.Path) -> pathlib.Path:
    """Run the whole demo into ``out``; return the index report's path."""
    from rfbump import scenarios
    from rfbump.cli.reproduce import run_reproduce
    from rfbump.cli.simulate import print_summary, run_scenario
    from rfbump.reporting import Document
    from rfbump.simio import write_run

    out.mkdir(parents=True, exist_ok=True)
    repro = run_reproduce(out / "reproduce", as_json=False)
    runs: list[tuple[str, dict[str, Any], pathlib.Path]] = []
    paper_sc = scenarios.load("paper")
    res, summary = run_scenario(paper_sc, trace=1)
    paths = write_run(res, summary, out / "paper")
    print_summary(summary, "the paper's scenario (one car, 120 km/h, rfbump's IVU)")
    runs.append(("paper", summary, paths["report"]))
    hw = scenarios.load("highway")
    hw = hw.with_overrides(vehicles=DEMO_HIGHWAY_VEHICLES)
    res, summary = run_scenario(hw, replicas=DEMO_HIGHWAY_REPLICAS, trace=60)
    paths = write_run(res, summary, out / "highway")
    print_summary(summary, "the realistic highway (both ways, 3GPP channel, mixed traffic)")
    runs.append(("highway", summary, paths["report"]))

    doc = Document("rfbump demo: the paper's design, then a realistic highway")
    doc.para(
        "The paper reproduced (its numbers, Fig. 5-7 and where it is wrong): "
        f"`{repro.relative_to(out) if repro.is_relative_to(out) else repro}`."
    )
    doc.para(
        "The paper's scenario: one car at 120 km/h toward one RSU 80 m before the zone, "
        "free-space propagation with the full 15 dBi toward the car, no noise, and "
        "rfbump's IVU (the paper's own -48 dBm trigger is kept as a reference estimator, "
        "scored on measured RSSI by `rfbump replay --estimator threshold`). The realistic "
        "highway: two lanes each way, one RSU per carriageway with the yagi's 20-degree "
        "pattern, the 3GPP TR 37.885 highway channel with shadowing, blockage and Rician "
        "fading, mixed traffic with car-following, and the default IVU (odometry-aided "
        "fit, calibrated for the site)."
    )
    doc.table(
        ("figure", "paper scenario", "realistic highway"),
        [(label, _cell(runs[0][1], k), _cell(runs[1][1], k)) for label, k in COMPARE]
        + [
            (
                "speed at the zone p50 / p95 [km/h]",
                *(
                    f"{s['speed_at_zone_kmh']['p50']:.1f} / {s['speed_at_zone_kmh']['p95']:.1f}"
                    if s["speed_at_zone_kmh"]["p50"] is not None
                    else "n/a"
                    for _, s, _ in runs
                ),
            )
        ],
    )
    for name, _, report in runs:
        doc.para(f"Full report of the {name} run: `{report.relative_to(out)}`.")
        for png in ("speed_vs_distance.png", "distributions.png"):
            p = report.parent / png
            if p.exists():
                doc.figure(p, f"{name}: {png.removesuffix('.png').replace('_', ' ')}")
    _, html = doc.write(out, "report")
    return html


def register(app: typer.Typer) -> None:
    """Add ``demo`` to the ``rfbump`` command."""

    @app.command("demo")
    def demo_cmd(
        out: Annotated[
            pathlib.Path, typer.Option("--out", help="Output directory.")
        ] = pathlib.Path("out/demo"),
    ) -> None:
        """Reproduce the paper, simulate its scenario and a realistic highway, write reports."""
        report = run_demo(out)
        print(f"open the report: {report.resolve()}")
