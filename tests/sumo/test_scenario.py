"""Scenario parsing and validation, the demand draw and the IVU row pool (no SUMO needed)."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

from rfbump.errors import ParameterError, ScenarioError
from rfbump.ivu.controller import IvuParams, init_state
from rfbump.sumo.ivu_pool import IvuPool
from rfbump.sumo.network import draw_demand
from rfbump.sumo.scenario import (
    Schedule,
    SumoScenario,
    check_ivu,
    load_scenario,
    parse_scenario,
    site_scenario,
)

SHIPPED = pathlib.Path(__file__).resolve().parents[2] / "src/rfbump/sumo/scenarios/highway.toml"


def test_shipped_scenario_loads() -> None:
    sc = load_scenario(SHIPPED)
    assert sc.name == "highway"
    assert sc.rsus[0].carriageway == "eastbound"
    assert sc.demand.penetration == pytest.approx(0.7)
    assert [c.name for c in sc.demand.classes] == ["car", "minibus", "truck"]


def test_defaults_are_the_papers() -> None:
    rsu = parse_scenario({}, name="x").rsus[0]
    assert (rsu.before_bump_m, rsu.zone_speed_kmh, rsu.zone_length_m) == (80.0, 6.0, 20.0)


@pytest.mark.parametrize(
    ("doc", "name"),
    [
        ({"road": {"length_m": 50.0}}, "road.length_m"),
        ({"rsu": [{"zone_speed_kmh": 30.0}]}, "rsu.zone_speed_kmh"),
        ({"rsu": [{"carriageway": "north"}]}, "rsu.carriageway"),
        ({"demand": {"penetration": 1.5}}, "demand.penetration"),
        ({"demand": {"classes": [{"name": "car", "share": 0.5}]}}, "sum of shares"),
    ],
)
def test_out_of_range_values_are_named(doc: dict, name: str) -> None:
    with pytest.raises(ParameterError, match=name.replace(".", r"\.")):
        parse_scenario(doc, name="x")


@pytest.mark.parametrize(
    ("doc", "key"),
    [
        ({"roads": {}}, "roads"),
        ({"road": {"width": 3}}, "width"),
        ({"schedule": {"start_clock": "25h"}}, "start_clock"),
        ({"demand": {"classes": [{"name": "tuktuk", "share": 1.0}]}}, "tuktuk"),
    ],
)
def test_bad_keys_are_named(doc: dict, key: str) -> None:
    with pytest.raises(ScenarioError, match=key):
        parse_scenario(doc, name="x")


def test_missing_file_is_a_scenario_error(tmp_path: pathlib.Path) -> None:
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "nope.toml")


def test_school_hours_window() -> None:
    s = Schedule(start_clock_s=13 * 3600 + 55 * 60, school_hours=((7 * 3600.0, 14 * 3600.0),))
    assert s.active(0.0)
    assert s.active(299.0)
    assert not s.active(301.0)


def test_demand_is_poisson_and_independent_of_penetration() -> None:
    sc = SumoScenario()
    full = draw_demand(sc)
    from dataclasses import replace

    half = draw_demand(replace(sc, demand=replace(sc.demand, penetration=0.5)))
    assert [(v.vehicle_id, v.depart_s, v.vclass) for v in full] == [
        (v.vehicle_id, v.depart_s, v.vclass) for v in half
    ]
    assert all(v.equipped for v in full)
    share = np.mean([v.equipped for v in half])
    assert 0.35 < share < 0.65
    east = [v.depart_s for v in full if v.carriageway == "eastbound"]
    # 900 veh/h over 300 s: 75 expected, Poisson s.d. about 8.7
    assert 50 < len(east) < 100


def test_pool_reuses_and_grows_rows_with_fresh_state() -> None:
    params = IvuParams()
    pool = IvuPool(params, capacity=2)
    a = pool.add("a")
    pool.add("b")
    pool.state.limit_mps[a] = 1.0
    pool.state.GP[a] = 7.0  # a belief's cell masses
    pool.remove("a")
    c = pool.add("c")
    assert c == a
    fresh = init_state(1, params)
    assert pool.state.limit_mps[c] == fresh.limit_mps[0]
    np.testing.assert_array_equal(pool.state.GP[c], fresh.GP[0])
    pool.state.limit_mps[pool.row_of["b"]] = 3.0
    pool.state.GP[pool.row_of["b"]] = 5.0
    pool.add("d")  # full: grows
    assert pool.capacity == 4
    assert pool.state.limit_mps[pool.row_of["b"]] == 3.0
    assert (pool.state.GP[pool.row_of["b"]] == 5.0).all()  # kept over the growth
    assert pool.state.GP.shape[0] == 4
    np.testing.assert_array_equal(pool.state.SI[pool.row_of["d"]], fresh.SI[0])


SIM_SCENARIOS = pathlib.Path(__file__).resolve().parents[2] / "scenarios"


def test_simulator_scenarios_map_onto_sumo() -> None:
    hw = load_scenario(SIM_SCENARIOS / "highway.toml")
    # one RSU per carriageway, each with its own bump site at its zone start
    assert {r.carriageway for r in hw.rsus} == {"eastbound", "westbound"}
    assert hw.road.bump_position_m == pytest.approx(1300.0 + 80.0)
    assert hw.road.westbound_bump_m + hw.road.physical_bump_length_m == pytest.approx(1100 - 80)
    assert hw.road.lanes_per_direction == 2
    assert hw.road.lane_width_m == pytest.approx(3.5)  # the file's lanes at 1.75 and 5.25 m
    # the radios and the channel are the simulator's own, untouched
    assert hw.sim is not None
    assert site_scenario(hw) is hw.sim
    assert hw.sim.channel.pathloss.model == "3gpp_highway"
    assert [r.tx.height_m for r in hw.sim.rsus] == [4.0, 4.0]
    assert sum(c.share for c in hw.demand.classes) == pytest.approx(1.0)
    # about `vehicles` vehicles on average
    expected = (hw.demand.eastbound_vph + hw.demand.westbound_vph) * hw.demand.duration_s / 3600
    assert expected == pytest.approx(400.0)
    paper_sc = load_scenario(SIM_SCENARIOS / "paper.toml")
    assert paper_sc.road.speed_limit_kmh == pytest.approx(120.0)
    assert [r.carriageway for r in paper_sc.rsus] == ["eastbound"]


def test_two_rsus_on_one_carriageway_map_to_two_sites() -> None:
    """two_rsus.toml: two zones 250 m apart on the forward carriageway."""
    sc = load_scenario(SIM_SCENARIOS / "two_rsus.toml")
    assert [(r.carriageway, r.bump_position_m) for r in sc.rsus] == [
        ("eastbound", 1080.0),
        ("eastbound", 1330.0),
    ]
    # a carriageway's further sites span the road: physical bumps on both
    assert sc.road.sites_m("eastbound") == (1080.0, 1330.0)
    assert sc.road.sites_m("westbound") == (1080.0, 1330.0)
    assert [r.tx.x_m for r in site_scenario(sc).rsus] == [1000.0, 1250.0]


def test_bump_sites_are_validated() -> None:
    with pytest.raises(ParameterError, match="more_bump_positions_m"):
        parse_scenario({"road": {"more_bump_positions_m": [702.0]}}, name="x")
    with pytest.raises(ParameterError, match=r"rsu\.bump_position_m"):
        parse_scenario({"rsu": [{"bump_position_m": 500.0}]}, name="x")
    with pytest.raises(ParameterError, match="one RSU per bump site"):
        parse_scenario({"rsu": [{}, {}]}, name="x")
    two = parse_scenario(
        {
            "road": {"more_bump_positions_m": [950.0]},
            "rsu": [{}, {"bump_position_m": 950.0}],
        },
        name="x",
    )
    assert [r.tx.x_m for r in site_scenario(two).rsus] == [620.0, 870.0]


@pytest.mark.parametrize("name", ["highway.toml", "paper.toml", "wet_trucks.toml"])
def test_the_ivu_is_built_as_the_simulator_builds_it(name: str) -> None:
    """Same file, same IVU: the co-simulation calls the simulator's make_ivu_params."""
    import tomllib

    from rfbump.sim.engine import make_ivu_params
    from rfbump.sim.scenario import parse_scenario as parse_sim

    path = SIM_SCENARIOS / name
    sim = parse_sim(tomllib.loads(path.read_text(encoding="utf-8")), source=str(path))
    assert check_ivu(load_scenario(path)) == make_ivu_params(sim)


