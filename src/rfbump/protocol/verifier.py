"""The IVU's gatekeeper: decides whether a received beacon may be acted upon.

A secured beacon is accepted only when, checked in this order (cheap checks
first, so that a flood of junk costs no signature verification):

1. the frame decodes: length, magic, version, type, CRC, value ranges
   (:mod:`rfbump.protocol.frame`);
2. it is a beacon, and secured (a compact beacon only with ``allow_compact``);
3. its generation time ``t`` is fresh against the receiver's clock ``now``:
   :math:`-\\tau_f \\le now - t \\le \\tau_a` with :math:`\\tau_f` = 40 ms
   (``max_future_ms``) and :math:`\\tau_a` = 2000 ms (``max_age_ms``) by default;
4. its signer's certificate is not revoked and is in the cache of verified
   certificates (learned from certificate frames, or added up front);
4a. ``now`` is not past the beacon's own ``valid_until_ms`` (the settings it
   carries hold until then, and no longer);
5. the certificate is valid at ``now``, is for the same RSU id, and permits what
   the beacon asks (zone speed not below, zone length not above its permissions;
   a disabled beacon asks for nothing) and where: with a region, an enabled
   beacon must name its zone's position, and every position a beacon names
   (zone start, RSU) must lie in the region
   (:class:`~rfbump.errors.ZoneOutsideRegionError`);
5a. the revocation list of the certificate's root is current: once a
   revocation frame of that root has been heard, ``now`` must not be past the
   latest ``next_update_ms`` heard (with ``require_revocation_status`` a root
   whose revocations were never heard counts as overdue too). Past it the
   receiver may have missed a revocation and cannot tell whether the signer is
   still trusted, so it does not act (:class:`~rfbump.errors.RevocationOverdueError`):
   the vehicle keeps the driver's speed, as on a road without the system;
5b. when the receiver gives its own position (``position=(lat, lon)``, from
   GNSS), every position the beacon names lies within ``max_zone_distance_m``
   of it (:class:`~rfbump.errors.ZoneTooFarError`): a genuine beacon recorded
   at one site and relayed or replayed at another names a zone far from the
   vehicle. The default, 6 km, is the paper's longest link (4 km) plus the
   farthest zone start an RSU's settings allow from it (1 km) and the longest
   zone (0.5 km), with room for GNSS error: a vehicle that hears an RSU is
   never that far from its zone. A beacon that names no position cannot be
   checked (the IVU places its zone by the announced offset);
6. its sequence number is newer than the last one accepted from that RSU
   (see :class:`ReplayWindow`);
7. the ECDSA P-256/SHA-256 signature verifies under the certificate's key.

Only then is the RSU's sequence number advanced. Every rejection raises a typed
error from :mod:`rfbump.errors`.

A compact beacon has no geometry of its own: the verifier gives it the
geometry of the last geometry frame of its RSU (accepted only with
``allow_compact``, fresh by the same tolerances, its time known modulo
65.536 s) heard at most ``max_geometry_age_ms`` (3 s: the RSU sends one a
second, so two may be lost) before, and checks that geometry as a secured
beacon's (5b). A geometry frame never changes a secured beacon.

A marker frame is unsigned; it is accepted only while the last beacon
accepted from its RSU, at most ``max_age_ms`` old, announces a marker at the
same distance, or a marker group's lead marker
(:data:`~rfbump.protocol.frame.MARKER_LEAD_M` further;
:class:`~rfbump.errors.UnannouncedMarkerError` otherwise). A
compact beacon's announcement does not replace a fresh secured one.

The verifier keeps state (certificates, revocations, the last sequence number
per RSU) but never reads the clock: the caller passes ``now_ms``.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Final

from cryptography.hazmat.primitives.asymmetric import ec

from rfbump.errors import (
    BadSignatureError,
    CertificateExpiredError,
    CertificateNotYetValidError,
    ExpiredBeaconError,
    FutureFrameError,
    ParameterError,
    PermissionExceededError,
    ReplayedFrameError,
    RevocationOverdueError,
    RevokedError,
    StaleFrameError,
    UnannouncedMarkerError,
    UnexpectedFrameTypeError,
    UnknownSignerError,
    UnsignedFrameError,
    ValueOutOfRangeError,
    ZoneTooFarError,
)
from rfbump.protocol.crypto import (
    PublicKey,
    is_low_s,
    key_id,
    load_certificate,
    public_key_from_bytes,
    verify_signature,
)
from rfbump.protocol.frame import (
    MARKER_LEAD_M,
    MARKER_RAW_NONE,
    TYPE_NAME,
    U48_MAX,
    Beacon,
    Certificate,
    FrameType,
    GeometryFrame,
    MarkerFrame,
    Message,
    ParsedFrame,
    Revocation,
    named_positions,
    parse_frame,
)
from rfbump.protocol.position import distance_m

DEFAULT_MAX_FUTURE_MS: Final = 40
DEFAULT_MAX_AGE_MS: Final = 2000
#: Farthest a position a beacon names may lie from the receiver [m] (module docstring, 5b).
DEFAULT_MAX_ZONE_DISTANCE_M: Final = 6000.0
#: How long a compact RSU's geometry frame holds for its compact beacons [ms].
DEFAULT_MAX_GEOMETRY_AGE_MS: Final = 3000
#: A receiver's own position: (latitude, longitude) [deg], WGS84.
Position = tuple[float, float]
_DAY_MS: Final = 86_400_000


@dataclass(frozen=True, slots=True)
class Tolerances:
    """How far a beacon's generation time may lie from the receiver's clock.

    Parameters
    ----------
    max_future_ms
        Largest lead of the frame's time over the receiver's clock [ms] (default 40).
    max_age_ms
        Largest age of a frame [ms] (default 2000).
    """

    max_future_ms: int = DEFAULT_MAX_FUTURE_MS
    max_age_ms: int = DEFAULT_MAX_AGE_MS

    def __post_init__(self) -> None:
        for name in ("max_future_ms", "max_age_ms"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, int)
                or not 0 <= value <= 86_400_000
            ):
                raise ParameterError(name, value, "integer milliseconds in [0, 86400000]")


class ReplayWindow:
    """The last accepted sequence number (and its frame time) of each RSU.

    A frame with sequence number ``seq`` and time ``t`` from RSU ``r`` is a
    replay when ``seq <= last_seq[r]`` and ``t <= last_t[r] + max_age_ms``.
    The second condition lets an RSU that rebooted (and restarted its sequence
    numbers) be heard again once its frames are newer than anything accepted
    before by more than the freshness window: such a frame cannot have been
    accepted before (it would have advanced ``last_t``), and any older frame is
    refused as stale anyway.

    The table holds at most ``capacity`` RSUs; beyond that it drops the RSU
    heard least recently (whose frames would be stale unless it was heard
    within the last ``max_age_ms``).

    Parameters
    ----------
    max_age_ms
        The freshness window [ms] (the verifier's ``max_age_ms``).
    capacity
        Most RSUs remembered.
    """

    def __init__(self, max_age_ms: int, capacity: int = 65_536) -> None:
        if capacity < 1:
            raise ParameterError("capacity", capacity, ">= 1")
        self.max_age_ms = max_age_ms
        self.capacity = capacity
        self._last: OrderedDict[int, tuple[int, int]] = OrderedDict()

    def check(self, rsu_id: int, seq: int, time_ms: int) -> None:
        """Raise :class:`ReplayedFrameError` if the frame is not newer than the last accepted."""
        last = self._last.get(rsu_id)
        if last is not None and seq <= last[0] and time_ms <= last[1] + self.max_age_ms:
            raise ReplayedFrameError(rsu_id, seq, last[0])

    def accept(self, rsu_id: int, seq: int, time_ms: int) -> None:
        """Record an accepted frame."""
        last = self._last
        last[rsu_id] = (seq, time_ms)
        last.move_to_end(rsu_id)
        if len(last) > self.capacity:
            last.popitem(last=False)

    def last_seq(self, rsu_id: int) -> int | None:
        """The last accepted sequence number of an RSU, or ``None``."""
        entry = self._last.get(rsu_id)
        return None if entry is None else entry[0]

    def __len__(self) -> int:
        return len(self._last)


@dataclass(frozen=True, slots=True)
class _CachedCertificate:
    certificate: Certificate
    issuer: bytes  # key id of the root whose signature verified
    frame: bytes
    key: PublicKey
    not_before_ms: int
    not_after_ms: int


class Verifier:
    """Verify beacons against trusted road-authority roots (what an IVU runs).

    Parameters
    ----------
    trust_roots
        The road authorities' root public keys.
    tolerances
        Freshness limits (defaults: 40 ms ahead, 2 s old).
    allow_compact
        Accept compact (unsigned) beacons, with freshness and replay checks only.
        For closed test sites; never on a public road.
    max_certificates
        Size of the verified-certificate cache (least recently used dropped first).
    max_rsus
        Size of the per-RSU replay table.
    require_revocation_status
        Refuse beacons under a root whose revocation frames were never heard
        (by default such a root is trusted until its first revocation frame,
        and from then on only while that list is current).
    max_zone_distance_m
        Farthest a position a beacon names may lie from the receiver's own,
        when the receiver gives it [m] (default 6000; module docstring, 5b).
    max_geometry_age_ms
        How long a geometry frame holds for its RSU's compact beacons [ms]
        (default 3000).

    Examples
    --------
    >>> verifier = Verifier([root_public_key])            # doctest: +SKIP
    >>> verifier.process(certificate_frame, now_ms)       # doctest: +SKIP
    >>> beacon = verifier.verify(beacon_frame, now_ms)    # doctest: +SKIP
    """

    def __init__(
        self,
        trust_roots: Iterable[PublicKey],
        tolerances: Tolerances | None = None,
        *,
        allow_compact: bool = False,
        max_certificates: int = 1024,
        max_rsus: int = 65_536,
        require_revocation_status: bool = False,
        max_zone_distance_m: float = DEFAULT_MAX_ZONE_DISTANCE_M,
        max_geometry_age_ms: int = DEFAULT_MAX_GEOMETRY_AGE_MS,
    ) -> None:
        self.tolerances = Tolerances() if tolerances is None else tolerances
        self.allow_compact = allow_compact
        if (
            isinstance(max_zone_distance_m, bool)
            or not isinstance(max_zone_distance_m, int | float)
            or not 0 < max_zone_distance_m <= 20_000_000
        ):
            raise ParameterError("max_zone_distance_m", max_zone_distance_m, "(0, 2e7] m")
        self.max_zone_distance_m = float(max_zone_distance_m)
        if (
            isinstance(max_geometry_age_ms, bool)
            or not isinstance(max_geometry_age_ms, int)
            or not 0 <= max_geometry_age_ms <= 60_000
        ):
            raise ParameterError(
                "max_geometry_age_ms", max_geometry_age_ms, "integer milliseconds in [0, 60000]"
            )
        self.max_geometry_age_ms = max_geometry_age_ms
        self.require_revocation_status = require_revocation_status
        #: Per root (issuer id): the latest ``next_update_ms`` of its revocation frames.
        self._revocations_until: dict[bytes, int] = {}
        self._roots: dict[bytes, PublicKey] = {}
        for root in trust_roots:
            if not isinstance(root, ec.EllipticCurvePublicKey):
                raise ParameterError("trust_roots", type(root).__name__, "P-256 public keys")
            self._roots[key_id(root)] = root
        if max_certificates < 1:
            raise ParameterError("max_certificates", max_certificates, ">= 1")
        self._max_certificates = max_certificates
        self._certs: OrderedDict[bytes, _CachedCertificate] = OrderedDict()
        self._revoked: set[bytes] = set()
        #: Replay window of secured beacons.
        self.replay = ReplayWindow(self.tolerances.max_age_ms, max_rsus)
        #: A separate window for compact beacons, so that a forged compact frame
        #: (anyone can make one) never blocks an RSU's genuine secured beacons.
        self.replay_compact = ReplayWindow(self.tolerances.max_age_ms, max_rsus)
        self._max_rsus = max_rsus
        #: Per RSU: the last geometry frame accepted and when [ms].
        self._geometry: OrderedDict[int, tuple[GeometryFrame, int]] = OrderedDict()
        #: Per RSU: the marker distance (raw) its last accepted beacon announced,
        #: when [ms], and whether that beacon was secured.
        self._markers: OrderedDict[int, tuple[int, int, bool]] = OrderedDict()

    # ------------------------------------------------------------ certificates
    def add_certificate(
        self, certificate: Certificate | bytes, now_ms: int | None = None
    ) -> Certificate:
        """Check a certificate against the trusted roots and cache it by digest.

        Parameters
        ----------
        certificate
            A :class:`Certificate`, its frame bytes, or its PEM.
        now_ms
            The receiver's time [ms]; when given, a certificate already expired
            is refused (it could only evict useful entries from the cache).

        Raises
        ------
        UnknownSignerError
            Its issuer is not a trusted root.
        BadSignatureError
            The root's signature does not verify.
        RevokedError
            It has been revoked.
        CertificateExpiredError
            It expired before ``now_ms``.
        ValueOutOfRangeError
            Its public key is not a point on P-256.
        """
        cert = (
            certificate if isinstance(certificate, Certificate) else load_certificate(certificate)
        )
        return self._add_certificate(cert, cert.to_bytes(), now_ms)

    def _add_certificate(self, cert: Certificate, frame: bytes, now_ms: int | None) -> Certificate:
        digest = cert.digest
        if digest in self._revoked:
            raise RevokedError(digest)
        cached = self._certs.get(digest)
        if cached is not None and cached.frame == frame:
            self._certs.move_to_end(digest)
            return cached.certificate
        if now_ms is not None and now_ms > cert.not_after_s * 1000 + 999:
            raise CertificateExpiredError(
                digest, now_ms / 1000, cert.not_before_s, cert.not_after_s
            )
        if not is_low_s(cert.signature):
            # Its twin (r, n - s) is the one encoding of this certificate: a
            # high-s copy would carry another digest than the one revoked.
            raise BadSignatureError(
                f"certificate {digest.hex()} (for RSU {cert.rsu_id}): signature not in "
                "low-s form, the only encoding a certificate may have"
            )
        # The certificate names no issuer: the root is the one whose signature verifies.
        tbs, signature = cert.tbs, cert.signature
        issuer = next(
            (k for k, root in self._roots.items() if verify_signature(root, tbs, signature)), None
        )
        if issuer is None:
            raise UnknownSignerError(digest, "trusted root's signature on the certificate")
        try:
            key = public_key_from_bytes(cert.public_key)
        except ParameterError:
            raise ValueOutOfRangeError(
                "public_key", cert.public_key[0], "a point on P-256"
            ) from None
        self._certs[digest] = _CachedCertificate(
            cert,
            issuer,
            frame,
            key,
            cert.not_before_s * 1000,
            cert.not_after_s * 1000 + 999,
        )
        self._certs.move_to_end(digest)
        if len(self._certs) > self._max_certificates:
            self._certs.popitem(last=False)
        return cert

    def certificate(self, digest: bytes) -> Certificate | None:
        """The cached, verified certificate with this digest, or ``None``."""
        cached = self._certs.get(digest)
        return None if cached is None else cached.certificate

    def certificate_issuer(self, digest: bytes) -> bytes | None:
        """The key id of the root that signed the cached certificate ``digest``, or ``None``."""
        cached = self._certs.get(digest)
        return None if cached is None else cached.issuer

    @property
    def certificate_count(self) -> int:
        """How many verified certificates are cached."""
        return len(self._certs)

    # ------------------------------------------------------------- revocation
    def revoke(self, digest: bytes) -> None:
        """Revoke a certificate by digest on local authority (e.g. a list shipped with the IVU)."""
        if not isinstance(digest, bytes) or len(digest) != 8:
            raise ParameterError("digest", digest, "8 bytes")
        self._revoked.add(digest)
        self._certs.pop(digest, None)

    def is_revoked(self, digest: bytes) -> bool:
        """Whether a certificate digest has been revoked."""
        return digest in self._revoked

    def revocations_current_until(self, issuer_id: bytes) -> int | None:
        """The latest ``next_update_ms`` heard from a root's revocations, or ``None``."""
        return self._revocations_until.get(issuer_id)

    def apply_revocation(self, revocation: Revocation | bytes) -> Revocation:
        """Check a revocation's root signature, revoke what it lists, note its next update.

        Revocations add up (a digest once revoked stays revoked), and the list
        of the root counts as current until the latest ``next_update_ms`` of
        any of its revocation frames heard, so an old frame replayed neither
        un-revokes anything nor shortens the list's life.
        """
        if isinstance(revocation, Revocation):
            rev = revocation
        else:
            parsed = parse_frame(revocation)
            if not isinstance(parsed.message, Revocation):
                raise UnexpectedFrameTypeError(_kind(parsed), "revocation")
            rev = parsed.message
        root = self._roots.get(rev.issuer_id)
        if root is None:
            raise UnknownSignerError(rev.issuer_id, "root key")
        if not verify_signature(root, rev.tbs, rev.signature):
            raise BadSignatureError("revocation")
        for digest in rev.digests:
            self.revoke(digest)
        until = self._revocations_until.get(rev.issuer_id, -1)
        self._revocations_until[rev.issuer_id] = max(until, rev.next_update_ms)
        return rev

    # ---------------------------------------------------------------- beacons
    def process(self, frame: bytes, now_ms: int, position: Position | None = None) -> Message:
        """Handle any received frame: verify a beacon, cache a certificate, apply a
        revocation, note a geometry frame, check a marker frame.

        ``position`` is the receiver's own (latitude, longitude) [deg] when it
        knows it (GNSS): a beacon naming a zone far from it is refused (5b).
        """
        _check_now(now_ms)
        receiver = _check_position(position)
        parsed = parse_frame(frame)
        if parsed.frame_type is FrameType.CERTIFICATE:
            assert isinstance(parsed.message, Certificate)
            return self._add_certificate(parsed.message, bytes(frame), now_ms)
        if parsed.frame_type is FrameType.REVOCATION:
            assert isinstance(parsed.message, Revocation)
            return self.apply_revocation(parsed.message)
        if parsed.frame_type is FrameType.GEOMETRY:
            assert isinstance(parsed.message, GeometryFrame)
            return self._accept_geometry(parsed.message, now_ms)
        if parsed.frame_type is FrameType.MARKER:
            assert isinstance(parsed.message, MarkerFrame)
            return self._check_marker(parsed.message, now_ms)
        return self._verify_beacon(parsed, now_ms, receiver)

    def verify(self, frame: bytes, now_ms: int, position: Position | None = None) -> Beacon:
        """Verify one beacon frame received at ``now_ms`` [ms, Unix epoch] and return it.

        ``position``: the receiver's own (latitude, longitude) [deg], if known.
        Raises a :class:`~rfbump.errors.FrameError` when it does not decode and
        a :class:`~rfbump.errors.VerificationError` when it must not be acted upon.
        """
        _check_now(now_ms)
        receiver = _check_position(position)
        parsed = parse_frame(frame)
        if parsed.frame_type is not FrameType.BEACON_SECURED and (
            parsed.frame_type is not FrameType.BEACON_COMPACT
        ):
            raise UnexpectedFrameTypeError(_kind(parsed), "beacon")
        return self._verify_beacon(parsed, now_ms, receiver)

    def check_position(self, beacon: Beacon, lat_deg: float, lon_deg: float) -> None:
        """Refuse a beacon that names a position far from the receiver at (lat, lon).

        What :meth:`verify` does with ``position`` (module docstring, 5b), for
        an IVU that learns its position after the beacon was verified.

        Raises
        ------
        ZoneTooFarError
            A position the beacon names (zone start or RSU) lies farther than
            ``max_zone_distance_m`` from the receiver.
        ParameterError
            The receiver's position is not a finite WGS84 position.
        """
        receiver = _check_position((lat_deg, lon_deg))
        assert receiver is not None
        for field, where in named_positions(beacon):
            d = distance_m(where[0], where[1], receiver[0], receiver[1])
            if d > self.max_zone_distance_m:
                raise ZoneTooFarError(field, where, receiver, d, self.max_zone_distance_m)

    def geometry(self, rsu_id: int, now_ms: int) -> GeometryFrame | None:
        """The geometry frame of ``rsu_id`` that holds at ``now_ms``, or ``None``."""
        entry = self._geometry.get(rsu_id)
        if entry is None or now_ms - entry[1] > self.max_geometry_age_ms:
            return None
        return entry[0]

    def _accept_geometry(self, geometry: GeometryFrame, now_ms: int) -> GeometryFrame:
        if not self.allow_compact:
            raise UnsignedFrameError()
        self._check_fresh(geometry.age_ms(now_ms))
        table = self._geometry
        table[geometry.rsu_id] = (geometry, now_ms)
        table.move_to_end(geometry.rsu_id)
        if len(table) > self._max_rsus:
            table.popitem(last=False)
        return geometry

    def is_lead(self, marker: MarkerFrame) -> bool:
        """Whether an accepted marker frame is its group's lead (:data:`MARKER_LEAD_M` out)."""
        entry = self._markers.get(marker.rsu_id)
        if entry is None or entry[0] == MARKER_RAW_NONE:
            return False
        return round(marker.distance_m * 10) == entry[0] + round(MARKER_LEAD_M * 10)

    def _check_marker(self, marker: MarkerFrame, now_ms: int) -> MarkerFrame:
        entry = self._markers.get(marker.rsu_id)
        fresh = entry is not None and now_ms - entry[1] <= self.tolerances.max_age_ms
        announced = entry[0] if entry is not None and fresh else MARKER_RAW_NONE
        said_raw = round(marker.distance_m * 10)
        lead_raw = round(MARKER_LEAD_M * 10)
        if announced == MARKER_RAW_NONE or said_raw not in (announced, announced + lead_raw):
            said = None if announced == MARKER_RAW_NONE else announced / 10
            raise UnannouncedMarkerError(marker.rsu_id, marker.distance_m, said)
        return marker

    def _note_marker(self, beacon: Beacon, now_ms: int, secured: bool) -> None:
        table = self._markers
        entry = table.get(beacon.rsu_id)
        if (
            not secured
            and entry is not None
            and entry[2]
            and now_ms - entry[1] <= self.tolerances.max_age_ms
        ):
            return  # a compact beacon never overrides a fresh secured announcement
        m = beacon.marker_distance_m
        table[beacon.rsu_id] = (MARKER_RAW_NONE if m is None else round(m * 10), now_ms, secured)
        table.move_to_end(beacon.rsu_id)
        if len(table) > self._max_rsus:
            table.popitem(last=False)

    def _check_fresh(self, age_ms: int) -> None:
        if -age_ms > self.tolerances.max_future_ms:
            raise FutureFrameError(int(-age_ms), self.tolerances.max_future_ms)
        if age_ms > self.tolerances.max_age_ms:
            raise StaleFrameError(int(age_ms), self.tolerances.max_age_ms)

    def _verify_beacon(self, parsed: ParsedFrame, now_ms: int, receiver: Position | None) -> Beacon:
        beacon = parsed.message
        assert isinstance(beacon, Beacon)
        secured = parsed.frame_type is FrameType.BEACON_SECURED
        if not secured and not self.allow_compact:
            raise UnsignedFrameError()
        self._check_fresh(now_ms - beacon.time_ms)
        if now_ms > beacon.valid_until_ms:
            raise ExpiredBeaconError(beacon.valid_until_ms, now_ms)
        cached = None
        if secured:
            digest = parsed.signer_digest
            if digest in self._revoked:
                raise RevokedError(digest)
            cached = self._certs.get(digest)
            if cached is None:
                raise UnknownSignerError(digest)
            if now_ms > cached.not_after_ms:
                c = cached.certificate
                raise CertificateExpiredError(digest, now_ms / 1000, c.not_before_s, c.not_after_s)
            if now_ms < cached.not_before_ms:
                c = cached.certificate
                raise CertificateNotYetValidError(
                    digest, now_ms / 1000, c.not_before_s, c.not_after_s
                )
            issuer = cached.issuer
            until = self._revocations_until.get(issuer)
            if (until is None and self.require_revocation_status) or (
                until is not None and now_ms > until
            ):
                raise RevocationOverdueError(issuer, until, now_ms)
            if beacon.rsu_id != cached.certificate.rsu_id:
                raise PermissionExceededError(
                    "rsu_id", beacon.rsu_id, f"only RSU {cached.certificate.rsu_id}"
                )
            cached.certificate.permissions.check(beacon)
        else:
            geometry = self.geometry(beacon.rsu_id, now_ms)
            if geometry is not None:
                beacon = beacon.with_geometry(geometry)
        if receiver is not None:
            self.check_position(beacon, receiver[0], receiver[1])
        window = self.replay if secured else self.replay_compact
        window.check(beacon.rsu_id, beacon.seq, beacon.time_ms)
        if cached is not None:
            if not verify_signature(cached.key, parsed.signed_bytes, parsed.signature):
                raise BadSignatureError(f"beacon from RSU {beacon.rsu_id} seq {beacon.seq}")
            self._certs.move_to_end(parsed.signer_digest)
        window.accept(beacon.rsu_id, beacon.seq, beacon.time_ms)
        self._note_marker(beacon, now_ms, secured)
        return beacon


def _check_now(now_ms: int) -> None:
    """The receiver's clock must be a time a frame can carry (Unix ms, 48 bits)."""
    if isinstance(now_ms, bool) or not isinstance(now_ms, int) or not 0 <= now_ms <= U48_MAX:
        raise ParameterError("now_ms", now_ms, f"integer Unix milliseconds in [0, {U48_MAX}]")


def _check_position(position: Position | None) -> Position | None:
    """The receiver's position must be a finite WGS84 (lat, lon) in degrees, or None."""
    if position is None:
        return None
    allowed = "(latitude in [-90, 90], longitude in [-180, 180]) degrees, finite"
    if not isinstance(position, tuple) or len(position) != 2:
        raise ParameterError("position", position, allowed)
    lat, lon = position
    for value, limit in ((lat, 90.0), (lon, 180.0)):
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
            or abs(value) > limit
        ):
            raise ParameterError("position", position, allowed)
    return float(lat), float(lon)


def _kind(parsed: ParsedFrame) -> str:
    return TYPE_NAME[parsed.frame_type]
