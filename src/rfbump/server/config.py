"""Typed settings of the management server (pydantic-settings).

Read from the environment (prefix ``RFBUMP_``, e.g. ``RFBUMP_DATABASE_URL``) and
from explicit keyword arguments (the CLI's options). Nothing is read or created
at import time: :func:`load_settings` builds a :class:`ServerSettings` when the
application factory asks for one.

The built-in secret is for development only: outside ``mode="development"`` the
server refuses to start with it (:class:`~rfbump.errors.ServerConfigError`).
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, ValidationError, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from rfbump.errors import ServerConfigError

#: The development secret. Refused outside development mode.
DEV_SECRET_KEY = "rfbump-development-secret-do-not-use-in-production"
DEFAULT_DATABASE_URL = "sqlite:///rfbump-server.db"


class ServerSettings(BaseSettings):
    """Every setting of ``rfbump serve``.

    Attributes
    ----------
    mode
        ``development`` (default secret allowed, cookies allowed over plain
        HTTP on loopback) or ``production``.
    database_url
        SQLAlchemy URL: ``sqlite:///path.db`` (default) or
        ``postgresql+psycopg://user:pass@host:port/db``.
    secret_key
        Key for CSRF tokens. Must be changed outside development.
    token_ttl_s
        Lifetime of a bearer token or dashboard session [s].
    login_max_failures, login_max_failures_per_address
        Login throttling: after this many consecutive failures for one account
        (from clients it does not know) or from one client address, further
        attempts wait a backoff; a client that logged in to that account before
        (its device token) is throttled on its own count only, so failures by
        others cannot lock it out.
    login_backoff_s, login_max_backoff_s
        The first wait once a limit is reached [s]; it doubles with each further
        failure, up to the maximum [s]. Attempts refused while waiting are not
        checked and not counted.
    login_window_s
        Failures are forgotten once this long has passed after the last one
        and its wait [s].
    login_retention_s
        Login attempts older than this are deleted (at each login), and expired
        tokens with them [s]; at least ``login_window_s``.
    offline_after_s
        An RSU not heard from for this long raises the *offline* alarm [s].
    battery_low_soc
        Battery state of charge below which the *battery low* alarm is raised [0..1].
    max_zone_distance_m
        Desired settings whose zone start lies farther than this from the RSU
        position are refused [m], at most 1000 (what the settings allow).
    pending_alarm_after_s
        Desired and reported settings that disagree for this long raise the
        *settings pending* alarm [s].
    poll_interval_s
        The poll interval the server suggests to RSU agents [s].
    alarm_check_s
        How often each worker records alarms raised and cleared in the alarm
        history [s].
    admin_password
        If set and no account exists yet, an ``admin`` account is created with it.
    trust_root_file
        PEM file of the road authority's root public key; if set, an RSU's
        certificate must carry its signature.
    max_body_bytes, max_login_body_bytes
        Largest request body accepted [bytes], and on the login endpoints, which
        answer without credentials; a larger one gets 413 before it is read.
        The largest legitimate body, a sync with 1,000 telemetry samples, is
        about 150 kB.
    audit_refusals_per_min
        Refused requests (401, 403, 413, 429) written to the audit log per minute
        and worker process; past it they are counted and the next entry says how many.
    argon2_time_cost, argon2_memory_kib
        Cost of new argon2id password hashes (default: RFC 9106's t=3, 64 MiB).
    """

    model_config = SettingsConfigDict(env_prefix="RFBUMP_", extra="forbid")

    mode: Literal["development", "production"] = "development"
    database_url: str = DEFAULT_DATABASE_URL
    secret_key: str = Field(default=DEV_SECRET_KEY, min_length=16)
    token_ttl_s: float = Field(default=8 * 3600.0, gt=0, le=30 * 86400.0)
    login_max_failures: int = Field(default=5, ge=1, le=1000)
    login_max_failures_per_address: int = Field(default=20, ge=1, le=100_000)
    login_backoff_s: float = Field(default=30.0, gt=0, le=86400)
    login_max_backoff_s: float = Field(default=900.0, gt=0, le=7 * 86400)
    login_window_s: float = Field(default=300.0, gt=0)
    login_retention_s: float = Field(default=7 * 86400.0, gt=0)
    offline_after_s: float = Field(default=300.0, gt=0)
    battery_low_soc: float = Field(default=0.2, ge=0, le=1)
    max_zone_distance_m: float = Field(default=1000.0, gt=0, le=1000.0)
    pending_alarm_after_s: float = Field(default=600.0, gt=0)
    poll_interval_s: float = Field(default=10.0, gt=0, le=3600)
    alarm_check_s: float = Field(default=60.0, gt=0, le=86400)
    admin_password: str | None = Field(default=None, min_length=8)
    db_pool_size: int = Field(default=10, ge=1, le=200)
    trust_root_file: str | None = None
    max_body_bytes: int = Field(default=1024 * 1024, ge=64 * 1024, le=64 * 1024 * 1024)
    max_login_body_bytes: int = Field(default=16 * 1024, ge=1024, le=1024 * 1024)
    audit_refusals_per_min: int = Field(default=60, ge=0, le=100_000)
    argon2_time_cost: int = Field(default=3, ge=1, le=20)
    argon2_memory_kib: int = Field(default=65536, ge=8192, le=4 * 1024 * 1024)

    @field_validator("admin_password", "trust_root_file", mode="before")
    @classmethod
    def _empty_is_unset(cls, value: Any) -> Any:
        """``RFBUMP_ADMIN_PASSWORD=`` (set, but empty) means no password, as unset does."""
        return None if value == "" else value

    @model_validator(mode="after")
    def _retention_covers_the_window(self) -> ServerSettings:
        if self.login_retention_s < self.login_window_s:
            raise ValueError(
                f"login_retention_s = {self.login_retention_s:g} is shorter than "
                f"login_window_s = {self.login_window_s:g}: the rate limit needs the window"
            )
        return self

    @model_validator(mode="after")
    def _refuse_default_secret(self) -> ServerSettings:
        if self.mode != "development" and self.secret_key == DEV_SECRET_KEY:
            raise ValueError(
                "the built-in development secret_key is refused outside development mode: "
                "set RFBUMP_SECRET_KEY to a long random value"
            )
        return self

    def trust_root_pem(self) -> str | None:
        """The trust root's PEM text, or None (read when needed, not at import)."""
        if self.trust_root_file is None:
            return None
        try:
            with open(self.trust_root_file, encoding="ascii") as f:
                return f.read()
        except OSError as exc:
            raise ServerConfigError(f"cannot read: {exc}", key="trust_root_file") from None

    @property
    def argon2_cost(self) -> tuple[int, int]:
        """(time_cost, memory_cost [KiB]) of new password hashes."""
        return (self.argon2_time_cost, self.argon2_memory_kib)

    @property
    def is_sqlite(self) -> bool:
        """True if the database is an SQLite file (or memory)."""
        return self.database_url.startswith("sqlite")

    @property
    def cookie_secure(self) -> bool:
        """Cookies always carry ``Secure``; browsers accept it on loopback over HTTP."""
        return True


def load_settings(**overrides: Any) -> ServerSettings:
    """Build the settings from the environment plus explicit overrides.

    Raises
    ------
    ServerConfigError
        One line naming the first offending setting.
    """
    clean = {k: v for k, v in overrides.items() if v is not None}
    try:
        return ServerSettings(**clean)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = ".".join(str(p) for p in err.get("loc", ())) or None
        raise ServerConfigError(str(err.get("msg", exc)), key=key) from None