def test_native_scenario_has_a_simulator_site() -> None:
    """The co-simulation's own format maps onto the simulator's road frame."""
    sc = load_scenario(SHIPPED)
    sim = site_scenario(sc)
    w = sc.road.lane_width_m
    assert sim.lanes_forward_m == pytest.approx((-w / 2, -1.5 * w))
    (rsu,) = sim.rsus
    assert rsu.carriageway == 1
    assert rsu.zone_start_m == pytest.approx(sc.road.bump_position_m)
    assert rsu.tx.y_m == pytest.approx(-(2 * w + sc.rsus[0].lateral_offset_m))
    assert rsu.tx.antenna.front_to_back_db == 0.0  # antenna = "paper"
    # [ivu] reaches the controller's parameters unchanged
    tuned = parse_scenario({"ivu": {"eps": 1e-3, "calibration": "none"}}, name="x")
    assert site_scenario(tuned).ivu == {"eps": 1e-3, "calibration": "none"}
    params = check_ivu(tuned)
    assert params.eps == 1e-3
    assert params.tables.ids.tolist() == [-1]  # no survey: the generic model only
    with pytest.raises(ScenarioError, match=r"ivu\.no_such_field"):
        check_ivu(parse_scenario({"ivu": {"no_such_field": 1}}, name="x"))


