r"""The rfbump frame format: layout, raw and physical values, the codec.

Kept as one file (over 800 lines): the wire format is one specification; its layout
tables, bounds and codec are read, and tested against golden vectors, together.

Every frame starts with a 3-byte header and ends with a 2-byte CRC
(CRC-16/CCITT-FALSE, big-endian, over every byte before it; see
:mod:`rfbump.protocol.crc`). All integers are big-endian (network order).

Header (3 bytes)::

     byte   0        1        2
          +--------+--------+--------+
          |  0x52  |  0x42  |VVVV|TTTT|   magic "RB"; version V (high nibble) = 3;
          +--------+--------+--------+   frame type T (low nibble)

    T = 0x1  beacon, compact profile (CRC only)       31 bytes
    T = 0x2  beacon, secured profile (ECDSA P-256)   121 bytes
    T = 0x3  certificate (RSU key, signed by root)   127 bytes
    T = 0x4  revocation (signed by root)              90 + 8 n bytes, n = 0..4
    T = 0x5  geometry, compact profile (CRC only)     29 bytes
    T = 0x6  marker (CRC only)                        16 bytes

Version 3 differs from version 2 in that the secured beacon says where its
zone is (the geometry block, below) and the certificate may bound where
(its region; the certificate no longer names its issuer, to make room), and
in the two new frame types. Version 2 differed from version 1 in its
digests (HashedId8) and its revocations (with a next update). Frames of a
retired version are refused with
:class:`~rfbump.errors.UnsupportedVersionError` saying why.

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

Geometry block (18 bytes: in the secured beacon after the body, and in the
geometry frame); positions as IEEE 1609.2 ``TwoDLocation`` (see
:mod:`rfbump.protocol.position`)::

    off  size  raw field             physical value                        range (raw)
      0   4    zone_lat_raw (i32)    zone_lat_deg = raw / 1e7 [deg]        -900000000 .. 900000000
      4   4    zone_lon_raw (i32)    zone_lon_deg = raw / 1e7 [deg]        -1799999999 .. 1800000000
      8   4    rsu_lat_raw (i32)     rsu_lat_deg                           as zone_lat_raw
     12   4    rsu_lon_raw (i32)     rsu_lon_deg                           as zone_lon_raw
     16   2    marker_raw            marker_distance_m = raw / 10 [m]      0 .. 65534 (6553.4 m)

The zone position is where the zone starts, on the served carriageway; the
RSU position is its antenna's; ``marker_distance_m`` is how far the zone
start lies beyond the RSU's marker along the served direction of travel.
"Unknown" is expressible for each, and is what an RSU that was never
surveyed sends (the IVU then places the zone by ``zone_offset_m``): a
latitude of 900000001 with a longitude of 1800000001 (IEEE 1609.2's
"unknown"; one without the other is refused) and a marker_raw of 0xFFFF
(no marker).

Compact beacon (31 bytes; fits a 32-byte radio payload; carries no geometry)::

    +--------+---------------------------+--------+
    | header |       body (26)           | CRC(2) |
    +--------+---------------------------+--------+
     0      3                           29       31

Secured beacon (121 bytes; fits a 127-byte IEEE 802.15.4 frame)::

    +--------+-----------+---------------+---------------+-------------------+--------+
    | header | body (26) | geometry (18) | cert digest 8 | signature r||s 64 | CRC(2) |
    +--------+-----------+---------------+---------------+-------------------+--------+
     0      3          29              47              55                  119      121

The digest is the signer certificate's HashedId8 as IEEE 1609.2 (clause
6.3.6) and ETSI TS 103 097 define it: the last (low-order) 8 bytes of SHA-256
over the whole encoded certificate, its 127-byte frame. Hashing the signature
too makes the digest depend on it, and an ECDSA signature (r, s) has a twin
(r, n - s) that verifies as well: a holder of a revoked certificate could
re-encode it with the twin and get a digest no revocation lists. So a
certificate's signature must be in low-s form (s <= n/2, the roots sign so):
the verifier refuses any other (:func:`rfbump.protocol.crypto.is_low_s`), and
each certificate has exactly one encoding, and one digest.
The signature is ECDSA P-256 with SHA-256 over bytes 0..54, as raw r || s
(32 bytes each, big-endian).

Geometry frame (29 bytes, compact profile: fits a 32-byte payload). A
compact RSU sends it about once a second, since its beacons have no room
for the geometry::

    off  size  field
      0   3    header (T = 0x5)
      3   4    rsu_id
      7   2    time_mod_ms       generation time mod 65536 [ms] (as ETSI EN 302 637-2's
                                 generationDeltaTime: the receiver's clock, within
                                 32.768 s, gives the rest)
      9  18    geometry block
     27   2    CRC

A receiver pairs it with compact beacons by RSU id and freshness: the
geometry frame must be fresh by the beacon tolerances when it arrives, and
it holds for the compact beacons of that RSU received within
``max_geometry_age_ms`` (3 s: two lost in a row) after it; a newer one
replaces it. It never changes a secured beacon, which carries its own,
signed, geometry (:class:`rfbump.protocol.Verifier`).

Marker frame (16 bytes), sent by the RSU's marker (a low-power transmitter
beside the road a known distance before the zone) about 100 times a second::

    off  size  field
      0   3    header (T = 0x6)
      3   4    rsu_id            the RSU whose zone the marker leads to
      7   2    distance_raw      distance_m = raw / 10: the zone start lies this far beyond
                                 the marker [m], 0 .. 65534
      9   1    speed_raw         zone_speed_kmh = raw / 2, 0 .. 240, as the beacon's
     10   2    length_raw        zone_length_m = raw / 10, as the beacon's
     12   2    seq               per-marker counter, wraps (a receiver counts losses with it)
     14   2    CRC

A marker frame is not signed (at 100 Hz from a coin-cell-sized transmitter a
signature costs too much); a receiver places a zone by it only while a beacon
of its RSU, verified and fresh, announces a marker at the same distance, or (a
group's lead marker) :data:`MARKER_LEAD_M` further. Without one (the beacon
unheard) a compact-profile receiver may still slow down for the zone it names,
never faster nor shorter than the paper's fallback for an undecoded payload,
and at most 50 m long (:func:`rfbump.ivu.fixes._unannounced`); that is why it carries the zone's
speed and length. (Within version 3 the marker frame grew from 13 bytes to 16
for them, before any release.)

Certificate (127 bytes)::

    off  size  field
      0   3    header (T = 0x3)
      3   4    rsu_id
      7  33    public_key       the RSU's P-256 key, SEC 1 compressed point
     40   4    not_before_s     Unix time [s]
     44   4    not_after_s      Unix time [s], >= not_before_s
     48   1    min_speed_raw    lowest zone speed the RSU may ask for = raw / 2 [km/h], <= 240
     49   2    max_length_raw   longest zone the RSU may ask for = raw / 10 [m]
     51   4    region_lat_raw   centre of the region the RSU may name positions in,
     55   4    region_lon_raw     as the geometry block's (1e-7 degree); both unknown: no region
     59   2    region_radius_m  its radius [m] (IEEE 1609.2 CircularRegion), 1 .. 65535;
                                0 exactly when there is no region
     61  64    signature        root's ECDSA P-256/SHA-256 over bytes 0..60, r || s
    125   2    CRC

The certificate names no issuer: the 8 bytes an issuer id took are the
region's. A verifier tries its trusted roots in turn (an authority has one
or two), so an unknown root costs it one signature check per trusted root.

Revocation (90 + 8 n bytes, n = 0..4: at most 122, within a 127-byte frame),
shaped like an X.509 CRL (RFC 5280, 5.1.2.4-5: thisUpdate, nextUpdate)::

    off     size  field
      0      3    header (T = 0x4)
      3      8    issuer_id        the root that signs it (first 8 bytes of SHA-256 of its
                                   compressed public key)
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
import struct
from dataclasses import dataclass
from typing import Any, Final, NamedTuple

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
    ZoneOutsideRegionError,
)
from rfbump.protocol.crc import CRC_BYTES, crc16_ccitt_false
from rfbump.protocol.position import (
    LAT_RAW_UNKNOWN,
    LON_RAW_UNKNOWN,
    distance_m,
    grid_raw,
    position_deg,
    position_problem,
    position_raw,
)

MAGIC: Final = b"RB"
VERSION: Final = 3
SUPPORTED_VERSIONS: Final = (VERSION,)
#: Why a retired version is refused (said in the error).
_RETIRED: Final = {
    1: "version 1 named certificates by another digest than HashedId8 and had revocations "
    "without a next update; re-issue certificates and revocations with this rfbump",
    2: "version 2 beacons did not say where their zone is and its certificates had no "
    "region (another layout); re-issue certificates and update the RSU with this rfbump",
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
    GEOMETRY = 0x5
    MARKER = 0x6


class Profile(enum.Enum):
    """A beacon's protection: ``compact`` (CRC only) or ``secured`` (signed)."""

    COMPACT = "compact"
    SECURED = "secured"


