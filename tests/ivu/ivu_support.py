"""Scripted drives past a synthetic site, for the IVU tests (tests/ivu/conftest.py adds the path).

A straight road with one RSU (id :data:`RSU_ID`) whose pole stands at
``pole_x_m``; its zone starts ``zone_offset_m`` past the pole. The site
table (:func:`site_tables`) is a synthetic survey of that RSU, and the RSSI a
drive hears is drawn from the very same profile plus the noise the table
states (a receiver offset, shadowing correlated along the road, white
fading), so that the controller's model is right and a test can ask for its
guarantees. The vehicle's speed follows the commanded limit with at most
``decel_mps2`` of braking, else it keeps its cruise speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rfbump import paper
from rfbump.ivu import geometry, sitetable
from rfbump.ivu.controller import Frames, IvuParams, TickInputs, init_state, step

RSU_ID = 7
#: The synthetic site's noise (what its survey states).
SHADOW_DB, FADE_DB, DECORR_M = 3.0, 2.0, 20.0
#: The zone start's position and the bearing of the served direction.
ZONE_LAT, ZONE_LON, BEARING_DEG = 6.5, 3.4, 90.0


def profile_dbm(u_m: Any, h: int = 0) -> Any:
    """The synthetic site's mean RSSI at offset ``u_m`` past the pole [dBm].

    ``h = 0``: the served carriageway (log-distance, 6 m off the road);
    ``h = 1``: the other one, 15 dB weaker (the yagi's back).
    """
    mean = -40.0 - 20.0 * np.log10(np.hypot(np.asarray(u_m, dtype=float), 6.0))
    return mean - (15.0 if h == 1 else 0.0)


def generic_profile_dbm(u_m: Any, h: int = 0) -> Any:
    """The generic model's mean RSSI (what the IVU assumes of an RSU it has no table for)."""
    tab, _ = sitetable.generic_model()
    return np.interp(np.asarray(u_m, dtype=float), sitetable.u_grid(), tab[h, sitetable.T_MEAN])


def site_tables(fix_sd_m: float = 0.0, ids: tuple[int, ...] = (RSU_ID,)) -> sitetable.SiteTables:
    """The site table of the synthetic site for RSUs ``ids`` (and the generic model)."""
    u = sitetable.u_grid()
    tab = np.zeros((2, 2, u.size))
    for h in range(2):
        tab[h, sitetable.T_MEAN] = profile_dbm(u, h)
        tab[h, sitetable.T_SD] = 1.0
    noise = np.zeros(sitetable.N_COLS)
    noise[sitetable.N_SHADOW] = SHADOW_DB
    noise[sitetable.N_FADE] = FADE_DB
    noise[sitetable.N_DECORR] = DECORR_M
    noise[sitetable.N_RANGE] = 800.0
    noise[sitetable.N_RANGE_BACK] = 300.0
    noise[sitetable.N_FIX_SD] = fix_sd_m
    noise[sitetable.N_FIX_SPEED] = 13.9
    return sitetable.build([(i, tab, noise) for i in ids])


def params(**kw: Any) -> IvuParams:
    """Controller parameters on the synthetic site's table."""
    kw.setdefault("tables", site_tables())
    return IvuParams(**kw)


@dataclass
class Drive:
    """What happened on a scripted drive, per tick (rows) and vehicle (columns)."""

    x_m: np.ndarray  # (k, n) true position on the road
    v_mps: np.ndarray
    limit_mps: np.ndarray
    state: np.ndarray
    alarm: np.ndarray
    dist_m: np.ndarray
    zone_lo_m: np.ndarray  # the binding zone start at the risk quantile [m, odometer]
    zone_start_m: float
    zone_end_m: float

    def max_speed_in(self, lo_m: float, hi_m: float) -> np.ndarray:
        inside = (self.x_m >= lo_m) & (self.x_m <= hi_m)
        return np.where(inside, self.v_mps, 0.0).max(axis=0)

    def first_release_x_past(self, from_m: float, above_mps: float) -> np.ndarray:
        """Where, from ``from_m`` on, the limit is first above ``above_mps`` (NaN: never)."""
        hit = (self.x_m >= from_m) & (self.limit_mps > above_mps + 1e-9)
        k = np.argmax(hit, axis=0)
        x = self.x_m[k, np.arange(self.x_m.shape[1])]
        return np.where(hit.any(axis=0), x, np.nan)


def follow_limit(v: Any, limit: Any, cruise: float, dt_s: float, decel: float = 7.0) -> Any:
    """The scripted vehicle's next speed: toward the limit (or its cruise speed),
    braking at most ``decel`` and accelerating at most 2 m/s^2."""
    a = np.clip((np.minimum(limit, cruise) - v) / dt_s, -decel, 2.0)
    return np.maximum(v + a * dt_s, 0.0)


def drive(
    p: IvuParams | None = None,
    *,
    n: int = 1,
    v0_mps: float = 100 / 3.6,
    pole_x_m: float = 1000.0,
    zone_offset_m: float = paper.RSU_BEFORE_BUMP_M,
    zone_length_m: float = paper.ZONE_LENGTH_M,
    zone_speed_kmh: float = paper.BUMP_SPEED_KMH,
    marker_before_zone_m: float = math.nan,
    marker_sd_m: float = 0.0,
    heading: int = 1,
    x0_m: float | None = None,
    receiver_offset_db: float = 0.0,
    noise: bool = True,
    generic_site: bool = False,
    seed: int = 0,
    duration_s: float = 120.0,
    dt_s: float = 0.1,
    decoded: bool = True,
    verified: bool = True,
    exempt: bool = False,
    gnss: str = "none",
    gnss_from_s: float = 0.0,
    gnss_until_s: float = math.inf,
    gnss_offset_m: float = 0.0,
    gnss_seed: int | None = None,
    stop_at_m: float = 1150.0,
    road_start: bool = True,
    probe: Any = None,
) -> Drive:
    """Run the controller on a scripted drive past the synthetic site.

    ``marker_before_zone_m``: a marker that far before the zone start (NaN:
    none); its detector reports the pass, on either carriageway, with a normal
    error of ``marker_sd_m``. ``heading`` -1 drives the other carriageway (from beyond
    the zone towards the pole). ``gnss``: "none"; "heading" (the vehicle
    knows its heading, no position); or "fix" (a fix every tick from
    ``gnss_from_s`` to ``gnss_until_s``, 1.5 m of white error drawn from its
    own generator, off by ``gnss_offset_m`` along the road: a spoofer). ``stop_at_m``: the
    drive ends there. ``generic_site``: the RSSI is the generic model's
    (profile and noise), what the IVU assumes for an RSU it has no table for (and
    for the undecoded fallback). ``road_start``: the vehicles came onto the road where
    they start (no pole before it: :meth:`IvuState.no_pole_before`).
    ``probe(k, state, commands)`` is called after every step.
    """
    p = p or params()
    rng = np.random.default_rng(seed)
    rng_gnss = np.random.default_rng(seed + 10_000 if gnss_seed is None else gnss_seed)
    st = init_state(n, p)
    if road_start:
        st.no_pole_before(0.0)
    zone_start = pole_x_m + zone_offset_m
    mark = marker_before_zone_m
    marker_x = zone_start - mark
    if x0_m is None:
        x0_m = 0.0 if heading == 1 else 2 * pole_x_m + zone_offset_m
    x = np.full(n, x0_m)
    odo = np.zeros(n)
    v = np.full(n, v0_mps)
    bias = receiver_offset_db
    mean_dbm, shadow_db, fade_db, decorr_m = profile_dbm, SHADOW_DB, FADE_DB, DECORR_M
    if generic_site:
        mean_dbm, shadow_db, fade_db, decorr_m = generic_profile_dbm, 6.0, 5.0, 20.0
    shadow = rng.standard_normal(n) * shadow_db
    x_prev = x.copy()
    marked = np.zeros(n, dtype=bool)
    rows: dict[str, list[np.ndarray]] = {
        k: [] for k in ("x", "v", "lim", "st", "alarm", "d", "zlo")
    }
    for k in range(int(duration_s / dt_s)):
        t = k * dt_s
        u = x - pole_x_m  # past the pole in the served direction, either carriageway
        h = 0 if heading == 1 else 1
        rho = np.exp(-np.abs(x - x_prev) / decorr_m)
        shadow = rho * shadow + np.sqrt(1 - rho**2) * shadow_db * rng.standard_normal(n)
        fade = fade_db * rng.standard_normal(n)
        r = mean_dbm(u, h) + bias + ((shadow + fade) if noise else 0.0)
        heard = r > p.detect_dbm  # what the receiver detects, as the model says
        vi = np.flatnonzero(heard)
        fr = Frames.make(
            vi,
            rsu_id=RSU_ID,
            rssi_dbm=r[vi],
            decoded=decoded,
            verified=verified,
            zone_speed_kmh=zone_speed_kmh,
            zone_length_m=zone_length_m,
            zone_offset_m=zone_offset_m,
            marker_offset_m=mark,
            bearing_deg=BEARING_DEG,
            zone_lat_deg=ZONE_LAT,
            zone_lon_deg=ZONE_LON,
        )
        extra: dict[str, Any] = {}
        if math.isfinite(mark):
            # Aimed across the road, the marker is passed on either carriageway.
            passed = (~marked) & ((x >= marker_x) if heading == 1 else (x <= marker_x))
            if passed.any():
                # The pass, at the odometer where the vehicle was level with the marker.
                err = rng.standard_normal(n) * marker_sd_m
                extra["marker_rsu_id"] = np.where(passed, RSU_ID, -1)
                back = (x - marker_x) * heading  # driven since level with it
                extra["marker_odometer_m"] = np.where(passed, odo - back + err, np.nan)
                marked |= passed
        if gnss == "fix" and gnss_from_s <= t < gnss_until_s:
            along = x - zone_start + gnss_offset_m + 1.5 * rng_gnss.standard_normal(n)
            lat, lon = geometry.offset_array(ZONE_LAT, ZONE_LON, BEARING_DEG, along, np.zeros(n))
            extra.update(
                gnss_valid=True,
                gnss_lat_deg=lat,
                gnss_lon_deg=lon,
                gnss_sigma_m=1.5,
                gnss_course_deg=BEARING_DEG if heading == 1 else BEARING_DEG - 180.0,
            )
        if gnss == "heading":
            extra["heading_deg"] = BEARING_DEG if heading == 1 else BEARING_DEG - 180.0
        inp = TickInputs.make(
            n, time_s=t, speed_mps=v, odometer_m=odo, frames=fr, exempt=exempt, **extra
        )
        st, c = step(st, inp, p)
        if probe is not None:
            probe(k, st, c)
        z, _w = st.binding(np.arange(n))
        rows["x"].append(x.copy())
        rows["v"].append(v.copy())
        rows["lim"].append(c.limit_mps)
        rows["st"].append(c.state)
        rows["alarm"].append(c.alarm)
        rows["d"].append(c.distance_estimate_m)
        rows["zlo"].append(z)
        v = follow_limit(v, c.limit_mps, v0_mps, dt_s)
        x_prev = x.copy()
        x = x + heading * v * dt_s
        odo = odo + v * dt_s
        if heading == 1 and (x >= stop_at_m).all():
            break
    return Drive(
        x_m=np.array(rows["x"]),
        v_mps=np.array(rows["v"]),
        limit_mps=np.array(rows["lim"]),
        state=np.array(rows["st"]),
        alarm=np.array(rows["alarm"]),
        dist_m=np.array(rows["d"]),
        zone_lo_m=np.array(rows["zlo"]),
        zone_start_m=zone_start,
        zone_end_m=zone_start + zone_length_m,
    )
