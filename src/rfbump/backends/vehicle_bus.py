"""The vehicle's own state as the IVU reads it: speed, odometer, heading.

A production IVU takes wheel speed and odometer from the vehicle's CAN bus
(the exact message is the vehicle maker's). The agents and the HIL rig use one
message of their own on the same bus as the limiter commands:

``RFB_VEHICLE_STATE`` (standard 11-bit ID 0x3B0, 8 bytes, big-endian; the limiter's
frames of ``rfbump_ivu.dbc`` use 0x3A0..0x3A2)::

    byte  0..1   speed_raw    u16   speed_kmh   = speed_raw / 100   (0 .. 655.35 km/h)
    byte  2..5   odo_raw      u32   odometer_m  = odo_raw / 10      (0 .. 429,496 km)
    byte  6..7   heading_raw  u16   heading_deg = heading_raw / 100 (0 .. 359.99; 0xFFFF unknown)

:class:`VehicleSource` gives the agent ``(speed_mps, odometer_m, heading_deg)``
per tick: ``can`` listens for the message above on a python-can bus, ``fixed``
drives a constant speed (a desk test without a vehicle).
"""

from __future__ import annotations

import struct
import threading
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

from rfbump.errors import BackendNotFoundError, BackendUnavailableError, ParameterError
from rfbump.units import kmh_to_mps, mps_to_kmh

VEHICLE_STATE_ID = 0x3B0
_FMT = struct.Struct(">HIH")
_UNKNOWN_HEADING = 0xFFFF


@dataclass(frozen=True)
class VehicleReading:
    """The vehicle's state at one instant (SI)."""

    speed_mps: float
    odometer_m: float
    heading_deg: float | None
    time_s: float


def encode_vehicle_state(speed_mps: float, odometer_m: float, heading_deg: float | None) -> bytes:
    """The 8 data bytes of ``RFB_VEHICLE_STATE`` (layout in the module docstring)."""
    speed_raw = max(0, min(0xFFFF, round(mps_to_kmh(speed_mps) * 100)))
    odo_raw = max(0, min(0xFFFFFFFF, round(odometer_m * 10)))
    heading_raw = (
        _UNKNOWN_HEADING if heading_deg is None else round((heading_deg % 360) * 100) % 36000
    )
    return _FMT.pack(speed_raw, odo_raw, heading_raw)


def decode_vehicle_state(data: bytes) -> tuple[float, float, float | None]:
    """``(speed_mps, odometer_m, heading_deg)`` from the message's data bytes."""
    if len(data) != _FMT.size:
        raise ParameterError("RFB_VEHICLE_STATE.dlc", len(data), "8 bytes")
    speed_raw, odo_raw, heading_raw = _FMT.unpack(bytes(data))
    heading = None if heading_raw == _UNKNOWN_HEADING else heading_raw / 100.0
    return kmh_to_mps(speed_raw / 100.0), odo_raw / 10.0, heading


class VehicleSource(ABC):
    """Where the IVU agent reads the vehicle's speed and odometer."""

    name = "vehicle"

    @abstractmethod
    def read(self, now_s: float) -> VehicleReading | None:
        """The latest reading (``None`` before the first one)."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release resources."""


class FixedSpeedVehicle(VehicleSource):
    """A vehicle at constant ``speed_kmh``; the odometer integrates it (desk tests)."""

    name = "fixed"

    def __init__(self, *, speed_kmh: float = 50.0, heading_deg: float | None = None) -> None:
        if not 0 <= speed_kmh <= 300:
            raise ParameterError("vehicle.speed_kmh", speed_kmh, "[0, 300]")
        self.speed_mps = kmh_to_mps(float(speed_kmh))
        self.heading_deg = heading_deg
        self._t0: float | None = None

    def read(self, now_s: float) -> VehicleReading:
        if self._t0 is None:
            self._t0 = now_s
        return VehicleReading(
            self.speed_mps, self.speed_mps * (now_s - self._t0), self.heading_deg, now_s
        )


class CanVehicle(VehicleSource):
    """``RFB_VEHICLE_STATE`` from a python-can bus, read on a background thread.

    Parameters
    ----------
    interface, channel
        python-can's interface and channel (default ``udp_multicast`` on
        239.74.163.2 with ``hop_limit = 0``: host only).
    max_age_s
        A reading older than this is treated as missing [s].
    options
        Further python-can bus arguments (``port``, ``bitrate``, ...).
    """

    name = "can"

    def __init__(
        self,
        *,
        interface: str = "udp_multicast",
        channel: str = "239.74.163.2",
        max_age_s: float = 1.0,
        **options: Any,
    ) -> None:
        try:
            import can
        except ImportError as exc:
            raise BackendUnavailableError(
                "vehicle source 'can' needs python-can: pip install 'rfbump[can]'"
            ) from exc
        if interface == "udp_multicast":
            options.setdefault("hop_limit", 0)
        self._bus = can.Bus(interface=interface, channel=channel, **options)
        self.max_age_s = max_age_s
        self._latest: VehicleReading | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._reader, daemon=True, name="vehicle-can")
        self._thread.start()

    def _reader(self) -> None:
        import can

        while not self._stop.is_set():
            try:
                msg = self._bus.recv(timeout=0.2)
            except (can.CanError, OSError):
                continue
            if msg is None or msg.arbitration_id != VEHICLE_STATE_ID or msg.is_extended_id:
                continue
            try:
                speed, odo, heading = decode_vehicle_state(bytes(msg.data))
            except ParameterError:
                continue
            with self._lock:
                self._latest = VehicleReading(speed, odo, heading, float(msg.timestamp))

    def read(self, now_s: float) -> VehicleReading | None:
        with self._lock:
            r = self._latest
        if r is None or now_s - r.time_s > self.max_age_s:
            return None
        return r

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._bus.shutdown()


VEHICLE_SOURCES: dict[str, type[VehicleSource]] = {"fixed": FixedSpeedVehicle, "can": CanVehicle}


def open_vehicle(name: str, **options: Any) -> VehicleSource:
    """Open the vehicle source ``name`` (``can`` or ``fixed``)."""
    try:
        cls = VEHICLE_SOURCES[name]
    except KeyError:
        raise BackendNotFoundError(
            f"no vehicle source {name!r}; available: {', '.join(VEHICLE_SOURCES)}"
        ) from None
    return cls(**options)


__all__ = [
    "VEHICLE_STATE_ID",
    "CanVehicle",
    "FixedSpeedVehicle",
    "VehicleReading",
    "VehicleSource",
    "decode_vehicle_state",
    "encode_vehicle_state",
    "open_vehicle",
]
