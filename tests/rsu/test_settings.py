"""RsuSettings: defaults from the paper, validation, TOML/JSON round trips, atomic saves."""

from __future__ import annotations

import json
import os
import pathlib
import re
from datetime import time

import pytest

from rfbump import paper
from rfbump.errors import ConfigError, ParameterError, SettingsError
from rfbump.rsu import settings as settings_mod
from rfbump.rsu.settings import (
    RsuSettings,
    ScheduleWindow,
    load_settings,
    parse_settings_text,
    save_settings,
    windows_overlap,
)

SCHOOL = """
version = 7
enabled = true
zone_speed_kmh = 8.5
carriageway = 270

[[schedule]]
days = "mon-fri"
start = "07:00"
end = "09:00"

[[schedule]]
days = ["mon", "tue", "wed", "thu", "fri"]
start = "13:00"
end = "15:00"
"""


def test_defaults_are_the_papers() -> None:
    s = RsuSettings()
    assert s.enabled is True
    assert s.zone_speed_kmh == paper.BUMP_SPEED_KMH == 6.0
    assert s.zone_length_m == paper.ZONE_LENGTH_M == 20.0
    assert s.zone_offset_m == paper.RSU_BEFORE_BUMP_M == 80.0
    assert s.timezone == "Africa/Lagos"
    assert s.schedule == ()
    assert s.carriageway is None  # both carriageways
    assert parse_settings_text('carriageway = "both"', fmt="toml").carriageway is None


def test_partial_file_overrides_only_its_keys(tmp_path: pathlib.Path) -> None:
    p = tmp_path / "s.toml"
    p.write_text(SCHOOL, encoding="utf-8")
    s = load_settings(p)
    assert s.version == 7
    assert s.zone_speed_kmh == 8.5
    assert s.zone_length_m == 20.0  # default kept
    assert s.carriageway == 270
    assert [w.days for w in s.schedule] == [(0, 1, 2, 3, 4)] * 2
    assert s.schedule[1].start == time(13, 0)


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_round_trip(tmp_path: pathlib.Path, suffix: str) -> None:
    s = parse_settings_text(SCHOOL, fmt="toml").with_changes(zone_offset_m=-12.5)
    p = tmp_path / f"s{suffix}"
    save_settings(s, p)
    assert load_settings(p) == s
    assert [f.name for f in tmp_path.iterdir()] == [p.name]  # no temp file left behind


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("zone_speed_kmh = 0.0", "zone_speed_kmh"),
        ("zone_speed_kmh = 13.0", "zone_speed_kmh"),
        ("zone_speed_kmh = nan", "zone_speed_kmh"),
        ("zone_speed_kmh = 'six'", "zone_speed_kmh"),
        ("zone_length_m = -1.0", "zone_length_m"),
        ("carriageway = 360", "carriageway"),
        ("carriageway = 'north'", "carriageway"),
        ("zone_speed_kmh = 6.3", "zone_speed_kmh"),
        ("zone_length_m = 20.05", "zone_length_m"),
        ("version = -1", "version"),
        ("enabled = 1", "enabled"),
        ("timezone = 'Mars/Olympus'", "timezone"),
    ],
)
def test_bad_values_name_their_key(text: str, key: str) -> None:
    with pytest.raises(SettingsError, match=key) as info:
        parse_settings_text(text, fmt="toml", file="rsu.toml")
    assert "rsu.toml" in str(info.value)
    assert isinstance(info.value, ConfigError)


def test_unknown_key_is_refused() -> None:
    with pytest.raises(SettingsError, match="zone_sped_kmh"):
        parse_settings_text("zone_sped_kmh = 6.0", fmt="toml")


