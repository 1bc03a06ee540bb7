"""Ranging: the paper's threshold reference estimator by hand, the path-loss model,
calibration on exact data, and the ``fit`` estimator's bank on scripted approaches."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from rfbump import paper
from rfbump.errors import ParameterError
from rfbump.ivu.filters import moving_average
from rfbump.ivu.ranging import (
    ESTIMATOR_NAMES,
    FitParams,
    PathLossModel,
    RangeBank,
    calibrate,
    inversion_distance_m,
    threshold_distance_m,
)
from rfbump.radio.link_budget import distance_for_rx_power_m, rx_power_dbm

# A = -15 dBm at 1 m, n = 2: -48 dBm at 10^((-15 + 48) / 20) = 10^1.65 = 44.668 m.
MODEL = PathLossModel(rssi_1m_dbm=-15.0, exponent=2.0)
D_REF_M = 44.668359215096


def test_threshold_by_hand_the_fir_delays_the_trigger_one_sample() -> None:
    raw = np.array([-60.0, -50.0, -46.0, -44.0, -52.0])
    # FIR (3 taps): -60, -55, -52, -46.67, -47.33: the raw sample at k = 2 is
    # above -48 dBm already, the filtered one only from k = 3.
    fir = moving_average(raw)
    d = threshold_distance_m(fir, MODEL)
    assert np.isnan(d[:3]).all()
    assert d[3:].tolist() == pytest.approx([D_REF_M, D_REF_M], rel=1e-12)


def test_threshold_is_at_the_level_inclusive_and_takes_another_level() -> None:
    d = threshold_distance_m(np.array([-48.0 - 1e-9, -48.0, np.nan]), MODEL)
    assert math.isnan(d[0])
    assert d[1] == pytest.approx(D_REF_M)
    assert math.isnan(d[2])
    # -40 dBm: 10^(25 / 20) = 17.783 m.
    assert threshold_distance_m(-40.0, MODEL, -40.0) == pytest.approx(17.7827941)
    with pytest.raises(ParameterError, match="reference_rssi_dbm"):
        threshold_distance_m(-40.0, MODEL, math.nan)


def test_threshold_on_the_papers_free_space_budget_is_about_20_m_before_the_rsu() -> None:
    # The paper's Table II budget as a log-distance model: A = P_rx(1 m), n = 2.
    budget = PathLossModel(rssi_1m_dbm=float(rx_power_dbm(1.0)), exponent=2.0)
    d = float(threshold_distance_m(paper.REFERENCE_RSSI_DBM, budget))
    assert d == pytest.approx(float(distance_for_rx_power_m(paper.REFERENCE_RSSI_DBM)), rel=1e-9)
    assert d == pytest.approx(19.8, abs=0.1)


def test_inversion_undoes_the_model() -> None:
    d = np.array([1.0, 7.5, 44.668359215096, 400.0])
    assert inversion_distance_m(MODEL.rssi_dbm(d), MODEL) == pytest.approx(d, rel=1e-12)
    assert inversion_distance_m(-48.0, MODEL) == pytest.approx(D_REF_M)
    # along-road offset of a point 5 m off the road, 13 m away: 12 m
    assert float(MODEL.along_road_m(13.0)) == pytest.approx(12.0)


def test_calibrate_recovers_an_exact_log_distance_model() -> None:
    d = np.geomspace(2.0, 300.0, 40)
    r = -22.0 - 10.0 * 2.7 * np.log10(d)
    m = calibrate(d, r, lateral_offset_m=3.0)
    assert m.rssi_1m_dbm == pytest.approx(-22.0, abs=1e-9)
    assert m.exponent == pytest.approx(2.7, abs=1e-9)
    assert m.sigma_db == pytest.approx(0.1)  # the floor: no scatter at all
    assert m.lateral_offset_m == 3.0
    with pytest.raises(ParameterError, match="distance_m"):
        calibrate([1.0, 2.0], [-40.0, -46.0])
    with pytest.raises(ParameterError, match="rssi_dbm"):
        calibrate([1.0, 2.0, 3.0], [-40.0, -46.0])


@pytest.mark.parametrize(
    ("cls", "field", "value"),
    [
        (PathLossModel, "exponent", 0.5),
        (PathLossModel, "sigma_db", math.nan),
        (FitParams, "peak_alpha_max", 0.0),
        (FitParams, "gate_sigma", 1000.0),
    ],
)
def test_parameters_out_of_range_name_their_field(cls: type, field: str, value: float) -> None:
    with pytest.raises(ParameterError, match=field):
        cls(**{field: value})


def test_estimator_names() -> None:
    assert ESTIMATOR_NAMES == ("threshold", "inversion", "fit")


RSU_M = 300.0
SITE = PathLossModel(rssi_1m_dbm=-20.0, exponent=2.0, sigma_db=2.0, lateral_offset_m=5.0)


def _approach(
    bank: RangeBank, fit: FitParams, s_m: np.ndarray, sigma_db: float = 0.0, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Vehicle 0 drives the odometer readings s_m toward an RSU at RSU_M, 5 m off
    the road; vehicle 1 the same readings away from one 300 m behind its start.
    RSSI: SITE's mean plus ``sigma_db`` of scatter. Returns the position read-out
    (median, sigma, low, high) after each sample, shape (k, 4, 2), and the
    direction, shape (k, 2)."""
    rng = np.random.default_rng(seed)
    out, dirs = [], []
    for s in s_m:
        along = np.array([RSU_M - s, -(300.0 + s)])
        r = SITE.rssi_dbm(np.hypot(along, SITE.lateral_offset_m)) + sigma_db * rng.normal(size=2)
        bank.update(np.array([True, True]), np.array([s, s]), r, SITE, fit)
        out.append(np.array(bank.rsu_position_m(2.0)))
        dirs.append(bank.direction(3.0))
    return np.array(out), np.array(dirs)


