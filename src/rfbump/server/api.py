"""The JSON API under ``/api/v1`` (OpenAPI at ``/openapi.json``, docs at ``/docs``).

Users authenticate with ``Authorization: Bearer <token>`` from
``POST /api/v1/auth/login``; RSU devices with ``Authorization: Bearer
rsu-<id>.<secret>``, which opens only the ``/api/v1/device/...`` endpoints,
and only for that RSU.
"""

from __future__ import annotations

import re
from typing import Annotated, Any

from fastapi import (
    APIRouter,
    Depends,
    Header,
    HTTPException,
    Path,
    Query,
    Request,
    Response,
    status,
)
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from fastapi.security import HTTPAuthorizationCredentials
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError

from rfbump.errors import SettingsRejectedError
from rfbump.server import security, services
from rfbump.server.db import now_ms
from rfbump.server.deps import Admin, Cfg, Db, Device, Operator, Viewer, bearer
from rfbump.server.devicesync import DeviceSyncBatcher, SyncRequest, SyncResult
from rfbump.server.models import AlarmEvent, AuditEntry, Rsu, Shadow, Telemetry, User
from rfbump.server.permissions import permissions_for
from rfbump.server.schemas import (
    Alarm,
    AlarmEventOut,
    AuditOut,
    Credential,
    LoginIn,
    PasswordChange,
    PasswordSet,
    ReportIn,
    RsuCreate,
    RsuCreated,
    RsuOut,
    SettingsIn,
    SettingsOut,
    ShadowOut,
    SyncIn,
    SyncOut,
    TelemetryAck,
    TelemetryBatch,
    TelemetrySample,
    Text,
    TokenOut,
    UserCreate,
    UserOut,
    UserUpdate,
)
from rfbump.server.validation import check_report

router = APIRouter(prefix="/api/v1")
#: The devices' endpoints, on their own router that the app puts first: a
#: request is matched against the routes in order, and these carry the fleet's
#: load (1,000 requests/s for 10,000 RSUs).
device_router = APIRouter(prefix="/api/v1")

#: An RSU id in a path: the beacon's rsu_id, 0 .. 2^32 - 1.
RsuId = Annotated[int, Path(ge=0, le=0xFFFF_FFFF, description="the beacon's rsu_id")]

#: The bearer credential, read without a database session (the device endpoints are async).
BearerCreds = Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]

_REJECTED: dict[int | str, dict[str, Any]] = {
    422: {"description": "refused: the body says which field and why"}
}


def _client(request: Request) -> str:
    return request.client.host if request.client else "unknown"


def _rsu_or_404(db: Db, rsu_id: int) -> Rsu:
    rsu = db.get(Rsu, rsu_id)
    if rsu is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no RSU with id {rsu_id}")
    return rsu


def _shadow(db: Db, rsu_id: int) -> Shadow:
    sh = db.get(Shadow, rsu_id)
    if sh is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no RSU with id {rsu_id}")
    return sh


def _etag(version: int) -> str:
    return f'"v{version}"'


#: An entity tag this server makes, ``"v<N>"`` (ASCII digits only; weak ``W/`` allowed).
_ETAG = re.compile(r'(?:W/)?"?v([0-9]{1,10})"?')


def _etag_version(tag: str) -> int | None:
    """The version an ``If-Match`` / ``If-None-Match`` entity tag names, or None."""
    m = _ETAG.fullmatch(tag.strip())
    return int(m.group(1)) if m is not None else None


# --- auth ---------------------------------------------------------------------


@router.post("/auth/login", tags=["auth"], responses={401: {}, 429: {}})
def login(body: LoginIn, request: Request, db: Db, cfg: Cfg) -> TokenOut:
    """Exchange a user name and password for a bearer token (rate-limited)."""
    try:
        result = services.authenticate(
            db, cfg, body.username, body.password, _client(request), "bearer", body.device_token
        )
    except services.RateLimitedError as exc:
        raise HTTPException(
            status.HTTP_429_TOO_MANY_REQUESTS,
            str(exc),
            headers={"Retry-After": str(exc.retry_after_s)},
        ) from None
    if result is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "wrong user name or password")
    return TokenOut(
        access_token=result.token,
        expires_ms=result.expires_ms,
        role=result.user.role,  # type: ignore[arg-type]
        device_token=result.device_token,
    )


@router.post("/auth/logout", tags=["auth"], status_code=204)
def logout(principal: Viewer, db: Db) -> Response:
    """Revoke the token used for this request."""
    if principal.token_hash:
        services.revoke_token(db, principal.token_hash, principal.actor)
    return Response(status_code=204)


