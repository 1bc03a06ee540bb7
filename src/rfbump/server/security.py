"""Passwords, tokens, device credentials and CSRF tokens.

- Passwords: argon2id (``argon2-cffi``), salted and slow on purpose.
- Bearer tokens and dashboard sessions: 256 random bits shown once to the
  client; the database keeps only their SHA-256 and an expiry time. A
  high-entropy random secret needs no slow hash (there is nothing to guess),
  and a fast one keeps a poll from 10,000 RSUs cheap.
- Device credentials: ``rsu-<id>.<secret>``, the secret 256 random bits, stored
  as its SHA-256. Compared in constant time.
- CSRF: an HMAC-SHA-256 of the session token under the server's secret key
  (synchronizer token); the login form, which has no session yet, uses a
  double-submit cookie signed the same way.
"""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError

DEVICE_PREFIX = "rsu-"
#: argon2id cost: (time_cost, memory_cost [KiB]); RFC 9106's second recommended option.
DEFAULT_ARGON2_COST = (3, 65536)
_HASHERS: dict[tuple[int, int], PasswordHasher] = {}


def _hasher(cost: tuple[int, int] | None) -> PasswordHasher:
    key = cost or DEFAULT_ARGON2_COST
    if key not in _HASHERS:
        _HASHERS[key] = PasswordHasher(time_cost=key[0], memory_cost=key[1], parallelism=4)
    return _HASHERS[key]


def hash_password(password: str, cost: tuple[int, int] | None = None) -> str:
    """Argon2id hash of ``password`` (PHC string with its salt and parameters)."""
    return _hasher(cost).hash(password)


def verify_password(password_hash: str, password: str) -> bool:
    """True if ``password`` matches ``password_hash`` (its parameters are in the hash)."""
    try:
        return _hasher(None).verify(password_hash, password)
    except (VerifyMismatchError, VerificationError, InvalidHashError):
        return False


_DUMMY: dict[tuple[int, int] | None, str] = {}


def dummy_hash(cost: tuple[int, int] | None = None) -> str:
    """A hash to check against when the user does not exist (same cost, same timing)."""
    if cost not in _DUMMY:
        _DUMMY[cost] = hash_password(secrets.token_urlsafe(16), cost)
    return _DUMMY[cost]


def new_token() -> str:
    """A fresh random token (256 bits, URL-safe)."""
    return secrets.token_urlsafe(32)


def token_digest(token: str) -> str:
    """SHA-256 hex digest under which a token is stored."""
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def new_device_credential(rsu_id: int) -> tuple[str, str]:
    """A new device credential for RSU ``rsu_id``: ``(credential, stored_digest)``."""
    secret = secrets.token_urlsafe(32)
    return f"{DEVICE_PREFIX}{rsu_id}.{secret}", token_digest(secret)


#: ``rsu-<id>.<secret>``: the id in ASCII digits (``str.isdigit`` also takes "²", which
#: ``int`` refuses), the secret URL-safe base64 as :func:`new_device_credential` makes it.
_DEVICE_CREDENTIAL = re.compile(r"rsu-([0-9]{1,10})\.([A-Za-z0-9_-]{1,128})")


def parse_device_credential(credential: str) -> tuple[int, str] | None:
    """Split ``rsu-<id>.<secret>`` into ``(id, secret)``; None if it is not one."""
    m = _DEVICE_CREDENTIAL.fullmatch(credential)
    if m is None:
        return None
    return int(m.group(1)), m.group(2)


def digest_matches(stored_digest: str, secret: str) -> bool:
    """Constant-time comparison of a secret against its stored digest."""
    return hmac.compare_digest(stored_digest, token_digest(secret))


def csrf_token(secret_key: str, bound_to: str) -> str:
    """CSRF token bound to a session token (or a pre-login nonce)."""
    mac = hmac.new(secret_key.encode("utf-8"), b"csrf:" + bound_to.encode("utf-8"), "sha256")
    return mac.hexdigest()


def same_secret(expected: str, presented: str) -> bool:
    """Constant-time comparison of a presented secret (any text a client sends).

    ``hmac.compare_digest`` raises TypeError for a str with non-ASCII characters:
    such a secret is simply not the expected (ASCII) one.
    """
    return presented.isascii() and hmac.compare_digest(expected, presented)


def csrf_ok(secret_key: str, bound_to: str, presented: str | None) -> bool:
    """True if ``presented`` is the CSRF token for ``bound_to``."""
    if not presented or not bound_to:
        return False
    return same_secret(csrf_token(secret_key, bound_to), presented)
