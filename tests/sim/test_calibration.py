"""The site survey (rfbump.sim.calibration): what it measures, on the detectors the IVU runs."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rfbump import scenarios
from rfbump.sim.calibration import PASS_CREDIT_MARGIN_M, pass_fires_past_pole_m, site_survey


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
    default = site_survey(hw)["pass_credit_m"]
    shallow = site_survey(replace(hw, ivu={"pass_drop_db": 12.0}))["pass_credit_m"]
    # A 12 dB drop is reached sooner past the pole than a 20 dB one.
    assert shallow < default - 10.0
    explicit = site_survey(replace(hw, ivu={"pass_drop_db": 20.0}))["pass_credit_m"]
    assert explicit == default  # 20 dB is the controller's default


def test_pass_credit_keeps_its_margin_to_the_earliest_lane() -> None:
    from rfbump.ivu.controller import IvuParams

    hw = scenarios.load("highway")
    credit = site_survey(hw)["pass_credit_m"]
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
