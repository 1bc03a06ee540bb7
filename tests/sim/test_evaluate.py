"""The held-out evaluation: its metrics on hand-built runs, and the command end to end."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from rfbump import paper, scenarios
from rfbump.sim import engine
from rfbump.sim.evaluate import pooled, site_metrics, vehicles_for, worst_sites, zones_per_vehicle
from rfbump.sim.metrics import physical_bump_time_lost_s
from rfbump.units import kmh_to_mps


def _result(
    *,
    zone_kmh: list[float],
    exit_s: list[float],
    false_brakings: list[int],
    limited: list[bool],
    peak_decel: list[float],
    held_m: list[float],
    exempt: list[bool],
) -> engine.SimResult:
    """A run of the paper's site (one zone) with every per-vehicle figure given."""
    sc = replace(scenarios.load("paper"), vehicles=len(zone_kmh))
    n = len(zone_kmh)
    desired = np.full(n, kmh_to_mps(72.0))  # 20 m/s
    path = np.full(n, 1000.0)  # 50 s at the desired speed
    nan = np.full((n, 1), np.nan)
    zone = np.array([[kmh_to_mps(v)] for v in zone_kmh])
    return engine.SimResult(
        scenario=sc,
        direction=np.ones(n, dtype=np.int64),
        class_index=np.zeros(n, dtype=np.int64),
        class_names=tuple(sc.classes),
        exempt=np.array(exempt),
        desired_mps=desired,
        entry_m=np.zeros(n),
        spawn_s=np.zeros(n),
        exit_s=np.array(exit_s),
        path_m=np.where(np.isfinite(exit_s), path, np.nan),
        final_limit_mps=np.zeros(n),
        final_speed_mps=np.zeros(n),
        final_state=np.zeros(n, dtype=np.int64),
        limited_at_end=np.array(limited),
        peak_decel_mps2=np.array(peak_decel),
        peak_demand_decel_mps2=np.array(peak_decel),
        peak_jerk_mps3=np.zeros(n),
        collided=np.zeros(n, dtype=bool),
        false_brakings=np.array(false_brakings, dtype=np.int64),
        served=np.ones((n, 1), dtype=bool),
        zone_speed_mps=zone,
        zone_max_speed_mps=zone,
        zone_entry_s=nan,
        trigger_m=nan,
        trigger_speed_mps=nan,
        trigger_error_m=nan,
        ranging_hist=np.zeros(8, dtype=np.int64),
        ivu_zone_error_m=np.array([[v] for v in held_m]),
        steps=1,
        vehicle_rsu_steps=0,
        events={k: np.zeros(0) for k in ("vehicle", "time_s", "x_m", "event", "rsu_id", "value")},
        traces=None,
    )


def _ivu() -> engine.SimResult:
    return _result(
        zone_kmh=[6.0, 20.0, math.nan, 30.0],
        exit_s=[80.0, 90.0, math.nan, 55.0],
        false_brakings=[1, 0, 0, 0],
        limited=[False, False, True, False],
        peak_decel=[3.0, 6.0, 2.0, 9.0],
        held_m=[10.0, 300.0, math.nan, math.nan],
        exempt=[False, False, False, True],
    )


def _oracle() -> engine.SimResult:
    return _result(
        zone_kmh=[6.0, 6.0, 6.0, 30.0],
        exit_s=[70.0, 74.0, 72.0, 55.0],
        false_brakings=[0, 0, 0, 0],
        limited=[False, False, False, False],
        peak_decel=[3.0, 3.0, 3.0, 9.0],
        held_m=[1.0, 1.0, 1.0, math.nan],
        exempt=[False, False, False, True],
    )


