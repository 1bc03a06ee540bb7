"""Database tables of the management server (SQLAlchemy 2 declarative).

Times are integer milliseconds since the Unix epoch, UTC (``*_ms``), which
SQLite and PostgreSQL store and compare alike. Settings documents are JSON.
The schema itself is created by the Alembic migrations in
``rfbump/server/migrations`` (never by ``create_all`` in production code).

Tables::

    users           accounts (viewer / operator / admin), argon2 password hashes
    auth_tokens     bearer tokens and dashboard sessions (SHA-256 of the token), expiring
    login_attempts  failed and successful logins, a history (pruned at each login)
    login_throttle  consecutive failures per account, address and known device (backoff)
    rsus            the roadside units, with the device credential's hash
    shadows         desired and reported settings with their versions (device shadow)
    telemetry       one row per (rsu, sample time): idempotent backfill
    audit_log       append-only (database triggers refuse UPDATE and DELETE)
    alarms_open     the alarms recorded as raised and not yet cleared
    alarm_events    alarm history: each raise and clear, with its time
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

ROLES = ("viewer", "operator", "admin")


class Base(DeclarativeBase):
    """Declarative base of every table."""


class User(Base):
    """An operator account."""

    __tablename__ = "users"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    username: Mapped[str] = mapped_column(String(64), unique=True)
    password_hash: Mapped[str] = mapped_column(String(255))
    role: Mapped[str] = mapped_column(String(16))
    created_ms: Mapped[int] = mapped_column(BigInteger)
    disabled: Mapped[bool] = mapped_column(Boolean, default=False)


class AuthToken(Base):
    """A bearer token or a dashboard session; only its SHA-256 is stored."""

    __tablename__ = "auth_tokens"
    __table_args__ = (Index("ix_auth_tokens_expires", "expires_ms"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"))
    kind: Mapped[str] = mapped_column(String(16))  # "bearer" | "session"
    created_ms: Mapped[int] = mapped_column(BigInteger)
    expires_ms: Mapped[int] = mapped_column(BigInteger)


class LoginAttempt(Base):
    """One login attempt, kept for the rate limit (shared by every server instance)."""

    __tablename__ = "login_attempts"
    __table_args__ = (
        Index("ix_login_attempts_user_at", "username", "at_ms"),
        Index("ix_login_attempts_client_at", "client", "at_ms"),
        Index("ix_login_attempts_at", "at_ms"),
    )
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    username: Mapped[str] = mapped_column(String(64))
    client: Mapped[str] = mapped_column(String(64))
    at_ms: Mapped[int] = mapped_column(BigInteger)
    ok: Mapped[bool] = mapped_column(Boolean)


class LoginThrottle(Base):
    """Consecutive failed logins of one throttle key, and when the last one was."""

    __tablename__ = "login_throttle"
    __table_args__ = (Index("ix_login_throttle_last", "last_ms"),)
    key: Mapped[str] = mapped_column(String(100), primary_key=True)
    failures: Mapped[int] = mapped_column(Integer)
    last_ms: Mapped[int] = mapped_column(BigInteger)


class Rsu(Base):
    """A roadside unit. ``id`` is the beacon's ``rsu_id``."""

    __tablename__ = "rsus"
    id: Mapped[int] = mapped_column(BigInteger, primary_key=True, autoincrement=False)
    name: Mapped[str] = mapped_column(String(128))
    road: Mapped[str] = mapped_column(String(128), default="")
    carriageway: Mapped[str] = mapped_column(String(32), default="")
    latitude_deg: Mapped[float | None] = mapped_column(Float, nullable=True)
    longitude_deg: Mapped[float | None] = mapped_column(Float, nullable=True)
    timezone: Mapped[str] = mapped_column(String(64), default="Africa/Lagos")
    certificate: Mapped[str | None] = mapped_column(Text, nullable=True)
    permissions: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    credential_hash: Mapped[str] = mapped_column(String(64))
    created_ms: Mapped[int] = mapped_column(BigInteger)
    last_seen_ms: Mapped[int | None] = mapped_column(BigInteger, nullable=True)
    last_battery_soc: Mapped[float | None] = mapped_column(Float, nullable=True)
    last_telemetry_ms: Mapped[int | None] = mapped_column(BigInteger, nullable=True)


