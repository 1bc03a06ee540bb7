"""The codec: layout, sizes, raw/physical values, and each decode error."""

from __future__ import annotations

import struct

import pytest
from protocol_support import T0_MS, make_beacon, with_crc

from rfbump import errors
from rfbump import protocol as p
from rfbump.protocol import frame as f

#: The golden vectors of protocol version 1 (the format before HashedId8), kept to check
#: that old frames are refused clearly.
OLD_V1_FRAMES = {
    "beacon_secured": (
        "524212000000070000000101a3185c50000c00c8032024220000ea6001840774dce1d28d55f087c4"
        "bc405e0fe21ab2b5aa6f01d31062075a9f5de894c31c01a1470c6716f095ca1408dddc2c10f87e79"
        "e28b58f0e780d7097ddcf6e97ed6276cd9d2a1f61fe39b"
    ),
    "certificate": (
        "524213c790e7a37fcbfd1d0000000702b20fbdbf9ecb73d8149dee2c5940a1ea3e43c6b104f56427"
        "caf163436005cabd6ab13b806be268800c00c8f0118b60b96e920e66b765e122e915ecbeb5f825c1"
        "033be50492312503df65c378068641752893b7b613d83a37c79a51f44df0a3be0ab6fec3889dcd7f"
        "364f265185"
    ),
    "revocation": (
        "524214c790e7a37fcbfd1d01a3185c500002840774dce1d28d550123456789abcdef008db775f150"
        "2684671befeefe78d01c02dfadd2e71c8fa33308b6f659274dd2f69843590555a67e0214aaf037ae"
        "57c5837df7cd9be1cb2c5c65637e2ecbfaa6cedd"
    ),
}
#: The golden vectors of protocol version 2 (no geometry, certificates with an issuer id
#: and no region), kept to check that they are refused clearly.
OLD_V2_FRAMES = {
    "beacon_secured": (
        "524222000000070000000101a3185c50000c00c8032024220000ea600151f42ca7450c3610d6ee26"
        "96fc121c9e7dbe97c6b607eec487cd4fd5f7306bd13ee908105398ca497f6bb2a33f0c5b7dced7be"
        "0e70acb50c482b47dc406ab83b1f346400a3a47c3b4c69"
    ),
    "certificate": (
        "524223c790e7a37fcbfd1d0000000702b20fbdbf9ecb73d8149dee2c5940a1ea3e43c6b104f56427"
        "caf163436005cabd6ab13b806be268800c00c8c8632957f2aa9b9da6ac114c1fb4043eb2dd3b9472"
        "2c3d3ad88ec08fa205b2d13994477b458601577a1a77d33744f40df78a86c2d44e5ec9f2fd8644d3"
        "9fd4b331ab"
    ),
    "revocation": (
        "524224c790e7a37fcbfd1d01a3185c500001a33c68d4000251f42ca7450c36100123456789abcdef"
        "fc55d10b50b9dc64ca0daf7cd9b799f3ac5e34727f5e9c3629a22c190c33bb0e4def5818dab48959"
        "527a42e951a585dd4986080632e51a326ee082f5a7e7ac6f9555"
    ),
    "beacon_compact": "524221deadbeefee6b280001a3185c507b18ffff8000ffffffffffff0204a0",
}


def test_crc_is_ccitt_false_with_its_check_value() -> None:
    assert p.crc16_ccitt_false(b"123456789") == 0x29B1 == p.CRC_CHECK_VALUE
    assert p.CRC_NAME == "CRC-16/CCITT-FALSE"


def test_profiles_fit_their_radio_limits(signer: p.Signer, root_key: p.PrivateKey) -> None:
    b = make_beacon()
    assert len(p.encode_beacon(b)) == p.COMPACT_BEACON_BYTES == 31
    assert p.COMPACT_BEACON_BYTES <= p.COMPACT_PAYLOAD_LIMIT == 32
    assert len(p.encode_beacon(b, signer)) == p.SECURED_BEACON_BYTES == 121
    assert len(signer.certificate_frame()) == p.CERTIFICATE_BYTES == 127
    assert p.GEOMETRY_FRAME_BYTES == 29 <= p.COMPACT_PAYLOAD_LIMIT
    assert p.MARKER_FRAME_BYTES == 16 <= p.COMPACT_PAYLOAD_LIMIT
    rev = p.issue_revocation(
        root_key, (b"\x01" * 8,) * 4, this_update_ms=T0_MS, next_update_ms=T0_MS + 3_600_000
    )
    assert len(rev.to_bytes()) == p.revocation_bytes(4) == 122
    for size in (p.SECURED_BEACON_BYTES, p.CERTIFICATE_BYTES, p.revocation_bytes(4)):
        assert size <= p.SECURED_FRAME_LIMIT == 127


