r"""The rfbump frame format: layout, raw and physical values, the codec.

Every frame starts with a 3-byte header and ends with a 2-byte CRC
(CRC-16/CCITT-FALSE, big-endian, over every byte before it; see
:mod:`rfbump.protocol.crc`). All integers are big-endian (network order).

Header (3 bytes)::

     byte   0        1        2
          +--------+--------+--------+
          |  0x52  |  0x42  |VVVV|TTTT|   magic "RB"; version V (high nibble) = 2;
          +--------+--------+--------+   frame type T (low nibble)

    T = 0x1  beacon, compact profile (CRC only)       31 bytes
    T = 0x2  beacon, secured profile (ECDSA P-256)   103 bytes
    T = 0x3  certificate (RSU key, signed by root)   125 bytes
    T = 0x4  revocation (signed by root)              90 + 8 n bytes, n = 0..4

Version 2 differs from version 1 in two things, both outside the beacon's
payload layout: the certificate digest is the standard HashedId8 (below), and
a revocation carries its next update. A version 1 frame is refused with
:class:`~rfbump.errors.UnsupportedVersionError`: its digests name certificates
by another hash, so no version 2 receiver could match them.

Beacon body (26 bytes, both profiles)::

    off  size  raw field          physical value                        range (raw)
      3   4    rsu_id             RSU identifier                        0 .. 2^32-1
      7   4    seq                per-RSU sequence number               0 .. 2^32-1
     11   6    time_ms            generation time, Unix epoch [ms]      0 .. 2^48-1
     17   1    speed_raw          zone_speed_kmh  = speed_raw / 2       0 .. 240 (0 .. 120 km/h)
     18   2    length_raw         zone_length_m   = length_raw / 10     0 .. 65535 (6553.5 m)
     20   2    offset_raw (i16)   zone_offset_m   = offset_raw / 10     -32768 .. 32767
     22   2    bearing_raw        bearing_deg     = bearing_raw / 100   0 .. 35999, 0xFFFF = both
     24   4    valid_for_ms       valid_until_ms  = time_ms + valid_for_ms
     28   1    flags              bit 0 enabled, bit 1 test_mode        bits 2..7 must be 0

Compact beacon (31 bytes; fits a 32-byte radio payload)::

    +--------+---------------------------+--------+
    | header |       body (26)           | CRC(2) |
    +--------+---------------------------+--------+
     0      3                           29       31

Secured beacon (103 bytes; fits a 127-byte IEEE 802.15.4 frame)::

    +--------+-----------+---------------+-------------------+--------+
    | header | body (26) | cert digest 8 | signature r||s 64 | CRC(2) |
    +--------+-----------+---------------+-------------------+--------+
     0      3          29              37                  101      103

The digest is the signer certificate's HashedId8 as IEEE 1609.2 (clause
6.3.6) and ETSI TS 103 097 define it: the last (low-order) 8 bytes of SHA-256
over the whole encoded certificate, its 125-byte frame. Hashing the signature
too makes the digest depend on it, and an ECDSA signature (r, s) has a twin
(r, n - s) that verifies as well: a holder of a revoked certificate could
re-encode it with the twin and get a digest no revocation lists. So a
certificate's signature must be in low-s form (s <= n/2, the roots sign so):
the verifier refuses any other (:func:`rfbump.protocol.crypto.is_low_s`), and
each certificate has exactly one encoding, and one digest.
The signature is ECDSA P-256 with SHA-256 over bytes 0..36, as raw r || s
(32 bytes each, big-endian).

Certificate (125 bytes)::

    off  size  field
      0   3    header (T = 0x3)
      3   8    issuer_id        first 8 bytes of SHA-256 of the root's compressed public key
     11   4    rsu_id
     15  33    public_key       the RSU's P-256 key, SEC 1 compressed point
     48   4    not_before_s     Unix time [s]
     52   4    not_after_s      Unix time [s], >= not_before_s
     56   1    min_speed_raw    lowest zone speed the RSU may ask for = raw / 2 [km/h], <= 240
     57   2    max_length_raw   longest zone the RSU may ask for = raw / 10 [m]
     59  64    signature        root's ECDSA P-256/SHA-256 over bytes 0..58, r || s
    123   2    CRC

Revocation (90 + 8 n bytes, n = 0..4: at most 122, within a 127-byte frame),
shaped like an X.509 CRL (RFC 5280, 5.1.2.4-5: thisUpdate, nextUpdate)::

    off     size  field
      0      3    header (T = 0x4)
      3      8    issuer_id        the root that signs it
     11      6    this_update_ms   issue time, Unix epoch [ms]
     17      6    next_update_ms   the root issues its next revocation frame by then [ms],
                                   >= this_update_ms
     23      1    count n          0 .. 4 (0: nothing new withdrawn, the list is current)
     24     8 n   digests          certificate digests (HashedId8) withdrawn
     24+8n  64    signature        root's signature over bytes 0 .. 23+8n
     88+8n   2    CRC

Revocations add up: a receiver keeps every digest it has been told of. A
receiver that has heard a root's revocations and is past the latest
``next_update_ms`` knows it may have missed one (see
:class:`rfbump.protocol.Verifier`).

Decoding checks, in this order: length of the header, magic, version, type,
length for the type (short -> :class:`~rfbump.errors.TruncatedFrameError`,
long -> :class:`~rfbump.errors.FrameLengthError`), CRC, then each field's range.
Nothing here allocates more than the frame's own size, loops over input, or
recurses, so decoding any byte string is bounded in time and memory.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import math
import struct
from dataclasses import dataclass
from typing import Final, NamedTuple

from rfbump.errors import (
    BadMagicError,
    CrcMismatchError,
    FrameLengthError,
    ParameterError,
    PermissionExceededError,
    TruncatedFrameError,
    UnknownFrameTypeError,
    UnsupportedVersionError,
    ValueOutOfRangeError,
)
from rfbump.protocol.crc import CRC_BYTES, crc16_ccitt_false

MAGIC: Final = b"RB"
VERSION: Final = 2
SUPPORTED_VERSIONS: Final = (VERSION,)
#: Why a retired version is refused (said in the error).
_RETIRED: Final = {
    1: "version 1 named certificates by another digest than HashedId8 and had revocations "
    "without a next update; re-issue certificates and revocations with this rfbump",
}
HEADER_BYTES: Final = 3
DIGEST_BYTES: Final = 8
SIGNATURE_BYTES: Final = 64
PUBLIC_KEY_BYTES: Final = 33
MAX_REVOKED_PER_FRAME: Final = 4

#: Radio payload limits the two profiles must fit [bytes].
COMPACT_PAYLOAD_LIMIT: Final = 32
SECURED_FRAME_LIMIT: Final = 127


class FrameType(enum.IntEnum):
    """The frame-type nibble of the header."""

    BEACON_COMPACT = 0x1
    BEACON_SECURED = 0x2
    CERTIFICATE = 0x3
    REVOCATION = 0x4


class Profile(enum.Enum):
    """A beacon's protection: ``compact`` (CRC only) or ``secured`` (signed)."""

    COMPACT = "compact"
    SECURED = "secured"


