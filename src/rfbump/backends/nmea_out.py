"""NMEA 0183 from a drive: what a GNSS receiver would have said along it.

A pure function (no I/O): the HIL rig turns a simulated drive into NMEA
sentences, writes them to a file and has ``gpsfake`` play the file to a real
``gpsd``, which the IVU then reads through the ``gpsd`` backend
(:mod:`rfbump.backends.gnss`). The tests read the same sentences back through
pynmea2 and through gpsd.

Each epoch (one :class:`DriveSample`) becomes, in a receiver's usual order::

    $GPGGA,hhmmss.ss,ddmm.mmmmmm,N,dddmm.mmmmmm,E,q,ss,h.h,a.a,M,0.0,M,,*CS
    $GPGSA,A,m,01,02,...,,p.p,h.h,v.v*CS          (only with hdop, see below)
    $GPRMC,hhmmss.ss,S,ddmm.mmmmmm,N,dddmm.mmmmmm,E,k.kkk,c.cc,ddmmyy,,,M*CS
    $GPVTG,c.cc,T,,M,k.kkk,N,x.xxx,K,M*CS

``q`` is the GGA fix quality (1 GPS fix, 0 none), ``S`` the RMC status (A
valid, V void), ``m`` the GSA fix type (3 3D, 1 none), ``M`` the NMEA 2.3
mode indicator (A autonomous, N not valid); ``k`` is knots, ``x`` km/h.
The checksum ``CS`` is the XOR of every character between ``$`` and ``*``,
two upper-case hex digits (NMEA 0183 v2.3, section 5.2.1). An unknown
quantity is an empty field, as receivers send it. An epoch without a fix has
empty position, course and speed fields. GSA stands in only when the sample
carries an HDOP; its PDOP and VDOP are given as the HDOP (this generator
knows no vertical geometry) and its satellites are numbered 1..n.
Every sentence is at most :data:`MAX_SENTENCE_CHARS` characters long.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from datetime import UTC, datetime
from typing import NamedTuple

from rfbump.errors import ParameterError

MAX_SENTENCE_CHARS = 82
"""NMEA 0183's limit on a sentence, ``$`` to ``<CR><LF>`` included (80 without them)."""

KNOT_MPS = 1852.0 / 3600.0
"""One knot [m/s] (one nautical mile, 1852 m, an hour)."""

_MICRO_MINUTES_PER_DEG = 60 * 1_000_000


class DriveSample(NamedTuple):
    """One epoch of a drive, as the receiver should report it.

    Attributes
    ----------
    time_s
        UTC time [s, Unix epoch]; sentences carry it to the centisecond.
    lat_deg, lon_deg
        WGS84 latitude and longitude [deg]; ignored when ``valid`` is False.
    course_deg
        True course over ground [deg], NaN: unknown (an empty field).
    speed_mps
        Speed over ground [m/s], NaN: unknown.
    hdop
        Horizontal dilution of precision [-], NaN: unknown (no GSA then).
    valid
        Whether the receiver has a fix.
    """

    time_s: float
    lat_deg: float
    lon_deg: float
    course_deg: float
    speed_mps: float
    hdop: float
    valid: bool


def nmea_checksum(body: str) -> str:
    """The checksum of a sentence's body (between ``$`` and ``*``): two hex digits."""
    value = 0
    for ch in body.encode("ascii"):
        value ^= ch
    return f"{value:02X}"


def nmea_sentence(body: str) -> str:
    """``$body*CS`` for a body such as ``"GPVTG,054.7,T,..."`` (no line ending)."""
    return f"${body}*{nmea_checksum(body)}"


def _angle(value: float, hemispheres: str, deg_digits: int) -> tuple[str, str]:
    """``(dddmm.mmmmmm, hemisphere)``, rounded once to a millionth of a minute."""
    micro = round(abs(value) * _MICRO_MINUTES_PER_DEG)
    deg, rem = divmod(micro, _MICRO_MINUTES_PER_DEG)
    minutes = f"{rem // 1_000_000:02d}.{rem % 1_000_000:06d}"
    # what rounds to zero is north/east (no "00000.000000,W")
    return f"{deg:0{deg_digits}d}{minutes}", hemispheres[1 if value < 0 and micro else 0]


def _num(value: float, digits: int) -> str:
    return "" if math.isnan(value) else f"{value:.{digits}f}"


def _check(i: int, s: DriveSample) -> None:
    def bad(name: str, value: object, allowed: str) -> ParameterError:
        return ParameterError(f"samples[{i}].{name}", value, allowed)

    if not (math.isfinite(s.time_s) and 0.0 <= s.time_s < 253402300800.0):
        raise bad("time_s", s.time_s, "a finite Unix time in [0, year 10000)")
    if s.valid:
        if not (math.isfinite(s.lat_deg) and -90.0 <= s.lat_deg <= 90.0):
            raise bad("lat_deg", s.lat_deg, "[-90, 90]")
        if not (math.isfinite(s.lon_deg) and -180.0 <= s.lon_deg <= 180.0):
            raise bad("lon_deg", s.lon_deg, "[-180, 180]")
    if math.isinf(s.course_deg):
        raise bad("course_deg", s.course_deg, "finite or NaN")
    if not (math.isnan(s.speed_mps) or 0.0 <= s.speed_mps < 1000.0):
        raise bad("speed_mps", s.speed_mps, "[0, 1000) or NaN")
    if not (math.isnan(s.hdop) or 0.0 <= s.hdop <= 99.9):
        raise bad("hdop", s.hdop, "[0, 99.9] or NaN")