# ---------------------------------------------------------------- raw layout
# Beacon body after the header: rsu_id, seq, time_ms (hi 16, lo 32), speed_raw,
# length_raw, offset_raw, bearing_raw, valid_for_ms, flags.
_BODY = struct.Struct(">IIHIBHhHIB")
BODY_BYTES: Final = _BODY.size  # 26
# Geometry block: zone_lat_raw, zone_lon_raw, rsu_lat_raw, rsu_lon_raw, marker_raw.
_GEOMETRY = struct.Struct(">iiiiH")
GEOMETRY_BLOCK_BYTES: Final = _GEOMETRY.size  # 18
BEACON_TBS_COMPACT_BYTES: Final = HEADER_BYTES + BODY_BYTES  # 29
COMPACT_BEACON_BYTES: Final = BEACON_TBS_COMPACT_BYTES + CRC_BYTES  # 31
_SECURED_GEOMETRY_AT: Final = BEACON_TBS_COMPACT_BYTES  # 29
_SECURED_DIGEST_AT: Final = _SECURED_GEOMETRY_AT + GEOMETRY_BLOCK_BYTES  # 47
BEACON_TBS_SECURED_BYTES: Final = _SECURED_DIGEST_AT + DIGEST_BYTES  # 55
SECURED_BEACON_BYTES: Final = BEACON_TBS_SECURED_BYTES + SIGNATURE_BYTES + CRC_BYTES  # 121

