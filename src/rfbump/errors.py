"""The one exception tree of rfbump.

Every error the library raises on bad input derives from :class:`RfBumpError`,
so a caller (and the CLI, which turns it into one clear line and exit code 2)
can catch them all. Each error says what is wrong and where.

Tree::

    RfBumpError
    ├── ParameterError (also ValueError)   a value outside its allowed range
    ├── ConfigError                        a configuration or scenario file
    │   └── ScenarioError
    ├── DataError                          a data file (measurements, traces)
    ├── BackendError                       a backend could not be loaded or used
    │   ├── BackendNotFoundError
    │   ├── BackendUnavailableError        its optional dependency is missing
    │   └── GnssError                      a GNSS source cannot be opened or read
    ├── FrameError                         a beacon frame that does not decode
    │   └── ... (see the protocol section below)
    └── VerificationError                  a frame that decodes but is not trusted
        └── ... (see the protocol section below)
"""

from __future__ import annotations

from typing import Any


class RfBumpError(Exception):
    """Root of every error rfbump raises on bad input or a failed operation."""


class ParameterError(RfBumpError, ValueError):
    """A parameter outside its allowed range.

    Parameters
    ----------
    name
        The parameter's name as the user knows it (field or option name).
    value
        The offending value.
    allowed
        A short description of the allowed range, e.g. ``"(0, 1.5]"``.
    """

    def __init__(self, name: str, value: Any, allowed: str) -> None:
        self.name = name
        self.value = value
        self.allowed = allowed
        super().__init__(f"{name} = {short_repr(value)} is out of range: allowed {allowed}")


def short_repr(value: Any, limit: int = 60) -> str:
    """``repr(value)`` for a message: one line, at most about ``limit`` characters.

    A huge integer (past Python's 4300-digit conversion limit) is described by
    its size instead, and a long repr is cut with its length given.
    """
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 192:
        digits = str(len(str(abs(value)))) if value.bit_length() < 14_000 else "over 4,000"
        return f"<an integer of {digits} digits>"
    text = repr(value)
    if len(text) > limit:
        return f"{text[: limit - 20]}... ({len(text)} characters)"
    return text


class ConfigError(RfBumpError):
    """A configuration file (or one key in it) that is missing or invalid."""

    def __init__(self, message: str, *, file: str | None = None, key: str | None = None) -> None:
        self.file = file
        self.key = key
        where = ""
        if file is not None:
            where = f"{file}: "
        if key is not None:
            where += f"{key}: "
        super().__init__(f"{where}{message}")


class ScenarioError(ConfigError):
    """A simulation scenario file that does not validate."""


class DataError(RfBumpError):
    """A data file (measurements, traces, recordings) that cannot be used."""


class BackendError(RfBumpError):
    """A backend (radio, limiter, database, simulator) failed."""


class BackendNotFoundError(BackendError):
    """No backend of that name exists."""


class BackendUnavailableError(BackendError):
    """The backend exists but its optional dependency is not installed."""


# --- protocol (beacon frames) -------------------------------------------------
# The codec's rejections (FrameError) and the verifier's (VerificationError):
#
# ├── FrameError                         a beacon frame that does not decode
# │   ├── FrameLengthError               wrong length for its type
# │   │   └── TruncatedFrameError        shorter than its type (or the header) needs
# │   ├── BadMagicError, UnsupportedVersionError, UnknownFrameTypeError
# │   ├── UnexpectedFrameTypeError       e.g. a certificate handed to ``verify``
# │   ├── CrcMismatchError
# │   └── ValueOutOfRangeError           a raw field outside the format's range
# └── VerificationError                  a frame that decodes but is not trusted
#     ├── UnsignedFrameError             compact beacon where signatures are required
#     ├── UnknownSignerError, BadSignatureError, RevokedError
#     ├── CertificateValidityError
#     │   ├── CertificateExpiredError
#     │   └── CertificateNotYetValidError
#     ├── PermissionExceededError
#     │   └── ZoneOutsideRegionError     a position outside the certificate's region
#     ├── ZoneTooFarError                a zone far from the receiver (relay, replay)
#     ├── UnannouncedMarkerError         a marker frame no beacon of its RSU announced
#     ├── StaleFrameError, FutureFrameError
#     ├── ExpiredBeaconError             past the beacon's own valid_until
#     ├── RevocationOverdueError         the root's revocation list is past its next update
#     └── ReplayedFrameError


