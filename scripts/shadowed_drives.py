"""Scripted drives past two RSUs under shadowing: how many zones are met above 12 km/h.

One vehicle per seed (seeds ``0 .. N-1``, all driven as one batch through the
controller's :func:`~rfbump.ivu.controller.step`, each with its own random
stream) at 100 km/h past two RSUs 250 m apart on its carriageway, each
announcing the paper's zone (6 km/h over 20 m, 80 m past its pole). The RSSI
each frame arrives with is a 20-degree yagi's mean profile beside the road
(the site table's generic model, :func:`rfbump.ivu.sitetable.generic_model`:
the paper's link budget), plus Gudmundson shadowing per RSU (``--shadow-db``
over ``--decorrelation-m``) and independent per-frame scatter
(``--sigma-db``). A frame is heard above the receiver's detection level
(``IvuParams.detect_dbm``); every frame heard in a tick goes to the
controller. The vehicle follows the commanded limit, braking at most mu*g and
accelerating at most 2 m/s^2.

The IVU's site table is what a commissioning survey of this road would give:
each RSU's mean profile (to the survey's 1 dB floor), the per-frame scatter
as fading and the shadowing level (``--table-shadow-db``; by default the level
driven, as a survey of that road would measure it; a number holds the table
there while the road gets worse).

It prints, for each shadowing level, the zones met above the bump's 12 km/h,
the drives still limited more than 30 m past the last zone's end and how far
past it the limit lifted (median, largest), the drives limited when they
ended, those that had not reached the road's end after ``--max-s``, and the
median time to the road's end, with the seeds of each (``--json``: the same
as JSON). Shadowing beyond the generic model's own 6 dB is the point: how
the envelope degrades when the radio is worse than a shipped site's.

Run from the repository's root: ``python scripts/shadowed_drives.py --shadow-db 6 8``.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from rfbump import paper
from rfbump.ivu import sitetable
from rfbump.ivu.controller import Frames, IvuParams, TickInputs, init_state, step
from rfbump.ivu.sitetable import SiteTables
from rfbump.units import kmh_to_mps, mps_to_kmh

FloatArray = npt.NDArray[np.float64]

RSU_M = (1000.0, 1250.0)  # ids 1 and 2, both serving this carriageway
OFFSET_M = paper.RSU_BEFORE_BUMP_M  # each zone starts 80 m past its RSU ...
LENGTH_M = paper.ZONE_LENGTH_M  # ... and is 20 m long
ZONE_SPEED_KMH = paper.BUMP_SPEED_KMH
MAX_ZONE_KMH = paper.BUMP_SPEED_MAX_KMH
SPEED_KMH = 100.0
DT_S = 0.1
ACCEL_MPS2 = 2.0
LATE_M = 30.0  # "limited past the last zone": more than this past its end
ROAD_END_M = RSU_M[1] + OFFSET_M + LENGTH_M + 400.0


@dataclass
class Level:
    """What happened on one shadowing level's drives (seeds listed once per event)."""

    shadow_db: float
    drives: int
    over: list[int]  # one entry per zone met above MAX_ZONE_KMH
    late: list[int]
    limited: list[int]
    unfinished: list[int]
    lifted_past_m: list[float]  # per drive: last limited place past the last zone's end
    trip_s: list[float]  # per finished drive: time to the road's end

    def to_dict(self) -> dict[str, object]:
        lifted = np.array(self.lifted_past_m) if self.lifted_past_m else np.zeros(1)
        return {
            "shadow_db": self.shadow_db,
            "drives": self.drives,
            "zones": 2 * self.drives,
            "zones_above_12_kmh": len(self.over),
            "zones_above_12_kmh_seeds": self.over,
            "limited_past_last_zone": len(self.late),
            "limited_past_last_zone_seeds": self.late,
            "lifted_past_last_zone_median_m": round(float(np.median(lifted)), 1),
            "lifted_past_last_zone_max_m": round(float(np.max(lifted)), 1),
            "limited_at_end": len(self.limited),
            "limited_at_end_seeds": self.limited,
            "unfinished": len(self.unfinished),
            "unfinished_seeds": self.unfinished,
            "trip_median_s": round(float(np.median(self.trip_s)), 1) if self.trip_s else None,
        }


def served_profile() -> tuple[FloatArray, FloatArray]:
    """The generic model's mean RSSI [dBm] against the offset from the pole [m] (served side)."""
    tab, _ = sitetable.generic_model()
    return sitetable.u_grid(), tab[0, sitetable.T_MEAN]


def surveyed_tables(shadow_db: float, fade_db: float, decorrelation_m: float) -> SiteTables:
    """Both RSUs' site table as a survey of this road would give it (see the module docstring)."""
    tab, noise = sitetable.generic_model()
    tab = tab.copy()
    tab[:, sitetable.T_SD] = sitetable.SD_FLOOR_DB
    noise = noise.copy()
    noise[sitetable.N_SHADOW] = max(shadow_db, 0.5)
    noise[sitetable.N_FADE] = max(fade_db, 0.5)
    noise[sitetable.N_DECORR] = decorrelation_m
    return sitetable.build([(1, tab, noise), (2, tab, noise)])


