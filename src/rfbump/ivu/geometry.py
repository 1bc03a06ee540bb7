"""Where a zone is: WGS84 positions against the along-road axis of a zone.

A zone is announced by its start (latitude, longitude), the bearing of the
direction of travel it serves and its length; the RSU by its own position.
Near a zone (a few kilometres) the Earth is flat to well under a metre, so a
position is taken to the zone's local tangent plane (east, north), by the
equirectangular projection about the zone's start, and onto the zone's
axis:

.. math::
    e = R\\,(\\lambda - \\lambda_0)\\cos\\varphi_0, \\quad
    n = R\\,(\\varphi - \\varphi_0), \\qquad
    a = e \\sin\\beta + n \\cos\\beta, \\quad c = e \\cos\\beta - n \\sin\\beta

with :math:`a` the signed distance past the zone's start along the served
direction (negative: before it) and :math:`c` the distance to the right of
the axis [m]; :math:`R` the WGS84 equatorial radius (6 378 137 m), angles in
radians. The error of the flat projection within 5 km of the zone start is
under 0.2 m at Nigeria's latitudes (a test checks it against the haversine).

Source: the equirectangular approximation (e.g. Snyder, *Map Projections: A
Working Manual*, USGS 1987, ch. 12).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from rfbump.errors import ParameterError
from rfbump.jit import jit_inline

FloatArray = npt.NDArray[np.float64]

#: WGS84 equatorial radius [m].
EARTH_RADIUS_M = 6378137.0
_DEG = math.pi / 180.0


def check_lat_lon(lat_deg: float, lon_deg: float, name: str = "position") -> None:
    """Raise :class:`ParameterError` unless (lat, lon) is a finite WGS84 position."""
    if not (isinstance(lat_deg, int | float) and math.isfinite(lat_deg) and -90 <= lat_deg <= 90):
        raise ParameterError(f"{name}.lat_deg", lat_deg, "[-90, 90] degrees")
    if not (isinstance(lon_deg, int | float) and math.isfinite(lon_deg) and -180 <= lon_deg <= 180):
        raise ParameterError(f"{name}.lon_deg", lon_deg, "[-180, 180] degrees")


@jit_inline
def along_cross(
    lat_deg: float,
    lon_deg: float,
    lat0_deg: float,
    lon0_deg: float,
    cos_lat0: float,
    sin_bearing: float,
    cos_bearing: float,
) -> tuple[float, float]:
    """(along, cross) [m] of a position against an axis (see the module docstring)."""
    dlon = lon_deg - lon0_deg
    if dlon > 180.0:
        dlon -= 360.0
    elif dlon < -180.0:
        dlon += 360.0
    e = EARTH_RADIUS_M * dlon * _DEG * cos_lat0
    n = EARTH_RADIUS_M * (lat_deg - lat0_deg) * _DEG
    return e * sin_bearing + n * cos_bearing, e * cos_bearing - n * sin_bearing


def offset(
    lat0_deg: float, lon0_deg: float, bearing_deg: float, along_m: float, cross_m: float = 0.0
) -> tuple[float, float]:
    """The position ``along_m`` along the axis and ``cross_m`` to its right, as (lat, lon)."""
    b = bearing_deg * _DEG
    e = along_m * math.sin(b) + cross_m * math.cos(b)
    n = along_m * math.cos(b) - cross_m * math.sin(b)
    lat = lat0_deg + n / EARTH_RADIUS_M / _DEG
    lon = lon0_deg + e / (EARTH_RADIUS_M * math.cos(lat0_deg * _DEG)) / _DEG
    return lat, (lon + 180.0) % 360.0 - 180.0


def project(
    lat_deg: FloatArray | float,
    lon_deg: FloatArray | float,
    lat0_deg: float,
    lon0_deg: float,
    bearing_deg: float,
) -> tuple[FloatArray, FloatArray]:
    """Vectorized :func:`along_cross` about a zone start (lat0, lon0) with its bearing."""
    b = bearing_deg * _DEG
    dlon = (np.asarray(lon_deg, dtype=np.float64) - lon0_deg + 180.0) % 360.0 - 180.0
    e = EARTH_RADIUS_M * dlon * _DEG * math.cos(lat0_deg * _DEG)
    n = EARTH_RADIUS_M * (np.asarray(lat_deg, dtype=np.float64) - lat0_deg) * _DEG
    return np.asarray(e * math.sin(b) + n * math.cos(b)), np.asarray(
        e * math.cos(b) - n * math.sin(b)
    )


def haversine_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Great-circle distance [m] on a sphere of :data:`EARTH_RADIUS_M` (the check's reference)."""
    p1, p2 = lat1 * _DEG, lat2 * _DEG
    dp, dl = p2 - p1, (lon2 - lon1) * _DEG
    h = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2.0 * EARTH_RADIUS_M * math.asin(min(1.0, math.sqrt(h)))


@jit_inline
def angle_diff_deg(a_deg: float, b_deg: float) -> float:
    """Smallest angle between two bearings [deg], in [0, 180]."""
    return abs((a_deg - b_deg + 180.0) % 360.0 - 180.0)


def offset_array(
    lat0_deg: float,
    lon0_deg: float,
    bearing_deg: float,
    along_m: FloatArray,
    cross_m: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Vectorized :func:`offset`: positions along the axis and to its right, as (lat, lon)."""
    b = bearing_deg * _DEG
    a = np.asarray(along_m, dtype=np.float64)
    c = np.asarray(cross_m, dtype=np.float64)
    e = a * math.sin(b) + c * math.cos(b)
    n = a * math.cos(b) - c * math.sin(b)
    lat = lat0_deg + n / EARTH_RADIUS_M / _DEG
    lon = lon0_deg + e / (EARTH_RADIUS_M * math.cos(lat0_deg * _DEG)) / _DEG
    return np.asarray(lat), np.asarray((lon + 180.0) % 360.0 - 180.0)
