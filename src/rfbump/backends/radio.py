"""Radio backends: one interface for every way a beacon frame travels.

Shaped like python-can's ``BusABC``: the public methods (:meth:`RadioBus.send`,
:meth:`RadioBus.recv`, iteration, context manager) live in the base class and
do the checks once; a backend fills in the private hooks :meth:`_send_raw` and
:meth:`_recv_raw`. Backends are loaded lazily by name (:func:`open_radio`), so
a missing optional dependency (pyserial) fails only when that backend is
chosen, with :class:`~rfbump.errors.BackendUnavailableError`.

Every received frame comes with the receiver's RSSI, the way a real
transceiver module reports it. Between software processes (UDP) and over the
serial link, the RSSI travels in a small envelope in front of the frame::

    byte   0    1    2        3..4          5 ...
         +----+----+------+-------------+----------------+
         | 'R'| 'E'| ver=1| rssi_cdbm   | frame bytes    |
         +----+----+------+-------------+----------------+
                           int16 big-endian, RSSI in 0.01 dBm
                           (-32768 = unknown: the sender is an RSU)

Backends
--------
``udp``
    :class:`rfbump.backends.udp_radio.UdpRadio`: unicast, broadcast or
    multicast on an interface and port.
``serial``
    :class:`rfbump.backends.serial_radio.SerialRadio`: a transceiver module
    on a serial port, length-prefixed and CRC-checked framing.
"""

from __future__ import annotations

import math
import struct
import time
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass
from types import TracebackType
from typing import Any

from rfbump.backends.registry import load_backend
from rfbump.errors import RadioError

MAX_FRAME_BYTES = 1024
"""Largest frame any backend carries (a certificate frame is ~200 bytes)."""

ENVELOPE_MAGIC = b"RE"  # "radio envelope" (frames themselves start with "RB")
ENVELOPE_VERSION = 1
_ENVELOPE = struct.Struct(">2sBh")
ENVELOPE_BYTES = _ENVELOPE.size
_RSSI_UNKNOWN = -32768


@dataclass(frozen=True)
class RadioMessage:
    """One received frame.

    Attributes
    ----------
    data
        The frame's bytes (what the protocol codec decodes).
    rssi_dbm
        Received signal strength [dBm], ``nan`` when unknown.
    timestamp_s
        Reception time [s, Unix epoch] on the receiver's clock.
    """

    data: bytes
    rssi_dbm: float
    timestamp_s: float


def pack_envelope(frame: bytes, rssi_dbm: float = math.nan) -> bytes:
    """Put a frame and its RSSI into the envelope drawn in the module docstring."""
    if math.isnan(rssi_dbm):
        raw = _RSSI_UNKNOWN
    else:
        raw = max(-32767, min(32767, round(rssi_dbm * 100.0)))
    return _ENVELOPE.pack(ENVELOPE_MAGIC, ENVELOPE_VERSION, raw) + frame


def unpack_envelope(data: bytes) -> tuple[bytes, float]:
    """Split an envelope into ``(frame, rssi_dbm)``; raise :class:`RadioError` if malformed."""
    if len(data) < ENVELOPE_BYTES:
        raise RadioError(f"radio envelope truncated: {len(data)} bytes < {ENVELOPE_BYTES}")
    magic, version, raw = _ENVELOPE.unpack_from(data)
    if magic != ENVELOPE_MAGIC:
        raise RadioError(f"radio envelope: bad magic {magic!r}")
    if version != ENVELOPE_VERSION:
        raise RadioError(f"radio envelope: unsupported version {version}")
    rssi = math.nan if raw == _RSSI_UNKNOWN else raw / 100.0
    return data[ENVELOPE_BYTES:], rssi


class RadioBus(ABC):
    """Base class of every radio backend.

    Subclasses implement :meth:`_send_raw` and :meth:`_recv_raw` (and
    :meth:`_close` if they hold resources). Counters ``sent``, ``received``
    and ``dropped`` (malformed input discarded) are kept here.
    """

    name = "radio"

    def __init__(self) -> None:
        self.sent = 0
        self.received = 0
        self.dropped = 0
        self._closed = False

    # -- public API (do not override) ------------------------------------------------
    def send(self, frame: bytes, rssi_dbm: float = math.nan) -> None:
        """Transmit one frame (with an RSSI annotation, used by relays such as the HIL rig).

        Raises
        ------
        RadioError
            If the bus is closed, the frame is empty or too long, or the
            backend fails to transmit.
        """
        if self._closed:
            raise RadioError(f"{self.name}: send on a closed radio")
        if not isinstance(frame, bytes | bytearray | memoryview):
            raise TypeError("frame must be bytes")
        frame = bytes(frame)
        if not 0 < len(frame) <= MAX_FRAME_BYTES:
            raise RadioError(
                f"{self.name}: frame of {len(frame)} bytes (allowed 1..{MAX_FRAME_BYTES})"
            )
        self._send_raw(frame, rssi_dbm)
        self.sent += 1

    def recv(self, timeout_s: float | None = None) -> RadioMessage | None:
        """Wait up to ``timeout_s`` seconds (``None``: forever) for one frame.

        Malformed input (bad envelope, bad serial frame) is counted in
        ``dropped`` and skipped, never raised: a receiver must survive junk.
        Returns ``None`` on timeout.
        """
        if self._closed:
            raise RadioError(f"{self.name}: recv on a closed radio")
        deadline = None if timeout_s is None else time.monotonic() + max(0.0, timeout_s)
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            msg = self._recv_raw(remaining)
            if msg is not None:
                self.received += 1
                return msg
            if deadline is not None and time.monotonic() >= deadline:
                return None

    def close(self) -> None:
        """Release the backend's resources (idempotent)."""
        if not self._closed:
            self._closed = True
            self._close()

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has been called."""
        return self._closed

    def __iter__(self) -> Iterator[RadioMessage]:
        while not self._closed:
            msg = self.recv(timeout_s=1.0)
            if msg is not None:
                yield msg

    def __enter__(self) -> RadioBus:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- hooks for backends ------------------------------------------------------------
    @abstractmethod
    def _send_raw(self, frame: bytes, rssi_dbm: float) -> None:
        """Transmit ``frame``; raise :class:`RadioError` on failure."""

    @abstractmethod
    def _recv_raw(self, timeout_s: float | None) -> RadioMessage | None:
        """Return one frame, or ``None`` when nothing valid arrived within ``timeout_s``.

        May return ``None`` early (e.g. after discarding junk); the base class
        loops until its deadline.
        """

    def _close(self) -> None:  # noqa: B027 - optional hook
        """Release resources."""


BACKENDS: dict[str, tuple[str, str, str]] = {
    "udp": ("rfbump.backends.udp_radio", "UdpRadio", "udp"),
    "serial": ("rfbump.backends.serial_radio", "SerialRadio", "serial"),
}
"""Backend name -> (module, class, extra), imported only when chosen."""


def radio_class(name: str) -> type[RadioBus]:
    """The backend class registered under ``name`` (imported lazily, :mod:`.registry`)."""
    cls: type[RadioBus] = load_backend("radio", BACKENDS, name)
    return cls


def open_radio(name: str, **options: Any) -> RadioBus:
    """Open the radio backend ``name`` with its options (``udp``: address, port, ...)."""
    cls = radio_class(name)
    try:
        return cls(**options)
    except TypeError as exc:
        raise RadioError(f"radio backend {name!r}: bad options: {exc}") from exc
