"""Sweeps: a grid or a random sample of scenario parameters, as many Monte Carlo runs.

A sweep file (TOML)::

    name = "speed-shadowing"
    scenarios = ["highway"]          # shipped names or paths
    runs = 2                         # Monte Carlo runs (seeds) per point
    vehicles = 200                   # per run (default: the scenario's)
    replicas = 10                    # road copies stepped together
    independent = false              # true: every vehicle alone, all at once
    mode = "grid"                    # or "random" with `samples`
    samples = 20
    seed = 1                         # seeds of the runs derive from it
    [grid]                           # mode = "grid": lists of values
    speed_kmh = [60, 90, 120]
    shadowing_db = [0, 3, 6]
    positioning = ["rssi", "gnss"]
    [random]                         # mode = "random": [low, high] or a list
    speed_kmh = [40, 120]

Parameters are the keys of :func:`rfbump.sim.scenario.override`. This module
expands the sweep into tasks and turns one task into one row of figures; the
CLI runs the tasks on a process pool or a Dask cluster.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rfbump.errors import ParameterError, ScenarioError
from rfbump.sim.scenario import OVERRIDE_KEYS, Scenario, override

ROW_KEYS = (
    "vehicles",
    "served_approaches",
    "zone_crossings",
    "at_or_below_zone_speed",
    "at_or_below_12kmh",
    "over_12kmh",
    "false_brakings",
    "never_released",
    "max_decel_mps2",
    "decel_limit_mps2",
    "collisions",
    "late_triggers",
    "vehicle_rsu_steps",
)


@dataclass(frozen=True)
class Sweep:
    """A validated sweep (see the module docstring)."""

    name: str
    scenarios: tuple[str, ...]
    points: tuple[tuple[tuple[str, Any], ...], ...]
    runs: int = 1
    vehicles: int | None = None
    replicas: int = 1
    independent: bool = False
    seed: int = 1
    source: str = "<sweep>"
    axes: tuple[str, ...] = field(default=())

    def tasks(self) -> list[dict[str, Any]]:
        """One task per (scenario, point, run), each with its own seed.

        Ordered run by run (every scenario and point of run 0, then of run 1,
        ...), so that a sweep cut short has run every scenario about equally
        often; the seed of a (scenario, point, run) does not depend on the order.
        """
        out = []
        ss = np.random.SeedSequence(self.seed)
        n_pts = len(self.points)
        n = len(self.scenarios) * n_pts * self.runs
        seeds = ss.generate_state(n, dtype=np.uint32)
        for run in range(self.runs):
            for si, sc in enumerate(self.scenarios):
                for pi, point in enumerate(self.points):
                    i = (si * n_pts + pi) * self.runs + run
                    out.append(
                        {
                            "scenario": sc,
                            "point": pi,
                            "run": run,
                            "params": dict(point),
                            "seed": int(seeds[i]),
                            "vehicles": self.vehicles,
                            "replicas": self.replicas,
                            "independent": self.independent,
                        }
                    )
        return out


def _check_param(key: str, source: str) -> None:
    if key not in OVERRIDE_KEYS and not key.startswith("ivu."):
        raise ScenarioError(
            f"unknown parameter; allowed: {', '.join(OVERRIDE_KEYS)}", file=source, key=key
        )


def parse_sweep(data: Mapping[str, Any], source: str = "<sweep>") -> Sweep:
    """Validate a sweep mapping (a parsed TOML file)."""
    allowed = {
        "name",
        "scenarios",
        "runs",
        "vehicles",
        "replicas",
        "independent",
        "mode",
        "samples",
        "seed",
        "grid",
        "random",
    }
    for k in data:
        if k not in allowed:
            raise ScenarioError(
                f"unknown key; allowed: {', '.join(sorted(allowed))}", file=source, key=k
            )
    scen = data.get("scenarios", ["paper"])
    if isinstance(scen, str):
        scen = [scen]
    if not isinstance(scen, list) or not scen or not all(isinstance(s, str) for s in scen):
        raise ScenarioError(
            "expected a list of scenario names or paths", file=source, key="scenarios"
        )

    def _int(key: str, default: int, lo: int, hi: int) -> int:
        v = data.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or not (lo <= v <= hi):
            raise ScenarioError(
                f"{v!r} is out of range: allowed integers [{lo}, {hi}]", file=source, key=key
            )
        return v

    runs = _int("runs", 1, 1, 100_000)
    replicas = _int("replicas", 1, 1, 100_000)
    seed = _int("seed", 1, 0, 2**32 - 1)
    vehicles = data.get("vehicles")
    if vehicles is not None:
        vehicles = _int("vehicles", 1, 1, 10_000_000)
    independent = data.get("independent", False)
    if not isinstance(independent, bool):
        raise ScenarioError("expected true or false", file=source, key="independent")
    mode = data.get("mode", "grid")
    if mode not in ("grid", "random"):
        raise ScenarioError(
            f"{mode!r} is not allowed; allowed: grid, random", file=source, key="mode"
        )
    points: list[tuple[tuple[str, Any], ...]]
    if mode == "grid":
        grid = data.get("grid", {})
        if not isinstance(grid, Mapping):
            raise ScenarioError("expected a table", file=source, key="grid")
        axes = []
        for k, vals in grid.items():
            _check_param(k, source)
            if not isinstance(vals, list) or not vals:
                raise ScenarioError(
                    "expected a non-empty list of values", file=source, key=f"grid.{k}"
                )
            axes.append((k, vals))
        names = tuple(k for k, _ in axes)
        points = [
            tuple(zip(names, combo, strict=True))
            for combo in itertools.product(*(v for _, v in axes))
        ] or [()]
    else:
        rnd = data.get("random", {})
        if not isinstance(rnd, Mapping):
            raise ScenarioError("expected a table", file=source, key="random")
        samples = _int("samples", 10, 1, 1_000_000)
        rng = np.random.default_rng(seed)
        names = tuple(rnd)
        cols = []
        for k, spec in rnd.items():
            _check_param(k, source)
            if (
                isinstance(spec, list)
                and len(spec) == 2
                and all(isinstance(x, int | float) and not isinstance(x, bool) for x in spec)
            ):
                cols.append([float(x) for x in rng.uniform(spec[0], spec[1], samples)])
            elif isinstance(spec, list) and spec:
                cols.append([spec[int(i)] for i in rng.integers(0, len(spec), samples)])
            else:
                raise ScenarioError(
                    "expected [low, high] or a list of choices", file=source, key=f"random.{k}"
                )
        points = [tuple(zip(names, vals, strict=True)) for vals in zip(*cols, strict=True)] or [()]
    name = data.get("name", "sweep")
    if not isinstance(name, str):
        raise ScenarioError("expected a string", file=source, key="name")
    return Sweep(
        name=name,
        scenarios=tuple(scen),
        points=tuple(points),
        runs=runs,
        vehicles=vehicles,
        replicas=replicas,
        independent=independent,
        seed=seed,
        source=source,
        axes=names,
    )


def apply_point(scenario: Scenario, params: Mapping[str, Any], source: str) -> Scenario:
    """The scenario with a sweep point's parameters applied (errors name the sweep file)."""
    sc = scenario
    for k, v in params.items():
        try:
            sc = override(sc, k, v)
        except ParameterError as exc:
            raise ScenarioError(
                f"{exc.value!r} is out of range: allowed {exc.allowed}", file=source, key=k
            ) from exc
    return sc


