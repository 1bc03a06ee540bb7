"""Keyed draws: the same key the same number, different keys independent, the right law."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy import stats

from rfbump import scenarios
from rfbump.radio.fading import FadingParams, fading_db, fading_db_quantile
from rfbump.radio.pathloss import PathlossParams
from rfbump.sim import draws, engine


def test_uniforms_are_uniform_and_keys_are_independent() -> None:
    u = np.array([draws.uniform(draws.key(7, i, 3, 11)) for i in range(40_000)])
    assert u.min() > 0.0
    assert u.max() < 1.0
    assert stats.kstest(u, "uniform").pvalue > 1e-3
    # Neighbouring keys, and the same index under another purpose, are uncorrelated.
    v = np.array([draws.uniform(draws.key(7, i, 4, 11)) for i in range(40_000)])
    assert abs(np.corrcoef(u[:-1], u[1:])[0, 1]) < 0.02
    assert abs(np.corrcoef(u, v)[0, 1]) < 0.02
    assert draws.uniform(draws.key(7, 5, 3, 11)) == u[5]


def test_normals_follow_the_normal_law_to_the_tables_ends() -> None:
    z = draws.normals(2026, np.arange(200_000), 1, 0)
    assert abs(z.mean()) < 0.01
    assert z.std() == pytest.approx(1.0, abs=0.01)
    assert stats.kstest(z, "norm").pvalue > 1e-3
    assert np.mean(np.abs(z) > 3.0) == pytest.approx(2 * stats.norm.sf(3.0), rel=0.15)
    assert np.abs(z).max() <= stats.norm.isf(1.12e-7) + 1e-6


@pytest.mark.parametrize(
    "params",
    [
        FadingParams("rician", k_factor_db=6.0),
        FadingParams("rayleigh"),
        FadingParams("nakagami", nakagami_m=0.7),
        FadingParams("nakagami", nakagami_m=3.0),
    ],
)
def test_fading_by_inverse_cdf_matches_the_direct_draws(params: FadingParams) -> None:
    table = draws.quantile_table(lambda u: fading_db_quantile(params, u))
    keyed = np.array(
        [draws.from_table(table, draws.uniform(draws.key(3, i, 2, 0))) for i in range(60_000)]
    )
    direct = fading_db(params, 60_000, np.random.default_rng(1))
    assert stats.ks_2samp(keyed, direct).pvalue > 1e-3
    # Mean power 1 (0 dB in the linear mean), as every fading model here has.
    assert np.mean(10 ** (keyed / 10)) == pytest.approx(1.0, abs=0.03)


def _drive(speed_kmh: float) -> engine.SimResult:
    sc = replace(scenarios.load("highway"), vehicles=4)
    # Shadowing alone (no fading, no blockage): the received power is a function of place.
    ch = replace(
        sc.channel,
        pathloss=PathlossParams("log_distance", exponent=2.2),
        fading=FadingParams("none"),
        shadowing_db=6.0,
    )
    sc = replace(
        sc,
        channel=ch,
        forward=replace(sc.forward, speed_kmh=speed_kmh, mix=(("car", 1.0),)),
        reverse=replace(sc.reverse, speed_kmh=speed_kmh, mix=(("car", 1.0),)),
        ivu={"calibration": "none"},
    )
    return engine.run(
        sc,
        engine.RunOptions(independent=True, only=(0,), trace_ids=(0,), record_frames=True),
    )


def test_a_vehicle_meets_the_same_shadowing_at_the_same_place_at_any_speed() -> None:
    # Driven at 60 or at 100 km/h (and braked by its IVU wherever that says), the
    # same vehicle's frames sample one shadowing field at other places.
    slow, fast = _drive(60.0), _drive(100.0)
    fs, ff = slow.frames, fast.frames
    assert fs is not None
    assert ff is not None
    sc = scenarios.load("highway")
    shadow = {}
    for name, fr in (("slow", fs), ("fast", ff)):
        sel = fr["rsu_id"] == sc.rsus[0].rsu_id
        order = np.argsort(fr["x_m"][sel])
        shadow[name] = (fr["x_m"][sel][order], fr["rssi_dbm"][sel][order])
    # Where the two drives pass within 5 cm of each other, the power is the same (to
    # the field's change over 5 cm: near the pole it changes by up to 2.5 dB/m, so
    # 0.2 m, the former tolerance, allowed half a decibel there).
    xs, rs = shadow["slow"]
    xf, rf = shadow["fast"]
    j = np.clip(np.searchsorted(xf, xs), 1, xf.size - 1)
    j = np.where(np.abs(xf[j - 1] - xs) < np.abs(xf[j] - xs), j - 1, j)
    close = np.abs(xf[j] - xs) < 0.05
    assert close.sum() > 20
    assert np.abs(rs[close] - rf[j][close]).max() < 0.15
    # And the field is not flat: the drive's power wanders by decibels about its trend.
    assert np.std(np.diff(rs)) > 0.1


def test_one_vehicle_alone_gives_its_drive_in_the_full_run() -> None:
    sc = replace(scenarios.load("two_rsus"), vehicles=300, seed=5)
    full = engine.run(sc, engine.RunOptions(independent=True, chunk_vehicles=64))
    ids = (3, 150, 299)
    alone = engine.run(sc, engine.RunOptions(independent=True, only=ids))
    assert list(alone.vehicle_ids) == list(ids)
    for name in ("exit_s", "zone_max_speed_mps", "false_brakings", "peak_decel_mps2"):
        np.testing.assert_array_equal(getattr(alone, name), getattr(full, name)[list(ids)], name)
