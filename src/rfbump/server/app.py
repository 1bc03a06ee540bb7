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
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import Depends, FastAPI, Request, Response
from fastapi.exceptions import HTTPException
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse
from sqlalchemy import text
from sqlalchemy.exc import DBAPIError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeoutError

from rfbump.server import alarms, services
from rfbump.server.config import ServerSettings, load_settings
from rfbump.server.db import make_engine, make_sessionmaker, upgrade
from rfbump.server.deps import AnyUser, Cfg, get_any_user
from rfbump.server.devicesync import DeviceSyncBatcher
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

    _install_error_handlers(app)
    _install_security_headers(app)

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
        return get_swagger_ui_html(openapi_url="/openapi.json", title="rfbump API")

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


def _install_error_handlers(app: FastAPI) -> None:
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

    app.add_exception_handler(OperationalError, db_down)
    app.add_exception_handler(PoolTimeoutError, db_down)
    app.add_exception_handler(DBAPIError, db_error)
    _ = HTTPException  # FastAPI's own handler answers HTTPException


_SECURITY_HEADERS = [
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"DENY"),
    (b"referrer-policy", b"same-origin"),
    (b"cache-control", b"no-store"),
]


def _install_security_headers(app: FastAPI) -> None:
    """Add the security headers to every response (a plain ASGI wrapper: cheap)."""
    inner = app.build_middleware_stack

    def build() -> Any:
        stack = inner()

        async def with_headers(scope: Any, receive: Any, send: Any) -> None:
            if scope["type"] != "http":
                await stack(scope, receive, send)
                return

            async def send_with_headers(message: Any) -> None:
                if message["type"] == "http.response.start":
                    present = {k.lower() for k, _ in message.get("headers", [])}
                    extra = [(k, v) for k, v in _SECURITY_HEADERS if k not in present]
                    message["headers"] = [*message.get("headers", []), *extra]
                await send(message)

            await stack(scope, receive, send_with_headers)

        return with_headers

    app.build_middleware_stack = build  # type: ignore[method-assign]