@pytest.mark.parametrize(
    "window",
    [
        "days = ['funday']\nstart = '07:00'\nend = '09:00'",
        "days = ['mon']\nstart = '7am'\nend = '09:00'",
        "days = ['mon']\nstart = '07:00'\nend = '07:00'",
        "days = []\nstart = '07:00'\nend = '09:00'",
        "days = ['mon']\nstart = '07:00'",
    ],
)
def test_bad_windows_are_refused(window: str) -> None:
    with pytest.raises(SettingsError, match=r"schedule\[0\]"):
        parse_settings_text(f"[[schedule]]\n{window}\n", fmt="toml")


def test_overlapping_windows_are_refused() -> None:
    text = SCHOOL.replace('start = "13:00"', 'start = "08:30"')
    with pytest.raises(SettingsError, match="overlap"):
        parse_settings_text(text, fmt="toml")


def test_overlap_detection_wraps_midnight_and_week() -> None:
    night = ScheduleWindow(days=(6,), start=time(22, 0), end=time(2, 0))  # Sun 22:00 - Mon 02:00
    monday_early = ScheduleWindow(days=(0,), start=time(1, 0), end=time(3, 0))
    monday_late = ScheduleWindow(days=(0,), start=time(2, 0), end=time(3, 0))  # touches only
    assert windows_overlap([night, monday_early]) == (0, 1)
    assert windows_overlap([night, monday_late]) is None
    with pytest.raises(ParameterError):
        RsuSettings(schedule=(night, monday_early))


@pytest.mark.parametrize("garbage", [b"\x00\xff\xfe garbage", b"zone_speed_kmh = [", b""])
def test_corrupted_file_is_a_settings_error(tmp_path: pathlib.Path, garbage: bytes) -> None:
    p = tmp_path / "s.toml"
    p.write_bytes(garbage)
    if garbage == b"":
        assert load_settings(p) == RsuSettings()  # an empty file is just "all defaults"
        return
    with pytest.raises(SettingsError, match=re.escape(str(p))):
        load_settings(p)


def test_missing_file_and_wrong_suffix(tmp_path: pathlib.Path) -> None:
    with pytest.raises(SettingsError, match="cannot read"):
        load_settings(tmp_path / "none.toml")
    with pytest.raises(SettingsError, match=r"\.toml or \.json"):
        load_settings(tmp_path / "s.yaml")


