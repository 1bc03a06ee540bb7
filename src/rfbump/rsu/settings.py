"""The roadside unit's settings: what it beacons, when, and where they are kept.

:class:`RsuSettings` is the one record an RSU applies and a management server
desires or reports. It is frozen and checks itself on construction; files are
parsed at the edge (:func:`load_settings`) and written atomically
(:func:`save_settings`), so the settings in force survive a crash or a power
cut at any instant: a reader sees either the old file or the new one, never a
half-written one.

File format (TOML, or the same keys in JSON)::

    version = 3                 # integer, bumped by whoever changes the settings
    enabled = true              # master switch
    zone_speed_kmh = 6.0        # (0, 12]: the paper's near-zero speed is 6 km/h
    zone_length_m = 20.0        # (0, 500]: the paper's zone is 20 m
    zone_offset_m = 80.0        # RSU to start of the zone, signed [m]
    carriageway = 90            # bearing [deg] of the traffic served, or "both"
    timezone = "Africa/Lagos"   # IANA name; schedule times are local to it
    zone_lat_deg = 6.6546686    # the surveyed zone start, WGS84, at most 7 decimals;
    zone_lon_deg = 3.4043228    #   needs a carriageway (omit both: not surveyed)
    rsu_lat_deg = 6.6547        # the RSU's antenna, WGS84 (omit both: not surveyed)
    rsu_lon_deg = 3.4036
    marker_enabled = false      # a marker transmitter stands before the zone
    marker_distance_m = 150.0   # from the marker to the zone start [m] (needs a carriageway)
    marker_rate_hz = 100.0      # its frame rate [Hz]

    [[schedule]]                # none at all = active around the clock
    days = ["mon", "tue", "wed", "thu", "fri"]
    start = "07:00"
    end = "09:00"

Every key is optional: a missing key takes the paper's default (no geometry,
no marker: the RSU beacons as before it was surveyed). An unknown key is
refused (a typo must not silently fall back to a default). The geometry's
units, precision and survey are described in ``docs/guide/geometry.md``.
"""

from __future__ import annotations

import functools
import itertools
import json
import os
import pathlib
import re
import tempfile
import tomllib
import zoneinfo
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from datetime import time
from typing import Any

from rfbump import paper
from rfbump.errors import ParameterError, SettingsError, short_repr
from rfbump.protocol.position import distance_m, position_raw

WEEKDAYS: tuple[str, ...] = ("mon", "tue", "wed", "thu", "fri", "sat", "sun")
"""Day names as files spell them; index = :meth:`datetime.date.weekday`."""

_FULL_NAMES = ("monday", "tuesday", "wednesday", "thursday", "friday", "saturday", "sunday")
_DAY_NAMES = {**{n: i for i, n in enumerate(WEEKDAYS)}, **{n: i for i, n in enumerate(_FULL_NAMES)}}

DEFAULT_TIMEZONE = "Africa/Lagos"
ZONE_SPEED_MAX_KMH = paper.BUMP_SPEED_MAX_KMH
ZONE_LENGTH_MAX_M = 500.0
ZONE_OFFSET_MAX_M = 1000.0
#: Farthest a zone start may lie from its RSU [m], straight: no farther than the
#: longest offset the settings allow (a configuration may set a tighter limit).
MAX_ZONE_DISTANCE_M = ZONE_OFFSET_MAX_M
MARKER_DISTANCE_MAX_M = ZONE_OFFSET_MAX_M
MARKER_RATE_MAX_HZ = 200.0
DEFAULT_MARKER_RATE_HZ = 100.0
#: The settings keys of the geometry, and their defaults (nothing surveyed, no marker).
GEOMETRY_DEFAULTS: dict[str, Any] = {
    "zone_lat_deg": None,
    "zone_lon_deg": None,
    "rsu_lat_deg": None,
    "rsu_lon_deg": None,
    "marker_enabled": False,
    "marker_distance_m": None,
    "marker_rate_hz": DEFAULT_MARKER_RATE_HZ,
}

