"""Property tests of the codec: round trips, every bit flip, every truncation, random bytes."""

from __future__ import annotations

import contextlib

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from protocol_support import T0_MS, make_beacon, with_crc

from rfbump import errors
from rfbump import protocol as p

FAST = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def beacons(draw: st.DrawFn) -> p.Beacon:
    """Beacons over the whole range of every field."""
    time_ms = draw(st.integers(0, 2**48 - 1))
    bearing_raw = draw(st.one_of(st.none(), st.integers(0, 35999)))
    return p.Beacon(
        rsu_id=draw(st.integers(0, 2**32 - 1)),
        seq=draw(st.integers(0, 2**32 - 1)),
        time_ms=time_ms,
        zone_speed_kmh=draw(st.integers(0, 240)) / 2,
        zone_length_m=draw(st.integers(0, 65535)) / 10,
        zone_offset_m=draw(st.integers(-32768, 32767)) / 10,
        valid_until_ms=time_ms + draw(st.integers(0, 2**32 - 1)),
        bearing_deg=None if bearing_raw is None else bearing_raw / 100,
        enabled=draw(st.booleans()),
        test_mode=draw(st.booleans()),
    )


@FAST
@given(b=beacons())
def test_compact_round_trip(b: p.Beacon) -> None:
    frame = p.encode_beacon(b)
    assert len(frame) == p.COMPACT_BEACON_BYTES
    assert p.decode_frame(frame) == b
    assert p.Beacon.from_raw(b.to_raw()) == b


@settings(max_examples=100, deadline=None)
@given(b=beacons())
def test_secured_round_trip(b: p.Beacon, rsu_key: p.PrivateKey, certificate: p.Certificate) -> None:
    cert = p.Certificate(
        b.rsu_id,
        certificate.public_key,
        certificate.not_before_s,
        certificate.not_after_s,
        certificate.permissions,
        certificate.signature,
    )
    frame = p.Signer(rsu_key, cert).sign_beacon(b)
    parsed = p.parse_frame(frame)
    assert parsed.message == b
    assert p.verify_signature(rsu_key.public_key(), parsed.signed_bytes, parsed.signature)


@FAST
@given(
    speed=st.integers(0, 240).map(lambda r: r / 2),
    length=st.integers(0, 65535).map(lambda r: r / 10),
    rsu_id=st.integers(0, 2**32 - 1),
)
def test_certificate_round_trip(
    speed: float, length: float, rsu_id: int, certificate: p.Certificate
) -> None:
    cert = p.Certificate(
        rsu_id,
        certificate.public_key,
        0,
        2**32 - 1,
        p.Permissions(speed, length),
        certificate.signature,
    )
    assert p.decode_frame(cert.to_bytes()) == cert
    assert p.load_certificate(p.certificate_to_pem(cert)) == cert


def valid_frames(signer: p.Signer, root_key: p.PrivateKey) -> dict[str, bytes]:
    rev = p.issue_revocation(
        root_key,
        (b"\x11" * 8, b"\x22" * 8, b"\x33" * 8),
        this_update_ms=T0_MS,
        next_update_ms=T0_MS + 3_600_000,
    )
    surveyed = make_beacon(zone_lat_deg=6.6546686, zone_lon_deg=3.4043228, rsu_lat_deg=6.6547,
                           rsu_lon_deg=3.4036, marker_distance_m=150.0)  # fmt: skip
    return {
        "compact": p.encode_beacon(make_beacon()),
        "secured": p.encode_beacon(make_beacon(), signer),
        "secured_geometry": p.encode_beacon(surveyed, signer),
        "certificate": signer.certificate_frame(),
        "revocation": rev.to_bytes(),
        "geometry": p.GeometryFrame.of(surveyed).to_bytes(),
        "marker": p.MarkerFrame(7, 150.0, 12).to_bytes(),
    }


def expected_error(kind: str, byte: int, bit: int) -> tuple[type[Exception], ...]:
    """The error a single flipped bit must raise, by where it lies (see frame's docstring)."""
    if byte < 2:
        return (errors.BadMagicError,)
    if byte == 2 and bit >= 4:
        return (errors.UnsupportedVersionError,)
    if byte == 2:  # another type: its length, or (read as a revocation) its count byte
        return (errors.UnknownFrameTypeError, errors.FrameLengthError, errors.ValueOutOfRangeError)
    if kind == "revocation" and byte == 23:
        return (errors.ValueOutOfRangeError, errors.FrameLengthError)
    return (errors.CrcMismatchError,)


KINDS = [
    "compact",
    "secured",
    "secured_geometry",
    "certificate",
    "revocation",
    "geometry",
    "marker",
]


