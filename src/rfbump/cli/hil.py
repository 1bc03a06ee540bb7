"""``rfbump hil``: real RSU and IVU agents with an emulated radio channel and vehicle."""

from __future__ import annotations

import json
import pathlib
from typing import Annotated, Any

import typer


def _bursts(values: list[str]) -> tuple[tuple[float, float], ...]:
    from rfbump.errors import ParameterError

    out = []
    for v in values:
        try:
            a, _, d = v.partition(":")
            out.append((float(a), float(d)))
        except ValueError:
            raise ParameterError(
                "--drop-burst", v, "START:DURATION in seconds, e.g. 3:1.5"
            ) from None
    return tuple(out)


def hil(
    scenario_file: Annotated[
        str, typer.Option("--scenario-file", help="Scenario TOML file, or a shipped name.")
    ],
    as_json: Annotated[bool, typer.Option("--json", help="Print the metrics as JSON.")] = False,
    start_before_rsu: Annotated[
        float | None,
        typer.Option(
            help="Start the vehicle this far before the RSU [m] (default: the road's start)."
        ),
    ] = None,
    max_time: Annotated[float | None, typer.Option(help="Stop after this long [s].")] = None,
    drop_burst: Annotated[
        list[str] | None, typer.Option(help="Drop every frame for START:DURATION [s] (repeatable).")
    ] = None,
    flood_factor: Annotated[
        float, typer.Option(help="Inject forged frames at this many times the beacon rate.")
    ] = 0.0,
    replay_at: Annotated[
        float | None, typer.Option(help="At this time [s], replay every frame recorded so far.")
    ] = None,
    restart_rsu_at: Annotated[
        float | None, typer.Option(help="kill -9 the RSU agent at [s], restart it.")
    ] = None,
    restart_ivu_at: Annotated[
        float | None, typer.Option(help="kill -9 the IVU agent at [s], restart it.")
    ] = None,
    restart_ivu_below: Annotated[
        float | None,
        typer.Option(help="kill -9 the IVU agent once the limit falls below this [km/h]."),
    ] = None,
    restart_gap: Annotated[float, typer.Option(help="Seconds between kill and restart.")] = 1.0,
    ivu_params: Annotated[
        str,
        typer.Option(
            help="IVU parameters: 'scenario' (the simulator's: site survey, [ivu] table)"
            " or 'default' (the controller's, generic site model)."
        ),
    ] = "scenario",
    positioning: Annotated[
        str | None,
        typer.Option(
            help="How the IVU places zones: rssi, marker, gnss (default: the scenario's)."
        ),
    ] = None,
    gnss: Annotated[
        bool | None,
        typer.Option(
            "--gnss/--no-gnss",
            help="Feed the IVU's GNSS through a real gpsd (default: with positioning gnss).",
        ),
    ] = None,
    ivu_tick: Annotated[
        float | None,
        typer.Option(help="The IVU agent's tick [s] (default: the scenario's dt_s)."),
    ] = None,
    compare: Annotated[
        bool,
        typer.Option(
            "--compare",
            help="Also run `rfbump simulate` on the same scenario and compare the figures.",
        ),
    ] = False,
    keep: Annotated[
        pathlib.Path | None,
        typer.Option(help="Keep keys, configs, logs and trace.npz in this directory."),
    ] = None,
) -> None:
    """Run the hardware-in-the-loop rig: real agents, emulated channel and vehicle, in real time."""
    from rfbump.hil import Faults, run_hil
    from rfbump.hil.compare import compare as compare_figures
    from rfbump.hil.compare import simulate_same

    faults = Faults(
        drop_bursts=_bursts(drop_burst or []),
        flood_factor=flood_factor,
        replay_at_s=replay_at,
        restart_rsu_at_s=restart_rsu_at,
        restart_ivu_at_s=restart_ivu_at,
        restart_ivu_below_kmh=restart_ivu_below,
        restart_gap_s=restart_gap,
    )
    result = run_hil(
        scenario_file,
        start_before_rsu_m=start_before_rsu,
        faults=faults,
        keep=str(keep) if keep else None,
        max_time_s=max_time,
        ivu_params=ivu_params,
        positioning=positioning,
        gnss=gnss,
        ivu_tick_s=ivu_tick,
    )
    if compare:
        from rfbump import scenarios
        from rfbump.hil import hil_site

        sim = simulate_same(hil_site(scenarios.load(scenario_file), positioning))
        result["comparison"] = {
            **compare_figures(result, sim),
            "comparable": start_before_rsu is None,
            "simulator": sim,
        }
    if as_json:
        typer.echo(json.dumps(result, indent=2))
        return
    typer.echo(_text(result))


def _text(result: dict[str, Any]) -> str:
    """The run's figures as text (and the comparison, if any)."""
    from rfbump.hil.compare import comparison_text

    h = result["hil"]

    def stat(key: str, name: str, unit: str) -> str:
        v = result[key][name]
        return "-" if v is None else f"{v:.2f} {unit}"

    rig = h["rig"]
    lines = [
        f"HIL run of {result['scenario']!r} ({h['positioning']}"
        f"{', GNSS via gpsd' if h['gnss'] else ''}): {h['duration_s']:.1f} s real time",
        f"  speed at zone start: {stat('speed_at_zone_kmh', 'p50', 'km/h')}"
        f" (max in zone {stat('max_speed_in_zone_kmh', 'max', 'km/h')})",
        f"  zone speed first held {stat('ivu_zone_start_error_m', 'p50', 'm')} before the zone;"
        f" time lost {stat('time_lost_s', 'p50', 's')}",
        f"  released: {'no' if result['never_released'] else 'yes'};"
        f" false brakings: {result['false_brakings']};"
        f" max decel {result['max_decel_mps2']:.2f} m/s^2",
        f"  frames: {rig['frames_from_rsu']} from RSU, {rig['forwarded']} forwarded,"
        f" {rig['lost_channel']} lost in the channel, {rig['undecoded']} undecoded,"
        f" {rig['dropped_burst']} dropped (bursts), {rig['forged_sent']} forged,"
        f" {rig['replayed_sent']} replayed; marker frames {rig['marker_forwarded']} forwarded",
        "  IVU: " + ", ".join(f"{k} {v}" for k, v in sorted(h["ivu_frames"].items())),
    ]
    cmp = result.get("comparison")
    if cmp is not None:
        lines.append("compared with `rfbump simulate` (same scenario, seed, positioning):")
        if not cmp["comparable"]:
            lines.append("  (not comparable: the rig started mid-road, the simulator at its start)")
        lines.append(comparison_text(cmp))
    return "\n".join(lines)


def register(app: typer.Typer) -> None:
    """Add the ``hil`` command."""
    app.command("hil")(hil)
