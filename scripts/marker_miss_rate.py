"""How often the marker's pass detector misses a pass, on drawn sites.

Draws ``--sites`` sites from the default site spec with ``--seed`` (today's
state of each, as ``rfbump sites`` draws them), drives ``--vehicles`` vehicles
through each in marker mode, each alone on the road, and counts the passes: a
vehicle that drove from more than 5 m before one of its own carriageway's
marker transmitters (a marker, or its group's lead) to more than 20 m past it.
A pass is missed when the detector (:mod:`rfbump.ivu.marker`, as the simulator
runs it) confirmed none for that transmitter on the whole drive. A group (a
marker and its lead) is missed when both of its passes were. It prints each
site's counts, the totals, the rates and their one-sided 95 % upper bounds
(Wilson's score interval): the first is the figure to set
``IvuParams.marker_miss_prob`` against, the second what a likelihood of a
whole group's silence would need (the IVU has none yet).

Run from the repository's root:
``python scripts/marker_miss_rate.py --sites 16 --seed 4242 --vehicles 150``.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from rfbump.sim import engine
from rfbump.sim.scenario import Scenario
from rfbump.sim.sites import draw_sites, load_site_spec


def site_passes(today: Scenario, vehicles: int) -> tuple[int, int, int, int]:
    """(passes, missed, group passes, groups missed) on one site, marker mode, vehicles alone."""
    sc = today.with_overrides(vehicles=vehicles, positioning="marker")
    # Every transmitter: each RSU's marker, and its group's lead if it has one.
    marks = [(r.rsu_id, False, r.marker_x_m, r.carriageway) for r in sc.rsus if r.marker]
    marks += [
        (r.rsu_id, True, r.lead_marker_x_m, r.carriageway)
        for r in sc.rsus
        if r.marker is not None and r.marker.lead
    ]
    if not marks:
        return 0, 0, 0, 0
    res = engine.run(sc, engine.RunOptions(independent=True, trace_vehicles=vehicles))
    t = {k: np.asarray(v) for k, v in res.traces.items()}
    passes = missed = groups = groups_missed = 0
    for v in np.unique(t["vehicle"]):
        m = t["vehicle"] == v
        x = t["x_m"][m]
        if len(x) < 3:
            continue
        cw = 1 if x[-1] > x[0] else -1
        confirmed = {
            (int(a), bool(lead))
            for a, lead in zip(t["marker_rsu"][m], t["marker_lead"][m], strict=True)
            if np.isfinite(a) and a >= 0
        }
        passed = set()
        for rid, lead, mx, rcw in marks:
            before, after = (mx - 5.0, mx + 20.0) if cw > 0 else (mx - 20.0, mx + 5.0)
            if rcw == cw and x.min() < before and x.max() > after:
                passes += 1
                missed += (rid, lead) not in confirmed
                passed.add((rid, lead))
        for rid, lead in passed:
            if lead and (rid, False) in passed:
                groups += 1
                groups_missed += not ({(rid, True), (rid, False)} & confirmed)
    return passes, missed, groups, groups_missed


def wilson_upper(k: int, n: int, z: float = 1.645) -> float:
    """One-sided upper bound of a binomial rate (Wilson's score interval)."""
    if n == 0:
        return 1.0
    p = k / n
    centre = p + z * z / (2 * n)
    spread = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (centre + spread) / (1 + z * z / n)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sites", type=int, default=16)
    ap.add_argument("--seed", type=int, default=4242)
    ap.add_argument("--vehicles", type=int, default=150, help="vehicles per site")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    spec = load_site_spec()
    rows = []
    for site in draw_sites(spec, args.sites, args.seed):
        n, k, g, gk = site_passes(site.today, args.vehicles)
        rows.append({"site": site.name, "passes": n, "missed": k, "groups": g,
                     "groups_missed": gk})  # fmt: skip
        if not args.json:
            print(f"{site.name}: {n} passes, {k} missed; {g} groups, {gk} missed", flush=True)
    n = sum(r["passes"] for r in rows)
    k = sum(r["missed"] for r in rows)
    g = sum(r["groups"] for r in rows)
    gk = sum(r["groups_missed"] for r in rows)
    out = {"passes": n, "missed": k, "rate": k / n if n else math.nan,
           "upper_95": wilson_upper(k, n), "groups": g, "groups_missed": gk,
           "group_rate": gk / g if g else math.nan, "group_upper_95": wilson_upper(gk, g),
           "sites": rows}  # fmt: skip
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"total: {k} of {n} passes missed, rate {out['rate']:.4f}, "
              f"one-sided 95 % upper bound {out['upper_95']:.4f}")  # fmt: skip
        print(f"groups: {gk} of {g} missed (both passes), rate {out['group_rate']:.5f}, "
              f"one-sided 95 % upper bound {out['group_upper_95']:.5f}")  # fmt: skip


if __name__ == "__main__":
    main()
