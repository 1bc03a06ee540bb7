r"""Positions on the wire: WGS84 latitude and longitude at 1e-7 degree, and distances.

A position travels as two signed 32-bit integers in units of 1e-7 degree
(about 1.1 cm of latitude), exactly as IEEE 1609.2 (clause 6.4.21-6.4.25,
``TwoDLocation``) and ETSI TS 102 894-2 carry one, with their reserved
"unknown" values::

    latitude_raw   -900000000 .. 900000000      (-90 .. 90 degrees)     900000001 = unknown
    longitude_raw  -1799999999 .. 1800000000    (-180 .. 180 degrees]   1800000001 = unknown

Longitude -180 is not a value (it is 180): every meridian has one encoding.
Latitude and longitude are unknown together or known together.

Every check on a position that the protocol makes (a zone inside a
certificate's region, a zone near the receiver, a zone start near its RSU)
measures the great-circle distance by the haversine on a sphere of the
IUGG mean Earth radius :math:`R_1` = 6 371 008.8 m:

.. math::
    d = 2 R_1 \arcsin \sqrt{\sin^2 \frac{\Delta\varphi}{2}
        + \cos\varphi_1 \cos\varphi_2 \sin^2 \frac{\Delta\lambda}{2}}

It is within 0.5 % of the distance on the WGS84 ellipsoid (Vincenty): a check
against a limit of kilometres errs by metres, well inside the margins of
every limit here. The same function serves the RSU, the server and the IVU's
verifier, so that what one accepts the others accept too. (The IVU's along-road
geometry is :mod:`rfbump.ivu.geometry`; this module stays free of NumPy so
that the protocol loads fast.)
"""

from __future__ import annotations

import math
from typing import Final

from rfbump.errors import ParameterError

#: Raw units per degree (1e-7 degree resolution).
COORD_RAW_PER_DEG: Final = 10_000_000
LAT_RAW_MAX: Final = 900_000_000
LAT_RAW_UNKNOWN: Final = 900_000_001
LON_RAW_MIN: Final = -1_799_999_999
LON_RAW_MAX: Final = 1_800_000_000
LON_RAW_UNKNOWN: Final = 1_800_000_001
#: IUGG mean Earth radius R1 [m].
MEAN_EARTH_RADIUS_M: Final = 6_371_008.8

_DEG: Final = math.pi / 180.0
ALLOWED_LAT: Final = "a latitude in [-90, 90] degrees, at most 7 decimals (1e-7 degree)"
ALLOWED_LON: Final = "a longitude in (-180, 180] degrees, at most 7 decimals (1e-7 degree)"


def distance_m(lat1_deg: float, lon1_deg: float, lat2_deg: float, lon2_deg: float) -> float:
    """Great-circle distance [m] between two WGS84 positions (haversine, module docstring)."""
    p1, p2 = lat1_deg * _DEG, lat2_deg * _DEG
    dp, dl = p2 - p1, (lon2_deg - lon1_deg) * _DEG
    h = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2.0 * MEAN_EARTH_RADIUS_M * math.asin(min(1.0, math.sqrt(h)))


def grid_raw(
    name: str, value: object, per_unit: int, lo_raw: int, hi_raw: int, allowed: str
) -> int:
    """The raw integer of ``value`` on a grid of ``1/per_unit`` in [lo_raw, hi_raw].

    Raises :class:`ParameterError` (``name``, ``allowed``) for a bool, a
    non-number, NaN, an infinity, a value off the grid or out of range.
    """
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ParameterError(name, value, allowed)
    scaled = value * per_unit
    if not lo_raw - 1 <= scaled <= hi_raw + 1:  # before round(): no huge integer is made
        raise ParameterError(name, value, allowed)
    raw = round(scaled)
    if abs(scaled - raw) > 1e-6 or not lo_raw <= raw <= hi_raw:
        raise ParameterError(name, value, allowed)
    return raw


def position_raw(lat_name: str, lat_deg: object, lon_name: str, lon_deg: object) -> tuple[int, int]:
    """The raw pair of a position, ``(LAT_RAW_UNKNOWN, LON_RAW_UNKNOWN)`` for ``None, None``.

    Raises
    ------
    ParameterError
        Naming the field: a value that is not a finite number on the 1e-7
        degree grid within range, or one of the two given without the other.
    """
    if lat_deg is None and lon_deg is None:
        return LAT_RAW_UNKNOWN, LON_RAW_UNKNOWN
    if lat_deg is None or lon_deg is None:
        missing = lat_name if lat_deg is None else lon_name
        raise ParameterError(missing, None, f"given together with {lat_name}/{lon_name}")
    return (
        grid_raw(lat_name, lat_deg, COORD_RAW_PER_DEG, -LAT_RAW_MAX, LAT_RAW_MAX, ALLOWED_LAT),
        grid_raw(lon_name, lon_deg, COORD_RAW_PER_DEG, LON_RAW_MIN, LON_RAW_MAX, ALLOWED_LON),
    )


def position_problem(lat_raw: int, lon_raw: int) -> tuple[str, int, str] | None:
    """Why a raw pair read off the wire is not a position: ``(field, raw, allowed)``, or None."""
    lat_unknown, lon_unknown = lat_raw == LAT_RAW_UNKNOWN, lon_raw == LON_RAW_UNKNOWN
    if lat_unknown != lon_unknown:  # name the one that is unknown alone
        if lat_unknown:
            return "lat_raw", lat_raw, "a known latitude, as the longitude is known"
        return "lon_raw", lon_raw, "a known longitude, as the latitude is known"
    if lat_unknown:
        return None
    if not -LAT_RAW_MAX <= lat_raw <= LAT_RAW_MAX:
        return "lat_raw", lat_raw, f"-{LAT_RAW_MAX} .. {LAT_RAW_MAX} or {LAT_RAW_UNKNOWN} (unknown)"
    if not LON_RAW_MIN <= lon_raw <= LON_RAW_MAX:
        return "lon_raw", lon_raw, f"{LON_RAW_MIN} .. {LON_RAW_MAX} or {LON_RAW_UNKNOWN} (unknown)"
    return None


def position_deg(lat_raw: int, lon_raw: int) -> tuple[float | None, float | None]:
    """The physical pair of a checked raw pair (``None, None`` when unknown)."""
    if lat_raw == LAT_RAW_UNKNOWN:
        return None, None
    return lat_raw / COORD_RAW_PER_DEG, lon_raw / COORD_RAW_PER_DEG