_MINUTES_PER_DAY = 24 * 60
_MINUTES_PER_WEEK = 7 * _MINUTES_PER_DAY


def _minutes(t: time) -> int:
    return t.hour * 60 + t.minute


@functools.cache
def iana_timezones() -> frozenset[str]:
    """The IANA time-zone names an RSU accepts: the ``tzdata`` package's list of zones.

    The operating system's zone folder also holds files that are not zones
    (``localtime``, ``posixrules``, folders such as ``America``, the leap-second
    ``right/`` copies); ``Factory`` is a zone whose abbreviation says "local time
    zone must be set". None of these is a site's time zone, and a server and an
    RSU must agree on the list whatever machine each runs on.
    """
    from importlib import resources

    names = resources.files("tzdata").joinpath("zones").read_text(encoding="utf-8").split()
    return frozenset(names) - {"Factory"}


def timezone_problem(name: object) -> str | None:
    """Why ``name`` is not a usable IANA time-zone name, or ``None`` if it is one."""
    if not isinstance(name, str):
        return "not a string"
    if name not in iana_timezones():
        shown = name if len(name) <= 40 and name.isprintable() else repr(name[:40])
        return f"{shown} is not an IANA time zone (such as Africa/Lagos)"
    try:
        zoneinfo.ZoneInfo(name)
    except (zoneinfo.ZoneInfoNotFoundError, ValueError, OSError):  # pragma: no cover - tzdata
        return f"{name} is listed by tzdata but cannot be loaded on this machine"
    return None


@dataclass(frozen=True)
class ScheduleWindow:
    """A weekly time window during which the RSU is active.

    Parameters
    ----------
    days
        Weekdays on which the window *starts*, as indices 0 (Monday) to
        6 (Sunday), sorted and without duplicates.
    start, end
        Local wall-clock times (minute resolution) in the settings' time zone.
        ``end <= start`` means the window runs past midnight into the next
        day (``22:00``-``02:00``); ``start == end`` is refused (ambiguous).
    """

    days: tuple[int, ...]
    start: time
    end: time

    def __post_init__(self) -> None:
        if not self.days:
            raise ParameterError("schedule.days", self.days, "at least one weekday")
        if any(not isinstance(d, int) or not 0 <= d <= 6 for d in self.days):
            raise ParameterError("schedule.days", self.days, "weekday indices 0 (mon) to 6 (sun)")
        if tuple(sorted(set(self.days))) != self.days:
            raise ParameterError("schedule.days", self.days, "sorted, without duplicates")
        for name in ("start", "end"):
            t = getattr(self, name)
            if t.second or t.microsecond or t.tzinfo is not None:
                raise ParameterError(f"schedule.{name}", t, "a naive local time HH:MM")
        if self.start == self.end:
            raise ParameterError("schedule.end", self.end, "different from start")

    @property
    def duration_min(self) -> int:
        """Length of the window [min] (1 to 1439)."""
        return (_minutes(self.end) - _minutes(self.start)) % _MINUTES_PER_DAY

    def intervals_min(self) -> list[tuple[int, int]]:
        """The window's occurrences as ``[start, end)`` minutes from Monday 00:00.

        An occurrence that runs past Sunday midnight is split in two, so every
        interval lies inside ``[0, 10080)``.
        """
        out: list[tuple[int, int]] = []
        for d in self.days:
            a = d * _MINUTES_PER_DAY + _minutes(self.start)
            b = a + self.duration_min
            if b <= _MINUTES_PER_WEEK:
                out.append((a, b))
            else:
                out.append((a, _MINUTES_PER_WEEK))
                out.append((0, b - _MINUTES_PER_WEEK))
        return out

    def to_dict(self) -> dict[str, Any]:
        """The window as its file form (day names, ``HH:MM`` strings)."""
        return {
            "days": [WEEKDAYS[d] for d in self.days],
            "start": self.start.strftime("%H:%M"),
            "end": self.end.strftime("%H:%M"),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, where: str = "schedule") -> ScheduleWindow:
        """Parse a window from its file form; raise :class:`SettingsError` naming the key."""
        if not isinstance(data, Mapping):
            raise SettingsError(f"{where}: expected a table with days, start, end")
        unknown = set(data) - {"days", "start", "end"}
        if unknown:
            raise SettingsError(f"{where}: unknown key(s) {sorted(unknown)}")
        for key in ("days", "start", "end"):
            if key not in data:
                raise SettingsError(f"{where}: missing key {key!r}")
        days = _parse_days(data["days"], where=f"{where}.days")
        start = _parse_time(data["start"], where=f"{where}.start")
        end = _parse_time(data["end"], where=f"{where}.end")
        try:
            return cls(days=days, start=start, end=end)
        except ParameterError as exc:
            raise SettingsError(f"{where}: {exc}") from exc


