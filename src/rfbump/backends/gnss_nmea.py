"""The ``nmea`` GNSS backend: an NMEA 0183 receiver on a serial port.

pyserial's ``serial_for_url`` opens the port (``/dev/ttyUSB0`` in a car,
``loop://`` in the tests, ``socket://host:port`` or ``rfc2217://`` for a
networked receiver); pynmea2 frames each sentence, checks its checksum and
names its fields; :class:`NmeaDecoder` converts the fields itself, strictly
(pynmea2 hands back the raw text of a field it cannot convert, and accepts
``nan`` and ``1e999`` as numbers).

Sentences used
--------------
``GGA`` (time, position, fix quality, satellites, HDOP, altitude)
    Quality 1-5 (GPS, DGPS, PPS, RTK fixed, RTK float) is a fix; 0 none;
    6 (dead reckoning), 7 (manual) and 8 (simulator) are not a GNSS fix.
``RMC`` (time, status, position, speed, course, date)
    Status ``A`` is a fix, ``V`` none; an NMEA 2.3 mode indicator ``N``,
    ``E``, ``M`` or ``S`` is no GNSS fix either. Its date dates the epoch.
``VTG`` (course, speed)
    Course over ground (true) and speed (km/h, else knots); mode ``N``:
    unknown.
``GSA`` (fix type, HDOP)
    Fix type 1/2/3 (none/2-D/3-D) and the HDOP.

Any other well-formed sentence (GSV, GLL, ZDA, proprietary ``$P...``) is
counted in ``ignored``.

Epochs
------
A receiver sends one burst of sentences an epoch, all timed sentences of a
burst carrying the same UTC time of day. A GGA or RMC with a new time of day
starts a new epoch; VTG and GSA (untimed) belong to the epoch under way.
After each accepted sentence of an epoch with a GGA or RMC the decoder gives
the epoch's fix as it stands: position, validity, course and speed from this
epoch only; the HDOP and the GSA fix type carry over from earlier epochs for
up to :data:`CARRY_S` seconds (a receiver that sends RMC before GGA, or GSA
after both, would otherwise flicker). Any sentence of the epoch that says
"no fix" makes the fix invalid (``valid`` False, ``mode`` 0). The mode is
GSA's fix type when known, else 3 for a GGA fix with an altitude, else 2.
``time_s`` is the UTC date (the last RMC's; past midnight, the next day)
and time of day, or the local clock when no date or no time is known.
``sigma_m`` is ``hdop * UERE_M`` (:mod:`rfbump.backends.gnss`).

Counters (:meth:`NmeaDecoder.counters`)
---------------------------------------
Every line ends up in exactly one of:

``sentences``     accepted (GGA, RMC, VTG, GSA)
``ignored``       well-formed but not used (other sentence types)
``bad_checksum``  the checksum does not match (a damaged line)
``no_checksum``   no ``*HH`` at the end (a truncated line, or a talker that
                  sends no checksum while ``require_checksum`` is on)
``malformed``     not a sentence: no ``$``, garbage, a sentence pynmea2
                  cannot frame, a missing mandatory field
``bad_values``    a field that is not a plain decimal number or lies out of
                  range (``nan``, ``inf``, ``1e999``, minutes >= 60,
                  latitude > 90, a speed over 1000 m/s, hour 25, ...)
``non_ascii``     a byte outside printable ASCII (0x20-0x7E) in the sentence
``too_long``      over ``max_line_bytes`` (dropped whole, never buffered)

and ``lines`` counts them all. ``garbage_bytes`` counts bytes before a
line's ``$`` (line noise, a sentence cut by a replug), which are skipped.
"""

from __future__ import annotations

import contextlib
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, date, datetime, timedelta
from typing import Any

import pynmea2  # the "gnss" extra
import serial  # pyserial: the "gnss" (and "serial") extra

from rfbump.backends.gnss import UERE_M, GnssFix, LineDecoder, StreamSource
from rfbump.backends.nmea_out import KNOT_MPS
from rfbump.errors import GnssError, ParameterError

CARRY_S = 5.0
"""How long an HDOP or a GSA fix type carries over into later epochs [s]."""

