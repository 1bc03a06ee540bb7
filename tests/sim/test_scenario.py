"""Scenario files: every shipped one validates; bad input names file, key and allowed values."""

from __future__ import annotations

import pathlib

import pytest

from rfbump import scenarios
from rfbump.errors import ScenarioError
from rfbump.sim.scenario import parse_scenario


def test_shipped_scenarios_are_the_promised_ones() -> None:
    assert {"paper", "highway", "wet_trucks", "two_rsus"} <= set(scenarios.names())


@pytest.mark.parametrize("name", scenarios.names())
def test_every_shipped_scenario_validates(name: str) -> None:
    sc = scenarios.load(name)
    assert sc.rsus
    assert sc.vehicles >= 1


def test_highway_has_traffic_both_ways_and_the_wet_road_is_wet() -> None:
    hw = scenarios.load("highway")
    assert hw.lanes_forward_m
    assert hw.lanes_reverse_m
    assert hw.forward.share > 0
    assert hw.reverse.share > 0
    assert scenarios.load("wet_trucks").friction < 0.5
    assert len(scenarios.load("two_rsus").rsus) == 2


def _write(tmp_path: pathlib.Path, text: str) -> pathlib.Path:
    p = tmp_path / "bad.toml"
    p.write_text(text, encoding="utf-8")
    return p


@pytest.mark.parametrize(
    ("text", "fragments"),
    [
        ('[channel]\npathloss = "okumura"\n', ["channel.pathloss", "free_space", "3gpp_highway"]),
        ('[channel]\nfading = "ricean"\n', ["channel.fading", "rician", "nakagami"]),
        ("[channel]\nshadowing_db = -3\n", ["channel.shadowing_db", "[0, 20]"]),
        ('[road]\nlength_m = "long"\n', ["road.length_m", "expected a number"]),
        ('[road]\nsurface = "icy"\n', ["road.surface", "dry", "wet"]),
        ("colour = 3\n", ["colour", "unknown key", "channel"]),
        ("[[rsus]]\nzone_speed_kmh = 30\n", ["rsus[0].zone_speed_kmh", "[1, 12]"]),
        ('[[rsus]]\ncarriageway = "up"\n', ["rsus[0].carriageway", "forward", "reverse"]),
        ("[traffic.forward]\nmix = { tank = 1.0 }\n", ["traffic.forward.mix.tank", "car"]),
        ("[vehicles.car]\nmax_decel_mps2 = 40\n", ["vehicles.car.max_decel_mps2", "[0.5, 15]"]),
        ("[traffic]\nvehicles = 0\n", ["traffic.vehicles", "[1, 1e8]"]),
        ("[idm]\ntime_headway_s = 0\n", ["idm.time_headway_s", "[0.1, 10]"]),
    ],
)
def test_bad_files_name_file_key_and_allowed(
    tmp_path: pathlib.Path, text: str, fragments: list[str]
) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        scenarios.load(path)
    msg = str(info.value)
    assert str(path) in msg
    for frag in fragments:
        assert frag in msg


def test_not_toml_and_missing_file(tmp_path: pathlib.Path) -> None:
    with pytest.raises(ScenarioError, match="not valid TOML"):
        scenarios.load(_write(tmp_path, "[road\n"))
    with pytest.raises(ScenarioError, match="shipped: "):
        scenarios.load("no_such_scenario")


def test_parse_defaults_to_a_single_forward_lane() -> None:
    sc = parse_scenario({})
    assert sc.lanes_forward_m == (-1.75,)
    assert sc.lanes_reverse_m == ()
