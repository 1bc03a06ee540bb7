"""Operations on the database shared by the API and the dashboard.

Every change that an operator or admin makes writes its audit entry in the
same transaction, so a change and its record land together or not at all.
"""

from __future__ import annotations

import zoneinfo
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import delete, func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from rfbump.errors import SettingsRejectedError
from rfbump.server import security
from rfbump.server.config import ServerSettings
from rfbump.server.db import now_ms
from rfbump.server.models import (
    AuditEntry,
    AuthToken,
    LoginAttempt,
    Rsu,
    Shadow,
    User,
)
from rfbump.server.schemas import (
    WEEKDAYS,
    Alarm,
    RsuCreate,
    RsuOut,
    SettingsIn,
    SettingsOut,
    ShadowOut,
)
from rfbump.server.validation import check_settings, initial_settings


@dataclass(frozen=True)
class Principal:
    """Who makes a request: a user (with a role) or an RSU device."""

    kind: str  # "user" | "device"
    name: str
    role: str | None = None
    user_id: int | None = None
    rsu_id: int | None = None
    token_hash: str | None = None
    last_seen_ms: int | None = None

    @property
    def actor(self) -> str:
        """How the audit log names this principal."""
        return self.name if self.kind == "user" else f"device:{self.rsu_id}"


ROLE_RANK = {"viewer": 0, "operator": 1, "admin": 2}


def audit(
    db: Session, actor: str, action: str, target: str, before: Any = None, after: Any = None
) -> None:
    """Append one audit entry (in the caller's transaction)."""
    db.add(
        AuditEntry(
            at_ms=now_ms(), actor=actor, action=action, target=target, before=before, after=after
        )
    )


# --- accounts -----------------------------------------------------------------


def create_user(
    db: Session,
    username: str,
    password: str,
    role: str,
    actor: str,
    cost: tuple[int, int] | None = None,
) -> User:
    """Create an account (argon2 hash) and audit it."""
    user = User(
        username=username,
        password_hash=security.hash_password(password, cost),
        role=role,
        created_ms=now_ms(),
        disabled=False,
    )
    db.add(user)
    db.flush()
    audit(db, actor, "user.create", f"user:{username}", None, {"role": role})
    return user


def ensure_admin(db: Session, password: str, cost: tuple[int, int] | None = None) -> bool:
    """Create the ``admin`` account with ``password`` if no account exists yet."""
    if db.scalar(select(func.count()).select_from(User)):
        return False
    try:
        create_user(db, "admin", password, "admin", "system", cost)
        db.commit()
    except IntegrityError:  # another instance created it at the same moment
        db.rollback()
        return False
    return True


class RateLimitedError(Exception):
    """Too many failed logins; ``retry_after_s`` tells when to try again."""

    def __init__(self, retry_after_s: int) -> None:
        self.retry_after_s = retry_after_s
        super().__init__(f"too many failed logins; retry in {retry_after_s} s")


def authenticate(
    db: Session, cfg: ServerSettings, username: str, password: str, client: str, kind: str
) -> tuple[User, str, int] | None:
    """Check a login; on success issue a token of ``kind`` ("bearer" or "session").

    Returns ``(user, token, expires_ms)`` or None. Raises :class:`RateLimitedError`
    when the user name or the client address had too many failures within the
    window (counted in the database, so every server instance shares the limit).
    """
    t = now_ms()
    window_start = t - int(cfg.login_window_s * 1000)
    fails_user = db.scalar(
        select(func.count())
        .select_from(LoginAttempt)
        .where(
            LoginAttempt.username == username,
            LoginAttempt.at_ms >= window_start,
            LoginAttempt.ok.is_(False),
        )
    )
    fails_client = db.scalar(
        select(func.count())
        .select_from(LoginAttempt)
        .where(
            LoginAttempt.client == client,
            LoginAttempt.at_ms >= window_start,
            LoginAttempt.ok.is_(False),
        )
    )
    if max(fails_user or 0, fails_client or 0) >= cfg.login_max_failures:
        raise RateLimitedError(int(cfg.login_window_s))
    user = db.scalar(select(User).where(User.username == username))
    if user is None:
        security.verify_password(security.dummy_hash(cfg.argon2_cost), password)  # same cost
        ok = False
    else:
        ok = security.verify_password(user.password_hash, password)
    if user is not None and user.disabled:
        ok = False
    db.add(LoginAttempt(username=username[:64], client=client[:64], at_ms=t, ok=ok))
    prune_logins(db, t, cfg.login_retention_s)
    if not ok or user is None:
        db.commit()
        return None
    token = security.new_token()
    expires = t + int(cfg.token_ttl_s * 1000)
    db.add(
        AuthToken(
            token_hash=security.token_digest(token),
            user_id=user.id,
            kind=kind,
            created_ms=t,
            expires_ms=expires,
        )
    )
    db.commit()
    return user, token, expires