def test_compact_layout_byte_by_byte() -> None:
    b = make_beacon(bearing_deg=None, test_mode=True)
    frame = p.encode_compact(b)
    assert frame[:3] == b"RB\x31"
    body = struct.unpack(">IIHIBHhHIB", frame[3:29])
    assert body == (7, 100, T0_MS >> 32, T0_MS & 0xFFFFFFFF, 12, 200, 800, 0xFFFF, 60_000, 0b11)
    assert int.from_bytes(frame[29:], "big") == p.crc16_ccitt_false(frame[:29])


def test_raw_and_physical_values_are_kept_apart() -> None:
    b = make_beacon(zone_speed_kmh=6.5, zone_length_m=20.3, zone_offset_m=-12.5, bearing_deg=359.99)
    raw = b.to_raw()
    assert (raw.speed_raw, raw.length_raw, raw.offset_raw, raw.bearing_raw) == (
        13,
        203,
        -125,
        35999,
    )
    assert raw.valid_for_ms == 60_000
    assert p.Beacon.from_raw(raw) == b
    assert p.decode_frame(p.encode_compact(b)) == b


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("zone_speed_kmh", 6.3),
        ("zone_speed_kmh", 120.5),
        ("zone_speed_kmh", -0.5),
        ("zone_speed_kmh", float("nan")),
        ("zone_length_m", 6553.6),
        ("zone_length_m", 0.05),
        ("zone_offset_m", 3276.8),
        ("bearing_deg", 360.0),
        ("rsu_id", 2**32),
        ("seq", -1),
        ("time_ms", 2**48),
        ("valid_until_ms", T0_MS - 1),
        ("valid_until_ms", T0_MS + 2**32),
        ("enabled", 1),
    ],
)
def test_beacon_rejects_values_the_wire_cannot_carry(field: str, value: object) -> None:
    with pytest.raises(errors.ParameterError) as info:
        make_beacon(**{field: value})
    assert info.value.name == field


def test_near_grid_values_are_normalized_to_the_wire_value() -> None:
    assert make_beacon(zone_speed_kmh=6.0000000001).zone_speed_kmh == 6.0
    assert make_beacon(zone_length_m=0.1 + 0.2).zone_length_m == 0.3


@pytest.mark.parametrize("n", [0, 1, 2])
def test_header_truncation(n: int) -> None:
    with pytest.raises(errors.TruncatedFrameError):
        p.parse_frame(b"RB\x31"[:n])


def test_bad_magic() -> None:
    frame = bytearray(p.encode_compact(make_beacon()))
    frame[0] = ord("X")
    with pytest.raises(errors.BadMagicError):
        p.parse_frame(bytes(frame))


def test_unsupported_version() -> None:
    frame = bytearray(p.encode_compact(make_beacon()))
    frame[2] = 0x41
    with pytest.raises(errors.UnsupportedVersionError) as info:
        p.parse_frame(with_crc(bytes(frame[:-2])))
    assert info.value.version == 4


@pytest.mark.parametrize("name", ["beacon_secured", "certificate", "revocation"])
def test_a_version_1_frame_is_refused_with_a_clear_error(name: str) -> None:
    """Frames of the format before HashedId8 digests (the old golden vectors) are refused
    in one line that says why, not misread."""
    old = bytes.fromhex(OLD_V1_FRAMES[name])
    with pytest.raises(errors.UnsupportedVersionError) as info:
        p.parse_frame(old)
    assert info.value.version == 1
    assert "HashedId8" in str(info.value)


@pytest.mark.parametrize("name", sorted(OLD_V2_FRAMES))
def test_a_version_2_frame_is_refused_with_a_clear_error(name: str) -> None:
    """Frames of the format before the geometry (the version 2 golden vectors) are
    refused in one line that says why, not misread."""
    old = bytes.fromhex(OLD_V2_FRAMES[name])
    with pytest.raises(errors.UnsupportedVersionError) as info:
        p.parse_frame(old)
    assert info.value.version == 2
    assert "where their zone is" in str(info.value)


def test_unknown_frame_type() -> None:
    frame = bytearray(p.encode_compact(make_beacon()))
    frame[2] = 0x3F
    with pytest.raises(errors.UnknownFrameTypeError):
        p.parse_frame(bytes(frame))


def test_too_long_and_too_short() -> None:
    frame = p.encode_compact(make_beacon())
    with pytest.raises(errors.FrameLengthError) as info:
        p.parse_frame(frame + b"\x00")
    assert not isinstance(info.value, errors.TruncatedFrameError)
    with pytest.raises(errors.TruncatedFrameError):
        p.parse_frame(frame[:-1])


