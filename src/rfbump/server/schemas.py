"""Request and response bodies of the HTTP API (pydantic), one family per resource.

The settings document has the same keys as the RSU agent's settings file
(:class:`rfbump.rsu.settings.RsuSettings`): the server stores what an agent
applies. Field ranges here are the *format*; the physics and the RSU's
certificate permissions are checked by :mod:`rfbump.server.validation`.

Every body is validated strictly: a number must be a JSON number (not
``"6"``, not ``true``), a switch a JSON boolean (not ``"yes"`` or ``1``), an
integer an integer; NaN and infinities (which Python's JSON reader takes) are
refused, and so is text with control characters (NUL, newlines) or lone
surrogates, which no database column can hold faithfully. Settings drive
vehicles: a value that is not exactly what the operator meant is refused.
"""

from __future__ import annotations

import unicodedata
from typing import Annotated, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, field_validator

from rfbump.rsu.settings import HHMM

Role = Literal["viewer", "operator", "admin"]
Weekday = Literal["mon", "tue", "wed", "thu", "fri", "sat", "sun"]
WEEKDAYS: tuple[str, ...] = ("mon", "tue", "wed", "thu", "fri", "sat", "sun")
#: What a user name may be made of (ASCII: one spelling per name).
USERNAME_PATTERN = r"^[A-Za-z0-9_.@-]+$"

Finite = Annotated[float, Field(allow_inf_nan=False)]


def _no_control(value: str, allowed: str = "") -> str:
    for ch in value:
        if ch not in allowed and unicodedata.category(ch) in ("Cc", "Cs"):
            raise ValueError(
                f"contains the control character or lone surrogate U+{ord(ch):04X}, "
                "which is not allowed here"
            )
    return value


def _no_control_but_lines(value: str) -> str:
    return _no_control(value, "\n\r\t")


