"""Keys, signatures, certificate issuance and beacon signing.

Signatures are ECDSA over NIST P-256 with SHA-256 (as IEEE 1609.2 and
ETSI TS 103 097 use), computed and checked by the ``cryptography`` package
(OpenSSL), and carried on the wire as raw r || s: two 32-byte big-endian
integers, 64 bytes. Public keys travel as 33-byte SEC 1 compressed points.

Every signature made here is in low-s form (s <= n/2; of the two valid
signatures (r, s) and (r, n - s) the smaller s), as Bitcoin's BIP 62 asks:
a certificate's digest covers its signature, so a certificate must have one
encoding only, and :meth:`rfbump.protocol.Verifier.add_certificate` refuses
a high-s one (:func:`is_low_s`).

ECDSA draws a fresh nonce per signature, so two signatures of the same bytes
differ. ``deterministic=True`` asks for RFC 6979 deterministic nonces instead
(``cryptography`` >= 43 on OpenSSL >= 3.2); the golden vectors use it.

Keys are exchanged as PEM (PKCS #8 for private keys, SubjectPublicKeyInfo for
public keys); certificates as an rfbump PEM armour around the 127-byte frame.
These functions take and return bytes: writing files (with mode 0600 for
private keys) is the caller's job (see :mod:`rfbump.cli.beacon`).
"""

from __future__ import annotations

import base64
import binascii
import hashlib
from dataclasses import dataclass
from typing import Final

from cryptography.exceptions import InvalidSignature, UnsupportedAlgorithm
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.hazmat.primitives.asymmetric.utils import (
    decode_dss_signature,
    encode_dss_signature,
)

from rfbump.errors import ParameterError, UnexpectedFrameTypeError
from rfbump.protocol.frame import (
    DIGEST_BYTES,
    Beacon,
    Certificate,
    Permissions,
    Revocation,
    assemble_secured,
    cert_tbs,
    encode_compact,
    parse_frame,
    revocation_tbs,
    secured_tbs,
)

CURVE: Final = ec.SECP256R1()
_SCALAR_BYTES: Final = 32
#: Order n of the P-256 group (FIPS 186-4, D.1.2.3).
P256_ORDER: Final = 0xFFFFFFFF00000000FFFFFFFFFFFFFFFFBCE6FAADA7179E84F3B9CAC2FC632551
_HALF_ORDER: Final = P256_ORDER // 2
_ECDSA: Final = ec.ECDSA(hashes.SHA256())

PrivateKey = ec.EllipticCurvePrivateKey
PublicKey = ec.EllipticCurvePublicKey

CERT_PEM_LABEL: Final = "RFBUMP CERTIFICATE"
_PRIVATE_PEM: Final = "an unencrypted P-256 PEM private key"


# --------------------------------------------------------------------- keys
def generate_private_key() -> PrivateKey:
    """A fresh P-256 private key from the operating system's random source."""
    return ec.generate_private_key(CURVE)


def private_key_from_int(secret: int) -> PrivateKey:
    """The P-256 private key with scalar ``secret`` (test fixtures only)."""
    if not 1 <= secret < P256_ORDER:
        raise ParameterError("secret", "<hidden>", "1 .. n - 1 of P-256")
    return ec.derive_private_key(secret, CURVE)


def public_key_bytes(key: PublicKey | PrivateKey) -> bytes:
    """The 33-byte SEC 1 compressed point of a public key (or of a private key's public half)."""
    if isinstance(key, ec.EllipticCurvePrivateKey):
        key = key.public_key()
    _check_curve(key)
    return key.public_bytes(serialization.Encoding.X962, serialization.PublicFormat.CompressedPoint)


def public_key_from_bytes(data: bytes) -> PublicKey:
    """Load a P-256 public key from its SEC 1 point (compressed or not)."""
    try:
        return ec.EllipticCurvePublicKey.from_encoded_point(CURVE, data)
    except ValueError:
        raise ParameterError("public_key", data.hex(), "a point on P-256") from None


def key_id(key: PublicKey | PrivateKey) -> bytes:
    """A key's 8-byte id: the first 8 bytes of SHA-256 of its compressed point."""
    return hashlib.sha256(public_key_bytes(key)).digest()[:DIGEST_BYTES]


def _check_curve(key: PublicKey | PrivateKey) -> None:
    if not isinstance(key.curve, ec.SECP256R1):
        raise ParameterError("key", key.curve.name, "a P-256 (secp256r1) key")


def private_key_to_pem(key: PrivateKey) -> bytes:
    """Serialize a private key as unencrypted PKCS #8 PEM (write it with mode 0600)."""
    _check_curve(key)
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def public_key_to_pem(key: PublicKey | PrivateKey) -> bytes:
    """Serialize a public key (or a private key's public half) as SubjectPublicKeyInfo PEM."""
    if isinstance(key, ec.EllipticCurvePrivateKey):
        key = key.public_key()
    _check_curve(key)
    return key.public_bytes(
        serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo
    )


