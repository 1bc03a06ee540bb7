"""The ``can`` limiter backend: the IVU's limiter frames on a CAN bus.

Frames are described by ``rfbump_ivu.dbc`` beside this module (cantools
encodes and decodes them; python-can carries them on any interface:
``virtual`` by default, ``socketcan``, ``pcan``, ... by name).

Frame layout (little-endian bit numbering as in the DBC, 8 bytes each)::

    IVU_SpeedLimitCmd  0x3A0  IVU -> LIMITER
      byte 0-1  SpeedLimit   u16  0.01 km/h
      byte 2    bit 0 LimitActive, bit 1 Fallback, bits 4-7 IvuState
      byte 3    MaxDecel     u8   0.05 m/s^2
      byte 6    bits 0-3 Counter (mod 16)
      byte 7    CRC
    LIM_Status         0x3A1  LIMITER -> IVU
      byte 0-1  ActualLimit  u16  0.01 km/h
      byte 2    bit 0 Engaged, bit 1 BrakeActuator, bits 4-7 Fault
      byte 6    bits 0-3 Counter
      byte 7    CRC
    IVU_Heartbeat      0x3A2  IVU -> LIMITER
      byte 0    Counter (mod 256)
      byte 1    bits 0-3 IvuState
      byte 2-5  Uptime       u32  1 ms
      byte 7    CRC

CRC: CRC-8 SAE J1850 (poly 0x1D, init 0xFF, final XOR 0xFF) over the frame
id's low byte followed by bytes 0-6, so a frame with a valid CRC under the
wrong id is rejected too. A counter must be exactly one more (mod 16, or 256
for the heartbeat) than the previous frame's, as the DBC says: a repeated
value is a stale or stuck sender, any other step a lost or replayed frame
(a frame two counts old is a step of 14 mod 16). Such a frame is refused and
flags the ``counter`` fault; the receiver then follows the sender from that
value, so one lost frame costs the frame after it too and nothing more, and a
replayed old frame costs the two genuine frames around it, never acceptance
of the old one.

:class:`LimiterEcu` is the other end: a limiter ECU on the same bus built on
:class:`~rfbump.ivu.limiter.SimLimiter` (for tests and hardware-in-the-loop);
it answers each command with a status frame and releases the limit when
commands and heartbeats stop.
"""

from __future__ import annotations

import math
import pathlib
from typing import Any

from rfbump.errors import BackendError, BackendUnavailableError
from rfbump.ivu.limiter import LimiterStatus, SimLimiter, SpeedLimiter
from rfbump.units import kmh_to_mps, mps_to_kmh

try:
    import can
    import cantools
except ModuleNotFoundError as exc:  # pragma: no cover - exercised without the extra
    raise BackendUnavailableError(
        f"the can limiter backend needs {exc.name!r}: pip install 'rfbump[can]'"
    ) from None

DBC_PATH = pathlib.Path(__file__).with_name("rfbump_ivu.dbc")
CMD_ID = 0x3A0
STATUS_ID = 0x3A1
HEARTBEAT_ID = 0x3A2
FAULTS = {0: None, 1: "crc", 2: "counter", 3: "timeout", 4: "actuator"}
FAULT_CODES = {v: k for k, v in FAULTS.items() if v is not None}


def crc8_sae_j1850(data: bytes) -> int:
    """CRC-8 SAE J1850: poly 0x1D, init 0xFF, no reflection, final XOR 0xFF.

    Check value: ``crc8_sae_j1850(b"123456789") == 0x4B``.
    """
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def _frame_crc(frame_id: int, data: bytes) -> int:
    return crc8_sae_j1850(bytes([frame_id & 0xFF]) + bytes(data[:7]))


class _Codec:
    """Encode/decode the DBC's frames with counter and CRC."""

    def __init__(self, dbc: pathlib.Path | str | None) -> None:
        db = cantools.database.load_file(str(dbc or DBC_PATH))
        if not isinstance(db, cantools.database.can.Database):
            raise BackendError(f"{dbc or DBC_PATH}: not a CAN database")
        self.db = db

    def encode(self, frame_id: int, signals: dict[str, Any]) -> bytes:
        msg = self.db.get_message_by_frame_id(frame_id)
        raw = bytearray(msg.encode({**signals, "CRC": 0}))
        raw[7] = _frame_crc(frame_id, bytes(raw))
        return bytes(raw)

    def decode(self, frame_id: int, data: bytes) -> dict[str, Any] | None:
        """Decoded signals, or None if the CRC is wrong."""
        if len(data) != 8 or data[7] != _frame_crc(frame_id, data):
            return None
        decoded = self.db.decode_message(frame_id, bytes(data), decode_choices=False)
        return dict(decoded)  # type: ignore[arg-type]


