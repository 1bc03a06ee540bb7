"""SUMO co-simulation: each arm on a short road with a couple of hundred vehicles."""

from __future__ import annotations

import importlib.util
import pathlib
from dataclasses import replace

import numpy as np
import pytest

from rfbump import paper
from rfbump.sumo.scenario import Demand, Road, Rsu, Schedule, SumoScenario, cosim_plan, two_way_road

pytestmark = pytest.mark.sumo

if importlib.util.find_spec("libsumo") is None:  # pragma: no cover - CI installs the extra
    pytest.skip(
        "SKIPPED LOUDLY: libsumo is not installed (pip install 'rfbump[sumo]')",
        allow_module_level=True,
    )

from rfbump.sumo.runner import ArmResult, Prepared, prepare, run_arm  # noqa: E402

HAVE_CHANNEL = importlib.util.find_spec("rfbump.radio.channel") is not None
needs_channel = pytest.mark.skipif(
    not HAVE_CHANNEL,
    reason="SKIPPED LOUDLY: rfbump.radio.channel (issue 5's channel models) is not on this tree",
)


def _scenario(
    seed: int = 7,
    penetration: float = 0.7,
    duration_s: float = 300.0,
    road: Road | None = None,
    rsus: tuple[Rsu, ...] = (Rsu(antenna="yagi"),),
    schedule: Schedule | None = None,
) -> SumoScenario:
    # A yagi (20 dB front to back): with the "paper" antenna, 15 dBi toward
    # every vehicle, the two carriageways' RSSI profiles are alike and the IVU
    # cannot tell the other carriageway by RSSI; it brakes most of its
    # equipped vehicles too (in the simulator as well as here).
    return cosim_plan(
        two_way_road(
            name="test",
            seed=seed,
            road=road or Road(length_m=900.0, bump_position_m=450.0),
            rsus=rsus,
            demand=replace(
                Demand(),
                duration_s=duration_s,
                eastbound_vph=1400.0,
                westbound_vph=1000.0,
                penetration=penetration,
            ),
            schedule=schedule,
        )
    )


@pytest.fixture(scope="module")
def prep(tmp_path_factory: pytest.TempPathFactory) -> Prepared:
    return prepare(_scenario(), tmp_path_factory.mktemp("sumo"))


@pytest.fixture(scope="module")
def arms(prep: Prepared) -> dict[str, ArmResult]:
    names = ["none", "physical"] + (["rf"] if HAVE_CHANNEL else [])
    return {a: run_arm(prep, a) for a in names}


def test_demand_is_a_few_hundred_vehicles_on_both_carriageways(prep: Prepared) -> None:
    cws = [v.carriageway for v in prep.vehicles.values()]
    assert 150 <= len(cws) <= 260
    assert cws.count("eastbound") > 50
    assert cws.count("westbound") > 50
    equipped = sum(v.equipped for v in prep.vehicles.values())
    assert 0.5 * len(cws) < equipped < 0.9 * len(cws)  # penetration 0.7


@pytest.mark.parametrize("arm", ["none", "physical", pytest.param("rf", marks=needs_channel)])
def test_every_vehicle_completes_its_route(arms: dict[str, ArmResult], arm: str) -> None:
    v = arms[arm].metrics["vehicles"]
    assert v["arrived"] == v["demand"] == v["inserted"]
    assert v["teleports"] == 0
    assert v["collisions"] == 0


@pytest.mark.parametrize("arm", ["none", "physical", pytest.param("rf", marks=needs_channel)])
def test_emissions_and_travel_times_per_arm(arms: dict[str, ArmResult], arm: str) -> None:
    m = arms[arm].metrics
    assert m["trips"] == m["vehicles"]["demand"]
    assert m["travel_time_s"]["mean"] > 900.0 / 40.0  # no one beats 144 km/h on 900 m
    assert m["co2_kg"] > 0
    assert m["fuel_kg"] > 0
    assert m["nox_g"] > 0
    assert 0 < m["co2_g_per_km"] < 2000
    for cw in ("eastbound", "westbound"):
        assert m["by_carriageway"][cw]["trips"] > 0


