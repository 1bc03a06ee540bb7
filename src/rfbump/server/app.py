"""The application factory: :func:`create_app` builds a fresh, independent server.

Nothing is created at import time: the settings, the engine, the session
factory and the templates are made by the factory and kept on ``app.state``,
so tests (and several instances in one process) never share a database by
accident. The application keeps no state of its own between requests: every
instance behind a load balancer sees the same database and answers alike.
"""

from __future__ import annotations

import asyncio
import contextlib
import secrets
import sys
import threading
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import Depends, FastAPI, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import HTTPException, RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse
from sqlalchemy import func, select, text
from sqlalchemy.exc import DBAPIError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeoutError
from starlette.exceptions import HTTPException as StarletteHTTPException

from rfbump.server import alarms, services
from rfbump.server.config import ServerSettings, load_settings
from rfbump.server.db import make_engine, make_sessionmaker, upgrade
from rfbump.server.deps import AnyUser, Cfg, get_any_user
from rfbump.server.devicesync import DeviceSyncBatcher
from rfbump.server.models import User
from rfbump.server.schemas import Health

DB_DOWN_MESSAGE = (
    "database unavailable: the server cannot reach its database right now; "
    "RSU agents keep their last settings, retry later"
)


def create_app(settings: ServerSettings | None = None, *, migrate: bool = True) -> FastAPI:
    """Build the management server.

    Parameters
    ----------
    settings
        The server's settings; by default read from the environment
        (:func:`rfbump.server.config.load_settings`).
    migrate
        Apply the Alembic migrations at startup (default).
    """
    cfg = settings if settings is not None else load_settings()
    engine = make_engine(cfg.database_url, pool_size=cfg.db_pool_size)
    sessionmaker = make_sessionmaker(engine)
    device_sync = DeviceSyncBatcher(engine)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if migrate:
            upgrade(engine)
            _bootstrap_admin(app)
        device_sync.start()
        alarm_task = asyncio.create_task(alarms.run_periodically(sessionmaker, cfg))
        yield
        alarm_task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await alarm_task
        device_sync.stop()
        engine.dispose()

    app = FastAPI(
        title="rfbump management server",
        version="1",
        description="Remote management of RF speed-bump roadside units (RSUs).",
        lifespan=lifespan,
        openapi_url=None,
        docs_url=None,
        redoc_url=None,
    )
    app.state.settings = cfg
    app.state.engine = engine
    app.state.sessionmaker = sessionmaker
    app.state.device_sync = device_sync

    _install_error_handlers(app, cfg)
    _install_edge(app, cfg)

    from rfbump.server.api import device_router

    app.include_router(device_router)  # first: the fleet's requests match at once

    @app.get("/health", tags=["health"], responses={503: {"description": "database down"}})
    def health(cfg: Cfg) -> Health:
        """Liveness and database reachability (no authentication)."""
        with engine.connect() as conn:
            conn.execute(text("SELECT 1"))
        return Health(status="ok", database="ok", poll_interval_s=cfg.poll_interval_s)

    @app.get("/openapi.json", include_in_schema=False)
    def openapi(_: AnyUser) -> JSONResponse:
        return JSONResponse(app.openapi())

    @app.get("/docs", include_in_schema=False, dependencies=[Depends(get_any_user)])
    def docs() -> HTMLResponse:
        page = get_swagger_ui_html(openapi_url="/openapi.json", title="rfbump API")
        page.headers["content-security-policy"] = _docs_csp(bytes(page.body))
        return page

    from rfbump.server.api import router as api_router
    from rfbump.server.web import make_router as make_web_router

    app.include_router(api_router)
    app.include_router(make_web_router())
    return app


def _bootstrap_admin(app: FastAPI) -> None:
    cfg: ServerSettings = app.state.settings
    password = cfg.admin_password
    generated = False
    if password is None:
        if cfg.mode != "development":
            with app.state.sessionmaker() as db:
                if not db.scalar(select(func.count()).select_from(User)):
                    print(services.no_account_hint(cfg.database_url), file=sys.stderr, flush=True)
            return
        password = secrets.token_urlsafe(12)
        generated = True
    with app.state.sessionmaker() as db:
        created = services.ensure_admin(db, password, cfg.argon2_cost)
    if created and generated:
        print(
            f"rfbump serve: created account 'admin' with password {password!r} "
            "(shown once; set RFBUMP_ADMIN_PASSWORD to choose it)",
            file=sys.stderr,
            flush=True,
        )