def test_crc_mismatch() -> None:
    frame = bytearray(p.encode_compact(make_beacon()))
    frame[10] ^= 0x40
    with pytest.raises(errors.CrcMismatchError):
        p.parse_frame(bytes(frame))


@pytest.mark.parametrize(
    ("offset", "fmt", "value", "field"),
    [
        (17, ">B", 241, "speed_raw"),
        (22, ">H", 36000, "bearing_raw"),
        (28, ">B", 0x04, "flags"),
    ],
)
def test_value_out_of_range(offset: int, fmt: str, value: int, field: str) -> None:
    frame = bytearray(p.encode_compact(make_beacon()))
    struct.pack_into(fmt, frame, offset, value)
    with pytest.raises(errors.ValueOutOfRangeError) as info:
        p.parse_frame(with_crc(bytes(frame[:-2])))
    assert info.value.field == field


def test_certificate_range_checks(certificate: p.Certificate) -> None:
    frame = bytearray(certificate.to_bytes())
    frame[7] = 4  # an uncompressed-point tag where a compressed point is required
    with pytest.raises(errors.ValueOutOfRangeError):
        p.parse_frame(with_crc(bytes(frame[:-2])))
    frame = bytearray(certificate.to_bytes())
    struct.pack_into(">I", frame, 44, 0)  # not_after before not_before
    with pytest.raises(errors.ValueOutOfRangeError):
        p.parse_frame(with_crc(bytes(frame[:-2])))


def test_revocation_count_checks(root_key: p.PrivateKey) -> None:
    frame = bytearray(
        p.issue_revocation(
            root_key, (b"\x02" * 8,), this_update_ms=T0_MS, next_update_ms=T0_MS + 3_600_000
        ).to_bytes()
    )
    frame[23] = 5
    with pytest.raises(errors.ValueOutOfRangeError):
        p.parse_frame(bytes(frame))
    frame[23] = 2
    with pytest.raises(errors.TruncatedFrameError):
        p.parse_frame(bytes(frame))


def test_every_frame_type_round_trips(
    signer: p.Signer, certificate: p.Certificate, root_key: p.PrivateKey
) -> None:
    b = make_beacon()
    assert p.decode_frame(p.encode_beacon(b, signer)) == b
    assert p.decode_frame(certificate.to_bytes()) == certificate
    rev = p.issue_revocation(
        root_key,
        (certificate.digest, b"\x03" * 8),
        this_update_ms=T0_MS,
        next_update_ms=T0_MS + 3_600_000,
    )
    assert p.decode_frame(rev.to_bytes()) == rev
    parsed = p.parse_frame(p.encode_beacon(b, signer))
    assert parsed.profile is p.Profile.SECURED
    assert parsed.signer_digest == certificate.digest
    assert p.parse_frame(p.encode_beacon(b)).profile is p.Profile.COMPACT


def test_layout_constants_match_the_docstring() -> None:
    assert f.BEACON_TBS_COMPACT_BYTES == 29
    assert f.BEACON_TBS_SECURED_BYTES == 55
    assert f.CERT_TBS_BYTES == 61
    assert f.GEOMETRY_BLOCK_BYTES == 18
    for line in ("31 bytes", "121 bytes", "127 bytes", "90 + 8 n bytes", "29 bytes", "13 bytes"):
        assert line in (f.__doc__ or "")


def test_huge_input_is_refused_by_length_without_decoding() -> None:
    frame = p.encode_compact(make_beacon())
    with pytest.raises(errors.FrameLengthError) as info:
        p.parse_frame(memoryview(frame + bytes(10_000_000)))
    assert info.value.expected == 31


@pytest.mark.parametrize(
    ("bearing", "heading", "served"),
    [
        (92.5, 92.5, True),
        (92.5, 137.5, True),
        (92.5, 137.6, False),
        (350.0, 10.0, True),
        (10.0, 350.0, True),
        (90.0, 270.0, False),
        (None, 270.0, True),
    ],
)
def test_serves_heading(bearing: float | None, heading: float, served: bool) -> None:
    assert make_beacon(bearing_deg=bearing).serves_heading(heading) is served


def test_permissions_permits_and_reads_from_a_certificate(certificate: p.Certificate) -> None:
    perms = p.load_certificate(p.certificate_to_pem(certificate)).permissions
    assert perms == p.Permissions(6.0, 20.0)
    assert perms.permits(6.0, 20.0)
    assert perms.permits(12.0, 5.0)
    assert not perms.permits(5.5, 20.0)
    assert not perms.permits(6.0, 20.1)
    assert p.load_certificate(certificate.to_bytes().hex().encode()) == certificate
    with pytest.raises(errors.UnexpectedFrameTypeError):
        p.load_certificate(p.encode_compact(make_beacon()))