# ---------------------------------------------------------------- raw layout
# Beacon body after the header: rsu_id, seq, time_ms (hi 16, lo 32), speed_raw,
# length_raw, offset_raw, bearing_raw, valid_for_ms, flags.
_BODY = struct.Struct(">IIHIBHhHIB")
BODY_BYTES: Final = _BODY.size  # 26
BEACON_TBS_COMPACT_BYTES: Final = HEADER_BYTES + BODY_BYTES  # 29
COMPACT_BEACON_BYTES: Final = BEACON_TBS_COMPACT_BYTES + CRC_BYTES  # 31
BEACON_TBS_SECURED_BYTES: Final = BEACON_TBS_COMPACT_BYTES + DIGEST_BYTES  # 37
SECURED_BEACON_BYTES: Final = BEACON_TBS_SECURED_BYTES + SIGNATURE_BYTES + CRC_BYTES  # 103

# Certificate after the header: issuer_id, rsu_id, public key, not_before_s,
# not_after_s, min_speed_raw, max_length_raw.
_CERT = struct.Struct(">8sI33sIIBH")
CERT_TBS_BYTES: Final = HEADER_BYTES + _CERT.size  # 59
CERTIFICATE_BYTES: Final = CERT_TBS_BYTES + SIGNATURE_BYTES + CRC_BYTES  # 125

# Revocation after the header: issuer_id, this_update_ms (hi 16, lo 32),
# next_update_ms (hi 16, lo 32), count.
_REVOKE = struct.Struct(">8sHIHIB")
REVOCATION_FIXED_BYTES: Final = HEADER_BYTES + _REVOKE.size  # 24


def revocation_bytes(count: int) -> int:
    """Length of a revocation frame withdrawing ``count`` certificates [bytes]."""
    return REVOCATION_FIXED_BYTES + DIGEST_BYTES * count + SIGNATURE_BYTES + CRC_BYTES


_FIXED_LENGTH: Final = {
    FrameType.BEACON_COMPACT: COMPACT_BEACON_BYTES,
    FrameType.BEACON_SECURED: SECURED_BEACON_BYTES,
    FrameType.CERTIFICATE: CERTIFICATE_BYTES,
}
_TYPE_NAME: Final = {
    FrameType.BEACON_COMPACT: "compact beacon",
    FrameType.BEACON_SECURED: "secured beacon",
    FrameType.CERTIFICATE: "certificate",
    FrameType.REVOCATION: "revocation",
}

