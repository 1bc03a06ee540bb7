"""The IVU controller: states, transitions, safety rules, fallback."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfbump import paper
from rfbump.errors import ParameterError
from rfbump.ivu import kernel
from rfbump.ivu.controller import (
    IvuMode,
    IvuParams,
    TickInputs,
    init_state,
    step,
    transitions,
)
from rfbump.radio.link_budget import rx_power_dbm

ESTIMATORS = ("fit", "inversion", "threshold")
ZONE_START = 500.0 + paper.RSU_BEFORE_BUMP_M


def _modes(d, i: int = 0) -> list[IvuMode]:
    seq: list[IvuMode] = []
    for _, _, a, b in d.log:
        if not seq:
            seq.append(a)
        seq.append(b)
    return seq


def test_scripted_approach_at_120_kmh_reaches_zone_at_6_kmh_and_is_released(run_drive) -> None:
    d = run_drive(IvuParams(), duration_s=200.0, hear_behind_m=300.0)
    assert d.zone_max_speed_kmh(ZONE_START, paper.ZONE_LENGTH_M)[0] <= paper.BUMP_SPEED_KMH + 1e-6
    zone_end = ZONE_START + paper.ZONE_LENGTH_M
    # The limit first rises above the zone speed (the release) past the zone's
    # end, counted from where the RSSI has fallen pass_drop_db below its
    # maximum (for this omnidirectional RSU some 60 m past it, after the
    # smoother's lag and the confirmation, then the zone's offset and length
    # from there): late by design, never early.
    held = d.x_m[:, 0] >= ZONE_START
    rising = held & (d.limit_mps[:, 0] > paper.BUMP_SPEED_KMH / 3.6 + 0.5)
    released = d.x_m[int(np.argmax(rising)), 0]
    assert rising.any()
    assert zone_end <= released <= zone_end + 150.0
    assert d.limit_mps[-1, 0] == pytest.approx(paper.MAX_SPEED_KMH / 3.6)
    seq = _modes(d)
    order = [IvuMode.LISTENING, IvuMode.ACQUIRING, IvuMode.BRAKING, IvuMode.ZONE]
    order += [IvuMode.RELEASING, IvuMode.RELEASED, IvuMode.LISTENING]
    assert [m for m in seq if m in order] == order


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_every_estimator_brakes_before_the_zone(run_drive, estimator: str) -> None:
    d = run_drive(IvuParams(estimator=estimator))
    v_zone = d.zone_max_speed_kmh(ZONE_START + 10.0, 10.0)[0]
    assert v_zone <= paper.BUMP_SPEED_MAX_KMH


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_never_commands_more_than_max_deceleration(run_drive, estimator: str) -> None:
    p = IvuParams(estimator=estimator)
    d = run_drive(p, sigma_db=4.0, n=20, seed=3)
    drop = np.minimum(d.limit_mps[:-1], d.v_mps[1:]) - d.limit_mps[1:]
    assert drop.max() <= p.max_decel_mps2 * d.dt_s + 1e-9
    assert d.limit_mps.min() < p.release_limit_mps  # it did brake


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_limit_never_rises_while_braking(run_drive, estimator: str) -> None:
    d = run_drive(IvuParams(estimator=estimator), sigma_db=4.0, n=20, seed=4)
    both = (d.state[1:] == IvuMode.BRAKING) & (d.state[:-1] == IvuMode.BRAKING)
    rise = np.diff(d.limit_mps, axis=0)
    assert both.any()
    assert rise[both].max() <= 1e-12


def test_departing_vehicle_never_brakes(run_drive) -> None:
    # Starts past the zone and drives away while still hearing the RSU.
    d = run_drive(IvuParams(), x0_m=620.0, hear_behind_m=1e9, duration_s=30.0)
    assert d.limit_mps.min() == pytest.approx(paper.MAX_SPEED_KMH / 3.6)
    assert IvuMode.DEPARTING in _modes(d)


def test_other_carriageway_never_brakes(run_drive) -> None:
    d = run_drive(IvuParams(), served_direction=False)
    assert d.limit_mps.min() == pytest.approx(paper.MAX_SPEED_KMH / 3.6)
    assert IvuMode.IGNORING in _modes(d)


def test_exempt_vehicle_is_never_limited(run_drive) -> None:
    d = run_drive(IvuParams(), exempt=True)
    assert d.limit_mps.min() == pytest.approx(paper.MAX_SPEED_KMH / 3.6)
    assert np.all(d.state == IvuMode.EXEMPT)


def test_secured_profile_ignores_frames_that_fail_verification(run_drive) -> None:
    d = run_drive(IvuParams(secured=True), verified=False)
    assert d.limit_mps.min() == pytest.approx(paper.MAX_SPEED_KMH / 3.6)
    assert np.all(d.state == IvuMode.LISTENING)


def test_unsecured_profile_acts_on_unverified_frames(run_drive) -> None:
    d = run_drive(IvuParams(secured=False), verified=False)
    assert d.limit_mps.min() < paper.BUMP_SPEED_MAX_KMH / 3.6


def test_fallback_when_payload_never_decodes(run_drive) -> None:
    d = run_drive(IvuParams(), decoded=False, duration_s=150.0)
    seq = _modes(d)
    assert IvuMode.BRAKING in seq
    assert IvuMode.RELEASED in seq
    assert IvuMode.ACQUIRING not in seq
    v = d.zone_max_speed_kmh(ZONE_START, paper.FALLBACK_ZONE_LENGTH_M)[0]
    assert v <= paper.FALLBACK_ZONE_SPEED_KMH + 1e-6
    assert d.limit_mps[-1, 0] == pytest.approx(paper.MAX_SPEED_KMH / 3.6)


def test_secured_profile_has_no_fallback(run_drive) -> None:
    d = run_drive(IvuParams(secured=True), decoded=False)
    assert d.limit_mps.min() == pytest.approx(paper.MAX_SPEED_KMH / 3.6)


def test_released_after_timeout_without_beacon(run_drive) -> None:
    p = IvuParams(beacon_timeout_s=5.0)
    # Frames stop 10 s in (braking has begun), the vehicle then stands still.
    d = run_drive(p, frames_until_s=9.0, duration_s=60.0)
    seq = _modes(d)
    assert IvuMode.BRAKING in seq
    assert IvuMode.RELEASED in seq


def test_zone_never_holds_a_stopped_vehicle_forever() -> None:
    # The vehicle stops inside the zone (traffic ahead) and keeps hearing the beacon.
    p = IvuParams(max_limited_s=60.0)
    st = init_state(1, p)
    odo = 0.0
    seen: set[int] = set()
    braking_s = lifted_s = math.nan
    for k in range(2500):
        t = k * 0.1
        v = 5.0 if odo < 385.0 else 0.0  # RSU at 300 m, zone from 380 m
        d = float(np.hypot(300.0 - odo, 5.0))
        inp = TickInputs.make(
            1, time_s=t, speed_mps=v, odometer_m=odo, frame_received=True, rssi_dbm=rx_power_dbm(d)
        )
        st, c = step(st, inp, p)
        seen.add(int(c.state[0]))
        if c.state[0] == IvuMode.BRAKING and math.isnan(braking_s):
            braking_s = t
        if IvuMode.ZONE in seen and c.limit_mps[0] > p.min_zone_speed_mps + 0.5:
            lifted_s = t if math.isnan(lifted_s) else lifted_s
        odo += v * 0.1
    assert IvuMode.ZONE in seen
    # Released by the cap; the RSU, its peak behind, is then remembered like a
    # served one, so its frames are dropped and the tracker returns to listening.
    assert IvuMode.RELEASING in seen
    assert c.state[0] in (IvuMode.RELEASING, IvuMode.RELEASED, IvuMode.LISTENING)
    assert c.limit_mps[0] > p.max_zone_speed_mps
    # The odometric hold over the rest of the zone outlasts the 60 s by no more
    # than crossing it at the zone speed takes, plus HOLD_SLACK_S (the zone's
    # late end is 25 m on from where the vehicle stopped).
    assert lifted_s <= braking_s + 60.0 + 25.0 / (6 / 3.6) + kernel.HOLD_SLACK_S + 1.0


def test_transitions_are_logged_with_intermediate_modes() -> None:
    p = IvuParams()
    st = init_state(2, p)
    inp = TickInputs.make(
        2, time_s=0.0, speed_mps=30.0, odometer_m=0.0, frame_received=[True, False], rssi_dbm=-60.0
    )
    st, c = step(st, inp, p)
    log = transitions(c)
    assert [(t.vehicle, t.from_mode, t.to_mode, t.via) for t in log] == [
        (0, IvuMode.LISTENING, IvuMode.ACQUIRING, (IvuMode.DECODING,))
    ]


def test_inputs_of_the_wrong_shape_are_rejected() -> None:
    p = IvuParams()
    st = init_state(3, p)
    with pytest.raises(ParameterError, match="speed_mps"):
        TickInputs.make(3, time_s=0.0, speed_mps=[1.0, 2.0], odometer_m=0.0)
    inp = TickInputs.make(2, time_s=0.0, speed_mps=1.0, odometer_m=0.0)
    with pytest.raises(ParameterError):
        step(st, inp, p)


@pytest.mark.parametrize(
    ("field", "value"),
    [("estimator", "magic"), ("max_decel_mps2", -1.0), ("plan_decel_mps2", 9.0), ("k_sigma", 99.0)],
)
def test_bad_params_name_the_field(field: str, value: object) -> None:
    with pytest.raises(ParameterError, match=field):
        IvuParams(**{field: value})


def test_noisy_channel_batch_reaches_the_zone_slow_and_nobody_stays_limited() -> None:
    """100 vehicles at 120 km/h, Rayleigh fading on every frame plus 4 dB shadowing.

    The IVU's model is told the channel's statistics (as a deployment would
    calibrate them). Regression floor, not a claim of perfection: at least
    90 % at or below 12 km/h over the zone, and every vehicle released.
    """
    from rfbump.ivu.controller import _paper_rssi_1m_dbm
    from rfbump.ivu.ranging import PathLossModel

    n, dt, rsu, lc, sh = 100, 0.1, 600.0, 20.0, 4.0
    sig = float(np.hypot(sh, 5.6))
    model = PathLossModel(
        rssi_1m_dbm=_paper_rssi_1m_dbm() - 2.5,  # mean of Rayleigh fading in dB
        sigma_db=sig,
        shadow_fraction=sh**2 / sig**2,
        decorrelation_m=lc,
    )
    p = IvuParams(pathloss=model)
    st = init_state(n, p)
    rng = np.random.default_rng(7)
    x = np.zeros(n)
    v = np.full(n, 120 / 3.6)
    shadow = sh * rng.standard_normal(n)
    vmax = np.zeros(n)
    for k in range(4000):
        rho = np.exp(-v * dt / lc)
        shadow = rho * shadow + np.sqrt(1 - rho**2) * sh * rng.standard_normal(n)
        r = rx_power_dbm(np.hypot(rsu - x, 5.0)) + shadow
        r = r + 10 * np.log10(rng.exponential(size=n))
        heard = (r > -90.0) & (x < rsu + 100.0)
        inp = TickInputs.make(
            n,
            time_s=k * dt,
            speed_mps=v,
            odometer_m=x,
            frame_received=heard,
            rssi_dbm=np.where(heard, r, np.nan),
        )
        st, c = step(st, inp, p)
        v = np.maximum(v + np.clip((c.limit_mps - v) / dt, -7.0, 2.0) * dt, 0.0)
        inside = (x >= rsu + 80.0) & (x <= rsu + 100.0)
        vmax = np.where(inside, np.maximum(vmax, v), vmax)
        x = x + v * dt
    assert np.mean(vmax * 3.6 <= paper.BUMP_SPEED_MAX_KMH) >= 0.9
    stuck = ~np.isclose(c.limit_mps, paper.MAX_SPEED_KMH / 3.6)
    assert not stuck.any(), (c.state[stuck], c.limit_mps[stuck], x[stuck])
