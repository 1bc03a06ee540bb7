"""The loader of the shipped scenarios (``rfbump/scenarios/*.toml``) and of any scenario file.

It lives in the simulator so that the simulator (sweeps, the corpus) can load
scenarios without importing the layer above it; :mod:`rfbump.scenarios`
re-exports it.

``load("paper")`` loads a shipped scenario by name; ``load("my.toml")`` a file.
Run ``rfbump simulate --list-scenarios`` to see the names.
"""

from __future__ import annotations

import pathlib
import tomllib

from rfbump.errors import ScenarioError
from rfbump.sim.scenario import Scenario, parse_scenario

#: The shipped scenarios' folder (the data package :mod:`rfbump.scenarios`).
SCENARIO_DIR = pathlib.Path(__file__).resolve().parent.parent / "scenarios"


def names() -> list[str]:
    """Names of the shipped scenarios, sorted."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def path_of(name_or_path: str | pathlib.Path) -> pathlib.Path:
    """The file a scenario name or path refers to."""
    p = pathlib.Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return p
    shipped = SCENARIO_DIR / f"{p.name}.toml"
    if shipped.exists():
        return shipped
    raise ScenarioError(
        f"no such scenario file or shipped scenario; shipped: {', '.join(names())}",
        file=str(name_or_path),
    )


def load(name_or_path: str | pathlib.Path) -> Scenario:
    """Read and validate a scenario (a shipped name or a TOML file path)."""
    path = path_of(name_or_path)
    try:
        text = path.read_text(encoding="utf-8")
    except IsADirectoryError as exc:
        raise ScenarioError(
            "is a directory, expected a scenario TOML file", file=str(path)
        ) from exc
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"not UTF-8 text: {exc.reason}", file=str(path)) from exc
    except OSError as exc:
        raise ScenarioError(f"cannot read: {exc.strerror}", file=str(path)) from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"not valid TOML: {exc}", file=str(path)) from exc
    sc = parse_scenario(data, source=str(path))
    survey = sc.ivu.get("survey")
    if isinstance(survey, str) and not pathlib.Path(survey).is_absolute():
        # A survey file named in the scenario is found beside the scenario.
        from dataclasses import replace

        sc = replace(sc, ivu={**dict(sc.ivu), "survey": str(path.parent / survey)})
    return sc
