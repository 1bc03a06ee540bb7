"""One scenario for every driver: the co-simulation's plan of it, the demand draw, the IVU pool.

No SUMO needed here.
"""

from __future__ import annotations

import pathlib
import tomllib
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

from rfbump.errors import ParameterError, ScenarioError
from rfbump.ivu.controller import IvuParams, init_state
from rfbump.sim.engine import make_ivu_params
from rfbump.sim.scenario import parse_scenario as parse_sim
from rfbump.sumo.ivu_pool import IvuPool
from rfbump.sumo.network import draw_demand
from rfbump.sumo.scenario import (
    DEFAULT_CLASSES,
    Demand,
    PhysicalBump,
    Road,
    Rsu,
    Schedule,
    SumoScenario,
    cosim_plan,
    load_scenario,
    two_way_road,
)

ROOT = pathlib.Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "src/rfbump/sumo/scenarios/highway.toml"
SIM_SCENARIOS = ROOT / "scenarios"


def test_shipped_scenario_loads() -> None:
    sc = load_scenario(SHIPPED)
    assert sc.name == "highway"
    assert sc.rsus[0].carriageway == "eastbound"
    assert sc.demand.penetration == pytest.approx(0.7)
    assert [c.name for c in sc.demand.classes] == ["car", "minibus", "truck"]
    assert sc.demand.duration_s == 600.0
    assert sc.schedule.start_clock_s == 13 * 3600 + 55 * 60


def test_the_shipped_file_is_one_scenario_for_every_driver() -> None:
    """The simulator's and the rig's loader read the same file to the same scenario."""
    from rfbump.scenarios import load
    from rfbump.sim.toml_out import scenario_toml

    sim = load(SHIPPED)
    assert load_scenario(SHIPPED).sim == sim
    assert sim.sumo.penetration == 0.7
    assert sim.sumo.classes[1] == replace(DEFAULT_CLASSES["minibus"], share=0.2)
    # written back as TOML ([sumo] included) it reads back the same
    assert parse_sim(tomllib.loads(scenario_toml(sim)), source="x") == sim


def test_defaults_are_the_papers() -> None:
    rsu = cosim_plan(two_way_road()).rsus[0]
    assert (rsu.before_bump_m, rsu.zone_speed_kmh, rsu.zone_length_m) == (80.0, 6.0, 20.0)


def test_a_generated_road_survives_the_round_trip() -> None:
    """cosim_plan(two_way_road(parts)) gives the parts back: one model, two views."""
    road = Road(length_m=1300.0, bump_position_m=600.0, more_bump_positions_m=(850.0,))
    rsus = (Rsu(bump_position_m=600.0, antenna="yagi"), Rsu(bump_position_m=850.0))
    demand = Demand(duration_s=70.0, eastbound_vph=1300.0, westbound_vph=700.0, penetration=0.3)
    bump = PhysicalBump(crossing_speed_median_kmh=9.0, crossing_speed_max_kmh=25.0)
    sched = Schedule(start_clock_s=8 * 3600.0)
    sc = two_way_road(
        name="rt",
        seed=9,
        road=road,
        rsus=rsus,
        demand=demand,
        physical_bump=bump,
        schedule=sched,
        step_length_s=0.2,
    )
    plan = cosim_plan(sc)
    assert (plan.road, plan.rsus, plan.demand) == (road, rsus, demand)
    assert (plan.physical_bump, plan.schedule, plan.step_length_s) == (bump, sched, 0.2)
    assert (plan.name, plan.seed, plan.sim) == ("rt", 9, sc)
    assert plan.with_seed(3).sim == replace(sc, seed=3)
    assert plan.with_penetration(0.9).demand == replace(demand, penetration=0.9)


@pytest.mark.parametrize(
    ("build", "name"),
    [
        (lambda: Road(length_m=50.0), "road.length_m"),
        (lambda: Rsu(zone_speed_kmh=30.0), "rsu.zone_speed_kmh"),
        (lambda: Rsu(carriageway="north"), "rsu.carriageway"),
        (lambda: Demand(penetration=1.5), "demand.penetration"),
        (lambda: Demand(classes=(replace(Demand().classes[0], share=0.5),)), "sum of shares"),
        # No vehicle at all (the simulator's side of the plan would have none to drive).
        (lambda: Demand(eastbound_vph=0.0, westbound_vph=0.0), "demand: vehicles in all"),
        (lambda: Demand(duration_s=10.0, eastbound_vph=100.0, westbound_vph=0.0), "vehicles in"),
    ],
)
def test_out_of_range_parts_are_named(build: Callable[[], object], name: str) -> None:
    with pytest.raises(ParameterError, match=name.replace(".", r"\.")):
        build()


