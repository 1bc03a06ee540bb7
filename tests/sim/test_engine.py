"""The engine: the paper's profile, no false brakings, reproducibility, every scenario runs."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rfbump import paper, scenarios
from rfbump.sim import engine
from rfbump.sim.metrics import summarize
from rfbump.sim.scenario import FlowSpec, Scenario
from rfbump.units import kmh_to_mps


def _paper(**changes: object) -> Scenario:
    return replace(scenarios.load("paper"), **changes)  # type: ignore[arg-type]


def test_departing_vehicles_are_slowed_at_most_mildly_and_never_held() -> None:
    # Cars that enter past the zone drive away from the RSU (full gain, strong and
    # falling RSSI in this scenario). First heard, their belief cannot yet rule out
    # the pole ahead (the paper's antenna has no front-to-back ratio), so the
    # envelope may slow them a little; none is held for a zone or left limited.
    sc = _paper(
        vehicles=20,
        forward=FlowSpec(speed_kmh=None, entry_m=950.0, mix=(("car", 1.0),)),
        seed=3,
    )
    res = engine.run(sc, engine.RunOptions(independent=True, trace_vehicles=20))
    assert res.served.sum() == 0
    assert res.traces is not None
    assert np.unique(res.traces["vehicle"]).size == 20
    assert float(np.min(res.traces["limit_mps"])) > kmh_to_mps(60.0)
    assert float(np.min(res.final_limit_mps)) == pytest.approx(kmh_to_mps(paper.MAX_SPEED_KMH))
    assert (res.events["event"] == engine.EVENT_CODE["first_decode"]).sum() == 20


def test_other_carriageway_never_brakes() -> None:
    hw = scenarios.load("highway")
    # Only the forward RSU; every vehicle drives the reverse carriageway.
    sc = replace(
        hw,
        rsus=(hw.rsus[0],),
        vehicles=30,
        forward=replace(hw.forward, share=0.0),
        reverse=replace(hw.reverse, share=1.0, mix=(("car", 1.0),)),
    )
    res = engine.run(sc, engine.RunOptions(independent=True))
    m = summarize(res)
    decoded = res.events["event"] == engine.EVENT_CODE["first_decode"]
    assert decoded.sum() >= 25  # they do hear it
    assert m["false_brakings"] == 0
    assert m["false_brakings_by_cause"]["other_carriageway"] == 0
    assert not res.limited_at_end.any()


def test_false_braking_is_detected_when_the_carriageway_is_wrong(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # The check above must be able to fail: a caller that wrongly tells the IVU its
    # heading is the bearing each beacon serves makes the reverse cars brake for the
    # forward RSU.
    real_step = engine.ivu.step

    def buggy_step(state, inputs, params):  # type: ignore[no-untyped-def]
        fr = inputs.frames
        inputs.heading_deg[fr.vehicle] = fr.bearing_deg
        inputs.gnss_course_deg[:] = np.nan
        return real_step(state, inputs, params)

    monkeypatch.setattr(engine.ivu, "step", buggy_step)
    hw = scenarios.load("highway")
    sc = replace(
        hw,
        rsus=(hw.rsus[0],),
        vehicles=6,
        forward=replace(hw.forward, share=0.0),
        reverse=replace(hw.reverse, share=1.0, mix=(("car", 1.0),)),
    )
    m = summarize(engine.run(sc, engine.RunOptions(independent=True)))
    assert m["false_brakings"] > 0
    assert m["false_brakings_by_cause"]["other_carriageway"] == m["false_brakings"]


def test_same_seed_same_results_other_seed_differs() -> None:
    sc = replace(scenarios.load("two_rsus"), vehicles=6)
    opts = engine.RunOptions(replicas=6, trace_vehicles=3)
    a = engine.run(sc, opts)
    b = engine.run(sc, opts)
    c = engine.run(replace(sc, seed=sc.seed + 1), opts)
    assert a.traces is not None
    assert b.traces is not None
    assert c.traces is not None
    for k in a.traces:
        np.testing.assert_array_equal(a.traces[k], b.traces[k])
    np.testing.assert_array_equal(a.zone_speed_mps, b.zone_speed_mps)
    assert summarize(a) == summarize(b)
    assert not np.array_equal(a.traces["rssi_dbm"], c.traces["rssi_dbm"], equal_nan=True)


@pytest.mark.parametrize("name", scenarios.names())
def test_every_scenario_runs(name: str) -> None:
    sc = scenarios.load(name)
    sc = replace(sc, vehicles=min(sc.vehicles, 40))
    res = engine.run(sc, engine.RunOptions(replicas=10))
    m = summarize(res)
    assert m["collisions"] == 0
    assert m["vehicles"] == sc.vehicles
    assert m["still_on_road"] == 0
    assert m["zone_crossings"] == m["served_approaches"] > 0
    assert m["max_decel_mps2"] <= m["decel_limit_mps2"] + 1e-9
    # Events are ordered in time per vehicle and every vehicle entered and left.
    ev = res.events
    assert (ev["event"] == engine.EVENT_CODE["entered"]).sum() == sc.vehicles
    assert (ev["event"] == engine.EVENT_CODE["exited"]).sum() == sc.vehicles


def test_rsus_out_of_range_are_skipped() -> None:
    # A second RSU 40 km away is never evaluated: the vehicle-RSU steps equal
    # those of the paper's single RSU.
    sc = _paper(road_length_m=42_000.0, max_time_s=60.0)
    far = replace(sc.rsus[0], rsu_id=2, tx=replace(sc.rsus[0].tx, x_m=41_000.0))
    one = engine.run(sc)
    two = engine.run(replace(sc, rsus=(sc.rsus[0], far)))
    assert one.vehicle_rsu_steps == two.vehicle_rsu_steps > 0


def test_a_follower_reacts_to_its_braking_leader() -> None:
    # Two cars in one lane, 1.2 s apart: the follower must slow down behind the
    # leader and never run into it, whether or not its own IVU has triggered.
    sc = _paper(
        vehicles=2,
        forward=FlowSpec(speed_kmh=120.0, flow_vph=3000.0, min_headway_s=1.2),
    )
    sc = replace(sc, forward=replace(sc.forward, flow_vph=3000.0))
    res = engine.run(sc, engine.RunOptions(trace_vehicles=2))
    assert res.spawn_s[1] - res.spawn_s[0] >= 1.2
    assert not res.collided.any()
    tr = res.traces
    assert tr is not None
    gap = []
    for t in np.unique(tr["time_s"]):
        at = tr["time_s"] == t
        if at.sum() == 2:
            x0, x1 = (
                tr["x_m"][at][tr["vehicle"][at] == 0][0],
                tr["x_m"][at][tr["vehicle"][at] == 1][0],
            )
            gap.append(x0 - x1)
    # Bumper to bumper (car length 4.5 m) the follower keeps at least a metre.
    assert min(gap) - 4.5 > 1.0
    assert summarize(res)["zone_crossings"] == 2


def test_dense_traffic_with_long_trucks_enters_the_road_without_collisions() -> None:
    # Headways are drawn as times, so at the entry a car may be due 1 s behind a
    # 16 m truck at 50 km/h, its rear still at the entry. Inserted there at the
    # leader's speed, such cars hit the truck (107 collisions in this run before
    # session 13; 1 in the highway's 2,000-vehicle traffic run). Inserted no faster
    # than the IDM safe speed for their gap, and behind the jam distance, none do.
    sc = scenarios.load("highway")
    sc = replace(
        sc,
        vehicles=120,
        max_time_s=200.0,
        forward=replace(sc.forward, flow_vph=3000.0, mix=(("truck", 0.5), ("car", 0.5))),
        reverse=replace(sc.reverse, share=0.0),
    )
    res = engine.run(sc, engine.RunOptions())
    m = summarize(res)
    assert m["vehicles"] == 120
    assert m["collisions"] == 0
    assert m["max_decel_mps2"] <= m["decel_limit_mps2"] + 1e-9


def test_a_marker_not_yet_passed_keeps_the_zone_beyond_it() -> None:
    """The marker's silence counts against every pole that would have given a fix by now.

    On the shipped highway (markers 210 m before the zones) with a detector that all but
    never misses, the envelope's zone start before a vehicle's marker fix, 250-600 m out,
    stays beyond the marker less its confirmation reach (19 m) and one of the grid's
    coarse cells (about 50 m). It used to be folded into the grid once per stretch and
    smeared back behind the marker by resampling: zones 5 m ahead, whatever the miss rate.
    """
    sc = scenarios.load("highway").with_overrides(vehicles=30, positioning="marker")
    sc = sc.with_overrides(ivu={**dict(sc.ivu), "marker_miss_prob": 1e-6})
    t = {k: np.asarray(v) for k, v in engine.run(
        sc, engine.RunOptions(independent=True, trace_vehicles=30)
    ).traces.items()}  # fmt: skip
    nearest = []
    for v in np.unique(t["vehicle"]):
        m = t["vehicle"] == v
        fixed = np.flatnonzero(np.isfinite(t["marker_fix"][m]))
        end = fixed[0] if len(fixed) else int(m.sum())
        ahead = t["ivu_zone_low_m"][m][:end]
        out = t["true_distance_m"][m][:end]
        sel = np.isfinite(ahead) & (out > 250.0) & (out < 600.0)
        if sel.any():
            nearest.append(ahead[sel].min())
    assert len(nearest) >= 25
    assert min(nearest) >= 210.0 - 19.0 - 50.0


def test_a_marker_group_is_two_transmitters_passed_in_the_order_of_travel() -> None:
    """Each RSU's marker and its lead 10 m further out; each carriageway meets them in turn."""
    from rfbump.protocol.frame import MARKER_LEAD_M

    sc = scenarios.load("highway").with_overrides(vehicles=12, positioning="marker")
    lanes = engine.scenario_lanes(sc)
    m = engine._markers(sc, lanes, 0.0, sc.road_length_m)
    rsus = [r for r in sc.rsus if r.marker is not None and r.enabled]
    assert m["marker_x"].size == 2 * len(rsus)
    for r in rsus:
        rows = np.flatnonzero(m["marker_rsu"] == r.rsu_id)
        lead = rows[m["marker_lead"][rows]]
        own = rows[~m["marker_lead"][rows]]
        assert m["marker_x"][own] == pytest.approx(r.marker_x_m)
        assert m["marker_x"][lead] == pytest.approx(r.marker_x_m - r.carriageway * MARKER_LEAD_M)
    res = engine.run(sc, engine.RunOptions(independent=True, trace_vehicles=12))
    t = {k: np.asarray(v) for k, v in res.traces.items()}
    served = {r.rsu_id: r.carriageway for r in rsus}
    orders = set()
    for v in np.unique(t["vehicle"]):
        sel = (t["vehicle"] == v) & (t["marker_rsu"] >= 0)
        for rid in np.unique(t["marker_rsu"][sel]):
            leads = t["marker_lead"][sel & (t["marker_rsu"] == rid)]
            if leads.size == 2:
                on_served = int(res.direction[v]) == served[int(rid)]
                orders.add((on_served, tuple(bool(x) for x in leads)))
    # The served carriageway passes the lead first, the other the marker first.
    assert orders == {(True, (True, False)), (False, (False, True))}
    # Without its lead, a marker is one transmitter.
    single = [replace(r, marker=replace(r.marker, lead=False)) if r.marker else r for r in sc.rsus]
    alone = sc.with_overrides(rsus=tuple(single))
    assert engine._markers(alone, lanes, 0.0, sc.road_length_m)["marker_x"].size == len(rsus)
