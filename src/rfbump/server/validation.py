"""Checks on desired settings before the server accepts them.

Three kinds, each refusal a :class:`~rfbump.errors.SettingsRejectedError`
naming the field and the reason (the API answers it as 422):

1. **Permissions** of the RSU's certificate (the beacon protocol's
   ``Permissions``): the zone speed may not be below ``min_zone_speed_kmh``, the
   zone may not be longer than ``max_zone_length_m``. An IVU would refuse such
   a beacon anyway; the server refuses it first, with a reason.
2. **Physics.** The near-zero speed is at most the paper's 12 km/h. A vehicle
   at the highway limit :math:`v_0` (120 km/h) that is told at the RSU must be
   able to brake to the zone speed :math:`v_z` at :math:`\\mu g` before the zone
   starts, so the zone must begin at least

   .. math:: d_{\\min} = \\frac{v_0^2 - v_z^2}{2 \\mu g}

   from the RSU (paper: :math:`\\mu = 0.7`, :math:`g = 10` m/s², so 79.2 m
   for 6 km/h, which the paper's 80 m offset satisfies).
3. **Schedule.** Windows are weekly in the site's time zone; two windows that
   share a minute of the week are refused (touching end to start is fine).
4. **Geometry.** What the RSU's own settings refuse (a position off the
   beacon's 1e-7 degree grid, latitude without longitude, a zone position or
   marker without a carriageway), a zone start farther from the RSU position
   than the server's ``max_zone_distance_m``, and, when the certificate
   carries a region, a position outside it or no zone position at all (every
   IVU would refuse such beacons).
"""

from __future__ import annotations

import math
from typing import Any

from rfbump import paper
from rfbump.errors import (
    ParameterError,
    SettingsError,
    SettingsRejectedError,
    ZoneOutsideRegionError,
)
from rfbump.rsu.settings import (
    MAX_ZONE_DISTANCE_M,
    RsuSettings,
    ScheduleWindow,
    timezone_problem,
    windows_overlap,
)
from rfbump.server.schemas import WEEKDAYS, SettingsIn

BUMP_SPEED_MAX_KMH = float(paper.BUMP_SPEED_MAX_KMH)
MAX_SPEED_KMH = float(paper.MAX_SPEED_KMH)
MU = float(paper.MU)
G_MPS2 = float(paper.G_MPS2)

_DAY_MIN = 24 * 60
_WEEK_MIN = 7 * _DAY_MIN


def min_zone_offset_m(zone_speed_kmh: float) -> float:
    """Braking distance [m] from the highway limit to ``zone_speed_kmh`` at :math:`\\mu g`."""
    v0 = MAX_SPEED_KMH / 3.6
    vz = zone_speed_kmh / 3.6
    return max(0.0, (v0 * v0 - vz * vz) / (2.0 * MU * G_MPS2))


def _minutes(hhmm: str) -> int:
    hh, mm = hhmm.split(":")
    return (int(hh) * 60 + int(mm)) % _DAY_MIN


def _fmt(minute_of_week: int) -> str:
    day, rest = divmod(minute_of_week, _DAY_MIN)
    return f"{WEEKDAYS[day]} {rest // 60:02d}:{rest % 60:02d}"


def check_settings(
    settings: SettingsIn,
    permissions: dict[str, Any],
    max_zone_distance_m: float = MAX_ZONE_DISTANCE_M,
) -> None:
    """Refuse settings that break the RSU's permissions, the physics, the schedule rules
    or the geometry's.

    Parameters
    ----------
    settings
        The desired settings.
    permissions
        The RSU's permissions: ``min_zone_speed_kmh`` [km/h] and
        ``max_zone_length_m`` [m] (either may be absent), and its region
        (``region_lat_deg``, ``region_lon_deg``, ``region_radius_m``), if any.
    max_zone_distance_m
        Farthest the zone start may lie from the RSU position [m].

    Raises
    ------
    SettingsRejectedError
        The first rule broken, with the field and the reason.
    """
    v = settings.zone_speed_kmh
    if v > BUMP_SPEED_MAX_KMH:
        raise SettingsRejectedError(
            "zone_speed_kmh",
            f"{v:g} km/h is above the near-zero maximum of {BUMP_SPEED_MAX_KMH:g} km/h",
        )
    lo = permissions.get("min_zone_speed_kmh")
    if lo is not None and v < float(lo):
        raise SettingsRejectedError(
            "zone_speed_kmh",
            f"{v:g} km/h is below the {float(lo):g} km/h the RSU's certificate allows",
        )
    hi = permissions.get("max_zone_length_m")
    if hi is not None and settings.zone_length_m > float(hi):
        raise SettingsRejectedError(
            "zone_length_m",
            f"{settings.zone_length_m:g} m is longer than the {float(hi):g} m "
            "the RSU's certificate allows",
        )
    need = min_zone_offset_m(v)
    if abs(settings.zone_offset_m) < need:
        raise SettingsRejectedError(
            "zone_offset_m",
            f"{settings.zone_offset_m:g} m is too short: a vehicle at {MAX_SPEED_KMH:g} km/h "
            f"needs {need:.1f} m to brake to {v:g} km/h at {MU:g} g",
        )
    check_timezone(settings.timezone)
    for i, w in enumerate(settings.schedule):
        if _minutes(w.start) == _minutes(w.end):
            raise SettingsRejectedError(
                f"schedule[{i}]", "start and end are the same time (an empty or 24 h window)"
            )
        if len(set(w.days)) != len(w.days):
            raise SettingsRejectedError(f"schedule[{i}].days", "a weekday is listed twice")
    windows = []
    for i, w in enumerate(settings.schedule):
        try:
            windows.append(ScheduleWindow.from_dict(w.model_dump(), where=f"schedule[{i}]"))
        except SettingsError as exc:
            raise SettingsRejectedError(f"schedule[{i}]", str(exc)) from None
    clash = windows_overlap(windows)
    if clash is not None:
        first, second = clash
        raise SettingsRejectedError(
            f"schedule[{second}]",
            f"overlaps schedule[{first}] at "
            f"{_fmt(_first_shared_minute(windows[first], windows[second]))} "
            "(windows may not overlap)",
        )
    # Everything else the RSU itself would refuse (the beacon's grid, ranges, geometry).
    try:
        rsu = RsuSettings.from_dict({**settings.model_dump(), "version": 0})
    except SettingsError as exc:
        raise SettingsRejectedError(exc.key or "settings", _reason(exc)) from None
    except ParameterError as exc:
        raise SettingsRejectedError(exc.name, f"must be {exc.allowed}") from None
    far = rsu.zone_distance_problem(max_zone_distance_m)
    if far is not None:
        raise SettingsRejectedError("zone_lat_deg", f"the zone start must be {far}")
    check_region(rsu, permissions)