def test_physical_bump_slows_everyone_on_both_carriageways(arms: dict[str, ArmResult]) -> None:
    none, phys = arms["none"].metrics, arms["physical"].metrics
    for cw in ("eastbound", "westbound"):
        assert none["bump_site_speed_kmh"][cw]["all"]["mean"] > 60.0
        # crossing speeds are clipped to 30 km/h; SUMO's dawdling keeps them at or below
        assert phys["bump_site_speed_kmh"][cw]["all"]["max"] <= 30.0 * 1.05
    assert phys["travel_time_s"]["mean"] > none["travel_time_s"]["mean"]
    assert phys["co2_kg"] > none["co2_kg"]


@needs_channel
def test_rf_arm_brings_served_equipped_vehicles_to_the_zone_speed(
    prep: Prepared, arms: dict[str, ArmResult]
) -> None:
    rf = arms["rf"]
    served = [v for v, d in prep.vehicles.items() if d.equipped and d.carriageway == "eastbound"]
    assert len(served) > 40
    missing = [v for v in served if v not in rf.zone_max_kmh]
    assert missing == []
    over = {v: rf.zone_max_kmh[v] for v in served if rf.zone_max_kmh[v] > paper.BUMP_SPEED_MAX_KMH}
    assert over == {}
    assert all(rf.bump_speed_kmh[v] <= paper.BUMP_SPEED_MAX_KMH for v in served)


@needs_channel
def test_rf_arm_releases_after_the_zone(prep: Prepared, arms: dict[str, ArmResult]) -> None:
    """Held at the zone speed into the zone, lifted only past its end, before the road's end.

    The controller lets a vehicle up to the bump's bound (12 km/h) once its
    belief puts it past the zone's end but for the zone-speed risk (2 %), and
    lifts the limit once past it but for the envelope's (1e-4).
    """
    rf = arms["rf"]
    zone = prep.scenario.rsus[0].zone_length_m
    served = [v for v, d in prep.vehicles.items() if d.equipped and d.carriageway == "eastbound"]
    assert rf.metrics["ivu"]["not_released"] == 0
    # every one was held at the zone's speed, and the hold ended in the zone at the earliest ...
    holds = [rf.release_start_m.get(v) for v in served]
    assert all(h is not None and h > 0.0 for h in holds)
    assert np.mean([h is not None and h >= zone for h in holds]) >= 0.9  # mostly past its end
    # ... and the limit was lifted past the zone's end, before the end of the road
    assert set(rf.released_after_m) >= set(served)
    assert min(rf.released_after_m[v] for v in served) >= zone
    assert {rf.episodes[v] for v in served} <= {1, 2}  # (2: a blip at the first frames)


@needs_channel
def test_rf_arm_leaves_unequipped_and_opposite_vehicles_alone(
    prep: Prepared, arms: dict[str, ArmResult]
) -> None:
    rf = arms["rf"]
    limited = set(rf.min_limit_kmh)
    wrong = {
        v
        for v in limited
        if not prep.vehicles[v].equipped or prep.vehicles[v].carriageway != "eastbound"
    }
    assert limited
    assert wrong == set()
    # westbound traffic crosses the bump site as fast as without any bump
    west_rf = rf.metrics["bump_site_speed_kmh"]["westbound"]["all"]["mean"]
    west_none = arms["none"].metrics["bump_site_speed_kmh"]["westbound"]["all"]["mean"]
    assert west_rf == pytest.approx(west_none, abs=3.0)


@pytest.mark.parametrize("arm", ["physical", pytest.param("rf", marks=needs_channel)])
def test_same_seed_same_metrics(
    tmp_path: pathlib.Path, arms: dict[str, ArmResult], arm: str
) -> None:
    again = run_arm(prepare(_scenario(), tmp_path), arm)
    assert again.metrics == arms[arm].metrics


def test_queue_is_measured_at_the_site(arms: dict[str, ArmResult]) -> None:
    """E2 detectors before the bump: no queue on the open road, one at the physical bump."""
    none, phys = arms["none"].metrics["queue_m"], arms["physical"].metrics["queue_m"]
    assert none["samples"] > 300  # one sample a second over the run
    assert none["max_m"] == 0.0
    # crossing speeds have a median of 12 km/h, below the 15 km/h halting speed
    assert phys["max_m"] >= 4.5  # at least one car's length
    assert phys["by_carriageway"]["eastbound"]["share_queued"] > 0.0
    assert phys["by_carriageway"]["westbound"]["share_queued"] > 0.0