def load_private_key_pem(data: bytes, *, source: str = "private key") -> PrivateKey:
    """Load an unencrypted P-256 private key from PEM.

    The error names the source but never echoes the key's contents.
    """
    try:
        key = serialization.load_pem_private_key(data, password=None)
    except (ValueError, TypeError, UnsupportedAlgorithm):
        raise ParameterError(
            source, "<not shown>", "an unencrypted P-256 PEM private key"
        ) from None
    if not isinstance(key, ec.EllipticCurvePrivateKey) or not isinstance(key.curve, ec.SECP256R1):
        raise ParameterError(source, "<not shown>", _PRIVATE_PEM)
    return key


def load_public_key_pem(data: bytes, *, source: str = "public key") -> PublicKey:
    """Load a P-256 public key from PEM; a private key PEM yields its public half."""
    if b"PRIVATE KEY" in data:
        return load_private_key_pem(data, source=source).public_key()
    try:
        key = serialization.load_pem_public_key(data)
    except (ValueError, TypeError, UnsupportedAlgorithm):
        raise ParameterError(source, "<not a PEM public key>", "a P-256 PEM public key") from None
    if not isinstance(key, ec.EllipticCurvePublicKey) or not isinstance(key.curve, ec.SECP256R1):
        raise ParameterError(source, type(key).__name__, "a P-256 PEM public key")
    return key


# --------------------------------------------------------------- signatures
def sign(key: PrivateKey, data: bytes, *, deterministic: bool = False) -> bytes:
    """Sign ``data`` with ECDSA P-256/SHA-256; return raw r || s (64 bytes).

    Parameters
    ----------
    key
        The signer's P-256 private key.
    data
        The bytes to sign (hashed with SHA-256 inside).
    deterministic
        Use RFC 6979 deterministic nonces (same bytes, same key: same signature).
    """
    algorithm = ec.ECDSA(hashes.SHA256(), deterministic_signing=True) if deterministic else _ECDSA
    r, s = decode_dss_signature(key.sign(data, algorithm))
    if s > _HALF_ORDER:  # the twin (r, n - s) verifies too: keep the canonical one
        s = P256_ORDER - s
    return r.to_bytes(_SCALAR_BYTES, "big") + s.to_bytes(_SCALAR_BYTES, "big")


def is_low_s(signature: bytes) -> bool:
    """Whether a raw r || s signature is in low-s form (0 < s <= n/2), the only one accepted
    on certificates."""
    s = int.from_bytes(signature[_SCALAR_BYTES:], "big")
    return len(signature) == 2 * _SCALAR_BYTES and 0 < s <= _HALF_ORDER


def verify_signature(key: PublicKey, data: bytes, signature: bytes) -> bool:
    """Whether ``signature`` (raw r || s) is a valid ECDSA P-256/SHA-256 signature of ``data``."""
    if len(signature) != 2 * _SCALAR_BYTES:
        return False
    r = int.from_bytes(signature[:_SCALAR_BYTES], "big")
    s = int.from_bytes(signature[_SCALAR_BYTES:], "big")
    if not (0 < r < P256_ORDER and 0 < s < P256_ORDER):
        return False
    try:
        key.verify(encode_dss_signature(r, s), data, _ECDSA)
    except InvalidSignature:
        return False
    return True


# -------------------------------------------------------------- the authority
def issue_certificate(
    root_key: PrivateKey,
    *,
    rsu_id: int,
    rsu_public_key: PublicKey | PrivateKey,
    not_before_s: int,
    not_after_s: int,
    permissions: Permissions,
    deterministic: bool = False,
) -> Certificate:
    """Issue an RSU certificate signed by the road authority's root key.

    Parameters
    ----------
    root_key
        The road authority's root private key.
    rsu_id
        The RSU the certificate speaks for.
    rsu_public_key
        The RSU's public key (a private key is reduced to its public half).
    not_before_s, not_after_s
        Validity period, Unix time [s], inclusive.
    permissions
        The lowest zone speed and the longest zone the RSU may announce, and
        the region it may name positions in (``Permissions(..., region=Region(...))``).
    deterministic
        RFC 6979 signing (reproducible bytes, e.g. for golden vectors).
    """
    point = public_key_bytes(rsu_public_key)
    # Validate the fields (the dataclass does) before signing anything.
    draft = Certificate(rsu_id, point, not_before_s, not_after_s, permissions, bytes(64))
    tbs = cert_tbs(draft.rsu_id, point, not_before_s, not_after_s, draft.permissions)
    signature = sign(root_key, tbs, deterministic=deterministic)
    return Certificate(rsu_id, point, not_before_s, not_after_s, permissions, signature)