@pytest.mark.parametrize(
    ("table", "key"),
    [
        ({"penetration": 1.5}, r"sumo\.penetration"),
        ({"penetration": float("nan")}, r"sumo\.penetration"),
        ({"step_length_s": "0.1"}, r"sumo\.step_length_s"),
        ({"duration_s": float("inf")}, r"sumo\.duration_s"),
        ({"start_clock": "25h"}, r"sumo\.start_clock"),
        ({"start_clock": "\uff11\uff13:\uff15\uff15"}, r"sumo\.start_clock"),  # full-width digits
        ({"school_hours": ["14:00-07:00"]}, r"sumo\.school_hours"),
        ({"school_hours": "07:00-14:00"}, r"sumo\.school_hours"),
        ({"crossing_speed_gsd": 9.0}, r"sumo\.crossing_speed_gsd"),
        ({"classes": [{"share": 1.0}]}, r"sumo\.classes\[0\]"),
        ({"classes": []}, r"sumo\.classes"),
        ({"lanes": 2}, r"sumo: unknown key\(s\) lanes"),
    ],
)
def test_bad_sumo_tables_are_named(table: dict, key: str) -> None:
    with pytest.raises(ScenarioError, match=key):
        parse_sim({"sumo": table}, source="f.toml")


@pytest.mark.parametrize(
    ("classes", "match"),
    [
        ([{"name": "tuktuk", "share": 1.0}], r"sumo\.classes\[0\].*tuktuk.*is not built in"),
        ([{"name": "car", "share": 0.5}], r"sumo\.classes \(sum of shares\)"),
        ([{"name": "car", "share": 1.0, "wheels": 3}], r"sumo\.classes\[0\].*wheels"),
        ([{"name": "car", "share": 1.0, "length_m": "4.5"}], r"sumo\.classes\[0\].*length_m"),
        ([{"name": "car", "share": 1.5}], r"sumo\.classes\.car\.share"),
        ([{"name": "car", "share": 1.0, "exempt": 1}], r"sumo\.classes\[0\].*exempt"),
        ([{"name": "car", "share": 1.0, "length_m": -2.0}], r"sumo\.classes\.car\.length_m"),
        ([{"name": "car", "share": 1.0, "max_speed_kmh": 1e9}], r"car\.max_speed_kmh"),
        ([{"name": "car", "share": 1.0, "accel_mps2": float("nan")}], r"accel_mps2"),
    ],
)
def test_sumo_classes_are_checked_where_the_file_is_read(classes: list, match: str) -> None:
    """Every driver reads [sumo], so a bad vehicle type is named whoever reads the file."""
    with pytest.raises(ScenarioError, match=match):
        parse_sim({"sumo": {"classes": classes}}, source="f.toml")


def test_a_class_of_ones_own_is_a_whole_vtype() -> None:
    okada = {
        "name": "okada",
        "share": 1.0,
        "vclass": "motorcycle",
        "emission_class": "HBEFA4/MC_4S_le250cc_Euro-2",
        "length_m": 2.0,
        "accel_mps2": 3.0,
        "decel_mps2": 6.0,
        "max_speed_kmh": 90.0,
    }
    sim = parse_sim({"sumo": {"classes": [okada]}}, source="f.toml")
    plan = cosim_plan(sim)
    assert [(c.name, c.vclass, c.length_m) for c in plan.demand.classes] == [
        ("okada", "motorcycle", 2.0)
    ]
    from rfbump.sim.toml_out import scenario_toml

    assert parse_sim(tomllib.loads(scenario_toml(sim)), source="x") == sim  # written back


def test_the_former_file_format_is_refused_with_a_pointer(tmp_path: pathlib.Path) -> None:
    f = tmp_path / "old.toml"
    f.write_text('[road]\nlength_m = 1200.0\n\n[[rsu]]\ncarriageway = "eastbound"\n')
    with pytest.raises(ScenarioError, match=r"rsu.*former file format.*\[sumo\]"):
        load_scenario(f)


def test_missing_file_and_directory_are_scenario_errors(tmp_path: pathlib.Path) -> None:
    with pytest.raises(ScenarioError, match="no such scenario"):
        load_scenario(tmp_path / "nope")
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "nope.toml")
    (tmp_path / "d.toml").mkdir()
    with pytest.raises(ScenarioError, match="is a directory"):
        load_scenario(tmp_path / "d.toml")


def test_school_hours_window() -> None:
    s = Schedule(start_clock_s=13 * 3600 + 55 * 60, school_hours=((7 * 3600.0, 14 * 3600.0),))
    assert s.active(0.0)
    assert s.active(299.0)
    assert not s.active(301.0)