class RefusalAudit:
    """Which refused requests (401, 403, 413, 429) to write to the audit log.

    Each refusal is an audit entry, up to ``per_min`` a minute in each worker
    process: unauthenticated requests must not be able to grow the append-only
    log without bound. Past that budget refusals are counted, and the next
    entry says how many were not written (``not_logged_before``).
    """

    def __init__(self, per_min: int) -> None:
        self.per_min = per_min
        self._minute = -1
        self._written = 0
        self._skipped = 0
        self._lock = threading.Lock()

    def entry(self, request: Request, status_code: int, detail: str) -> dict[str, Any] | None:
        """The audit entry for a refusal, or None if the budget of this minute is spent."""
        with self._lock:
            minute = int(time.monotonic() // 60)
            if minute != self._minute:
                self._minute, self._written = minute, 0
            if self._written >= self.per_min:
                self._skipped += 1
                return None
            self._written += 1
            skipped, self._skipped = self._skipped, 0
        after: dict[str, Any] = {
            "status": status_code,
            "reason": detail[:200],
            "address": request.client.host if request.client else "unknown",
        }
        if skipped:
            after["not_logged_before"] = skipped
        return {
            "actor": str(getattr(request.state, "actor", "anonymous"))[:80],
            "action": "request.refused",
            "target": f"{request.method} {request.url.path}"[:80],
            "after": after,
        }


def _write_audit(app: FastAPI, entry: dict[str, Any]) -> None:
    try:
        with app.state.sessionmaker() as db:
            services.audit(
                db, entry["actor"], entry["action"], entry["target"], None, entry["after"]
            )
            db.commit()
    except (DBAPIError, PoolTimeoutError) as exc:  # the refusal is answered all the same
        print(f"rfbump serve: audit of a refusal not written: {exc}", file=sys.stderr, flush=True)


def _install_error_handlers(app: FastAPI, cfg: ServerSettings) -> None:
    async def db_down(request: Request, exc: Exception) -> Response:
        if request.url.path.startswith("/api/") or request.url.path == "/health":
            return JSONResponse(
                {"detail": DB_DOWN_MESSAGE}, status_code=503, headers={"Retry-After": "5"}
            )
        return HTMLResponse(
            "<!doctype html><title>Database unavailable</title>"
            f"<h1>503</h1><p>{DB_DOWN_MESSAGE}</p>",
            status_code=503,
            headers={"Retry-After": "5"},
        )

    async def db_error(request: Request, exc: Exception) -> Response:
        if isinstance(exc, DBAPIError) and not exc.connection_invalidated:
            # A database error that is not a lost connection is a bug: let it be a 500.
            raise exc
        return await db_down(request, exc)

    refusals = RefusalAudit(cfg.audit_refusals_per_min)

    async def refused(request: Request, exc: Exception) -> Response:
        assert isinstance(exc, StarletteHTTPException)
        if exc.status_code in (401, 403, 413, 429):
            entry = refusals.entry(request, exc.status_code, str(exc.detail))
            if entry is not None:
                await run_in_threadpool(_write_audit, app, entry)
        return await http_exception_handler(request, exc)

    async def invalid_request(request: Request, exc: Exception) -> Response:
        assert isinstance(exc, RequestValidationError)
        return JSONResponse({"detail": safe_errors(exc.errors())}, status_code=422)

    app.add_exception_handler(OperationalError, db_down)
    app.add_exception_handler(PoolTimeoutError, db_down)
    app.add_exception_handler(DBAPIError, db_error)
    app.add_exception_handler(RequestValidationError, invalid_request)
    app.add_exception_handler(StarletteHTTPException, refused)
    _ = HTTPException  # FastAPI's own handler answers HTTPException


#: At most this many validation errors are listed in a 422 (the rest are counted).
MAX_ERRORS_SHOWN = 20


def safe_errors(errors: Any, limit: int = MAX_ERRORS_SHOWN) -> list[dict[str, Any]]:
    """Validation errors as a 422 lists them: where, what, which kind; never the input.

    FastAPI's own handler echoes each offending value back, and cannot: NaN
    and infinities are not JSON (a 500), a 10 MB value comes back as 10 MB,
    a deep one overflows the encoder. Here each error says where (its ``loc``,
    each part cut to 64 characters) and what is wrong, and only the first
    ``limit`` are listed.
    """
    out: list[dict[str, Any]] = []
    errors = list(errors)
    for err in errors[:limit]:
        loc = [p if isinstance(p, int) else str(p)[:64] for p in err.get("loc", ())]
        out.append({"loc": loc, "msg": str(err.get("msg", ""))[:300], "type": str(err.get("type"))})
    if len(errors) > limit:
        out.append({"loc": [], "msg": f"and {len(errors) - limit} more", "type": "more_errors"})
    return out


_SECURITY_HEADERS = [
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"DENY"),
    (b"referrer-policy", b"same-origin"),
    (b"cache-control", b"no-store"),
    # The dashboard loads its script and style from /static only: no inline code runs,
    # so markup injected into a page could not execute.
    (
        b"content-security-policy",
        b"default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
        b"connect-src 'self'; form-action 'self'; frame-ancestors 'none'; base-uri 'none'",
    ),
]