class Shadow(Base):
    """Desired versus reported settings of one RSU, with versions (a device shadow)."""

    __tablename__ = "shadows"
    rsu_id: Mapped[int] = mapped_column(
        BigInteger, ForeignKey("rsus.id", ondelete="CASCADE"), primary_key=True
    )
    desired: Mapped[dict[str, Any]] = mapped_column(JSON)
    desired_version: Mapped[int] = mapped_column(Integer)
    desired_ms: Mapped[int] = mapped_column(BigInteger)
    desired_by: Mapped[str] = mapped_column(String(80))
    reported: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    reported_version: Mapped[int | None] = mapped_column(Integer, nullable=True)
    reported_ms: Mapped[int | None] = mapped_column(BigInteger, nullable=True)


class Telemetry(Base):
    """One telemetry sample of one RSU; (rsu_id, at_ms) is unique so a resend is a no-op."""

    __tablename__ = "telemetry"
    __table_args__ = (UniqueConstraint("rsu_id", "at_ms", name="uq_telemetry_rsu_at"),)
    id: Mapped[int] = mapped_column(BigInteger().with_variant(Integer, "sqlite"), primary_key=True)
    rsu_id: Mapped[int] = mapped_column(BigInteger, ForeignKey("rsus.id", ondelete="CASCADE"))
    at_ms: Mapped[int] = mapped_column(BigInteger)
    received_ms: Mapped[int] = mapped_column(BigInteger)
    battery_soc: Mapped[float] = mapped_column(Float)
    solar_power_w: Mapped[float] = mapped_column(Float)
    consumption_w: Mapped[float] = mapped_column(Float)
    beacons_sent: Mapped[int] = mapped_column(BigInteger)
    uptime_s: Mapped[float] = mapped_column(Float)
    errors: Mapped[int] = mapped_column(Integer)


class AuditEntry(Base):
    """Who changed what, when, from what to what. Append-only."""

    __tablename__ = "audit_log"
    __table_args__ = (Index("ix_audit_target", "target", "at_ms"),)
    id: Mapped[int] = mapped_column(BigInteger().with_variant(Integer, "sqlite"), primary_key=True)
    at_ms: Mapped[int] = mapped_column(BigInteger)
    actor: Mapped[str] = mapped_column(String(80))
    action: Mapped[str] = mapped_column(String(64))
    target: Mapped[str] = mapped_column(String(80))
    before: Mapped[Any] = mapped_column(JSON, nullable=True)
    after: Mapped[Any] = mapped_column(JSON, nullable=True)


class AlarmOpen(Base):
    """An alarm recorded as raised and not cleared yet (one per RSU and kind)."""

    __tablename__ = "alarms_open"
    rsu_id: Mapped[int] = mapped_column(
        BigInteger, ForeignKey("rsus.id", ondelete="CASCADE"), primary_key=True
    )
    kind: Mapped[str] = mapped_column(String(32), primary_key=True)
    raised_ms: Mapped[int] = mapped_column(BigInteger)
    message: Mapped[str] = mapped_column(String(200))


class AlarmEvent(Base):
    """One alarm raised or cleared (``event``), when it was recorded."""

    __tablename__ = "alarm_events"
    __table_args__ = (
        Index("ix_alarm_events_rsu_at", "rsu_id", "at_ms"),
        Index("ix_alarm_events_at", "at_ms"),
    )
    id: Mapped[int] = mapped_column(BigInteger().with_variant(Integer, "sqlite"), primary_key=True)
    rsu_id: Mapped[int] = mapped_column(BigInteger, ForeignKey("rsus.id", ondelete="CASCADE"))
    kind: Mapped[str] = mapped_column(String(32))
    event: Mapped[str] = mapped_column(String(8))  # "raised" | "cleared"
    at_ms: Mapped[int] = mapped_column(BigInteger)
    since_ms: Mapped[int | None] = mapped_column(BigInteger, nullable=True)
    message: Mapped[str] = mapped_column(String(200))