def test_network_is_the_simulators_road_frame(prep: Prepared) -> None:
    """SUMO's lanes lie where the site's simulator scenario has them (RSSI uses that frame)."""
    import sumolib

    net = sumolib.net.readNet(str(prep.network_file))
    sim = prep.scenario.sim
    for edge, lanes in (("eb_0", sim.lanes_forward_m), ("wb_0", sim.lanes_reverse_m)):
        ys = sorted(round(lane.getShape()[0][1], 2) for lane in net.getEdge(edge).getLanes())
        assert ys == pytest.approx(sorted(lanes))
    xs = [net.getNode(n.getID()).getCoord()[0] for n in net.getNodes()]
    assert min(xs) == pytest.approx(0.0)
    assert max(xs) == pytest.approx(prep.scenario.road.length_m)


@needs_channel
def test_skipping_idle_ticks_changes_nothing(tmp_path: pathlib.Path) -> None:
    """The IVU is skipped only in ticks with no frame where every row is idle."""
    sc = _scenario(
        seed=4,
        duration_s=150.0,
        # on air for the first 40 s only: afterwards the IVUs fall idle (those
        # holding a zone or braking once their release or beacon timeout came)
        schedule=Schedule(start_clock_s=14 * 3600.0 - 40.0),
    )
    prep_ = prepare(sc, tmp_path)
    skipping = run_arm(prep_, "rf_school")
    stepping = run_arm(prep_, "rf_school", skip_idle=False)
    # (IVUs stay busy until they forget the RSU: the vehicles that heard it
    # have left the road before the ticks are skipped.)
    assert skipping.timing_s["ivu_ticks_skipped"] > 20
    assert stepping.timing_s["ivu_ticks_skipped"] == 0
    assert skipping.metrics == stepping.metrics
    assert skipping.commands == stepping.commands
    assert skipping.commands  # the IVU did limit vehicles while on air


@pytest.fixture(scope="module")
def two_sites(tmp_path_factory: pytest.TempPathFactory) -> Prepared:
    """Two RSUs on the eastbound carriageway, zones 250 m apart."""
    sc = _scenario(
        seed=5,
        duration_s=60.0,
        road=Road(length_m=1300.0, bump_position_m=600.0, more_bump_positions_m=(850.0,)),
        rsus=(
            Rsu(bump_position_m=600.0, antenna="yagi"),
            Rsu(bump_position_m=850.0, antenna="yagi"),
        ),
    )
    return prepare(sc, tmp_path_factory.mktemp("two_sites"))


def test_physical_arm_slows_at_every_site(two_sites: Prepared) -> None:
    r = run_arm(two_sites, "physical")
    v = r.metrics["vehicles"]
    assert v["arrived"] == v["demand"] > 20
    assert set(r.episodes.values()) == {2}  # every vehicle crossed both bumps
    for cw in ("eastbound", "westbound"):
        assert r.metrics["bump_site_speed_kmh"][cw]["all"]["max"] <= 30.0 * 1.05
    # one queue detector per site and lane, on both carriageways
    text = (two_sites.out_dir / "physical" / "queue.add.xml").read_text(encoding="utf-8")
    assert text.count("<laneAreaDetector") == 2 * 2 * two_sites.scenario.road.lanes_per_direction


@needs_channel
def test_rf_arm_with_two_rsus_on_a_carriageway(two_sites: Prepared) -> None:
    """Both RSUs are on air and every frame heard goes to the controller.

    Whether each vehicle is brought to the zone speed at both zones, and
    released after the second, is a result of the IVU (reported in the
    README: the simulator finds the same failures on two_rsus.toml), not
    asserted here.
    """
    r = run_arm(two_sites, "rf")
    ivu = r.metrics["ivu"]
    assert r.metrics["vehicles"]["arrived"] == r.metrics["vehicles"]["demand"]
    assert ivu["limited"] > 0
    assert ivu["limited_unserved"] == 0
    eq = {v for v, d in two_sites.vehicles.items() if d.equipped}
    assert set(r.min_limit_kmh) <= eq


