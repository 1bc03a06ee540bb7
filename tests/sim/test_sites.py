"""The site generator: every drawn site validates, seeds repeat, every bound holds."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from rfbump.errors import ScenarioError
from rfbump.sim.scenario import parse_scenario
from rfbump.sim.sites import (
    RELEASE_KMH,
    Choice,
    Uniform,
    draw_site,
    draw_sites,
    load_site_spec,
    parse_site_spec,
)
from rfbump.sim.toml_out import scenario_toml

SPEC = load_site_spec()
SITES = draw_sites(SPEC, 60, seed=20261224)


def _bounds(table: str, key: str) -> tuple[float, float]:
    d = SPEC.get(table, key)
    assert isinstance(d, Uniform)
    return d.lo, d.hi


def _within(value: float, table: str, key: str, slack: float = 1e-9) -> bool:
    lo, hi = _bounds(table, key)
    return lo - slack <= value <= hi + slack


def test_every_drawn_site_is_an_ordinary_scenario_that_reads_back_from_toml() -> None:
    for site in SITES:
        for sc in (site.surveyed, site.today):
            back = parse_scenario(tomllib.loads(scenario_toml(sc)), source=sc.name)
            assert back == sc, sc.name


def test_the_same_seed_draws_the_same_sites_and_a_site_does_not_depend_on_how_many() -> None:
    again = draw_sites(SPEC, 60, seed=20261224)
    assert [s.today for s in again] == [s.today for s in SITES]
    assert [s.surveyed for s in again] == [s.surveyed for s in SITES]
    assert draw_site(SPEC, 20261224, 37).today == SITES[37].today
    other = draw_sites(SPEC, 5, seed=20261225)
    assert all(a.today != b.today for a, b in zip(other, SITES, strict=False))


def test_every_distribution_bound_holds_on_every_site() -> None:
    for site in SITES:
        sc, sv = site.today, site.surveyed
        lanes = len(sc.lanes_forward_m)
        assert _within(lanes, "road", "lanes")
        assert len(sc.lanes_reverse_m) == lanes
        for cw in (1, -1):
            own = [r for r in sv.rsus if r.carriageway == cw]
            assert _within(len(own), "rsus", "per_carriageway")
            poles = sorted(r.tx.x_m for r in own)
            for a, b, r in zip(poles, poles[1:], sorted(own, key=lambda r: r.tx.x_m), strict=False):
                gap = b - a
                # Spacing as drawn, unless the previous zone needed more room.
                assert gap >= _bounds("rsus", "spacing_m")[0] - 1e-9 or gap >= 20.0 + (
                    r.zone_offset_m + r.zone_length_m
                )
        width = abs(sc.lanes_forward_m[1] - sc.lanes_forward_m[0]) if lanes > 1 else None
        if width is not None:
            assert _within(width, "road", "lane_width_m")
        for r in sv.rsus:
            lanes_y = sc.lanes_forward_m if r.carriageway > 0 else sc.lanes_reverse_m
            outer = max(abs(y) for y in lanes_y)
            setback = abs(r.tx.y_m) - outer - (width or 0.0) / 2.0
            if width is not None:
                assert _within(setback, "rsus", "setback_m", 1e-6)
            assert _within(r.tx.height_m, "rsus", "height_m")
            assert _within(r.tx.antenna.gain_dbi, "rsus", "gain_dbi")
            assert _within(r.tx.antenna.beamwidth_deg, "rsus", "beamwidth_deg")
            assert _within(r.tx.antenna.front_to_back_db, "rsus", "front_to_back_db")
            base = 180.0 if r.carriageway > 0 else 0.0
            assert abs(r.tx.boresight_deg - base) <= _bounds("rsus", "aim_error_deg")[1] + 1e-9
            lo, hi = _bounds("rsus", "tilt_deg")
            err = _bounds("rsus", "tilt_error_deg")[1]
            assert lo - err - 1e-9 <= r.tx.tilt_deg <= hi + err + 1e-9
            assert _within(r.tx.tx_power_dbm, "rsus", "tx_power_dbm")
            assert _within(r.zone_offset_m, "rsus", "zone_offset_m")
            assert _within(r.zone_length_m, "rsus", "zone_length_m")
            assert _within(r.zone_speed_kmh, "rsus", "zone_speed_kmh")
            assert 0.0 <= r.zone_start_m <= sc.road_length_m
            assert 0.0 <= r.zone_end_m <= sc.road_length_m
        ch = sv.channel
        total = math.hypot(ch.shadowing_db, ch.site_shadowing_db)
        assert _within(total, "channel", "shadowing_db", 1e-9)
        assert _within(ch.decorrelation_m, "channel", "decorrelation_m")
        share = ch.site_shadowing_db**2 / total**2 if total > 0 else 0.0
        assert _within(share, "channel", "site_share", 1e-9)
        assert ch.pathloss.model in SPEC.get("channel", "pathloss").options  # type: ignore[union-attr]
        assert ch.fading.model in SPEC.get("channel", "fading").options  # type: ignore[union-attr]
        for cls in sc.classes.values():
            assert cls.speed_max_kmh <= RELEASE_KMH + 1e-9
        # Drift: only what the drift table allows, and the IVU's site is the surveyed one.
        lost = [
            a.tx.tx_power_dbm - b.tx.tx_power_dbm for a, b in zip(sv.rsus, sc.rsus, strict=True)
        ]
        assert np.allclose(lost, lost[0])
        assert _within(lost[0], "drift", "tx_power_lost_db")
        moved = [
            abs(a.tx.boresight_deg - b.tx.boresight_deg)
            for a, b in zip(sv.rsus, sc.rsus, strict=True)
        ]
        assert max(moved) <= _bounds("drift", "aim_moved_deg")[1] + 1e-9
        assert sc.friction <= sv.friction
        assert sc.channel.site_seed == sv.channel.site_seed
        assert _within(sc.channel.site_changed, "drift", "shadowing_changed") or (
            sv.channel.site_shadowing_db == 0 and sc.channel.site_changed == 0
        )


def test_the_sites_cover_what_the_spec_allows() -> None:
    models = {s.traits["pathloss"] for s in SITES}
    assert models == set(SPEC.get("channel", "pathloss").options)  # type: ignore[union-attr]
    counts = {len([r for r in s.today.rsus if r.carriageway > 0]) for s in SITES}
    assert counts == {1, 2, 3, 4}
    assert {s.traits["surface"] for s in SITES} == {"dry", "wet", "gravel"}
    assert any(s.drift["rain"] for s in SITES)


def test_a_spec_of_its_own_gives_only_what_it_changes() -> None:
    spec = parse_site_spec({"rsus": {"per_carriageway": 2}, "channel": {"pathloss": "two_ray"}})
    sites = draw_sites(spec, 5, seed=3)
    assert all(len(s.today.rsus) == 4 for s in sites)
    assert all(s.today.channel.pathloss.model == "two_ray" for s in sites)
    assert isinstance(spec.get("channel", "fading"), Choice)


@pytest.mark.parametrize(
    ("data", "key", "words"),
    [
        ({"rsus": {"spacing": [1, 2]}}, "rsus.spacing", "unknown key"),
        ({"roads": {}}, "roads", "unknown key"),
        ({"rsus": {"per_carriageway": [0, 9]}}, "rsus.per_carriageway", "out of range"),
        ({"rsus": {"per_carriageway": [1.5, 2]}}, "rsus.per_carriageway", "whole numbers"),
        ({"rsus": {"height_m": [8, 3]}}, "rsus.height_m", "above high"),
        ({"rsus": {"height_m": "tall"}}, "rsus.height_m", "expected a number"),
        ({"rsus": {"height_m": [3, math.nan]}}, "rsus.height_m", "expected a number"),
        ({"rsus": {"height_m": [3, math.inf]}}, "rsus.height_m", "expected a number"),
        ({"rsus": {"height_m": True}}, "rsus.height_m", "expected a number"),
        ({"channel": {"pathloss": {"moon": 1}}}, "channel.pathloss.moon", "unknown"),
        ({"channel": {"fading": {"rician": -1}}}, "channel.fading.rician", "weight"),
        ({"channel": {"fading": {"rician": 0}}}, "channel.fading", "add up"),
        ({"road": "long"}, "road", "expected a table"),
    ],
)
def test_a_bad_spec_names_the_key(data: dict, key: str, words: str) -> None:
    with pytest.raises(ScenarioError) as err:
        parse_site_spec(data, source="my_sites.toml")
    assert err.value.key == key
    assert words in str(err.value)
    assert "my_sites.toml" in str(err.value)


def test_a_spec_file_that_is_a_directory_or_not_toml_is_one_clear_error(tmp_path) -> None:
    with pytest.raises(ScenarioError, match="is a directory"):
        load_site_spec(tmp_path)
    bad = tmp_path / "s.toml"
    bad.write_text("rsus = [\n", encoding="utf-8")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_site_spec(bad)
    bad.write_bytes(b"\xff\xfe")
    with pytest.raises(ScenarioError, match="not UTF-8"):
        load_site_spec(bad)
