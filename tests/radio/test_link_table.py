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
from rfbump.radio.fading import rician_k_linear, rician_los_scatter
from rfbump.radio.pathloss import highway_blockage_mean_std_db, highway_los_probability
from rfbump.sim import kernels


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


def _second_frame(n: int) -> tuple[np.ndarray, ...]:
    """The channel kernel's second-frame buffers (two strongest per row, then the frame)."""
    f = np.zeros(n)
    i = np.zeros(n, dtype=np.int64)
    return (np.zeros((n, 2), dtype=np.int64), np.zeros((n, 2)), f.copy(), i, f.copy(), f.copy(), f)


def test_kernel_channel_is_the_channel_model() -> None:
    # Same draws in, the kernel's received power is the radio modules' formula:
    # median + Gudmundson shadowing + fading - NLOSv blockage.
    sc = scenarios.load("highway")
    ch = sc.channel
    rsu = sc.rsus[0]
    lanes = np.array([-5.25, -1.75])
    tab = link_table(ch, rsu.tx, lanes, 0.0, 2400.0)
    rng = np.random.default_rng(3)
    n = 2000
    x = rng.uniform(0.0, 2400.0, n)
    lane = rng.integers(0, 2, n)
    prev_x = x - rng.uniform(0.5, 4.0, n)
    prev_s = rng.normal(0.0, 3.0, n)
    R = np.zeros((kernels.R_ROWS, 1, n))
    R[kernels.R_SHADOW, 0] = prev_s
    R[kernels.R_SHADOW_X, 0] = np.where(np.arange(n) % 5 == 0, np.nan, prev_x)
    z, fade, ub, zb, ud = (
        rng.standard_normal(n),
        rng.normal(0, 2, n),
        rng.random(n),
        rng.standard_normal(n),
        rng.random(n),
    )
    out = {k: np.zeros(n) for k in ("rssi", "zs", "zl", "zo", "score")}
    flags = {k: np.zeros(n, dtype=np.bool_) for k in ("got", "dec", "served")}
    rid = np.zeros(n, dtype=np.int64)
    best = np.zeros(n, dtype=np.int64)
    modes = np.zeros(12, dtype=np.bool_)
    kernels.channel(
        0, n, n, np.arange(n), np.zeros(n, dtype=np.int64), x, lane,
        np.array([tab.u0]), np.array([tab.du]), np.array([tab.scale_m]), np.array([tab.x_tx_m]),
        tab.values[None], np.array([tab.values.shape[1]]), R,
        ch.shadowing_db, ch.decorrelation_m, np.stack([z, zb]), np.stack([ud, ub]), 0,
        kernels.FADE_GAIN, -1, 0.0, 0.0, 10.0 ** (fade / 10.0), blockage_std_db(ch), 1, 1,
        -1e9, -200.0, 0.01, np.zeros(2),
        np.full(n, -1), np.zeros(n, dtype=np.int8), modes, modes,
        np.array([11]), np.array([6.0]), np.array([20.0]), np.array([80.0]), np.array([1]),
        np.ones(n), out["score"], best, flags["got"], out["rssi"], flags["dec"],
        out["zs"], out["zl"], out["zo"], rid, flags["served"], *_second_frame(n),
    )  # fmt: skip
    y = lanes[lane]
    first = np.arange(n) % 5 == 0
    rho = np.where(first, 0.0, np.exp(-np.abs(x - prev_x) / ch.decorrelation_m))
    s = rho * prev_s + ch.shadowing_db * np.sqrt(1 - rho * rho) * z
    d3 = np.hypot(np.hypot(x - rsu.tx.x_m, y - rsu.tx.y_m), ch.rx_height_m - rsu.tx.height_m)
    nlos = ub >= highway_los_probability(d3)
    mean_b, std_b = highway_blockage_mean_std_db(d3, ch.pathloss.blockage)
    block = np.where(nlos, np.maximum(mean_b + std_b * zb, 0.0), 0.0)
    expected = mean_rx_power_dbm(ch, rsu.tx, x, y) + s + fade - block
    np.testing.assert_allclose(R[kernels.R_SHADOW, 0], s, atol=1e-12)
    assert flags["got"].all()
    np.testing.assert_allclose(out["rssi"], expected, atol=0.05)
    assert flags["dec"].all()  # PER table of zeros: every received frame decodes
    assert (rid == 11).all()
    assert flags["served"].all()


def test_kernel_rician_fading_is_the_fading_model() -> None:
    sc = scenarios.load("highway")
    ch = sc.channel
    rsu = sc.rsus[0]
    tab = link_table(ch, rsu.tx, np.array([-1.75]), 0.0, 2400.0)
    rng = np.random.default_rng(4)
    n = 500
    x = rng.uniform(0.0, 2400.0, n)
    z = rng.standard_normal((2, n))
    los, scatter = rician_los_scatter(rician_k_linear(ch.fading))
    rssi = np.zeros(n)
    got = np.zeros(n, dtype=np.bool_)
    modes = np.zeros(12, dtype=np.bool_)
    kernels.channel(
        0, n, n, np.arange(n), np.zeros(n, dtype=np.int64), x, np.zeros(n, dtype=np.int64),
        np.array([tab.u0]), np.array([tab.du]), np.array([tab.scale_m]), np.array([tab.x_tx_m]),
        tab.values[None], np.array([tab.values.shape[1]]), np.zeros((kernels.R_ROWS, 1, n)),
        0.0, 20.0, z, np.ones((1, n)), -1, kernels.FADE_RICIAN, 0, los, scatter, np.zeros(0),
        0.0, -1, -1, -1e9, -200.0, 0.01, np.zeros(2),
        np.full(n, -1), np.zeros(n, dtype=np.int8), modes, modes,
        np.array([11]), np.array([6.0]), np.array([20.0]), np.array([80.0]), np.array([1]),
        np.ones(n), np.zeros(n), np.zeros(n, dtype=np.int64), got, rssi,
        np.zeros(n, dtype=np.bool_), np.zeros(n), np.zeros(n), np.zeros(n),
        np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.bool_), *_second_frame(n),
    )  # fmt: skip
    gain = (los + scatter * z[0]) ** 2 + (scatter * z[1]) ** 2
    expected = mean_rx_power_dbm(ch, rsu.tx, x, np.full(n, -1.75)) + 10.0 * np.log10(gain)
    assert got.all()
    np.testing.assert_allclose(rssi, expected, atol=0.02)
    # And those coefficients are the fading module's: mean power 1.
    assert los**2 + 2 * scatter**2 == pytest.approx(1.0)