def test_other_seed_other_demand(tmp_path: pathlib.Path, prep: Prepared) -> None:
    other = prepare(_scenario(seed=8), tmp_path)
    assert [v.depart_s for v in other.vehicles.values()] != [
        v.depart_s for v in prep.vehicles.values()
    ]


@pytest.fixture(scope="module")
def user_net(tmp_path_factory: pytest.TempPathFactory) -> Prepared:
    """A user's network and routes (here: a generated road's files), RSU on ``eb_0``."""
    from rfbump.sumo.network import draw_demand, write_network, write_routes
    from rfbump.sumo.runner import prepare_user_network

    sc = _scenario(seed=11, duration_s=150.0)
    files = tmp_path_factory.mktemp("user_files")
    layout = write_network(sc, files)
    routes = write_routes(sc, draw_demand(sc), files, layout)
    first = layout.edges["eastbound"][0]  # x = 0 .. 450 m, the bump site starts at 450 m
    return prepare_user_network(
        sc, tmp_path_factory.mktemp("user_out"), layout.net_file, routes, first, 150.0
    )


def test_user_network_none_arm_classifies_by_route(user_net: Prepared) -> None:
    r = run_arm(user_net, "none")
    v = r.metrics["vehicles"]
    assert v["arrived"] == v["loaded"] > 50
    groups = {d.carriageway for d in user_net.vehicles.values()}
    assert groups == {"served", "other"}
    served_ids = {vid for vid, d in user_net.vehicles.items() if d.carriageway == "served"}
    assert all(vid.startswith("e") for vid in served_ids)  # eastbound routes pass eb_0


def test_user_network_rejects_the_physical_arm(user_net: Prepared) -> None:
    from rfbump.errors import ParameterError

    with pytest.raises(ParameterError, match="physical"):
        run_arm(user_net, "physical")


def test_user_network_rsu_must_fit_on_its_edge(tmp_path: pathlib.Path, user_net: Prepared) -> None:
    from rfbump.errors import ScenarioError
    from rfbump.sumo.runner import prepare_user_network

    net, routes = user_net.network_file, user_net.routes_file
    with pytest.raises(ScenarioError, match="does not fit"):
        prepare_user_network(user_net.scenario, tmp_path, net, routes, "eb_0", 400.0)
    with pytest.raises(ScenarioError, match="no edge"):
        prepare_user_network(user_net.scenario, tmp_path, net, routes, "nowhere", 10.0)


@needs_channel
def test_user_network_rf_arm_limits_served_equipped_only(user_net: Prepared) -> None:
    r = run_arm(user_net, "rf")
    served = [v for v, d in user_net.vehicles.items() if d.equipped and d.carriageway == "served"]
    assert len(served) > 15
    assert max(r.zone_max_kmh[v] for v in served) <= paper.BUMP_SPEED_MAX_KMH
    assert r.metrics["ivu"]["limited_unserved"] == 0
    assert r.metrics["ivu"]["not_released"] == 0


@needs_channel
def test_the_papers_scenario_file_in_sumo(tmp_path: pathlib.Path) -> None:
    """Issue 5's scenarios/paper.toml, read by its own parser: one car at 120 km/h."""
    from rfbump.sumo.scenario import load_scenario

    root = pathlib.Path(__file__).resolve().parents[2]
    sc = load_scenario(root / "scenarios" / "paper.toml")
    prep = prepare(sc, tmp_path)
    r = run_arm(prep, "rf")
    assert r.metrics["vehicles"]["arrived"] == len(prep.vehicles) >= 1
    # Every car is limited and released again; how slow it is at the zone's
    # start is a result (reported in the README), not asserted here: with this
    # file's geometry the controller's zone lands a few metres late.
    assert r.metrics["ivu"]["limited"] == len(prep.vehicles)
    assert r.metrics["ivu"]["not_released"] == 0
    assert min(r.min_limit_kmh.values()) == pytest.approx(6.0, abs=0.5)