def issue_revocation(
    root_key: PrivateKey,
    digests: tuple[bytes, ...],
    *,
    this_update_ms: int,
    next_update_ms: int,
    deterministic: bool = False,
) -> Revocation:
    """Revoke up to four certificates (by digest) under the root key.

    Parameters
    ----------
    root_key
        The road authority's root private key.
    digests
        HashedId8 digests of the certificates withdrawn (0 to 4; none: a
        frame that only says the list is current until ``next_update_ms``).
    this_update_ms, next_update_ms
        Issue time and the time by which the next revocation frame will be
        issued, Unix epoch [ms].
    deterministic
        RFC 6979 signing.
    """
    issuer = key_id(root_key)
    Revocation(issuer, this_update_ms, next_update_ms, digests, bytes(64))  # validates first
    tbs = revocation_tbs(issuer, this_update_ms, next_update_ms, digests)
    signature = sign(root_key, tbs, deterministic=deterministic)
    return Revocation(issuer, this_update_ms, next_update_ms, digests, signature)


def certificate_to_pem(cert: Certificate) -> bytes:
    """Armour a certificate frame as PEM text (label ``RFBUMP CERTIFICATE``)."""
    body = base64.b64encode(cert.to_bytes()).decode("ascii")
    lines = [body[i : i + 64] for i in range(0, len(body), 64)]
    return (
        f"-----BEGIN {CERT_PEM_LABEL}-----\n"
        + "\n".join(lines)
        + f"\n-----END {CERT_PEM_LABEL}-----\n"
    ).encode("ascii")


def load_certificate(data: bytes) -> Certificate:
    """Load a certificate from its PEM armour, its hex, or its raw 127-byte frame.

    This decodes and checks the format only; the root's signature is checked by
    :meth:`rfbump.protocol.Verifier.add_certificate` (or :func:`check_certificate`).
    Read the permissions as ``load_certificate(pem).permissions``.
    """
    text = data.strip()
    if text.startswith(b"-----BEGIN " + CERT_PEM_LABEL.encode()):
        inner = b"".join(
            line.strip() for line in text.splitlines() if line and not line.startswith(b"-----")
        )
        try:
            frame = base64.b64decode(inner, validate=True)
        except binascii.Error:
            raise ParameterError("certificate", "PEM", "valid base64 inside the armour") from None
    elif text and all(c in b"0123456789abcdefABCDEF" for c in text):
        frame = bytes.fromhex(text.decode("ascii")) if len(text) % 2 == 0 else text
    else:
        frame = data
    parsed = parse_frame(frame)
    if not isinstance(parsed.message, Certificate):
        raise UnexpectedFrameTypeError(type(parsed.message).__name__.lower(), "certificate")
    return parsed.message


def check_certificate(cert: Certificate, root: PublicKey) -> bool:
    """Whether ``cert`` carries a valid low-s signature of ``root`` (validity times not checked)."""
    return is_low_s(cert.signature) and verify_signature(root, cert.tbs, cert.signature)


# ----------------------------------------------------------------- the RSU
@dataclass(frozen=True)
class Signer:
    """An RSU's signing identity: its private key and the certificate for that key.

    Parameters
    ----------
    private_key
        The RSU's P-256 private key.
    certificate
        Its certificate; its public key must be the private key's.
    deterministic
        Sign with RFC 6979 nonces (reproducible frames; off for real RSUs).
    """

    private_key: PrivateKey
    certificate: Certificate
    deterministic: bool = False

    def __post_init__(self) -> None:
        if public_key_bytes(self.private_key) != self.certificate.public_key:
            raise ParameterError(
                "certificate",
                self.certificate.digest.hex(),
                "a certificate for this private key's public key",
            )
        object.__setattr__(self, "_digest", self.certificate.digest)

    @property
    def digest(self) -> bytes:
        """The 8-byte digest of the signer's certificate, carried in each beacon."""
        digest: bytes = self.__dict__["_digest"]
        return digest

    def sign_beacon(self, beacon: Beacon) -> bytes:
        """Encode ``beacon`` as a secured frame (121 bytes, with its geometry), signed."""
        if beacon.rsu_id != self.certificate.rsu_id:
            raise ParameterError(
                "rsu_id", beacon.rsu_id, f"{self.certificate.rsu_id} (the certificate's RSU)"
            )
        tbs = secured_tbs(beacon, self.digest)
        return assemble_secured(tbs, sign(self.private_key, tbs, deterministic=self.deterministic))

    def certificate_frame(self) -> bytes:
        """The certificate frame the RSU broadcasts about once a second."""
        return self.certificate.to_bytes()


def encode_beacon(beacon: Beacon, signer: Signer | None = None) -> bytes:
    """Encode a beacon: secured (121 bytes, signed) with a signer, else compact (31 bytes).

    Parameters
    ----------
    beacon
        The settings to announce.
    signer
        The RSU's key and certificate. Without one the frame is the compact
        profile, CRC only: forgeable by anyone, for closed test sites only; it
        has no room for the geometry (see :func:`rfbump.protocol.frame.encode_compact`).
    """
    if signer is None:
        return encode_compact(beacon)
    return signer.sign_beacon(beacon)
