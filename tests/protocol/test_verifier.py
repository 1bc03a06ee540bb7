"""The verifier: every acceptance condition, each rejection with its own error."""

from __future__ import annotations

import pytest
from protocol_support import NOT_AFTER_S, NOT_BEFORE_S, T0_MS, load_key, make_beacon, with_crc

from rfbump import errors
from rfbump import protocol as p


def test_accepts_a_good_beacon_and_returns_it(verifier: p.Verifier, signer: p.Signer) -> None:
    b = make_beacon()
    assert verifier.verify(p.encode_beacon(b, signer), T0_MS + 5) == b
    assert verifier.replay.last_seq(7) == 100


def test_learns_certificates_from_certificate_frames(
    root_key: p.PrivateKey, signer: p.Signer
) -> None:
    v = p.Verifier([root_key.public_key()])
    frame = p.encode_beacon(make_beacon(), signer)
    with pytest.raises(errors.UnknownSignerError):
        v.verify(frame, T0_MS)
    assert v.process(signer.certificate_frame(), T0_MS) == signer.certificate
    assert v.certificate(signer.digest) == signer.certificate
    assert v.process(frame, T0_MS) == make_beacon()
    # the second copy of the certificate frame is served from the cache
    assert v.process(signer.certificate_frame(), T0_MS) == signer.certificate
    assert v.certificate_count == 1


def test_refuses_compact_unless_allowed(root_key: p.PrivateKey, verifier: p.Verifier) -> None:
    frame = p.encode_beacon(make_beacon())
    with pytest.raises(errors.UnsignedFrameError, match="closed test sites"):
        verifier.verify(frame, T0_MS)
    lax = p.Verifier([root_key.public_key()], allow_compact=True)
    assert lax.verify(frame, T0_MS) == make_beacon()
    with pytest.raises(errors.ReplayedFrameError):
        lax.verify(frame, T0_MS)


def test_a_certificate_is_not_a_beacon(verifier: p.Verifier, signer: p.Signer) -> None:
    with pytest.raises(errors.UnexpectedFrameTypeError):
        verifier.verify(signer.certificate_frame(), T0_MS)


def test_bad_signature_with_a_valid_crc(verifier: p.Verifier, signer: p.Signer) -> None:
    frame = bytearray(p.encode_beacon(make_beacon(), signer))
    frame[60] ^= 0x01  # inside the signature; recompute the CRC like an attacker would
    with pytest.raises(errors.BadSignatureError):
        verifier.verify(with_crc(bytes(frame[:-2])), T0_MS)
    frame = bytearray(p.encode_beacon(make_beacon(), signer))
    frame[17] = 14  # ask for 7 km/h instead of 6 (within permissions) under the old signature
    with pytest.raises(errors.BadSignatureError):
        verifier.verify(with_crc(bytes(frame[:-2])), T0_MS)
    # nothing was accepted: the genuine frame still passes
    assert verifier.verify(p.encode_beacon(make_beacon(), signer), T0_MS).seq == 100


def test_signature_from_another_key(
    verifier: p.Verifier, signer: p.Signer, certificate: p.Certificate
) -> None:
    impostor = p.Signer.__new__(p.Signer)  # the certificate with a key that is not its own
    object.__setattr__(impostor, "private_key", load_key("rsu2"))
    object.__setattr__(impostor, "certificate", certificate)
    object.__setattr__(impostor, "deterministic", False)
    object.__setattr__(impostor, "_digest", certificate.digest)
    with pytest.raises(errors.BadSignatureError):
        verifier.verify(impostor.sign_beacon(make_beacon()), T0_MS)


def test_signer_refuses_a_certificate_for_another_key(certificate: p.Certificate) -> None:
    with pytest.raises(errors.ParameterError):
        p.Signer(load_key("rsu2"), certificate)


@pytest.mark.parametrize(
    ("delta_ms", "error"),
    [
        (41, errors.FutureFrameError),
        (40, None),
        (-2000, None),
        (-2001, errors.StaleFrameError),
    ],
)
def test_freshness_default_tolerances(
    verifier: p.Verifier, signer: p.Signer, delta_ms: int, error: type[Exception] | None
) -> None:
    frame = p.encode_beacon(make_beacon(time_ms=T0_MS + delta_ms), signer)
    if error is None:
        assert verifier.verify(frame, T0_MS).time_ms == T0_MS + delta_ms
    else:
        with pytest.raises(error):
            verifier.verify(frame, T0_MS)


