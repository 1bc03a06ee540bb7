"""Coverage-guided fuzzing of the beacon decoder and verifier (atheris / libFuzzer).

Run through ``scripts/fuzz.sh short|long``. Each input is tried three ways:

- as received: ``parse_frame`` and ``Verifier.process`` on the raw bytes (every
  frame type: beacons, certificates, revocations, geometry and marker frames),
  the lax verifier also with a receiver position near the golden zone, so that
  the region, position, geometry pairing and marker announcement checks run;
- behind the CRC wall: the same bytes with a correct CRC appended, so that the
  fuzzer reaches the range checks, the certificate and revocation paths and
  the signature checks instead of stopping at the CRC almost every time;
- as a file given to ``rfbump beacon decode --input``: ``parse_recording``
  (hex lines, radio-log JSON records, a raw frame) and the command's own
  ``decode_records`` with a verifier, at each record's time.

A finding is any exception that is not an :class:`rfbump.errors.RfBumpError`
(a crash; for the file path also a JSON result that does not serialize), a
frame that decodes but does not re-encode to the same bytes (the format must
be canonical), or any frame the strict verifier accepts other than the genuine
golden frames and marker frames of the marker the golden beacon announces
(anything else would mean a forged ECDSA signature). libFuzzer
also reports hangs (``-timeout``) and memory blow-ups (``-rss_limit_mb``).
"""

from __future__ import annotations

import contextlib
import json
import pathlib
import sys

import atheris

with atheris.instrument_imports():
    from rfbump import errors
    from rfbump import protocol as p
    from rfbump.cli.beacon import decode_records
    from rfbump.protocol.frame import assemble_secured, secured_tbs
    from rfbump.protocol.recording import parse_recording

T0_MS = 1_800_000_000_000
HERE = pathlib.Path(__file__).resolve().parent
KEYS = HERE.parent / "tests" / "golden" / "keys"


def _key(name: str) -> p.PrivateKey:
    return p.load_private_key_pem((KEYS / f"{name}.pem").read_bytes())


ROOT = _key("root")
CERT = p.issue_certificate(
    ROOT,
    rsu_id=7,
    rsu_public_key=_key("rsu"),
    not_before_s=1_790_000_000,
    not_after_s=1_810_000_000,
    permissions=p.Permissions(6.0, 20.0, p.Region(6.6547, 3.4036, 2000)),
    deterministic=True,
)
#: The receiver's position given to the lax verifier: 200 m from the golden zone.
NEAR_ZONE = (6.6550, 3.4060)


def _verifier(allow_compact: bool) -> p.Verifier:
    v = p.Verifier([ROOT.public_key()], allow_compact=allow_compact)
    v.add_certificate(CERT, T0_MS)
    return v


GOLDEN = {
    bytes.fromhex(path.read_text().strip())
    for path in (HERE.parent / "tests" / "golden").glob("*.hex")
}
STRICT = _verifier(False)
LAX = _verifier(True)


def _reset() -> None:
    """Start from fresh verifiers (after a genuine revocation changed their state)."""
    global STRICT, LAX
    STRICT, LAX = _verifier(False), _verifier(True)


def _reencode(parsed: p.ParsedFrame) -> bytes:
    msg = parsed.message
    if isinstance(msg, p.Beacon):
        if parsed.profile is p.Profile.COMPACT:
            return p.encode_compact(msg)
        return assemble_secured(secured_tbs(msg, parsed.signer_digest), parsed.signature)
    return msg.to_bytes()


def _one(data: bytes) -> None:
    try:
        parsed = p.parse_frame(data)
    except errors.FrameError:
        parsed = None
    if parsed is not None and _reencode(parsed) != data:
        raise AssertionError(f"non-canonical frame decodes: {data.hex()}")
    try:
        message = STRICT.process(data, T0_MS)
    except errors.RfBumpError:
        message = None
    announced = isinstance(message, p.MarkerFrame) and (message.rsu_id, message.distance_m) == (
        7,
        150.0,
    )
    if message is not None and not announced:
        if data not in GOLDEN and not (isinstance(message, p.Certificate) and message == CERT):
            raise AssertionError(f"strict verifier accepted a frame it must not: {data.hex()}")
        if isinstance(message, p.Revocation):
            _reset()
            return
    # compact beacons and geometry frames reach freshness and the replay window here
    with contextlib.suppress(errors.RfBumpError):
        LAX.process(data, T0_MS, NEAR_ZONE)


def _file(data: bytes) -> None:
    """The bytes as a ``decode --input`` file: parsed, decoded and verified, in order."""
    try:
        recorded = parse_recording(data)
    except errors.RfBumpError:
        return
    try:
        fresh = p.Verifier([ROOT.public_key()], allow_compact=True)  # learns certificate frames
        results = decode_records(recorded[:16], fresh, None, T0_MS, "line")
    except errors.RfBumpError:
        return
    json.dumps(results, allow_nan=False)  # what --json prints must be valid JSON


def test_one_input(data: bytes) -> None:
    """libFuzzer's entry point: one input, three ways."""
    _one(data)
    _one(data + p.crc16_ccitt_false(data).to_bytes(2, "big"))
    _file(data)


def main() -> None:
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