@needs_channel
def test_cosim_and_engine_agree_on_a_single_vehicle_drive(tmp_path: pathlib.Path) -> None:
    """The paper's drive (one car at 120 km/h, scenarios/paper.toml), in SUMO and in the engine.

    The same site, the same IVU (its site table from the same survey), the
    same channel; SUMO's car at exactly the lane's 120 km/h (no speed
    deviation, no dawdling) against the engine's car traced tick by tick.
    Their speed over position, in the co-simulation's 5 m profile bins, from
    600 m before the zone to its end, differ by at most 5 km/h in any bin;
    braking starts in the same 10 m; both cross the zone at the zone's
    speed (within 1 km/h of each other, under the bump's 12 km/h), the limit
    is lifted past the zone's end in both, within 5 m of each other; and
    their travel times differ by under 10 % (the vehicle models differ:
    SUMO's Krauss car against the engine's IDM and powertrain, mostly in how
    they accelerate after the zone).
    """
    from rfbump.sim import engine
    from rfbump.sumo.network import DemandVehicle, write_network, write_routes
    from rfbump.sumo.runner import PROFILE_BIN_M, PROFILE_RANGE_M
    from rfbump.sumo.scenario import load_scenario

    root = pathlib.Path(__file__).resolve().parents[2]
    sc = load_scenario(root / "scenarios" / "paper.toml")
    layout = write_network(sc, tmp_path)
    car = DemandVehicle("e0", 1.0, "eastbound", "car", True)
    routes = write_routes(sc, [car], tmp_path, layout)
    text = routes.read_text(encoding="utf-8")
    assert text.count('speedDev="0.1"') == 1
    routes.write_text(text.replace('speedDev="0.1"', 'speedDev="0" sigma="0"'), encoding="utf-8")
    prep = Prepared(
        scenario=sc, out_dir=tmp_path, layout=layout, routes_file=routes, vehicles={"e0": car}
    )
    co = run_arm(prep, "rf")
    sim = sc.sim
    en = engine.run(sim, engine.RunOptions(trace_vehicles=1))
    assert en.vehicles == 1
    # speed over position relative to the zone start, in the co-simulation's bins
    start = sim.rsus[0].zone_start_m
    assert prep.bump_along_m("eastbound") == pytest.approx(start)
    prof = co.profile["eastbound"]
    rel = np.array(prof["rel_m"])
    v_co = np.array(prof["speed_kmh"])
    tr = en.traces
    assert tr is not None
    b = np.floor((tr["x_m"] - start + PROFILE_RANGE_M) / PROFILE_BIN_M).astype(np.int64)
    ok = (b >= 0) & (b < rel.size)
    total = np.bincount(b[ok], weights=tr["speed_mps"][ok], minlength=rel.size)
    count = np.bincount(b[ok], minlength=rel.size)
    v_en = np.where(count > 0, total / np.maximum(count, 1), np.nan) * 3.6
    near = (rel > -PROFILE_RANGE_M) & (rel < sim.rsus[0].zone_length_m)
    assert np.isfinite(v_co[near]).all()
    assert np.isfinite(v_en[near]).all()
    assert np.abs(v_co[near] - v_en[near]).max() <= 5.0
    cruise = 120.0

    def onset(v: np.ndarray) -> float:
        return float(rel[np.flatnonzero(near & (v < 0.95 * cruise))[0]])

    assert -400.0 < onset(v_en) < -60.0  # it does brake, well before the zone
    assert abs(onset(v_co) - onset(v_en)) <= 10.0
    zone_co = co.zone_max_kmh["e0"]
    zone_en = float(en.zone_max_speed_mps[0, 0]) * 3.6
    assert max(zone_co, zone_en) <= paper.BUMP_SPEED_MAX_KMH
    assert abs(zone_co - zone_en) <= 1.0
    # where the limit was lifted: the engine's last "released" event
    ev = en.events
    rel_en = ev["x_m"][ev["event"] == engine.EVENT_CODE["released"]] - start
    zone = sim.rsus[0].zone_length_m
    assert rel_en.size >= 1
    assert co.released_after_m["e0"] >= zone
    assert rel_en[-1] >= zone
    assert abs(co.released_after_m["e0"] - rel_en[-1]) <= 5.0
    duration_en = float(en.exit_s[0] - en.spawn_s[0])
    assert co.durations_s["e0"] == pytest.approx(duration_en, rel=0.10)
