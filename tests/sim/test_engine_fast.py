"""The chunked, Numba-compiled engine: same results whichever way it runs."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from rfbump import scenarios
from rfbump.ivu.controller import IvuState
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


def test_every_frame_heard_reaches_the_controller_with_its_payload() -> None:
    # Two RSUs heard by vehicle 0, one by vehicle 2, one link not detected (NaN): the
    # controller gets every detected frame, in vehicle order, each with its own RSU's
    # payload; per vehicle the strongest frame and how many.
    pair_v = np.array([0, 0, 1, 2], dtype=np.int64)
    pair_r = np.array([0, 1, 0, 1], dtype=np.int64)
    pair_rssi = np.array([-80.0, -60.0, np.nan, -70.0])
    pair_dec = np.array([True, False, True, True])
    ids = np.array([11, 12], dtype=np.int64)
    vz, length, off = np.array([6.0, 9.0]), np.array([20.0, 25.0]), np.array([80.0, 90.0])
    mark, bear = np.array([200.0, np.nan]), np.array([90.0, 270.0])
    lat, lon = np.array([6.5, 6.6]), np.array([3.4, 3.5])
    m = 8
    out_i = np.zeros(m, dtype=np.int64)
    out_r = np.zeros(m, dtype=np.int64)
    out_dec = np.zeros(m, dtype=np.bool_)
    out_f = {k: np.zeros(m) for k in ("rssi", "vz", "len", "off", "mark", "bear", "lat", "lon")}
    best = np.full(3, np.nan)
    count = np.zeros(3, dtype=np.int64)
    got = kernels.frames_of(
        0, 4, pair_v, pair_r, pair_rssi, pair_dec, ids, vz, length, off, mark, bear, lat, lon,
        out_i, out_r, out_f["rssi"], out_dec, out_f["vz"], out_f["len"], out_f["off"],
        out_f["mark"], out_f["bear"], out_f["lat"], out_f["lon"], best, count,
    )  # fmt: skip
    assert got == 3
    np.testing.assert_array_equal(out_i[:3], [0, 0, 2])
    np.testing.assert_array_equal(out_r[:3], [11, 12, 12])
    np.testing.assert_array_equal(out_f["rssi"][:3], [-80.0, -60.0, -70.0])
    np.testing.assert_array_equal(out_dec[:3], [True, False, True])
    np.testing.assert_array_equal(out_f["vz"][:3], [6.0, 9.0, 9.0])
    np.testing.assert_array_equal(out_f["off"][:3], [80.0, 90.0, 90.0])
    np.testing.assert_array_equal(out_f["mark"][:3], [200.0, np.nan, np.nan])
    np.testing.assert_array_equal(out_f["lat"][:3], [6.5, 6.6, 6.6])
    np.testing.assert_array_equal(best, [-60.0, np.nan, -70.0])
    np.testing.assert_array_equal(count, [2, 0, 1])