def test_a_sites_figures_on_a_hand_built_run() -> None:
    row = site_metrics(_ivu(), _oracle()).row
    # Three approaches served (the exempt vehicle is not one); two crossed; one fast.
    assert row["approaches"] == 3
    assert row["crossed"] == 2
    assert row["not_reaching_zone"] == 1
    assert row["over_12kmh"] == 1
    assert row["share_at_or_below_12kmh"] == pytest.approx(0.5)
    assert row["max_zone_speed_kmh"] == pytest.approx(20.0)
    assert row["false_brakings"] == 1
    assert row["never_released"] == 1
    # The exempt vehicle's 9 m/s^2 is not the IVU's: 6 against mu g (the paper's g = 10).
    assert row["max_decel_ratio"] == pytest.approx(6.0 / (0.7 * paper.G_MPS2))
    # Time lost: 80 - 50 and 90 - 50 s (the third is still on the road).
    assert row["time_lost_p50_s"] == pytest.approx(35.0)
    assert row["time_lost_p95_s"] == pytest.approx(30.0 + 0.95 * 10.0)
    # The oracle's same vehicles: 20, 24, 22 s.
    assert row["oracle_time_lost_p50_s"] == pytest.approx(22.0)
    assert row["time_lost_vs_oracle_p50"] == pytest.approx(35.0 / 22.0)
    bump = float(physical_bump_time_lost_s(np.array([20.0]), np.array([2.0]))[0])
    assert row["physical_bump_time_lost_p50_s"] == pytest.approx(bump)
    assert row["time_lost_ratio_p50"] == pytest.approx(35.0 / bump)
    assert row["held_before_zone_p50_m"] == pytest.approx(155.0)
    assert row["held_before_zone_p95_m"] == pytest.approx(10.0 + 0.95 * 290.0)


def test_pooled_figures_pool_the_vehicles_not_the_sites_medians() -> None:
    a = site_metrics(_ivu(), _oracle())
    a.row.update(index=0, site="a")
    b = site_metrics(_oracle(), _oracle())
    b.row.update(index=1, site="b")
    out = pooled([a, b])
    assert out["sites"] == 2
    assert out["approaches"] == 6
    assert out["over_12kmh"] == 1
    assert out["crossed"] == 5
    assert out["share_at_or_below_12kmh"] == pytest.approx(4 / 5)
    assert out["max_zone_speed_kmh"] == pytest.approx(20.0)
    # Vehicles' time lost: 30, 40 (a) and 20, 24, 22 (b): median 24.
    assert out["time_lost_s"]["p50"] == pytest.approx(24.0)
    assert out["oracle_time_lost_s"]["p50"] == pytest.approx(22.0)
    assert out["time_lost_vs_oracle_p50"] == pytest.approx(24.0 / 22.0)
    assert out["worst"][0]["site"] == "a"
    assert set(out) >= {
        "sites", "approaches", "share_at_or_below_12kmh", "over_12kmh",
        "max_zone_speed_kmh", "false_brakings", "never_released", "max_decel_ratio",
        "time_lost_s", "physical_bump_time_lost_s", "time_lost_ratio_p50",
        "oracle_time_lost_s", "time_lost_vs_oracle_p50", "zone_speed_held_before_zone_m",
        "worst",
    }  # fmt: skip


def test_the_worst_sites_come_first_by_crossings_then_speed() -> None:
    rows = [
        {"index": 0, "site": "ok", "over_12kmh": 0, "max_zone_speed_kmh": 6.0,
         "false_brakings": 0, "never_released": 0, "time_lost_vs_oracle_p50": 1.1},
        {"index": 1, "site": "fast", "over_12kmh": 1, "max_zone_speed_kmh": 90.0,
         "false_brakings": 0, "never_released": 0, "time_lost_vs_oracle_p50": 1.0},
        {"index": 2, "site": "many", "over_12kmh": 3, "max_zone_speed_kmh": 14.0,
         "false_brakings": 0, "never_released": 0, "time_lost_vs_oracle_p50": 1.0},
        {"index": 3, "site": "slow", "over_12kmh": 0, "max_zone_speed_kmh": 6.0,
         "false_brakings": 0, "never_released": 2, "time_lost_vs_oracle_p50": 5.0},
    ]  # fmt: skip
    assert [w["site"] for w in worst_sites(rows, 4)] == ["many", "fast", "slow", "ok"]