def prune_logins(db: Session, at_ms: int, retention_s: float) -> None:
    """Delete login attempts older than ``retention_s`` and tokens that have expired.

    Called at each login, in its transaction: the tables stay as large as a
    retention period of logins, not the server's whole life.
    """
    cutoff = at_ms - int(retention_s * 1000)
    db.execute(
        delete(LoginAttempt)
        .where(LoginAttempt.at_ms < cutoff)
        .execution_options(synchronize_session=False)
    )
    db.execute(
        delete(AuthToken)
        .where(AuthToken.expires_ms <= at_ms)
        .execution_options(synchronize_session=False)
    )


def principal_from_token(db: Session, token: str, kind: str) -> Principal | None:
    """The user behind an unexpired token of ``kind``, or None."""
    digest = security.token_digest(token)
    row = db.execute(
        select(AuthToken, User)
        .join(User, User.id == AuthToken.user_id)
        .where(AuthToken.token_hash == digest, AuthToken.kind == kind)
    ).first()
    if row is None:
        return None
    tok, user = row
    if tok.expires_ms <= now_ms() or user.disabled:
        return None
    return Principal("user", user.username, user.role, user.id, token_hash=digest)


def principal_from_device(db: Session, credential: str) -> Principal | None:
    """The RSU behind a device credential, or None."""
    parsed = security.parse_device_credential(credential)
    if parsed is None:
        return None
    rsu_id, secret = parsed
    if rsu_id > 0xFFFF_FFFF:
        return None
    row = db.execute(select(Rsu.credential_hash, Rsu.last_seen_ms).where(Rsu.id == rsu_id)).first()
    if row is None or not security.digest_matches(row[0], secret):
        return None
    return Principal("device", f"rsu-{rsu_id}", rsu_id=rsu_id, last_seen_ms=row[1])


def revoke_token(db: Session, token_hash: str) -> None:
    """Delete a token (logout)."""
    tok = db.scalar(select(AuthToken).where(AuthToken.token_hash == token_hash))
    if tok is not None:
        db.delete(tok)
        db.commit()


# --- RSUs and shadows ---------------------------------------------------------


def create_rsu(db: Session, body: RsuCreate, permissions: dict[str, float], actor: str) -> str:
    """Create an RSU and its shadow; return its one-time device credential.

    Its first desired settings are :func:`~rfbump.server.validation.initial_settings`:
    the paper's, within the RSU's permissions.

    Raises
    ------
    SettingsRejectedError
        The time zone is not one, or the permissions leave no settings to desire.
    """
    first = initial_settings(body.timezone, permissions).model_dump()
    credential, digest = security.new_device_credential(body.id)
    t = now_ms()
    rsu = Rsu(
        id=body.id,
        name=body.name,
        road=body.road,
        carriageway=body.carriageway,
        latitude_deg=body.latitude_deg,
        longitude_deg=body.longitude_deg,
        timezone=body.timezone,
        certificate=body.certificate,
        permissions=permissions,
        credential_hash=digest,
        created_ms=t,
    )
    db.add(rsu)
    db.flush()
    db.add(
        Shadow(
            rsu_id=body.id,
            desired=first,
            desired_version=1,
            desired_ms=t,
            desired_by=actor,
        )
    )
    audit(
        db,
        actor,
        "rsu.create",
        f"rsu:{body.id}",
        None,
        {"name": body.name, "road": body.road, "permissions": permissions},
    )
    return credential


