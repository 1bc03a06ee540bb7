"""Golden vectors (tests/golden/*.hex): the wire format must not drift.

The vectors were made by tests/golden/regenerate.py from the committed test
keys with RFC 6979 deterministic ECDSA, so with an OpenSSL that signs
deterministically every byte is reproduced. Where it cannot, the unsigned parts
are still compared byte for byte and the signatures are verified.
"""

from __future__ import annotations

import json
from typing import Any

import pytest
from cryptography.hazmat.backends.openssl import backend
from protocol_support import GOLDEN, load_key

from rfbump import errors
from rfbump import protocol as p

VECTORS: dict[str, dict[str, Any]] = json.loads((GOLDEN / "vectors.json").read_text())
DETERMINISTIC = backend.ecdsa_deterministic_supported()


def golden(name: str) -> bytes:
    text = (GOLDEN / f"{name}.hex").read_text(encoding="ascii").strip()
    assert text == VECTORS[name]["hex"]
    return bytes.fromhex(text)


def crc16_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE bit by bit, independent of binascii (poly 0x1021, init 0xFFFF)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def test_bitwise_crc_reference_agrees() -> None:
    assert crc16_bitwise(b"123456789") == 0x29B1
    for name in VECTORS:
        frame = golden(name)
        assert int.from_bytes(frame[-2:], "big") == crc16_bitwise(frame[:-2])


def beacon_of(fields: dict[str, Any]) -> p.Beacon:
    return p.Beacon(**fields)


@pytest.fixture(scope="module")
def cert() -> p.Certificate:
    c = p.decode_frame(golden("certificate"))
    assert isinstance(c, p.Certificate)
    return c


def test_compact_beacon_byte_for_byte() -> None:
    vector = VECTORS["beacon_compact"]
    frame = golden("beacon_compact")
    assert p.decode_frame(frame) == beacon_of(vector["fields"])
    assert p.encode_beacon(beacon_of(vector["fields"])) == frame


def test_certificate(cert: p.Certificate) -> None:
    fields = VECTORS["certificate"]["fields"]
    root, rsu = load_key("root"), load_key("rsu")
    assert fields["root_key_id"] == p.key_id(root).hex()
    assert cert.public_key.hex() == fields["public_key"] == p.public_key_bytes(rsu).hex()
    assert (cert.rsu_id, cert.not_before_s, cert.not_after_s) == (
        fields["rsu_id"],
        fields["not_before_s"],
        fields["not_after_s"],
    )
    assert cert.permissions == p.Permissions(
        fields["min_zone_speed_kmh"], fields["max_zone_length_m"], p.Region(**fields["region"])
    )
    assert cert.digest.hex() == fields["digest"]
    assert p.check_certificate(cert, root.public_key())
    again = p.issue_certificate(
        root,
        rsu_id=cert.rsu_id,
        rsu_public_key=rsu,
        not_before_s=cert.not_before_s,
        not_after_s=cert.not_after_s,
        permissions=cert.permissions,
        deterministic=DETERMINISTIC,
    )
    assert again.tbs == cert.tbs  # unsigned part, byte for byte
    if DETERMINISTIC:
        assert again.to_bytes() == golden("certificate")


def test_secured_beacon(cert: p.Certificate) -> None:
    vector = VECTORS["beacon_secured"]
    frame = golden("beacon_secured")
    parsed = p.parse_frame(frame)
    assert parsed.message == beacon_of(vector["fields"])
    assert parsed.signer_digest.hex() == vector["signer_digest"] == cert.digest.hex()
    signer = p.Signer(load_key("rsu"), cert, deterministic=DETERMINISTIC)
    fresh = signer.sign_beacon(beacon_of(vector["fields"]))
    assert fresh[:55] == frame[:55]  # header, body, geometry and certificate digest
    if DETERMINISTIC:
        assert fresh == frame
    v = p.Verifier([load_key("root").public_key()])
    v.process(golden("certificate"), vector["verify_at_ms"])
    assert v.verify(frame, vector["verify_at_ms"]) == beacon_of(vector["fields"])
    with pytest.raises(errors.ReplayedFrameError):
        v.verify(frame, vector["verify_at_ms"])


