"""paper.py: every parameter and claim carries its provenance."""

from __future__ import annotations

import pytest

from rfbump import paper

REQUIRED_CLAIMS = {
    "stopping_distance_120kmh_m",
    "fspl_400m_db",
    "rx_power_400m_dbm",
    "link_margin_400m_db",
    "max_range_m",
    "time_to_rsu_80kmh_s",
    "time_to_rsu_100kmh_s",
    "time_to_rsu_120kmh_s",
    "reference_rssi_distance_m",
    "rsu_rssi_distance_m",
    "effective_decel_mps2",
}


def test_interface_constants() -> None:
    assert (paper.FREQ_HZ, paper.TX_POWER_DBM, paper.TX_ANTENNA_GAIN_DBI) == (2.4e9, 10, 15)
    assert (paper.MAX_SPEED_KMH, paper.MU, paper.G_MPS2) == (120, 0.7, 10.0)
    assert (paper.BUMP_SPEED_KMH, paper.BUMP_SPEED_MAX_KMH, paper.ZONE_LENGTH_M) == (6, 12, 20)
    assert (paper.RSU_BEFORE_BUMP_M, paper.MIN_LINK_RANGE_M) == (80, 400)
    assert (paper.RSU_AVG_RSSI_DBM, paper.REFERENCE_RSSI_DBM) == (-40.03, -48)
    assert (paper.RSSI_ACQUISITION_S, paper.FIR_ORDER) == (10, 2)


def test_every_parameter_is_a_module_constant_with_a_source() -> None:
    for p in paper.PARAMETERS:
        assert getattr(paper, p.name) == p.value
        assert p.source
        if p.reconstructed:
            assert "reconstructed" in p.note


def test_claims_unique_and_complete() -> None:
    ids = [c.id for c in paper.CLAIMS]
    assert len(ids) == len(set(ids))
    assert set(ids) >= REQUIRED_CLAIMS
    for c in paper.CLAIMS:
        assert c.source
        assert c.unit
        assert c.tolerance > 0


def test_lookup() -> None:
    assert paper.claim("fspl_400m_db").paper_value == 92.1
    assert paper.parameter("MU").value == 0.7
    with pytest.raises(KeyError):
        paper.claim("nope")


def test_table_ii_as_printed_units_corrected() -> None:
    assert (paper.TX_POWER_DBM, paper.TX_ANTENNA_GAIN_DBI, paper.TX_LOSS_DB) == (10, 15, 5)
    assert (paper.MISC_LOSS_DB, paper.RX_ANTENNA_GAIN_DBI, paper.RX_LOSS_DB) == (5, 8, 5)
    assert (paper.RX_SENSITIVITY_DBM, paper.FSPL_400M_DB, paper.FREQ_HZ) == (-90, 92.1, 2.4e9)
    assert not any(p.reconstructed for p in paper.PARAMETERS)
    # The sum of the rows as printed: -74.1 dBm at 400 m.
    total = (
        paper.TX_POWER_DBM
        + paper.TX_ANTENNA_GAIN_DBI
        - paper.TX_LOSS_DB
        - paper.FSPL_400M_DB
        - paper.MISC_LOSS_DB
        + paper.RX_ANTENNA_GAIN_DBI
        - paper.RX_LOSS_DB
    )
    assert total == pytest.approx(paper.claim("rx_power_400m_dbm").paper_value, abs=1e-9)


def test_nothing_depending_on_the_totals_moved() -> None:
    """Table II's split replaced the reconstruction (0 dBi, 0 dB, 7 dB "other");
    every quantity built on the totals is the same, to the bit."""
    import numpy as np

    from rfbump.radio import channel, link_budget

    t2 = link_budget.TABLE_II
    old = link_budget.LinkBudgetParams(
        tx_cable_loss_db=0.0, rx_antenna_gain_dbi=0.0, rx_cable_loss_db=0.0, other_losses_db=7.0
    )
    assert t2.eirp_dbm == 20.0
    assert old.eirp_dbm == 25.0
    assert t2.net_gain_db == old.net_gain_db == 18.0
    d = np.geomspace(1.0, 5000.0, 257)
    for f in (link_budget.rx_power_dbm, link_budget.link_margin_db):
        np.testing.assert_array_equal(f(d, t2), f(d, old))
    p = np.linspace(-100.0, -20.0, 161)
    np.testing.assert_array_equal(
        link_budget.distance_for_rx_power_m(p, t2), link_budget.distance_for_rx_power_m(p, old)
    )
    assert link_budget.max_range_m(t2) == link_budget.max_range_m(old)
    # The simulator's channel keeps the lumped arithmetic (same defaults, same bits).
    ch = channel.ChannelParams()
    assert (ch.rx_gain_dbi, ch.rx_loss_db, ch.other_losses_db) == (0.0, 0.0, 7.0)
    assert paper.TABLE2_NET_LOSSES_DB == 7.0
    assert channel.Transmitter(x_m=0.0).tx_loss_db == 0.0 == paper.TX_CABLE_LOSS_DB
