"""rfbump.protocol: the beacon on the air.

Frame format and codec (:mod:`~rfbump.protocol.frame`, layout drawn there),
its CRC (:mod:`~rfbump.protocol.crc`), keys, signatures and certificates
(:mod:`~rfbump.protocol.crypto`), and the IVU's :class:`Verifier`
(:mod:`~rfbump.protocol.verifier`).

Typical use::

    from rfbump import protocol as p

    # road authority, once (the region is optional: where the RSU may name zones)
    root = p.generate_private_key()
    cert = p.issue_certificate(root, rsu_id=7, rsu_public_key=rsu_key,
                               not_before_s=t0, not_after_s=t1,
                               permissions=p.Permissions(6.0, 20.0,
                                                         p.Region(6.4541, 3.3947, 2000)))
    # RSU, 10 times a second (and cert.to_bytes() about once a second)
    signer = p.Signer(rsu_key, cert)
    frame = p.encode_beacon(p.Beacon(rsu_id=7, seq=n, time_ms=now_ms, zone_speed_kmh=6.0,
                                     zone_length_m=20.0, zone_offset_m=80.0,
                                     valid_until_ms=now_ms + 60_000, bearing_deg=92.5,
                                     zone_lat_deg=6.4540312, zone_lon_deg=3.3954877,
                                     rsu_lat_deg=6.4540591, rsu_lon_deg=3.3947683), signer)
    # IVU, for every frame heard (position: its own GNSS fix, when it has one)
    verifier = p.Verifier([root.public_key()])
    message = verifier.process(frame, now_ms, position=(lat, lon))
    # Beacon | Certificate | Revocation | GeometryFrame | MarkerFrame
"""

from rfbump.protocol.crc import CRC_CHECK_VALUE, CRC_NAME, crc16_ccitt_false
from rfbump.protocol.crypto import (
    PrivateKey,
    PublicKey,
    Signer,
    certificate_to_pem,
    check_certificate,
    encode_beacon,
    generate_private_key,
    is_low_s,
    issue_certificate,
    issue_revocation,
    key_id,
    load_certificate,
    load_private_key_pem,
    load_public_key_pem,
    private_key_from_int,
    private_key_to_pem,
    public_key_bytes,
    public_key_from_bytes,
    public_key_to_pem,
    sign,
    verify_signature,
)
from rfbump.protocol.frame import (
    CERTIFICATE_BYTES,
    COMPACT_BEACON_BYTES,
    COMPACT_PAYLOAD_LIMIT,
    GEOMETRY_FIELDS,
    GEOMETRY_FRAME_BYTES,
    MARKER_FRAME_BYTES,
    MARKER_LEAD_M,
    SECURED_BEACON_BYTES,
    SECURED_FRAME_LIMIT,
    Beacon,
    BeaconRaw,
    Certificate,
    FrameType,
    GeometryFrame,
    MarkerFrame,
    ParsedFrame,
    Permissions,
    Profile,
    Region,
    Revocation,
    decode_frame,
    encode_compact,
    parse_frame,
    revocation_bytes,
)
from rfbump.protocol.position import distance_m
from rfbump.protocol.verifier import (
    DEFAULT_MAX_ZONE_DISTANCE_M,
    ReplayWindow,
    Tolerances,
    Verifier,
)

__all__ = [
    "CERTIFICATE_BYTES",
    "COMPACT_BEACON_BYTES",
    "COMPACT_PAYLOAD_LIMIT",
    "CRC_CHECK_VALUE",
    "CRC_NAME",
    "DEFAULT_MAX_ZONE_DISTANCE_M",
    "GEOMETRY_FIELDS",
    "GEOMETRY_FRAME_BYTES",
    "MARKER_FRAME_BYTES",
    "MARKER_LEAD_M",
    "SECURED_BEACON_BYTES",
    "SECURED_FRAME_LIMIT",
    "Beacon",
    "BeaconRaw",
    "Certificate",
    "FrameType",
    "GeometryFrame",
    "MarkerFrame",
    "ParsedFrame",
    "Permissions",
    "PrivateKey",
    "Profile",
    "PublicKey",
    "Region",
    "ReplayWindow",
    "Revocation",
    "Signer",
    "Tolerances",
    "Verifier",
    "certificate_to_pem",
    "check_certificate",
    "crc16_ccitt_false",
    "decode_frame",
    "distance_m",
    "encode_beacon",
    "encode_compact",
    "generate_private_key",
    "is_low_s",
    "issue_certificate",
    "issue_revocation",
    "key_id",
    "load_certificate",
    "load_private_key_pem",
    "load_public_key_pem",
    "parse_frame",
    "private_key_from_int",
    "private_key_to_pem",
    "public_key_bytes",
    "public_key_from_bytes",
    "public_key_to_pem",
    "revocation_bytes",
    "sign",
    "verify_signature",
]
