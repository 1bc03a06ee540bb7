"""The IVU controller's safety rules on scripted drives, its modes and its inputs.

Drives past the synthetic site of :mod:`ivu_support`: the pole at 1000 m, the
zone 80 m past it, 20 m long, 6 km/h; vehicles at 100 km/h.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from ivu_support import RSU_ID, drive, params, site_tables

from rfbump.errors import ParameterError
from rfbump.ivu.controller import (
    Frames,
    IvuMode,
    IvuParams,
    TickInputs,
    init_state,
    step,
    transitions,
)
from rfbump.units import kmh_to_mps

BOUND = kmh_to_mps(11.0)  # the bump's 12 km/h less the limiter's overshoot
ZONE = kmh_to_mps(6.0)
RELEASE = IvuParams().release_limit_mps


def _limit_in_zone(d) -> np.ndarray:
    inside = (d.x_m >= d.zone_start_m) & (d.x_m <= d.zone_end_m)
    return np.where(inside, d.limit_mps, 0.0).max(axis=0)


def test_with_a_marker_every_vehicle_meets_the_zone_at_its_speed_and_leaves_past_its_end() -> None:
    d = drive(n=100, seed=1, marker_before_zone_m=200.0, stop_at_m=1300.0)
    assert (d.max_speed_in(d.zone_start_m, d.zone_end_m) <= ZONE + 1e-9).all()
    release = d.first_release_x_past(d.zone_start_m, BOUND)
    assert (release >= d.zone_end_m).all()
    assert (release <= d.zone_end_m + 15.0).all()  # and not held far past it
    assert (d.limit_mps[-1] == RELEASE).all()


def test_on_radio_alone_the_zone_is_met_slow_and_left_past_its_end() -> None:
    d = drive(n=100, seed=2)
    assert (_limit_in_zone(d) <= BOUND + 1e-9).all()
    assert (d.max_speed_in(d.zone_start_m, d.zone_end_m) <= kmh_to_mps(12.0)).all()
    assert (d.first_release_x_past(d.zone_start_m, BOUND) >= d.zone_end_m).all()


@pytest.mark.xfail(
    strict=True,
    reason="controller finding (reported): on a site that matches its own model the "
    "radio-only belief releases about 2 in 1000 vehicles before the zone's end, "
    "where eps = 1e-4 allows 0.2",
)
def test_on_radio_alone_at_most_one_in_a_thousand_is_released_in_the_zone() -> None:
    early = 0
    for seed in range(100, 105):
        d = drive(n=400, seed=seed)
        early += int((d.first_release_x_past(d.zone_start_m, BOUND) < d.zone_end_m).sum())
    assert early <= 2


def test_rule_1_the_limit_never_falls_faster_than_max_decel() -> None:
    p = params()
    d = drive(p, n=50, seed=3)
    prev = np.vstack([np.full(d.limit_mps.shape[1], RELEASE), d.limit_mps[:-1]])
    floor = np.minimum(prev, d.v_mps) - p.max_decel_mps2 * 0.1
    assert (d.limit_mps >= floor - 1e-9).all()
    assert (d.limit_mps < RELEASE).any()  # it did brake


@pytest.mark.parametrize("rate_hz", [10.0, 50.0])
def test_rule_1_holds_at_any_tick_rate(rate_hz: float) -> None:
    # A frame strong enough that the zone could be right here: the envelope
    # wants 0 at once; rule 1 lets the limit fall at max_decel over each tick.
    p = IvuParams()
    st = init_state(1, p)
    st.no_pole_before(0.0)
    dt = 1.0 / rate_hz
    lims = []
    for k in range(int(2.0 * rate_hz)):
        fr = Frames.make([0], rsu_id=3, rssi_dbm=-45.0)
        inp = TickInputs.make(1, time_s=k * dt, speed_mps=30.0, odometer_m=30.0 * dt * k, frames=fr)
        _, c = step(st, inp, p)
        lims.append(float(c.limit_mps[0]))
    fall = -np.diff(lims) / dt
    assert fall.max() <= p.max_decel_mps2 + 1e-6
    assert fall.max() > 0.5 * p.max_decel_mps2  # it did brake, at about the rule's rate


def test_a_served_rsu_is_not_braked_for_again_once_released() -> None:
    # The RSU is still heard from behind for hundreds of metres past the zone.
    d = drive(n=40, seed=4, marker_before_zone_m=200.0, stop_at_m=1500.0)
    for j in range(d.x_m.shape[1]):
        k = int(np.argmax((d.x_m[:, j] > d.zone_end_m) & (d.limit_mps[:, j] == RELEASE)))
        assert k > 0
        assert (d.limit_mps[k:, j] == RELEASE).all()


def test_two_zones_250_m_apart_are_both_served() -> None:
    # Two RSUs of the same model, poles at 1000 and 1250 m, zones 80 m past each,
    # markers 200 m before each zone; both heard at once for most of the way.
    p = params(tables=site_tables(ids=(7, 8)))
    n, dt = 20, 0.1
    rng = np.random.default_rng(21)
    st = init_state(n, p)
    st.no_pole_before(0.0)
    x = np.zeros(n)
    v = np.full(n, kmh_to_mps(100.0))
    poles = {7: 1000.0, 8: 1250.0}
    shadow = {r: rng.normal(0.0, 3.0, n) for r in poles}
    marked = {r: np.zeros(n, dtype=bool) for r in poles}
    fastest = {r: np.zeros(n) for r in poles}
    for k in range(3000):
        veh, rid, rssi = [], [], []
        mk_id, mk_odo = np.full(n, -1), np.full(n, np.nan)
        for r, pole in poles.items():
            shadow[r] = 0.99 * shadow[r] + math.sqrt(1 - 0.99**2) * rng.normal(0.0, 3.0, n)
            y = -40.0 - 20.0 * np.log10(np.hypot(x - pole, 6.0)) + shadow[r]
            y += rng.normal(0.0, 2.0, n)
            heard = np.flatnonzero(y > p.detect_dbm)
            veh += heard.tolist()
            rid += [r] * heard.size
            rssi += y[heard].tolist()
            passed = ~marked[r] & (x >= pole - 120.0)
            mk_id = np.where(passed, r, mk_id)
            mk_odo = np.where(passed, pole - 120.0, mk_odo)
            marked[r] |= passed
        fr = Frames.make(veh, rsu_id=rid, rssi_dbm=rssi, marker_offset_m=200.0)
        inp = TickInputs.make(
            n, time_s=k * dt, speed_mps=v, odometer_m=x, frames=fr,
            marker_rsu_id=mk_id, marker_odometer_m=mk_odo,
        )  # fmt: skip
        st, c = step(st, inp, p)
        for r, pole in poles.items():
            inside = (x >= pole + 80.0) & (x <= pole + 100.0)
            fastest[r] = np.maximum(fastest[r], np.where(inside, v, 0.0))
        v = np.clip(np.minimum(c.limit_mps, kmh_to_mps(100.0)), v - 0.7, v + 0.2)
        x = x + v * dt
        if (x > 1400.0).all():
            break
    assert (x > 1400.0).all()
    for r in poles:
        assert (fastest[r] <= ZONE + 1e-9).all(), r
        assert (fastest[r] > 0).all(), r  # every vehicle drove through both zones
    assert (c.limit_mps == RELEASE).all()  # and released past the second


def test_the_other_carriageway_is_never_limited_when_the_heading_is_known() -> None:
    # Rule 4: with its heading (or a GNSS course) the vehicle knows the zone is not ahead.
    d = drive(n=40, seed=5, heading=-1, gnss="heading", duration_s=80.0)
    assert (d.limit_mps == RELEASE).all()
    assert (d.state == int(IvuMode.IGNORING)).any()  # it did hear the RSU, and set it aside


def test_the_other_carriageway_without_a_heading_is_slowed_at_most_mildly() -> None:
    # Without one, its belief must learn from the RSSI which carriageway it is on; the
    # envelope meanwhile allows for the zone being ahead. Nobody is braked near the
    # zone's speed, and every vehicle ends up setting the RSU aside.
    d = drive(n=40, seed=5, heading=-1, duration_s=80.0)
    assert d.limit_mps.min() > kmh_to_mps(60.0)
    assert (d.limit_mps[-1] == RELEASE).all()
    assert (d.state == int(IvuMode.IGNORING)).any(axis=0).all()


def test_the_other_carriageway_passing_the_marker_is_slowed_at_most_mildly() -> None:
    # The marker, aimed across the road, gives a fix on both carriageways: on the
    # other one it reopens the RSU already set aside, but at the weight its belief
    # had (doubted by the RSSI's failure rate) and the fix then rules the zone out.
    d = drive(n=40, seed=5, heading=-1, marker_before_zone_m=200.0, duration_s=80.0)
    assert d.limit_mps.min() > kmh_to_mps(60.0)
    assert (d.limit_mps[-1] == RELEASE).all()


def test_a_receiver_that_sounds_like_the_other_carriageway_still_stops_at_the_marker() -> None:
    # 15 dB weaker than the survey's receiver (5 deviations of the offset the model
    # allows): its RSSI is the other carriageway's (15 dB down). The marker's fix, 200 m
    # out, is evidence the RSSI did not have. Before the radio's evidence was bounded
    # after a fix (kernel._radio_reweigh), the frames that followed set the RSU aside
    # again for 7 of these 20 vehicles on their way from the marker to the zone; now
    # none, and every one meets the zone at its speed.
    d = drive(n=20, seed=11, marker_before_zone_m=200.0, receiver_offset_db=-15.0, stop_at_m=1300.0)
    assert not (d.state == int(IvuMode.IGNORING)).any()
    assert (d.max_speed_in(d.zone_start_m, d.zone_end_m) <= ZONE + 1e-9).all()


def test_an_exempt_vehicle_is_never_limited() -> None:
    d = drive(n=10, seed=7, exempt=True)
    assert (d.limit_mps == RELEASE).all()
    assert (d.state == int(IvuMode.EXEMPT)).all()


def test_the_secured_profile_never_uses_a_frame_that_fails_verification() -> None:
    d = drive(params(secured=True), n=10, seed=8, verified=False)
    assert (d.limit_mps == RELEASE).all()
    assert (d.state == int(IvuMode.LISTENING)).all()


def test_the_unsecured_profile_uses_unverified_frames() -> None:
    d = drive(params(secured=False), n=10, seed=8, verified=False, marker_before_zone_m=200.0)
    assert (_limit_in_zone(d) <= BOUND + 1e-9).all()


def test_frames_that_never_decode_mean_the_paper_fallback_zone() -> None:
    # The fallback zone is the paper's: 6 km/h over 20 m, 80 m past the pole (as here),
    # and its RSU the generic model's (as the RSSI drawn here is).
    # (The generic model is wide: vehicles crawl from hundreds of metres before the zone
    # and are held well past it; the drive runs 400 s.)
    d = drive(n=20, seed=9, decoded=False, generic_site=True, duration_s=400.0)
    assert (d.x_m[-1] > d.zone_end_m).mean() > 0.5
    assert (_limit_in_zone(d) <= BOUND + 1e-9).all()
    assert not (d.first_release_x_past(d.zone_start_m, BOUND) < d.zone_end_m).any()


def test_without_the_fallback_undecoded_frames_are_not_acted_on() -> None:
    for p in (params(fallback_enabled=False), params(secured=True)):
        d = drive(p, n=5, seed=9, decoded=False, verified=False, duration_s=60.0)
        assert (d.limit_mps == RELEASE).all()


def test_a_payload_asking_more_than_12_kmh_is_held_to_12() -> None:
    d = drive(n=20, seed=10, zone_speed_kmh=40.0, marker_before_zone_m=200.0)
    assert (d.max_speed_in(d.zone_start_m, d.zone_end_m) <= kmh_to_mps(12.0) + 1e-9).all()


def test_modes_follow_an_approach_and_transitions_are_logged() -> None:
    p = params()
    st = init_state(1, p)
    st.no_pole_before(0.0)
    seen: list[tuple[IvuMode, IvuMode]] = []
    x, v = 0.0, kmh_to_mps(100.0)
    for k in range(2000):
        r = -40.0 - 20.0 * math.log10(math.hypot(x - 1000.0, 6.0))
        fr = Frames.make([0], rsu_id=RSU_ID, rssi_dbm=r, marker_offset_m=200.0)
        mk = (
            {"marker_rsu_id": RSU_ID, "marker_odometer_m": 880.0}
            if x >= 880.0 > x - v * 0.1
            else {}
        )
        inp = TickInputs.make(1, time_s=k * 0.1, speed_mps=v, odometer_m=x, frames=fr, **mk)
        st, c = step(st, inp, p)
        seen += [(t.from_mode, t.to_mode) for t in transitions(c)]
        v = min(max(float(c.limit_mps[0]), v - 0.7), kmh_to_mps(100.0))
        x += v * 0.1
        if x > 1300.0:
            break
    # Heard, the vehicle is limited at once (BRAKING; RANGING if the envelope allows the
    # release speed), in the zone, released past it, and the RSU set aside.
    assert seen[0][0] == IvuMode.LISTENING
    assert seen[0][1] in (IvuMode.RANGING, IvuMode.BRAKING)
    got = [b for _, b in seen]
    assert got[-2:] == [IvuMode.RELEASED, IvuMode.LISTENING]
    assert IvuMode.ZONE in got
    last_zone = len(got) - 1 - got[::-1].index(IvuMode.ZONE)
    assert got.index(IvuMode.BRAKING) < got.index(IvuMode.ZONE)
    assert got[last_zone + 1] == IvuMode.RELEASED
    assert all(a != b for a, b in seen)


def test_rows_of_a_batch_do_not_depend_on_each_other() -> None:
    # A batch of five and each vehicle alone give the same commands, bit for bit.
    p = params()
    rng = np.random.default_rng(0)
    n, ticks = 5, 400
    x0 = rng.uniform(0.0, 600.0, n)
    batch = init_state(n, p)
    alone = [init_state(1, p) for _ in range(n)]
    for k in range(ticks):
        x = x0 + kmh_to_mps(80.0) * 0.1 * k
        r = -40.0 - 20.0 * np.log10(np.hypot(x - 1000.0, 6.0)) + rng.normal(0.0, 3.0, n)
        heard = np.flatnonzero(rng.random(n) < 0.8)
        fr = Frames.make(heard, rsu_id=RSU_ID, rssi_dbm=r[heard])
        inp = TickInputs.make(
            n, time_s=0.1 * k, speed_mps=kmh_to_mps(80.0), odometer_m=x, frames=fr
        )
        _, cb = step(batch, inp, p)
        for j in range(n):
            h = [0] if j in heard else []
            fj = Frames.make(h, rsu_id=RSU_ID, rssi_dbm=r[j] if h else np.nan)
            one = TickInputs.make(
                1, time_s=0.1 * k, speed_mps=kmh_to_mps(80.0), odometer_m=x[j], frames=fj
            )
            _, cj = step(alone[j], one, p)
            assert cj.limit_mps[0] == cb.limit_mps[j]
            assert cj.state[0] == cb.state[j]
    assert (batch.limit_mps < RELEASE).any()


def test_inputs_of_the_wrong_shape_are_rejected() -> None:
    with pytest.raises(ParameterError, match="speed_mps"):
        TickInputs.make(3, time_s=0.0, speed_mps=np.zeros(2), odometer_m=0.0)
    with pytest.raises(ParameterError, match=r"frames\.vehicle"):
        TickInputs.make(2, time_s=0.0, speed_mps=0.0, odometer_m=0.0, frames=Frames.make([2]))
    with pytest.raises(ParameterError, match="Frames field"):
        Frames.make([0], rssi=-50.0)


def test_frames_are_sorted_by_vehicle() -> None:
    fr = Frames.make([2, 0, 1], rssi_dbm=[-52.0, -50.0, -51.0])
    assert fr.vehicle.tolist() == [0, 1, 2]
    assert fr.rssi_dbm.tolist() == [-50.0, -51.0, -52.0]


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("eps", 0.5),
        ("plan_decel_mps2", 20.0),
        ("limiter_lag_s", -1.0),
        ("rssi_tempering", 0.0),
        ("gnss_gate", math.nan),
        ("secured", 1),
        ("zone_speed_risk", 1e-9),
    ],
)
def test_bad_params_name_the_field(field: str, value: object) -> None:
    with pytest.raises(ParameterError, match=field):
        IvuParams(**{field: value})


def test_plan_decel_may_not_exceed_max_decel() -> None:
    with pytest.raises(ParameterError, match="plan_decel_mps2"):
        IvuParams(plan_decel_mps2=6.0, max_decel_mps2=5.0)


def test_a_frame_is_placed_where_it_was_heard() -> None:
    # The same frames, once at the tick's odometer and once heard 3 m before
    # it (a receiver whose frames arrive between ticks): the pole, and the
    # distance to the zone, move back by those 3 m.
    p = params()
    rng = np.random.default_rng(5)
    pole = 900.0
    dists = []
    for back in (None, 3.0):
        st = init_state(1, p)
        st.no_pole_before(0.0)
        d = math.nan
        for k in range(260):
            x = 3.0 * k
            rssi = float(np.interp(x - pole, [-900, -300, -100, -20, 0], [-95, -80, -70, -58, -50]))
            fields = {"rsu_id": RSU_ID, "rssi_dbm": rssi + rng.normal(0.0, 0.5)}
            if back is not None:
                fields["odometer_m"] = x - back
            inp = TickInputs.make(
                1, time_s=0.1 * k, speed_mps=30.0, odometer_m=x, frames=Frames.make([0], **fields)
            )
            _, c = step(st, inp, p)
            d = float(c.distance_estimate_m[0])
        dists.append(d)
        rng = np.random.default_rng(5)  # the same noise for both
    assert math.isfinite(dists[0])
    assert dists[0] - dists[1] == pytest.approx(3.0, abs=0.75)


def test_a_frame_odometer_equal_to_the_tick_changes_nothing() -> None:
    p = params()
    outs = []
    for given in (False, True):
        st = init_state(1, p)
        st.no_pole_before(0.0)
        lims = []
        for k in range(120):
            x = 3.0 * k
            fields = {"rsu_id": RSU_ID, "rssi_dbm": -90.0 + 0.1 * k}
            if given:
                fields["odometer_m"] = x
            inp = TickInputs.make(
                1, time_s=0.1 * k, speed_mps=30.0, odometer_m=x, frames=Frames.make([0], **fields)
            )
            _, c = step(st, inp, p)
            lims.append((float(c.limit_mps[0]), float(c.distance_estimate_m[0])))
        outs.append(lims)
    assert outs[0] == outs[1]