def test_tolerances_are_configurable(
    root_key: p.PrivateKey, signer: p.Signer, certificate: p.Certificate
) -> None:
    v = p.Verifier([root_key.public_key()], p.Tolerances(max_future_ms=500, max_age_ms=100))
    v.add_certificate(certificate)
    assert v.verify(p.encode_beacon(make_beacon(time_ms=T0_MS + 500), signer), T0_MS)
    with pytest.raises(errors.StaleFrameError):
        v.verify(p.encode_beacon(make_beacon(seq=101, time_ms=T0_MS - 101), signer), T0_MS)
    with pytest.raises(errors.ParameterError):
        p.Tolerances(max_age_ms=-1)


def test_replay_is_refused_and_older_sequence_too(verifier: p.Verifier, signer: p.Signer) -> None:
    frame = p.encode_beacon(make_beacon(seq=100), signer)
    verifier.verify(frame, T0_MS)
    with pytest.raises(errors.ReplayedFrameError) as info:
        verifier.verify(frame, T0_MS + 100)
    assert (info.value.seq, info.value.last_seq) == (100, 100)
    with pytest.raises(errors.ReplayedFrameError):
        verifier.verify(p.encode_beacon(make_beacon(seq=99, time_ms=T0_MS + 30), signer), T0_MS)
    assert verifier.verify(p.encode_beacon(make_beacon(seq=101), signer), T0_MS).seq == 101


def test_a_rebooted_rsu_is_heard_again_after_the_freshness_window(
    verifier: p.Verifier, signer: p.Signer
) -> None:
    verifier.verify(p.encode_beacon(make_beacon(seq=5000), signer), T0_MS)
    later = T0_MS + 2001
    assert verifier.verify(p.encode_beacon(make_beacon(seq=0, time_ms=later), signer), later)
    # and its new sequence is then enforced
    with pytest.raises(errors.ReplayedFrameError):
        verifier.verify(p.encode_beacon(make_beacon(seq=0, time_ms=later + 10), signer), later)


def test_replay_table_is_bounded() -> None:
    window = p.ReplayWindow(max_age_ms=2000, capacity=3)
    for rsu in range(10):
        window.accept(rsu, 1, T0_MS)
    assert len(window) == 3
    assert window.last_seq(0) is None
    assert window.last_seq(9) == 1


def test_certificate_validity(root_key: p.PrivateKey, signer: p.Signer) -> None:
    v = p.Verifier([root_key.public_key()])
    v.add_certificate(signer.certificate)
    early = NOT_BEFORE_S * 1000 - 1
    with pytest.raises(errors.CertificateNotYetValidError):
        v.verify(p.encode_beacon(make_beacon(time_ms=early), signer), early)
    late = NOT_AFTER_S * 1000 + 1000
    with pytest.raises(errors.CertificateExpiredError):
        v.verify(p.encode_beacon(make_beacon(time_ms=late), signer), late)
    edge = NOT_AFTER_S * 1000 + 999
    assert v.verify(p.encode_beacon(make_beacon(time_ms=edge), signer), edge)
    # an expired certificate is not even cached
    fresh = p.Verifier([root_key.public_key()])
    with pytest.raises(errors.CertificateExpiredError):
        fresh.process(signer.certificate_frame(), late)
    assert fresh.certificate_count == 0


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"zone_speed_kmh": 5.5}, "zone_speed_kmh"),
        ({"zone_length_m": 20.1}, "zone_length_m"),
        ({"rsu_id": 8}, "rsu_id"),
    ],
)
def test_permissions(
    verifier: p.Verifier,
    rsu_key: p.PrivateKey,
    certificate: p.Certificate,
    changes: dict[str, object],
    field: str,
) -> None:
    # sign directly (Signer itself refuses a foreign rsu_id) to test the verifier's own check
    from rfbump.protocol.frame import assemble_secured, secured_tbs

    tbs = secured_tbs(make_beacon(**changes), certificate.digest)
    frame = assemble_secured(tbs, p.sign(rsu_key, tbs))
    with pytest.raises(errors.PermissionExceededError) as info:
        verifier.verify(frame, T0_MS)
    assert info.value.field == field