@router.get("/me", tags=["auth"])
def me(principal: Viewer) -> UserOut:
    """The account behind the token."""
    return UserOut(
        id=principal.user_id or 0,
        username=principal.name,
        role=principal.role,  # type: ignore[arg-type]
        disabled=False,
    )


# --- users (admin) --------------------------------------------------------------


@router.get("/users", tags=["users"])
def list_users(_: Admin, db: Db) -> list[UserOut]:
    """Every account."""
    return [_user_out(u) for u in db.scalars(select(User).order_by(User.id))]


@router.post("/users", tags=["users"], status_code=201, responses={409: {}})
def create_user(body: UserCreate, principal: Admin, db: Db, cfg: Cfg) -> UserOut:
    """Create an account."""
    if db.scalar(select(User.id).where(User.username == body.username)) is not None:
        raise HTTPException(status.HTTP_409_CONFLICT, f"user {body.username!r} exists")
    user = services.create_user(
        db, body.username, body.password, body.role, principal.actor, cfg.argon2_cost
    )
    db.commit()
    return UserOut(id=user.id, username=user.username, role=body.role, disabled=False)


#: An account's id in a path.
UserId = Annotated[int, Path(ge=1, le=2**31 - 1, description="the account's id")]
_ACCOUNT_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"description": "no such account"},
    409: {"description": "refused: it would leave no enabled admin"},
}


def _account_call(db: Db, call: Any, *args: Any, **kwargs: Any) -> Any:
    """Run an account change; its refusal is answered with its status and reason."""
    try:
        result = call(db, *args, **kwargs)
    except services.AccountError as exc:
        db.rollback()
        raise HTTPException(exc.status, str(exc)) from None
    db.commit()
    return result


def _user_out(user: User) -> UserOut:
    return UserOut(id=user.id, username=user.username, role=user.role, disabled=user.disabled)  # type: ignore[arg-type]


@router.patch("/users/{user_id}", tags=["users"], responses=_ACCOUNT_ERRORS)
def update_user(user_id: UserId, body: UserUpdate, principal: Admin, db: Db) -> UserOut:
    """Change an account's role or disable it (its sessions end). The last admin stays."""
    user = _account_call(db, services.user_by_id, user_id)
    _account_call(db, services.update_user, user, principal.actor, body.role, body.disabled)
    return _user_out(user)


@router.put("/users/{user_id}/password", tags=["users"], status_code=204, responses=_ACCOUNT_ERRORS)
def reset_password(
    user_id: UserId, body: PasswordSet, principal: Admin, db: Db, cfg: Cfg
) -> Response:
    """Give an account a new password (its sessions end)."""
    user = _account_call(db, services.user_by_id, user_id)
    _account_call(db, services.set_password, user, body.password, principal.actor, cfg.argon2_cost)
    return Response(status_code=204)


@router.delete("/users/{user_id}", tags=["users"], status_code=204, responses=_ACCOUNT_ERRORS)
def delete_user(user_id: UserId, principal: Admin, db: Db) -> Response:
    """Delete an account (its audit entries stay). The last admin stays."""
    user = _account_call(db, services.user_by_id, user_id)
    _account_call(db, services.delete_user, user, principal.actor)
    return Response(status_code=204)


@router.put("/me/password", tags=["auth"], status_code=204, responses={403: {}})
def change_password(body: PasswordChange, principal: Viewer, db: Db, cfg: Cfg) -> Response:
    """Change your own password (your other sessions end)."""
    user = _account_call(db, services.user_by_id, principal.user_id or 0)
    _account_call(
        db, services.change_own_password, user, body.current_password, body.new_password,
        principal.token_hash, cfg.argon2_cost,
    )  # fmt: skip
    return Response(status_code=204)


# --- RSUs -----------------------------------------------------------------------


@router.get("/rsus", tags=["rsus"])
def list_rsus(
    _: Viewer,
    db: Db,
    cfg: Cfg,
    state: Annotated[Text | None, Query(max_length=32)] = None,
    q: Annotated[Text | None, Query(max_length=128, description="name or road contains")] = None,
) -> list[RsuOut]:
    """Every RSU with its state at a glance, optionally filtered."""
    t = now_ms()
    out = [services.rsu_out(r, s, cfg, t) for r, s in services.fleet(db)]
    if state:
        out = [r for r in out if r.state == state or (state == "pending" and not r.in_sync)]
    if q:
        ql = q.lower()
        out = [r for r in out if ql in r.name.lower() or ql in r.road.lower()]
    return out