_USED = ("GGA", "RMC", "VTG", "GSA")
LINE_OUTCOMES = (
    "sentences",
    "ignored",
    "bad_checksum",
    "no_checksum",
    "malformed",
    "bad_values",
    "non_ascii",
    "too_long",
)
"""The counters one of which every line ends up in (module docstring)."""
_FRAME = re.compile(rb"\$[^*]*\*[0-9A-Fa-f]{2}\Z")
_NUM = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)\Z")
_LAT = re.compile(r"(\d{1,2})(\d{2}(?:\.\d*)?)\Z")
_LON = re.compile(r"(\d{1,3})(\d{2}(?:\.\d*)?)\Z")
_TOD = re.compile(r"(\d{2})(\d{2})(\d{2}(?:\.\d*)?)\Z")
_DATE = re.compile(r"(\d{2})(\d{2})(\d{2})\Z")
_GGA_FIX = {"1", "2", "3", "4", "5"}
_GGA_WORDS = {"0": "no fix", "6": "dead reckoning", "7": "manual input", "8": "simulator"}
_MODE_NO_FIX = {"N": "not valid", "E": "dead reckoning", "M": "manual input", "S": "simulator"}
_SECONDS_PER_DAY = 86400.0


class _BadValueError(Exception):
    """A field with a value out of its range (counted in ``bad_values``)."""


class _MalformedError(Exception):
    """A sentence missing a mandatory field (counted in ``malformed``)."""


def _raw(msg: Any, name: str) -> str:
    """The raw text of the field ``name`` (``""`` when absent), whitespace stripped."""
    i = type(msg).name_to_idx[name]
    return msg.data[i].strip() if i < len(msg.data) else ""


def _num(text: str, lo: float, hi: float, what: str) -> float:
    """A plain decimal number in [lo, hi]; NaN for an empty field."""
    if not text:
        return math.nan
    if not _NUM.match(text):
        raise _BadValueError(f"{what}: {text!r} is not a decimal number")
    value = float(text)
    if not lo <= value <= hi:
        raise _BadValueError(f"{what}: {value} out of [{lo}, {hi}]")
    return value


def _angle(text: str, hemi: str, pattern: re.Pattern[str], limit: float, signs: str) -> float:
    """``ddmm.mmmm`` (or ``dddmm.mmmm``) and its hemisphere letter as degrees; NaN if empty."""
    if not text and not hemi:
        return math.nan
    m = pattern.match(text)
    if m is None or hemi not in signs:
        raise _BadValueError(f"position {text!r},{hemi!r}")
    minutes = float(m.group(2))
    value = int(m.group(1)) + minutes / 60.0
    if minutes >= 60.0 or value > limit:
        raise _BadValueError(f"position {text!r} out of range")
    return -value if hemi == signs[1] else value


def _position(msg: Any) -> tuple[float, float]:
    """A GGA's or RMC's latitude and longitude [deg]; NaN, NaN when both are empty.

    Checked before the sentence touches the epoch, so that a bad one leaves it as it was.
    """
    lat = _angle(_raw(msg, "lat"), _raw(msg, "lat_dir"), _LAT, 90.0, "NS")
    lon = _angle(_raw(msg, "lon"), _raw(msg, "lon_dir"), _LON, 180.0, "EW")
    if math.isnan(lat) != math.isnan(lon):
        raise _BadValueError("a latitude without a longitude, or the other way round")
    return lat, lon


def _match(pattern: re.Pattern[str], text: str, what: str) -> re.Match[str] | None:
    """``pattern`` matched against a field; ``None`` for an empty field."""
    if not text:
        return None
    m = pattern.match(text)
    if m is None:
        raise _BadValueError(f"{what} {text!r}")
    return m


def _time_of_day(text: str) -> float | None:
    """``hhmmss(.ss)`` as seconds since midnight (UTC); ``None`` if empty."""
    m = _match(_TOD, text, "time")
    if m is None:
        return None
    h, mi, s = int(m.group(1)), int(m.group(2)), float(m.group(3))
    if h > 23 or mi > 59 or s >= 61.0:
        raise _BadValueError(f"time {text!r} out of range")
    return h * 3600.0 + mi * 60.0 + s


