"""The ``udp`` radio backend: beacon frames as UDP datagrams.

Three modes, all on one ``port``:

``unicast``
    send to ``address`` (default ``127.0.0.1``); listen on ``bind_address``.
``broadcast``
    send to the broadcast ``address`` (e.g. ``127.255.255.255`` inside a
    network namespace, or a real subnet's broadcast address) with
    ``SO_BROADCAST``; listen on the port on all addresses.
``multicast``
    send to the group ``address`` (e.g. ``239.192.0.66``) out of
    ``interface`` (an IPv4 address of the interface, default ``127.0.0.1``)
    with TTL ``ttl`` (default 0: the datagram never leaves the host); listen
    by joining the group on that interface.

Each datagram is the envelope of :mod:`rfbump.backends.radio` (RSSI + frame).
Datagrams that are not envelopes are counted as dropped and skipped.

Safety: by default a ``UdpRadio`` refuses any ``address`` other than loopback
or multicast with TTL 0, so a misconfigured test or demo cannot send a
packet out of a real interface. ``allow_external = true`` lifts that for a
real deployment (see docs/guide/agents.md).
"""

from __future__ import annotations

import ipaddress
import select
import socket
import time

from rfbump.backends.radio import (
    ENVELOPE_BYTES,
    MAX_FRAME_BYTES,
    RadioBus,
    RadioMessage,
    pack_envelope,
    unpack_envelope,
)
from rfbump.errors import ParameterError, RadioError

MODES = ("unicast", "broadcast", "multicast")


class UdpRadio(RadioBus):
    """Beacon frames over UDP (see the module docstring).

    Parameters
    ----------
    mode
        ``"unicast"``, ``"broadcast"`` or ``"multicast"``.
    address
        Destination: host address, broadcast address or multicast group.
    port
        UDP port [1, 65535].
    listen
        Bind ``port`` and receive (an IVU, a relay); a pure transmitter (an
        RSU) sets it false and binds an ephemeral port.
    bind_address
        Local address to bind when listening (unicast; default
        ``127.0.0.1``). Broadcast and multicast listeners bind all addresses.
    interface
        IPv4 address of the interface for multicast (default ``127.0.0.1``).
    ttl
        Multicast TTL (0: host only). Ignored otherwise.
    allow_external
        Permit destinations that are not loopback (and multicast TTL > 0).
    """

    name = "udp"

    def __init__(
        self,
        *,
        mode: str = "unicast",
        address: str = "127.0.0.1",
        port: int = 47474,
        listen: bool = True,
        bind_address: str = "127.0.0.1",
        interface: str = "127.0.0.1",
        ttl: int = 0,
        allow_external: bool = False,
    ) -> None:
        super().__init__()
        if mode not in MODES:
            raise ParameterError("radio.mode", mode, " | ".join(MODES))
        if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
            raise ParameterError("radio.port", port, "[1, 65535]")
        if not 0 <= ttl <= 255:
            raise ParameterError("radio.ttl", ttl, "[0, 255]")
        try:
            dest = ipaddress.IPv4Address(address)
        except ValueError:
            raise ParameterError("radio.address", address, "an IPv4 address") from None
        if mode == "multicast" and not dest.is_multicast:
            raise ParameterError("radio.address", address, "a multicast group 224.0.0.0/4")
        if not allow_external:
            host_only = dest.is_loopback or (mode == "multicast" and ttl == 0)
            if not host_only:
                raise ParameterError(
                    "radio.address",
                    address,
                    "loopback (or multicast with ttl = 0) unless allow_external = true",
                )
        self.mode = mode
        self.address = address
        self.port = port
        self.listen = listen
        self._dest = (address, port)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if mode == "broadcast":
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
            if mode == "multicast":
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, ttl)
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
                sock.setsockopt(
                    socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(interface)
                )
            if listen:
                if mode == "unicast":
                    sock.bind((bind_address, port))
                else:
                    sock.bind(("", port))
                if mode == "multicast":
                    mreq = socket.inet_aton(address) + socket.inet_aton(interface)
                    sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
            else:
                sock.bind((bind_address if mode == "unicast" else "", 0))
        except OSError as exc:
            sock.close()
            raise RadioError(f"udp radio: cannot open {mode} {address}:{port}: {exc}") from exc
        self._sock = sock

    @property
    def local_port(self) -> int:
        """The port this radio's socket is bound to."""
        port: int = self._sock.getsockname()[1]
        return port

    def _send_raw(self, frame: bytes, rssi_dbm: float) -> None:
        try:
            self._sock.sendto(pack_envelope(frame, rssi_dbm), self._dest)
        except OSError as exc:
            raise RadioError(
                f"udp radio: send to {self.address}:{self.port} failed: {exc}"
            ) from exc

    def _recv_raw(self, timeout_s: float | None) -> RadioMessage | None:
        if not self.listen:
            if timeout_s is not None:
                time.sleep(timeout_s)
            return None
        ready, _, _ = select.select([self._sock], [], [], timeout_s)
        if not ready:
            return None
        try:
            data = self._sock.recv(MAX_FRAME_BYTES + ENVELOPE_BYTES + 64)
        except OSError as exc:
            raise RadioError(f"udp radio: receive failed: {exc}") from exc
        now = time.time()
        try:
            frame, rssi = unpack_envelope(data)
        except RadioError:
            self.dropped += 1
            return None
        if not frame:
            self.dropped += 1
            return None
        return RadioMessage(frame, rssi, now)

    def _close(self) -> None:
        self._sock.close()


__all__ = ["MODES", "UdpRadio"]