@pytest.mark.parametrize("kind", KINDS)
def test_every_single_bit_flip_is_rejected_with_the_right_error(
    kind: str, signer: p.Signer, root_key: p.PrivateKey, verifier: p.Verifier
) -> None:
    frame = valid_frames(signer, root_key)[kind]
    for byte in range(len(frame)):
        for bit in range(8):
            mutated = bytearray(frame)
            mutated[byte] ^= 1 << bit
            want = expected_error(kind, byte, bit)
            with pytest.raises(want):
                p.parse_frame(bytes(mutated))
            with pytest.raises(want):
                verifier.process(bytes(mutated), T0_MS)


@pytest.mark.parametrize("kind", KINDS)
def test_every_truncation_is_rejected_as_truncated(
    kind: str, signer: p.Signer, root_key: p.PrivateKey, verifier: p.Verifier
) -> None:
    frame = valid_frames(signer, root_key)[kind]
    for n in range(len(frame)):
        with pytest.raises(errors.TruncatedFrameError):
            p.parse_frame(frame[:n])
        with pytest.raises(errors.TruncatedFrameError):
            verifier.process(frame[:n], T0_MS)


def test_forged_bit_flips_with_a_recomputed_crc_are_never_accepted(
    signer: p.Signer, verifier: p.Verifier
) -> None:
    """An attacker who fixes the CRC still cannot change one bit of a secured beacon."""
    frame = p.encode_beacon(make_beacon(), signer)
    for byte in range(len(frame) - 2):
        for bit in range(8):
            mutated = bytearray(frame[:-2])
            mutated[byte] ^= 1 << bit
            if 47 <= byte < 55:
                want: tuple[type[Exception], ...] = (errors.UnknownSignerError,)
            elif byte >= 55:
                want = (errors.BadSignatureError,)
            else:
                want = (errors.FrameError, errors.VerificationError)
            with pytest.raises(want):
                verifier.verify(with_crc(bytes(mutated)), T0_MS)
    # and the genuine frame is still accepted afterwards: nothing advanced the window
    assert verifier.verify(frame, T0_MS) == make_beacon()


def fresh_verifier(root_key: p.PrivateKey, certificate: p.Certificate) -> p.Verifier:
    v = p.Verifier([root_key.public_key()])
    v.add_certificate(certificate, T0_MS)
    return v


def reencode(parsed: p.ParsedFrame) -> bytes:
    """Encode a parsed frame again from its decoded parts."""
    from rfbump.protocol.frame import assemble_secured, secured_tbs

    msg = parsed.message
    if isinstance(msg, p.Beacon):
        if parsed.profile is p.Profile.COMPACT:
            return p.encode_compact(msg)
        return assemble_secured(secured_tbs(msg, parsed.signer_digest), parsed.signature)
    return msg.to_bytes()


@settings(max_examples=2000, deadline=None)
@given(data=st.binary(max_size=200))
def test_random_bytes_never_crash(
    data: bytes, root_key: p.PrivateKey, certificate: p.Certificate
) -> None:
    with contextlib.suppress(errors.FrameError):
        p.parse_frame(data)
    with pytest.raises(errors.RfBumpError):
        fresh_verifier(root_key, certificate).process(data, T0_MS)


@settings(max_examples=1000, deadline=None)
@given(
    header=st.sampled_from([0x11, 0x12, 0x13, 0x14]),
    body=st.one_of(
        st.binary(max_size=130),
        # the exact body lengths of each type, to get past the length check
        *(st.binary(min_size=n - 5, max_size=n - 5) for n in (31, 121, 127, 92, 100, 29, 13)),
    ),
)
def test_random_bodies_behind_a_valid_header_and_crc(
    header: int, body: bytes, root_key: p.PrivateKey, certificate: p.Certificate
) -> None:
    """Reach the range checks and the verifier: right header, random body, correct CRC.

    Whatever decodes re-encodes to the very same bytes (the format is canonical),
    and nothing of it is accepted by the verifier (no valid signature, compact refused).
    """
    data = with_crc(b"RB" + bytes([header]) + body)
    try:
        parsed = p.parse_frame(data)
    except errors.FrameError:
        pass
    else:
        assert reencode(parsed) == data
    with pytest.raises(errors.RfBumpError):
        fresh_verifier(root_key, certificate).process(data, T0_MS)


@FAST
@given(data=st.data())
def test_random_mutations_of_a_signed_beacon_are_never_accepted(
    data: st.DataObject, signer: p.Signer, root_key: p.PrivateKey, certificate: p.Certificate
) -> None:
    genuine = p.encode_beacon(make_beacon(seq=7), signer)
    frame = bytearray(genuine)
    positions = data.draw(st.lists(st.integers(0, len(frame) - 3), min_size=1, max_size=8))
    for i in positions:
        frame[i] = data.draw(st.integers(0, 255))
    mutated = with_crc(bytes(frame[:-2]))
    if mutated == genuine:
        return
    with pytest.raises(errors.RfBumpError):
        fresh_verifier(root_key, certificate).verify(mutated, T0_MS)