class FrameError(RfBumpError):
    """A frame that does not decode."""


class FrameLengthError(FrameError):
    """A frame whose length is not the one its type requires.

    Parameters
    ----------
    expected
        The length the frame's type requires [bytes].
    got
        The length received [bytes].
    frame_type
        The frame type's name, or ``"frame"`` when the header itself is cut.
    """

    def __init__(self, expected: int, got: int, frame_type: str = "frame") -> None:
        self.expected = expected
        self.got = got
        self.frame_type = frame_type
        super().__init__(self._describe())

    def _describe(self) -> str:
        return f"{self.frame_type}: {self.got} bytes, expected exactly {self.expected}"


class TruncatedFrameError(FrameLengthError):
    """A frame shorter than its type (or the header) requires."""

    def _describe(self) -> str:
        return f"truncated {self.frame_type}: {self.got} bytes, needs {self.expected}"


class BadMagicError(FrameError):
    """The first two bytes are not the rfbump magic."""

    def __init__(self, found: bytes, expected: bytes) -> None:
        self.found = found
        self.expected = expected
        super().__init__(f"bad magic {found.hex()}: expected {expected.hex()}")


class UnsupportedVersionError(FrameError):
    """A protocol version this codec does not speak."""

    def __init__(self, version: int, supported: tuple[int, ...], note: str = "") -> None:
        self.version = version
        self.supported = supported
        super().__init__(
            f"unsupported protocol version {version}: supported {list(supported)}"
            + (f" ({note})" if note else "")
        )


class UnknownFrameTypeError(FrameError):
    """A frame-type code that names no frame type."""

    def __init__(self, code: int) -> None:
        self.code = code
        super().__init__(f"unknown frame type code {code:#x}")


class UnexpectedFrameTypeError(FrameError):
    """A valid frame of another type than the one asked for (e.g. a certificate to ``verify``)."""

    def __init__(self, got: str, expected: str) -> None:
        self.got = got
        self.expected = expected
        super().__init__(f"got a {got} frame where a {expected} frame was expected")


class CrcMismatchError(FrameError):
    """The frame's CRC does not match its contents (a radio error or tampering)."""

    def __init__(self, computed: int, found: int) -> None:
        self.computed = computed
        self.found = found
        super().__init__(
            f"CRC-16/CCITT-FALSE mismatch: frame says {found:#06x}, contents give {computed:#06x}"
        )


class ValueOutOfRangeError(FrameError):
    """A field whose raw value lies outside the range the format allows."""

    def __init__(self, field: str, raw: int, allowed: str) -> None:
        self.field = field
        self.raw = raw
        self.allowed = allowed
        super().__init__(f"field {field}: raw value {raw} is out of range: allowed {allowed}")


class VerificationError(RfBumpError):
    """A frame that decodes but must not be acted upon."""


class UnsignedFrameError(VerificationError):
    """A compact (CRC-only) beacon offered to a verifier that requires signatures."""

    def __init__(self) -> None:
        super().__init__(
            "compact beacon has no signature: refused (compact frames are for closed test "
            "sites only; enable them explicitly)"
        )


class UnknownSignerError(VerificationError):
    """No cached certificate (or trusted root) has this digest or key id."""

    def __init__(self, digest: bytes, what: str = "certificate") -> None:
        self.digest = digest
        self.what = what
        super().__init__(f"unknown signer: no verified {what} with digest {digest.hex()}")


class BadSignatureError(VerificationError):
    """An ECDSA signature that does not verify."""

    def __init__(self, what: str) -> None:
        self.what = what
        super().__init__(f"bad signature on {what}")


class CertificateValidityError(VerificationError):
    """A certificate used outside its validity period."""

    def __init__(self, digest: bytes, now_s: float, not_before_s: int, not_after_s: int) -> None:
        self.digest = digest
        self.now_s = now_s
        self.not_before_s = not_before_s
        self.not_after_s = not_after_s
        super().__init__(self._describe())

    def _describe(self) -> str:
        return (
            f"certificate {self.digest.hex()} not valid at t = {self.now_s:.3f} s "
            f"(valid [{self.not_before_s}, {self.not_after_s}] s)"
        )


