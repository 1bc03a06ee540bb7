"""The commissioning survey: fitted from the drives' log alone."""

from __future__ import annotations

import dataclasses
import json
import tomllib
from dataclasses import replace

import numpy as np
import pytest

from rfbump import scenarios
from rfbump.radio.antenna import YagiPattern
from rfbump.radio.channel import ChannelParams, mean_rx_power_dbm
from rfbump.radio.pathloss import PathlossParams
from rfbump.sim.scenario import Scenario
from rfbump.sim.survey import (
    SurveyLog,
    drive_survey,
    fit_survey,
    parse_survey,
    survey_error,
    survey_mapping,
    survey_site,
)
from rfbump.sim.toml_out import dumps


def _quiet_site(pathloss: str = "log_distance", exponent: float = 2.7) -> Scenario:
    """The paper's site on a log-distance channel with no noise at all, an isotropic-ish RSU."""
    base = scenarios.load("paper")
    rsu = base.rsus[0]
    tx = replace(
        rsu.tx,
        antenna=YagiPattern(
            gain_dbi=15.0, beamwidth_deg=360.0, vertical_beamwidth_deg=360.0, front_to_back_db=0.0
        ),
    )
    ch = ChannelParams(
        pathloss=PathlossParams(model=pathloss, exponent=exponent),
        shadowing_db=0.0,
        frame=base.channel.frame,
    )
    return replace(base, rsus=(replace(rsu, tx=tx),), channel=ch)


def test_on_a_noise_free_site_it_recovers_the_path_loss_and_the_peak() -> None:
    sc = _quiet_site()
    sv = survey_site(sc, drives=2, seed=4)
    (r,) = sv.rsus
    # The truth, for the check only: the median link's own log-distance fit.
    tx = sc.rsus[0].tx
    u = -np.arange(40.0, 500.0, 2.0)
    y = sc.lanes_forward_m[0]
    truth = mean_rx_power_dbm(sc.channel, tx, tx.x_m + u, np.full(u.size, y))
    h = np.hypot(y - tx.y_m, sc.channel.rx_height_m - tx.height_m)
    design = np.column_stack([np.ones(u.size), -10 * np.log10(np.hypot(u, h))])
    (a, n), *_ = np.linalg.lstsq(design, truth, rcond=None)
    assert r.exponent == pytest.approx(n, abs=0.05)
    assert r.rssi_1m_dbm == pytest.approx(a, abs=1.0)
    assert r.fit_sigma_db < 0.3
    # An isotropic pattern over a flat road peaks at the pole (the bin that holds it,
    # give or take the survey receiver's metre of error).
    assert abs(r.peak_u_m) <= 1.5
    # No noise: nothing correlated or white left about the profile.
    assert r.shadow_db < 0.3
    assert r.fade_db < 0.3


def test_with_noise_its_error_is_reported_and_bounded() -> None:
    sc = scenarios.load("highway")
    sv = survey_site(sc, drives=3, seed=9)
    err = survey_error(sv, sc)
    assert set(err) == {
        "profile_rms_db",
        "peak_error_m",
        "shadow_error_db",
        "decorrelation_error_m",
    }
    assert all(np.isfinite(v) for v in err.values())
    # 3 dB of traffic shadowing and 6 dB K Rician fading, three drives a lane.
    assert 0.5 < err["profile_rms_db"] < 6.0
    assert err["shadow_error_db"] < 2.0
    for r in sv.rsus:
        assert 1.5 < r.exponent < 2.6
        assert r.range_m > 500.0
        assert -60.0 < r.peak_u_m < 0.0  # a yagi aimed back down the road peaks before its pole


def test_it_never_reads_the_simulators_truth() -> None:
    sc = scenarios.load("two_rsus")
    log = drive_survey(sc, drives=2, seed=3)

    # The log holds numbers only: no scenario, channel or antenna reaches the fit.
    def _walk(obj: object) -> None:
        assert not isinstance(obj, Scenario | ChannelParams | YagiPattern)
        if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
            for f in dataclasses.fields(obj):
                _walk(getattr(obj, f.name))
        elif isinstance(obj, tuple | list):
            for x in obj:
                _walk(x)
        elif isinstance(obj, dict):
            for x in obj.values():
                _walk(x)

    _walk(log)
    assert isinstance(log, SurveyLog)
    # The same log gives the same table, whatever else the process knows.
    a = fit_survey(log)
    b = fit_survey(replace(log, site="anything"))
    assert json.dumps(survey_mapping(a)["rsus"]) == json.dumps(survey_mapping(b)["rsus"])
    # Positions are logged with the survey receiver's error, not the truth.
    assert not np.allclose(log.rsus[0].pole_x_m, sc.rsus[0].tx.x_m, atol=1e-6)


def test_the_site_table_reads_back_from_toml() -> None:
    sv = survey_site(scenarios.load("highway"), drives=2, seed=1)
    back = parse_survey(tomllib.loads(dumps(survey_mapping(sv))))
    assert json.dumps(survey_mapping(back)) == json.dumps(survey_mapping(sv))
    r = back.rsus[0]
    assert r.served.at(np.array([r.peak_u_m]))[0] == pytest.approx(r.peak_dbm, abs=1e-9)


def test_the_drives_are_not_the_runs_vehicles() -> None:
    sc = scenarios.load("highway")
    a = drive_survey(sc, drives=1, seed=1)
    b = drive_survey(sc, drives=1, seed=2)
    assert not np.array_equal(a.frames["rssi_dbm"][:50], b.frames["rssi_dbm"][:50])