@router.post("/rsus", tags=["rsus"], status_code=201, responses={409: {}, **_REJECTED})
def create_rsu(body: RsuCreate, principal: Admin, db: Db, cfg: Cfg) -> RsuCreated:
    """Create an RSU; the answer holds its device credential, shown this once only."""
    if db.get(Rsu, body.id) is not None:
        raise HTTPException(status.HTTP_409_CONFLICT, f"RSU {body.id} exists")
    try:
        perms = permissions_for(body, cfg.trust_root_pem())
        credential = services.create_rsu(db, body, perms, principal.actor)
    except SettingsRejectedError as exc:
        db.rollback()
        raise HTTPException(422, services.rejected_detail(exc)) from None
    try:
        db.commit()
    except IntegrityError:
        db.rollback()
        raise HTTPException(status.HTTP_409_CONFLICT, f"RSU {body.id} exists") from None
    rsu = _rsu_or_404(db, body.id)
    base = services.rsu_out(rsu, _shadow(db, body.id), cfg, now_ms())
    return RsuCreated(**base.model_dump(), credential=credential)


@router.get("/rsus/{rsu_id}", tags=["rsus"], responses={404: {}})
def get_rsu(rsu_id: RsuId, _: Viewer, db: Db, cfg: Cfg) -> RsuOut:
    """One RSU."""
    rsu = _rsu_or_404(db, rsu_id)
    return services.rsu_out(rsu, _shadow(db, rsu_id), cfg, now_ms())


@router.post("/rsus/{rsu_id}/credential", tags=["rsus"], responses={404: {}})
def rotate_credential(rsu_id: RsuId, principal: Admin, db: Db) -> Credential:
    """Issue a new device credential; the previous one stops working."""
    rsu = _rsu_or_404(db, rsu_id)
    credential = services.rotate_credential(db, rsu, principal.actor)
    db.commit()
    return Credential(rsu_id=rsu_id, credential=credential)


@router.get("/rsus/{rsu_id}/shadow", tags=["settings"], responses={404: {}})
def get_shadow(rsu_id: RsuId, _: Viewer, db: Db) -> ShadowOut:
    """Desired and reported settings with their versions."""
    return services.shadow_out(_shadow(db, rsu_id))


@router.get("/rsus/{rsu_id}/desired", tags=["settings"], responses={404: {}})
def get_desired(rsu_id: RsuId, _: Viewer, db: Db, response: Response) -> SettingsOut:
    """The desired settings (``ETag`` is the version)."""
    sh = _shadow(db, rsu_id)
    response.headers["ETag"] = _etag(sh.desired_version)
    return services.settings_out(sh.desired, sh.desired_version)


@router.put("/rsus/{rsu_id}/desired", tags=["settings"], responses={404: {}, 412: {}, **_REJECTED})
def put_desired(
    rsu_id: RsuId,
    body: SettingsIn,
    principal: Operator,
    db: Db,
    cfg: Cfg,
    response: Response,
    if_match: Annotated[str | None, Header(max_length=64)] = None,
) -> SettingsOut:
    """Set the desired settings (checked against permissions, physics, schedule, geometry).

    With ``If-Match: "v<N>"`` the change is made only if the version is still N.
    """
    rsu = _rsu_or_404(db, rsu_id)
    expected = None
    if if_match is not None:
        expected = _etag_version(if_match)
        if expected is None:
            raise HTTPException(status.HTTP_412_PRECONDITION_FAILED, 'If-Match must be "v<N>"')
    try:
        sh = services.set_desired(db, rsu, body, principal.actor, expected, cfg.max_zone_distance_m)
    except SettingsRejectedError as exc:
        db.rollback()
        raise HTTPException(422, services.rejected_detail(exc)) from None
    except services.VersionConflictError as exc:
        db.rollback()
        raise HTTPException(status.HTTP_412_PRECONDITION_FAILED, str(exc)) from None
    db.commit()
    response.headers["ETag"] = _etag(sh.desired_version)
    return services.settings_out(sh.desired, sh.desired_version)


