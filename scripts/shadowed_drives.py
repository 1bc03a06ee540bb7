"""Scripted drives past two yagis under shadowing: how many zones are met above 12 km/h.

The drive is ``tests/ivu/test_switch.py``'s ``_drive`` (one vehicle at 100 km/h past
two RSUs 250 m apart, their frames handed over by the simulator's rule, 4 dB of
scatter per frame and Gudmundson shadowing over 20 m on top), run for seeds
``0 .. N-1``. It prints, for each shadowing level, the zones met above 12 km/h, the
drives braked or held more than 30 m past the last zone, and the drives still
limited at the end, with the seeds of each.

Run from the repository's root: ``python scripts/shadowed_drives.py --shadow-db 6 8``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shadow-db", type=float, nargs="+", default=[4.0, 6.0])
    ap.add_argument("--seeds", type=int, default=60, help="seeds 0 .. N-1 per level")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    from tests.ivu.test_switch import LENGTH_M, OFFSET_M, RSU_M, _drive

    from rfbump.ivu.controller import IvuMode, IvuParams

    p = IvuParams()
    last_end = RSU_M[1] + OFFSET_M + LENGTH_M
    for shadow in args.shadow_db:
        over: list[int] = []
        late: list[int] = []
        limited: list[int] = []
        for seed in range(args.seeds):
            run = _drive(p, seed=seed, sigma_db=4.0, shadow_db=shadow, duration_s=900.0)
            over += [seed] * sum(run.zone_max_kmh(k) > 12.0 for k in (0, 1))
            braking = np.isin(run.state, (IvuMode.BRAKING, IvuMode.ZONE))
            late += [seed] if (braking & (run.x_m > last_end + 30.0)).any() else []
            limited += [seed] if run.limit_mps[-1] < p.release_limit_mps - 1e-9 else []
        print(
            f"shadowing {shadow:g} dB, {args.seeds} drives: {len(over)} of "
            f"{2 * args.seeds} zones above 12 km/h {over}; braked past the last zone "
            f"{len(late)} {late}; limited at the end {len(limited)} {limited}"
        )


if __name__ == "__main__":
    main()