class CertificateExpiredError(CertificateValidityError):
    """The certificate's ``not_after`` lies before the receiver's time."""

    def _describe(self) -> str:
        return (
            f"certificate {self.digest.hex()} expired: not after {self.not_after_s} s, "
            f"now {self.now_s:.3f} s"
        )


class CertificateNotYetValidError(CertificateValidityError):
    """The certificate's ``not_before`` lies after the receiver's time."""

    def _describe(self) -> str:
        return (
            f"certificate {self.digest.hex()} not yet valid: not before {self.not_before_s} s, "
            f"now {self.now_s:.3f} s"
        )


class PermissionExceededError(VerificationError):
    """A beacon that asks for more than its signer's certificate permits."""

    def __init__(self, field: str, requested: Any, allowed: str) -> None:
        self.field = field
        self.requested = requested
        self.allowed = allowed
        super().__init__(
            f"permission exceeded: {field} = {requested!r}, certificate allows {allowed}"
        )


def _position_text(position: tuple[float, float]) -> str:
    return f"({position[0]:.7f}, {position[1]:.7f})"


class ZoneOutsideRegionError(PermissionExceededError):
    """A beacon naming a position outside its certificate's region (or no zone at all).

    Parameters
    ----------
    field
        The beacon's fields at fault, e.g. ``"zone_lat_deg/zone_lon_deg"``.
    position
        The position the beacon names (``None``: it names no zone position).
    distance_m
        Its distance from the region's centre [m] (``None`` with no position).
    centre, radius_m
        The certificate's region: its centre (lat, lon) [deg] and radius [m].
    """

    def __init__(
        self,
        field: str,
        position: tuple[float, float] | None,
        distance_m: float | None,
        centre: tuple[float, float],
        radius_m: float,
    ) -> None:
        self.field = field
        self.requested = position
        self.distance_m = distance_m
        self.allowed = f"within {radius_m:g} m of {_position_text(centre)}"
        if position is None or distance_m is None:
            what = "the beacon names no zone position"
        else:
            what = (
                f"{field} = {_position_text(position)} lies {distance_m:.0f} m from the "
                "centre of its certificate's region"
            )
        VerificationError.__init__(
            self, f"zone outside the certificate's region: {what}; allowed {self.allowed}"
        )


class ZoneTooFarError(VerificationError):
    """A beacon naming a position farther from the receiver than it can hear an RSU.

    A genuine beacon recorded at one site and relayed or replayed at another
    names the first site's zone: far from the vehicle that receives it.
    """

    def __init__(
        self,
        field: str,
        position: tuple[float, float],
        receiver: tuple[float, float],
        distance_m: float,
        max_distance_m: float,
    ) -> None:
        self.field = field
        self.position = position
        self.receiver = receiver
        self.distance_m = distance_m
        self.max_distance_m = max_distance_m
        super().__init__(
            f"zone too far from the receiver: {field} = {_position_text(position)} lies "
            f"{distance_m:.0f} m from the receiver at {_position_text(receiver)}, at most "
            f"{max_distance_m:g} m allowed (a relayed or replayed beacon)"
        )


class UnannouncedMarkerError(VerificationError):
    """A marker frame whose RSU has not announced a marker at that distance (lately)."""

    def __init__(self, rsu_id: int, distance_m: float, announced_m: float | None) -> None:
        self.rsu_id = rsu_id
        self.distance_m = distance_m
        self.announced_m = announced_m
        said = (
            "no fresh beacon of it announces a marker"
            if announced_m is None
            else f"its beacons announce a marker {announced_m:g} m before the zone"
        )
        super().__init__(
            f"unannounced marker: RSU {rsu_id} marker frame says {distance_m:g} m, but {said}"
        )


class StaleFrameError(VerificationError):
    """A frame generated longer ago than the receiver tolerates."""

    def __init__(self, age_ms: int, max_age_ms: int) -> None:
        self.age_ms = age_ms
        self.max_age_ms = max_age_ms
        super().__init__(f"stale frame: generated {age_ms} ms ago, at most {max_age_ms} ms allowed")


