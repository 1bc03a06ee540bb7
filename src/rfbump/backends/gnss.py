r"""GNSS input of the IVU: one interface for every receiver it may read.

Shaped like python-can's ``BusABC`` and :mod:`rfbump.backends.radio`: the
public method :meth:`GnssSource.read` lives in the base class and applies the
usability rules once (:func:`apply_rules`); a backend fills in the private
hook :meth:`GnssSource._latest`. Backends load lazily by name
(:func:`open_gnss`), so a missing optional dependency (pynmea2, pyserial)
fails only when that backend is chosen, with
:class:`~rfbump.errors.BackendUnavailableError`.

Backends
--------
``gpsd``
    :class:`rfbump.backends.gnss_gpsd.GpsdSource`: a running ``gpsd``
    (TCP, default 127.0.0.1:2947) through its JSON protocol; no client
    library needed.
``nmea``
    :class:`rfbump.backends.gnss_nmea.NmeaSource`: an NMEA 0183 receiver on
    a serial port (any pyserial URL), parsed with pynmea2 (the ``gnss`` extra).
``replay``
    :class:`ReplaySource`: fixes from a list or an iterator (tests, the HIL
    rig), each due once the reader's clock reaches its stamp.
``fixed``
    :class:`FixedSource`: a receiver standing still at a known point (a bench).

Clocks
------
A stream backend stamps every fix with ``received_s``, its ``clock`` [s]
(default :func:`time.monotonic`) when the report arrived; :meth:`GnssSource.read`
takes ``now_s`` on that same clock (default: the source's clock) and judges
a fix's age from it, never from the receiver's UTC time (``time_s``), which
may be off, rolled over or absent. A replay fix without ``received_s`` is
judged by its ``time_s``.

Usability rules (:class:`GnssRules`, applied by :func:`apply_rules`)
--------------------------------------------------------------------
A fix comes back with ``valid=False`` and the reasons in ``reason`` (never
as an exception) when the receiver says it has none (``valid`` False or
``mode`` < 2), has no position, states an HDOP above ``max_hdop`` (default
5) or an accuracy above ``max_sigma_m`` (default 10 m) or none at all, or is
older than ``max_age_s`` (default 2 s). Its course becomes NaN below
``min_course_speed_mps`` (default 1 m/s), where course over ground is noise.
The next good fix is valid again: the rules keep no state.

Accuracy
--------
``sigma_m`` is the one-sigma horizontal position error [m] along any one
direction (e.g. along the road). A backend takes it from what the receiver
states (gpsd's ``eph``/``epx``/``epy``, converted from gpsd's 95 %
confidence, see :mod:`rfbump.backends.gnss_gpsd`), else from the HDOP:

.. math:: \sigma = \mathrm{HDOP} \cdot \mathrm{UERE}

with :data:`UERE_M` = 5 m, the one-sigma user-equivalent range error of a
single-frequency code receiver (textbook error budgets put it at 4-7 m).
:math:`\mathrm{HDOP}\cdot\mathrm{UERE}` is the radial (2-D RMS) error, so
it overstates the per-direction sigma by up to :math:`\sqrt 2`: on the
safe side.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import math
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

from rfbump.backends.registry import load_backend
from rfbump.errors import GnssError, ParameterError

UERE_M = 5.0
"""One-sigma user-equivalent range error [m] that turns an HDOP into ``sigma_m``."""

Clock = Callable[[], float]


@dataclass(frozen=True)
class GnssFix:
    """One position report of a GNSS receiver, as the IVU reads it.

    Attributes
    ----------
    time_s
        The fix's time [s]: the receiver's UTC time as Unix seconds, or the
        local clock (the source's ``clock``) when the receiver gave none.
    lat_deg, lon_deg
        WGS84 latitude and longitude [deg]; NaN without a position.
    sigma_m
        Stated one-sigma horizontal accuracy [m] (module docstring); NaN: none.
    course_deg
        True course over ground [deg, 0..360); NaN if unknown or too slow.
    speed_mps
        Speed over ground [m/s]; NaN if unknown.
    valid
        Whether the fix is usable: the receiver's word, then the usability
        rules of :meth:`GnssSource.read`.
    hdop
        Horizontal dilution of precision [-]; NaN if unknown.
    mode
        0 no fix, 2 a 2-D fix, 3 a 3-D fix.
    source
        Which backend and device gave it, e.g. ``"nmea:/dev/ttyUSB0"``.
    received_s
        When the report arrived, on the source's clock [s]; NaN: unknown
        (a replay fix), when ``time_s`` stands in for it.
    reason
        Why ``valid`` is False (``"; "``-separated), ``""`` when it is True.
    """

    time_s: float
    lat_deg: float
    lon_deg: float
    sigma_m: float
    course_deg: float
    speed_mps: float
    valid: bool
    hdop: float
    mode: int
    source: str
    received_s: float = math.nan
    reason: str = ""

    def __post_init__(self) -> None:
        def bad(name: str, allowed: str) -> ParameterError:
            return ParameterError(f"GnssFix.{name}", getattr(self, name), allowed)

        if not math.isfinite(self.time_s):
            raise bad("time_s", "a finite time")
        if not (math.isnan(self.lat_deg) or -90.0 <= self.lat_deg <= 90.0):
            raise bad("lat_deg", "[-90, 90] or NaN")
        if not (math.isnan(self.lon_deg) or -180.0 <= self.lon_deg <= 180.0):
            raise bad("lon_deg", "[-180, 180] or NaN")
        for name in ("sigma_m", "speed_mps", "hdop"):
            v = getattr(self, name)
            if not (math.isnan(v) or 0.0 <= v < math.inf):
                raise bad(name, "finite and >= 0, or NaN")
        if not (math.isnan(self.course_deg) or 0.0 <= self.course_deg < 360.0):
            raise bad("course_deg", "[0, 360) or NaN")
        if self.mode not in (0, 2, 3):
            raise bad("mode", "0 (no fix), 2 (2-D) or 3 (3-D)")
        if math.isinf(self.received_s):
            raise bad("received_s", "finite or NaN")

    @property
    def stamp_s(self) -> float:
        """The time its age is judged from: ``received_s``, else ``time_s`` [s]."""
        return self.time_s if math.isnan(self.received_s) else self.received_s


def _in(name: str, value: float, lo: float, hi: float, unit: str = "") -> None:
    if not (isinstance(value, int | float) and lo <= value <= hi):
        raise ParameterError(f"gnss.{name}", value, f"[{lo:g}, {hi:g}]{' ' + unit if unit else ''}")


@dataclass(frozen=True)
class GnssRules:
    """When a fix is usable (module docstring); every field checked on construction.

    Attributes
    ----------
    max_hdop
        Largest usable HDOP [-] (an unknown HDOP is not held against a fix).
    max_sigma_m
        Largest usable stated accuracy [m]; a fix stating none is not usable.
    max_age_s
        Oldest usable fix [s] by its arrival (``received_s``).
    min_course_speed_mps
        Below this speed [m/s] the course is given as NaN.
    """

    max_hdop: float = 5.0
    max_sigma_m: float = 10.0
    max_age_s: float = 2.0
    min_course_speed_mps: float = 1.0

    def __post_init__(self) -> None:
        _in("max_hdop", self.max_hdop, 0.1, 100.0)
        _in("max_sigma_m", self.max_sigma_m, 0.01, 10_000.0, "m")
        _in("max_age_s", self.max_age_s, 0.01, 3600.0, "s")
        _in("min_course_speed_mps", self.min_course_speed_mps, 0.0, 100.0, "m/s")


def apply_rules(fix: GnssFix, now_s: float, rules: GnssRules) -> GnssFix:
    """The fix as the IVU may use it at ``now_s`` [s, the source's clock].

    Returns a copy with ``valid`` and ``reason`` set by the rules of
    :class:`GnssRules` (the receiver's own ``reason`` is kept first) and the
    course blanked below ``rules.min_course_speed_mps``. Pure; keeps no state.
    """
    reasons = [fix.reason] if fix.reason else []
    if not fix.valid and not reasons:
        reasons.append("receiver reports no valid fix")
    if fix.mode < 2:
        reasons.append("no fix (mode 0)")
    if math.isnan(fix.lat_deg) or math.isnan(fix.lon_deg):
        reasons.append("no position")
    if fix.hdop > rules.max_hdop:
        reasons.append(f"HDOP {fix.hdop:.1f} > {rules.max_hdop:g}")
    if math.isnan(fix.sigma_m):
        reasons.append("no stated accuracy")
    elif fix.sigma_m > rules.max_sigma_m:
        reasons.append(f"sigma {fix.sigma_m:.1f} m > {rules.max_sigma_m:g} m")
    age = now_s - fix.stamp_s
    if age > rules.max_age_s:
        reasons.append(f"stale: {age:.2f} s old > {rules.max_age_s:g} s")
    elif age < -rules.max_age_s:
        reasons.append(f"stamped {-age:.2f} s after now_s: is now_s on the source's clock?")
    # An unknown speed (NaN) leaves the course as the receiver gave it.
    course = math.nan if fix.speed_mps < rules.min_course_speed_mps else fix.course_deg
    return dataclasses.replace(fix, valid=not reasons, reason="; ".join(reasons), course_deg=course)


class GnssSource(ABC):
    """Base class of every GNSS backend.

    Parameters
    ----------
    max_hdop, max_sigma_m, max_age_s, min_course_speed_mps
        The usability rules (:class:`GnssRules`, defaults there).
    clock
        The clock [s] that stamps arrivals and that ``read()`` defaults to.

    Subclasses implement :meth:`_latest` (and :meth:`_open`/:meth:`_close`
    if they hold resources). Use as ``with open_gnss(...) as gnss:`` or call
    :meth:`open` and :meth:`close`.
    """

    name = "gnss"

    def __init__(
        self,
        *,
        max_hdop: float = 5.0,
        max_sigma_m: float = 10.0,
        max_age_s: float = 2.0,
        min_course_speed_mps: float = 1.0,
        clock: Clock = time.monotonic,
    ) -> None:
        self.rules = GnssRules(max_hdop, max_sigma_m, max_age_s, min_course_speed_mps)
        if not callable(clock):
            raise ParameterError("gnss.clock", clock, "a callable returning seconds")
        self.clock = clock
        self._state = "new"

    # -- public API (do not override) ------------------------------------------------
    def open(self) -> GnssSource:
        """Connect (idempotent); returns ``self``.

        Raises
        ------
        GnssError
            If the receiver or daemon cannot be reached now, or the source
            was closed (a source is opened once).
        """
        if self._state == "closed":
            raise GnssError(f"{self.name}: open after close (make a new source)")
        if self._state == "new":
            self._open()
            self._state = "open"
        return self

    def read(self, now_s: float | None = None) -> GnssFix | None:
        """The latest fix as usable at ``now_s``, or ``None`` if none has come yet.

        Never blocks and never raises on what the receiver sent: an unusable
        fix comes back with ``valid=False`` and its ``reason``.

        Parameters
        ----------
        now_s
            The time to judge the fix's age at [s, the source's ``clock``];
            default: the clock now.

        Raises
        ------
        GnssError
            If the source is not open.
        """
        if self._state != "open":
            raise GnssError(f"{self.name}: read on a {self._state} source (open it first)")
        now = self.clock() if now_s is None else now_s
        fix = self._latest(now)
        return None if fix is None else apply_rules(fix, now, self.rules)

    def counters(self) -> dict[str, int]:
        """What the source has received and discarded (names in each backend's docstring)."""
        return {}

    def close(self) -> None:
        """Release the backend's resources (idempotent)."""
        if self._state != "closed":
            was_open = self._state == "open"
            self._state = "closed"
            if was_open:
                self._close()

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has been called."""
        return self._state == "closed"

    def __enter__(self) -> GnssSource:
        return self.open()

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -- hooks for backends ------------------------------------------------------------
    @abstractmethod
    def _latest(self, now_s: float) -> GnssFix | None:
        """The receiver's latest fix as it stated it (``None``: none yet); must not block."""

    def _open(self) -> None:  # noqa: B027 - optional hook
        """Acquire resources; raise :class:`GnssError` if the receiver cannot be reached."""

    def _close(self) -> None:  # noqa: B027 - optional hook
        """Release resources."""


# --- line-oriented streams (gpsd's JSON, NMEA) ---------------------------------------


class LineSplitter:
    """Cut a byte stream into lines at CR or LF, holding a partial line until its end.

    A line longer than ``max_line_bytes`` is dropped whole (counted in
    ``too_long``), the bytes up to its end included, so that a stream
    without line ends never grows the buffer.
    """

    def __init__(self, max_line_bytes: int) -> None:
        self.max_line_bytes = max_line_bytes
        self.too_long = 0
        self._buf = bytearray()
        self._dropping = False

    def reset(self) -> None:
        """Forget a partial line (after a reconnect)."""
        self._buf.clear()
        self._dropping = False

    def feed(self, data: bytes) -> list[bytes]:
        """Append bytes; return every complete, non-empty line (without its end)."""
        out: list[bytes] = []
        start = 0
        n = len(data)
        while start < n:
            ends = [i for i in (data.find(b"\n", start), data.find(b"\r", start)) if i >= 0]
            end = min(ends) if ends else n
            self._buf += data[start:end]
            if len(self._buf) > self.max_line_bytes:
                if not self._dropping:
                    self.too_long += 1
                self._dropping = True
                self._buf.clear()
            if end == n:
                break
            if not self._dropping and self._buf:
                out.append(bytes(self._buf))
            self._buf.clear()
            self._dropping = False
            start = end + 1
        return out


class LineDecoder(ABC):
    """Bytes in, fixes out: the decoder of a line-oriented stream (gpsd's JSON, NMEA).

    The base cuts the stream into lines (:class:`LineSplitter`) and counts
    them (``lines``, ``too_long``); a decoder names its other counters in
    ``COUNTERS`` and decodes one line in :meth:`_decode`.

    Parameters
    ----------
    max_line_bytes
        Longest line kept [bytes], in the decoder's ``LINE_BYTES`` range.
    """

    COUNTERS: tuple[str, ...] = ()
    LINE_BYTES: tuple[int, int] = (16, 1 << 24)

    def __init__(self, max_line_bytes: int) -> None:
        lo, hi = self.LINE_BYTES
        if not (isinstance(max_line_bytes, int) and lo <= max_line_bytes <= hi):
            raise ParameterError(
                "gnss.max_line_bytes", max_line_bytes, f"an integer in [{lo}, {hi}]"
            )
        self._lines = LineSplitter(max_line_bytes)
        self._counts = dict.fromkeys(("lines", *self.COUNTERS), 0)

    def counters(self) -> dict[str, int]:
        """``lines`` read, ``too_long`` dropped, and the decoder's ``COUNTERS``."""
        return {**self._counts, "too_long": self._lines.too_long}

    def reset(self) -> None:
        """Forget a partial line and any state of the stream (it was lost)."""
        self._lines.reset()
        self._reset()

    def feed(self, data: bytes, now_s: float) -> list[GnssFix]:
        """Decode received bytes (arrived at ``now_s``); the fixes they give, in order."""
        before = self._lines.too_long
        lines = self._lines.feed(data)
        self._counts["lines"] += self._lines.too_long - before
        fixes = [self.feed_line(line, now_s) for line in lines]
        return [f for f in fixes if f is not None]

    def feed_line(self, line: bytes, now_s: float) -> GnssFix | None:
        """Decode one line (without its end); the fix it gives, if any."""
        self._counts["lines"] += 1
        return self._decode(line, now_s)

    @abstractmethod
    def _decode(self, line: bytes, now_s: float) -> GnssFix | None:
        """One line's fix, or ``None``; count what it was in ``self._counts``."""

    def _reset(self) -> None:  # noqa: B027 - optional hook
        """Forget the stream's state beyond the partial line."""


class StreamSource(GnssSource):
    """A backend fed by a background thread reading a byte stream (a socket, a port).

    The thread connects, reads, feeds the bytes to the backend's
    :class:`LineDecoder` and publishes the fixes it returns; when the
    stream is lost it reconnects every ``reconnect_s`` seconds.
    :meth:`read` only takes a lock, which the thread holds while it decodes
    one chunk (about 0.1 ms an NMEA epoch of four sentences, measured on
    the development machine).

    Parameters
    ----------
    decoder
        What turns the stream's bytes into fixes.
    reconnect_s
        Time between attempts to reconnect a lost stream [s].
    history
        How many of the latest fixes (as received, before the rules) to keep
        for :meth:`history` (0: none); for logs and tests.
    **rules
        :class:`GnssSource`'s parameters.

    Counters (:meth:`counters`): ``fixes`` published, ``connects``,
    ``disconnects``, ``internal_errors`` (a bug in a decoder: counted, the
    thread goes on), plus the decoder's.
    """

    def __init__(
        self, decoder: LineDecoder, *, reconnect_s: float = 1.0, history: int = 0, **rules: Any
    ) -> None:
        super().__init__(**rules)
        self.decoder = decoder
        _in("reconnect_s", reconnect_s, 0.01, 3600.0, "s")
        if not (isinstance(history, int) and 0 <= history <= 1_000_000):
            raise ParameterError("gnss.history", history, "an integer in [0, 1000000]")
        self.reconnect_s = reconnect_s
        self.last_error = ""
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._fix: GnssFix | None = None
        self._history: collections.deque[GnssFix] = collections.deque(maxlen=history or 1)
        self._keep = history
        self._counts = {"fixes": 0, "connects": 0, "disconnects": 0, "internal_errors": 0}
        self._connected = False

    @property
    def connected(self) -> bool:
        """Whether the stream is up right now."""
        return self._connected

    def history(self) -> list[GnssFix]:
        """The latest ``history`` fixes as received, oldest first."""
        with self._lock:
            return list(self._history) if self._keep else []

    def counters(self) -> dict[str, int]:
        with self._lock:
            return {**self._counts, **self.decoder.counters()}

    def _latest(self, now_s: float) -> GnssFix | None:
        with self._lock:
            return self._fix

    def _open(self) -> None:
        try:
            self._connect()  # the first connection fails loudly: a wrong port, no daemon
        except OSError as exc:
            raise GnssError(f"{self.name}: cannot connect: {exc}") from exc
        self._connected = True
        self._counts["connects"] += 1
        self._thread = threading.Thread(target=self._run, name=f"gnss-{self.name}", daemon=True)
        self._thread.start()

    def _close(self) -> None:
        # The thread notices within one read timeout (at once if _interrupt wakes it);
        # then the stream is closed here.
        self._stop.set()
        self._interrupt()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        with contextlib.suppress(OSError):
            self._disconnect()
        self._connected = False

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self._connected:
                if self._stop.wait(self.reconnect_s):
                    break
                try:
                    self._connect()
                except (OSError, GnssError) as exc:
                    self.last_error = f"reconnect failed: {exc}"
                    continue
                self._connected = True
                with self._lock:
                    self._counts["connects"] += 1
            try:
                data = self._read_chunk()
            except OSError as exc:
                data, self.last_error = None, f"stream lost: {exc}"
            if data is None:
                if self._stop.is_set():
                    break  # woken by close()
                self._lost()
                continue
            if not data:
                continue
            now = self.clock()
            with self._lock:
                try:
                    fixes = self.decoder.feed(data, now)
                except Exception as exc:  # a decoder bug must not stop the receiver
                    self._counts["internal_errors"] += 1
                    self.last_error = f"decoder error: {type(exc).__name__}: {exc}"
                    continue
                if fixes:
                    self._fix = fixes[-1]
                    self._counts["fixes"] += len(fixes)
                    if self._keep:
                        self._history.extend(fixes)

    def _lost(self) -> None:
        self._connected = False
        with contextlib.suppress(OSError):
            self._disconnect()
        with self._lock:
            self._counts["disconnects"] += 1
            self.decoder.reset()

    # -- hooks for stream backends -----------------------------------------------------
    @abstractmethod
    def _connect(self) -> None:
        """Open the stream; raise :class:`GnssError` or :class:`OSError` on failure."""

    @abstractmethod
    def _disconnect(self) -> None:
        """Close the stream (idempotent; may be called from another thread to unblock)."""

    def _interrupt(self) -> None:
        """Wake a read under way (close() is waiting for the thread); by default none."""

    @abstractmethod
    def _read_chunk(self) -> bytes | None:
        """Bytes read within a short timeout: ``b""`` none yet, ``None`` the stream ended."""


# --- replay and fixed sources ---------------------------------------------------------


class ReplaySource(GnssSource):
    """Fixes from a list or an iterator (tests, the HIL rig), each due at its stamp.

    A fix becomes the latest once ``now_s`` reaches its ``received_s`` (or,
    without one, its ``time_s``), so stamp fixes on the clock ``read`` is
    given. The iterator is consumed lazily, in order; :meth:`push` adds
    fixes from another thread (they follow what is queued).

    Parameters
    ----------
    fixes
        The fixes, in stamp order.
    **rules
        :class:`GnssSource`'s parameters.
    """

    name = "replay"

    def __init__(self, fixes: Iterable[GnssFix] = (), **rules: Any) -> None:
        super().__init__(**rules)
        self._iter: Iterator[GnssFix] | None = iter(fixes)
        self._queue: collections.deque[GnssFix] = collections.deque()
        self._next: GnssFix | None = None
        self._fix: GnssFix | None = None
        self._lock = threading.Lock()
        self.replayed = 0

    def push(self, fix: GnssFix) -> None:
        """Queue one more fix (thread-safe)."""
        if not isinstance(fix, GnssFix):
            raise ParameterError("fix", fix, "a GnssFix")
        with self._lock:
            self._queue.append(fix)

    def counters(self) -> dict[str, int]:
        return {"fixes": self.replayed}

    def _peek(self) -> GnssFix | None:
        if self._next is None:
            if self._iter is not None:
                self._next = next(self._iter, None)
                if self._next is None:
                    self._iter = None
            if self._next is None and self._queue:
                self._next = self._queue.popleft()
        return self._next

    def _latest(self, now_s: float) -> GnssFix | None:
        with self._lock:
            while (nxt := self._peek()) is not None:
                if not isinstance(nxt, GnssFix):
                    self._next = None
                    raise GnssError(f"replay: got {type(nxt).__name__}, expected GnssFix")
                if nxt.stamp_s > now_s:
                    break
                self._fix, self._next = nxt, None
                self.replayed += 1
            return self._fix


class FixedSource(GnssSource):
    """A receiver standing still at a known point (a bench): the same fix, always fresh.

    Parameters
    ----------
    lat_deg, lon_deg
        Where it stands (WGS84) [deg].
    sigma_m
        The accuracy it states [m].
    hdop
        The HDOP it states [-] (NaN: none).
    mode
        3 (3-D) or 2 (2-D).
    **rules
        :class:`GnssSource`'s parameters.
    """

    name = "fixed"

    def __init__(
        self,
        lat_deg: float,
        lon_deg: float,
        *,
        sigma_m: float = 2.0,
        hdop: float = math.nan,
        mode: int = 3,
        **rules: Any,
    ) -> None:
        super().__init__(**rules)
        self._fix = GnssFix(
            0.0, lat_deg, lon_deg, sigma_m, math.nan, 0.0, True, hdop, mode, "fixed"
        )

    def _latest(self, now_s: float) -> GnssFix | None:
        return dataclasses.replace(self._fix, time_s=now_s, received_s=now_s)


# --- registry ---------------------------------------------------------------------------

BACKENDS: dict[str, tuple[str, str, str]] = {
    "gpsd": ("rfbump.backends.gnss_gpsd", "GpsdSource", ""),
    "nmea": ("rfbump.backends.gnss_nmea", "NmeaSource", "gnss"),
    "replay": ("rfbump.backends.gnss", "ReplaySource", ""),
    "fixed": ("rfbump.backends.gnss", "FixedSource", ""),
}
"""Backend name -> (module, class, extra that installs its dependencies), imported when chosen."""


def gnss_class(name: str) -> type[GnssSource]:
    """The backend class registered under ``name`` (imported lazily).

    Raises
    ------
    BackendNotFoundError
        No backend has that name.
    BackendUnavailableError
        Its optional dependency is not installed (the message names the extra).
    """
    cls: type[GnssSource] = load_backend("GNSS", BACKENDS, name)
    return cls


def open_gnss(name: str, **options: Any) -> GnssSource:
    """Open the GNSS backend ``name`` with its options; returns it open.

    Examples: ``open_gnss("gpsd")``, ``open_gnss("gpsd", host="127.0.0.1",
    port=2947, max_hdop=3.0)``, ``open_gnss("nmea", port="/dev/ttyUSB0",
    baudrate=9600)``, ``open_gnss("replay", fixes=[...])``.

    Raises
    ------
    BackendNotFoundError, BackendUnavailableError
        See :func:`gnss_class`.
    ParameterError
        An option outside its range (named ``gnss.<option>``).
    GnssError
        An unknown option, or the receiver cannot be reached.
    """
    cls = gnss_class(name)
    try:
        source = cls(**options)
    except TypeError as exc:
        raise GnssError(f"GNSS backend {name!r}: bad options: {exc}") from exc
    return source.open()
