"""The dashboard: server-rendered pages (Jinja2) with a little JavaScript.

Pages: ``/login``, ``/`` (the fleet at a glance, filterable), ``/rsus/{id}``
(settings form, weekly schedule editor, telemetry charts, alarms, audit trail).

Security: the session cookie is ``HttpOnly``, ``Secure`` and ``SameSite=Lax``
and holds a random token whose SHA-256 the database keeps (with an expiry).
Every form carries a CSRF token: the HMAC of the session token under the
server's secret key (the login form, before any session, binds it to a
random nonce cookie instead).
"""

from __future__ import annotations

import pathlib
import re
import secrets
from datetime import UTC, datetime
from typing import Annotated, Any

from fastapi import APIRouter, Form, HTTPException, Path, Request
from fastapi.responses import RedirectResponse, Response
from fastapi.templating import Jinja2Templates
from pydantic import ValidationError
from sqlalchemy import select

from rfbump.errors import SettingsRejectedError
from rfbump.server import security, services
from rfbump.server.charts import line_chart, week_grid
from rfbump.server.config import ServerSettings
from rfbump.server.db import now_ms
from rfbump.server.deps import SESSION_COOKIE
from rfbump.server.models import ROLES, AlarmEvent, AuditEntry, Rsu, Shadow, Telemetry, User
from rfbump.server.schemas import (
    USERNAME_PATTERN,
    WEEKDAYS,
    PasswordSet,
    SettingsIn,
    UserCreate,
)
from rfbump.server.services import ROLE_RANK, Principal

TEMPLATES_DIR = pathlib.Path(__file__).resolve().parent / "templates"
NONCE_COOKIE = "rfbump_login_nonce"
#: Set at a successful login: this browser may log in to that account again even while
#: failures by others throttle the account or the address (see services.authenticate).
DEVICE_COOKIE = "rfbump_device"
WebRsuId = Annotated[int, Path(ge=0, le=0xFFFF_FFFF)]
WebUserId = Annotated[int, Path(ge=1, le=2**31 - 1)]
STATE_LABELS = {
    "on": "On",
    "off": "Off",
    "scheduled-on": "Scheduled · active",
    "scheduled-off": "Scheduled · idle",
    "offline": "Offline",
}


