"""The tabulated link the engine uses, against the channel's own functions."""

from __future__ import annotations

import numpy as np
import pytest

from rfbump import scenarios
from rfbump.radio.channel import (
    blockage_std_db,
    link_table,
    mean_rx_power_dbm,
)
from rfbump.radio.fading import fading_db_quantile, rician_k_linear, rician_los_scatter
from rfbump.radio.pathloss import highway_blockage_mean_std_db, highway_los_probability
from rfbump.sim import draws, kernels


def _lookup(tab, lane: int, x: np.ndarray, col: int = 0) -> np.ndarray:  # type: ignore[no-untyped-def]
    u = np.arcsinh((x - tab.x_tx_m) / tab.scale_m)
    grid = tab.u0 + tab.du * np.arange(tab.values.shape[1])
    return np.interp(u, grid, tab.values[lane, :, col])


@pytest.mark.parametrize("name", scenarios.names())
def test_table_matches_the_model_along_the_road(name: str) -> None:
    sc = scenarios.load(name)
    lanes = np.array(sorted(sc.lanes_forward_m + sc.lanes_reverse_m))
    x = np.random.default_rng(1).uniform(0.0, sc.road_length_m, 20_000)
    limit = 0.25 if sc.channel.pathloss.model == "two_ray" else 0.02
    for rsu in sc.rsus:
        tab = link_table(sc.channel, rsu.tx, lanes, -50.0, sc.road_length_m + 50.0)
        for k, y in enumerate(lanes):
            exact = mean_rx_power_dbm(sc.channel, rsu.tx, x, np.full_like(x, y))
            err = np.abs(_lookup(tab, k, x) - exact)
            assert err.max() < limit, (rsu.rsu_id, y, float(err.max()))


def test_table_carries_the_3gpp_blockage_terms() -> None:
    sc = scenarios.load("highway")
    rsu = sc.rsus[0]
    ch = sc.channel
    tab = link_table(ch, rsu.tx, np.array([-1.75]), 0.0, 2400.0)
    x = np.linspace(10.0, 2390.0, 500)
    d3 = np.hypot(np.hypot(x - rsu.tx.x_m, -1.75 - rsu.tx.y_m), ch.rx_height_m - rsu.tx.height_m)
    np.testing.assert_allclose(_lookup(tab, 0, x, 1), highway_los_probability(d3), atol=2e-3)
    mean, std = highway_blockage_mean_std_db(d3, ch.pathloss.blockage)
    np.testing.assert_allclose(_lookup(tab, 0, x, 2), mean, atol=0.02)
    assert blockage_std_db(ch) == std == 4.0


def _links(
    tab,
    x,
    lane,
    *,
    sigma_db=0.0,
    decorrelation_m=20.0,
    node_m=2.5,
    fade=np.zeros(1),
    block_std_db=0.0,
    receiver_sd_db=0.0,
    seed=5,
    tick=3,
):  # type: ignore[no-untyped-def]
    """The engine's link kernel on one RSU (index 0) and vehicles at ``x`` (ids 0..n-1)."""
    n = x.size
    R = np.full((kernels.R_ROWS, 1, n), np.nan)
    rssi, dec = np.zeros(n), np.zeros(n, dtype=np.bool_)
    kernels.links(
        n, np.arange(n), np.zeros(n, dtype=np.int64), x, lane, np.arange(n, dtype=np.int64),
        np.ones(n, dtype=np.int64), tick, seed,
        np.array([tab.u0]), np.array([tab.du]), np.array([tab.scale_m]), np.array([tab.x_tx_m]),
        tab.values[None], np.array([tab.values.shape[1]]), np.zeros((1, 1, 1)), 0.0, 1.0, R,
        sigma_db, decorrelation_m, node_m, fade, block_std_db, receiver_sd_db,
        kernels.receiver_z(seed, np.arange(n, dtype=np.int64)), -1e9, -200.0, 0.01, np.zeros(2),
        rssi, dec,
    )  # fmt: skip
    return rssi, dec, R