# Geometry frame after the header: rsu_id, time_mod_ms; then the geometry block.
_GEOMETRY_HEAD = struct.Struct(">IH")
GEOMETRY_FRAME_BYTES: Final = (
    HEADER_BYTES + _GEOMETRY_HEAD.size + GEOMETRY_BLOCK_BYTES + CRC_BYTES
)  # 29
# Marker frame after the header: rsu_id, distance_raw, seq.
_MARKER = struct.Struct(">IHBHH")
MARKER_FRAME_BYTES: Final = HEADER_BYTES + _MARKER.size + CRC_BYTES  # 16

# Certificate after the header: rsu_id, public key, not_before_s, not_after_s,
# min_speed_raw, max_length_raw, region_lat_raw, region_lon_raw, region_radius_m.
_CERT = struct.Struct(">I33sIIBHiiH")
CERT_TBS_BYTES: Final = HEADER_BYTES + _CERT.size  # 61
CERTIFICATE_BYTES: Final = CERT_TBS_BYTES + SIGNATURE_BYTES + CRC_BYTES  # 127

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
    FrameType.GEOMETRY: GEOMETRY_FRAME_BYTES,
    FrameType.MARKER: MARKER_FRAME_BYTES,
}
TYPE_NAME: Final = {
    FrameType.BEACON_COMPACT: "compact beacon",
    FrameType.BEACON_SECURED: "secured beacon",
    FrameType.CERTIFICATE: "certificate",
    FrameType.REVOCATION: "revocation",
    FrameType.GEOMETRY: "geometry",
    FrameType.MARKER: "marker",
}

# Scales between raw integers and physical values.
SPEED_RAW_PER_KMH: Final = 2  # 0.5 km/h resolution
LENGTH_RAW_PER_M: Final = 10  # 0.1 m resolution
BEARING_RAW_PER_DEG: Final = 100  # 0.01 degree resolution
SPEED_RAW_MAX: Final = 240  # 120 km/h
BEARING_RAW_MAX: Final = 35999
BEARING_RAW_BOTH: Final = 0xFFFF
MARKER_RAW_NONE: Final = 0xFFFF
MARKER_RAW_MAX: Final = 0xFFFE  # 6553.4 m
#: A marker group's lead marker stands this far before the marker the beacon
#: announces (along the served direction) and its frames say so: a vehicle on
#: the served carriageway passes the lead first, one on the other carriageway
#: last, so the order of the two passes gives the direction of travel, as a
#: balise group does for a train [m]. Under the wrong carriageway the two fixes
#: disagree by twice this; it must be many times a pass's deviation at speed
#: (1-4 m on the drawn sites) and its detector's tail (3 % of passes at 4
#: deviations): at 10 m a vehicle on the other carriageway was left at about
#: the envelope's own risk, 1e-4, and braked for a zone it would never reach.
MARKER_LEAD_M: Final = 25.0
TIME_MOD_MS: Final = 1 << 16  # a geometry frame's time, modulo this [ms]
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

#: The geometry fields, as Beacon and GeometryFrame name them.
GEOMETRY_FIELDS: Final = (
    "zone_lat_deg",
    "zone_lon_deg",
    "rsu_lat_deg",
    "rsu_lon_deg",
    "marker_distance_m",
)
#: Geometry unknown: no position, no marker.
NO_GEOMETRY: Final[dict[str, Any]] = dict.fromkeys(GEOMETRY_FIELDS)
_RAW_NO_GEOMETRY: Final = (
    LAT_RAW_UNKNOWN,
    LON_RAW_UNKNOWN,
    LAT_RAW_UNKNOWN,
    LON_RAW_UNKNOWN,
    MARKER_RAW_NONE,
)


# ------------------------------------------------------------ physical values
def _on_grid(name: str, value: float, per_unit: int, lo_raw: int, hi_raw: int, unit: str) -> int:
    """Return the raw integer of ``value`` on a grid of ``1/per_unit``, or raise."""
    allowed = (
        f"multiples of {1 / per_unit:g} {unit} in [{lo_raw / per_unit:g}, {hi_raw / per_unit:g}]"
    )
    return grid_raw(name, value, per_unit, lo_raw, hi_raw, allowed)