def row_from_summary(task: Mapping[str, Any], summary: Mapping[str, Any]) -> dict[str, Any]:
    """One flat table row: the task's parameters and the run's figures (counts kept raw)."""
    row: dict[str, Any] = {
        "scenario": summary["scenario"],
        "point": task["point"],
        "run": task["run"],
        "seed": task["seed"],
    }
    for k, v in task["params"].items():
        row[f"param_{k.replace('.', '_')}"] = v
    crossings = summary["zone_crossings"]
    share = summary["share_at_or_below_12kmh"]
    zshare = summary["share_at_or_below_zone_speed"]
    row["vehicles"] = summary["vehicles"]
    row["served_approaches"] = summary["served_approaches"]
    row["zone_crossings"] = crossings
    row["at_or_below_12kmh"] = round(share * crossings) if share is not None else 0
    row["at_or_below_zone_speed"] = round(zshare * crossings) if zshare is not None else 0
    row["over_12kmh"] = summary["over_12kmh"]
    row["false_brakings"] = summary["false_brakings"]
    row["never_released"] = summary["never_released"]
    row["max_decel_mps2"] = summary["max_decel_mps2"]
    row["decel_limit_mps2"] = summary["decel_limit_mps2"]
    row["collisions"] = summary["collisions"]
    row["late_triggers"] = summary["late_triggers"]
    row["early_zone_holds"] = summary["early_zone_holds"]
    row["vehicle_rsu_steps"] = summary["vehicle_rsu_steps"]
    for key in (
        "speed_at_zone_kmh",
        "trigger_error_m",
        "ranging_error_m",
        "ivu_zone_start_error_m",
    ):
        d = summary.get(key) or {}
        for q in ("p50", "p95", "max"):
            if q in d:
                row[f"{key}_{q}"] = np.nan if d[q] is None else float(d[q])
    return row


