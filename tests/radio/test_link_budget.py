"""Link budget (eq. 3-5) against closed forms, ITU-R P.525 and the paper's numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rfbump import paper
from rfbump.errors import ParameterError
from rfbump.radio import link_budget as lb


def test_fspl_400m_2_4ghz_is_92_09_db() -> None:
    assert lb.fspl_db(400.0, 2.4e9) == pytest.approx(92.0932, abs=1e-3)
    assert round(lb.fspl_db(400.0), 2) == 92.09


def test_fspl_matches_itu_r_p525_form() -> None:
    # L = 32.45 + 20 log10(f/MHz) + 20 log10(d/km) (32.4478 with the exact c).
    for d_m, f_hz in [(1.0, 1e9), (400.0, 2.4e9), (5e4, 5.9e9)]:
        itu = 32.4478 + 20 * math.log10(f_hz / 1e6) + 20 * math.log10(d_m / 1e3)
        assert lb.fspl_db(d_m, f_hz) == pytest.approx(itu, abs=1e-3)


def test_fspl_vectorized_and_6_db_per_doubling() -> None:
    d = np.array([[100.0, 200.0], [400.0, 800.0]])
    out = lb.fspl_db(d)
    assert isinstance(out, np.ndarray)
    assert out.shape == (2, 2)
    np.testing.assert_allclose(np.diff(out.ravel()), 20 * math.log10(2), rtol=1e-12)


def test_table_ii_defaults() -> None:
    p = lb.TABLE_II
    assert p.freq_hz == paper.FREQ_HZ == 2.4e9
    assert p.tx_power_dbm == 10.0
    assert p.tx_antenna_gain_dbi == 15.0
    assert (p.tx_cable_loss_db, p.other_losses_db) == (5.0, 5.0)
    assert (p.rx_antenna_gain_dbi, p.rx_cable_loss_db, p.rx_sensitivity_dbm) == (8.0, 5.0, -90.0)
    assert p.eirp_dbm == 20.0
    assert p.link_distance_m == 400.0


def test_margin_at_400m_is_15_9_db_and_rx_power() -> None:
    assert round(lb.link_margin_db(400.0), 1) == 15.9
    assert lb.rx_power_dbm(400.0) == pytest.approx(20.0 - 5.0 + 8.0 - 5.0 - 92.0932, abs=1e-3)
    assert lb.link_margin_db(400.0) == pytest.approx(lb.rx_power_dbm(400.0) + 90.0)


def test_max_range_is_2_5_km_not_4() -> None:
    d_max = lb.max_range_m()
    assert d_max == pytest.approx(400.0 * 10 ** (lb.link_margin_db(400.0) / 20), rel=1e-9)
    assert 2400.0 < d_max < 2600.0
    assert lb.link_margin_db(d_max) == pytest.approx(0.0, abs=1e-9)


def test_reference_rssi_reached_about_20m_from_rsu() -> None:
    d = lb.distance_for_rx_power_m(paper.REFERENCE_RSSI_DBM)
    assert 19.0 < d < 21.0
    assert lb.rx_power_dbm(d) == pytest.approx(-48.0)
    assert lb.distance_for_rx_power_m(paper.RSU_AVG_RSSI_DBM) == pytest.approx(7.92, abs=0.01)


@given(
    d=st.floats(1.0, 1e5),
    f=st.floats(1e8, 1e11),
    ptx=st.floats(-20.0, 40.0),
)
def test_inverse_roundtrip(d: float, f: float, ptx: float) -> None:
    params = lb.LinkBudgetParams(freq_hz=f, tx_power_dbm=ptx)
    p = lb.rx_power_dbm(d, params)
    assert lb.distance_for_rx_power_m(p, params) == pytest.approx(d, rel=1e-9)


def test_overrides_shift_power_db_for_db() -> None:
    base = lb.rx_power_dbm(400.0)
    more = lb.rx_power_dbm(400.0, lb.TABLE_II.with_(tx_power_dbm=13.0, rx_cable_loss_db=6.0))
    assert more - base == pytest.approx(2.0)


@pytest.mark.parametrize(
    ("changes", "name"),
    [
        ({"freq_hz": 0.0}, "freq_hz"),
        ({"freq_hz": float("nan")}, "freq_hz"),
        ({"tx_power_dbm": 99.0}, "tx_power_dbm"),
        ({"rx_cable_loss_db": -1.0}, "rx_cable_loss_db"),
        ({"rx_sensitivity_dbm": 5.0}, "rx_sensitivity_dbm"),
        ({"link_distance_m": 0.0}, "link_distance_m"),
        ({"other_losses_db": float("inf")}, "other_losses_db"),
    ],
)
def test_params_validate(changes: dict[str, float], name: str) -> None:
    with pytest.raises(ParameterError) as err:
        lb.LinkBudgetParams(**changes)
    assert err.value.name == name


def test_bad_distance() -> None:
    with pytest.raises(ParameterError, match="distance_m"):
        lb.fspl_db(0.0)
    with pytest.raises(ParameterError, match="distance_m"):
        lb.rx_power_dbm(np.array([1.0, float("nan")]))
    with pytest.raises(ParameterError, match="power_dbm"):
        lb.distance_for_rx_power_m(float("nan"))


def test_params_are_frozen() -> None:
    with pytest.raises(AttributeError):
        lb.TABLE_II.tx_power_dbm = 20.0  # type: ignore[misc]