def _parse_days(value: Any, *, where: str) -> tuple[int, ...]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, Sequence) or isinstance(value, bytes):
        raise SettingsError(f"{where}: expected a list of weekday names like ['mon', 'tue']")
    days: set[int] = set()
    for item in value:
        if isinstance(item, bool) or not isinstance(item, str | int):
            raise SettingsError(f"{where}: {item!r} is not a weekday")
        if isinstance(item, int):
            if not 0 <= item <= 6:
                raise SettingsError(f"{where}: {item!r} is not a weekday index 0-6")
            days.add(item)
            continue
        name = item.strip().lower()
        if "-" in name:  # a range such as "mon-fri"
            a, _, b = name.partition("-")
            if a not in _DAY_NAMES or b not in _DAY_NAMES:
                raise SettingsError(f"{where}: {item!r} is not a weekday range like 'mon-fri'")
            i, j = _DAY_NAMES[a], _DAY_NAMES[b]
            days.update(range(i, j + 1) if i <= j else [*range(i, 7), *range(0, j + 1)])
        elif name in _DAY_NAMES:
            days.add(_DAY_NAMES[name])
        else:
            raise SettingsError(f"{where}: {item!r} is not a weekday (mon, tue, ..., sun)")
    return tuple(sorted(days))


#: ``HH:MM`` in ASCII digits (``int()`` would also take "٠٧" and " 7"), or 24:00.
HHMM = re.compile(r"(?:[01][0-9]|2[0-3]):[0-5][0-9]|24:00")


def _parse_time(value: Any, *, where: str) -> time:
    if isinstance(value, time):
        return value
    if not isinstance(value, str) or not HHMM.fullmatch(value.strip()):
        shown = short_repr(value)
        raise SettingsError(f"{where}: expected a local time 'HH:MM' (00:00-24:00), got {shown}")
    if value.strip() == "24:00":
        return time(0, 0)
    hh, mm = value.strip().split(":")
    return time(int(hh), int(mm))


def windows_overlap(windows: Sequence[ScheduleWindow]) -> tuple[int, int] | None:
    """The indices of the first two windows that overlap, or ``None``.

    Two windows overlap when any of their weekly occurrences share a minute
    (touching end to start is fine).
    """
    spans = sorted((a, b, i) for i, w in enumerate(windows) for a, b in w.intervals_min())
    for (_, b0, i0), (a1, _, i1) in itertools.pairwise(spans):
        if a1 < b0:
            return (min(i0, i1), max(i0, i1))
    return None