# Scales between raw integers and physical values.
SPEED_RAW_PER_KMH: Final = 2  # 0.5 km/h resolution
LENGTH_RAW_PER_M: Final = 10  # 0.1 m resolution
BEARING_RAW_PER_DEG: Final = 100  # 0.01 degree resolution
SPEED_RAW_MAX: Final = 240  # 120 km/h
BEARING_RAW_MAX: Final = 35999
BEARING_RAW_BOTH: Final = 0xFFFF
U16_MAX: Final = 0xFFFF
U32_MAX: Final = 0xFFFF_FFFF
U48_MAX: Final = (1 << 48) - 1
I16_MIN: Final = -(1 << 15)
I16_MAX: Final = (1 << 15) - 1
FLAG_ENABLED: Final = 0x01
FLAG_TEST_MODE: Final = 0x02
FLAGS_KNOWN: Final = FLAG_ENABLED | FLAG_TEST_MODE

# What a decoded field may hold, for the error messages.
_ALLOWED_SPEED = f"0 .. {SPEED_RAW_MAX} (0 .. {SPEED_RAW_MAX / SPEED_RAW_PER_KMH:g} km/h)"
_ALLOWED_BEARING = f"0 .. {BEARING_RAW_MAX} (0.01 degree) or {BEARING_RAW_BOTH:#x} (both)"


# ------------------------------------------------------------ physical values
def _on_grid(name: str, value: float, per_unit: int, lo_raw: int, hi_raw: int, unit: str) -> int:
    """Return the raw integer of ``value`` on a grid of ``1/per_unit``, or raise."""
    allowed = (
        f"multiples of {1 / per_unit:g} {unit} in [{lo_raw / per_unit:g}, {hi_raw / per_unit:g}]"
    )
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ParameterError(name, value, allowed)
    scaled = value * per_unit
    raw = round(scaled)
    if abs(scaled - raw) > 1e-6 or not lo_raw <= raw <= hi_raw:
        raise ParameterError(name, value, allowed)
    return raw