@router.get("/rsus/{rsu_id}/telemetry", tags=["telemetry"], responses={404: {}})
def get_telemetry(
    rsu_id: RsuId,
    _: Viewer,
    db: Db,
    since_ms: Annotated[int, Query(ge=0, le=2**62)] = 0,
    limit: Annotated[int, Query(ge=1, le=10_000)] = 1000,
) -> list[TelemetrySample]:
    """Telemetry samples from ``since_ms`` on, oldest first."""
    _rsu_or_404(db, rsu_id)
    rows = db.scalars(
        select(Telemetry)
        .where(Telemetry.rsu_id == rsu_id, Telemetry.at_ms >= since_ms)
        .order_by(Telemetry.at_ms)
        .limit(limit)
    )
    return [
        TelemetrySample(
            at_ms=r.at_ms,
            battery_soc=r.battery_soc,
            solar_power_w=r.solar_power_w,
            consumption_w=r.consumption_w,
            beacons_sent=r.beacons_sent,
            uptime_s=r.uptime_s,
            errors=r.errors,
        )
        for r in rows
    ]


@router.get("/alarms", tags=["alarms"])
def list_alarms(_: Viewer, db: Db, cfg: Cfg) -> list[Alarm]:
    """Every active alarm of the fleet."""
    t = now_ms()
    return [a for r, s in services.fleet(db) for a in services.alarms_for(r, s, cfg, t)]


@router.get("/rsus/{rsu_id}/alarms", tags=["alarms"], responses={404: {}})
def rsu_alarms(rsu_id: RsuId, _: Viewer, db: Db, cfg: Cfg) -> list[Alarm]:
    """One RSU's active alarms."""
    rsu = _rsu_or_404(db, rsu_id)
    return services.alarms_for(rsu, _shadow(db, rsu_id), cfg, now_ms())