def test_geometry_frame_byte_for_byte() -> None:
    """Every extreme of the geometry block, in a frame a compact RSU sends."""
    vector = VECTORS["geometry"]
    frame = golden("geometry")
    g = p.GeometryFrame(**vector["fields"])
    assert p.decode_frame(frame) == g
    assert g.to_bytes() == frame
    assert frame[:3] == b"RB\x35"
    assert frame[9:13] == (-900_000_000).to_bytes(4, "big", signed=True)
    assert frame[13:17] == (1_800_000_000).to_bytes(4, "big", signed=True)
    assert frame[25:27] == (65534).to_bytes(2, "big")
    v = p.Verifier([load_key("root").public_key()], allow_compact=True)
    assert v.process(frame, vector["verify_at_ms"]) == g
    compact = p.decode_frame(golden("beacon_compact"))
    assert isinstance(compact, p.Beacon)
    at = VECTORS["beacon_compact"]["fields"]["time_ms"] + 10
    assert v.verify(golden("beacon_compact"), at) == compact.with_geometry(g)


def test_marker_frame_byte_for_byte() -> None:
    vector = VECTORS["marker"]
    frame = golden("marker")
    m = p.MarkerFrame(**vector["fields"])
    assert p.decode_frame(frame) == m
    assert m.to_bytes() == frame
    assert frame[:9].hex() == "5242360000000705dc"  # RSU 7, 150.0 m
    assert frame[9:12].hex() == "0f00ff"  # its zone: 7.5 km/h (15 half km/h), 25.5 m
    # the golden secured beacon announces that marker: once it is verified, the marker counts
    v = p.Verifier([load_key("root").public_key()])
    at = VECTORS["beacon_secured"]["verify_at_ms"]
    with pytest.raises(errors.UnannouncedMarkerError):
        v.process(frame, at)
    v.process(golden("certificate"), at)
    v.process(golden("beacon_secured"), at)
    assert v.process(frame, at) == m


def test_revocation(cert: p.Certificate) -> None:
    fields = VECTORS["revocation"]["fields"]
    frame = golden("revocation")
    rev = p.decode_frame(frame)
    assert isinstance(rev, p.Revocation)
    assert [d.hex() for d in rev.digests] == fields["digests"]
    assert (rev.issuer_id.hex(), rev.this_update_ms, rev.next_update_ms) == (
        fields["issuer_id"],
        fields["this_update_ms"],
        fields["next_update_ms"],
    )
    again = p.issue_revocation(
        load_key("root"),
        rev.digests,
        this_update_ms=rev.this_update_ms,
        next_update_ms=rev.next_update_ms,
        deterministic=DETERMINISTIC,
    )
    assert again.tbs == rev.tbs
    if DETERMINISTIC:
        assert again.to_bytes() == frame
    v = p.Verifier([load_key("root").public_key()])
    t_ms = VECTORS["beacon_secured"]["verify_at_ms"]
    v.process(golden("certificate"), t_ms)
    v.process(frame, t_ms)
    with pytest.raises(errors.RevokedError):
        v.verify(golden("beacon_secured"), t_ms)


def test_regenerating_reproduces_the_committed_vectors() -> None:
    if not DETERMINISTIC:
        pytest.skip("this OpenSSL cannot sign RFC 6979 deterministically: compared by parts above")
    import importlib.util

    spec = importlib.util.spec_from_file_location("regenerate", GOLDEN / "regenerate.py")
    assert spec is not None
    assert spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.vectors() == VECTORS


def test_protocol_guide_example_is_the_golden_secured_beacon() -> None:
    readme = (GOLDEN.parents[1] / "docs" / "guide" / "protocol.md").read_text(encoding="utf-8")
    section = readme.split("<!-- section: protocol (issue 3) -->")[1].split("<!-- end section")[0]
    block = section.split("```\n")[1]
    assert bytes.fromhex("".join(block.split())) == golden("beacon_secured")
    for offset, size in ((0, 2), (3, 4), (11, 6), (17, 1), (22, 2), (29, 4), (47, 8), (119, 2)):
        assert f"`{golden('beacon_secured')[offset : offset + size].hex()}`" in section