def test_kernel_links_is_the_channel_model() -> None:
    # The engine's received power is the radio modules' formula: median +
    # Gudmundson shadowing + the receiver's offset - NLOSv blockage, with the
    # kernel's keyed draws (rfbump.sim.draws) as the draws.
    sc = scenarios.load("highway")
    ch = sc.channel
    rsu = sc.rsus[0]
    lanes = np.array([-5.25, -1.75])
    tab = link_table(ch, rsu.tx, lanes, 0.0, 2400.0)
    rng = np.random.default_rng(3)
    n = 2000
    x = rng.uniform(0.0, 2400.0, n)
    lane = rng.integers(0, 2, n)
    seed, tick, node, sd_rx = 5, 3, 2.5, 2.0
    rssi, dec, R = _links(
        tab, x, lane, sigma_db=ch.shadowing_db, decorrelation_m=ch.decorrelation_m, node_m=node,
        block_std_db=blockage_std_db(ch), receiver_sd_db=sd_rx, seed=seed, tick=tick,
    )  # fmt: skip
    key = draws.key
    g = np.arange(n)
    # Shadowing: an AR(1) over nodes `node` m apart, interpolated between two.
    j = np.floor(x / node)
    rho = np.exp(-node / ch.decorrelation_m)
    nodes = j.astype(np.int64)

    def shadow_z(step: int) -> np.ndarray:
        pairs = zip(g, nodes + step, strict=True)
        return np.array([draws.normal(key(seed, i, draws.P_SHADOW, k)) for i, k in pairs])

    z0, z1 = shadow_z(0), shadow_z(1)
    a = ch.shadowing_db * z0
    b = rho * a + ch.shadowing_db * np.sqrt(1 - rho * rho) * z1
    s = a + (b - a) * (x / node - j)
    offset = sd_rx * np.array([draws.normal(key(seed, i, draws.P_RECEIVER, 0)) for i in g])
    y = lanes[lane]
    d3 = np.hypot(np.hypot(x - rsu.tx.x_m, y - rsu.tx.y_m), ch.rx_height_m - rsu.tx.height_m)
    u_los = np.array([draws.uniform(key(seed, i, draws.P_BLOCK_LOS, tick)) for i in g])
    z_b = np.array([draws.normal(key(seed, i, draws.P_BLOCK_LOSS, tick)) for i in g])
    nlos = u_los >= highway_los_probability(d3)
    mean_b, std_b = highway_blockage_mean_std_db(d3, ch.pathloss.blockage)
    block = np.where(nlos, np.maximum(mean_b + std_b * z_b, 0.0), 0.0)
    expected = mean_rx_power_dbm(ch, rsu.tx, x, y) + s + offset - block
    np.testing.assert_allclose(R[kernels.R_SHADOW, 0], a, atol=1e-12)
    assert nlos.any()
    assert (~nlos).any()
    np.testing.assert_allclose(rssi, expected, atol=0.05)
    assert dec.all()  # PER table of zeros: every received frame decodes


def test_kernel_fading_is_the_fading_model() -> None:
    # The fading the kernel draws is the fading module's distribution (Rician, the
    # highway's K): its quantiles, and a mean power of 1.
    sc = scenarios.load("highway")
    ch = sc.channel
    rsu = sc.rsus[0]
    tab = link_table(ch, rsu.tx, np.array([-1.75]), 0.0, 2400.0)
    n = 20_000
    x = np.random.default_rng(4).uniform(0.0, 2400.0, n)
    fade = draws.quantile_table(lambda u: fading_db_quantile(ch.fading, u))
    rssi, _, _ = _links(tab, x, np.zeros(n, dtype=np.int64), fade=fade)
    db = rssi - mean_rx_power_dbm(ch, rsu.tx, x, np.full(n, -1.75))
    q = np.array([0.01, 0.1, 0.5, 0.9, 0.99])
    np.testing.assert_allclose(np.quantile(db, q), fading_db_quantile(ch.fading, q), atol=0.3)
    assert np.mean(10.0 ** (db / 10.0)) == pytest.approx(1.0, abs=0.03)
    los, scatter = rician_los_scatter(rician_k_linear(ch.fading))
    assert los**2 + 2 * scatter**2 == pytest.approx(1.0)
