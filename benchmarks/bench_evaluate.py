"""What ``rfbump evaluate`` costs: seconds per thousand approaches, by stage and chunk size.

For a few sites drawn from the shipped spec (a development seed, not a
reported one), each stage of :func:`rfbump.sim.evaluate.evaluate_site` is
timed on one core: the survey, the IVU run and the oracle run. The IVU run is
repeated with each chunk size asked for (``--chunks``; the first is the
baseline, one chunk per site as ``engine.run`` defaults to), and the results
of every chunk size must be identical (checked, ``identical``: each vehicle's
draws are its own). From the cost per approach it projects the wall time of
a million approaches on this machine's cores (``--workers``), the figure
``rfbump evaluate --sites 200 --approaches 5000 --workers 2`` is held to; the
projection assumes the workers stay busy, which 200 sites of different sizes
keep them nearly.

Run: ``python benchmarks/bench_evaluate.py [--json] [--sites 4] [--approaches 5000]
[--positioning rssi] [--chunks 8192,256] [--seed 97]``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from typing import Any

import numpy as np


def _digest(res: Any) -> str:
    h = hashlib.sha1()
    for a in (res.zone_max_speed_mps, res.exit_s, res.peak_decel_mps2, res.false_brakings):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:12]


def measure(sites: int, approaches: int, positioning: str, chunks: list[int], seed: int) -> dict:
    from rfbump.sim import engine
    from rfbump.sim.evaluate import prepare, site_survey_seed, vehicles_for
    from rfbump.sim.sites import draw_site, load_site_spec, with_positioning
    from rfbump.sim.survey import survey_site

    spec = with_positioning(load_site_spec(), positioning)
    # Compile every kernel first (a first run's compile is not what a site costs).
    warm = draw_site(spec, seed, 0)
    wsurvey = survey_site(warm.surveyed, drives=3, seed=site_survey_seed(warm))
    engine.run(prepare(warm, 8), engine.RunOptions(independent=True), survey=wsurvey)
    engine.run(prepare(warm, 8), engine.RunOptions(independent=True, oracle=True))
    total = {"survey": 0.0, "oracle": 0.0, **{f"ivu_chunk_{c}": 0.0 for c in chunks}}
    served = 0
    identical = True
    per_site = []
    for index in range(sites):
        site = draw_site(spec, seed, index)
        t0 = time.perf_counter()
        survey = survey_site(site.surveyed, drives=3, seed=site_survey_seed(site))
        total["survey"] += time.perf_counter() - t0
        sc = prepare(site, vehicles_for(site.today, approaches))
        digests = []
        row: dict[str, Any] = {"index": index, "rsus": len(site.today.rsus)}
        for c in chunks:
            t0 = time.perf_counter()
            res = engine.run(sc, engine.RunOptions(independent=True, chunk_vehicles=c),
                             survey=survey)  # fmt: skip
            dt = time.perf_counter() - t0
            total[f"ivu_chunk_{c}"] += dt
            row[f"ivu_chunk_{c}_s"] = round(dt, 2)
            digests.append(_digest(res))
        identical &= len(set(digests)) == 1
        n = int((res.served & ~res.exempt[:, None]).sum())
        served += n
        row["approaches"] = n
        t0 = time.perf_counter()
        engine.run(sc, engine.RunOptions(independent=True, oracle=True, chunk_vehicles=chunks[-1]))
        total["oracle"] += time.perf_counter() - t0
        per_site.append(row)
    ms = {k: 1e3 * v / max(served, 1) for k, v in total.items()}
    return {
        "positioning": positioning,
        "sites": sites,
        "approaches": served,
        "identical": identical,
        "ms_per_approach": {k: round(v, 3) for k, v in ms.items()},
        "per_site": per_site,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sites", type=int, default=4)
    ap.add_argument("--approaches", type=int, default=5000)
    ap.add_argument("--positioning", default="rssi", choices=("rssi", "marker", "gnss"))
    ap.add_argument("--chunks", default="8192,256")
    ap.add_argument("--seed", type=int, default=97)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    chunks = [int(c) for c in a.chunks.split(",")]
    out = measure(a.sites, a.approaches, a.positioning, chunks, a.seed)
    ms = out["ms_per_approach"]
    fixed = ms["survey"] * a.approaches / 5000 + ms["oracle"]  # a survey per 5,000
    out["million_approaches_h"] = {
        f"chunk_{c}": round((ms[f"ivu_chunk_{c}"] + fixed) * 1e6 / 1e3 / a.workers / 3600, 2)
        for c in chunks
    }
    out["workers"] = a.workers
    if a.json:
        print(json.dumps(out, indent=2))
        return
    print(f"{out['sites']} sites, {out['approaches']:,} approaches, {a.positioning}; "
          f"identical across chunk sizes: {out['identical']}")  # fmt: skip
    for k, v in ms.items():
        print(f"  {k:>18}: {v:7.3f} ms per approach")
    for k, v in out["million_approaches_h"].items():
        print(f"  a million approaches, {a.workers} workers, {k}: {v:.2f} h (projected)")
    for r in out["per_site"]:
        print("   ", r)


if __name__ == "__main__":
    main()