def test_a_disabled_beacon_asks_for_nothing(verifier: p.Verifier, signer: p.Signer) -> None:
    b = make_beacon(enabled=False, zone_speed_kmh=0.0, zone_length_m=0.0)
    assert verifier.verify(p.encode_beacon(b, signer), T0_MS) == b


def test_certificate_from_an_untrusted_root(signer: p.Signer, rsu_key: p.PrivateKey) -> None:
    other = load_key("other_root")
    rogue = p.issue_certificate(
        other,
        rsu_id=7,
        rsu_public_key=rsu_key,
        not_before_s=NOT_BEFORE_S,
        not_after_s=NOT_AFTER_S,
        permissions=p.Permissions(0.0, 6553.5),
    )
    v = p.Verifier([load_key("root").public_key()])
    with pytest.raises(errors.UnknownSignerError):
        v.process(rogue.to_bytes(), T0_MS)
    # a certificate names no root: one the trusted root did not sign is unknown to it
    forged = p.Certificate(
        7,
        rogue.public_key,
        NOT_BEFORE_S,
        NOT_AFTER_S,
        p.Permissions(0.0, 6553.5),
        rogue.signature,
    )
    with pytest.raises(errors.UnknownSignerError, match="trusted root's signature"):
        v.process(forged.to_bytes(), T0_MS)
    assert v.certificate_count == 0
    # a verifier trusting both finds the root that signed it among them
    both = p.Verifier([load_key("root").public_key(), other.public_key()])
    both.process(rogue.to_bytes(), T0_MS)
    assert both.certificate_issuer(rogue.digest) == p.key_id(other)


def test_revocation_frame_withdraws_a_certificate(
    verifier: p.Verifier, signer: p.Signer, root_key: p.PrivateKey
) -> None:
    assert verifier.verify(p.encode_beacon(make_beacon(seq=1), signer), T0_MS)
    rev = p.issue_revocation(
        root_key, (signer.digest,), this_update_ms=T0_MS, next_update_ms=T0_MS + 3_600_000
    )
    assert verifier.process(rev.to_bytes(), T0_MS) == rev
    assert verifier.is_revoked(signer.digest)
    with pytest.raises(errors.RevokedError):
        verifier.verify(p.encode_beacon(make_beacon(seq=2), signer), T0_MS)
    with pytest.raises(errors.RevokedError):
        verifier.process(signer.certificate_frame(), T0_MS)


def test_revocation_must_come_from_a_trusted_root(
    verifier: p.Verifier, signer: p.Signer, root_key: p.PrivateKey
) -> None:
    rogue = p.issue_revocation(
        load_key("other_root"),
        (signer.digest,),
        this_update_ms=T0_MS,
        next_update_ms=T0_MS + 3_600_000,
    )
    with pytest.raises(errors.UnknownSignerError):
        verifier.process(rogue.to_bytes(), T0_MS)
    genuine = p.issue_revocation(
        root_key, (signer.digest,), this_update_ms=T0_MS, next_update_ms=T0_MS + 3_600_000
    )
    forged = bytearray(genuine.to_bytes())
    forged[24] ^= 0xFF  # revoke another digest under the genuine signature
    with pytest.raises(errors.BadSignatureError):
        verifier.process(with_crc(bytes(forged[:-2])), T0_MS)
    assert not verifier.is_revoked(signer.digest)


def test_local_revocation_list(verifier: p.Verifier, signer: p.Signer) -> None:
    verifier.revoke(signer.digest)
    with pytest.raises(errors.RevokedError):
        verifier.verify(p.encode_beacon(make_beacon(), signer), T0_MS)


def test_certificate_cache_is_bounded(root_key: p.PrivateKey) -> None:
    v = p.Verifier([root_key.public_key()], max_certificates=2)
    for rsu_id in range(4):
        cert = p.issue_certificate(
            root_key,
            rsu_id=rsu_id,
            rsu_public_key=load_key("rsu"),
            not_before_s=NOT_BEFORE_S,
            not_after_s=NOT_AFTER_S,
            permissions=p.Permissions(6.0, 20.0),
        )
        v.process(cert.to_bytes(), T0_MS)
    assert v.certificate_count == 2


