r"""The ``gpsd`` GNSS backend: a running gpsd, through its JSON protocol.

No client library: the backend opens a TCP connection (default
127.0.0.1:2947), sends one request line

    ``?WATCH={"enable":true,"json":true}``  (plus ``"device":...`` if one is named)

and reads the reports gpsd streams back, one JSON object a line (gpsd_json(5),
protocol 3). A background thread reads them; a line cut across two reads is
held until its end, and a connection that drops is reopened every
``reconnect_s``.

Fields used
-----------
``TPV`` (time-position-velocity; every report becomes a fix)
    ``mode`` (0/1 no fix, 2 2-D, 3 3-D; 0 and 1 both become mode 0),
    ``time`` (ISO 8601 UTC; absent: the local clock), ``lat``, ``lon``
    [deg], ``track`` (course over ground, true) [deg], ``speed`` [m/s],
    ``eph`` (horizontal position error) or else ``epx``/``epy`` (longitude
    and latitude error) [m], ``status`` (5 dead reckoning only, 7 surveyed
    time only and 8 simulated are not a GNSS fix), ``device``.
``SKY``
    ``hdop``, kept for the TPVs that follow for up to :data:`SKY_CARRY_S`
    (gpsd 3.22 sends SKY only when the receiver reports its satellites,
    e.g. NMEA GSV).
``ERROR``
    ``message``, kept in :attr:`GpsdDecoder.last_error`.
``VERSION``
    ``release``, kept in :attr:`GpsdDecoder.version`.

Everything else (``DEVICES``, ``DEVICE``, ``WATCH``, ``GST``, ``ATT``, ...)
is counted in ``ignored``.

Accuracy
--------
gpsd's own error model (``gpsd_error_model`` in its source) states
``epx``/``epy`` and ``eph`` at 95 % confidence: ``epx = xdop * 15 m``
and ``eph = hdop * 19 m`` without DGPS (gpsd 3.22, checked against
gpsfake). The backend turns them into one sigma along any direction with
the ``confidence`` they carry (default 0.95):

.. math::

    \sigma = \frac{\max(e_{px}, e_{py})}{z_1},\quad z_1 = \Phi^{-1}\!\left(\tfrac{1+c}{2}\right)
    \;(1.96); \qquad
    \sigma = \frac{e_{ph}}{z_2},\quad z_2 = \sqrt{-2\ln(1-c)}\;(2.45)

(``eph`` is the radius holding the 2-D error with probability :math:`c`
for a circular normal error). ``eph`` is preferred when given; without
either, ``sigma_m`` is the SKY HDOP times
:data:`~rfbump.backends.gnss.UERE_M`. A receiver whose driver passes on
its own one-sigma estimate wants ``confidence=0.3935`` (the 1-sigma circle)
for ``eph``.

Counters (:meth:`GpsdDecoder.counters`)
---------------------------------------
``lines`` all lines; of them ``tpv`` and ``sky`` used, ``errors`` (gpsd's
ERROR reports), ``ignored`` (other classes), ``other_device`` (a report of
a device other than the one named), ``bad_json`` (not a JSON object with a
``class``, not UTF-8, nested too deep), ``bad_values`` (a used field of the
wrong type or out of range: a string for a number, NaN, 1e999, latitude 91),
``too_long`` (over ``max_line_bytes``, dropped whole).
"""

from __future__ import annotations

import contextlib
import json
import math
import socket
from datetime import datetime
from statistics import NormalDist
from typing import Any

from rfbump.backends.gnss import UERE_M, GnssFix, LineDecoder, StreamSource
from rfbump.errors import GnssError, ParameterError

DEFAULT_PORT = 2947
"""gpsd's IANA-registered TCP port."""

SKY_CARRY_S = 10.0
"""How long a SKY report's HDOP applies to later TPV reports [s]."""

_NO_GNSS_STATUS = {5: "dead reckoning only", 7: "surveyed time only", 8: "simulated"}


class _BadValueError(Exception):
    """A used field of the wrong type or out of range."""