def _date(text: str) -> date | None:
    """``ddmmyy`` (years 80-99: 19xx, else 20xx); ``None`` if empty."""
    m = _match(_DATE, text, "date")
    if m is None:
        return None
    d, mo, y = (int(g) for g in m.groups())
    try:
        return date(1900 + y if y >= 80 else 2000 + y, mo, d)
    except ValueError:
        raise _BadValueError(f"date {text!r} out of range") from None


@dataclass
class _Epoch:
    """What the sentences of one epoch said (module docstring)."""

    tod_s: float | None
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    course_deg: float = math.nan
    speed_mps: float = math.nan
    received_s: float = math.nan
    altitude: bool = False
    positioned: bool = False
    no_fix: list[str] = field(default_factory=list)


class NmeaDecoder(LineDecoder):
    """Incremental NMEA 0183 decoder: feed bytes, get fixes (module docstring).

    Parameters
    ----------
    source
        What the fixes' ``source`` says, e.g. ``"nmea:/dev/ttyUSB0"``.
    max_line_bytes
        Longest line kept [bytes]. NMEA 0183 caps a sentence at 82 characters;
        high-precision receivers exceed it, hence the default 128.
    require_checksum
        Whether a sentence without ``*HH`` is refused (NMEA 0183 makes the
        checksum mandatory for GGA, RMC, VTG and GSA).
    """

    COUNTERS = (*LINE_OUTCOMES[:-1], "garbage_bytes")
    LINE_BYTES = (16, 65536)

    def __init__(
        self, source: str = "nmea", *, max_line_bytes: int = 128, require_checksum: bool = True
    ) -> None:
        super().__init__(max_line_bytes)
        self.source = source
        self.require_checksum = bool(require_checksum)
        self._epoch: _Epoch | None = None
        self._hdop = (math.nan, -math.inf)  # (value, received_s)
        self._gsa_mode = (-1, -math.inf)  # (0/2/3, received_s); -1: none yet
        self._date: tuple[date, float] | None = None  # (date, time of day it was given at)

    def _reset(self) -> None:
        self._epoch = None  # the port was lost: the epoch under way with it

    def _decode(self, line: bytes, now_s: float) -> GnssFix | None:
        """The epoch's fix if the line updated one (counters in the module docstring)."""
        start = line.rfind(b"$")
        if start < 0:
            self._counts["malformed"] += 1
            return None
        self._counts["garbage_bytes"] += start
        raw = line[start:].rstrip(b" \t")
        if any(b < 0x20 or b > 0x7E for b in raw):
            self._counts["non_ascii"] += 1
            return None
        if not _FRAME.match(raw):
            if b"*" in raw:
                self._counts["malformed"] += 1  # a cut or damaged checksum field
                return None
            if self.require_checksum:
                self._counts["no_checksum"] += 1
                return None
        text = raw.decode("ascii")
        try:
            msg = pynmea2.parse(text, check=self.require_checksum)
        except pynmea2.ChecksumError:
            self._counts["bad_checksum"] += 1
            return None
        except pynmea2.SentenceTypeError:
            self._counts["ignored"] += 1
            return None
        except pynmea2.ParseError:
            self._counts["malformed"] += 1
            return None
        kind = getattr(msg, "sentence_type", "")
        if not isinstance(msg, pynmea2.TalkerSentence) or kind not in _USED:
            self._counts["ignored"] += 1
            return None
        handler: Callable[[Any, float], GnssFix | None] = getattr(self, f"_{kind.lower()}")
        try:
            fix = handler(msg, now_s)
        except _BadValueError:
            self._counts["bad_values"] += 1
            return None
        except _MalformedError:
            self._counts["malformed"] += 1
            return None
        self._counts["sentences"] += 1
        return fix

    # -- sentences ---------------------------------------------------------------------
    def _begin(self, tod: float | None, now_s: float) -> _Epoch:
        """The epoch a timed sentence at ``tod`` belongs to (a new one if the time moved)."""
        ep = self._epoch
        if ep is None or tod is None or ep.tod_s is None or abs(ep.tod_s - tod) > 1e-3:
            ep = self._epoch = _Epoch(tod)
        ep.positioned = True
        ep.received_s = now_s
        return ep

    def _gga(self, msg: Any, now_s: float) -> GnssFix | None:
        quality = _raw(msg, "gps_qual")
        if not quality:
            raise _MalformedError
        if not quality.isdigit() or len(quality) > 1:
            raise _BadValueError(f"GGA quality {quality!r}")
        tod = _time_of_day(_raw(msg, "timestamp"))
        lat, lon = _position(msg)
        _num(_raw(msg, "num_sats"), 0, 99, "satellites")
        hdop = _num(_raw(msg, "horizontal_dil"), 0.0, 99.99, "HDOP")
        altitude = _num(_raw(msg, "altitude"), -1e4, 1e6, "altitude")
        ep = self._begin(tod, now_s)
        if quality in _GGA_FIX:
            ep.altitude = not math.isnan(altitude)
        else:
            ep.no_fix.append(f"GGA quality {quality} ({_GGA_WORDS.get(quality, 'no fix')})")
        if not math.isnan(lat):
            ep.lat_deg, ep.lon_deg = lat, lon
        if not math.isnan(hdop):
            self._hdop = (hdop, now_s)
        return self._fix(ep, now_s)

    def _rmc(self, msg: Any, now_s: float) -> GnssFix | None:
        status = _raw(msg, "status")
        if not status:
            raise _MalformedError
        if status not in ("A", "V"):
            raise _BadValueError(f"RMC status {status!r}")
        tod = _time_of_day(_raw(msg, "timestamp"))
        lat, lon = _position(msg)
        knots = _num(_raw(msg, "spd_over_grnd"), 0.0, 1000.0 / KNOT_MPS, "RMC speed")
        course = _num(_raw(msg, "true_course"), 0.0, 360.0, "RMC course")
        day = _date(_raw(msg, "datestamp"))
        mode = _raw(msg, "mode_indicator")[:1]
        ep = self._begin(tod, now_s)
        if status == "V":
            ep.no_fix.append("RMC status V (void)")
        elif mode in _MODE_NO_FIX:
            ep.no_fix.append(f"RMC mode {mode} ({_MODE_NO_FIX[mode]})")
        if day is not None and tod is not None:
            self._date = (day, tod)
        if not math.isnan(lat):
            ep.lat_deg, ep.lon_deg = lat, lon
        self._motion(ep, course, knots * KNOT_MPS)
        return self._fix(ep, now_s)

    def _vtg(self, msg: Any, now_s: float) -> GnssFix | None:
        units = (_raw(msg, "true_track_sym"), _raw(msg, "spd_over_grnd_kmph_sym"))
        if units[0] not in ("T", "") or units[1] not in ("K", ""):
            raise _MalformedError  # the pre-2.0 VTG without unit letters is not supported
        course = _num(_raw(msg, "true_track"), 0.0, 360.0, "VTG course")
        kmh = _num(_raw(msg, "spd_over_grnd_kmph"), 0.0, 3600.0, "VTG speed")
        knots = _num(_raw(msg, "spd_over_grnd_kts"), 0.0, 1000.0 / KNOT_MPS, "VTG speed")
        speed = kmh / 3.6 if not math.isnan(kmh) else knots * KNOT_MPS
        ep = self._epoch
        if ep is None or not ep.positioned:
            return None
        if _raw(msg, "faa_mode")[:1] == "N":
            course = speed = math.nan
        self._motion(ep, course, speed)
        return self._fix(ep, now_s)

    def _gsa(self, msg: Any, now_s: float) -> GnssFix | None:
        kind = _raw(msg, "mode_fix_type")
        if not kind:
            raise _MalformedError
        if kind not in ("1", "2", "3"):
            raise _BadValueError(f"GSA fix type {kind!r}")
        hdop = _num(_raw(msg, "hdop"), 0.0, 99.99, "HDOP")
        self._gsa_mode = ({"1": 0, "2": 2, "3": 3}[kind], now_s)
        if not math.isnan(hdop):
            self._hdop = (hdop, now_s)
        ep = self._epoch
        return self._fix(ep, now_s) if ep is not None and ep.positioned else None

    # -- composing the fix ---------------------------------------------------------------
    @staticmethod
    def _motion(ep: _Epoch, course: float, speed: float) -> None:
        if not math.isnan(course):
            ep.course_deg = course % 360.0
        if not math.isnan(speed):
            ep.speed_mps = speed

    def _time(self, ep: _Epoch, now_s: float) -> float:
        if ep.tod_s is None or self._date is None:
            return now_s
        day, tod_then = self._date
        if ep.tod_s < tod_then - _SECONDS_PER_DAY / 2:  # past midnight since the date came
            day += timedelta(days=1)
        midnight = datetime(day.year, day.month, day.day, tzinfo=UTC).timestamp()
        return midnight + ep.tod_s

    def _fix(self, ep: _Epoch, now_s: float) -> GnssFix:
        hdop = self._hdop[0] if now_s - self._hdop[1] <= CARRY_S else math.nan
        gsa = self._gsa_mode[0] if now_s - self._gsa_mode[1] <= CARRY_S else -1
        valid = not ep.no_fix and not math.isnan(ep.lat_deg)
        if not valid:
            mode = 0
        elif gsa >= 0:
            mode = gsa
        else:
            mode = 3 if ep.altitude else 2
        return GnssFix(
            time_s=self._time(ep, now_s),
            lat_deg=ep.lat_deg,
            lon_deg=ep.lon_deg,
            sigma_m=hdop * UERE_M,
            course_deg=ep.course_deg,
            speed_mps=ep.speed_mps,
            valid=valid,
            hdop=hdop,
            mode=mode,
            source=self.source,
            received_s=ep.received_s,
            reason="; ".join(ep.no_fix),
        )