def drive_to_nmea(
    samples: Iterable[Sequence[float] | DriveSample],
    *,
    talker: str = "GP",
    altitude_m: float = 0.0,
    satellites: int = 8,
) -> list[str]:
    """NMEA 0183 sentences (GGA, GSA, RMC, VTG) for each epoch of a drive.

    Parameters
    ----------
    samples
        Epochs in time order: :class:`DriveSample` or 7-sequences
        ``(time_s, lat_deg, lon_deg, course_deg, speed_mps, hdop, valid)``
        with the units of :class:`DriveSample`.
    talker
        The two-letter talker id (``GP`` GPS, ``GN`` multi-constellation).
    altitude_m
        Altitude above mean sea level given in GGA [m] (geoid separation 0).
    satellites
        Satellites reported in use when there is a fix, 4..12.

    Returns
    -------
    list[str]
        Sentences without line endings, four (three without HDOP) an epoch;
        the module docstring shows their fields.

    Raises
    ------
    ParameterError
        A sample outside its range (named ``samples[i].field``), a talker
        that is not two upper-case letters, or a bad ``satellites``.
    """
    if not (len(talker) == 2 and talker.isascii() and talker.isalpha() and talker.isupper()):
        raise ParameterError("talker", talker, "two upper-case letters, e.g. 'GP'")
    if not (isinstance(satellites, int) and 4 <= satellites <= 12):
        raise ParameterError("satellites", satellites, "an integer in [4, 12]")
    if not (math.isfinite(altitude_m) and -1000.0 <= altitude_m <= 10000.0):
        raise ParameterError("altitude_m", altitude_m, "[-1000, 10000]")
    out: list[str] = []
    for i, raw in enumerate(samples):
        try:
            if len(raw) != len(DriveSample._fields):
                raise ValueError
            v = [float(x) for x in raw[:6]]
            s = DriveSample(v[0], v[1], v[2], v[3], v[4], v[5], bool(raw[6]))
        except (TypeError, ValueError):
            raise ParameterError(
                f"samples[{i}]", raw, "(time_s, lat, lon, course_deg, speed_mps, hdop, valid)"
            ) from None
        _check(i, s)
        # One rounding to the centisecond, so that 59.999 s becomes the next minute.
        centi = round(s.time_s * 100.0)
        when = datetime.fromtimestamp(centi // 100, UTC)
        hms = f"{when:%H%M%S}.{centi % 100:02d}"
        date = f"{when:%d%m%y}"
        hdop = _num(s.hdop, 2)
        course = "" if math.isnan(s.course_deg) else f"{s.course_deg % 360.0:.2f}"
        if s.valid:
            lat, ns = _angle(s.lat_deg, "NS", 2)
            lon, ew = _angle(s.lon_deg, "EW", 3)
            knots = _num(s.speed_mps / KNOT_MPS, 3)
            kmh = _num(s.speed_mps * 3.6, 3)
            quality, sats, status, mode, fix_type = "1", f"{satellites:02d}", "A", "A", "3"
            alt = f"{altitude_m:.1f},M,0.0,M"
            used = [f"{n:02d}" for n in range(1, satellites + 1)]
        else:
            lat = ns = lon = ew = knots = kmh = course = ""
            quality, sats, status, mode, fix_type = "0", "00", "V", "N", "1"
            alt = ",,,"
            used = []
        prns = ",".join(used + [""] * (12 - len(used)))
        out.append(
            nmea_sentence(
                f"{talker}GGA,{hms},{lat},{ns},{lon},{ew},{quality},{sats},{hdop},{alt},,"
            )
        )
        if hdop:
            out.append(nmea_sentence(f"{talker}GSA,A,{fix_type},{prns},{hdop},{hdop},{hdop}"))
        out.append(
            nmea_sentence(
                f"{talker}RMC,{hms},{status},{lat},{ns},{lon},{ew},{knots},{course},{date},,,{mode}"
            )
        )
        out.append(nmea_sentence(f"{talker}VTG,{course},T,,M,{knots},N,{kmh},K,{mode}"))
    return out


def nmea_log(
    samples: Iterable[Sequence[float] | DriveSample],
    *,
    talker: str = "GP",
    altitude_m: float = 0.0,
    satellites: int = 8,
) -> str:
    """The sentences of :func:`drive_to_nmea` as a log file's text, each line ending CR LF.

    This is the form ``gpsfake`` plays (and a receiver sends); the options
    are :func:`drive_to_nmea`'s.
    """
    lines = drive_to_nmea(samples, talker=talker, altitude_m=altitude_m, satellites=satellites)
    return "".join(line + "\r\n" for line in lines)