def test_fit_on_noise_free_rssi_stays_on_the_rsu() -> None:
    # The first sample's inversion puts the RSU exactly; every later sample then
    # agrees with the measurement model, and the filter must not move.
    bank = RangeBank.empty(2, FitParams())
    out, dirs = _approach(bank, FitParams(), np.arange(0.0, 260.0, 2.0))
    assert np.abs(out[:, 0, 0] - RSU_M).max() < 1e-6
    # Undecided, then "approaching" for good; never "departing" before the RSU.
    first = int(np.argmax(dirs[:, 0] != 0))
    assert (dirs[first:, 0] == 1).all()
    assert (dirs[:first, 0] == 0).all()
    assert first < dirs.shape[0] - 1
    # Its spread shrinks as the RSU nears (sigma_D ~ d ln10 sigma / (10 n)).
    sigma = out[:, 1, 0]
    assert sigma[-1] < 0.2 * sigma[0]
    assert (np.diff(sigma) <= 1e-9).all()


@pytest.mark.parametrize("seed", range(5))
def test_fit_under_scatter_keeps_the_rsu_within_its_bounds(seed: int) -> None:
    fit = FitParams()
    bank = RangeBank.empty(2, fit)
    out, dirs = _approach(bank, fit, np.arange(0.0, 260.0, 2.0), sigma_db=2.0, seed=seed)
    _, sigma, low, high = out[-1, :, 0]
    assert low < RSU_M < high
    assert sigma < 0.25 * out[0, 1, 0]
    assert (dirs[-20:, 0] == 1).all()
    # The vehicle driving away: never an approach call once decided.
    assert (dirs[-20:, 1] == -1).all()


def test_fit_passing_the_rsu_fixes_the_peak_and_calls_departure() -> None:
    fit = FitParams()
    bank = RangeBank.empty(2, fit)
    _, dirs = _approach(bank, fit, np.arange(0.0, 400.0, 2.0))
    assert bank.peak_fixed[0]
    assert abs(bank.peak_s_m[0] - RSU_M) < fit.peak_sigma_m
    assert dirs[-1, 0] == -1
    assert abs(bank.rsu_position_m()[0][0] - RSU_M) < fit.peak_sigma_m


def test_fit_mask_and_reset_touch_only_their_rows() -> None:
    model = PathLossModel()
    fit = FitParams()
    bank = RangeBank.empty(3, fit)
    r = np.array([-60.0, -61.0, -62.0])
    bank.update(np.array([True, False, True]), np.zeros(3), r, model, fit)
    assert bank.samples.tolist() == [1, 0, 1]
    pos = bank.rsu_position_m()[0]
    assert np.isfinite(pos[[0, 2]]).all()
    assert np.isnan(pos[1])
    assert bank.direction(0.0)[1] == 0
    # First sample: the model's inversion, along the road: sqrt(d^2 - h^2).
    d0 = float(model.distance_m(-60.0))
    assert pos[0] == pytest.approx(math.sqrt(d0 * d0 - model.lateral_offset_m**2), rel=1e-9)
    bank.reset(np.array([True, False, False]))
    assert bank.samples.tolist() == [0, 0, 1]
    assert np.isnan(bank.rsu_position_m()[0][0])


_SCRIPT = textwrap.dedent(
    """
    import numpy as np, sys
    from rfbump.ivu.filters import FirBank
    from rfbump.ivu.ranging import FitParams, PathLossModel, RangeBank
    rng = np.random.default_rng(5)
    model, fit = PathLossModel(sigma_db=4.0), FitParams(peak_chi2_gate=True)
    bank, fir = RangeBank.empty(4, fit), FirBank.empty(4)
    s = np.zeros(4)
    out = []
    for k in range(300):
        mask = rng.random(4) < 0.9
        s = s + rng.uniform(1.0, 3.0, 4)
        r = model.rssi_dbm(np.hypot(400.0 - s, 5.0)) + rng.normal(0.0, 4.0, 4)
        bank.update(mask, s, r, model, fit)
        out.append(np.concatenate([*bank.rsu_position_m(), bank.direction(2.0), fir.push(r, mask)]))
    np.save(sys.argv[1], np.array(out))
    """
)


def test_compiled_and_plain_python_give_identical_results(tmp_path) -> None:  # type: ignore[no-untyped-def]
    results = []
    for jit_off in (False, True):
        env = dict(os.environ)
        if jit_off:
            env["NUMBA_DISABLE_JIT"] = "1"
        out = tmp_path / f"{int(jit_off)}.npy"
        subprocess.run([sys.executable, "-c", _SCRIPT, str(out)], env=env, check=True)
        results.append(np.load(out))
    assert np.array_equal(results[0], results[1], equal_nan=True)