def test_failed_save_keeps_the_old_file(
    tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    p = tmp_path / "s.json"
    save_settings(RsuSettings(version=1), p)

    def boom(*args: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(settings_mod.os, "replace", boom)
    with pytest.raises(OSError, match="No space"):
        save_settings(RsuSettings(version=2), p)
    assert json.loads(p.read_text())["version"] == 1
    assert os.listdir(tmp_path) == ["s.json"]  # the temp file was cleaned up


SURVEYED = """
version = 3
carriageway = 92
zone_lat_deg = 6.6546686
zone_lon_deg = 3.4043228
rsu_lat_deg = 6.6547
rsu_lon_deg = 3.4036
marker_enabled = true
marker_distance_m = 150.0
marker_rate_hz = 50.0
"""


def test_an_unsurveyed_rsu_has_no_geometry_and_no_marker() -> None:
    s = RsuSettings()
    assert (s.zone_lat_deg, s.zone_lon_deg, s.rsu_lat_deg, s.rsu_lon_deg) == (None,) * 4
    assert s.marker_enabled is False
    assert s.announced_marker_m is None
    assert s.zone_distance_m is None
    # and a file of the old keys only still loads, to the same settings
    assert parse_settings_text("version = 0\n", fmt="toml") == s


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_the_surveyed_geometry_round_trips(tmp_path: pathlib.Path, suffix: str) -> None:
    s = parse_settings_text(SURVEYED, fmt="toml")
    assert (s.zone_lat_deg, s.zone_lon_deg) == (6.6546686, 3.4043228)
    assert s.announced_marker_m == 150.0
    assert s.marker_rate_hz == 50.0
    assert s.zone_distance_m == pytest.approx(79.9, abs=0.1)
    path = tmp_path / f"s{suffix}"
    save_settings(s, path)
    assert load_settings(path) == s
    # a disabled marker keeps its surveyed distance but is not announced
    assert s.with_changes(marker_enabled=False).announced_marker_m is None


@pytest.mark.parametrize(
    ("line", "key"),
    [
        ("zone_lat_deg = nan", "zone_lat_deg"),
        ("zone_lat_deg = inf", "zone_lat_deg"),
        ("zone_lat_deg = 90.5", "zone_lat_deg"),
        ("zone_lon_deg = -180.0", "zone_lon_deg"),
        ("zone_lon_deg = 1e400", "zone_lon_deg"),
        ("zone_lat_deg = 6.65466861", "zone_lat_deg"),  # 8 decimals: off the beacon's grid
        ("zone_lat_deg = '6.6'", "zone_lat_deg"),
        ("zone_lat_deg = true", "zone_lat_deg"),
        ("rsu_lon_deg = 99999999999999999999999", "rsu_lon_deg"),
        ("marker_distance_m = -0.1", "marker_distance_m"),
        ("marker_distance_m = 1000.1", "marker_distance_m"),
        ("marker_distance_m = 150.05", "marker_distance_m"),
        ("marker_rate_hz = 0.0", "marker_rate_hz"),
        ("marker_rate_hz = 201.0", "marker_rate_hz"),
        ("marker_enabled = 1", "marker_enabled"),
    ],
)
def test_bad_geometry_names_its_key(line: str, key: str) -> None:
    text = re.sub(rf"^{line.split(' ')[0]} = .*$", line, SURVEYED, flags=re.M)
    with pytest.raises(SettingsError, match=key) as info:
        parse_settings_text(text, fmt="toml", file="rsu.toml")
    assert "rsu.toml" in str(info.value)


@pytest.mark.parametrize(
    ("changes", "key", "why"),
    [
        ({"zone_lon_deg": None}, "zone_lon_deg", "together"),
        ({"rsu_lat_deg": None}, "rsu_lat_deg", "together"),
        ({"carriageway": None}, "carriageway", "a bearing when zone_lat_deg"),
        ({"zone_lat_deg": 6.7547}, "zone_lat_deg", "within 1000 m of the RSU"),
        ({"marker_distance_m": None}, "marker_distance_m", "when the marker is enabled"),
    ],
)
def test_geometry_rules_across_fields(changes: dict[str, object], key: str, why: str) -> None:
    base = parse_settings_text(SURVEYED, fmt="toml")
    with pytest.raises(ParameterError, match=why) as info:
        base.with_changes(**changes)
    assert info.value.name == key


def test_a_marker_needs_a_served_direction_but_not_the_positions() -> None:
    s = RsuSettings(carriageway=92, marker_enabled=True, marker_distance_m=150.0)
    assert s.zone_lat_deg is None
    assert s.announced_marker_m == 150.0
    with pytest.raises(ParameterError, match="a bearing when marker_distance_m"):
        RsuSettings(marker_distance_m=150.0)


def test_the_zone_distance_limit_is_configurable_below_the_cap() -> None:
    s = parse_settings_text(SURVEYED, fmt="toml")
    assert s.zone_distance_problem(settings_mod.MAX_ZONE_DISTANCE_M) is None
    problem = s.zone_distance_problem(50.0)
    assert problem is not None
    assert "within 50 m" in problem
    assert "80 m away" in problem


def test_json_null_means_not_surveyed() -> None:
    doc = json.loads(parse_settings_text(SURVEYED, fmt="toml").to_json())
    doc.update(zone_lat_deg=None, zone_lon_deg=None, marker_enabled=False)
    s = RsuSettings.from_dict(doc)
    assert s.zone_lat_deg is None
    assert s.rsu_lat_deg == 6.6547
    assert s.to_dict()["zone_lat_deg"] is None
    assert "zone_lat_deg" not in s.to_toml()  # TOML has no null: left out