def test_forged_compact_frames_cannot_block_secured_ones(
    root_key: p.PrivateKey, certificate: p.Certificate, signer: p.Signer
) -> None:
    v = p.Verifier([root_key.public_key()], allow_compact=True)
    v.add_certificate(certificate)
    v.verify(p.encode_beacon(make_beacon(seq=2**32 - 1)), T0_MS)  # anyone can send this
    assert v.verify(p.encode_beacon(make_beacon(seq=1), signer), T0_MS).seq == 1
    assert v.replay_compact.last_seq(7) == 2**32 - 1
    assert v.replay.last_seq(7) == 1


# --- issue 23: expiry, revocation freshness, HashedId8 ----------------------------


def test_a_beacon_past_its_valid_until_is_refused(verifier: p.Verifier, signer: p.Signer) -> None:
    """``valid_until`` is what the RSU promises its settings for; past it they no longer hold."""
    once = make_beacon(seq=1, time_ms=T0_MS, valid_until_ms=T0_MS)  # --valid-for-s 0
    assert verifier.verify(p.encode_beacon(once, signer), T0_MS) == once  # at the instant
    late = make_beacon(seq=2, time_ms=T0_MS, valid_until_ms=T0_MS + 100)
    with pytest.raises(errors.ExpiredBeaconError, match="101 ms late") as info:
        verifier.verify(p.encode_beacon(late, signer), T0_MS + 201)
    assert info.value.valid_until_ms == T0_MS + 100
    # refused before acceptance: the replay window did not move past seq 1
    assert verifier.replay.last_seq(7) == 1
    fresh = make_beacon(seq=2, time_ms=T0_MS + 150, valid_until_ms=T0_MS + 60_000)
    assert verifier.verify(p.encode_beacon(fresh, signer), T0_MS + 201) == fresh


def test_an_expired_disabled_beacon_is_refused_too(verifier: p.Verifier, signer: p.Signer) -> None:
    off = make_beacon(seq=1, enabled=False, valid_until_ms=T0_MS)
    with pytest.raises(errors.ExpiredBeaconError):
        verifier.verify(p.encode_beacon(off, signer), T0_MS + 1)


def _revocation(root_key: p.PrivateKey, this_ms: int, next_ms: int, *digests: bytes) -> bytes:
    rev = p.issue_revocation(root_key, digests, this_update_ms=this_ms, next_update_ms=next_ms)
    return rev.to_bytes()


def test_an_overdue_revocation_list_stops_beacons_of_that_root(
    verifier: p.Verifier, signer: p.Signer, root_key: p.PrivateKey
) -> None:
    hour = 3_600_000
    # Before any revocation frame of the root the IVU cannot know one is due.
    assert verifier.verify(p.encode_beacon(make_beacon(seq=1), signer), T0_MS)
    verifier.process(_revocation(root_key, T0_MS, T0_MS + hour), T0_MS)  # nothing revoked
    assert verifier.revocations_current_until(p.key_id(root_key)) == T0_MS + hour
    at = T0_MS + hour
    assert verifier.verify(p.encode_beacon(make_beacon(seq=2, time_ms=at), signer), at)
    late = at + 1
    with pytest.raises(errors.RevocationOverdueError, match="1 ms before now") as info:
        verifier.verify(p.encode_beacon(make_beacon(seq=3, time_ms=late), signer), late)
    assert info.value.next_update_ms == T0_MS + hour
    # An old frame replayed does not bring the list back to life ...
    verifier.process(_revocation(root_key, T0_MS - hour, T0_MS), late)
    with pytest.raises(errors.RevocationOverdueError):
        verifier.verify(p.encode_beacon(make_beacon(seq=3, time_ms=late), signer), late)
    # ... the next one does.
    verifier.process(_revocation(root_key, at, at + hour), late)
    assert verifier.verify(p.encode_beacon(make_beacon(seq=3, time_ms=late), signer), late)