def test_demand_is_poisson_and_independent_of_penetration() -> None:
    sc = cosim_plan(two_way_road())
    full = draw_demand(sc)
    half = draw_demand(sc.with_penetration(0.5))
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


def test_simulator_scenarios_map_onto_sumo() -> None:
    hw = load_scenario(SIM_SCENARIOS / "highway.toml")
    # one RSU per carriageway, each with its own bump site at its zone start
    assert {r.carriageway for r in hw.rsus} == {"eastbound", "westbound"}
    assert hw.road.bump_position_m == pytest.approx(1300.0 + 80.0)
    assert hw.road.westbound_bump_m + hw.road.physical_bump_length_m == pytest.approx(1100 - 80)
    assert hw.road.lanes_per_direction == 2
    assert hw.road.lane_width_m == pytest.approx(3.5)  # the file's lanes at 1.75 and 5.25 m
    # the radios and the channel are the simulator's own, untouched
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
    assert [r.tx.x_m for r in sc.sim.rsus] == [1000.0, 1250.0]


def test_bump_sites_are_validated() -> None:
    with pytest.raises(ParameterError, match="more_bump_positions_m"):
        Road(more_bump_positions_m=(702.0,))
    with pytest.raises(ParameterError, match=r"rsu\.bump_position_m"):
        two_way_road(rsus=(Rsu(bump_position_m=500.0),))
    with pytest.raises(ParameterError, match="one RSU per bump site"):
        two_way_road(rsus=(Rsu(), Rsu()))
    two = two_way_road(
        road=Road(more_bump_positions_m=(950.0,)), rsus=(Rsu(), Rsu(bump_position_m=950.0))
    )
    assert [r.tx.x_m for r in two.rsus] == [620.0, 870.0]
    # two RSUs announcing one zone on one carriageway cannot be two bump sites
    dup = replace(two, rsus=(two.rsus[0], replace(two.rsus[1], tx=two.rsus[0].tx)))
    with pytest.raises(ScenarioError, match="RSUs 1, 2 announce the same zone"):
        cosim_plan(dup)


@pytest.mark.parametrize("name", ["highway.toml", "paper.toml", "wet_trucks.toml"])
def test_the_ivu_is_built_as_the_simulator_builds_it(name: str) -> None:
    """Same file, same scenario, same IVU: the co-simulation runs make_ivu_params."""
    path = SIM_SCENARIOS / name
    sim = parse_sim(tomllib.loads(path.read_text(encoding="utf-8")), source=str(path))
    plan = load_scenario(path)
    assert plan.sim == sim
    assert make_ivu_params(plan.sim) == make_ivu_params(sim)


def test_the_shipped_road_in_the_simulators_frame() -> None:
    """The co-simulation's road is where the scenario's lanes and RSU are."""
    sc = load_scenario(SHIPPED)
    sim = sc.sim
    w = sc.road.lane_width_m
    assert w == pytest.approx(3.2)
    assert sim.lanes_forward_m == pytest.approx((-w / 2, -1.5 * w))
    (rsu,) = sim.rsus
    assert rsu.carriageway == 1
    assert rsu.zone_start_m == pytest.approx(sc.road.bump_position_m)
    assert rsu.tx.y_m == pytest.approx(-(2 * w + sc.rsus[0].lateral_offset_m))
    assert rsu.tx.antenna.front_to_back_db == 0.0
    assert sc.rsus[0].antenna == "paper"
    # [ivu] reaches the controller's parameters unchanged
    tuned = two_way_road(ivu={"eps": 1e-3, "calibration": "none"})
    assert tuned.ivu == {"eps": 1e-3, "calibration": "none"}
    params = make_ivu_params(tuned)
    assert params.eps == 1e-3
    assert params.tables.ids.tolist() == [-1]  # no survey: the generic model only
    with pytest.raises(ScenarioError, match=r"ivu\.no_such_field"):
        make_ivu_params(two_way_road(ivu={"no_such_field": 1}))


def test_the_site_table_comes_from_a_survey_not_the_channel() -> None:
    """calibration = "site" (the default): the survey the simulator drives, never ground truth."""
    from rfbump.ivu import sitetable
    from rfbump.sim.engine import ground_truth_survey, survey_of

    sim = load_scenario(SHIPPED).sim
    tables = make_ivu_params(sim).tables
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
    sim = load_scenario(SIM_SCENARIOS / "paper.toml").sim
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
    with pytest.raises(ScenarioError, match=r"p\.toml: sumo: unknown key\(s\) speed"):
        load_scenario(f)
