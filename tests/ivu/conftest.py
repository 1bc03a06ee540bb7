"""Scripted drives for the IVU controller tests.

A straight road with one RSU at ``rsu_x_m``; the vehicle starts at 0 and its
speed follows the commanded limit with at most ``decel_mps2`` of braking (the
paper's mu*g) and ``accel_mps2`` of acceleration, else it keeps ``cruise_mps``.
RSSI is the paper's free-space link budget plus optional Gaussian scatter.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from rfbump.ivu.controller import IvuMode, IvuParams, TickInputs, init_state, step, transitions
from rfbump.radio.link_budget import rx_power_dbm


@dataclass
class Drive:
    """What happened on a scripted drive (one vehicle, or a batch)."""

    x_m: np.ndarray  # (k, n)
    v_mps: np.ndarray
    limit_mps: np.ndarray
    state: np.ndarray
    dist_m: np.ndarray
    direction: np.ndarray
    dt_s: float
    log: list[tuple[float, int, IvuMode, IvuMode]] = field(default_factory=list)

    def zone_max_speed_kmh(self, start_m: float, length_m: float) -> np.ndarray:
        inside = (self.x_m >= start_m) & (self.x_m <= start_m + length_m)
        return np.where(inside, self.v_mps, 0.0).max(axis=0) * 3.6

    def first_x_in(self, mode: IvuMode) -> np.ndarray:
        hit = self.state == mode
        k = np.argmax(hit, axis=0)
        out = self.x_m[k, np.arange(self.x_m.shape[1])]
        return np.where(hit.any(axis=0), out, np.nan)


def follow_limit(
    v: Any, limit: Any, cruise: float, dt_s: float, decel: float = 7.0, accel: float = 2.0
) -> Any:
    """The scripted vehicle's next speed: toward the limit (or its cruise speed),
    braking at most ``decel`` and accelerating at most ``accel`` [m/s]."""
    a = np.clip((np.minimum(limit, cruise) - v) / dt_s, -decel, accel)
    return np.maximum(v + a * dt_s, 0.0)


def drive(
    params: IvuParams | None = None,
    *,
    n: int = 1,
    v0_mps: float = 120 / 3.6,
    rsu_x_m: float = 500.0,
    lateral_m: float = 5.0,
    sigma_db: float = 0.0,
    seed: int = 0,
    duration_s: float = 90.0,
    dt_s: float = 0.1,
    x0_m: float = 0.0,
    heading: int = 1,
    hear_behind_m: float = 100.0,
    frames_until_s: float = np.inf,
    decel_mps2: float = 7.0,
    accel_mps2: float = 2.0,
    **inputs: Any,
) -> Drive:
    """Run the controller on a scripted drive; ``inputs`` override TickInputs fields."""
    p = params or IvuParams()
    st = init_state(n, p)
    rng = np.random.default_rng(seed)
    x = np.full(n, x0_m)
    odo = np.zeros(n)
    v = np.full(n, v0_mps)
    rows: dict[str, list[np.ndarray]] = {k: [] for k in ("x", "v", "lim", "st", "d", "dir")}
    log: list[tuple[float, int, IvuMode, IvuMode]] = []
    for k in range(int(duration_s / dt_s)):
        t = k * dt_s
        ahead = heading * (rsu_x_m - x)
        d = np.sqrt((rsu_x_m - x) ** 2 + lateral_m**2)
        r = rx_power_dbm(d) + sigma_db * rng.standard_normal(n)
        rec = (r > -90.0) & (ahead > -hear_behind_m) & (t < frames_until_s)
        inp = TickInputs.make(
            n,
            time_s=t,
            speed_mps=v,
            odometer_m=odo,
            frame_received=rec,
            rssi_dbm=np.where(rec, r, np.nan),
            **inputs,
        )
        st, c = step(st, inp, p)
        log += [(t, tr.vehicle, tr.from_mode, tr.to_mode) for tr in transitions(c)]
        rows["x"].append(x.copy())
        rows["v"].append(v.copy())
        rows["lim"].append(c.limit_mps)
        rows["st"].append(c.state)
        rows["d"].append(c.distance_estimate_m)
        rows["dir"].append(c.direction)
        v = follow_limit(v, c.limit_mps, v0_mps, dt_s, decel_mps2, accel_mps2)
        x = x + heading * v * dt_s
        odo = odo + v * dt_s
    return Drive(
        x_m=np.array(rows["x"]),
        v_mps=np.array(rows["v"]),
        limit_mps=np.array(rows["lim"]),
        state=np.array(rows["st"]),
        dist_m=np.array(rows["d"]),
        direction=np.array(rows["dir"]),
        dt_s=dt_s,
        log=log,
    )


@pytest.fixture
def run_drive():
    """The :func:`drive` function, as a fixture."""
    return drive


@dataclass
class Profile:
    """One vehicle's drive on a given RSSI profile: position, speed, limit, near-peak
    cap and the estimate's near bound of the RSU per tick."""

    x_m: np.ndarray
    v_mps: np.ndarray
    limit_mps: np.ndarray
    near_cap_m: np.ndarray
    rsu_low_m: np.ndarray


def drive_profile(
    params: IvuParams,
    rssi_dbm: Any,
    *,
    x0_m: float,
    v0_mps: float,
    until_x_m: float,
    decel_mps2: float = 7.0,
    dt_s: float = 0.1,
    max_ticks: int = 5000,
    **inputs: Any,
) -> Profile:
    """Drive one vehicle from ``x0_m`` until ``until_x_m``; ``rssi_dbm(x)`` is the RSSI
    at position ``x`` (NaN: no frame). ``inputs`` override TickInputs fields."""
    st = init_state(1, params)
    x = odo = x0_m
    v = v0_mps
    xs, vs, lims, caps, lows = [], [], [], [], []
    for k in range(max_ticks):
        r = float(rssi_dbm(x))
        got = bool(np.isfinite(r))
        inp = TickInputs.make(
            1,
            time_s=k * dt_s,
            speed_mps=v,
            odometer_m=odo,
            frame_received=got,
            rssi_dbm=r if got else np.nan,
            **inputs,
        )
        st, c = step(st, inp, params)
        xs.append(x)
        vs.append(v)
        lims.append(float(c.limit_mps[0]))
        caps.append(float(st.near_cap_m[0]))
        lows.append(float(st.rsu_low_m[0]))
        v = float(follow_limit(v, c.limit_mps[0], v0_mps, dt_s, decel_mps2))
        x += v * dt_s
        odo += v * dt_s
        if x > until_x_m:
            break
    return Profile(
        x_m=np.array(xs),
        v_mps=np.array(vs),
        limit_mps=np.array(lims),
        near_cap_m=np.array(caps),
        rsu_low_m=np.array(lows),
    )