#: Paths anyone may post to without logging in: their bodies are small.
UNAUTHENTICATED_POSTS = frozenset({"/api/v1/auth/login", "/login"})


def _docs_csp(page: bytes) -> str:
    """The policy of the Swagger UI page: its CDN, and its one inline script by hash."""
    import base64
    import hashlib
    import re

    hashes = [
        "'sha256-" + base64.b64encode(hashlib.sha256(m).digest()).decode() + "'"
        for m in re.findall(rb"<script>(.*?)</script>", page, re.S)
    ]
    cdn = "https://cdn.jsdelivr.net"
    return (
        f"default-src 'none'; script-src {cdn} {' '.join(hashes)}; style-src {cdn}; "
        "img-src 'self' data: https://fastapi.tiangolo.com; connect-src 'self'; "
        "frame-ancestors 'none'; base-uri 'none'"
    )


async def _too_large(send: Any, limit: int) -> None:
    body = (
        f'{{"detail": "request body larger than {limit} bytes: refused before reading it"}}'
    ).encode()
    await send(
        {
            "type": "http.response.start",
            "status": 413,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


def _install_edge(app: FastAPI, cfg: ServerSettings) -> None:
    """The outermost layer (a plain ASGI wrapper: cheap): body limits and security headers.

    A request body larger than ``cfg.max_body_bytes`` (``cfg.max_login_body_bytes``
    on the login endpoints, which anyone may call) is refused with 413: at
    once when its ``Content-Length`` says so, else as soon as the bytes read
    pass the limit (a chunked body). Nothing larger is ever buffered or parsed.
    """
    inner = app.build_middleware_stack

    def build() -> Any:
        stack = inner()

        async def edge(scope: Any, receive: Any, send: Any) -> None:
            if scope["type"] != "http":
                await stack(scope, receive, send)
                return
            small = scope["method"] == "POST" and scope["path"] in UNAUTHENTICATED_POSTS
            limit = cfg.max_login_body_bytes if small else cfg.max_body_bytes

            async def send_with_headers(message: Any) -> None:
                if message["type"] == "http.response.start":
                    present = {k.lower() for k, _ in message.get("headers", [])}
                    extra = [(k, v) for k, v in _SECURITY_HEADERS if k not in present]
                    message["headers"] = [*message.get("headers", []), *extra]
                await send(message)

            for name, value in scope.get("headers", ()):
                if name == b"content-length" and (not value.isdigit() or int(value) > limit):
                    await _too_large(send_with_headers, limit)
                    return
            seen = 0

            async def counted() -> Any:
                nonlocal seen
                message = await receive()
                if message["type"] == "http.request":
                    seen += len(message.get("body", b""))
                    if seen > limit:
                        raise HTTPException(413, f"request body larger than {limit} bytes: refused")
                return message

            await stack(scope, counted, send_with_headers)

        return edge

    app.build_middleware_stack = build  # type: ignore[method-assign]