def _int_in(name: str, value: object, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ParameterError(name, value, f"integer in [{lo}, {hi}]")
    return value


@dataclass(frozen=True, slots=True)
class Beacon:
    """What an RSU announces, in physical units (the same in both profiles).

    Parameters
    ----------
    rsu_id
        RSU identifier, integer in [0, 2**32 - 1].
    seq
        Per-RSU sequence number, integer in [0, 2**32 - 1]; the RSU increments it
        for every beacon and the verifier accepts only increasing ones.
    time_ms
        Generation time, Unix epoch [ms], in [0, 2**48 - 1].
    zone_speed_kmh
        Speed limit over the near-zero zone [km/h], multiple of 0.5 in [0, 120]
        (the paper: 6 km/h, at most 12 km/h).
    zone_length_m
        Length of the near-zero zone [m], multiple of 0.1 in [0, 6553.5] (paper: 20 m).
    zone_offset_m
        Distance from the RSU to the start of the zone along the carriageway [m],
        signed (negative: the zone starts behind the RSU), multiple of 0.1 in
        [-3276.8, 3276.7] (paper: 80 m).
    valid_until_ms
        Time until which these settings hold, Unix epoch [ms], in
        [time_ms, time_ms + 2**32 - 1].
    bearing_deg
        Direction of travel of the carriageway served, degrees clockwise from
        true north, multiple of 0.01 in [0, 359.99]; ``None`` for both carriageways.
    enabled
        Whether the zone is active (a disabled beacon asks for nothing).
    test_mode
        Whether the RSU is in test mode (commissioning; what an IVU does with
        such a beacon is the IVU's policy).
    """

    rsu_id: int
    seq: int
    time_ms: int
    zone_speed_kmh: float
    zone_length_m: float
    zone_offset_m: float
    valid_until_ms: int
    bearing_deg: float | None = None
    enabled: bool = True
    test_mode: bool = False

    def __post_init__(self) -> None:
        raw = _beacon_to_raw(self)
        # Normalize the floats to the exact value the wire carries, so that
        # decode(encode(b)) == b holds bit for bit.
        object.__setattr__(self, "zone_speed_kmh", raw.speed_raw / SPEED_RAW_PER_KMH)
        object.__setattr__(self, "zone_length_m", raw.length_raw / LENGTH_RAW_PER_M)
        object.__setattr__(self, "zone_offset_m", raw.offset_raw / LENGTH_RAW_PER_M)
        if self.bearing_deg is not None:
            object.__setattr__(self, "bearing_deg", raw.bearing_raw / BEARING_RAW_PER_DEG)

    def serves_heading(self, heading_deg: float, tolerance_deg: float = 45.0) -> bool:
        """Whether a vehicle heading ``heading_deg`` travels the carriageway this beacon serves.

        True when the beacon serves both carriageways (``bearing_deg is None``)
        or when the smallest angle between the heading and the bearing,
        :math:`|((h - b + 180) \bmod 360) - 180|`, is at most ``tolerance_deg``.

        Parameters
        ----------
        heading_deg
            The vehicle's heading, degrees clockwise from true north.
        tolerance_deg
            Largest angle counted as the same direction of travel [deg], in [0, 180].
        """
        if not 0.0 <= tolerance_deg <= 180.0:
            raise ParameterError("tolerance_deg", tolerance_deg, "[0, 180]")
        if self.bearing_deg is None:
            return True
        diff = abs((heading_deg - self.bearing_deg + 180.0) % 360.0 - 180.0)
        return diff <= tolerance_deg

    def to_raw(self) -> BeaconRaw:
        """The raw integers this beacon puts on the wire."""
        return _beacon_to_raw(self)

    @classmethod
    def from_raw(cls, raw: BeaconRaw) -> Beacon:
        """Build a beacon from raw wire integers, raising :class:`ValueOutOfRangeError`."""
        _check_beacon_raw(raw)
        return _beacon_from_checked_raw(raw)


class BeaconRaw(NamedTuple):
    """A beacon body as the raw integers on the wire (see the module's layout)."""

    rsu_id: int
    seq: int
    time_ms: int
    speed_raw: int
    length_raw: int
    offset_raw: int
    bearing_raw: int
    valid_for_ms: int
    flags: int


def _beacon_to_raw(b: Beacon) -> BeaconRaw:
    rsu_id = _int_in("rsu_id", b.rsu_id, 0, U32_MAX)
    seq = _int_in("seq", b.seq, 0, U32_MAX)
    time_ms = _int_in("time_ms", b.time_ms, 0, U48_MAX)
    speed_raw = _on_grid("zone_speed_kmh", b.zone_speed_kmh, 2, 0, SPEED_RAW_MAX, "km/h")
    length_raw = _on_grid("zone_length_m", b.zone_length_m, 10, 0, U16_MAX, "m")
    offset_raw = _on_grid("zone_offset_m", b.zone_offset_m, 10, I16_MIN, I16_MAX, "m")
    if b.bearing_deg is None:
        bearing_raw = BEARING_RAW_BOTH
    else:
        bearing_raw = _on_grid("bearing_deg", b.bearing_deg, 100, 0, BEARING_RAW_MAX, "degree")
    valid_until = _int_in("valid_until_ms", b.valid_until_ms, time_ms, time_ms + U32_MAX)
    for name in ("enabled", "test_mode"):
        if not isinstance(getattr(b, name), bool):
            raise ParameterError(name, getattr(b, name), "True or False")
    flags = (FLAG_ENABLED if b.enabled else 0) | (FLAG_TEST_MODE if b.test_mode else 0)
    return BeaconRaw(
        rsu_id,
        seq,
        time_ms,
        speed_raw,
        length_raw,
        offset_raw,
        bearing_raw,
        valid_until - time_ms,
        flags,
    )


def _check_beacon_raw(raw: BeaconRaw) -> None:
    """Raise :class:`ValueOutOfRangeError` for a raw field the format does not allow."""
    if not 0 <= raw.rsu_id <= U32_MAX:
        raise ValueOutOfRangeError("rsu_id", raw.rsu_id, f"0 .. {U32_MAX}")
    if not 0 <= raw.seq <= U32_MAX:
        raise ValueOutOfRangeError("seq", raw.seq, f"0 .. {U32_MAX}")
    if not 0 <= raw.time_ms <= U48_MAX:
        raise ValueOutOfRangeError("time_ms", raw.time_ms, f"0 .. {U48_MAX}")
    if not 0 <= raw.speed_raw <= SPEED_RAW_MAX:
        raise ValueOutOfRangeError("speed_raw", raw.speed_raw, _ALLOWED_SPEED)
    if not 0 <= raw.length_raw <= U16_MAX:
        raise ValueOutOfRangeError("length_raw", raw.length_raw, f"0 .. {U16_MAX}")
    if not I16_MIN <= raw.offset_raw <= I16_MAX:
        raise ValueOutOfRangeError("offset_raw", raw.offset_raw, f"{I16_MIN} .. {I16_MAX}")
    if not (0 <= raw.bearing_raw <= BEARING_RAW_MAX or raw.bearing_raw == BEARING_RAW_BOTH):
        raise ValueOutOfRangeError("bearing_raw", raw.bearing_raw, _ALLOWED_BEARING)
    if not 0 <= raw.valid_for_ms <= U32_MAX:
        raise ValueOutOfRangeError("valid_for_ms", raw.valid_for_ms, f"0 .. {U32_MAX}")
    if raw.flags & ~FLAGS_KNOWN or not 0 <= raw.flags <= 0xFF:
        raise ValueOutOfRangeError("flags", raw.flags, "bits 0 (enabled) and 1 (test mode) only")


def _beacon_from_checked_raw(raw: BeaconRaw) -> Beacon:
    """Build a :class:`Beacon` from raw values already range-checked (no re-validation)."""
    b = object.__new__(Beacon)
    setattr_ = object.__setattr__
    setattr_(b, "rsu_id", raw.rsu_id)
    setattr_(b, "seq", raw.seq)
    setattr_(b, "time_ms", raw.time_ms)
    setattr_(b, "zone_speed_kmh", raw.speed_raw / SPEED_RAW_PER_KMH)
    setattr_(b, "zone_length_m", raw.length_raw / LENGTH_RAW_PER_M)
    setattr_(b, "zone_offset_m", raw.offset_raw / LENGTH_RAW_PER_M)
    setattr_(b, "valid_until_ms", raw.time_ms + raw.valid_for_ms)
    bearing = None if raw.bearing_raw == BEARING_RAW_BOTH else raw.bearing_raw / BEARING_RAW_PER_DEG
    setattr_(b, "bearing_deg", bearing)
    setattr_(b, "enabled", bool(raw.flags & FLAG_ENABLED))
    setattr_(b, "test_mode", bool(raw.flags & FLAG_TEST_MODE))
    return b


# --------------------------------------------------------------- certificates
@dataclass(frozen=True, slots=True)
class Permissions:
    """What a certificate lets its RSU ask for.

    Parameters
    ----------
    min_zone_speed_kmh
        Lowest zone speed the RSU may announce [km/h], multiple of 0.5 in [0, 120].
    max_zone_length_m
        Longest zone the RSU may announce [m], multiple of 0.1 in [0, 6553.5].
    """

    min_zone_speed_kmh: float
    max_zone_length_m: float

    def __post_init__(self) -> None:
        s = _on_grid("min_zone_speed_kmh", self.min_zone_speed_kmh, 2, 0, SPEED_RAW_MAX, "km/h")
        n = _on_grid("max_zone_length_m", self.max_zone_length_m, 10, 0, U16_MAX, "m")
        object.__setattr__(self, "min_zone_speed_kmh", s / SPEED_RAW_PER_KMH)
        object.__setattr__(self, "max_zone_length_m", n / LENGTH_RAW_PER_M)

    def permits(self, zone_speed_kmh: float, zone_length_m: float) -> bool:
        """Whether a beacon asking for this speed and zone length is within the permissions."""
        return zone_speed_kmh >= self.min_zone_speed_kmh and zone_length_m <= self.max_zone_length_m

    def check(self, beacon: Beacon) -> None:
        """Raise :class:`~rfbump.errors.PermissionExceededError` if ``beacon`` asks for more.

        A disabled beacon asks for nothing. The verifier refuses such a beacon;
        ``rfbump beacon encode`` refuses to sign one.
        """
        if not beacon.enabled:
            return
        if beacon.zone_speed_kmh < self.min_zone_speed_kmh:
            raise PermissionExceededError(
                "zone_speed_kmh", beacon.zone_speed_kmh, f">= {self.min_zone_speed_kmh:g} km/h"
            )
        if beacon.zone_length_m > self.max_zone_length_m:
            raise PermissionExceededError(
                "zone_length_m", beacon.zone_length_m, f"<= {self.max_zone_length_m:g} m"
            )


@dataclass(frozen=True, slots=True)
class Certificate:
    """A road authority's statement that a public key speaks for one RSU.

    Parameters
    ----------
    issuer_id
        8-byte id of the root key that signed it (:func:`key_id` of the root's public key).
    rsu_id
        The RSU this certificate is for.
    public_key
        The RSU's P-256 public key as a 33-byte SEC 1 compressed point.
    not_before_s, not_after_s
        Validity period, Unix time [s], inclusive.
    permissions
        The lowest speed and longest zone the RSU may ask for.
    signature
        The root's ECDSA P-256/SHA-256 signature over :attr:`tbs`, raw r || s (64 bytes).
    """

    issuer_id: bytes
    rsu_id: int
    public_key: bytes
    not_before_s: int
    not_after_s: int
    permissions: Permissions
    signature: bytes

    def __post_init__(self) -> None:
        if not isinstance(self.issuer_id, bytes) or len(self.issuer_id) != DIGEST_BYTES:
            raise ParameterError("issuer_id", self.issuer_id, f"{DIGEST_BYTES} bytes")
        _int_in("rsu_id", self.rsu_id, 0, U32_MAX)
        if (
            not isinstance(self.public_key, bytes)
            or len(self.public_key) != PUBLIC_KEY_BYTES
            or self.public_key[0] not in (2, 3)
        ):
            raise ParameterError(
                "public_key", self.public_key, "33-byte SEC 1 compressed P-256 point"
            )
        _int_in("not_before_s", self.not_before_s, 0, U32_MAX)
        _int_in("not_after_s", self.not_after_s, self.not_before_s, U32_MAX)
        if not isinstance(self.permissions, Permissions):
            raise ParameterError("permissions", self.permissions, "a Permissions")
        if not isinstance(self.signature, bytes) or len(self.signature) != SIGNATURE_BYTES:
            raise ParameterError("signature", self.signature, f"{SIGNATURE_BYTES} bytes (r || s)")

    @property
    def tbs(self) -> bytes:
        """The to-be-signed bytes: the frame's bytes 0..58 (header to permissions)."""
        return cert_tbs(
            self.issuer_id,
            self.rsu_id,
            self.public_key,
            self.not_before_s,
            self.not_after_s,
            self.permissions,
        )

    @property
    def digest(self) -> bytes:
        """The HashedId8 beacons carry: SHA-256 over the 125-byte frame, last 8 bytes."""
        return hashed_id8(self.to_bytes())

    def valid_at(self, time_ms: int) -> bool:
        """Whether ``time_ms`` [ms] lies in the validity period."""
        return self.not_before_s * 1000 <= time_ms <= self.not_after_s * 1000 + 999

    def to_bytes(self) -> bytes:
        """The certificate frame (125 bytes)."""
        return _with_crc(self.tbs + self.signature)


def hashed_id8(encoded: bytes) -> bytes:
    """IEEE 1609.2 HashedId8: the low-order (last) 8 bytes of SHA-256 over ``encoded``."""
    return hashlib.sha256(encoded).digest()[-DIGEST_BYTES:]


def cert_tbs(
    issuer_id: bytes,
    rsu_id: int,
    public_key: bytes,
    not_before_s: int,
    not_after_s: int,
    permissions: Permissions,
) -> bytes:
    """Pack a certificate's to-be-signed bytes (header to permissions, 59 bytes)."""
    return _header(FrameType.CERTIFICATE) + _CERT.pack(
        issuer_id,
        rsu_id,
        public_key,
        not_before_s,
        not_after_s,
        round(permissions.min_zone_speed_kmh * SPEED_RAW_PER_KMH),
        round(permissions.max_zone_length_m * LENGTH_RAW_PER_M),
    )


@dataclass(frozen=True, slots=True)
class Revocation:
    """The road authority's withdrawal of certificates, by digest (a CRL in one frame).

    Parameters
    ----------
    issuer_id
        8-byte id of the root key that signed it.
    this_update_ms
        Issue time, Unix epoch [ms].
    next_update_ms
        Time by which the root issues its next revocation frame, Unix epoch [ms],
        at or after ``this_update_ms``. A receiver past it knows its list may be
        out of date.
    digests
        The withdrawn certificates' HashedId8 digests (0 to 4 per frame; none
        says "nothing new, the list is current until ``next_update_ms``").
    signature
        The root's signature over :attr:`tbs`, raw r || s.
    """

    issuer_id: bytes
    this_update_ms: int
    next_update_ms: int
    digests: tuple[bytes, ...]
    signature: bytes

    def __post_init__(self) -> None:
        if not isinstance(self.issuer_id, bytes) or len(self.issuer_id) != DIGEST_BYTES:
            raise ParameterError("issuer_id", self.issuer_id, f"{DIGEST_BYTES} bytes")
        _int_in("this_update_ms", self.this_update_ms, 0, U48_MAX)
        _int_in("next_update_ms", self.next_update_ms, self.this_update_ms, U48_MAX)
        if (
            not isinstance(self.digests, tuple)
            or not 0 <= len(self.digests) <= MAX_REVOKED_PER_FRAME
            or any(not isinstance(d, bytes) or len(d) != DIGEST_BYTES for d in self.digests)
        ):
            raise ParameterError(
                "digests",
                self.digests,
                f"a tuple of 0 .. {MAX_REVOKED_PER_FRAME} digests of {DIGEST_BYTES} bytes",
            )
        if not isinstance(self.signature, bytes) or len(self.signature) != SIGNATURE_BYTES:
            raise ParameterError("signature", self.signature, f"{SIGNATURE_BYTES} bytes (r || s)")

    @property
    def tbs(self) -> bytes:
        """The to-be-signed bytes (header to the last digest)."""
        return revocation_tbs(
            self.issuer_id, self.this_update_ms, self.next_update_ms, self.digests
        )

    def to_bytes(self) -> bytes:
        """The revocation frame."""
        return _with_crc(self.tbs + self.signature)


def revocation_tbs(
    issuer_id: bytes, this_update_ms: int, next_update_ms: int, digests: tuple[bytes, ...]
) -> bytes:
    """Pack a revocation's to-be-signed bytes."""
    return (
        _header(FrameType.REVOCATION)
        + _REVOKE.pack(
            issuer_id,
            this_update_ms >> 32,
            this_update_ms & U32_MAX,
            next_update_ms >> 32,
            next_update_ms & U32_MAX,
            len(digests),
        )
        + b"".join(digests)
    )


# ---------------------------------------------------------------- the codec
def _header(frame_type: FrameType) -> bytes:
    return MAGIC + bytes(((VERSION << 4) | frame_type,))


_HEADER_COMPACT: Final = _header(FrameType.BEACON_COMPACT)
_HEADER_SECURED: Final = _header(FrameType.BEACON_SECURED)


def _with_crc(data: bytes) -> bytes:
    return data + crc16_ccitt_false(data).to_bytes(CRC_BYTES, "big")


def pack_beacon_body(beacon: Beacon) -> bytes:
    """Pack a beacon's 26-byte body (see the module's layout)."""
    r = beacon.to_raw()
    return _BODY.pack(
        r.rsu_id,
        r.seq,
        r.time_ms >> 32,
        r.time_ms & U32_MAX,
        r.speed_raw,
        r.length_raw,
        r.offset_raw,
        r.bearing_raw,
        r.valid_for_ms,
        r.flags,
    )


def encode_compact(beacon: Beacon) -> bytes:
    """Encode a beacon in the compact profile (CRC only, 31 bytes).

    The compact profile has no authenticity at all: anyone can forge it. It is
    for closed test sites; a verifier refuses it unless told otherwise.
    """
    return _with_crc(_HEADER_COMPACT + pack_beacon_body(beacon))


def secured_tbs(beacon: Beacon, signer_digest: bytes) -> bytes:
    """The bytes a secured beacon's signature covers (header, body, cert digest; 37 bytes)."""
    if len(signer_digest) != DIGEST_BYTES:
        raise ParameterError("signer_digest", signer_digest, f"{DIGEST_BYTES} bytes")
    return _HEADER_SECURED + pack_beacon_body(beacon) + signer_digest


def assemble_secured(tbs: bytes, signature: bytes) -> bytes:
    """Append a raw r || s signature and the CRC to a secured beacon's signed bytes."""
    if len(tbs) != BEACON_TBS_SECURED_BYTES or len(signature) != SIGNATURE_BYTES:
        raise ParameterError("signature", signature, f"{SIGNATURE_BYTES} bytes after 37")
    return _with_crc(tbs + signature)


@dataclass(frozen=True, slots=True)
class ParsedFrame:
    """A frame that passed the codec's checks, with the parts a verifier needs.

    Attributes
    ----------
    frame_type
        The header's frame type.
    message
        The decoded content: a :class:`Beacon`, :class:`Certificate` or :class:`Revocation`.
    signed_bytes
        The bytes the signature covers (empty for a compact beacon).
    signature
        The raw r || s signature (empty for a compact beacon).
    signer_digest
        For a secured beacon, its certificate's digest; for a certificate or a
        revocation, its issuer id; empty for a compact beacon.
    """

    frame_type: FrameType
    message: Beacon | Certificate | Revocation
    signed_bytes: bytes
    signature: bytes
    signer_digest: bytes

    @property
    def profile(self) -> Profile | None:
        """The beacon's profile, or ``None`` for a certificate or a revocation."""
        if self.frame_type is FrameType.BEACON_COMPACT:
            return Profile.COMPACT
        if self.frame_type is FrameType.BEACON_SECURED:
            return Profile.SECURED
        return None


def parse_frame(data: bytes | bytearray | memoryview) -> ParsedFrame:
    """Check and decode one frame of any type.

    Parameters
    ----------
    data
        The frame's bytes, exactly one frame.

    Returns
    -------
    ParsedFrame
        The decoded message and the parts its verification needs.

    Raises
    ------
    TruncatedFrameError, FrameLengthError, BadMagicError, UnsupportedVersionError,
    UnknownFrameTypeError, CrcMismatchError, ValueOutOfRangeError
        In that order of checking; see the module docstring.
    """
    n = len(data)
    head = bytes(data[:REVOCATION_FIXED_BYTES])  # never copies more than 24 bytes
    if n < HEADER_BYTES:
        if n >= 2 and head[:2] != MAGIC:
            raise BadMagicError(head[:2], MAGIC)
        raise TruncatedFrameError(HEADER_BYTES, n, "frame header")
    if head[:2] != MAGIC:
        raise BadMagicError(head[:2], MAGIC)
    version, code = head[2] >> 4, head[2] & 0x0F
    if version not in SUPPORTED_VERSIONS:
        raise UnsupportedVersionError(version, SUPPORTED_VERSIONS, _RETIRED.get(version, ""))
    try:
        frame_type = FrameType(code)
    except ValueError:
        raise UnknownFrameTypeError(code) from None
    name = _TYPE_NAME[frame_type]
    if frame_type is FrameType.REVOCATION:
        if n < REVOCATION_FIXED_BYTES:
            raise TruncatedFrameError(revocation_bytes(0), n, name)
        count = head[REVOCATION_FIXED_BYTES - 1]
        if not 0 <= count <= MAX_REVOKED_PER_FRAME:
            raise ValueOutOfRangeError("count", count, f"0 .. {MAX_REVOKED_PER_FRAME}")
        expected = revocation_bytes(count)
    else:
        expected = _FIXED_LENGTH[frame_type]
    if n < expected:
        raise TruncatedFrameError(expected, n, name)
    if n > expected:
        raise FrameLengthError(expected, n, name)
    data = bytes(data)  # at most 127 bytes now
    found = int.from_bytes(data[-CRC_BYTES:], "big")
    computed = crc16_ccitt_false(data[:-CRC_BYTES])
    if found != computed:
        raise CrcMismatchError(computed, found)
    if frame_type is FrameType.BEACON_COMPACT or frame_type is FrameType.BEACON_SECURED:
        return _parse_beacon(data, frame_type)
    if frame_type is FrameType.CERTIFICATE:
        return _parse_certificate(data)
    return _parse_revocation(data, count)


def _parse_beacon(data: bytes, frame_type: FrameType) -> ParsedFrame:
    (rsu_id, seq, t_hi, t_lo, speed, length, offset, bearing, valid_for, flags) = _BODY.unpack_from(
        data, HEADER_BYTES
    )
    raw = BeaconRaw(
        rsu_id, seq, (t_hi << 32) | t_lo, speed, length, offset, bearing, valid_for, flags
    )
    _check_beacon_raw(raw)
    beacon = _beacon_from_checked_raw(raw)
    if frame_type is FrameType.BEACON_COMPACT:
        return ParsedFrame(frame_type, beacon, b"", b"", b"")
    tbs = data[:BEACON_TBS_SECURED_BYTES]
    return ParsedFrame(
        frame_type,
        beacon,
        tbs,
        data[BEACON_TBS_SECURED_BYTES : BEACON_TBS_SECURED_BYTES + SIGNATURE_BYTES],
        tbs[BEACON_TBS_COMPACT_BYTES:],
    )


def _parse_certificate(data: bytes) -> ParsedFrame:
    issuer_id, rsu_id, public_key, not_before, not_after, speed, length = _CERT.unpack_from(
        data, HEADER_BYTES
    )
    if public_key[0] not in (2, 3):
        raise ValueOutOfRangeError("public_key[0]", public_key[0], "2 or 3 (compressed point)")
    if not_after < not_before:
        raise ValueOutOfRangeError("not_after_s", not_after, f">= not_before_s ({not_before})")
    if speed > SPEED_RAW_MAX:
        raise ValueOutOfRangeError("min_speed_raw", speed, _ALLOWED_SPEED)
    signature = data[CERT_TBS_BYTES : CERT_TBS_BYTES + SIGNATURE_BYTES]
    cert = Certificate(
        issuer_id,
        rsu_id,
        public_key,
        not_before,
        not_after,
        Permissions(speed / SPEED_RAW_PER_KMH, length / LENGTH_RAW_PER_M),
        signature,
    )
    return ParsedFrame(FrameType.CERTIFICATE, cert, data[:CERT_TBS_BYTES], signature, issuer_id)


def _parse_revocation(data: bytes, count: int) -> ParsedFrame:
    issuer_id, t_hi, t_lo, n_hi, n_lo, _ = _REVOKE.unpack_from(data, HEADER_BYTES)
    this_update, next_update = (t_hi << 32) | t_lo, (n_hi << 32) | n_lo
    if next_update < this_update:
        raise ValueOutOfRangeError(
            "next_update_ms", next_update, f">= this_update_ms ({this_update})"
        )
    end = REVOCATION_FIXED_BYTES + DIGEST_BYTES * count
    digests = tuple(
        data[i : i + DIGEST_BYTES] for i in range(REVOCATION_FIXED_BYTES, end, DIGEST_BYTES)
    )
    signature = data[end : end + SIGNATURE_BYTES]
    rev = Revocation(issuer_id, this_update, next_update, digests, signature)
    return ParsedFrame(FrameType.REVOCATION, rev, data[:end], signature, issuer_id)


def decode_frame(data: bytes | bytearray | memoryview) -> Beacon | Certificate | Revocation:
    """Decode one frame of any type (checks format and CRC, not signatures).

    Decoding says nothing about authenticity: use
    :class:`rfbump.protocol.Verifier` before acting on a beacon.
    """
    return parse_frame(data).message


def replace_beacon(beacon: Beacon, **changes: object) -> Beacon:
    """Return a copy of ``beacon`` with fields replaced (validated again)."""
    return dataclasses.replace(beacon, **changes)  # type: ignore[arg-type]
