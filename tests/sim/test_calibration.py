"""The ground-truth calibration (rfbump.sim.calibration) and the IVU's detectors it surveys."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rfbump import scenarios
from rfbump.sim.calibration import (
    PASS_CREDIT_MARGIN_M,
    early_pass_draws,
    ground_truth_calibration,
    pass_fires_past_pole_m,
    peak_caps_m,
)


def test_pass_detector_on_a_closed_form_profile() -> None:
    # Flat at -50 dBm up to the pole, then falling 1 dB/m; with (almost) no
    # smoothing the detector is 10 dB down at +10 m and confirms 5 m later.
    along = np.arange(-50.0, 60.0 + 1e-9, 0.5)
    rssi = np.where(along <= 0.0, -50.0, -50.0 - along)
    fired = pass_fires_past_pole_m(along, rssi, 10.0, 1e-3, 5.0)
    assert fired == pytest.approx(15.0)
    # A dip that recovers before the confirmation distance is no pass.
    dip = np.where((along > 0.0) & (along < 13.0), -62.0, -50.0)
    assert np.isnan(pass_fires_past_pole_m(along, dip, 10.0, 1e-3, 15.0))


def test_pass_credit_is_surveyed_with_the_ivus_own_pass_detector() -> None:
    """``[ivu] pass_drop_db`` changes where the detector fires, so the credit follows it."""
    hw = scenarios.load("highway")
    default = ground_truth_calibration(hw)["pass_credit_m"]
    # (the confirmation pinned: a 12 dB drop fires in the highway's shadowing
    # before the pole, and the survey would lengthen it)
    shallow = ground_truth_calibration(
        replace(hw, ivu={"pass_drop_db": 12.0, "pass_confirm_m": 15.0})
    )["pass_credit_m"]
    # A 12 dB drop is reached sooner past the pole than a 20 dB one.
    assert shallow < default - 10.0
    explicit = ground_truth_calibration(replace(hw, ivu={"pass_drop_db": 20.0}))["pass_credit_m"]
    assert explicit == default  # 20 dB is the controller's default


def test_pass_credit_keeps_its_margin_to_the_earliest_lane() -> None:
    from rfbump.ivu.controller import IvuParams

    hw = scenarios.load("highway")
    credit = ground_truth_calibration(hw)["pass_credit_m"]
    d = IvuParams()
    # Recompute on the lanes' median profiles: the earliest firing less the margin.
    from rfbump.radio.channel import mean_rx_power_dbm

    past = np.arange(-300.0, 300.0 + 1e-9, 1.0)
    fires = []
    for r in hw.rsus:
        lanes = hw.lanes_forward_m if r.carriageway > 0 else hw.lanes_reverse_m
        for y in lanes:
            x = r.tx.x_m + r.carriageway * past
            m = np.asarray(mean_rx_power_dbm(hw.channel, r.tx, x, np.full(x.size, y)))
            fires.append(
                pass_fires_past_pole_m(
                    past, m, d.pass_drop_db, d.pass_smoothing_m, d.pass_confirm_m
                )
            )
    assert credit == pytest.approx(max(min(fires) - PASS_CREDIT_MARGIN_M, 0.0))


def test_early_pass_draws_counts_a_null_before_the_pole() -> None:
    # Flat at -50 dBm, a 25 dB null 40 m wide 100 m before the pole, then the
    # pole's fall: without noise a 15 m confirmation fires in the null in every
    # draw, a 60 m one in none; a null 10 m wide fires none at 15 m.
    along = np.arange(-300.0, 100.0 + 1e-9, 2.0)
    wide = np.where((along > -120.0) & (along < -80.0), -75.0, -50.0)
    assert early_pass_draws(along, wide, 20.0, 1e-3, 15.0, 0.0, 20.0, 0.0, 50) == 50
    assert early_pass_draws(along, wide, 20.0, 1e-3, 60.0, 0.0, 20.0, 0.0, 50) == 0
    narrow = np.where((along > -105.0) & (along < -95.0), -75.0, -50.0)
    assert early_pass_draws(along, narrow, 20.0, 1e-3, 15.0, 0.0, 20.0, 0.0, 50) == 0
    # Shadowing makes a shallower null fire in some draws, not all.
    shallow = np.where((along > -120.0) & (along < -80.0), -68.0, -50.0)
    some = early_pass_draws(along, shallow, 20.0, 1e-3, 15.0, 4.0, 20.0, 0.0, 400)
    assert 0 < some < 400


def test_the_confirmation_is_surveyed_long_enough_for_the_sites_nulls() -> None:
    # The wet road's ground reflection: a null 60-70 m before the pole, 17 dB
    # under the plateau before it; with its 4 dB of shadowing and its fading a
    # 15 m confirmation fires there in some of the survey's draws. The survey
    # lengthens it (and the credit follows); the highway keeps the default.
    from rfbump.ivu.controller import IvuParams

    wet = ground_truth_calibration(scenarios.load("wet_trucks"))
    assert wet["pass_confirm_m"] > IvuParams().pass_confirm_m
    assert "pass_confirm_m" not in ground_truth_calibration(scenarios.load("highway"))
    # An explicit [ivu] pass_confirm_m is the IVU's: not surveyed over.
    given = ground_truth_calibration(
        replace(scenarios.load("wet_trucks"), ivu={"pass_confirm_m": 15.0})
    )
    assert "pass_confirm_m" not in given
    assert given["pass_credit_m"] < wet["pass_credit_m"]


def test_peak_cap_on_a_closed_form_profile() -> None:
    # A peak 20 m before the pole, falling 0.5 dB/m either side; a stronger
    # maximum 300 m out lies outside a 150 m window. With (almost) no smoothing
    # and the site's offset of -20 m the cap is at the pole.
    along = np.arange(-400.0, 200.0 + 1e-9, 1.0)
    rssi = -50.0 - 0.5 * np.abs(along + 20.0)
    rssi = np.where(np.abs(along + 300.0) < 5.0, -40.0, rssi)
    (cap,) = peak_caps_m(along, rssi, 8.0, 1e-3, -20.0, 150.0)
    assert cap == pytest.approx(0.0, abs=1.0)
    # Without the window the far maximum is the cap's (and the RSSI has
    # fallen 8 dB under it long before the peak).
    (far,) = peak_caps_m(along, rssi, 8.0, 1e-3, -20.0, 1000.0)
    assert far == pytest.approx(-280.0, abs=6.0)
    # Shadowing spreads the caps both ways, some of them well past the pole.
    caps = peak_caps_m(
        along, rssi, 8.0, 15.0, -20.0, 150.0, shadow_db=4.0, decorrelation_m=20.0, draws=2000
    )
    assert np.isfinite(caps).all()
    assert caps.min() < -10.0
    assert caps.max() > 10.0


def test_the_survey_measures_how_late_the_cap_can_fall() -> None:
    # The survey's peak_late_m is the latest cap of its drives, where the near
    # bound must reach (session 9: caps 29-45 m past the pole crossed the zone
    # at 13-30 km/h with the near bound k_sigma sigmas of the lane spread,
    # 16 m, before them). Recomputed here on the two_rsus' lanes with the
    # survey's drives: the same 20,000 per lane, the same seeds.
    from rfbump.ivu.controller import IvuParams
    from rfbump.radio.channel import mean_rx_power_dbm
    from rfbump.sim.calibration import CONFIRM_DRAWS, _drive_grid, _fading_sigma_db, _lanes

    sc = scenarios.load("two_rsus")
    fit = ground_truth_calibration(sc)["fit"]
    k = IvuParams().k_sigma
    drive = _drive_grid()
    latest = -np.inf
    lanes = [(r, y) for r in sc.rsus for y in _lanes(sc, r.carriageway)]
    for seed, (r, y) in enumerate(lanes):
        x = r.tx.x_m + r.carriageway * drive
        profile = np.asarray(mean_rx_power_dbm(sc.channel, r.tx, x, np.full(x.size, y)))
        caps = peak_caps_m(
            drive,
            profile,
            IvuParams().near_drop_db,
            IvuParams().pass_smoothing_m,
            fit["peak_offset_m"],
            IvuParams().near_window_m,
            shadow_db=sc.channel.shadowing_db,
            decorrelation_m=sc.channel.decorrelation_m,
            fade_db=_fading_sigma_db(sc),
            draws=CONFIRM_DRAWS,
            seed=seed,
        )
        latest = max(latest, float(np.nanmax(caps)))
    assert latest > k * fit["peak_sigma_m"]  # the lane spread's sigmas would not cover it
    assert fit["peak_late_m"] == pytest.approx(latest)
    # Without shadowing or fading no cap falls past the pole (the paper's site).
    assert "peak_late_m" not in ground_truth_calibration(scenarios.load("paper"))["fit"]
