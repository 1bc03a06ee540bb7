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
from sqlalchemy.dialects.postgresql import insert as pg_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from rfbump.errors import SettingsRejectedError
from rfbump.rsu.settings import MAX_ZONE_DISTANCE_M
from rfbump.server import security
from rfbump.server.config import ServerSettings
from rfbump.server.db import now_ms
from rfbump.server.models import (
    AuditEntry,
    AuthToken,
    LoginAttempt,
    LoginThrottle,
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


def user_by_name(db: Session, username: str) -> User:
    """The account called ``username``; :class:`AccountError` (404) if there is none."""
    user = db.scalar(select(User).where(User.username == username))
    if user is None:
        raise AccountError(f"no user {username!r}", 404)
    return user


def user_by_id(db: Session, user_id: int) -> User:
    """The account with this id; :class:`AccountError` (404) if there is none."""
    user = db.get(User, user_id)
    if user is None:
        raise AccountError(f"no user with id {user_id}", 404)
    return user


def _end_sessions(db: Session, user: User, keep: str | None = None) -> None:
    """Revoke every token and session of ``user`` (but ``keep``, a token digest)."""
    stmt = delete(AuthToken).where(AuthToken.user_id == user.id)
    if keep is not None:
        stmt = stmt.where(AuthToken.token_hash != keep)
    db.execute(stmt.execution_options(synchronize_session=False))


def _keep_an_admin(db: Session, user: User, change: str) -> None:
    """Refuse a change that would leave no enabled admin (nobody could manage accounts)."""
    if user.role != "admin" or user.disabled:
        return
    others = db.scalar(
        select(func.count())
        .select_from(User)
        .where(User.role == "admin", User.disabled.is_(False), User.id != user.id)
    )
    if not others:
        raise AccountError(
            f"cannot {change} {user.username!r}: it is the last enabled admin "
            "(create or enable another admin first)"
        )


def update_user(
    db: Session, user: User, actor: str, role: str | None = None, disabled: bool | None = None
) -> User:
    """Change an account's role or whether it may log in; its sessions end; audited.

    Raises :class:`AccountError` if it would leave no enabled admin.
    """
    before = {"role": user.role, "disabled": user.disabled}
    if (role is not None and role != "admin") or disabled:
        _keep_an_admin(db, user, "demote" if disabled is None else "disable")
    if role is not None:
        user.role = role
    if disabled is not None:
        user.disabled = disabled
    after = {"role": user.role, "disabled": user.disabled}
    if after != before:
        _end_sessions(db, user)
        audit(db, actor, "user.update", f"user:{user.username}", before, after)
    return user


def set_password(
    db: Session, user: User, password: str, actor: str, cost: tuple[int, int] | None = None
) -> None:
    """Give an account a new password (an admin's reset); its sessions end; audited."""
    user.password_hash = security.hash_password(password, cost)
    _end_sessions(db, user)
    audit(db, actor, "user.password_reset", f"user:{user.username}")


def change_own_password(
    db: Session,
    user: User,
    current: str,
    new: str,
    keep_token: str | None,
    cost: tuple[int, int] | None = None,
) -> None:
    """A user's change of their own password; other sessions end; audited."""
    if not security.verify_password(user.password_hash, current):
        raise AccountError("the current password is wrong", 403)
    user.password_hash = security.hash_password(new, cost)
    _end_sessions(db, user, keep=keep_token)
    audit(db, user.username, "user.password_change", f"user:{user.username}")


def delete_user(db: Session, user: User, actor: str) -> None:
    """Delete an account (its sessions with it); its audit entries stay. Audited."""
    _keep_an_admin(db, user, "delete")
    _end_sessions(db, user)
    audit(db, actor, "user.delete", f"user:{user.username}", {"role": user.role}, None)
    db.delete(user)


def no_account_hint(database_url: str) -> str:
    """What to run when the server has no account (a production start without one)."""
    return (
        "rfbump serve: no account exists yet; create the first admin with "
        f"`rfbump user add NAME --role admin --database-url {redact_url(database_url)}` "
        "(or start once with RFBUMP_ADMIN_PASSWORD set)"
    )


def redact_url(url: str) -> str:
    """A database URL with its password hidden."""
    if "@" in url and "://" in url:
        scheme, rest = url.split("://", 1)
        creds, host = rest.rsplit("@", 1)
        user = creds.split(":", 1)[0]
        return f"{scheme}://{user}:***@{host}"
    return url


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


class AccountError(Exception):
    """An account change that is refused (answered 404, 409 or 422 with this message)."""

    def __init__(self, message: str, status: int = 409) -> None:
        self.status = status
        super().__init__(message)


@dataclass(frozen=True)
class LoginResult:
    """A successful login: the user, its new token and expiry, and its device token."""

    user: User
    token: str
    expires_ms: int
    device_token: str


def backoff_s(failures: int, limit: int, cfg: ServerSettings) -> float:
    """How long a key with ``failures`` consecutive failures must wait [s] (0: no wait).

    .. math:: w(f) = \\min(w_{max},\\ w_0 \\, 2^{f - L}) \\ (f \\ge L), \\quad w(f) = 0 \\ (f < L)

    with the limit :math:`L`, the first wait :math:`w_0` (``login_backoff_s``)
    and the cap :math:`w_{max}` (``login_max_backoff_s``).
    """
    if failures < limit:
        return 0.0
    return min(cfg.login_max_backoff_s, cfg.login_backoff_s * 2.0 ** min(failures - limit, 40))


def throttle_state(
    failures: int, last_ms: int, at_ms: int, limit: int, cfg: ServerSettings
) -> tuple[int, int]:
    """``(failures still counted, ms to wait)`` of a throttle key at ``at_ms``.

    Failures are forgotten once ``login_window_s`` has passed after the last
    one and its wait; until the wait is over an attempt is refused.
    """
    wait_ms = int(backoff_s(failures, limit, cfg) * 1000)
    if at_ms - last_ms > wait_ms + int(cfg.login_window_s * 1000):
        return 0, 0
    return failures, max(0, last_ms + wait_ms - at_ms)


def _throttle_keys(
    cfg: ServerSettings, username: str, client: str, device_id: str | None
) -> list[tuple[str, int]]:
    """The keys a login is throttled on, with their limits.

    A client with a valid device token for the account (it logged in to it
    before) is throttled on that token alone: the failures of others, on the
    account or from the same address (a reverse proxy's), cannot lock it out.
    Any other client is throttled per account and per address.
    """
    if device_id is not None:
        return [(f"device:{device_id}", cfg.login_max_failures)]
    return [
        (f"addr:{client[:64]}", cfg.login_max_failures_per_address),
        (f"user:{username[:64]}", cfg.login_max_failures),
    ]


def _locked_rows(db: Session, keys: list[str], at_ms: int) -> dict[str, LoginThrottle]:
    """The throttle rows of ``keys``, created if missing, locked for this transaction.

    The insert comes first: on SQLite it takes the write lock (so the rows read
    next are the latest, and no one else changes them before the commit), on
    PostgreSQL ``FOR UPDATE`` then locks them (in key order: no deadlock).
    """
    insert_ = pg_insert if db.get_bind().dialect.name == "postgresql" else sqlite_insert
    db.execute(
        insert_(LoginThrottle)
        .values([{"key": k, "failures": 0, "last_ms": at_ms} for k in sorted(keys)])
        .on_conflict_do_nothing(index_elements=["key"])
    )
    rows = db.scalars(
        select(LoginThrottle)
        .where(LoginThrottle.key.in_(keys))
        .order_by(LoginThrottle.key)
        .with_for_update()
        .execution_options(populate_existing=True)
    )
    return {r.key: r for r in rows}


def _reserve_attempt(db: Session, cfg: ServerSettings, keys: list[tuple[str, int]]) -> None:
    """Count this attempt as a failure on every key before its password is checked.

    Raises :class:`RateLimitedError` (and counts nothing) if any key must still
    wait. The reservation is committed at once, so of simultaneous attempts at
    most the limit get a password check; a success takes its reservation back.
    """
    t = now_ms()
    rows = _locked_rows(db, [k for k, _ in keys], t)
    wait_ms = 0
    counted = {}
    for key, limit in keys:
        row = rows[key]
        failures, wait = throttle_state(row.failures, row.last_ms, t, limit, cfg)
        counted[key] = failures
        wait_ms = max(wait_ms, wait)
    if wait_ms > 0:
        db.commit()
        raise RateLimitedError(max(1, -(-wait_ms // 1000)))
    for key, _ in keys:
        rows[key].failures = counted[key] + 1
        rows[key].last_ms = t
    db.commit()


def _release_attempt(db: Session, keys: list[tuple[str, int]]) -> None:
    """A login succeeded: its account's (or device's) failures are cleared, its reservation
    on the address taken back (others' failures from that address still count)."""
    rows = _locked_rows(db, [k for k, _ in keys], now_ms())
    for key, _ in keys:
        row = rows[key]
        row.failures = max(0, row.failures - 1) if key.startswith("addr:") else 0


def device_token(cfg: ServerSettings, username: str, nonce: str | None = None) -> str:
    """A token telling a later login that this client logged in to ``username`` before."""
    nonce = nonce or security.new_token()[:22]
    return f"{nonce}.{security.csrf_token(cfg.secret_key, f'device:{username}:{nonce}')[:32]}"


def device_id(cfg: ServerSettings, username: str, token: str | None) -> str | None:
    """The nonce of a valid device token for ``username``, else None."""
    if not token or token.count(".") != 1 or len(token) > 128:
        return None
    nonce = token.split(".", 1)[0]
    if not nonce or not security.same_secret(device_token(cfg, username, nonce), token):
        return None
    return nonce


def authenticate(
    db: Session,
    cfg: ServerSettings,
    username: str,
    password: str,
    client: str,
    kind: str,
    device: str | None = None,
) -> LoginResult | None:
    """Check a login; on success issue a token of ``kind`` ("bearer" or "session").

    Throttled per account and per client address, or per device token when the
    client presents a valid one for the account (see :func:`_throttle_keys`),
    in the database, so every server instance shares the counts. Logins and
    failed logins are written to the audit log.

    Returns the :class:`LoginResult`, or None for a wrong user name or password.

    Raises
    ------
    RateLimitedError
        A throttle key must still wait; the password was not checked.
    """
    nonce = device_id(cfg, username, device)
    keys = _throttle_keys(cfg, username, client, nonce)
    _reserve_attempt(db, cfg, keys)
    t = now_ms()
    user = db.scalar(select(User).where(User.username == username))
    if user is None:
        security.verify_password(security.dummy_hash(cfg.argon2_cost), password)  # same cost
        ok, reason = False, "no such user"
    else:
        ok = security.verify_password(user.password_hash, password)
        reason = "wrong password"
        if ok and user.disabled:
            ok, reason = False, "account disabled"
    db.add(LoginAttempt(username=username[:64], client=client[:64], at_ms=t, ok=ok))
    prune_logins(db, t, cfg.login_retention_s)
    where = {"address": client[:64], "via": "dashboard" if kind == "session" else "api"}
    if not ok or user is None:
        audit(db, "anonymous", "auth.login_failed", f"user:{username[:64]}", None,
              {**where, "reason": reason})  # fmt: skip
        db.commit()
        return None
    _release_attempt(db, keys)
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
    audit(db, user.username, "auth.login", f"user:{user.username}", None, where)
    db.commit()
    kept = device if nonce is not None and device is not None else device_token(cfg, username)
    return LoginResult(user, token, expires, kept)


def prune_logins(db: Session, at_ms: int, retention_s: float) -> None:
    """Delete login attempts and throttle rows older than ``retention_s``, and expired tokens.

    Called at each login, in its transaction: the tables stay as large as a
    retention period of logins, not the server's whole life.
    """
    cutoff = at_ms - int(retention_s * 1000)
    for table, column in (
        (LoginAttempt, LoginAttempt.at_ms),
        (LoginThrottle, LoginThrottle.last_ms),
    ):
        db.execute(
            delete(table).where(column < cutoff).execution_options(synchronize_session=False)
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


def revoke_token(db: Session, token_hash: str, actor: str = "system") -> None:
    """Delete a token (logout), and audit the logout."""
    tok = db.scalar(select(AuthToken).where(AuthToken.token_hash == token_hash))
    if tok is not None:
        db.delete(tok)
        audit(db, actor, "auth.logout", f"user:{actor}", None, {"kind": tok.kind})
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
    db: Session,
    rsu: Rsu,
    new: SettingsIn,
    actor: str,
    expected_version: int | None = None,
    max_zone_distance_m: float = MAX_ZONE_DISTANCE_M,
) -> Shadow:
    """Validate and store new desired settings; bump the version; audit the change.

    The geometry (zone start, RSU position, marker) is part of the settings
    document, so a change of it is versioned and audited like any other.

    Raises
    ------
    SettingsRejectedError
        The settings break a rule (answered as 422).
    VersionConflictError
        ``expected_version`` is given and is not the current version.
    """
    check_settings(new, rsu.permissions or {}, max_zone_distance_m)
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