#: One line of text: no control characters (NUL, newline, ...), no lone surrogates.
Text = Annotated[str, AfterValidator(_no_control)]
#: Text that may span lines (a PEM certificate): tabs and line ends allowed.
MultilineText = Annotated[str, AfterValidator(_no_control_but_lines)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class ScheduleWindowIn(_Strict):
    """A weekly window, local time of the site. ``end <= start`` runs past midnight."""

    days: list[Weekday] = Field(min_length=1, max_length=7)
    start: str = Field(examples=["07:00"], max_length=5)
    end: str = Field(examples=["19:00"], max_length=5)

    @field_validator("start", "end")
    @classmethod
    def _hhmm(cls, v: str) -> str:
        if not HHMM.fullmatch(v):  # fullmatch: "07:00\n" is not a time
            raise ValueError("expected a local time HH:MM (00:00 to 24:00)")
        return v


class SettingsIn(_Strict):
    """Desired settings of one RSU, as an operator sets them."""

    enabled: bool = True
    zone_speed_kmh: Finite = Field(6.0, gt=0, le=120)
    zone_length_m: Finite = Field(20.0, gt=0, le=10_000)
    zone_offset_m: Finite = Field(80.0, ge=-10_000, le=10_000)
    carriageway: int | None = Field(
        None, ge=0, lt=360, description="bearing of the traffic served [deg]; null = both ways"
    )
    timezone: Text = Field("Africa/Lagos", max_length=64)
    schedule: list[ScheduleWindowIn] = Field(default_factory=list, max_length=64)
    zone_lat_deg: Finite | None = Field(
        None, ge=-90, le=90, description="surveyed zone start, WGS84 latitude [deg]; null: none"
    )
    zone_lon_deg: Finite | None = Field(
        None, gt=-180, le=180, description="surveyed zone start, longitude [deg]"
    )
    rsu_lat_deg: Finite | None = Field(
        None, ge=-90, le=90, description="surveyed RSU antenna, latitude [deg]; null: none"
    )
    rsu_lon_deg: Finite | None = Field(
        None, gt=-180, le=180, description="surveyed RSU antenna, longitude [deg]"
    )
    marker_enabled: bool = Field(False, description="the RSU's marker transmits")
    marker_distance_m: Finite | None = Field(
        None, ge=0, le=10_000, description="from the marker to the zone start [m]"
    )
    marker_rate_hz: Finite = Field(100.0, gt=0, le=10_000, description="marker frames [Hz]")


class SettingsOut(SettingsIn):
    """Settings with their version (desired or reported)."""

    version: int = Field(ge=0, le=2**31 - 1)


class ShadowOut(_Strict):
    """Desired versus reported settings of one RSU (a device shadow)."""

    rsu_id: int
    desired: SettingsOut
    desired_ms: int
    desired_by: str
    reported: SettingsOut | None
    reported_ms: int | None
    in_sync: bool


class RsuCreate(_Strict):
    """A new RSU (admin only). The answer carries its one-time device credential."""

    id: int = Field(ge=0, le=0xFFFF_FFFF, description="the beacon's rsu_id")
    name: Text = Field(min_length=1, max_length=128)
    road: Text = Field("", max_length=128)
    carriageway: Text = Field("", max_length=32)
    latitude_deg: Finite | None = Field(None, ge=-90, le=90)
    longitude_deg: Finite | None = Field(None, ge=-180, le=180)
    timezone: Text = Field("Africa/Lagos", max_length=64)
    certificate: MultilineText | None = Field(
        None, max_length=8192, description="the RSU's certificate (PEM or hex)"
    )
    min_zone_speed_kmh: Finite | None = Field(
        None, ge=0, le=120, description="permission, when no certificate is given"
    )
    max_zone_length_m: Finite | None = Field(
        None, ge=0, le=10_000, description="permission, when no certificate is given"
    )


class RsuOut(_Strict):
    """An RSU with its state at a glance."""

    id: int
    name: str
    road: str
    carriageway: str
    latitude_deg: float | None
    longitude_deg: float | None
    timezone: str
    permissions: dict[str, float]
    has_certificate: bool
    last_seen_ms: int | None
    state: str
    in_sync: bool
    battery_soc: float | None


class RsuCreated(RsuOut):
    """An RSU just created; ``credential`` is shown this once only."""

    credential: str


class Credential(_Strict):
    """A device credential, shown once."""

    rsu_id: int
    credential: str


class TelemetrySample(_Strict):
    """One telemetry sample of an RSU."""

    at_ms: int = Field(ge=0, le=2**62, description="sample time, ms since the epoch (UTC)")
    battery_soc: Finite = Field(ge=0, le=1, description="battery state of charge [0..1]")
    solar_power_w: Finite = Field(ge=0, le=1e5)
    consumption_w: Finite = Field(ge=0, le=1e5)
    beacons_sent: int = Field(ge=0, le=2**62)
    uptime_s: Finite = Field(ge=0, le=1e10)
    errors: int = Field(0, ge=0, le=2**31 - 1)


class TelemetryBatch(_Strict):
    """A batch of samples (a backfill after an outage is sent in several)."""

    samples: list[TelemetrySample] = Field(min_length=1, max_length=1000)


class TelemetryAck(_Strict):
    """How many samples were stored (a resent sample counts as already stored)."""

    accepted: int
    duplicates: int


class ReportIn(SettingsOut):
    """The settings the RSU says it applies, with their version."""


class SyncIn(_Strict):
    """One device sync: what the RSU holds, applies and measured since the last one.

    The RSU agent makes one of these per poll interval instead of a settings
    poll, a report and a telemetry upload.
    """

    desired_version: int | None = Field(
        None,
        ge=0,
        le=2**31 - 1,
        description="version of the desired settings the device holds (null: none yet); "
        "the answer carries the desired settings only when the server's differ",
    )
    reported: ReportIn | None = Field(
        None, description="the settings the device applies, when that changed since its last sync"
    )
    telemetry: list[TelemetrySample] = Field(default_factory=list, max_length=1000)


class SyncOut(_Strict):
    """The answer to a sync: the telemetry is stored and the report recorded (durably)."""

    desired_version: int
    desired: SettingsOut | None = Field(
        description="the desired settings if their version is not the device's, else null"
    )
    accepted: int
    duplicates: int
    poll_interval_s: float


class Alarm(_Strict):
    """An active alarm."""

    rsu_id: int
    kind: Literal["offline", "battery_low", "settings_pending"]
    since_ms: int | None
    message: str


class AlarmEventOut(_Strict):
    """One entry of the alarm history: an alarm raised or cleared."""

    id: int
    rsu_id: int
    kind: Literal["offline", "battery_low", "settings_pending"]
    event: Literal["raised", "cleared"]
    at_ms: int = Field(description="when the server recorded it")
    since_ms: int | None = Field(
        description="raised: since when the condition holds; cleared: when it was raised"
    )
    message: str


class AuditOut(_Strict):
    """One audit-log entry."""

    id: int
    at_ms: int
    actor: str
    action: str
    target: str
    before: object | None
    after: object | None


class LoginIn(_Strict):
    """User name and password."""

    username: str = Field(min_length=1, max_length=64, pattern=USERNAME_PATTERN)
    password: Text = Field(min_length=1, max_length=1024)
    device_token: Text | None = Field(
        None,
        max_length=128,
        description="the device_token of an earlier login to this account from this client: "
        "its login is then throttled on its own failures only, not on others'",
    )


class TokenOut(_Strict):
    """A bearer token and when it expires."""

    access_token: str
    token_type: Literal["bearer"] = "bearer"
    expires_ms: int
    role: Role
    device_token: str = Field(
        description="keep it and send it with later logins to this account (see LoginIn)"
    )


class UserCreate(_Strict):
    """A new account (admin only)."""

    username: str = Field(min_length=1, max_length=64, pattern=USERNAME_PATTERN)
    password: Text = Field(min_length=8, max_length=1024)
    role: Role


class UserUpdate(_Strict):
    """A change to an account (admin only): its role, or whether it may log in."""

    role: Role | None = None
    disabled: bool | None = None


class PasswordSet(_Strict):
    """A new password for an account (admin only); the account's sessions end."""

    password: Text = Field(min_length=8, max_length=1024)


class PasswordChange(_Strict):
    """A user's change of their own password."""

    current_password: Text = Field(min_length=1, max_length=1024)
    new_password: Text = Field(min_length=8, max_length=1024)


class UserOut(_Strict):
    """An account, without its hash."""

    id: int
    username: str
    role: Role
    disabled: bool


class Health(_Strict):
    """Liveness and database reachability."""

    status: Literal["ok"]
    database: Literal["ok"]
    poll_interval_s: float