def test_approaches_count_zones_not_vehicles() -> None:
    """``--approaches`` asks for approaches: a vehicle is one per zone of its carriageway."""
    hw = scenarios.load("highway")
    fwd, rev = hw.rsus[0], hw.rsus[1]
    assert (fwd.carriageway, rev.carriageway) == (1, -1)
    # Three zones forward, one back; three vehicles in four go forward; a tenth is exempt.
    mix = (("car", 0.9), ("emergency", 0.1))
    sc = replace(
        hw,
        rsus=(fwd, fwd, fwd, rev),
        forward=replace(hw.forward, share=3.0, mix=mix),
        reverse=replace(hw.reverse, share=1.0, mix=mix),
    )
    per = (0.75 * 3 + 0.25 * 1) * 0.9  # 2.25 zones a vehicle, 90 % of vehicles limited
    assert zones_per_vehicle(sc) == pytest.approx(per)
    assert vehicles_for(sc, 5000) == math.ceil(5000 / per)
    # A site nobody is served at asks for the vehicles themselves, and never for none.
    none = replace(sc, forward=replace(sc.forward, mix=(("emergency", 1.0),)),
                   reverse=replace(sc.reverse, mix=(("emergency", 1.0),)))  # fmt: skip
    assert zones_per_vehicle(none) == 0.0
    assert vehicles_for(none, 7) == 7
    assert vehicles_for(sc, 1) == 1


def test_drawn_sites_get_about_the_approaches_asked_for() -> None:
    from rfbump.sim.evaluate import prepare
    from rfbump.sim.sites import draw_site, load_site_spec

    spec = load_site_spec()
    for index in range(6):
        site = draw_site(spec, 11, index)
        sc = prepare(site, vehicles_for(site.today, 2000))
        res = engine.run(sc, engine.RunOptions(independent=True, oracle=True))
        served = int((res.served & ~res.exempt[:, None]).sum())
        # The class mix is drawn vehicle by vehicle: within a few percent.
        assert abs(served - 2000) < 0.06 * 2000, (index, served)


def test_the_oracle_brakes_on_the_plan_to_exactly_where_the_zone_is() -> None:
    sc = replace(scenarios.load("paper"), vehicles=3)
    res = engine.run(sc, engine.RunOptions(independent=True, oracle=True, trace_vehicles=1))
    tr = res.traces
    assert tr is not None
    zone = sc.rsus[0]
    inside = (tr["x_m"] >= zone.zone_start_m) & (tr["x_m"] <= zone.zone_end_m)
    # Held at the zone speed through the zone (the limiter's lag aside) ...
    assert tr["speed_mps"][inside].max() <= kmh_to_mps(zone.zone_speed_kmh) + 0.15
    # ... reached a few metres before it, not hundreds ...
    held = res.ivu_zone_error_m[:, 0]
    assert np.all((held >= 0.0) & (held < 5.0))
    # ... braking no harder than the plan, and released past the zone.
    before = tr["x_m"] < zone.zone_start_m
    assert -tr["accel_mps2"][before].min() <= engine.make_ivu_params(sc).plan_decel_mps2 + 0.3
    assert not res.limited_at_end.any()


def test_evaluate_end_to_end_writes_the_report(tmp_path) -> None:
    from rfbump.cli.main import main

    out = tmp_path / "ev"
    main(["evaluate", "--sites", "2", "--approaches", "16", "--seed", "3", "--out", str(out),
          "--json"])  # fmt: skip
    for name in ("rows.parquet", "report.html", "summary.json", "crossing_speed.png",
                 "time_lost.png", "worst_site.png", "rows.jsonl"):  # fmt: skip
        assert (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sites"] == 2
    assert summary["worst"]
    assert "rerun" in summary["worst"][0]
    import pyarrow.parquet as pq

    rows = pq.read_table(out / "rows.parquet").to_pydict()
    assert len(rows["site"]) == 2
    html = (out / "report.html").read_text()
    assert "What a road authority asks first" in html
    # The worst site's files are written so that its rerun command runs.
    worst = summary["worst"][0]["site"]
    assert (out / "sites" / f"{worst}.toml").exists()
    assert (out / "sites" / f"{worst}.survey.toml").exists()
    from rfbump import scenarios as sc_mod

    again = sc_mod.load(out / "sites" / f"{worst}.toml")
    assert again.ivu["survey"].endswith(f"{worst}.survey.toml")
