"""The regression corpus: traced drives as cases any controller can be run on.

The cases live in a data file (:data:`CORPUS_PATH`, its header says how a
case reads); :func:`run_case` drives a case's vehicles, each alone, through
its site with the current controller, and :func:`check` says what did not
hold. The drives are the engine's own (every radio draw keyed by vehicle and
place, :mod:`rfbump.sim.draws`), so a vehicle of a case meets the same
channel whatever the controller makes it do.
"""

from __future__ import annotations

import pathlib
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rfbump.errors import ScenarioError
from rfbump.sim.scenario import Scenario, parse_scenario

CORPUS_PATH = pathlib.Path(__file__).resolve().parents[1] / "data" / "corpus.toml"

_INDEX = re.compile(r"^(?P<name>[A-Za-z_][A-Za-z0-9_]*)\[(?P<i>[0-9]+)\]$")


@dataclass(frozen=True)
class Case:
    """One case of the corpus (see the data file's header)."""

    id: str
    traced: str
    vehicles: int
    check: tuple[int, int]
    scenario: str | None = None
    seed: int | None = None
    site_seed: int | None = None
    site_index: int | None = None
    positioning: str | None = None
    changes: Mapping[str, Any] = field(default_factory=dict)
    max_zone_kmh: float = 12.0
    known: str | None = None


@dataclass(frozen=True)
class Outcome:
    """What a case's vehicles did, and what did not hold."""

    case: Case
    vehicles: int
    fastest_kmh: float
    over: tuple[int, ...]
    false_braking: tuple[int, ...]
    unreleased: tuple[int, ...]

    @property
    def holds(self) -> bool:
        return not (self.over or self.false_braking or self.unreleased)

    def describe(self) -> str:
        parts = [f"{self.case.id}: {self.vehicles} vehicles, fastest {self.fastest_kmh:.1f} km/h"]
        for label, ids in (
            ("over the limit", self.over),
            ("false braking", self.false_braking),
            ("never released", self.unreleased),
        ):
            if ids:
                shown = ", ".join(str(i) for i in ids[:8])
                parts.append(f"{label}: {len(ids)} ({shown}{', ...' if len(ids) > 8 else ''})")
        return "; ".join(parts)


def load_corpus(path: str | pathlib.Path = CORPUS_PATH) -> list[Case]:
    """Read and check the corpus data file."""
    p = pathlib.Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ScenarioError(f"cannot read the corpus: {exc}", file=str(p)) from exc
    cases = []
    seen: set[str] = set()
    for i, c in enumerate(data.get("case", [])):
        where = f"case[{i}]"
        try:
            check = tuple(int(v) for v in c["check"])
            case = Case(
                id=str(c["id"]),
                traced=str(c["traced"]),
                vehicles=int(c["vehicles"]),
                check=(check[0], check[1]),
                scenario=c.get("scenario"),
                seed=c.get("seed"),
                site_seed=c.get("site_seed"),
                site_index=c.get("site_index"),
                positioning=c.get("positioning"),
                changes=dict(c.get("set", {})),
                max_zone_kmh=float(c.get("max_zone_kmh", 12.0)),
                known=c.get("known"),
            )
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise ScenarioError(f"bad case: {exc}", file=str(p), key=where) from exc
        if case.id in seen:
            raise ScenarioError(f"duplicate id {case.id!r}", file=str(p), key=where)
        if (case.scenario is None) == (case.site_seed is None):
            raise ScenarioError("give a scenario or a site_seed", file=str(p), key=where)
        if not (0 <= case.check[0] < case.check[1] <= case.vehicles):
            raise ScenarioError("check is out of the fleet", file=str(p), key=f"{where}.check")
        seen.add(case.id)
        cases.append(case)
    return cases


def _set(mapping: dict[str, Any], dotted: str, value: Any) -> None:
    """Set ``a.b[2].c`` in a nested mapping (lists indexed by ``[i]``)."""
    node: Any = mapping
    parts = dotted.split(".")
    for k, part in enumerate(parts):
        m = _INDEX.match(part)
        last = k == len(parts) - 1
        if m:
            seq = node[m["name"]]
            if last:
                seq[int(m["i"])] = value
            else:
                node = seq[int(m["i"])]
        elif last:
            node[part] = value
        else:
            node = node.setdefault(part, {})


def case_site(case: Case) -> tuple[Scenario, Any]:
    """The case's scenario (with its changes) and the survey its IVU gets (None: its own)."""
    from rfbump.sim import shipped as scenarios
    from rfbump.sim.toml_out import scenario_mapping

    if case.site_seed is not None:
        from rfbump.sim.evaluate import prepare, survey_for
        from rfbump.sim.sites import draw_site, load_site_spec, with_positioning

        spec = with_positioning(load_site_spec(), case.positioning)
        site = draw_site(spec, int(case.site_seed), int(case.site_index or 0))
        return prepare(site, case.vehicles), survey_for(site)
    assert case.scenario is not None
    base = scenarios.load(case.scenario)
    data = scenario_mapping(base)
    for key, value in case.changes.items():
        _set(data, key, value)
    sc = parse_scenario(data, source=f"corpus case {case.id}")
    from dataclasses import replace

    sc = replace(sc, vehicles=case.vehicles, seed=int(case.seed if case.seed is not None else 1))
    return sc, None


def run_case(case: Case) -> Outcome:
    """Drive the case's checked vehicles, each alone, with the current controller."""
    from rfbump.sim import engine

    sc, survey = case_site(case)
    ids = tuple(range(case.check[0], case.check[1]))
    res = engine.run(sc, engine.RunOptions(independent=True, only=ids), survey=survey)
    return check(case, res)


def check(case: Case, res: Any) -> Outcome:
    """What did not hold in a case's run."""
    ids = res.vehicle_ids if res.vehicle_ids is not None else np.arange(res.vehicles)
    served = res.served & ~res.exempt[:, None]
    zone = np.where(served, res.zone_max_speed_mps, -np.inf) * 3.6
    fastest = np.nanmax(np.where(np.isfinite(zone), zone, -np.inf), axis=1)
    over = tuple(int(ids[k]) for k in np.flatnonzero(fastest > case.max_zone_kmh + 1e-6))
    false = tuple(int(ids[k]) for k in np.flatnonzero(res.false_brakings > 0))
    unrel = tuple(int(ids[k]) for k in np.flatnonzero(res.limited_at_end))
    top = float(fastest[np.isfinite(fastest)].max()) if np.isfinite(fastest).any() else 0.0
    return Outcome(
        case=case,
        vehicles=int(res.vehicles),
        fastest_kmh=top,
        over=over,
        false_braking=false,
        unreleased=unrel,
    )