def check_region(settings: RsuSettings, permissions: dict[str, Any]) -> None:
    """Refuse settings naming a position outside the certificate's region (if it has one)."""
    from rfbump.protocol import Region

    if "region_radius_m" not in permissions:
        return
    region = Region(
        float(permissions["region_lat_deg"]),
        float(permissions["region_lon_deg"]),
        float(permissions["region_radius_m"]),
    )
    try:
        region.check(settings)
    except ZoneOutsideRegionError as exc:
        if exc.distance_m is None:
            raise SettingsRejectedError(
                "zone_lat_deg",
                f"the RSU's certificate allows zones only {exc.allowed}: "
                "give the surveyed zone start",
            ) from None
        raise SettingsRejectedError(
            exc.field.split("/")[0],
            f"{exc.distance_m:.0f} m from the centre of the region of the RSU's certificate, "
            f"which allows positions only {exc.allowed}",
        ) from None


def check_timezone(name: str, field: str = "timezone") -> None:
    """Refuse a name that is not an IANA time zone an RSU accepts (the agent's own list)."""
    problem = timezone_problem(name)
    if problem is not None:
        raise SettingsRejectedError(field, problem)


def check_report(doc: dict[str, Any]) -> None:
    """Refuse a device's report of settings that no RSU agent could be applying.

    The agent applies only what :class:`~rfbump.rsu.settings.RsuSettings`
    accepts; a report it would refuse is a bug or a lie, and is not stored.
    """
    try:
        RsuSettings.from_dict(doc)
    except SettingsError as exc:
        raise SettingsRejectedError(f"reported.{exc.key or 'settings'}", _reason(exc)) from None


def initial_settings(timezone: str, permissions: dict[str, Any]) -> SettingsIn:
    """The first desired settings of a new RSU: the paper's, within its permissions.

    An RSU whose certificate carries a region starts disabled: its beacons
    may not ask for a zone before its surveyed position is entered.
    The zone speed is the paper's 6 km/h or, if the RSU may not go that low,
    the lowest it may (on the beacon's 0.5 km/h grid); the zone the paper's
    20 m or the longest the RSU may have. Permissions that leave no setting at
    all (a lowest speed above the near-zero 12 km/h, a longest zone under
    0.1 m) are refused: such an RSU could never be given a zone.

    Raises
    ------
    SettingsRejectedError
        Naming the permission or the time zone at fault.
    """
    check_timezone(timezone)
    speed = float(paper.BUMP_SPEED_KMH)
    lo = permissions.get("min_zone_speed_kmh")
    if lo is not None and float(lo) > speed:
        speed = math.ceil(float(lo) * 2 - 1e-9) / 2
    if speed > BUMP_SPEED_MAX_KMH:
        raise SettingsRejectedError(
            "min_zone_speed_kmh",
            f"{speed:g} km/h is above the near-zero maximum of {BUMP_SPEED_MAX_KMH:g} km/h: "
            "the lowest speed this RSU may announce; no zone speed could ever be set",
        )
    length = float(paper.ZONE_LENGTH_M)
    hi = permissions.get("max_zone_length_m")
    if hi is not None and float(hi) < length:
        length = math.floor(float(hi) * 10 + 1e-9) / 10
    if length <= 0:
        raise SettingsRejectedError(
            "max_zone_length_m",
            f"{length:g} m leaves no zone length (at least 0.1 m) that could be set",
        )
    # Under a region an enabled beacon must say where its zone is, which only a
    # survey can tell: until an operator enters it the RSU beacons "disabled".
    first = SettingsIn.model_validate(
        {
            "zone_speed_kmh": speed,
            "zone_length_m": length,
            "timezone": timezone,
            "enabled": "region_radius_m" not in permissions,
        }
    )
    check_settings(first, permissions)  # what every later change must pass, this passes too
    return first


def _reason(exc: SettingsError) -> str:
    text = str(exc)
    if exc.key and text.startswith(f"{exc.key}: "):
        return text[len(exc.key) + 2 :]
    return text


def _first_shared_minute(a: ScheduleWindow, b: ScheduleWindow) -> int:
    """The first minute of the week that windows ``a`` and ``b`` share."""
    best = None
    for a0, a1 in a.intervals_min():
        for b0, b1 in b.intervals_min():
            lo, hi = max(a0, b0), min(a1, b1)
            if lo < hi and (best is None or lo < best):
                best = lo
    return best or 0