def test_require_revocation_status_refuses_until_the_list_is_heard(
    root_key: p.PrivateKey, signer: p.Signer
) -> None:
    v = p.Verifier([root_key.public_key()], require_revocation_status=True)
    v.add_certificate(signer.certificate, T0_MS)
    frame = p.encode_beacon(make_beacon(), signer)
    with pytest.raises(errors.RevocationOverdueError, match="no revocation list heard"):
        v.verify(frame, T0_MS)
    v.process(_revocation(root_key, T0_MS, T0_MS + 1000), T0_MS)
    assert v.verify(frame, T0_MS) == make_beacon()


def test_a_revocation_frame_may_list_nothing_and_its_next_update_is_checked(
    root_key: p.PrivateKey,
) -> None:
    empty = _revocation(root_key, T0_MS, T0_MS)
    assert p.decode_frame(empty).digests == ()  # type: ignore[union-attr]
    with pytest.raises(errors.ParameterError, match="next_update_ms"):
        p.issue_revocation(root_key, (), this_update_ms=T0_MS, next_update_ms=T0_MS - 1)
    frame = bytearray(empty)
    frame[17:23] = (T0_MS - 1).to_bytes(6, "big")  # next update before this update
    with pytest.raises(errors.ValueOutOfRangeError, match="next_update_ms"):
        p.parse_frame(with_crc(bytes(frame[:-2])))


def test_the_signer_digest_is_the_ieee_1609_2_hashed_id8(signer: p.Signer) -> None:
    """HashedId8: the low-order 8 bytes of SHA-256 over the whole encoded certificate."""
    import hashlib

    frame = signer.certificate_frame()
    assert len(frame) == p.CERTIFICATE_BYTES
    assert signer.digest == hashlib.sha256(frame).digest()[24:32]
    assert p.parse_frame(p.encode_beacon(make_beacon(), signer)).signer_digest == signer.digest


def test_the_digest_agrees_with_openssl(signer: p.Signer, tmp_path) -> None:  # type: ignore[no-untyped-def]
    import shutil
    import subprocess

    if shutil.which("openssl") is None:
        pytest.skip("no openssl command on this machine: the external reference was NOT run")
    path = tmp_path / "cert.bin"
    path.write_bytes(signer.certificate_frame())
    out = subprocess.run(
        ["openssl", "dgst", "-sha256", "-hex", str(path)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert out.strip().endswith(signer.digest.hex())


def test_a_high_s_twin_of_a_certificate_is_refused(
    root_key: p.PrivateKey, certificate: p.Certificate, signer: p.Signer
) -> None:
    """(r, n - s) verifies as well as (r, s); accepted, it would carry another digest than the
    one the authority revokes. Only the low-s encoding is a certificate."""
    from rfbump.protocol.crypto import P256_ORDER

    r, s = certificate.signature[:32], int.from_bytes(certificate.signature[32:], "big")
    assert p.is_low_s(certificate.signature)
    twin_sig = r + (P256_ORDER - s).to_bytes(32, "big")
    twin = p.Certificate(
        certificate.rsu_id,
        certificate.public_key,
        certificate.not_before_s,
        certificate.not_after_s,
        certificate.permissions,
        twin_sig,
    )
    assert p.verify_signature(root_key.public_key(), twin.tbs, twin_sig)  # ECDSA accepts it
    assert twin.digest != certificate.digest
    v = p.Verifier([root_key.public_key()])
    v.revoke(certificate.digest)
    with pytest.raises(errors.BadSignatureError, match="low-s"):
        v.process(twin.to_bytes(), T0_MS)
    assert not p.check_certificate(twin, root_key.public_key())
    assert v.certificate_count == 0


def test_every_signature_is_made_low_s(root_key: p.PrivateKey) -> None:
    for i in range(64):
        assert p.is_low_s(p.sign(root_key, i.to_bytes(2, "big")))


@pytest.mark.parametrize("now_ms", [-1, 2**48, 10**400, 1.5, True])
def test_a_receiver_time_out_of_range_is_a_clear_error(
    verifier: p.Verifier, signer: p.Signer, now_ms: object
) -> None:
    with pytest.raises(errors.ParameterError, match="now_ms") as info:
        verifier.process(p.encode_beacon(make_beacon(), signer), now_ms)  # type: ignore[arg-type]
    assert len(str(info.value)) < 200
