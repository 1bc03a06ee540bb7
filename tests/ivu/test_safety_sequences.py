"""Issue 5's safety causes, one scripted drive each: a yagi's RSSI falling before
its pole, re-acquiring a served RSU, and two zones in a row."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rfbump import paper
from rfbump.ivu.controller import IvuMode, IvuParams, TickInputs, init_state, step
from rfbump.radio.link_budget import rx_power_dbm

DT = 0.1
VZ_MPS = paper.BUMP_SPEED_KMH / 3.6
MAX_KMH = paper.BUMP_SPEED_MAX_KMH


def yagi_rssi_dbm(x_m: float, pole_m: float) -> float:
    """A yagi beside the road aimed at traffic: free space, falling from 30 m
    before the pole (off boresight) and 20 dB down behind it (front-to-back)."""
    ahead = pole_m - x_m
    r = float(rx_power_dbm(np.hypot(ahead, 6.0)))
    if ahead < 30.0:
        r -= 0.4 * (30.0 - min(max(ahead, 0.0), 30.0))
    if ahead < 0.0:
        r -= 20.0
    return r


def run(
    p: IvuParams,
    rsus: list[tuple[int, float, bool]],
    rssi: Callable[[float, float], float],
    *,
    seconds: float = 300.0,
    v0_mps: float = 100 / 3.6,
) -> dict[str, np.ndarray]:
    """One vehicle; every RSU ``(id, pole_m, serves_this_direction)`` heard every
    tick; the simulator's rule: the RSU braked for wins, else the strongest frame."""
    st = init_state(1, p)
    x, v = 0.0, v0_mps
    xs, vs, lims, modes = [], [], [], []
    for k in range(int(seconds / DT)):
        levels = [(rssi(x, pole), rid, srv) for rid, pole, srv in rsus]
        mode = int(st.mode[0])
        tracked = [lv for lv in levels if lv[1] == int(st.rsu_id[0])]
        r, rid, srv = (
            tracked[0] if tracked and mode in (IvuMode.BRAKING, IvuMode.ZONE) else max(levels)
        )
        inp = TickInputs.make(
            1,
            time_s=k * DT,
            speed_mps=v,
            odometer_m=x,
            frame_received=r > -90.0,
            rssi_dbm=r if r > -90.0 else np.nan,
            rsu_id=rid,
            served_direction=srv,
        )
        st, c = step(st, inp, p)
        xs.append(x)
        vs.append(v)
        lims.append(float(c.limit_mps[0]))
        modes.append(int(c.state[0]))
        a = float(np.clip((min(c.limit_mps[0], v0_mps) - v) / DT, -7.0, 2.0))
        v = max(v + a * DT, 0.0)
        x += v * DT
    return {"x": np.array(xs), "v": np.array(vs), "lim": np.array(lims), "mode": np.array(modes)}


def max_kmh_in(d: dict[str, np.ndarray], start_m: float, length_m: float) -> float:
    inside = (d["x"] >= start_m) & (d["x"] <= start_m + length_m)
    return float(d["v"][inside].max() * 3.6)


def brakings(d: dict[str, np.ndarray]) -> int:
    m = d["mode"] == IvuMode.BRAKING
    return int(np.sum(m[1:] & ~m[:-1]) + m[0])


def test_a_yagi_falling_before_its_pole_is_braked_for_and_held_to_the_zone() -> None:
    # The site's calibration says the RSSI peaks about 30 m before the pole.
    p = IvuParams(fit=IvuParams().fit.__class__(peak_offset_m=-30.0))
    d = run(p, [(7, 600.0, True)], yagi_rssi_dbm)
    start = 600.0 + paper.RSU_BEFORE_BUMP_M
    assert max_kmh_in(d, start, paper.ZONE_LENGTH_M) <= MAX_KMH
    # Never released before the zone's end, and released in the end.
    end = start + paper.ZONE_LENGTH_M
    above = (d["x"] <= end) & (d["x"] >= start - 5.0) & (d["lim"] > VZ_MPS + 0.5)
    assert not above.any()
    assert d["lim"][-1] == paper.MAX_SPEED_KMH / 3.6
    assert brakings(d) == 1


def test_a_served_rsu_is_not_reacquired_after_release() -> None:
    # After the zone, the other carriageway's RSU (9) is heard once, stronger,
    # then the served RSU (7) again with a rising RSSI (a reflection, a back
    # lobe): remembered, 7 is ignored.
    def rssi(x: float, pole: float) -> float:
        if pole > 5000.0:  # RSU 9: one strong burst 300 m past RSU 7
            return -40.0 if 900.0 <= x < 903.0 else -95.0
        if x < pole + 300.0:
            return max(yagi_rssi_dbm(x, pole), -85.0)  # never out of range
        return float(rx_power_dbm(np.hypot(pole + 900.0 - x, 6.0)))

    fit = IvuParams().fit.__class__(peak_offset_m=-30.0)
    rsus = [(7, 600.0, True), (9, 9000.0, False)]
    d = run(IvuParams(fit=fit), rsus, rssi)
    assert brakings(d) == 1
    assert d["lim"][-1] == paper.MAX_SPEED_KMH / 3.6
    # Without the memory the same drive brakes a second time: the check can fail.
    forgetful = run(IvuParams(fit=fit, served_memory_m=0.0), rsus, rssi)
    assert brakings(forgetful) >= 2


def test_two_zones_250_m_apart_are_both_served() -> None:
    fit = IvuParams().fit.__class__(peak_offset_m=-30.0)
    d = run(IvuParams(fit=fit), [(31, 600.0, True), (32, 850.0, True)], yagi_rssi_dbm)
    for pole in (600.0, 850.0):
        assert max_kmh_in(d, pole + paper.RSU_BEFORE_BUMP_M, paper.ZONE_LENGTH_M) <= MAX_KMH
    assert d["lim"][-1] == paper.MAX_SPEED_KMH / 3.6