class NmeaSource(StreamSource):
    """An NMEA 0183 receiver on a serial port (module docstring).

    Parameters
    ----------
    port
        A device (``/dev/ttyUSB0``, ``/dev/serial/by-id/...``) or any
        pyserial URL (``loop://``, ``socket://host:port``).
    baudrate
        Line speed [bit/s]; NMEA 0183 says 4800, most receivers ship at 9600.
    max_line_bytes, require_checksum
        See :class:`NmeaDecoder`.
    reconnect_s, history, **rules
        See :class:`~rfbump.backends.gnss.StreamSource`.

    The first open fails with :class:`~rfbump.errors.GnssError` if the port
    cannot be opened; a port lost later (a USB receiver unplugged) is
    reopened every ``reconnect_s``.
    """

    name = "nmea"

    def __init__(
        self,
        *,
        port: str,
        baudrate: int = 9600,
        max_line_bytes: int = 128,
        require_checksum: bool = True,
        **options: Any,
    ) -> None:
        if not (isinstance(port, str) and port):
            raise ParameterError("gnss.port", port, "a device path or a pyserial URL")
        if not (isinstance(baudrate, int) and 300 <= baudrate <= 4_000_000):
            raise ParameterError("gnss.baudrate", baudrate, "an integer in [300, 4000000]")
        decoder = NmeaDecoder(
            f"nmea:{port}", max_line_bytes=max_line_bytes, require_checksum=require_checksum
        )
        super().__init__(decoder, **options)
        self.decoder: NmeaDecoder
        self.port = port
        self.baudrate = baudrate
        self._ser: Any = None

    def send(self, data: bytes) -> None:
        """Write raw bytes to the receiver (e.g. a configuration sentence).

        On ``loop://`` the bytes come back as if the receiver had sent them.

        Raises
        ------
        GnssError
            If the port is not open or the write fails.
        """
        ser = self._ser
        if self.closed or ser is None:
            raise GnssError(f"nmea: {self.port} is not open")
        try:
            ser.write(bytes(data))
            ser.flush()
        except (serial.SerialException, OSError) as exc:
            raise GnssError(f"nmea: write to {self.port} failed: {exc}") from exc

    def _connect(self) -> None:
        try:
            self._ser = serial.serial_for_url(self.port, baudrate=self.baudrate, timeout=0.1)
        except (serial.SerialException, OSError, ValueError) as exc:
            self._ser = None
            raise GnssError(f"nmea: cannot open {self.port}: {exc}") from exc

    def _disconnect(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            with contextlib.suppress(serial.SerialException, OSError):
                ser.close()  # the device may already be gone

    def _read_chunk(self) -> bytes | None:
        ser = self._ser
        if ser is None:
            return None
        try:
            waiting = ser.in_waiting
            data: bytes = ser.read(max(1, min(waiting, 4096)))
        except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
            # TypeError/AttributeError: pyserial on a vanished pty or USB device
            raise OSError(f"{self.port}: {exc}") from exc
        return data
