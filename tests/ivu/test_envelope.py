"""The safety envelope over generated beliefs (rules 1-3 of rfbump.ivu.controller).

Each example opens one slot with a frame, then writes a belief of its own
into the slot (a histogram over where the pole is on the odometer, and the
weight of "this carriageway") and steps once without a frame. What the
command must be is computed here from that histogram alone, with NumPy: its
quantiles by interpolating the cumulative masses at the cells' edges. The
odometer's scale error is set to 0 so that the zone start at risk ``q`` is
exactly the belief's ``q``-quantile plus the zone's offset; the previous
limit is set to 0 so that rule 1's floor (tested on its own below) does not
lift the command above the envelope.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as hs
from ivu_support import RSU_ID, site_tables

from rfbump.ivu import belief as bf
from rfbump.ivu import slots
from rfbump.ivu.controller import Frames, IvuParams, TickInputs, init_state, step
from rfbump.units import kmh_to_mps

S_M = 5000.0  # the odometer at the step
TABLES = site_tables()
SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _quantile(g0: float, dg: float, mass: np.ndarray, q: float) -> float:
    edges = g0 + dg * np.arange(mass.size + 1)
    cdf = np.concatenate([[0.0], np.cumsum(mass)])
    return float(np.interp(q, cdf, edges))


def _command(
    p: IvuParams,
    *,
    mass: np.ndarray,
    g0: float,
    dg: float,
    w: float,
    speed_mps: float,
    offset_m: float,
    length_m: float,
    zone_kmh: float,
    prev_limit_mps: float = 0.0,
) -> float:
    """The limit commanded for a slot holding this belief, at odometer S_M."""
    st = init_state(1, p)
    fr = Frames.make(
        [0],
        rsu_id=RSU_ID,
        rssi_dbm=-80.0,
        zone_speed_kmh=zone_kmh,
        zone_length_m=length_m,
        zone_offset_m=offset_m,
    )
    step(st, TickInputs.make(1, time_s=0.0, speed_mps=speed_mps, odometer_m=S_M, frames=fr), p)
    assert st.SI[0, 0, slots.SI_ID] == RSU_ID
    hf = st.HF[0, 0]
    hf[0, bf.HF_G0], hf[0, bf.HF_DG] = g0, dg
    st.GP[0, 0, 0] = mass
    hf[0, bf.HF_ALIVE], hf[0, bf.HF_LOGW] = 1.0, math.log(w)
    if w < 1.0:
        hf[1, bf.HF_ALIVE], hf[1, bf.HF_LOGW] = 1.0, math.log1p(-w)
    else:
        hf[1, bf.HF_ALIVE], hf[1, bf.HF_LOGW] = 0.0, -math.inf
    st.SI[0, 0, slots.SI_DIRTY] = 1
    st.VF[0, slots.VF_LIMIT] = prev_limit_mps
    inp = TickInputs.make(1, time_s=0.1, speed_mps=speed_mps, odometer_m=S_M)
    _, c = step(st, inp, p)
    return float(c.limit_mps[0])


beliefs = hs.fixed_dictionaries(
    {
        "mass": hs.lists(hs.floats(1e-6, 1.0), min_size=bf.CELLS, max_size=bf.CELLS).map(
            lambda m: np.array(m) / np.sum(m)
        ),
        "lo_m": hs.floats(-400.0, 300.0),  # the grid's start, from the vehicle
        "dg": hs.floats(bf.MIN_CELL_M, 15.0),
        "w": hs.one_of(hs.just(1.0), hs.floats(0.01, 1.0)),
        "speed_mps": hs.floats(0.0, 40.0),
        "offset_m": hs.floats(0.0, 200.0),
        "length_m": hs.floats(5.0, 60.0),
        "zone_kmh": hs.floats(3.0, 12.0),
        "lag_s": hs.floats(0.0, 2.0),
        "plan": hs.floats(1.0, 6.0),
    }
)


def _setup(b: dict, *, eps: float, same_risk: bool) -> tuple[IvuParams, dict]:
    p = IvuParams(
        tables=TABLES,
        eps=eps,
        zone_speed_risk=eps if same_risk else 0.02,
        odometer_scale_sd=0.0,
        limiter_lag_s=b["lag_s"],
        plan_decel_mps2=b["plan"],
    )
    kw = {
        "mass": b["mass"],
        "g0": S_M + b["lo_m"],
        "dg": b["dg"],
        "w": b["w"],
        "speed_mps": b["speed_mps"],
        "offset_m": b["offset_m"],
        "length_m": b["length_m"],
        "zone_kmh": b["zone_kmh"],
    }
    return p, kw


def _curve(vz: float, plan: float, room: float) -> float:
    return math.sqrt(vz * vz + 2.0 * plan * max(room, 0.0))


@SETTINGS
@given(b=beliefs, eps=hs.sampled_from([1e-4, 1e-3, 5e-3]))
def test_the_limit_never_exceeds_the_braking_curve_from_the_eps_quantile(b, eps) -> None:
    # zone_speed_risk = eps: one risk, the zone speed the only target (eps / w <= 0.5).
    p, kw = _setup(b, eps=eps, same_risk=True)
    q = eps / b["w"]
    z_eps = _quantile(kw["g0"], kw["dg"], kw["mass"], q) + b["offset_m"]
    z_end = _quantile(kw["g0"], kw["dg"], kw["mass"], 1.0 - q) + b["offset_m"] + b["length_m"]
    d = z_eps - S_M
    assume(abs(S_M - z_end) > 1e-6 and abs(d) > 1e-6)
    lim = _command(p, **kw)
    vz = kmh_to_mps(b["zone_kmh"])
    v = b["speed_mps"]
    if z_end < S_M:
        # Past the zone's end at risk eps: released (rule 3, and (d) below).
        assert lim == p.release_limit_mps
        return
    bound = _curve(vz, p.plan_decel_mps2, d - v * p.limiter_lag_s)
    assert lim <= bound * (1 + 1e-9) + 1e-9
    if d <= 0.0:
        assert math.isclose(lim, vz, rel_tol=1e-12)  # the zone speed by the time d_eps <= 0


@SETTINGS
@given(b=beliefs)
def test_two_risks_the_bump_bound_at_eps_and_the_zone_speed_at_the_target_risk(b) -> None:
    # The shipped shape: the bump's bound (12 km/h less the overshoot) from the
    # eps-quantile, the zone speed from the zone_speed_risk quantile.
    p, kw = _setup(b, eps=1e-4, same_risk=False)
    w = b["w"]
    q, qt = p.eps / w, min(p.zone_speed_risk / w, 0.5)
    g0, dg, m = kw["g0"], kw["dg"], kw["mass"]
    off, length = b["offset_m"], b["length_m"]
    d = _quantile(g0, dg, m, q) + off - S_M
    d_t = _quantile(g0, dg, m, qt) + off - S_M
    end = _quantile(g0, dg, m, 1.0 - q) + off + length
    end_t = _quantile(g0, dg, m, 1.0 - qt) + off + length
    assume(min(abs(S_M - end), abs(S_M - end_t), abs(d), abs(d_t)) > 1e-6)
    lim = _command(p, **kw)
    vz = kmh_to_mps(b["zone_kmh"])
    vmax = max(p.max_zone_speed_mps - p.limiter_overshoot_mps, vz)
    room = b["speed_mps"] * p.limiter_lag_s
    if end < S_M:
        assert lim == p.release_limit_mps
        return
    assert lim <= _curve(vmax, p.plan_decel_mps2, d - room) * (1 + 1e-9) + 1e-9
    if end_t < S_M:
        assert math.isclose(lim, vmax, rel_tol=1e-12)
        return
    assert lim <= _curve(vz, p.plan_decel_mps2, d_t - room) * (1 + 1e-9) + 1e-9
    if d <= 0.0:
        assert lim <= vmax * (1 + 1e-12)
    if d_t <= 0.0:
        assert math.isclose(lim, vz, rel_tol=1e-12)


@SETTINGS
@given(b=beliefs)
def test_released_only_once_the_belief_puts_the_vehicle_past_the_zone_end(b) -> None:
    p, kw = _setup(b, eps=1e-4, same_risk=False)
    q = p.eps / b["w"]
    end = _quantile(kw["g0"], kw["dg"], kw["mass"], 1.0 - q) + b["offset_m"] + b["length_m"]
    start = _quantile(kw["g0"], kw["dg"], kw["mass"], q) + b["offset_m"]
    # Where the belief allows the vehicle to be in the zone already, or past it.
    assume(start <= S_M and abs(S_M - end) > 1e-6)
    lim = _command(p, **kw)
    vmax = max(p.max_zone_speed_mps - p.limiter_overshoot_mps, kmh_to_mps(b["zone_kmh"]))
    if end < S_M:
        assert lim == p.release_limit_mps
    else:
        assert lim <= vmax * (1 + 1e-12)  # possibly in the zone: held at the bump's bound


def test_a_belief_all_on_the_other_carriageway_is_not_limited() -> None:
    mass = np.full(bf.CELLS, 1.0 / bf.CELLS)
    kw = {
        "mass": mass,
        "g0": S_M - 10.0,
        "dg": 1.0,
        "speed_mps": 30.0,
        "offset_m": 80.0,
        "length_m": 20.0,
        "zone_kmh": 6.0,
    }
    p = IvuParams(tables=TABLES)
    near = _command(p, w=1.0, **kw)
    assert near < 20.0 < p.release_limit_mps  # the same belief, this carriageway: braking
    assert _command(p, w=p.eps / 2, **kw) == p.release_limit_mps


@SETTINGS
@given(
    prev=hs.floats(0.0, 40.0),
    v=hs.floats(0.0, 40.0),
    lo_m=hs.floats(-50.0, 300.0),
)
def test_rule_1_the_limit_falls_at_most_max_decel_below_the_speed(prev, v, lo_m) -> None:
    p = IvuParams(tables=TABLES, odometer_scale_sd=0.0)
    mass = np.full(bf.CELLS, 1.0 / bf.CELLS)
    lim = _command(
        p,
        mass=mass,
        g0=S_M + lo_m,
        dg=1.0,
        w=1.0,
        speed_mps=v,
        offset_m=0.0,
        length_m=20.0,
        zone_kmh=6.0,
        prev_limit_mps=prev,
    )
    dt_s = 0.1  # the kernel's tick (see the report: its floor assumes 10 Hz)
    floor = min(prev, v, p.release_limit_mps) - p.max_decel_mps2 * dt_s
    assert lim >= floor - 1e-9
    assert lim >= 0.0
