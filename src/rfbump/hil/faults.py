"""Faults the rig injects: dropped bursts, forged floods, replays, agent crashes."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from rfbump import protocol as p


@dataclass(frozen=True)
class Faults:
    """Faults the rig injects (times in seconds from the start of the run).

    Attributes
    ----------
    drop_bursts
        ``(start_s, duration_s)`` intervals in which every frame is dropped.
    flood_factor
        Forged frames at this many times the beacon rate (0: none).
    replay_at_s
        At this time, replay every frame recorded so far.
    restart_rsu_at_s, restart_ivu_at_s
        kill -9 the agent at this time, then start it again.
    restart_ivu_below_kmh
        kill -9 the IVU agent once the limit falls below this [km/h].
    restart_gap_s
        Seconds between a kill and the restart.
    """

    drop_bursts: tuple[tuple[float, float], ...] = ()
    flood_factor: float = 0.0
    replay_at_s: float | None = None
    restart_rsu_at_s: float | None = None
    restart_ivu_at_s: float | None = None
    restart_ivu_below_kmh: float | None = None
    restart_gap_s: float = 1.0

    def dropping(self, t_s: float) -> bool:
        """Whether frames are being dropped at ``t_s``."""
        return any(a <= t_s < a + d for a, d in self.drop_bursts)


def attacker(rsu_id: int) -> p.Signer:
    """A signer under its own root (one the IVU does not trust), claiming ``rsu_id``."""
    key = p.generate_private_key()
    now = int(time.time())
    cert = p.issue_certificate(
        key,
        rsu_id=rsu_id,
        rsu_public_key=key,
        not_before_s=now - 60,
        not_after_s=now + 86400,
        permissions=p.Permissions(0.0, 500.0),
    )
    return p.Signer(key, cert)


def forged_frame(rng: np.random.Generator, signer: p.Signer) -> bytes:
    """A correctly signed beacon under the attacker's own certificate (an untrusted root)
    asking for a longer, shifted zone; or, now and then, the attacker's certificate frame."""
    if rng.random() < 0.1:
        return signer.certificate_frame()
    now_ms = int(time.time() * 1000)
    fake = p.Beacon(
        rsu_id=signer.certificate.rsu_id,
        seq=int(rng.integers(0, 2**31)),
        time_ms=now_ms,
        zone_speed_kmh=6.0,
        zone_length_m=200.0,
        zone_offset_m=float(rng.integers(-500, 500)),
        valid_until_ms=now_ms + 60_000,
    )
    return signer.sign_beacon(fake)


def forge_with_genuine_digest(rng: np.random.Generator, frame: bytes) -> bytes:
    """Flip bits in the signature of a genuine frame and raise its seq: a forgery that
    claims the genuine certificate (costs the IVU one signature check to refuse)."""
    b = bytearray(frame)
    # body: rsu_id @3..6, seq @7..10; signature @37..100; CRC last 2 bytes
    seq = int.from_bytes(b[7:11], "big")
    b[7:11] = ((seq + int(rng.integers(1, 1000))) % 2**32).to_bytes(4, "big")
    b[40] ^= 0x5A
    crc = p.crc16_ccitt_false(bytes(b[:-2]))
    b[-2:] = crc.to_bytes(2, "big")
    return bytes(b)


def broken_crc(frame: bytes) -> bytes:
    """The frame as a receiver delivers one it heard but could not decode (CRC wrong)."""
    b = bytearray(frame)
    if b:
        b[-1] ^= 0xFF
    return bytes(b)


__all__ = ["Faults", "attacker", "broken_crc", "forge_with_genuine_digest", "forged_frame"]
