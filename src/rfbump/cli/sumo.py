"""``rfbump sumo``: the SUMO co-simulation of no bump, a physical bump and the RF bump."""

from __future__ import annotations

import json
import pathlib
import shlex
import sys

import typer

ARM_CHOICES = ("none", "physical", "rf", "rf_school", "all")


def register(app: typer.Typer) -> None:
    """Add the ``sumo`` command."""

    @app.command("sumo")
    def sumo(
        scenario_file: pathlib.Path = typer.Option(
            ...,
            "--scenario-file",
            help="Scenario TOML or shipped name; [sumo] adds what only SUMO needs.",
        ),
        arm: str = typer.Option(
            "all", "--arm", help="none | physical | rf | rf_school | all (every arm)."
        ),
        out: pathlib.Path = typer.Option(
            pathlib.Path("out/sumo"), "--out", help="Directory for SUMO outputs and the report."
        ),
        seed: int | None = typer.Option(None, "--seed", help="Override the scenario's seed."),
        penetration: float | None = typer.Option(
            None, "--penetration", help="Override the share of vehicles with an IVU, in [0, 1]."
        ),
        net: pathlib.Path | None = typer.Option(
            None, "--net", help="Use this SUMO network instead of generating the road."
        ),
        routes: pathlib.Path | None = typer.Option(
            None, "--routes", help="SUMO route file for --net (vehicles and their routes)."
        ),
        rsu_edge: str | None = typer.Option(
            None, "--rsu-edge", help="With --net: the edge the RSU stands beside."
        ),
        rsu_pos: float = typer.Option(
            0.0, "--rsu-pos", help="With --net: RSU position along --rsu-edge [m]."
        ),
        as_json: bool = typer.Option(False, "--json", help="Print the metrics as JSON."),
    ) -> None:
        """Co-simulate the arms in SUMO (libsumo) on the same demand and seeds; write a report."""
        from rfbump.errors import ParameterError
        from rfbump.sumo.report import json_safe, markdown_table, served_groups, write_report
        from rfbump.sumo.runner import (
            ARMS,
            add_extra_travel_time,
            prepare,
            prepare_user_network,
            run_arm,
        )
        from rfbump.sumo.scenario import load_scenario

        if arm not in ARM_CHOICES:
            raise ParameterError("--arm", arm, " | ".join(ARM_CHOICES))
        scenario = load_scenario(scenario_file)
        if seed is not None:
            scenario = scenario.with_seed(seed)
        if penetration is not None:
            scenario = scenario.with_penetration(penetration)
        if net is None:
            if routes is not None or rsu_edge is not None:
                raise ParameterError("--routes/--rsu-edge", "given", "only together with --net")
            arms: tuple[str, ...] = ARMS if arm == "all" else (arm,)
            prep = prepare(scenario, out)
        else:
            if routes is None or rsu_edge is None:
                raise ParameterError("--net", str(net), "together with --routes and --rsu-edge")
            arms = tuple(a for a in ARMS if a != "physical") if arm == "all" else (arm,)
            prep = prepare_user_network(scenario, out, net, routes, rsu_edge, rsu_pos)
        results = {}
        for a in arms:
            if not as_json:
                print(f"running arm {a} ...", file=sys.stderr)
            results[a] = run_arm(prep, a)
        add_extra_travel_time(results)
        command = "rfbump " + " ".join(shlex.quote(x) for x in sys.argv[1:] if x)
        paths = write_report(prep, results, out, command)
        if as_json:
            payload = {a: r.metrics for a, r in results.items()}
            print(json.dumps(json_safe({"arms": payload}), indent=2))
        else:
            print(markdown_table(results, served_groups(prep)))
            print(f"report: {paths[1]}")
