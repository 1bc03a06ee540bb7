"""Two-stage braking: the approach speed on a wide bound, the zone speed near the RSU."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from rfbump.ivu.controller import IvuParams

from .conftest import drive

RSU_M = 500.0
ZONE = (580.0, 20.0)  # the paper's zone: 80 m past the RSU, 20 m long


def _biased(bias_db: float) -> IvuParams:
    """Two stages, the path-loss intercept off by ``bias_db`` (a miscalibrated IVU)."""
    p = IvuParams(two_stage=True)
    return replace(p, pathloss=replace(p.pathloss, rssi_1m_dbm=p.pathloss.rssi_1m_dbm + bias_db))


def _speed_kmh(d, lo_m: float, hi_m: float) -> np.ndarray:  # type: ignore[no-untyped-def]
    x = d.x_m[:, 0]
    return d.v_mps[(x > lo_m) & (x < hi_m), 0] * 3.6


@pytest.mark.parametrize("bias_db", [-6.0, 0.0, 6.0])
def test_every_vehicle_reaches_the_zone_speed_and_is_released(bias_db: float) -> None:
    d = drive(_biased(bias_db), n=4, sigma_db=3.0, seed=2, duration_s=200.0)
    assert (d.zone_max_speed_kmh(*ZONE) <= 12.0).all()
    assert (d.limit_mps[-1] >= IvuParams().release_limit_mps - 1e-9).all()


def _early(two: bool) -> IvuParams:
    """An IVU that brakes on a far too early bound (k_sigma = 4)."""
    return IvuParams(two_stage=two, k_sigma=4.0)


def test_an_early_estimate_holds_the_approach_speed_not_the_zone_speed() -> None:
    # One stage holds the zone speed from far out (and crawls); two stages hold
    # the approach speed until the RSSI peak, then the zone speed.
    one = drive(_early(False), sigma_db=3.0, seed=1, duration_s=200.0)
    two = drive(_early(True), sigma_db=3.0, seed=1, duration_s=200.0)
    va_kmh = IvuParams().approach_speed_mps * 3.6
    assert np.median(_speed_kmh(one, 300.0, 450.0)) < 12.0
    seg = _speed_kmh(two, 300.0, 450.0)
    assert seg.min() > va_kmh - 1.0
    assert seg.max() < va_kmh + 1.0
    assert two.zone_max_speed_kmh(*ZONE).max() <= 12.0
    # ... and gets past the zone long before the one-stage IVU.
    assert two.x_m[-1, 0] > 800.0 > one.x_m[-1, 0]


def test_while_braking_the_limit_stays_at_or_below_the_approach_speed() -> None:
    # From the approach speed on, until the zone's end, the limit never exceeds
    # it; it may rise (back to it) only before the RSU, never faster than the
    # release ramp.
    p = _early(True)
    for seed in range(4):
        d = drive(p, sigma_db=6.0, seed=seed, duration_s=200.0)
        lim = d.limit_mps[:, 0]
        x = d.x_m[:, 0]
        first = int(np.argmax(lim <= p.approach_speed_mps + 1e-9))
        upto = x < ZONE[0] + ZONE[1]
        assert first > 0
        assert (lim[first:][upto[first:]] <= p.approach_speed_mps + 1e-9).all()
        rising = np.flatnonzero(np.diff(lim) > 1e-9) + 1
        rising = rising[x[rising] < ZONE[0] + ZONE[1]]
        assert (x[rising] < RSU_M).all()
        assert np.diff(lim[: first + 1 + np.argmax(~upto[first:])]).max() <= (
            p.release_accel_mps2 * d.dt_s + 1e-9
        )
        assert d.zone_max_speed_kmh(*ZONE).max() <= 12.0


def test_no_lift_when_the_zone_starts_too_close_to_the_rsu() -> None:
    # A zone 20 m past its RSU may begin before the RSSI peak can be told: the
    # zone speed, once in force, stays until the zone's end.
    # (k_sigma = 4 puts the zone speed in force 370 m early: a 300 s crawl.)
    d = drive(_early(True), sigma_db=3.0, seed=1, duration_s=400.0, zone_offset_m=20.0)
    lim = d.limit_mps[:, 0]
    x = d.x_m[:, 0]
    rising = np.flatnonzero(np.diff(lim) > 1e-9) + 1
    assert rising.size > 0
    assert (x[rising] >= RSU_M + 20.0).all()
    assert d.zone_max_speed_kmh(RSU_M + 20.0, 20.0).max() <= 12.0


def _first_at_approach_speed_m(d, p: IvuParams) -> float:  # type: ignore[no-untyped-def]
    lim = d.limit_mps[:, 0]
    i = int(np.argmax(lim <= p.approach_speed_mps + 1e-9))
    assert lim[i] <= p.approach_speed_mps + 1e-9
    return float(d.x_m[i, 0])


def test_an_estimate_that_never_arms_still_starts_the_first_stage() -> None:
    # arm_sigma_m = 0: the estimate never arms. With approach_sigma_m the first
    # stage starts on a ranged track's confident approach call anyway, never
    # later than without it and, on a noisy channel, sometimes much earlier.
    gains = []
    for seed in range(4):
        runs = []
        for app_sigma in (0.0, 1e6):
            p = IvuParams(arm_sigma_m=0.0, approach_sigma_m=app_sigma)
            d = drive(p, sigma_db=6.0, seed=seed, duration_s=160.0)
            assert d.zone_max_speed_kmh(*ZONE).max() <= 12.0
            assert d.limit_mps[-1, 0] >= p.release_limit_mps - 1e-9
            runs.append(_first_at_approach_speed_m(d, p))
        gains.append(runs[0] - runs[1])
    assert min(gains) >= 0.0
    assert max(gains) > 30.0


def test_the_hard_profile_reaches_the_zone_speed_zone_margin_m_early() -> None:
    # Planning at the tyre-road limit (the hard profile binds), the zone speed is
    # reached about zone_margin_m earlier for each metre of margin, and the
    # limiter's lag moves it earlier still.
    def reached_m(margin: float, lag: float) -> float:
        p = IvuParams(zone_margin_m=margin, limiter_lag_s=lag, plan_decel_mps2=7.0, two_stage=False)
        d = drive(p, sigma_db=0.0, seed=1, duration_s=120.0)
        assert d.zone_max_speed_kmh(*ZONE).max() <= 6.0 + 1e-6
        v = d.v_mps[:, 0]
        return float(d.x_m[int(np.argmax(v <= 6 / 3.6 + 0.05)), 0])

    base = reached_m(0.0, 0.0)
    assert 7.0 <= base - reached_m(10.0, 0.0) <= 13.0
    assert 17.0 <= base - reached_m(20.0, 0.0) <= 23.0
    assert reached_m(10.0, 0.5) < reached_m(10.0, 0.0)


def test_a_cap_set_by_a_fade_gives_way_once_the_rssi_passes_its_maximum() -> None:
    # A 15 dB fade over 25 m, 80-120 m before the RSU, while the vehicle is in
    # the first stage: the smoothed RSSI falls 8 dB below its maximum and the
    # near-peak cap puts the RSU 115 m early, so the zone speed comes into force.
    # Once the recovered RSSI rises past that maximum the cap was a fade's: the
    # approach speed is allowed again up to the real peak, and the zone is still
    # crossed at the zone speed (session 4 crawled at 6 km/h from the fade on;
    # on the highway such a crawl ran into the 300 s cap just before the zone).
    from rfbump.radio.link_budget import rx_power_dbm

    from .conftest import drive_profile

    # Once the estimate puts the pole behind, the lift is to zone_lift_mps
    # (item 29); allowed the approach speed there, the vehicle keeps it.
    base = _early(True)
    va_kmh = base.approach_speed_mps * 3.6
    for p, lifted_kmh in (
        (base, base.zone_lift_mps * 3.6),
        (replace(base, zone_lift_mps=base.approach_speed_mps), va_kmh),
    ):
        for fade_at in (380.0, 400.0, 420.0):

            def rssi(x: float, fade_at: float = fade_at) -> float:
                r = float(rx_power_dbm(np.hypot(RSU_M - x, 5.0)))
                if fade_at <= x < fade_at + 25.0:
                    r -= 15.0
                return r if r > -90.0 and x < 600.0 else float("nan")

            d = drive_profile(p, rssi, x0_m=0.0, v0_mps=120 / 3.6, until_x_m=700.0)
            xa, la, ca = d.x_m, d.limit_mps * 3.6, d.near_cap_m
            first_cap = np.flatnonzero(np.isfinite(ca))
            assert first_cap.size, fade_at
            assert ca[first_cap[0]] < RSU_M - 90.0, fade_at  # the fade's cap
            after = (xa > fade_at + 60.0) & (xa < RSU_M - 5.0)
            assert la[after].min() >= lifted_kmh - 1e-6, fade_at
            assert la[(xa >= ZONE[0]) & (xa <= ZONE[0] + ZONE[1])].max() <= 6.0 + 1e-6, fade_at


@pytest.mark.parametrize("burst_db", [12.0, 20.0])
@pytest.mark.parametrize("at_m", [280.0, 320.0])
def test_a_pass_counted_from_a_shadowing_maximum_is_undone_when_the_rssi_comes_back(
    burst_db: float, at_m: float
) -> None:
    # A shadowing maximum 150-220 m before the RSU, 12-20 dB above the link,
    # and the rest of the approach 15 dB under it: the estimate takes the burst
    # for the pole, the pass detector fires just past it and the vehicle is
    # released 80-140 m before the zone. When the RSU it was released from
    # comes back within near_drop_db of that maximum, the episode is reopened:
    # the zone is crossed at the zone speed and the vehicle released past it
    # (without the rule, 84-99 km/h in the zone on all four).
    from rfbump.radio.link_budget import rx_power_dbm

    from .conftest import drive_profile

    p = IvuParams(two_stage=True)

    def rssi(x: float) -> float:
        r = float(rx_power_dbm(np.hypot(RSU_M - x, 5.0)))
        r += burst_db if at_m <= x < at_m + 30.0 else (-15.0 if x >= at_m + 30.0 else 0.0)
        return r if r > -95.0 and x < 600.0 else float("nan")

    d = drive_profile(p, rssi, x0_m=0.0, v0_mps=120 / 3.6, until_x_m=700.0)
    xa, la = d.x_m, d.limit_mps * 3.6
    assert la[(xa >= ZONE[0]) & (xa <= ZONE[0] + ZONE[1])].max() <= 6.0 + 1e-6
    assert la[-1] > 6.0  # released past the zone
    assert np.all(np.diff(la[xa > ZONE[0] + ZONE[1]]) >= -1e-9)  # and not braked again


@pytest.mark.parametrize(("burst_at_m", "burst_db"), [(-100.0, 15.0), (-120.0, 16.0)])
def test_a_cap_from_a_far_shadowing_maximum_is_undone_when_the_rssi_comes_back(
    burst_at_m: float, burst_db: float
) -> None:
    # A 15-16 dB shadowing maximum 600 m before the RSU, where the vehicle
    # starts braking, then 300 m of the link 3 dB under its mean: the smoothed
    # RSSI falls 12 dB below that maximum and the near-peak cap puts the RSU
    # there, 600 m early. Once the RSSI comes back within near_drop_db of that
    # maximum, past the zone the cap implies, the cap was a fade's: the
    # approach speed is allowed again, and the zone is still crossed at the
    # zone speed (without the rule the vehicle crawls at 6 km/h until the RSSI
    # passes that maximum 100 m before the pole; from 600 m before the pole,
    # the 300 s limit released it short of the zone, which it met at 38 km/h).
    from rfbump.radio.link_budget import rx_power_dbm

    from .conftest import drive_profile

    p = IvuParams(two_stage=True)
    va_kmh = p.approach_speed_mps * 3.6

    def rssi(x: float) -> float:
        r = float(rx_power_dbm(np.hypot(RSU_M - x, 5.0)))
        if burst_at_m <= x < burst_at_m + 30.0:
            r += burst_db
        elif burst_at_m + 30.0 <= x < 200.0:
            r -= 3.0
        return r if r > -95.0 and x < 600.0 else float("nan")

    d = drive_profile(p, rssi, x0_m=-400.0, v0_mps=100 / 3.6, until_x_m=700.0, max_ticks=6000)
    xa, la, ca = d.x_m, d.limit_mps * 3.6, d.near_cap_m
    first_cap = np.flatnonzero(np.isfinite(ca))
    assert first_cap.size
    assert ca[first_cap[0]] < 0.0  # the fade's cap, 500 m early
    assert la[(xa > 0.0) & (xa < 100.0)].max() <= 6.0 + 1e-6  # held at the zone speed
    assert la[(xa > 300.0) & (xa < 400.0)].min() >= va_kmh - 1e-6  # then the approach speed
    assert la[(xa >= ZONE[0]) & (xa <= ZONE[0] + ZONE[1])].max() <= 6.0 + 1e-6
    assert la[-1] > 6.0  # released past the zone


@pytest.mark.parametrize(("drop_db", "bound_window_m"), [(6.0, 200.0), (7.5, 200.0), (6.0, 0.0)])
def test_the_first_stage_ends_where_a_maximum_would_start_the_zone(
    drop_db: float, bound_window_m: float
) -> None:
    # A yagi 20 m off the lane: past the pole the RSSI stays 6-7.5 dB under its
    # peak, never the near_drop_db (8 dB) that sets the near-peak cap, so the
    # approach speed held on to the zone (session 7's highway traces: the
    # 8 dB drop came 80 m past the pole and the zone was met at 28-30 km/h).
    # Once the smoothed RSSI is near_hold_db under a maximum near the estimate,
    # the first stage goes no further than the hard profile allows for the zone
    # that maximum would start: the zone is crossed at the zone speed.
    from rfbump.radio.link_budget import rx_power_dbm

    from .conftest import drive_profile

    p = IvuParams(two_stage=True, bound_window_m=bound_window_m)
    lateral_m = 20.0
    peak = float(rx_power_dbm(lateral_m))

    def rssi(x: float) -> float:
        r = float(rx_power_dbm(np.hypot(RSU_M - x, lateral_m))) if x < RSU_M else peak - drop_db
        return r if r > -95.0 and x < 700.0 else float("nan")

    d = drive_profile(p, rssi, x0_m=0.0, v0_mps=100 / 3.6, until_x_m=700.0)
    xa, la = d.x_m, d.limit_mps * 3.6
    assert not np.isfinite(d.near_cap_m).any()  # no cap: the drop never came
    assert la[(xa > 400.0) & (xa < 480.0)].min() >= p.approach_speed_mps * 3.6 - 1e-6
    in_zone = la[(xa >= ZONE[0]) & (xa <= ZONE[0] + ZONE[1])]
    if bound_window_m > 0.0:
        assert in_zone.max() <= 6.0 + 1e-6
    else:  # no window, no bound: into the zone at zone_lift_mps (item 29), not the zone speed
        assert in_zone.max() >= p.zone_lift_mps * 3.6 - 1e-6


def _tick(st: Any, p: IvuParams, k: int, x_m: float, v_mps: float, rssi_dbm: float) -> Any:
    """One 0.1 s tick of one vehicle at odometer ``x_m``: a frame of ``rssi_dbm`` (NaN: none)."""
    from rfbump.ivu.controller import TickInputs, step

    got = bool(np.isfinite(rssi_dbm))
    inp = TickInputs.make(
        1, time_s=k * 0.1, speed_mps=v_mps, odometer_m=x_m, frame_received=got, rssi_dbm=rssi_dbm
    )
    return step(st, inp, p)


def _yagi_track(first_heard_m: float, rise_db_per_m: float, start_over_db: float) -> Any:
    """A track begun ``first_heard_m`` before the pole, the RSSI nearly flat (rising
    ``rise_db_per_m``) into a peak 20 m before it, ``start_over_db`` above the site
    model's level 100 m from the pole, then falling 0.5 dB/m (a yagi's beam)."""
    from rfbump.ivu.ranging import FitParams

    p = IvuParams(two_stage=True, fit=FitParams(peak_offset_m=-20.0))
    level = p.pathloss.rssi_1m_dbm - 10.0 * p.pathloss.exponent * np.log10(100.0)
    top, peak_m = level + start_over_db, RSU_M - 20.0

    def rssi(x: float) -> float:
        r = top - rise_db_per_m * (peak_m - x) if x <= peak_m else top - 0.5 * (x - peak_m)
        return r if RSU_M - first_heard_m <= x < 800.0 and r > -95.0 else float("nan")

    return p, rssi


@pytest.mark.parametrize("first_heard_m", [120.0, 150.0])
@pytest.mark.parametrize("kmh", [80.0, 100.0])
def test_a_departure_called_past_a_strong_maximum_brakes_for_the_zone_ahead(
    first_heard_m: float, kmh: float
) -> None:
    # Traced on two_rsus (session 8): a switch between the two RSUs restarted
    # the acquisition 120-150 m before a pole; the RSSI rose 2-3 dB into the
    # yagi's peak, the estimate receded ahead of the vehicle, nothing braked,
    # and past the pole the direction test called a departure. The zone lies
    # 80 m past the pole: without the rule it was met at the free speed
    # (120 km/h on all four here; 83-92 km/h in the sweep). The maximum, as
    # strong as the model's RSSI 100 m from the pole and 100+ m into the track,
    # places the pole: the zone is crossed at the zone speed, the vehicle
    # released past it and not braked again.
    from .conftest import drive_profile

    p, rssi = _yagi_track(first_heard_m, 0.02, 2.0)
    d = drive_profile(p, rssi, x0_m=RSU_M - first_heard_m - 50.0, v0_mps=kmh / 3.6, until_x_m=800.0)
    xa, la = d.x_m, d.limit_mps * 3.6
    assert la[(xa >= ZONE[0]) & (xa <= ZONE[0] + ZONE[1])].max() <= 6.0 + 1e-6
    past = xa > ZONE[0] + ZONE[1]
    assert np.all(np.diff(la[past]) >= -1e-9)  # not braked again past the zone
    assert la[-1] > kmh  # released


@pytest.mark.parametrize("first_heard_m", [0.0, -20.0])
def test_a_departure_from_a_tracks_first_maximum_places_no_pole(first_heard_m: float) -> None:
    # A track begun at or past the pole, its RSSI falling from its first frame:
    # a departure, whatever its strength (a first maximum is no evidence of
    # where the pole was). The vehicle is never limited.
    from .conftest import drive_profile

    p, rssi = _yagi_track(first_heard_m, 0.0, 12.0)
    d = drive_profile(p, rssi, x0_m=RSU_M - first_heard_m - 50.0, v0_mps=80 / 3.6, until_x_m=800.0)
    assert d.limit_mps.min() * 3.6 >= 120.0 - 1e-6


@pytest.mark.parametrize("max_limited_s", [30.0, 40.0, 50.0])
def test_the_zone_is_held_when_the_episode_times_out_before_it(max_limited_s: float) -> None:
    # The episode's time limit runs out after the peak's fix but before the
    # zone (traced on two_rsus, session 8: a fade's crawl of 298 s, the real
    # peak fixed 35-40 m before the zone). The zone is handed to the odometric
    # hold, which outlasts the limit by the time to cross the rest of the zone:
    # it is crossed at the zone speed (before: released, and met at 48, 38 and
    # 25 km/h here).
    from rfbump.radio.link_budget import rx_power_dbm

    from .conftest import drive_profile

    p = IvuParams(two_stage=True, max_limited_s=max_limited_s)

    def rssi(x: float) -> float:
        r = float(rx_power_dbm(np.hypot(RSU_M - x, 5.0)))
        return r if r > -95.0 and x < 800.0 else float("nan")

    d = drive_profile(p, rssi, x0_m=0.0, v0_mps=100 / 3.6, until_x_m=800.0, max_ticks=20000)
    xa, la = d.x_m, d.limit_mps * 3.6
    assert np.isfinite(d.near_cap_m).any()  # the peak was fixed before the timeout
    assert la[(xa >= ZONE[0]) & (xa <= ZONE[0] + ZONE[1])].max() <= 6.0 + 1e-6
    assert la[-1] > 6.0  # released past the zone


@pytest.mark.parametrize("peak_late_m", [45.0, 60.0])
def test_the_near_bound_stands_peak_late_m_before_the_cap(peak_late_m: float) -> None:
    # The RSSI's maximum 25 m past the pole where the site's peak lies 20 m
    # before it: the cap comes 45 m late (session 9's traces of the million
    # sweep: caps 29-45 m late, the zone met at 13-30 km/h). The IVU's
    # intercept is 10 dB high, so the filter puts the RSU farther on and its own
    # near bound stands only 38 m before the cap, as in those traces (there: the
    # k_sigma peak sigmas, 16 m). The survey's ``peak_late_m`` puts the near
    # bound that far before the cap, and the zone speed is reached earlier.
    from rfbump.ivu.ranging import FitParams
    from rfbump.radio.link_budget import rx_power_dbm

    from .conftest import drive_profile

    peak_m = RSU_M + 25.0
    top = float(rx_power_dbm(5.0))

    def rssi(x: float) -> float:
        if x <= peak_m:
            r = float(rx_power_dbm(np.hypot(peak_m - x, 5.0)))
        else:
            r = top - 2.0 * (x - peak_m)
        return r if r > -95.0 and x < 800.0 else float("nan")

    def run(late_m: float) -> tuple[float, float]:
        """The least distance from the cap to the near bound once the cap is set, and
        where the limit first reaches the zone speed [m]."""
        p = IvuParams(two_stage=True, fit=FitParams(peak_offset_m=-20.0, peak_late_m=late_m))
        p = replace(p, pathloss=replace(p.pathloss, rssi_1m_dbm=p.pathloss.rssi_1m_dbm + 10.0))
        d = drive_profile(p, rssi, x0_m=0.0, v0_mps=100 / 3.6, until_x_m=800.0)
        capped = np.isfinite(d.near_cap_m)
        assert capped.any()
        lead = float(np.min(d.near_cap_m[capped] - d.rsu_low_m[capped]))
        slow = float(d.x_m[np.flatnonzero(d.limit_mps <= 6.0 / 3.6 + 1e-9)[0]])
        return lead, slow

    lead0, slow0 = run(0.0)
    lead, slow = run(peak_late_m)
    assert lead0 < 40.0  # the filter's own bound: the rule is not vacuous here
    assert lead == pytest.approx(peak_late_m, abs=1e-6)
    assert slow < slow0 - 5.0


def test_no_braking_starts_past_the_zone_the_pass_implies() -> None:
    # A vehicle queued through the zone at 6 km/h, never limited before it (the
    # IVU's intercept 30 dB high, so the estimate stays ahead, and the RSSI
    # falling only 0.3 dB/m past the pole, so no near-peak cap): once the pass
    # is counted, the zone counted from the pass point itself lay just ahead,
    # and the vehicle was braked 90 m past the zone (session 9's trace in the
    # highway's traffic: 80 m past it). No braking starts past the zone that
    # the pass implies as the release counts it, the pass point less its credit.
    from rfbump.radio.link_budget import rx_power_dbm

    from .conftest import drive_profile

    p = IvuParams(two_stage=True)
    p = replace(p, pathloss=replace(p.pathloss, rssi_1m_dbm=p.pathloss.rssi_1m_dbm + 30.0))
    top = float(rx_power_dbm(5.0))

    def rssi(x: float) -> float:
        fall = top - 0.3 * (x - RSU_M)
        r = float(rx_power_dbm(np.hypot(RSU_M - x, 5.0))) if x <= RSU_M else fall
        return r if r > -95.0 and x < 900.0 else float("nan")

    d = drive_profile(
        p, rssi, x0_m=RSU_M - 400.0, v0_mps=6 / 3.6, until_x_m=800.0, max_ticks=100_000
    )
    assert d.x_m.max() > 790.0
    assert (d.limit_mps >= p.release_limit_mps - 1e-9).all()  # never limited


@pytest.mark.parametrize(
    ("fall_db_per_m", "free_at_m"), [(0.3, 150.0), (0.2, 180.0), (0.15, 220.0)]
)
def test_no_braking_starts_past_the_zone_the_maximum_implies(
    fall_db_per_m: float, free_at_m: float
) -> None:
    # As above, but the queue moves on 150-220 m past the pole and the vehicle
    # speeds up. The slower the RSSI falls, the later the pass (112-186 m past
    # the pole), and the zone counted from the pass point less its credit lies
    # ahead again: the vehicle was braked 74-247 m past the pole, 0-147 m past
    # the zone (before item 30; session 11's trace in the highway's traffic:
    # the pass 124 m past the pole and 172 m past the RSSI's maximum, braked
    # 74 m past the zone). Past the late end of the zone that the maximum
    # implies, once the pass is counted, no braking starts.
    from rfbump.ivu.controller import init_state
    from rfbump.radio.link_budget import rx_power_dbm

    from .conftest import follow_limit

    p = IvuParams(two_stage=True)
    p = replace(p, pathloss=replace(p.pathloss, rssi_1m_dbm=p.pathloss.rssi_1m_dbm + 30.0))
    top = float(rx_power_dbm(5.0))
    st = init_state(1, p)
    x, v = RSU_M - 400.0, 6 / 3.6
    limits, passed = [], False
    for k in range(50_000):
        if x <= RSU_M:
            r = float(rx_power_dbm(np.hypot(RSU_M - x, 5.0)))
        else:
            r = top - fall_db_per_m * (x - RSU_M)
        st, c = _tick(st, p, k, x, v, r if r > -95.0 and x < 1000.0 else np.nan)
        passed = passed or bool(np.isfinite(st.passed_m[0]))
        limits.append(float(c.limit_mps[0]))
        cruise = 6 / 3.6 if x < RSU_M + free_at_m else 80 / 3.6
        v = float(follow_limit(v, c.limit_mps[0], cruise, 0.1))
        x += v * 0.1
        if x > 1000.0:
            break
    assert x > 1000.0
    assert passed
    assert min(limits) >= p.release_limit_mps - 1e-9  # never limited


@pytest.mark.parametrize("max_limited_s", [30.0, 40.0, 50.0])
def test_a_timeout_holds_the_zone_of_the_maximum_that_superseded_a_fades_cap(
    max_limited_s: float,
) -> None:
    # A fade's near-peak cap 450 m before the RSU stands (set here by hand once
    # braking: its dip never went deep enough to undo it). The RSSI then rises
    # past its maximum, which supersedes the cap, and peaks at the pole; the
    # episode's time limit runs out after that peak but before the zone. The
    # zone held on the timeout is the superseding maximum's, not the fade's,
    # which lies behind: the zone is crossed at the zone speed (on 904d5e3 the
    # vehicle was released and met it at 48, 38 and 24 km/h; session 10's
    # trace of the highway's run 0 of the million sweep: 17 km/h).
    from rfbump.ivu.controller import IvuMode, init_state
    from rfbump.radio.link_budget import rx_power_dbm

    from .conftest import follow_limit

    # The approach speed allowed back past the estimated pole, as before item
    # 29: held to zone_lift_mps (12 km/h) instead, the vehicle crawls and the
    # 30 s limit runs out before the RSSI peak, which this test is not about
    # (at the default 300 s limit, that takes a crawl of 1 km).
    p = IvuParams(two_stage=True, max_limited_s=max_limited_s)
    p = replace(p, zone_lift_mps=p.approach_speed_mps)
    st = init_state(1, p)
    x, v, forced = 0.0, 100 / 3.6, False
    xs, vs = [], []
    for k in range(20000):
        r = float(rx_power_dbm(np.hypot(RSU_M - x, 5.0)))
        st, c = _tick(st, p, k, x, v, r if r > -95.0 and x < 800.0 else np.nan)
        if not forced and x > 150.0 and int(st.mode[0]) in (IvuMode.BRAKING, IvuMode.ZONE):
            st.near_cap_m[0] = 50.0
            forced = True
        xs.append(x)
        vs.append(v * 3.6)
        v = float(follow_limit(v, c.limit_mps[0], 100 / 3.6, 0.1))
        x += v * 0.1
        if x > 700.0:
            break
    xa, va = np.array(xs), np.array(vs)
    assert forced
    assert va[(xa >= ZONE[0]) & (xa <= ZONE[0] + ZONE[1])].max() <= 6.0 + 1e-6
    assert va[-1] > 6.0  # released past the zone


@pytest.mark.parametrize(("drop_at_m", "drop_db"), [(565.0, 4.0), (570.0, 4.0), (570.0, 10.0)])
@pytest.mark.parametrize("zone_lift_kmh", [12.0, 100.0])
def test_past_the_estimated_pole_a_rising_rssi_lifts_the_limit_no_higher_than_zone_lift(
    drop_at_m: float, drop_db: float, zone_lift_kmh: float
) -> None:
    # A fade 100 m before the RSU sets a near-peak cap whose zone puts the
    # vehicle inside the estimate's zone long before the pole. The RSSI then
    # rises past the fade's maximum (the cap was a fade's) and keeps rising
    # until 45 m past the pole, as on the two-ray wet road (session 10's trace
    # of the million sweep's run 6: new maxima up to 46 m past the pole, a
    # 3 dB fall 12 m before the zone), then drops 10-15 m before the zone. A
    # truck braking at 4 m/s^2. Once the estimate puts the pole behind (the
    # direction test calls the RSU passed), the rising RSSI lifts the limit no
    # higher than zone_lift_mps (12 km/h), and the zone is met at the zone
    # speed; with the approach speed allowed there (zone_lift_mps above it, as
    # before item 29) the zone is met at 17-27 km/h.
    from rfbump.radio.link_budget import rx_power_dbm

    from .conftest import drive_profile

    p = IvuParams(two_stage=True, k_sigma=4.0, zone_lift_mps=zone_lift_kmh / 3.6)

    def rssi(x: float) -> float:
        r = float(rx_power_dbm(np.hypot(RSU_M + 45.0 - x, 5.0)))
        if 400.0 <= x < 425.0:
            r -= 15.0  # the fade
        if x >= drop_at_m:
            r -= drop_db
        return r if r > -90.0 and x < 650.0 else float("nan")

    d = drive_profile(p, rssi, x0_m=0.0, v0_mps=100 / 3.6, until_x_m=900.0, decel_mps2=4.0)
    xa, la, va = d.x_m, d.limit_mps * 3.6, d.v_mps * 3.6
    assert np.nanmin(d.near_cap_m) < RSU_M - 90.0  # the fade's cap
    va_kmh = p.approach_speed_mps * 3.6
    assert la[(xa > 466.0) & (xa < 476.0)].min() >= va_kmh - 1e-6  # lifted: pole ahead
    lifted = la[(xa > drop_at_m - 25.0) & (xa < drop_at_m)].max()  # past it, RSSI rising
    zone = va[(xa >= ZONE[0]) & (xa <= ZONE[0] + ZONE[1])].max()
    if zone_lift_kmh < va_kmh:
        assert lifted <= zone_lift_kmh + 1e-6
        assert zone <= 6.0 + 1e-6
    else:
        assert lifted >= va_kmh - 1e-6
        assert zone > 12.0
    assert la[-1] > 6.0  # released past the zone