def run_task(task: Mapping[str, Any]) -> dict[str, Any]:
    """Run one sweep task (top-level, picklable: process pools and Dask call it)."""
    from rfbump.sim import engine
    from rfbump.sim import shipped as scenarios
    from rfbump.sim.metrics import summarize

    sc = scenarios.load(task["scenario"])
    sc = apply_point(sc, task["params"], str(task.get("source", "<sweep>")))
    sc = override(sc, "seed", task["seed"])
    if task.get("vehicles"):
        sc = override(sc, "vehicles", task["vehicles"])
    res = engine.run(
        sc, engine.RunOptions(replicas=int(task["replicas"]), independent=bool(task["independent"]))
    )
    return row_from_summary(task, summarize(res))


def totals(rows: Sequence[Mapping[str, Any]], by_scenario: bool = True) -> dict[str, Any]:
    """The safety figures over every row of a sweep (and, nested, per scenario)."""
    out = _totals(rows)
    if by_scenario:
        names = list(dict.fromkeys(str(r["scenario"]) for r in rows))
        out["by_scenario"] = {n: _totals([r for r in rows if r["scenario"] == n]) for n in names}
    return out


def _median_of(rows: Sequence[Mapping[str, Any]], key: str) -> float | None:
    vals = [float(r[key]) for r in rows if key in r and np.isfinite(float(r[key]))]
    return float(np.median(vals)) if vals else None


def _totals(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:

    def s(k: str) -> int:
        return int(sum(int(r[k]) for r in rows))

    crossings = s("zone_crossings")
    return {
        "runs": len(rows),
        "vehicles": s("vehicles"),
        "served_approaches": s("served_approaches"),
        "zone_crossings": crossings,
        "share_at_or_below_12kmh": s("at_or_below_12kmh") / crossings if crossings else None,
        "share_at_or_below_zone_speed": s("at_or_below_zone_speed") / crossings
        if crossings
        else None,
        "over_12kmh": s("over_12kmh"),
        "false_brakings": s("false_brakings"),
        "never_released": s("never_released"),
        "collisions": s("collisions"),
        "early_zone_holds": s("early_zone_holds"),
        "max_decel_limit_mps2": max((float(r["decel_limit_mps2"]) for r in rows), default=0.0),
        # How early the zone speed is held, m before the real zone: the median
        # over runs of each run's median (and of its 95th percentile).
        "zone_held_early_m_p50": _median_of(rows, "ivu_zone_start_error_m_p50"),
        "zone_held_early_m_p95": _median_of(rows, "ivu_zone_start_error_m_p95"),
        "max_decel_mps2": max((float(r["max_decel_mps2"]) for r in rows), default=0.0),
        "decel_within_limit": all(
            float(r["max_decel_mps2"]) <= float(r["decel_limit_mps2"]) + 1e-9 for r in rows
        ),
        "vehicle_rsu_steps": s("vehicle_rsu_steps"),
    }


def with_positioning(sweep: Sweep, mode: str) -> Sweep:
    """The sweep with every point's positioning set to ``mode`` (``rfbump sweep --positioning``).

    Raises
    ------
    ParameterError
        If the sweep already varies the positioning, or for an unknown mode.
    """
    from dataclasses import replace

    from rfbump.sim.scenario import POSITIONING

    if mode not in POSITIONING:
        raise ParameterError("positioning", mode, ", ".join(POSITIONING))
    if "positioning" in sweep.axes:
        raise ParameterError("positioning", mode, "not given: the sweep itself varies it")
    points = tuple((*p, ("positioning", mode)) for p in sweep.points)
    return replace(sweep, points=points)