def _counter_ok(last: int | None, new: int, modulo: int) -> bool:
    """Whether a rolling counter advanced by exactly one (the first frame heard is taken)."""
    return last is None or new == (last + 1) % modulo


def _open_bus(interface: str, channel: str, bus: Any, **bus_kwargs: Any) -> Any:
    if bus is not None:
        return bus
    try:
        return can.Bus(interface=interface, channel=channel, **bus_kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BackendError(
            f"cannot open CAN interface {interface!r} channel {channel!r}: {exc}"
        ) from exc


class CanLimiter(SpeedLimiter):
    """The IVU side: commands and heartbeats out, limiter status in.

    Parameters
    ----------
    interface, channel
        python-can interface name and channel (default: ``virtual``,
        ``rfbump-ivu``).
    bus
        An already open python-can bus to use instead (not closed by us).
    dbc
        DBC file (default: the bundled ``rfbump_ivu.dbc``).
    status_timeout_s
        With no valid status frame for this long, :meth:`status` reports
        fault ``"timeout"`` [s].
    **kwargs
        ``release_limit_mps``, ``max_decel_mps2`` (see
        :class:`~rfbump.ivu.limiter.SpeedLimiter`), and any other keyword is
        passed to ``can.Bus``.
    """

    name = "can"

    def __init__(
        self,
        *,
        interface: str = "virtual",
        channel: str = "rfbump-ivu",
        bus: Any = None,
        dbc: pathlib.Path | str | None = None,
        status_timeout_s: float = 0.5,
        **kwargs: Any,
    ) -> None:
        base = {k: kwargs.pop(k) for k in ("release_limit_mps", "max_decel_mps2") if k in kwargs}
        super().__init__(**base)
        self._codec = _Codec(dbc)
        self._own_bus = bus is None
        self._bus = _open_bus(interface, channel, bus, **kwargs)
        self.status_timeout_s = float(status_timeout_s)
        self._cmd_counter = 0
        self._hb_counter = 0
        self._last_status_counter: int | None = None
        self._last: LimiterStatus | None = None
        self._last_t = -math.inf
        self._commanded = self.release_limit_mps
        self._rx_fault: str | None = None
        self.rejected = 0

    def _send(self, frame_id: int, signals: dict[str, Any]) -> None:
        data = self._codec.encode(frame_id, signals)
        try:
            self._bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
        except can.CanError as exc:
            raise BackendError(f"CAN send failed: {exc}") from exc

    def _send_limit(
        self, limit_mps: float, engaged: bool, time_s: float, state: int, fallback: bool
    ) -> None:
        self._cmd_counter = (self._cmd_counter + 1) % 16
        self._commanded = limit_mps
        self._send(
            CMD_ID,
            {
                "SpeedLimit": round(mps_to_kmh(limit_mps), 2),
                "LimitActive": int(engaged),
                "Fallback": int(fallback),
                "IvuState": state & 0xF,
                "MaxDecel": min(round(self.max_decel_mps2, 2), 12.75),
                "Counter": self._cmd_counter,
            },
        )

    def _send_heartbeat(self, time_s: float, state: int) -> None:
        self._hb_counter = (self._hb_counter + 1) % 256
        uptime = max(0.0, min(time_s, 4294967.295))
        self._send(
            HEARTBEAT_ID, {"Counter": self._hb_counter, "IvuState": state & 0xF, "Uptime": uptime}
        )

    def _read_status(self, time_s: float) -> LimiterStatus:
        while True:
            msg = self._bus.recv(timeout=0.0)
            if msg is None:
                break
            if msg.arbitration_id != STATUS_ID:
                continue
            sig = self._codec.decode(STATUS_ID, bytes(msg.data))
            if sig is None:
                self.rejected += 1
                self._rx_fault = "crc"
                continue
            counter = int(sig["Counter"])
            ok = _counter_ok(self._last_status_counter, counter, 16)
            self._last_status_counter = counter  # follow the sender from here
            if not ok:
                self.rejected += 1
                self._rx_fault = "counter"
                continue
            self._rx_fault = None
            self._last = LimiterStatus(
                limit_mps=kmh_to_mps(float(sig["ActualLimit"])),
                commanded_mps=self._commanded,
                engaged=bool(sig["Engaged"]),
                brake_actuator=bool(sig["BrakeActuator"]),
                fault=FAULTS.get(int(sig["Fault"]), "actuator"),
                time_s=time_s,
            )
            self._last_t = time_s
        if self._last is None or time_s - self._last_t > self.status_timeout_s:
            return LimiterStatus(
                limit_mps=math.nan if self._last is None else self._last.limit_mps,
                commanded_mps=self._commanded,
                engaged=False if self._last is None else self._last.engaged,
                brake_actuator=False if self._last is None else self._last.brake_actuator,
                fault="timeout",
                time_s=time_s,
            )
        if self._rx_fault is not None:
            return LimiterStatus(**{**self._last.__dict__, "fault": self._rx_fault})
        return self._last

    def _close(self) -> None:
        if self._own_bus:
            self._bus.shutdown()


class LimiterEcu:
    """A limiter ECU on the bus, modelled by :class:`SimLimiter`.

    Call :meth:`poll` with the current time: it reads every pending command
    and heartbeat, checks CRC and counter (a bad frame is ignored and raises
    the fault flag), advances the model, and sends one status frame.
    """

    def __init__(
        self,
        *,
        interface: str = "virtual",
        channel: str = "rfbump-ivu",
        bus: Any = None,
        dbc: pathlib.Path | str | None = None,
        model: SimLimiter | None = None,
        **bus_kwargs: Any,
    ) -> None:
        self._codec = _Codec(dbc)
        self._own_bus = bus is None
        self._bus = _open_bus(interface, channel, bus, **bus_kwargs)
        self.model = model or SimLimiter()
        self._counter = 0
        self._last_cmd: int | None = None
        self._last_hb: int | None = None
        self.fault: str | None = None
        self.accepted = 0
        self.rejected = 0

    def poll(self, time_s: float) -> LimiterStatus:
        """Process pending frames, send a status frame, return the model's status."""
        while True:
            msg = self._bus.recv(timeout=0.0)
            if msg is None:
                break
            fid = msg.arbitration_id
            if fid not in (CMD_ID, HEARTBEAT_ID):
                continue
            sig = self._codec.decode(fid, bytes(msg.data))
            if sig is None:
                self.rejected += 1
                self.fault = "crc"
                continue
            if fid == CMD_ID:
                ok = _counter_ok(self._last_cmd, int(sig["Counter"]), 16)
                self._last_cmd = int(sig["Counter"])  # follow the sender from here
                if not ok:
                    self.rejected += 1
                    self.fault = "counter"
                    continue
                self.accepted += 1
                self.fault = None
                limit = min(kmh_to_mps(float(sig["SpeedLimit"])), self.model.release_limit_mps)
                if sig["LimitActive"]:
                    self.model.set_limit(limit, time_s, state=int(sig["IvuState"]))
                else:
                    self.model.release(time_s, state=int(sig["IvuState"]))
            else:
                ok = _counter_ok(self._last_hb, int(sig["Counter"]), 256)
                self._last_hb = int(sig["Counter"])
                if not ok:
                    self.rejected += 1
                    self.fault = "counter"
                    continue
                self.accepted += 1
                self.model.heartbeat(time_s)
        st = self.model.status(time_s)
        fault = self.fault or st.fault
        self._counter = (self._counter + 1) % 16
        data = self._codec.encode(
            STATUS_ID,
            {
                "ActualLimit": round(mps_to_kmh(st.limit_mps), 2),
                "Engaged": int(st.engaged),
                "BrakeActuator": int(st.brake_actuator),
                "Fault": FAULT_CODES.get(fault, 0) if fault else 0,
                "Counter": self._counter,
            },
        )
        self._bus.send(can.Message(arbitration_id=STATUS_ID, data=data, is_extended_id=False))
        return st

    def close(self) -> None:
        """Shut the bus down if this ECU opened it."""
        if self._own_bus:
            self._bus.shutdown()