def _number(report: dict[str, Any], key: str, lo: float, hi: float) -> float:
    """``report[key]`` as a float in [lo, hi]; NaN when absent."""
    if key not in report:
        return math.nan
    value = report[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _BadValueError(key)
    try:
        value = float(value)
    except OverflowError:  # an integer of 400 digits
        raise _BadValueError(key) from None
    if not lo <= value <= hi:  # NaN fails too
        raise _BadValueError(key)
    return value


def _utc(text: Any) -> float:
    """An ISO 8601 UTC time (``2025-12-24T12:00:00.000Z``) as Unix seconds."""
    if not isinstance(text, str) or len(text) > 40:
        raise _BadValueError("time")
    try:
        when = datetime.fromisoformat(text)
        if when.tzinfo is None:
            raise _BadValueError("time")
        return when.timestamp()
    except (ValueError, OverflowError):
        raise _BadValueError("time") from None


class GpsdDecoder(LineDecoder):
    """Incremental decoder of gpsd's JSON reports: feed bytes, get fixes.

    Parameters
    ----------
    device
        Use only reports of this device (gpsd's path, e.g. ``/dev/ttyUSB0``);
        ``None``: any.
    confidence
        The confidence gpsd's ``epx``/``epy``/``eph`` carry (module docstring).
    max_line_bytes
        Longest report kept [bytes] (a SKY with 60 satellites is ~8 kB).
    """

    COUNTERS = (
        "tpv",
        "sky",
        "errors",
        "ignored",
        "other_device",
        "bad_json",
        "bad_values",
    )
    LINE_BYTES = (256, 1 << 24)

    def __init__(
        self,
        *,
        device: str | None = None,
        confidence: float = 0.95,
        max_line_bytes: int = 65536,
    ) -> None:
        super().__init__(max_line_bytes)
        if not (isinstance(confidence, float | int) and 0.3 <= confidence <= 0.9999):
            raise ParameterError("gnss.confidence", confidence, "[0.3, 0.9999]")
        if device is not None and not (isinstance(device, str) and device):
            raise ParameterError("gnss.device", device, "a device path or None")
        self.device = device
        self.version = ""
        self.last_error = ""
        self._z1 = NormalDist().inv_cdf(0.5 + confidence / 2.0)
        self._z2 = math.sqrt(-2.0 * math.log(1.0 - confidence))
        self._hdop = (math.nan, -math.inf)  # (value, received_s)

    def _reset(self) -> None:
        self._hdop = (math.nan, -math.inf)  # the connection was lost: so is the SKY

    def _decode(self, line: bytes, now_s: float) -> GnssFix | None:
        """One report's fix if it is a TPV (counters in the module docstring)."""
        try:
            report = json.loads(line.decode("utf-8"))
        except (UnicodeDecodeError, ValueError, RecursionError):
            report = None
        if not isinstance(report, dict) or not isinstance(report.get("class"), str):
            self._counts["bad_json"] += 1
            return None
        kind = report["class"]
        if (
            kind in ("TPV", "SKY")
            and self.device is not None
            and report.get("device") != self.device
        ):
            self._counts["other_device"] += 1
            return None
        try:
            if kind == "TPV":
                fix = self._tpv(report, now_s)
                self._counts["tpv"] += 1
                return fix
            if kind == "SKY":
                hdop = _number(report, "hdop", 0.0, 99.99)
                if not math.isnan(hdop):
                    self._hdop = (hdop, now_s)
                self._counts["sky"] += 1
                return None
        except _BadValueError:
            self._counts["bad_values"] += 1
            return None
        if kind == "ERROR":
            self._counts["errors"] += 1
            self.last_error = str(report.get("message", ""))[:200]
        elif kind == "VERSION":
            self.version = str(report.get("release", ""))[:40]
            self._counts["ignored"] += 1
        else:
            self._counts["ignored"] += 1
        return None

    def _tpv(self, r: dict[str, Any], now_s: float) -> GnssFix:
        mode = r.get("mode", 0)
        if isinstance(mode, bool) or not isinstance(mode, int) or mode not in (0, 1, 2, 3):
            raise _BadValueError("mode")
        status = r.get("status", 1)
        if isinstance(status, bool) or not isinstance(status, int):
            raise _BadValueError("status")
        lat = _number(r, "lat", -90.0, 90.0)
        lon = _number(r, "lon", -180.0, 180.0)
        track = _number(r, "track", 0.0, 360.0)
        speed = _number(r, "speed", 0.0, 1000.0)
        eph = _number(r, "eph", 0.0, 1e6)
        epx = _number(r, "epx", 0.0, 1e6)
        epy = _number(r, "epy", 0.0, 1e6)
        time_s = _utc(r["time"]) if "time" in r else now_s
        device = r.get("device")
        hdop = self._hdop[0] if now_s - self._hdop[1] <= SKY_CARRY_S else math.nan
        if not math.isnan(eph):
            sigma = eph / self._z2
        elif not (math.isnan(epx) or math.isnan(epy)):
            sigma = max(epx, epy) / self._z1
        else:
            sigma = hdop * UERE_M
        reasons = []
        if mode < 2:
            reasons.append(f"gpsd mode {mode} (no fix)")
        if status in _NO_GNSS_STATUS:
            reasons.append(f"gpsd status {status} ({_NO_GNSS_STATUS[status]})")
        if math.isnan(lat) or math.isnan(lon):
            reasons.append("no position")
        return GnssFix(
            time_s=time_s,
            lat_deg=lat if not math.isnan(lon) else math.nan,
            lon_deg=lon if not math.isnan(lat) else math.nan,
            sigma_m=sigma,
            course_deg=track % 360.0,
            speed_mps=speed,
            valid=not reasons,
            hdop=hdop,
            mode=mode if mode >= 2 and not reasons else 0,
            source=f"gpsd:{device}" if isinstance(device, str) else "gpsd",
            received_s=now_s,
            reason="; ".join(reasons),
        )


class GpsdSource(StreamSource):
    """A running gpsd, read through its JSON protocol (module docstring).

    Parameters
    ----------
    host, port
        Where gpsd listens (default 127.0.0.1:2947).
    device
        Watch only this device (gpsd's path); ``None``: every device.
    confidence, max_line_bytes
        See :class:`GpsdDecoder`.
    connect_timeout_s
        How long a connection attempt may take [s].
    reconnect_s, history, **rules
        See :class:`~rfbump.backends.gnss.StreamSource`.

    The first open fails with :class:`~rfbump.errors.GnssError` if gpsd
    cannot be reached; a connection lost later is reopened every
    ``reconnect_s``.
    """

    name = "gpsd"

    def __init__(
        self,
        *,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        device: str | None = None,
        confidence: float = 0.95,
        max_line_bytes: int = 65536,
        connect_timeout_s: float = 2.0,
        **options: Any,
    ) -> None:
        super().__init__(
            GpsdDecoder(device=device, confidence=confidence, max_line_bytes=max_line_bytes),
            **options,
        )
        if not (isinstance(host, str) and host):
            raise ParameterError("gnss.host", host, "a host name or address")
        if isinstance(port, bool) or not (isinstance(port, int) and 1 <= port <= 65535):
            raise ParameterError("gnss.port", port, "an integer in [1, 65535]")
        if not (isinstance(connect_timeout_s, int | float) and 0.01 <= connect_timeout_s <= 60):
            raise ParameterError("gnss.connect_timeout_s", connect_timeout_s, "[0.01, 60] s")
        self.host = host
        self.port = port
        self.connect_timeout_s = float(connect_timeout_s)
        self.decoder: GpsdDecoder
        watch: dict[str, Any] = {"enable": True, "json": True}
        if device is not None:
            watch["device"] = device
        self.watch = "?WATCH=" + json.dumps(watch, separators=(",", ":")) + "\n"
        if len(self.watch) > 81:  # gpsd reads request lines of at most 80 characters
            raise ParameterError("gnss.device", device, "a path short enough for gpsd's 80 columns")
        self._sock: socket.socket | None = None

    @property
    def last_gpsd_error(self) -> str:
        """The message of gpsd's last ERROR report (``""``: none)."""
        return self.decoder.last_error

    def _connect(self) -> None:
        try:
            sock = socket.create_connection((self.host, self.port), timeout=self.connect_timeout_s)
        except OSError as exc:
            raise GnssError(f"gpsd at {self.host}:{self.port}: cannot connect: {exc}") from exc
        try:
            sock.settimeout(0.2)
            sock.sendall(self.watch.encode("ascii"))
        except OSError as exc:
            sock.close()
            raise GnssError(f"gpsd at {self.host}:{self.port}: WATCH failed: {exc}") from exc
        self._sock = sock

    def _interrupt(self) -> None:
        sock = self._sock
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)  # recv() returns at once

    def _disconnect(self) -> None:
        sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()

    def _read_chunk(self) -> bytes | None:
        sock = self._sock
        if sock is None:
            return None
        try:
            data = sock.recv(65536)
        except TimeoutError:
            return b""
        return data or None  # b"": gpsd closed the connection