@dataclass(frozen=True)
class RsuSettings:
    """The settings an RSU applies (and a management server desires/reports).

    Parameters
    ----------
    enabled
        Master switch. A disabled RSU keeps beaconing with ``enabled=False``
        (see :mod:`rfbump.rsu.schedule` for why it does not fall silent).
    zone_speed_kmh
        Speed limit over the near-zero zone [km/h], in ``(0, 12]``; paper: 6.
    zone_length_m
        Length of the near-zero zone [m], in ``(0, 500]``; paper: 20.
    zone_offset_m
        Distance from the RSU to the start of the zone [m], signed, in
        ``[-1000, 1000]``; paper: 80 (the RSU stands 80 m before the bump).
    carriageway
        Direction of travel [deg clockwise from north, integer in ``[0, 360)``]
        of the carriageway the RSU serves, or ``None`` (``"both"`` in files,
        the default) for both carriageways. The beacon carries it
        (``bearing_deg``); an IVU heading the other way ignores the beacon.
    schedule
        Weekly windows in local time during which the RSU is active; empty
        means always active. Windows may not overlap.
    timezone
        IANA time-zone name of the site, default ``Africa/Lagos`` (WAT, UTC+1,
        no daylight saving).
    version
        Settings version, an integer ``>= 0``; the management server bumps it
        on every change so that desired and reported settings can be compared.
    zone_lat_deg, zone_lon_deg
        The surveyed start of the zone on the served carriageway, WGS84 [deg],
        at most 7 decimals (the beacon's 1e-7 degree); ``None`` (both): not
        surveyed. Needs a ``carriageway``, and lies at most
        :data:`MAX_ZONE_DISTANCE_M` (1000 m) from the RSU position when both are given.
    rsu_lat_deg, rsu_lon_deg
        The surveyed position of the RSU's antenna, likewise.
    marker_enabled
        Whether the RSU's marker transmits (and its beacons announce it).
    marker_distance_m
        Distance from the marker to the zone start along the served direction
        [m], in ``[0, 1000]`` in 0.1 m steps; needs a ``carriageway``, and is
        required when the marker is enabled.
    marker_rate_hz
        The marker's frame rate [Hz], in ``(0, 200]``; default 100.
    """

    enabled: bool = True
    zone_speed_kmh: float = paper.BUMP_SPEED_KMH
    zone_length_m: float = paper.ZONE_LENGTH_M
    zone_offset_m: float = paper.RSU_BEFORE_BUMP_M
    carriageway: int | None = None
    schedule: tuple[ScheduleWindow, ...] = field(default_factory=tuple)
    timezone: str = DEFAULT_TIMEZONE
    version: int = 0
    zone_lat_deg: float | None = None
    zone_lon_deg: float | None = None
    rsu_lat_deg: float | None = None
    rsu_lon_deg: float | None = None
    marker_enabled: bool = False
    marker_distance_m: float | None = None
    marker_rate_hz: float = DEFAULT_MARKER_RATE_HZ

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ParameterError("enabled", self.enabled, "true or false")
        _check_number(
            "zone_speed_kmh", self.zone_speed_kmh, 0.0, ZONE_SPEED_MAX_KMH, "(0, 12] in 0.5 steps"
        )
        _check_grid("zone_speed_kmh", self.zone_speed_kmh, 2, "(0, 12] in 0.5 steps")
        _check_number("zone_length_m", self.zone_length_m, 0.0, ZONE_LENGTH_MAX_M, "(0, 500]")
        _check_grid("zone_length_m", self.zone_length_m, 10, "(0, 500] in 0.1 m steps")
        _check_number(
            "zone_offset_m",
            self.zone_offset_m,
            -ZONE_OFFSET_MAX_M - 1,
            ZONE_OFFSET_MAX_M,
            "[-1000, 1000]",
        )
        if self.zone_offset_m < -ZONE_OFFSET_MAX_M:
            raise ParameterError("zone_offset_m", self.zone_offset_m, "[-1000, 1000]")
        _check_grid("zone_offset_m", self.zone_offset_m, 10, "[-1000, 1000] in 0.1 m steps")
        if self.carriageway is not None and (
            isinstance(self.carriageway, bool)
            or not isinstance(self.carriageway, int)
            or not 0 <= self.carriageway < 360
        ):
            raise ParameterError(
                "carriageway", self.carriageway, "an integer bearing in [0, 360) or 'both'"
            )
        if isinstance(self.version, bool) or not isinstance(self.version, int) or self.version < 0:
            raise ParameterError("version", self.version, "an integer >= 0")
        if not isinstance(self.schedule, tuple) or not all(
            isinstance(w, ScheduleWindow) for w in self.schedule
        ):
            raise ParameterError("schedule", self.schedule, "a tuple of ScheduleWindow")
        clash = windows_overlap(self.schedule)
        if clash is not None:
            raise ParameterError(
                "schedule",
                [w.to_dict() for w in self.schedule],
                f"windows that do not overlap (windows {clash[0]} and {clash[1]} do)",
            )
        if timezone_problem(self.timezone) is not None:
            raise ParameterError("timezone", self.timezone, "an IANA time-zone name")
        self._check_geometry()

    def _check_geometry(self) -> None:
        for prefix in ("zone", "rsu"):
            lat, lon = f"{prefix}_lat_deg", f"{prefix}_lon_deg"
            position_raw(lat, getattr(self, lat), lon, getattr(self, lon))
        if not isinstance(self.marker_enabled, bool):
            raise ParameterError("marker_enabled", self.marker_enabled, "true or false")
        if self.marker_distance_m is not None:
            allowed = f"[0, {MARKER_DISTANCE_MAX_M:g}] in 0.1 m steps"
            _check_number("marker_distance_m", self.marker_distance_m, -1.0, 1000.0, allowed)
            if self.marker_distance_m < 0:
                raise ParameterError("marker_distance_m", self.marker_distance_m, allowed)
            _check_grid("marker_distance_m", self.marker_distance_m, 10, allowed)
        elif self.marker_enabled:
            raise ParameterError("marker_distance_m", None, "a distance when the marker is enabled")
        _check_number("marker_rate_hz", self.marker_rate_hz, 0.0, MARKER_RATE_MAX_HZ, "(0, 200] Hz")
        if self.carriageway is None:
            for name in ("zone_lat_deg", "marker_distance_m"):
                if getattr(self, name) is not None:
                    raise ParameterError(
                        "carriageway",
                        "both",
                        f"a bearing when {name} is given (a zone starts on one carriageway)",
                    )
        problem = self.zone_distance_problem(MAX_ZONE_DISTANCE_M)
        if problem is not None:
            raise ParameterError("zone_lat_deg", self.zone_lat_deg, problem)

    @property
    def zone_distance_m(self) -> float | None:
        """Straight distance from the RSU to the zone start [m], when both are surveyed."""
        if self.zone_lat_deg is None or self.zone_lon_deg is None:
            return None
        if self.rsu_lat_deg is None or self.rsu_lon_deg is None:
            return None
        return distance_m(self.rsu_lat_deg, self.rsu_lon_deg, self.zone_lat_deg, self.zone_lon_deg)

    def zone_distance_problem(self, max_zone_distance_m: float) -> str | None:
        """Why the zone start is too far from the RSU position, or ``None``.

        The RSU agent, the server and ``rfbump beacon encode`` each check it
        against their configured limit (at most :data:`MAX_ZONE_DISTANCE_M`).
        """
        d = self.zone_distance_m
        if d is None or d <= max_zone_distance_m:
            return None
        return (
            f"within {max_zone_distance_m:g} m of the RSU position (rsu_lat_deg/rsu_lon_deg); "
            f"it is {d:.0f} m away"
        )

    @property
    def announced_marker_m(self) -> float | None:
        """The marker distance the beacons announce: ``None`` unless the marker is enabled."""
        return self.marker_distance_m if self.marker_enabled else None

    @property
    def tz(self) -> zoneinfo.ZoneInfo:
        """The site's time zone."""
        return zoneinfo.ZoneInfo(self.timezone)

    def with_changes(self, **changes: Any) -> RsuSettings:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The settings as their file form (JSON/TOML-ready)."""
        return {
            "version": self.version,
            "enabled": self.enabled,
            "zone_speed_kmh": float(self.zone_speed_kmh),
            "zone_length_m": float(self.zone_length_m),
            "zone_offset_m": float(self.zone_offset_m),
            "carriageway": self.carriageway,
            "timezone": self.timezone,
            "schedule": [w.to_dict() for w in self.schedule],
            **{k: _plain(getattr(self, k)) for k in GEOMETRY_DEFAULTS},
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, file: str | None = None) -> RsuSettings:
        """Parse settings from their file form; missing keys take the defaults.

        Raises
        ------
        SettingsError
            Naming the file and the key that is wrong.
        """
        if not isinstance(data, Mapping):
            raise SettingsError("expected a table of settings", file=file)
        known = {
            "version",
            "enabled",
            "zone_speed_kmh",
            "zone_length_m",
            "zone_offset_m",
            "carriageway",
            "timezone",
            "schedule",
            *GEOMETRY_DEFAULTS,
        }
        unknown = set(data) - known
        if unknown:
            raise SettingsError(
                f"unknown key(s) {sorted(unknown)}; allowed {sorted(known)}", file=file
            )
        kwargs: dict[str, Any] = {}
        optional = ("zone_lat_deg", "zone_lon_deg", "rsu_lat_deg", "rsu_lon_deg")
        for key in ("zone_speed_kmh", "zone_length_m", "zone_offset_m", "marker_rate_hz",
                    *optional, "marker_distance_m"):  # fmt: skip
            if key in data:
                v = data[key]
                if v is None and (key in optional or key == "marker_distance_m"):
                    kwargs[key] = None
                    continue
                if isinstance(v, bool) or not isinstance(v, int | float):
                    shown = short_repr(v)
                    raise SettingsError(f"expected a number, got {shown}", file=file, key=key)
                kwargs[key] = float(v)
        if "carriageway" in data and data["carriageway"] in ("both", None):
            kwargs["carriageway"] = None
        for key in ("version", "carriageway"):
            if key in data and key not in kwargs:
                v = data[key]
                if isinstance(v, bool) or not isinstance(v, int):
                    raise SettingsError(f"expected an integer, got {v!r}", file=file, key=key)
                kwargs[key] = v
        for key in ("enabled", "marker_enabled"):
            if key in data:
                if not isinstance(data[key], bool):
                    shown = short_repr(data[key])
                    raise SettingsError(f"expected true or false, got {shown}", file=file, key=key)
                kwargs[key] = data[key]
        if "timezone" in data:
            if not isinstance(data["timezone"], str):
                raise SettingsError("expected an IANA name", file=file, key="timezone")
            kwargs["timezone"] = data["timezone"]
        if "schedule" in data:
            sched = data["schedule"]
            if not isinstance(sched, list):
                raise SettingsError("expected a list of windows", file=file, key="schedule")
            try:
                kwargs["schedule"] = tuple(
                    ScheduleWindow.from_dict(w, where=f"schedule[{i}]") for i, w in enumerate(sched)
                )
            except SettingsError as exc:
                raise SettingsError(str(exc), file=file) from exc
        try:
            return cls(**kwargs)
        except ParameterError as exc:
            raise SettingsError(str(exc), file=file, key=exc.name) from exc

    def to_json(self) -> str:
        """The settings as a JSON document (stable key order)."""
        return json.dumps(self.to_dict(), indent=2) + "\n"

    def to_toml(self) -> str:
        """The settings as a TOML document (the module docstring's format)."""
        d = self.to_dict()
        lines = [
            f"version = {d['version']}",
            f"enabled = {'true' if d['enabled'] else 'false'}",
            f"zone_speed_kmh = {d['zone_speed_kmh']!r}",
            f"zone_length_m = {d['zone_length_m']!r}",
            f"zone_offset_m = {d['zone_offset_m']!r}",
            "carriageway = " + ('"both"' if d["carriageway"] is None else str(d["carriageway"])),
            f"timezone = {json.dumps(d['timezone'])}",
        ]
        for key in GEOMETRY_DEFAULTS:  # TOML has no null: an unknown value is left out
            value = d[key]
            if isinstance(value, bool):
                lines.append(f"{key} = {'true' if value else 'false'}")
            elif value is not None:
                lines.append(f"{key} = {value!r}")
        for w in d["schedule"]:
            lines += [
                "",
                "[[schedule]]",
                f"days = {json.dumps(w['days'])}",
                f'start = "{w["start"]}"',
                f'end = "{w["end"]}"',
            ]
        return "\n".join(lines) + "\n"


def _plain(value: Any) -> Any:
    """A settings value as its file form (numbers as floats, the rest as it is)."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    return value


def _check_number(name: str, value: Any, lo: float, hi: float, allowed: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ParameterError(name, value, allowed)
    if not (lo < float(value) <= hi):  # also refuses NaN
        raise ParameterError(name, value, allowed)


def _check_grid(name: str, value: float, per_unit: int, allowed: str) -> None:
    """The beacon carries these on a grid (0.5 km/h, 0.1 m): refuse what it cannot carry."""
    scaled = float(value) * per_unit
    if abs(scaled - round(scaled)) > 1e-6:
        raise ParameterError(name, value, allowed)


def parse_settings_text(text: str, *, fmt: str, file: str | None = None) -> RsuSettings:
    """Parse settings from TOML (``fmt="toml"``) or JSON (``fmt="json"``) text."""
    try:
        if fmt == "toml":
            data: Any = tomllib.loads(text)
        elif fmt == "json":
            data = json.loads(text)
        else:
            raise SettingsError(f"unknown settings format {fmt!r} (toml or json)", file=file)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise SettingsError(f"not valid {fmt.upper()}: {exc}", file=file) from exc
    return RsuSettings.from_dict(data, file=file)


def _format_of(path: pathlib.Path) -> str:
    suffix = path.suffix.lower()
    if suffix == ".toml":
        return "toml"
    if suffix == ".json":
        return "json"
    raise SettingsError("settings files end in .toml or .json", file=str(path))


def load_settings(path: str | os.PathLike[str]) -> RsuSettings:
    """Read and validate a settings file (``.toml`` or ``.json``).

    Raises
    ------
    SettingsError
        If the file is missing, unreadable, not valid TOML/JSON, or a key is
        wrong; the message names the file and the key.
    """
    p = pathlib.Path(path)
    fmt = _format_of(p)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise SettingsError(f"cannot read: {exc.strerror}", file=str(p)) from exc
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SettingsError(f"not UTF-8 text (byte {exc.start})", file=str(p)) from exc
    return parse_settings_text(text, fmt=fmt, file=str(p))


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically and durably.

    The bytes go to a temporary file in the same directory, which is flushed
    and fsync'ed, then renamed over ``path`` (``os.replace`` is atomic on
    POSIX), and the directory is fsync'ed so the rename itself survives a
    power cut. A reader sees the old content or the new, never a mix.
    """
    p = pathlib.Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    finally:
        if os.path.exists(tmp):  # only when something failed before the rename
            os.unlink(tmp)
    dir_fd = os.open(p.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def save_settings(settings: RsuSettings, path: str | os.PathLike[str]) -> None:
    """Write settings to ``path`` (``.toml`` or ``.json``) atomically."""
    p = pathlib.Path(path)
    fmt = _format_of(p)
    text = settings.to_toml() if fmt == "toml" else settings.to_json()
    atomic_write_bytes(p, text.encode("utf-8"))


__all__ = [
    "DEFAULT_TIMEZONE",
    "GEOMETRY_DEFAULTS",
    "HHMM",
    "MAX_ZONE_DISTANCE_M",
    "WEEKDAYS",
    "RsuSettings",
    "ScheduleWindow",
    "atomic_write_bytes",
    "iana_timezones",
    "load_settings",
    "parse_settings_text",
    "save_settings",
    "timezone_problem",
    "windows_overlap",
]