def run_level(
    params: IvuParams,
    seeds: list[int],
    *,
    shadow_db: float,
    sigma_db: float,
    decorrelation_m: float,
    max_s: float,
) -> Level:
    """Drive one vehicle per seed past both RSUs (see the module docstring)."""
    n = len(seeds)
    u_m, mean_dbm = served_profile()
    rngs = [np.random.default_rng(s) for s in seeds]
    poles = np.array(RSU_M)
    cruise = kmh_to_mps(SPEED_KMH)
    st = init_state(n, params)
    st.no_pole_before(0.0)  # the road begins where its RSUs begin, as in the simulator
    x = np.zeros(n)
    v = np.full(n, cruise)
    shadow = np.zeros((n, 2))
    x_prev = np.full(n, -np.inf)
    zone_max = np.zeros((n, 2))
    last_limited = np.full(n, -np.inf)
    trip = np.full(n, np.nan)
    limit = np.full(n, params.release_limit_mps)
    last_end = RSU_M[1] + OFFSET_M + LENGTH_M
    for k in range(int(max_s / DT_S)):
        # Gudmundson: b_k = rho b_{k-1} + sigma sqrt(1 - rho^2) w, rho = exp(-dx / L_c).
        rho = np.exp(-np.abs(x - x_prev) / decorrelation_m)[:, None]
        w = np.array([g.standard_normal(4) for g in rngs])
        shadow = rho * shadow + shadow_db * np.sqrt(1.0 - rho * rho) * w[:, :2]
        x_prev = x.copy()
        rssi = np.interp(x[:, None] - poles[None, :], u_m, mean_dbm) + shadow + sigma_db * w[:, 2:]
        veh, rsu = np.nonzero(rssi > params.detect_dbm)
        frames = Frames.make(
            veh,
            rsu_id=rsu + 1,
            rssi_dbm=rssi[veh, rsu],
            zone_speed_kmh=ZONE_SPEED_KMH,
            zone_length_m=LENGTH_M,
            zone_offset_m=OFFSET_M,
        )
        inputs = TickInputs.make(n, time_s=k * DT_S, speed_mps=v, odometer_m=x, frames=frames)
        st, cmd = step(st, inputs, params)
        limit = cmd.limit_mps
        for j, pole in enumerate(RSU_M):
            inside = (x >= pole + OFFSET_M) & (x <= pole + OFFSET_M + LENGTH_M)
            zone_max[:, j] = np.where(inside, np.maximum(zone_max[:, j], v), zone_max[:, j])
        limited = limit < params.release_limit_mps - 1e-9
        last_limited = np.where(limited, x, last_limited)
        # The vehicle: toward the limit (or its cruise speed), at most mu*g down, 2 m/s^2 up.
        a = np.clip((np.minimum(limit, cruise) - v) / DT_S, -params.max_decel_mps2, ACCEL_MPS2)
        v = np.maximum(v + a * DT_S, 0.0)
        x = x + v * DT_S
        trip = np.where(np.isnan(trip) & (x > ROAD_END_M), (k + 1) * DT_S, trip)
        if (x > ROAD_END_M).all():
            break
    over_kmh = mps_to_kmh(zone_max) > MAX_ZONE_KMH
    ended_limited = limit < params.release_limit_mps - 1e-9
    return Level(
        shadow_db=shadow_db,
        drives=n,
        over=[s for i, s in enumerate(seeds) for _ in range(int(over_kmh[i].sum()))],
        late=[s for i, s in enumerate(seeds) if last_limited[i] > last_end + LATE_M],
        limited=[s for i, s in enumerate(seeds) if ended_limited[i]],
        unfinished=[s for i, s in enumerate(seeds) if np.isnan(trip[i])],
        lifted_past_m=[float(max(d, 0.0)) for d in last_limited - last_end],
        trip_s=[float(t) for t in trip if np.isfinite(t)],
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--shadow-db", type=float, nargs="+", default=[4.0, 6.0])
    ap.add_argument("--seeds", type=int, default=60, help="seeds 0 .. N-1 per level")
    ap.add_argument("--sigma-db", type=float, default=4.0, help="per-frame scatter [dB]")
    ap.add_argument("--decorrelation-m", type=float, default=20.0, help="shadowing [m]")
    ap.add_argument(
        "--table-shadow-db",
        type=float,
        default=None,
        help="shadowing the site table says [dB] (default: the level driven)",
    )
    ap.add_argument("--max-s", type=float, default=900.0, help="longest drive [s]")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args()
    seeds = list(range(args.seeds))
    levels = []
    for shadow in args.shadow_db:
        table_db = shadow if args.table_shadow_db is None else args.table_shadow_db
        params = IvuParams(tables=surveyed_tables(table_db, args.sigma_db, args.decorrelation_m))
        levels.append(
            run_level(
                params,
                seeds,
                shadow_db=shadow,
                sigma_db=args.sigma_db,
                decorrelation_m=args.decorrelation_m,
                max_s=args.max_s,
            )
        )
    if args.json:
        print(json.dumps([lv.to_dict() for lv in levels], indent=2))
        return
    for lv in levels:
        d = lv.to_dict()
        print(
            f"shadowing {lv.shadow_db:g} dB, {lv.drives} drives: {len(lv.over)} of "
            f"{2 * lv.drives} zones above {MAX_ZONE_KMH:g} km/h {lv.over}; limited more than "
            f"{LATE_M:g} m past the last zone {len(lv.late)} {lv.late} (lifted "
            f"{d['lifted_past_last_zone_median_m']} m past it, median; at most "
            f"{d['lifted_past_last_zone_max_m']} m); limited at the end {len(lv.limited)} "
            f"{lv.limited}; unfinished after {args.max_s:g} s {len(lv.unfinished)} "
            f"{lv.unfinished}; trip {d['trip_median_s']} s (median)"
        )


if __name__ == "__main__":
    main()