class FutureFrameError(VerificationError):
    """A frame whose generation time lies ahead of the receiver's clock beyond tolerance."""

    def __init__(self, ahead_ms: int, max_future_ms: int) -> None:
        self.ahead_ms = ahead_ms
        self.max_future_ms = max_future_ms
        super().__init__(
            f"frame from the future: {ahead_ms} ms ahead, at most {max_future_ms} ms allowed"
        )


class ReplayedFrameError(VerificationError):
    """A sequence number not newer than the last one accepted from that RSU."""

    def __init__(self, rsu_id: int, seq: int, last_seq: int) -> None:
        self.rsu_id = rsu_id
        self.seq = seq
        self.last_seq = last_seq
        super().__init__(
            f"replayed frame: RSU {rsu_id} seq {seq} is not newer than accepted seq {last_seq}"
        )


class RevokedError(VerificationError):
    """A certificate that the road authority has revoked."""

    def __init__(self, digest: bytes) -> None:
        self.digest = digest
        super().__init__(f"certificate {digest.hex()} is revoked")


class ExpiredBeaconError(VerificationError):
    """A beacon received after its own ``valid_until``: its settings no longer hold."""

    def __init__(self, valid_until_ms: int, now_ms: int) -> None:
        self.valid_until_ms = valid_until_ms
        self.now_ms = now_ms
        super().__init__(
            f"expired beacon: valid until {valid_until_ms} ms, received at {now_ms} ms "
            f"({now_ms - valid_until_ms} ms late)"
        )


class RevocationOverdueError(VerificationError):
    """The receiver's revocation list of a root is past its next update (or was never heard).

    The receiver cannot tell whether the signer's certificate has been revoked
    since, so it does not act on the beacon.
    """

    def __init__(self, issuer_id: bytes, next_update_ms: int | None, now_ms: int) -> None:
        self.issuer_id = issuer_id
        self.next_update_ms = next_update_ms
        self.now_ms = now_ms
        if next_update_ms is None:
            what = "no revocation list heard yet"
        else:
            what = (
                f"next update was due at {next_update_ms} ms, "
                f"{now_ms - next_update_ms} ms before now"
            )
        super().__init__(
            f"revocation list of root {issuer_id.hex()} is not current ({what}): "
            "cannot tell whether the signer is revoked"
        )


# --- end of protocol section ---------------------------------------------------


# --- ivu ---------------------------------------------------------------------


# --- end of ivu section --------------------------------------------------------


# --- rsu and agents --------------------------------------------------------------


class SettingsError(ConfigError):
    """RSU settings (a file or a server document) that do not validate.

    The RSU refuses them and keeps the last good settings in force.
    """


class SettingsMissingError(SettingsError):
    """The settings file an RSU is told to read does not exist."""


class AgentError(RfBumpError):
    """An RSU or IVU agent cannot start or go on (bad config, missing key, state)."""


class RadioError(BackendError):
    """A radio backend failed to send or receive (socket, serial port)."""


class SerialFrameError(RadioError):
    """A serial-link frame that is truncated, too long or fails its CRC."""


# --- end of rsu section --------------------------------------------------------


# --- gnss (rfbump.backends.gnss) ---------------------------------------------------


class GnssError(BackendError):
    """A GNSS source that cannot be opened or read (gpsd unreachable, a serial port, closed).

    A malformed report from the receiver is never raised: it is counted and
    skipped (see the backends' counters).
    """


# --- end of gnss section ----------------------------------------------------------


# --- server ------------------------------------------------------------------------


class ServerError(RfBumpError):
    """The management server or its client failed (``rfbump serve``, ``rsu/sync.py``)."""


class ServerConfigError(ServerError, ConfigError):
    """Server settings that do not validate (e.g. a default secret outside development)."""

    def __init__(self, message: str, *, key: str | None = None) -> None:
        ConfigError.__init__(self, message, key=key)


class SettingsRejectedError(ServerError):
    """Desired RSU settings refused by the server's checks (physics, permissions, schedule).

    Parameters
    ----------
    field
        The settings field at fault, e.g. ``"zone_speed_kmh"`` or ``"schedule[1]"``.
    reason
        Why it is refused, in words an operator understands.
    """

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")


class SyncError(ServerError):
    """The RSU agent could not talk to the server (network, authentication, bad answer)."""


class CredentialsError(SyncError):
    """A device credentials file that is missing, unreadable or refused by the server."""


# --- end of server section -----------------------------------------------------