def rotate_credential(db: Session, rsu: Rsu, actor: str) -> str:
    """Issue a new device credential (the old one stops working at once)."""
    credential, digest = security.new_device_credential(rsu.id)
    rsu.credential_hash = digest
    audit(db, actor, "rsu.credential.rotate", f"rsu:{rsu.id}")
    return credential


def settings_out(doc: dict[str, Any], version: int) -> SettingsOut:
    """A stored settings document as its API form."""
    return SettingsOut(**doc, version=version)


def shadow_out(sh: Shadow) -> ShadowOut:
    """The shadow's API form."""
    reported = (
        settings_out(sh.reported, sh.reported_version or 0) if sh.reported is not None else None
    )
    return ShadowOut(
        rsu_id=sh.rsu_id,
        desired=settings_out(sh.desired, sh.desired_version),
        desired_ms=sh.desired_ms,
        desired_by=sh.desired_by,
        reported=reported,
        reported_ms=sh.reported_ms,
        in_sync=sh.reported_version == sh.desired_version,
    )


class VersionConflictError(Exception):
    """The desired settings changed since the client read them."""

    def __init__(self, current: int) -> None:
        self.current = current
        super().__init__(f"the desired settings are now at version {current}")


def set_desired(
    db: Session, rsu: Rsu, new: SettingsIn, actor: str, expected_version: int | None = None
) -> Shadow:
    """Validate and store new desired settings; bump the version; audit the change.

    Raises
    ------
    SettingsRejectedError
        The settings break a rule (answered as 422).
    VersionConflictError
        ``expected_version`` is given and is not the current version.
    """
    check_settings(new, rsu.permissions or {})
    _check_against_agent_rules(new)
    sh = db.scalar(select(Shadow).where(Shadow.rsu_id == rsu.id).with_for_update())
    assert sh is not None  # every RSU has a shadow from creation
    if expected_version is not None and expected_version != sh.desired_version:
        raise VersionConflictError(sh.desired_version)
    before = {**sh.desired, "version": sh.desired_version}
    doc = new.model_dump()
    if doc == sh.desired:
        return sh
    sh.desired = doc
    sh.desired_version = sh.desired_version + 1
    sh.desired_ms = now_ms()
    sh.desired_by = actor
    audit(
        db,
        actor,
        "settings.desired",
        f"rsu:{rsu.id}",
        before,
        {**doc, "version": sh.desired_version},
    )
    return sh


def _check_against_agent_rules(new: SettingsIn) -> None:
    """Hook for the RSU agent's own settings rules (none beyond ours yet)."""
    return None


def record_report(db: Session, rsu_id: int, report: SettingsOut) -> Shadow:
    """Store what the RSU says it applies."""
    sh = db.scalar(select(Shadow).where(Shadow.rsu_id == rsu_id).with_for_update())
    assert sh is not None
    t = now_ms()
    doc = report.model_dump(exclude={"version"})
    changed = sh.reported_version != report.version or sh.reported != doc
    sh.reported = doc
    sh.reported_version = report.version
    sh.reported_ms = t
    rsu = db.get(Rsu, rsu_id)
    assert rsu is not None
    rsu.last_seen_ms = t
    if changed:
        audit(
            db, f"device:{rsu_id}", "settings.reported", f"rsu:{rsu_id}", None, report.model_dump()
        )
    return sh


# --- state, alarms ----------------------------------------------------------------


def schedule_active(doc: dict[str, Any], at_ms: int) -> bool:
    """Whether the settings' schedule is active at ``at_ms`` (empty schedule: always)."""
    windows = doc.get("schedule") or []
    if not windows:
        return True
    local = datetime.fromtimestamp(at_ms / 1000, zoneinfo.ZoneInfo(doc.get("timezone", "UTC")))
    minute_of_week = local.weekday() * 1440 + local.hour * 60 + local.minute
    for w in windows:
        a0 = _hm(w["start"])
        length = (_hm(w["end"]) - a0) % 1440
        for day in w["days"]:
            a = WEEKDAYS.index(day) * 1440 + a0
            for shift in (0, -7 * 1440):
                if a + shift <= minute_of_week < a + shift + length:
                    return True
    return False