def test_the_site_table_comes_from_a_survey_not_the_channel() -> None:
    """calibration = "site" (the default): the survey the simulator drives, never ground truth."""
    from rfbump.ivu import sitetable
    from rfbump.sim.engine import ground_truth_survey, survey_of

    sim = site_scenario(load_scenario(SHIPPED))
    tables = check_ivu(load_scenario(SHIPPED)).tables
    surveyed = sitetable.from_survey(survey_of(sim))
    oracle = sitetable.from_survey(ground_truth_survey(sim))
    assert tables.ids.tolist() == [1, -1]  # the RSU is surveyed
    np.testing.assert_array_equal(tables.tab, surveyed.tab)
    np.testing.assert_array_equal(tables.noise, surveyed.noise)
    assert not np.array_equal(tables.tab, oracle.tab)


def test_the_old_estimator_key_is_refused_by_name(tmp_path: pathlib.Path) -> None:
    """The controller has no estimator to choose any more: the key is unknown, and named."""
    f = tmp_path / "old.toml"
    f.write_text('[ivu]\nestimator = "fit"\n', encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"ivu\.estimator"):
        load_scenario(f)


@pytest.mark.parametrize("mode", ["gnss", "marker"])
def test_positioning_other_than_rssi_is_refused(tmp_path: pathlib.Path, mode: str) -> None:
    """The co-simulation models RSSI positioning only; a file asking for more says so."""
    text = (SIM_SCENARIOS / "paper.toml").read_text(encoding="utf-8")
    f = tmp_path / "p.toml"
    f.write_text(f'positioning = "{mode}"\n' + text, encoding="utf-8")
    with pytest.raises(ScenarioError, match=f"positioning.*{mode}.*rssi"):
        load_scenario(f)
    sim = site_scenario(load_scenario(SIM_SCENARIOS / "paper.toml"))
    from dataclasses import replace

    with pytest.raises(ParameterError, match=f"positioning = '{mode}'"):
        SumoScenario(sim=replace(sim, positioning=mode))


def test_sumo_table_of_a_simulator_scenario(tmp_path: pathlib.Path) -> None:
    text = (SIM_SCENARIOS / "paper.toml").read_text(encoding="utf-8")
    f = tmp_path / "p.toml"
    f.write_text(text + '\n[sumo]\npenetration = 0.4\nstart_clock = "07:30"\n', encoding="utf-8")
    sc = load_scenario(f)
    assert sc.demand.penetration == pytest.approx(0.4)
    assert sc.schedule.active(0.0)
    f.write_text(text + "\n[sumo]\nspeed = 3\n", encoding="utf-8")
    with pytest.raises(ScenarioError, match="speed"):
        load_scenario(f)