def _fmt_time(ms: int | None) -> str:
    if ms is None:
        return "never"
    return datetime.fromtimestamp(ms / 1000, UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


def _ago(ms: int | None, now: int) -> str:
    if ms is None:
        return "never"
    s = max(0, (now - ms) // 1000)
    if s < 90:
        return f"{s} s ago"
    if s < 5400:
        return f"{s // 60} min ago"
    if s < 48 * 3600:
        return f"{s // 3600} h ago"
    return f"{s // 86400} d ago"


class _Ui:
    """What the dashboard's routes share: the templates, the static files, the pages."""

    def __init__(self) -> None:
        self.templates = Jinja2Templates(directory=str(TEMPLATES_DIR))
        self.templates.env.globals.update(
            fmt_time=_fmt_time, ago=_ago, state_labels=STATE_LABELS, weekdays=WEEKDAYS
        )
        # The page's script and style (the CSP allows nothing inline).
        self.static = {
            "style.css": ("text/css; charset=utf-8", (TEMPLATES_DIR / "style.css").read_bytes()),
            "dashboard.js": (
                "text/javascript; charset=utf-8",
                (TEMPLATES_DIR / "dashboard.js").read_bytes(),
            ),
        }

    def cfg_of(self, request: Request) -> ServerSettings:
        cfg: ServerSettings = request.app.state.settings
        return cfg

    def session_user(self, request: Request) -> tuple[Principal, str] | None:
        token = request.cookies.get(SESSION_COOKIE)
        if not token:
            return None
        with request.app.state.sessionmaker() as db:
            p = services.principal_from_token(db, token, "session")
        return (p, token) if p is not None else None

    def render(self, request: Request, name: str, status_code: int = 200, **ctx: Any) -> Response:
        return self.templates.TemplateResponse(request, name, ctx, status_code=status_code)

    def login_redirect(self) -> Response:
        return RedirectResponse("/login", status_code=303)

    def check_csrf(self, request: Request, token: str, presented: str) -> None:
        if not security.csrf_ok(self.cfg_of(request).secret_key, token, presented):
            raise HTTPException(403, "CSRF check failed: reload the page and try again")

    def login_page(
        self, request: Request, error: str | None = None, status_code: int = 200
    ) -> Response:
        nonce = secrets.token_urlsafe(16)
        csrf = security.csrf_token(self.cfg_of(request).secret_key, nonce)
        resp = self.render(request, "login.html", status_code, csrf=csrf, error=error, user=None)
        resp.set_cookie(
            NONCE_COOKIE, nonce, httponly=True, secure=True, samesite="strict", path="/login"
        )
        return resp

    def rsu_page(
        self,
        request: Request,
        principal: Principal,
        token: str,
        rsu_id: int,
        *,
        error: str | None = None,
        form: dict[str, Any] | None = None,
        status_code: int = 200,
        saved: bool = False,
    ) -> Response:
        cfg = self.cfg_of(request)
        now = now_ms()
        with request.app.state.sessionmaker() as db:
            rsu = db.get(Rsu, rsu_id)
            sh = db.get(Shadow, rsu_id)
            if rsu is None or sh is None:
                return self.render(
                    request,
                    "notfound.html",
                    404,
                    user=principal,
                    csrf=security.csrf_token(cfg.secret_key, token),
                    what=f"RSU {rsu_id}",
                )
            out = services.rsu_out(rsu, sh, cfg, now)
            alarms = services.alarms_for(rsu, sh, cfg, now)
            week_ago = now - 7 * 86400 * 1000
            samples = list(
                db.execute(
                    select(Telemetry.at_ms, Telemetry.battery_soc, Telemetry.solar_power_w)
                    .where(
                        Telemetry.rsu_id == rsu_id,
                        Telemetry.at_ms >= week_ago,
                        # a sample dated in the future (a device's clock) is not charted:
                        # up to 2**62 ms would mean years no calendar holds
                        Telemetry.at_ms <= now + FUTURE_SAMPLE_MS,
                    )
                    .order_by(Telemetry.at_ms)
                )
            )
            audit_rows = list(
                db.scalars(
                    select(AuditEntry)
                    .where(AuditEntry.target == f"rsu:{rsu_id}")
                    .order_by(AuditEntry.id.desc())
                    .limit(50)
                )
            )
            alarm_events = list(
                db.scalars(
                    select(AlarmEvent)
                    .where(AlarmEvent.rsu_id == rsu_id)
                    .order_by(AlarmEvent.at_ms.desc(), AlarmEvent.id.desc())
                    .limit(20)
                )
            )
            shadow = services.shadow_out(sh)
        desired = form if form is not None else shadow.desired.model_dump()
        t = [s[0] for s in samples]
        battery = line_chart(
            t,
            [100 * s[1] for s in samples],
            title="Battery state of charge",
            unit="%",
            y_min=0,
            y_max=100,
            color="#1f77b4",
        )
        solar = line_chart(
            t,
            [s[2] for s in samples],
            title="Solar power",
            unit="W",
            y_min=0,
            color="#e08a00",
        )
        return self.render(
            request,
            "rsu.html",
            status_code,
            user=principal,
            csrf=security.csrf_token(cfg.secret_key, token),
            rsu=out,
            shadow=shadow,
            desired=desired,
            alarms=alarms,
            alarm_events=alarm_events,
            audit=audit_rows,
            battery_svg=battery,
            solar_svg=solar,
            week_svg=week_grid(desired.get("schedule", [])),
            error=error,
            saved=saved,
            can_edit=ROLE_RANK[principal.role or "viewer"] >= ROLE_RANK["operator"],
            n_samples=len(samples),
            now=now,
        )

    def users_page(
        self,
        request: Request,
        principal: Principal,
        token: str,
        *,
        message: str | None = None,
        error: str | None = None,
        status_code: int = 200,
    ) -> Response:
        with request.app.state.sessionmaker() as db:
            users = list(db.scalars(select(User).order_by(User.id)))
        return self.render(
            request,
            "users.html",
            status_code,
            user=principal,
            csrf=security.csrf_token(self.cfg_of(request).secret_key, token),
            users=users,
            roles=ROLES,
            message=message,
            error=error,
        )

    def admin_form(self, request: Request, form: Any) -> tuple[Principal, str] | Response:
        """The admin posting ``form`` (CSRF checked), or where to send anyone else."""
        su = self.session_user(request)
        if su is None:
            return self.login_redirect()
        principal, token = su
        self.check_csrf(request, token, str(form.get("csrf", "")))
        if principal.role != "admin":
            raise HTTPException(403, "managing accounts needs the admin role")
        return principal, token

    def apply_change(self, db: Any, cfg: ServerSettings, user: User, action: str, form: Any,
                     actor: str) -> str:  # fmt: skip
        """One change of the Users page to ``user``; its description."""
        name = user.username
        if action == "role":
            role = str(form.get("role", ""))
            if role not in ROLES:
                raise services.AccountError(f"{role[:20]!r} is not a role", 422)
            services.update_user(db, user, actor, role=role)
            return f"{name} is now {role}."
        if action in ("disable", "enable"):
            services.update_user(db, user, actor, disabled=action == "disable")
            return f"{name} is {action}d."
        if action == "password":
            new = PasswordSet(password=str(form.get("password", ""))).password
            services.set_password(db, user, new, actor, cfg.argon2_cost)
            return f"New password set for {name}; their sessions ended."
        if action == "delete":
            services.delete_user(db, user, actor)
            return f"Deleted {name}."
        raise services.AccountError(f"no such change: {action[:20]!r}", 404)


def _static_routes(router: APIRouter, ui: _Ui) -> None:
    """The page's script and style."""
    # --- the page's script and style (the CSP allows nothing inline) ---------------

    @router.get("/static/{name}")
    def static_file(name: str) -> Response:
        if name not in ui.static:
            raise HTTPException(404, "no such file")
        media_type, body = ui.static[name]
        return Response(body, media_type=media_type, headers={"cache-control": "max-age=300"})


def _login_routes(router: APIRouter, ui: _Ui) -> None:
    """Login and logout."""
    # --- login / logout ---------------------------------------------------------

    @router.get("/login")
    def login_get(request: Request) -> Response:
        return ui.login_page(request)

    @router.post("/login")
    def login_post(
        request: Request,
        username: str = Form(..., max_length=64),
        password: str = Form(..., max_length=1024),
        csrf: str = Form("", max_length=128),
    ) -> Response:
        nonce = request.cookies.get(NONCE_COOKIE, "")
        if not security.csrf_ok(ui.cfg_of(request).secret_key, nonce, csrf):
            return ui.login_page(request, "The form expired; please try again.", 403)
        if not _USERNAME.fullmatch(username):
            return ui.login_page(
                request, "A user name is letters, digits and . _ @ - only.", status_code=422
            )
        client = request.client.host if request.client else "unknown"
        known = request.cookies.get(DEVICE_COOKIE)
        with request.app.state.sessionmaker() as db:
            try:
                result = services.authenticate(
                    db, ui.cfg_of(request), username, password, client, "session", known
                )
            except services.RateLimitedError as exc:
                return ui.login_page(request, f"Too many failed logins: {exc}.", 429)
        if result is None:
            return ui.login_page(request, "Wrong user name or password.", 401)
        token = result.token
        resp = RedirectResponse("/", status_code=303)
        resp.set_cookie(  # this browser logged in to this account: failures of others spare it
            DEVICE_COOKIE,
            result.device_token,
            max_age=400 * 86400,
            httponly=True,
            secure=True,
            samesite="strict",
            path="/login",
        )
        resp.set_cookie(
            SESSION_COOKIE,
            token,
            max_age=int(ui.cfg_of(request).token_ttl_s),
            httponly=True,
            secure=True,
            samesite="lax",
            path="/",
        )
        resp.delete_cookie(NONCE_COOKIE, path="/login")
        return resp

    @router.post("/logout")
    def logout(request: Request, csrf: str = Form("", max_length=128)) -> Response:
        su = ui.session_user(request)
        if su is None:
            return ui.login_redirect()
        principal, token = su
        ui.check_csrf(request, token, csrf)
        if principal.token_hash:
            with request.app.state.sessionmaker() as db:
                services.revoke_token(db, principal.token_hash, principal.actor)
        resp = ui.login_redirect()
        resp.delete_cookie(SESSION_COOKIE, path="/")
        return resp


def _fleet_routes(router: APIRouter, ui: _Ui) -> None:
    """The fleet page."""
    # --- fleet ------------------------------------------------------------------

    @router.get("/")
    def fleet_page(request: Request, q: str = "", state: str = "") -> Response:
        su = ui.session_user(request)
        if su is None:
            return ui.login_redirect()
        principal, token = su
        cfg = ui.cfg_of(request)
        now = now_ms()
        with request.app.state.sessionmaker() as db:
            rows = [
                (services.rsu_out(r, s, cfg, now), s, services.alarms_for(r, s, cfg, now))
                for r, s in services.fleet(db)
            ]
        counts: dict[str, int] = {}
        for out, _s, _a in rows:
            counts[out.state] = counts.get(out.state, 0) + 1
        pending = sum(1 for out, _s, _a in rows if not out.in_sync)
        alarms = sum(len(a) for _o, _s, a in rows)
        ql = q.strip().lower()
        shown = [
            row
            for row in rows
            if (
                not ql
                or ql in row[0].name.lower()
                or ql in row[0].road.lower()
                or ql == str(row[0].id)
            )
            and (not state or row[0].state == state or (state == "pending" and not row[0].in_sync))
        ]
        return ui.render(
            request,
            "fleet.html",
            user=principal,
            csrf=security.csrf_token(cfg.secret_key, token),
            rows=shown,
            total=len(rows),
            counts=counts,
            pending=pending,
            alarm_count=alarms,
            q=q,
            state=state,
            now=now,
        )


def _rsu_routes(router: APIRouter, ui: _Ui) -> None:
    """One RSU's page and its settings form."""
    # --- one RSU -------------------------------------------------------------------

    @router.get("/rsus/{rsu_id}")
    def rsu_get(request: Request, rsu_id: WebRsuId, saved: int = 0) -> Response:
        su = ui.session_user(request)
        if su is None:
            return ui.login_redirect()
        return ui.rsu_page(request, su[0], su[1], rsu_id, saved=bool(saved))

    @router.post("/rsus/{rsu_id}/settings")
    async def rsu_post(request: Request, rsu_id: WebRsuId) -> Response:
        su = ui.session_user(request)
        if su is None:
            return ui.login_redirect()
        principal, token = su
        form = await request.form()
        ui.check_csrf(request, token, str(form.get("csrf", "")))
        if ROLE_RANK[principal.role or "viewer"] < ROLE_RANK["operator"]:
            raise HTTPException(403, "changing settings needs the operator role")
        doc, version = _parse_settings_form(form)
        try:
            new = SettingsIn(**doc)
        except ValidationError as exc:
            err = exc.errors()[0]
            where = ".".join(str(p) for p in err["loc"])
            return ui.rsu_page(
                request,
                principal,
                token,
                rsu_id,
                error=f"{where}: {err['msg']}",
                form=doc,
                status_code=422,
            )
        with request.app.state.sessionmaker() as db:
            rsu = db.get(Rsu, rsu_id)
            if rsu is None:
                raise HTTPException(404, f"no RSU with id {rsu_id}")
            try:
                services.set_desired(
                    db, rsu, new, principal.actor, version, ui.cfg_of(request).max_zone_distance_m
                )
            except SettingsRejectedError as exc:
                db.rollback()
                return ui.rsu_page(
                    request, principal, token, rsu_id, error=str(exc), form=doc, status_code=422
                )
            except services.VersionConflictError as exc:
                db.rollback()
                return ui.rsu_page(
                    request,
                    principal,
                    token,
                    rsu_id,
                    error=f"Someone else changed these settings meanwhile ({exc}); "
                    "review them and save again.",
                    status_code=409,
                )
            db.commit()
        return RedirectResponse(f"/rsus/{rsu_id}?saved=1", status_code=303)


def _users_routes(router: APIRouter, ui: _Ui) -> None:
    """The accounts page (admins)."""
    # --- accounts (admins) -----------------------------------------------------------

    @router.get("/users")
    def users_get(request: Request) -> Response:
        su = ui.session_user(request)
        if su is None:
            return ui.login_redirect()
        if su[0].role != "admin":
            raise HTTPException(403, "managing accounts needs the admin role")
        return ui.users_page(request, su[0], su[1])

    @router.post("/users")
    async def users_create(request: Request) -> Response:
        form = await request.form()
        who = ui.admin_form(request, form)
        if isinstance(who, Response):
            return who
        principal, token = who
        try:
            body = UserCreate(
                username=str(form.get("username", "")),
                password=str(form.get("password", "")),
                role=str(form.get("role", "")),  # type: ignore[arg-type]
            )
        except ValidationError as exc:
            err = exc.errors()[0]
            where = ".".join(str(p) for p in err["loc"])
            return ui.users_page(
                request, principal, token, error=f"{where}: {err['msg']}", status_code=422
            )
        cfg = ui.cfg_of(request)
        with request.app.state.sessionmaker() as db:
            if db.scalar(select(User.id).where(User.username == body.username)) is not None:
                return ui.users_page(
                    request, principal, token, error=f"user {body.username!r} exists",
                    status_code=409,
                )  # fmt: skip
            services.create_user(
                db, body.username, body.password, body.role, principal.actor, cfg.argon2_cost
            )
            db.commit()
        return ui.users_page(
            request, principal, token, message=f"Created {body.role} {body.username}."
        )

    @router.post("/users/{user_id}/{action}")
    async def users_change(request: Request, user_id: WebUserId, action: str) -> Response:
        form = await request.form()
        who = ui.admin_form(request, form)
        if isinstance(who, Response):
            return who
        principal, token = who
        with request.app.state.sessionmaker() as db:
            try:
                user = services.user_by_id(db, user_id)
                done = ui.apply_change(db, ui.cfg_of(request), user, action, form, principal.actor)
            except services.AccountError as exc:
                db.rollback()
                return ui.users_page(
                    request, principal, token, error=str(exc), status_code=exc.status
                )
            except ValidationError as exc:
                db.rollback()
                error = f"password: {exc.errors()[0]['msg']}"
                return ui.users_page(request, principal, token, error=error, status_code=422)
            db.commit()
        if ui.session_user(request) is None:  # an admin who demoted or disabled themselves
            return ui.login_redirect()
        return ui.users_page(request, principal, token, message=done)


def make_router() -> APIRouter:
    """The dashboard's routes (templates loaded when the router is made)."""
    ui = _Ui()
    router = APIRouter(include_in_schema=False)
    _static_routes(router, ui)
    _login_routes(router, ui)
    _fleet_routes(router, ui)
    _rsu_routes(router, ui)
    _users_routes(router, ui)
    return router


#: A number as the form's inputs send it: ASCII digits only (``float`` would take "٦",
#: "nan", "inf" and "1e400"); anything else goes to pydantic as text and is refused there.
_DECIMAL = re.compile(r"[+-]?(?:[0-9]{1,9}(?:\.[0-9]{0,9})?|\.[0-9]{1,9})")
_VERSION = re.compile(r"[0-9]{1,10}")
#: How far ahead of the server's clock a telemetry sample may be dated and still be charted.
FUTURE_SAMPLE_MS = 3_600_000
#: The geometry's numbers on the settings form (empty: not surveyed, no marker).
GEOMETRY_FORM_FIELDS = (
    "zone_lat_deg",
    "zone_lon_deg",
    "rsu_lat_deg",
    "rsu_lon_deg",
    "marker_distance_m",
)
_USERNAME = re.compile(USERNAME_PATTERN.strip("^$"))


def _parse_settings_form(form: Any) -> tuple[dict[str, Any], int | None]:
    """Turn the settings form into a settings document (types checked by pydantic)."""

    def num(name: str) -> Any:
        v = str(form.get(name, "")).strip()
        return float(v) if _DECIMAL.fullmatch(v) else v

    def optional(name: str) -> Any:
        """A number that may be left empty (not surveyed, no marker)."""
        return None if str(form.get(name, "")).strip() == "" else num(name)

    doc: dict[str, Any] = {
        "enabled": form.get("enabled") in ("on", "true", "1"),
        "zone_speed_kmh": num("zone_speed_kmh"),
        "zone_length_m": num("zone_length_m"),
        "zone_offset_m": num("zone_offset_m"),
        "carriageway": num("carriageway"),
        "timezone": str(form.get("timezone", "Africa/Lagos")).strip(),
        "schedule": [],
        **{k: optional(k) for k in GEOMETRY_FORM_FIELDS},
        "marker_enabled": form.get("marker_enabled") in ("on", "true", "1"),
        "marker_rate_hz": 100.0 if optional("marker_rate_hz") is None else num("marker_rate_hz"),
    }
    cw = doc["carriageway"]
    if cw in ("", "both"):
        doc["carriageway"] = None
    elif isinstance(cw, float) and cw.is_integer():
        doc["carriageway"] = int(cw)
    rows = sorted(
        {k.split("_", 2)[1] for k in form if k.startswith("w_") and k.count("_") >= 2},
        key=lambda s: int(s) if _VERSION.fullmatch(s) else 0,
    )
    for r in rows:
        days = [d for d in WEEKDAYS if form.get(f"w_{r}_{d}") == "on"]
        start = str(form.get(f"w_{r}_start", "")).strip()
        end = str(form.get(f"w_{r}_end", "")).strip()
        if not days and not start and not end:
            continue
        doc["schedule"].append({"days": days, "start": start, "end": end})
    raw_version = str(form.get("version", "")).strip()
    version = int(raw_version) if _VERSION.fullmatch(raw_version) else None
    return doc, version