@router.get("/alarm-history", tags=["alarms"])
def alarm_history(
    _: Viewer,
    db: Db,
    rsu_id: Annotated[int | None, Query(ge=0, le=0xFFFF_FFFF)] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> list[AlarmEventOut]:
    """Alarms raised and cleared, newest first (of one RSU with ``rsu_id``)."""
    stmt = select(AlarmEvent).order_by(AlarmEvent.at_ms.desc(), AlarmEvent.id.desc()).limit(limit)
    if rsu_id is not None:
        stmt = stmt.where(AlarmEvent.rsu_id == rsu_id)
    return [_alarm_event_out(e) for e in db.scalars(stmt)]


def _alarm_event_out(e: AlarmEvent) -> AlarmEventOut:
    return AlarmEventOut(
        id=e.id,
        rsu_id=e.rsu_id,
        kind=e.kind,  # type: ignore[arg-type]
        event=e.event,  # type: ignore[arg-type]
        at_ms=e.at_ms,
        since_ms=e.since_ms,
        message=e.message,
    )


@router.get("/audit", tags=["audit"])
def list_audit(
    _: Viewer,
    db: Db,
    target: Annotated[Text | None, Query(max_length=80)] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> list[AuditOut]:
    """The audit log, newest first."""
    stmt = select(AuditEntry).order_by(AuditEntry.id.desc()).limit(limit)
    if target:
        stmt = stmt.where(AuditEntry.target == target)
    return [
        AuditOut(
            id=e.id,
            at_ms=e.at_ms,
            actor=e.actor,
            action=e.action,
            target=e.target,
            before=e.before,
            after=e.after,
        )
        for e in db.scalars(stmt)
    ]


# --- device endpoints -------------------------------------------------------------


async def _device_identity(request: Request, creds: BearerCreds) -> tuple[int, str]:
    """The RSU id and the presented secret's digest, checked later by the batch.

    A credential that is not a device's gets 403 if it is a valid user token
    (looked up off the event loop: rare), else 401.
    """
    if creds is None or not creds.credentials:
        raise _unauthorized("authentication required")
    token = creds.credentials
    parsed = security.parse_device_credential(token)
    if parsed is None or parsed[0] > 0xFFFF_FFFF:
        if not token.startswith(security.DEVICE_PREFIX):
            user = await run_in_threadpool(_user_behind, request, token)
            if user:
                raise HTTPException(status.HTTP_403_FORBIDDEN, "this endpoint is for RSU devices")
        raise _unauthorized("invalid or expired credentials")
    rsu_id, secret = parsed
    return rsu_id, security.token_digest(secret)


#: ``(rsu_id, digest of the presented secret)``: an async dependency, no database session.
DeviceIdentity = Annotated[tuple[int, str], Depends(_device_identity)]


def _user_behind(request: Request, token: str) -> bool:
    with request.app.state.sessionmaker() as db:
        return services.principal_from_token(db, token, "bearer") is not None


def _unauthorized(message: str) -> HTTPException:
    return HTTPException(
        status.HTTP_401_UNAUTHORIZED, message, headers={"WWW-Authenticate": "Bearer"}
    )


async def _submit(request: Request, req: SyncRequest) -> SyncResult:
    batcher: DeviceSyncBatcher = request.app.state.device_sync
    result = await batcher.submit(req)
    if not result.authorized:
        raise _unauthorized("invalid or expired credentials")
    return result


def _versions_in(if_none_match: str | None) -> frozenset[int]:
    """The versions named by an ``If-None-Match`` header (``"v3", "v4"``)."""
    if not if_none_match:
        return frozenset()
    out = set()
    for tag in if_none_match.split(","):
        version = _etag_version(tag)
        if version is not None:
            out.add(version)
    return frozenset(out)


def _check_report(report: ReportIn) -> None:
    """422 for a report of settings no RSU agent would apply (nothing is stored)."""
    try:
        check_report(report.model_dump())
    except SettingsRejectedError as exc:
        raise HTTPException(422, services.rejected_detail(exc)) from None


_DEVICE_RESPONSES: dict[int | str, dict[str, Any]] = {
    401: {"description": "no valid device credential"},
    403: {"description": "a user token: this endpoint is for RSU devices"},
    503: {"description": "database unavailable"},
}


@device_router.post(
    "/device/sync", tags=["device"], response_model=SyncOut, responses=_DEVICE_RESPONSES
)
async def device_sync(body: SyncIn, request: Request, ident: DeviceIdentity) -> Any:
    """One sync per poll interval: telemetry and the applied settings in, desired settings out.

    The answer comes once the telemetry and the report are committed; it
    carries the desired settings only when their version is not
    ``desired_version``. This is what the RSU agent calls, in place of a
    settings poll, a report and a telemetry upload.
    """
    rsu_id, digest = ident
    if body.reported is not None:
        _check_report(body.reported)
    have = frozenset() if body.desired_version is None else frozenset({body.desired_version})
    result = await _submit(
        request,
        SyncRequest(
            rsu_id,
            digest,
            have,
            [s.model_dump() for s in body.telemetry],
            body.reported.model_dump() if body.reported is not None else None,
        ),
    )
    cfg = request.app.state.settings
    desired = (
        None if result.desired is None else {**result.desired, "version": result.desired_version}
    )
    return JSONResponse(
        {
            "desired_version": result.desired_version,
            "desired": desired,
            "accepted": result.accepted,
            "duplicates": result.duplicates,
            "poll_interval_s": cfg.poll_interval_s,
        },
        headers={"ETag": _etag(result.desired_version)},
    )


@device_router.get(
    "/device/settings",
    tags=["device"],
    response_model=SettingsOut,
    responses={304: {"description": "unchanged"}, **_DEVICE_RESPONSES},
)
async def device_settings(
    request: Request,
    ident: DeviceIdentity,
    if_none_match: Annotated[str | None, Header(max_length=64)] = None,
) -> Any:
    """The device's own desired settings; ``If-None-Match`` with the last ETag gives 304."""
    rsu_id, digest = ident
    result = await _submit(request, SyncRequest(rsu_id, digest, _versions_in(if_none_match)))
    cfg = request.app.state.settings
    headers = {"ETag": _etag(result.desired_version), "X-Poll-Interval": f"{cfg.poll_interval_s:g}"}
    if result.desired is None:
        return Response(status_code=status.HTTP_304_NOT_MODIFIED, headers=headers)
    return JSONResponse({**result.desired, "version": result.desired_version}, headers=headers)


@device_router.put("/device/reported", tags=["device"])
def device_report(body: ReportIn, device: Device, db: Db) -> ShadowOut:
    """Report the settings the device applies."""
    assert device.rsu_id is not None
    _check_report(body)
    sh = services.record_report(db, device.rsu_id, body)
    db.commit()
    return services.shadow_out(sh)


@device_router.post("/device/telemetry", tags=["device"], responses=_DEVICE_RESPONSES)
async def device_telemetry(
    body: TelemetryBatch, request: Request, ident: DeviceIdentity
) -> TelemetryAck:
    """Store a batch of telemetry; resending a sample is harmless (idempotent)."""
    rsu_id, digest = ident
    samples = [s.model_dump() for s in body.samples]
    result = await _submit(
        request, SyncRequest(rsu_id, digest, samples=samples, want_desired=False)
    )
    return TelemetryAck(accepted=result.accepted, duplicates=result.duplicates)