def _hm(s: str) -> int:
    h, m = s.split(":")
    return (int(h) * 60 + int(m)) % 1440


def rsu_state(rsu: Rsu, sh: Shadow, cfg: ServerSettings, at_ms: int) -> str:
    """One word for the fleet page: offline, off, on, scheduled-on, scheduled-off."""
    if rsu.last_seen_ms is None or at_ms - rsu.last_seen_ms > cfg.offline_after_s * 1000:
        return "offline"
    doc = sh.reported if sh.reported is not None else sh.desired
    if not doc.get("enabled", True):
        return "off"
    if doc.get("schedule"):
        return "scheduled-on" if schedule_active(doc, at_ms) else "scheduled-off"
    return "on"


def rsu_out(rsu: Rsu, sh: Shadow, cfg: ServerSettings, at_ms: int) -> RsuOut:
    """An RSU with its state at a glance."""
    return RsuOut(
        id=rsu.id,
        name=rsu.name,
        road=rsu.road,
        carriageway=rsu.carriageway,
        latitude_deg=rsu.latitude_deg,
        longitude_deg=rsu.longitude_deg,
        timezone=rsu.timezone,
        permissions={k: float(v) for k, v in (rsu.permissions or {}).items()},
        has_certificate=rsu.certificate is not None,
        last_seen_ms=rsu.last_seen_ms,
        state=rsu_state(rsu, sh, cfg, at_ms),
        in_sync=sh.reported_version == sh.desired_version,
        battery_soc=rsu.last_battery_soc,
    )


def alarms_for(rsu: Rsu, sh: Shadow, cfg: ServerSettings, at_ms: int) -> list[Alarm]:
    """The RSU's active alarms (computed from its state, the same on every instance)."""
    out: list[Alarm] = []
    if rsu.last_seen_ms is None:
        if at_ms - rsu.created_ms > cfg.offline_after_s * 1000:
            out.append(
                Alarm(rsu_id=rsu.id, kind="offline", since_ms=None, message="never heard from")
            )
    elif at_ms - rsu.last_seen_ms > cfg.offline_after_s * 1000:
        mins = (at_ms - rsu.last_seen_ms) / 60000
        out.append(
            Alarm(
                rsu_id=rsu.id,
                kind="offline",
                since_ms=rsu.last_seen_ms,
                message=f"not heard from for {mins:.0f} min",
            )
        )
    if rsu.last_battery_soc is not None and rsu.last_battery_soc < cfg.battery_low_soc:
        out.append(
            Alarm(
                rsu_id=rsu.id,
                kind="battery_low",
                since_ms=rsu.last_telemetry_ms,
                message=f"battery at {rsu.last_battery_soc:.0%} (below {cfg.battery_low_soc:.0%})",
            )
        )
    if (
        sh.reported_version != sh.desired_version
        and at_ms - sh.desired_ms > cfg.pending_alarm_after_s * 1000
    ):
        out.append(
            Alarm(
                rsu_id=rsu.id,
                kind="settings_pending",
                since_ms=sh.desired_ms,
                message=f"desired version {sh.desired_version} not applied "
                f"(reported {sh.reported_version if sh.reported_version is not None else 'none'})",
            )
        )
    return out


def fleet(db: Session) -> list[tuple[Rsu, Shadow]]:
    """Every RSU with its shadow, by id."""
    rows = db.execute(select(Rsu, Shadow).join(Shadow, Shadow.rsu_id == Rsu.id).order_by(Rsu.id))
    return [(r, s) for r, s in rows]


def rejected_detail(exc: SettingsRejectedError) -> dict[str, str]:
    """The 422 body for a refused setting."""
    return {"field": exc.field, "reason": exc.reason, "message": str(exc)}
