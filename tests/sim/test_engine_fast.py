"""The chunked, Numba-compiled engine: same results whichever way it runs."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from rfbump import scenarios
from rfbump.ivu.controller import IvuState
from rfbump.radio.channel import link_table, mean_rx_power_dbm
from rfbump.sim import chunk, engine, kernels
from rfbump.sim.metrics import summarize
from rfbump.sim.scenario import Scenario


def _assert_same(a: engine.SimResult, b: engine.SimResult) -> None:
    for name in (
        "exit_s",
        "final_limit_mps",
        "final_speed_mps",
        "final_state",
        "limited_at_end",
        "peak_decel_mps2",
        "peak_jerk_mps3",
        "false_brakings",
        "zone_speed_mps",
        "zone_max_speed_mps",
        "trigger_m",
        "trigger_error_m",
        "ranging_hist",
        "ivu_zone_error_m",
    ):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.steps == b.steps
    assert a.vehicle_rsu_steps == b.vehicle_rsu_steps
    assert a.skipped_vehicle_rsu_steps == b.skipped_vehicle_rsu_steps
    assert a.events.keys() == b.events.keys()
    for k in a.events:
        np.testing.assert_array_equal(a.events[k], b.events[k], err_msg=f"events.{k}")
    if a.traces is not None or b.traces is not None:
        assert a.traces is not None
        assert b.traces is not None
        for k in a.traces:
            np.testing.assert_array_equal(a.traces[k], b.traces[k], err_msg=f"traces.{k}")
    assert summarize(a) == summarize(b)


def _highway(vehicles: int) -> Scenario:
    return replace(scenarios.load("highway"), vehicles=vehicles, seed=11)


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="needs numba (the sim extra) to compare")
def test_plain_python_kernels_give_the_compiled_results() -> None:
    # Without Numba the engine runs the very same kernel functions as Python.
    sc = _highway(6)
    opts = engine.RunOptions(replicas=3, trace_vehicles=2)
    fast = engine.run(sc, opts)
    slow = engine.run(sc, replace(opts, jit=False))
    _assert_same(fast, slow)
    assert fast.vehicle_rsu_steps > 0


def test_results_do_not_depend_on_the_number_of_workers() -> None:
    sc = _highway(16)
    opts = engine.RunOptions(independent=True, chunk_vehicles=8, trace_vehicles=3)
    one = engine.run(sc, opts)
    two = engine.run(sc, replace(opts, workers=2))
    _assert_same(one, two)
    assert summarize(one)["served_approaches"] > 0


def test_compacting_the_window_does_not_change_results(monkeypatch: pytest.MonkeyPatch) -> None:
    # Vehicles that left are moved out of the controller's window (its state
    # rows permuted); results must be exactly those without it.
    sc = _highway(40)
    opts = engine.RunOptions(independent=True, trace_vehicles=5)
    monkeypatch.setattr(chunk, "_COMPACT_MIN", 10**9)
    plain = engine.run(sc, opts)
    compactions: list[int] = []
    real = IvuState.permute

    def counting(self: IvuState, *args: Any) -> None:
        compactions.append(1)
        real(self, *args)

    monkeypatch.setattr(chunk, "_COMPACT_MIN", 1)
    monkeypatch.setattr(IvuState, "permute", counting)
    packed = engine.run(sc, opts)
    assert len(compactions) > 3
    _assert_same(plain, packed)


def test_traffic_chunks_keep_followers_with_their_leaders() -> None:
    # Leaders: chains 0 <- 2 <- 4 and 1 <- 3, and loners 5, 6.
    leader = np.array([-1, -1, 0, 1, 2, -1, -1])
    chunks = engine._chunks(leader, 2)
    where = {int(v): i for i, c in enumerate(chunks) for v in c}
    assert where[0] == where[2] == where[4]
    assert where[1] == where[3]
    assert sorted(where) == list(range(7))
    for c in chunks:
        assert np.all(np.diff(c) > 0)  # index (spawn) order inside a chunk


def test_traffic_with_car_following_runs_in_chunks() -> None:
    # Many replicas of a traffic road split over several chunks: each lane of
    # each copy stays whole, nobody collides, every vehicle gets through.
    sc = replace(scenarios.load("two_rsus"), vehicles=30)
    res = engine.run(sc, engine.RunOptions(replicas=6, chunk_vehicles=12))
    assert len(engine._chunks(engine._generate(sc, np.random.default_rng(0), 6).leader, 12)) > 1
    m = summarize(res)
    assert m["collisions"] == 0
    assert m["still_on_road"] == 0
    assert m["zone_crossings"] == m["served_approaches"] > 0


def test_links_out_of_range_are_counted_as_skipped() -> None:
    sc = replace(scenarios.load("paper"), road_length_m=42_000.0, max_time_s=60.0)
    far = replace(sc.rsus[0], rsu_id=2, tx=replace(sc.rsus[0].tx, x_m=41_000.0))
    one = engine.run(sc)
    two = engine.run(replace(sc, rsus=(sc.rsus[0], far)))
    assert one.skipped_vehicle_rsu_steps == 0
    # Every tick the vehicle is on the road, the far RSU's link is skipped.
    assert two.vehicle_rsu_steps == one.vehicle_rsu_steps
    assert two.skipped_vehicle_rsu_steps == one.vehicle_rsu_steps


def _keep(rx_a: float, rx_b: float, mode: int, order: tuple[int, int]) -> tuple[int, int, float]:
    """RSU (0 = A, 1 = B) whose frame a vehicle tracking A keeps, A and B heard,
    and the id and power of the second frame it gets."""
    sc = scenarios.load("two_rsus")
    ch = sc.channel
    lanes = np.array([-1.75])
    tabs = [link_table(ch, r.tx, lanes, 0.0, 2200.0) for r in sc.rsus]
    npts = max(t.values.shape[1] for t in tabs)
    vals = np.zeros((2, 1, npts, 3))
    for i, t in enumerate(tabs):
        vals[i, :, : t.values.shape[1]] = t.values
    x = np.array([900.0])
    # Fading draws set each link's power: rx = median + fade.
    med = [float(mean_rx_power_dbm(ch, r.tx, x, np.array([-1.75]))[0]) for r in sc.rsus]
    want = {0: rx_a, 1: rx_b}
    pair_r = np.array(order, dtype=np.int64)
    fade = np.array([want[r] - med[r] for r in order])
    best = np.zeros(1, dtype=np.int64)
    out = {k: np.zeros(1) for k in ("rssi", "zs", "zl", "zo", "score")}
    flags = {k: np.zeros(1, dtype=np.bool_) for k in ("got", "dec", "served")}
    rid = np.zeros(1, dtype=np.int64)
    second = {k: np.zeros(1) for k in ("rssi", "zs", "zl", "zo")}
    rid2 = np.zeros(1, dtype=np.int64)
    tracking = np.zeros(12, dtype=np.bool_)
    tracking[[1, 2, 4, 5, 6, 7]] = True
    ignoring = np.zeros(12, dtype=np.bool_)
    ignoring[[3, 9, 10]] = True
    ids = np.array([r.rsu_id for r in sc.rsus], dtype=np.int64)
    kernels.channel(
        0, 1, 2, np.zeros(2, dtype=np.int64), pair_r, x, np.zeros(1, dtype=np.int64),
        np.array([t.u0 for t in tabs]), np.array([t.du for t in tabs]),
        np.array([t.scale_m for t in tabs]), np.array([t.x_tx_m for t in tabs]), vals,
        np.array([t.values.shape[1] for t in tabs]), np.zeros((kernels.R_ROWS, 2, 1)),
        0.0, 20.0, np.zeros((0, 2)), np.ones((1, 2)), -1, kernels.FADE_GAIN, -1, 0.0, 0.0,
        10.0 ** (fade / 10.0), 0.0, -1, -1,
        -1e9, -200.0, 0.01, np.zeros(2),
        np.array([ids[0]]), np.array([mode], dtype=np.int8), tracking, ignoring,
        ids, np.array([6.0, 6.0]), np.array([20.0, 20.0]), np.array([80.0, 80.0]),
        np.array([1, 1]), np.ones(1), out["score"], best, flags["got"], out["rssi"],
        flags["dec"], out["zs"], out["zl"], out["zo"], rid, flags["served"],
        np.zeros((1, 2), dtype=np.int64), np.zeros((1, 2)), second["rssi"], rid2,
        second["zs"], second["zl"], second["zo"],
    )  # fmt: skip
    assert flags["got"][0]
    assert second["zs"][0] == 6.0
    assert second["zl"][0] == 20.0
    assert second["zo"][0] == 80.0
    return int(best[0]), int(rid2[0]), float(second["rssi"][0])


@pytest.mark.parametrize("order", [(0, 1), (1, 0)])
def test_the_tracked_rsu_wins_over_a_stronger_one_in_any_order(order: tuple[int, int]) -> None:
    acquiring, ignoring = 2, 10
    ids = [r.rsu_id for r in scenarios.load("two_rsus").rsus]
    # The frame not kept is the second frame, with its own power.
    best, second, rx = _keep(-80.0, -60.0, acquiring, order)
    assert (best, second) == (0, ids[1])
    assert rx == pytest.approx(-60.0)
    # An RSU the IVU ignores comes last, even when it is the strongest.
    best, second, rx = _keep(-60.0, -80.0, ignoring, order)
    assert (best, second) == (1, ids[0])
    assert rx == pytest.approx(-60.0)
    # Not tracking anything: the strongest.
    best, second, rx = _keep(-60.0, -80.0, 0, order)
    assert (best, second) == (0, ids[1])
    assert rx == pytest.approx(-80.0)