def _int_in(name: str, value: object, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ParameterError(name, value, f"integer in [{lo}, {hi}]")
    return value


def _geometry_to_raw(g: Any) -> tuple[int, int, int, int, int]:
    """The raw geometry block of a :class:`Beacon` or :class:`GeometryFrame`, or raise."""
    zone = position_raw("zone_lat_deg", g.zone_lat_deg, "zone_lon_deg", g.zone_lon_deg)
    rsu = position_raw("rsu_lat_deg", g.rsu_lat_deg, "rsu_lon_deg", g.rsu_lon_deg)
    if g.marker_distance_m is None:
        marker = MARKER_RAW_NONE
    else:
        marker = _on_grid("marker_distance_m", g.marker_distance_m, 10, 0, MARKER_RAW_MAX, "m")
    return (*zone, *rsu, marker)


def _check_geometry_raw(raw: tuple[int, int, int, int, int]) -> None:
    """Raise :class:`ValueOutOfRangeError` for a geometry block the format does not allow."""
    for prefix, lat, lon in (("zone_", raw[0], raw[1]), ("rsu_", raw[2], raw[3])):
        problem = position_problem(lat, lon)
        if problem is not None:
            field, value, allowed = problem
            raise ValueOutOfRangeError(prefix + field, value, allowed)
    if not 0 <= raw[4] <= U16_MAX:
        raise ValueOutOfRangeError("marker_raw", raw[4], f"0 .. {MARKER_RAW_MAX}, 0xffff = none")


def _set_geometry(obj: object, raw: tuple[int, int, int, int, int]) -> None:
    """Set the physical geometry fields of a frozen dataclass from a checked raw block."""
    setattr_ = object.__setattr__
    setattr_(obj, "zone_lat_deg", position_deg(raw[0], raw[1])[0])
    setattr_(obj, "zone_lon_deg", position_deg(raw[0], raw[1])[1])
    setattr_(obj, "rsu_lat_deg", position_deg(raw[2], raw[3])[0])
    setattr_(obj, "rsu_lon_deg", position_deg(raw[2], raw[3])[1])
    marker = None if raw[4] == MARKER_RAW_NONE else raw[4] / LENGTH_RAW_PER_M
    setattr_(obj, "marker_distance_m", marker)


def _has_geometry(g: Any) -> bool:
    return any(getattr(g, name) is not None for name in GEOMETRY_FIELDS)


def named_positions(g: Any) -> list[tuple[str, tuple[float, float]]]:
    """The positions a beacon or geometry frame names, as ``(fields, (lat, lon))``."""
    out = []
    for prefix in ("zone", "rsu"):
        lat, lon = getattr(g, f"{prefix}_lat_deg"), getattr(g, f"{prefix}_lon_deg")
        if lat is not None and lon is not None:
            out.append((f"{prefix}_lat_deg/{prefix}_lon_deg", (lat, lon)))
    return out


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
    zone_lat_deg, zone_lon_deg
        Where the zone starts, WGS84 [deg], at most 7 decimals (1e-7 degree),
        latitude in [-90, 90], longitude in (-180, 180]; both ``None``: unknown
        (the IVU places the zone by ``zone_offset_m``). Only the secured
        profile carries them (a compact RSU sends a :class:`GeometryFrame`).
    rsu_lat_deg, rsu_lon_deg
        Where the RSU's antenna stands, likewise.
    marker_distance_m
        How far the zone start lies beyond the RSU's marker along the served
        direction [m], multiple of 0.1 in [0, 6553.4]; ``None``: no marker.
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
    zone_lat_deg: float | None = None
    zone_lon_deg: float | None = None
    rsu_lat_deg: float | None = None
    rsu_lon_deg: float | None = None
    marker_distance_m: float | None = None

    def __post_init__(self) -> None:
        raw = _beacon_to_raw(self)
        # Normalize the floats to the exact value the wire carries, so that
        # decode(encode(b)) == b holds bit for bit.
        object.__setattr__(self, "zone_speed_kmh", raw.speed_raw / SPEED_RAW_PER_KMH)
        object.__setattr__(self, "zone_length_m", raw.length_raw / LENGTH_RAW_PER_M)
        object.__setattr__(self, "zone_offset_m", raw.offset_raw / LENGTH_RAW_PER_M)
        if self.bearing_deg is not None:
            object.__setattr__(self, "bearing_deg", raw.bearing_raw / BEARING_RAW_PER_DEG)
        _set_geometry(self, raw[-5:])

    @property
    def has_geometry(self) -> bool:
        """Whether the beacon names any position or a marker."""
        return _has_geometry(self)

    def without_geometry(self) -> Beacon:
        """This beacon with its geometry unknown (what a compact beacon can carry)."""
        return replace_beacon(self, **NO_GEOMETRY)

    def with_geometry(self, geometry: GeometryFrame) -> Beacon:
        """This beacon with the geometry of a :class:`GeometryFrame` (same RSU)."""
        if geometry.rsu_id != self.rsu_id:
            raise ParameterError("geometry.rsu_id", geometry.rsu_id, f"{self.rsu_id}")
        return replace_beacon(self, **{k: getattr(geometry, k) for k in GEOMETRY_FIELDS})

    def serves_heading(self, heading_deg: float, tolerance_deg: float = 45.0) -> bool:
        """Whether a vehicle heading ``heading_deg`` travels the carriageway this beacon serves.

        True when the beacon serves both carriageways (``bearing_deg is None``)
        or when the smallest angle between the heading and the bearing,
        :math:`|((h - b + 180) \\bmod 360) - 180|`, is at most ``tolerance_deg``.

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
    """A beacon as the raw integers on the wire (body, then the geometry block)."""

    rsu_id: int
    seq: int
    time_ms: int
    speed_raw: int
    length_raw: int
    offset_raw: int
    bearing_raw: int
    valid_for_ms: int
    flags: int
    zone_lat_raw: int = LAT_RAW_UNKNOWN
    zone_lon_raw: int = LON_RAW_UNKNOWN
    rsu_lat_raw: int = LAT_RAW_UNKNOWN
    rsu_lon_raw: int = LON_RAW_UNKNOWN
    marker_raw: int = MARKER_RAW_NONE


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
        *_geometry_to_raw(b),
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
    _check_geometry_raw(raw[-5:])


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
    _set_geometry(b, raw[-5:])
    return b


# ------------------------------------------------------- geometry and marker
@dataclass(frozen=True, slots=True)
class GeometryFrame:
    """Where a compact RSU's zone is: the geometry its compact beacons have no room for.

    Parameters
    ----------
    rsu_id
        The RSU, integer in [0, 2**32 - 1].
    time_mod_ms
        Generation time modulo 65536 [ms] (Unix epoch ms mod 2**16), integer.
    zone_lat_deg, zone_lon_deg, rsu_lat_deg, rsu_lon_deg, marker_distance_m
        As :class:`Beacon`'s.
    """

    rsu_id: int
    time_mod_ms: int
    zone_lat_deg: float | None = None
    zone_lon_deg: float | None = None
    rsu_lat_deg: float | None = None
    rsu_lon_deg: float | None = None
    marker_distance_m: float | None = None

    def __post_init__(self) -> None:
        _int_in("rsu_id", self.rsu_id, 0, U32_MAX)
        _int_in("time_mod_ms", self.time_mod_ms, 0, TIME_MOD_MS - 1)
        _set_geometry(self, _geometry_to_raw(self))

    @classmethod
    def of(cls, beacon: Beacon) -> GeometryFrame:
        """The geometry frame of a beacon's RSU, generated at the beacon's time."""
        return cls(
            beacon.rsu_id,
            beacon.time_ms % TIME_MOD_MS,
            **{k: getattr(beacon, k) for k in GEOMETRY_FIELDS},
        )

    @property
    def has_geometry(self) -> bool:
        """Whether the frame names any position or a marker."""
        return _has_geometry(self)

    def age_ms(self, now_ms: int) -> int:
        """Age at the receiver's ``now_ms`` [ms], in [-32768, 32767] (negative: ahead)."""
        return (now_ms - self.time_mod_ms + TIME_MOD_MS // 2) % TIME_MOD_MS - TIME_MOD_MS // 2

    def to_bytes(self) -> bytes:
        """The geometry frame (29 bytes)."""
        return _with_crc(
            _header(FrameType.GEOMETRY)
            + _GEOMETRY_HEAD.pack(self.rsu_id, self.time_mod_ms)
            + _GEOMETRY.pack(*_geometry_to_raw(self))
        )


@dataclass(frozen=True, slots=True)
class MarkerFrame:
    """What an RSU's marker says: how far beyond it the zone of its RSU starts.

    Parameters
    ----------
    rsu_id
        The RSU whose zone the marker leads to.
    distance_m
        Distance from the marker to the zone start along the served direction
        [m], multiple of 0.1 in [0, 6553.4].
    seq
        Counter, integer in [0, 65535], incremented per frame and wrapping.
    zone_speed_kmh, zone_length_m
        The zone's speed [km/h] (multiple of 0.5 in [0, 120]) and length [m]
        (multiple of 0.1 in [0, 6553.5]), as the RSU's beacon says them; by
        default the paper's zone, 6 km/h over 20 m.
    """

    rsu_id: int
    distance_m: float
    seq: int
    zone_speed_kmh: float = 6.0
    zone_length_m: float = 20.0

    def __post_init__(self) -> None:
        _int_in("rsu_id", self.rsu_id, 0, U32_MAX)
        raw = _on_grid("distance_m", self.distance_m, 10, 0, MARKER_RAW_MAX, "m")
        object.__setattr__(self, "distance_m", raw / LENGTH_RAW_PER_M)
        _int_in("seq", self.seq, 0, U16_MAX)
        speed = _on_grid("zone_speed_kmh", self.zone_speed_kmh, 2, 0, SPEED_RAW_MAX, "km/h")
        object.__setattr__(self, "zone_speed_kmh", speed / SPEED_RAW_PER_KMH)
        length = _on_grid("zone_length_m", self.zone_length_m, 10, 0, U16_MAX, "m")
        object.__setattr__(self, "zone_length_m", length / LENGTH_RAW_PER_M)

    def to_bytes(self) -> bytes:
        """The marker frame (16 bytes)."""
        raw = round(self.distance_m * LENGTH_RAW_PER_M)
        speed = round(self.zone_speed_kmh * SPEED_RAW_PER_KMH)
        length = round(self.zone_length_m * LENGTH_RAW_PER_M)
        body = _MARKER.pack(self.rsu_id, raw, speed, length, self.seq)
        return _with_crc(_header(FrameType.MARKER) + body)


# --------------------------------------------------------------- certificates
@dataclass(frozen=True, slots=True)
class Region:
    """A circle on the ground where a certificate lets its RSU name positions.

    IEEE 1609.2's ``CircularRegion`` (clause 6.4.17): a centre as a
    ``TwoDLocation`` and a radius in whole metres.

    Parameters
    ----------
    lat_deg, lon_deg
        The centre, WGS84 [deg], at most 7 decimals; latitude in [-90, 90],
        longitude in (-180, 180].
    radius_m
        The radius [m], a whole number in [1, 65535].
    """

    lat_deg: float
    lon_deg: float
    radius_m: float

    def __post_init__(self) -> None:
        lat, lon = position_raw("region.lat_deg", self.lat_deg, "region.lon_deg", self.lon_deg)
        radius = _on_grid("region.radius_m", self.radius_m, 1, 1, U16_MAX, "m")
        object.__setattr__(self, "lat_deg", position_deg(lat, lon)[0])
        object.__setattr__(self, "lon_deg", position_deg(lat, lon)[1])
        object.__setattr__(self, "radius_m", float(radius))

    def distance_m(self, lat_deg: float, lon_deg: float) -> float:
        """Distance [m] of a position from the centre (:mod:`rfbump.protocol.position`)."""
        return distance_m(self.lat_deg, self.lon_deg, lat_deg, lon_deg)

    def contains(self, lat_deg: float, lon_deg: float) -> bool:
        """Whether the position lies within the radius of the centre."""
        return self.distance_m(lat_deg, lon_deg) <= self.radius_m

    def check(self, positions: Any) -> None:
        """Raise :class:`~rfbump.errors.ZoneOutsideRegionError` unless every position
        a :class:`Beacon` (or RSU settings) names lies in the region, and, when it is
        enabled, it names its zone's (a disabled beacon that names nothing asks for
        nothing anywhere)."""
        centre = (self.lat_deg, self.lon_deg)
        if positions.zone_lat_deg is None and getattr(positions, "enabled", True):
            raise ZoneOutsideRegionError("zone_lat_deg", None, None, centre, self.radius_m)
        for field, (lat, lon) in named_positions(positions):
            d = self.distance_m(lat, lon)
            if d > self.radius_m:
                raise ZoneOutsideRegionError(field, (lat, lon), d, centre, self.radius_m)


def _region_raw(region: Region | None) -> tuple[int, int, int]:
    if region is None:
        return LAT_RAW_UNKNOWN, LON_RAW_UNKNOWN, 0
    lat, lon = position_raw("region.lat_deg", region.lat_deg, "region.lon_deg", region.lon_deg)
    return lat, lon, round(region.radius_m)


@dataclass(frozen=True, slots=True)
class Permissions:
    """What a certificate lets its RSU ask for.

    Parameters
    ----------
    min_zone_speed_kmh
        Lowest zone speed the RSU may announce [km/h], multiple of 0.5 in [0, 120].
    max_zone_length_m
        Longest zone the RSU may announce [m], multiple of 0.1 in [0, 6553.5].
    region
        Where the RSU may name positions (its zone start and its own), or
        ``None`` for anywhere. An enabled beacon under a certificate with a
        region must name its zone's position.
    """

    min_zone_speed_kmh: float
    max_zone_length_m: float
    region: Region | None = None

    def __post_init__(self) -> None:
        s = _on_grid("min_zone_speed_kmh", self.min_zone_speed_kmh, 2, 0, SPEED_RAW_MAX, "km/h")
        n = _on_grid("max_zone_length_m", self.max_zone_length_m, 10, 0, U16_MAX, "m")
        object.__setattr__(self, "min_zone_speed_kmh", s / SPEED_RAW_PER_KMH)
        object.__setattr__(self, "max_zone_length_m", n / LENGTH_RAW_PER_M)
        if self.region is not None and not isinstance(self.region, Region):
            raise ParameterError("region", self.region, "a Region or None")

    def permits(self, zone_speed_kmh: float, zone_length_m: float) -> bool:
        """Whether a beacon asking for this speed and zone length is within the permissions."""
        return zone_speed_kmh >= self.min_zone_speed_kmh and zone_length_m <= self.max_zone_length_m

    def check(self, beacon: Beacon) -> None:
        """Raise :class:`~rfbump.errors.PermissionExceededError` if ``beacon`` asks for more.

        A disabled beacon asks for no speed or zone; the positions it names
        must lie in the region all the same (:class:`~rfbump.errors.ZoneOutsideRegionError`).
        The verifier refuses such a beacon; ``rfbump beacon encode`` refuses to sign one.
        """
        if self.region is not None:
            self.region.check(beacon)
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
    rsu_id
        The RSU this certificate is for.
    public_key
        The RSU's P-256 public key as a 33-byte SEC 1 compressed point.
    not_before_s, not_after_s
        Validity period, Unix time [s], inclusive.
    permissions
        The lowest speed and longest zone the RSU may ask for, and the region.
    signature
        The root's ECDSA P-256/SHA-256 signature over :attr:`tbs`, raw r || s (64 bytes).
        The certificate does not name its root: a verifier finds it among the
        roots it trusts by the signature.
    """

    rsu_id: int
    public_key: bytes
    not_before_s: int
    not_after_s: int
    permissions: Permissions
    signature: bytes

    def __post_init__(self) -> None:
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
        """The to-be-signed bytes: the frame's bytes 0..60 (header to region)."""
        return cert_tbs(
            self.rsu_id, self.public_key, self.not_before_s, self.not_after_s, self.permissions
        )

    @property
    def digest(self) -> bytes:
        """The HashedId8 beacons carry: SHA-256 over the 127-byte frame, last 8 bytes."""
        return hashed_id8(self.to_bytes())

    def valid_at(self, time_ms: int) -> bool:
        """Whether ``time_ms`` [ms] lies in the validity period."""
        return self.not_before_s * 1000 <= time_ms <= self.not_after_s * 1000 + 999

    def to_bytes(self) -> bytes:
        """The certificate frame (127 bytes)."""
        return _with_crc(self.tbs + self.signature)


def hashed_id8(encoded: bytes) -> bytes:
    """IEEE 1609.2 HashedId8: the low-order (last) 8 bytes of SHA-256 over ``encoded``."""
    return hashlib.sha256(encoded).digest()[-DIGEST_BYTES:]


def cert_tbs(
    rsu_id: int,
    public_key: bytes,
    not_before_s: int,
    not_after_s: int,
    permissions: Permissions,
) -> bytes:
    """Pack a certificate's to-be-signed bytes (header to region, 61 bytes)."""
    return _header(FrameType.CERTIFICATE) + _CERT.pack(
        rsu_id,
        public_key,
        not_before_s,
        not_after_s,
        round(permissions.min_zone_speed_kmh * SPEED_RAW_PER_KMH),
        round(permissions.max_zone_length_m * LENGTH_RAW_PER_M),
        *_region_raw(permissions.region),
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
    for closed test sites; a verifier refuses it unless told otherwise. It has
    no room for the geometry: a beacon that names any is refused here (send
    ``beacon.without_geometry()`` and ``GeometryFrame.of(beacon)``), so that no
    geometry is silently dropped.
    """
    for name in GEOMETRY_FIELDS:
        value = getattr(beacon, name)
        if value is not None:
            raise ParameterError(
                name, value, "None in a compact beacon (its geometry goes in a geometry frame)"
            )
    return _with_crc(_HEADER_COMPACT + pack_beacon_body(beacon))


def secured_tbs(beacon: Beacon, signer_digest: bytes) -> bytes:
    """The bytes a secured beacon's signature covers (header, body, geometry, digest; 55 bytes)."""
    if len(signer_digest) != DIGEST_BYTES:
        raise ParameterError("signer_digest", signer_digest, f"{DIGEST_BYTES} bytes")
    r = beacon.to_raw()
    return _HEADER_SECURED + pack_beacon_body(beacon) + _GEOMETRY.pack(*r[-5:]) + signer_digest


def assemble_secured(tbs: bytes, signature: bytes) -> bytes:
    """Append a raw r || s signature and the CRC to a secured beacon's signed bytes."""
    if len(tbs) != BEACON_TBS_SECURED_BYTES or len(signature) != SIGNATURE_BYTES:
        raise ParameterError(
            "signature", signature, f"{SIGNATURE_BYTES} bytes after {BEACON_TBS_SECURED_BYTES}"
        )
    return _with_crc(tbs + signature)


Message = Beacon | Certificate | Revocation | GeometryFrame | MarkerFrame


@dataclass(frozen=True, slots=True)
class ParsedFrame:
    """A frame that passed the codec's checks, with the parts a verifier needs.

    Attributes
    ----------
    frame_type
        The header's frame type.
    message
        The decoded content: a :class:`Beacon`, :class:`Certificate`,
        :class:`Revocation`, :class:`GeometryFrame` or :class:`MarkerFrame`.
    signed_bytes
        The bytes the signature covers (empty for a frame without one).
    signature
        The raw r || s signature (empty for a frame without one).
    signer_digest
        For a secured beacon, its certificate's digest; for a revocation, its
        issuer id; empty for the others (a certificate names no issuer).
    """

    frame_type: FrameType
    message: Message
    signed_bytes: bytes
    signature: bytes
    signer_digest: bytes

    @property
    def profile(self) -> Profile | None:
        """The beacon's profile, or ``None`` for a frame that is not a beacon."""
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
    name = TYPE_NAME[frame_type]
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
    if frame_type is FrameType.GEOMETRY:
        return _parse_geometry(data)
    if frame_type is FrameType.MARKER:
        return _parse_marker(data)
    return _parse_revocation(data, count)


def _parse_beacon(data: bytes, frame_type: FrameType) -> ParsedFrame:
    (rsu_id, seq, t_hi, t_lo, speed, length, offset, bearing, valid_for, flags) = _BODY.unpack_from(
        data, HEADER_BYTES
    )
    secured = frame_type is FrameType.BEACON_SECURED
    geometry = _GEOMETRY.unpack_from(data, _SECURED_GEOMETRY_AT) if secured else _RAW_NO_GEOMETRY
    t_ms = (t_hi << 32) | t_lo
    raw = BeaconRaw(rsu_id, seq, t_ms, speed, length, offset, bearing, valid_for, flags, *geometry)
    _check_beacon_raw(raw)
    beacon = _beacon_from_checked_raw(raw)
    if not secured:
        return ParsedFrame(frame_type, beacon, b"", b"", b"")
    tbs = data[:BEACON_TBS_SECURED_BYTES]
    return ParsedFrame(
        frame_type,
        beacon,
        tbs,
        data[BEACON_TBS_SECURED_BYTES : BEACON_TBS_SECURED_BYTES + SIGNATURE_BYTES],
        tbs[_SECURED_DIGEST_AT:],
    )


def _parse_geometry(data: bytes) -> ParsedFrame:
    rsu_id, time_mod = _GEOMETRY_HEAD.unpack_from(data, HEADER_BYTES)
    raw = _GEOMETRY.unpack_from(data, HEADER_BYTES + _GEOMETRY_HEAD.size)
    _check_geometry_raw(raw)
    frame = object.__new__(GeometryFrame)
    object.__setattr__(frame, "rsu_id", rsu_id)
    object.__setattr__(frame, "time_mod_ms", time_mod)
    _set_geometry(frame, raw)
    return ParsedFrame(FrameType.GEOMETRY, frame, b"", b"", b"")


def _parse_marker(data: bytes) -> ParsedFrame:
    rsu_id, distance, speed, length, seq = _MARKER.unpack_from(data, HEADER_BYTES)
    if distance > MARKER_RAW_MAX:
        raise ValueOutOfRangeError("distance_raw", distance, f"0 .. {MARKER_RAW_MAX}")
    if speed > SPEED_RAW_MAX:
        raise ValueOutOfRangeError("speed_raw", speed, _ALLOWED_SPEED)
    frame = MarkerFrame(
        rsu_id,
        distance / LENGTH_RAW_PER_M,
        seq,
        speed / SPEED_RAW_PER_KMH,
        length / LENGTH_RAW_PER_M,
    )
    return ParsedFrame(FrameType.MARKER, frame, b"", b"", b"")


def _parse_certificate(data: bytes) -> ParsedFrame:
    (rsu_id, public_key, not_before, not_after, speed, length, r_lat, r_lon, radius) = (
        _CERT.unpack_from(data, HEADER_BYTES)
    )
    if public_key[0] not in (2, 3):
        raise ValueOutOfRangeError("public_key[0]", public_key[0], "2 or 3 (compressed point)")
    if not_after < not_before:
        raise ValueOutOfRangeError("not_after_s", not_after, f">= not_before_s ({not_before})")
    if speed > SPEED_RAW_MAX:
        raise ValueOutOfRangeError("min_speed_raw", speed, _ALLOWED_SPEED)
    problem = position_problem(r_lat, r_lon)
    if problem is not None:
        raise ValueOutOfRangeError("region_" + problem[0], problem[1], problem[2])
    lat, lon = position_deg(r_lat, r_lon)
    if lat is None or lon is None:
        if radius != 0:
            raise ValueOutOfRangeError("region_radius_m", radius, "0 when there is no region")
        region = None
    else:
        if radius == 0:
            raise ValueOutOfRangeError("region_radius_m", radius, f"1 .. {U16_MAX} with a centre")
        region = Region(lat, lon, float(radius))
    signature = data[CERT_TBS_BYTES : CERT_TBS_BYTES + SIGNATURE_BYTES]
    cert = Certificate(
        rsu_id,
        public_key,
        not_before,
        not_after,
        Permissions(speed / SPEED_RAW_PER_KMH, length / LENGTH_RAW_PER_M, region),
        signature,
    )
    return ParsedFrame(FrameType.CERTIFICATE, cert, data[:CERT_TBS_BYTES], signature, b"")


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


def decode_frame(data: bytes | bytearray | memoryview) -> Message:
    """Decode one frame of any type (checks format and CRC, not signatures).

    Decoding says nothing about authenticity: use
    :class:`rfbump.protocol.Verifier` before acting on a beacon.
    """
    return parse_frame(data).message


def replace_beacon(beacon: Beacon, **changes: object) -> Beacon:
    """Return a copy of ``beacon`` with fields replaced (validated again)."""
    return dataclasses.replace(beacon, **changes)  # type: ignore[arg-type]
