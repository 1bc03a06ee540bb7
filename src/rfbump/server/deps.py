"""FastAPI dependencies: database session, settings, the authenticated principal."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from rfbump.server import services
from rfbump.server.config import ServerSettings
from rfbump.server.services import ROLE_RANK, Principal

SESSION_COOKIE = "rfbump_session"

bearer = HTTPBearer(auto_error=False, description="a user token or an RSU device credential")


def get_db(request: Request) -> Iterator[Session]:
    """One database session per request (rolled back if the handler fails)."""
    db: Session = request.app.state.sessionmaker()
    try:
        yield db
    finally:
        db.close()


def get_settings(request: Request) -> ServerSettings:
    """The server's settings."""
    cfg: ServerSettings = request.app.state.settings
    return cfg


Db = Annotated[Session, Depends(get_db)]
Cfg = Annotated[ServerSettings, Depends(get_settings)]


def _unauthorized(message: str = "authentication required") -> HTTPException:
    return HTTPException(
        status_code=status.HTTP_401_UNAUTHORIZED,
        detail=message,
        headers={"WWW-Authenticate": "Bearer"},
    )


def get_principal(
    request: Request,
    db: Db,
    creds: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
) -> Principal:
    """The user (bearer token) or RSU (device credential) making an API request.

    Its name is noted on the request (``request.state.actor``) for the audit
    entry of a refusal.
    """
    if creds is None or not creds.credentials:
        raise _unauthorized()
    token = creds.credentials
    if token.startswith("rsu-"):
        principal = services.principal_from_device(db, token)
    else:
        principal = services.principal_from_token(db, token, "bearer")
    if principal is None:
        raise _unauthorized("invalid or expired credentials")
    request.state.actor = principal.actor
    return principal


def get_any_user(request: Request, db: Db) -> Principal:
    """A user by bearer token or by dashboard session cookie (for read-only pages)."""
    auth = request.headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        p = services.principal_from_token(db, auth[7:].strip(), "bearer")
        if p is not None:
            return p
    cookie = request.cookies.get(SESSION_COOKIE)
    if cookie:
        p = services.principal_from_token(db, cookie, "session")
        if p is not None:
            return p
    raise _unauthorized()


def require_role(role: str) -> Callable[[Principal], Principal]:
    """Dependency: a user whose role is at least ``role``."""

    def check(principal: Annotated[Principal, Depends(get_principal)]) -> Principal:
        if principal.kind != "user":
            raise HTTPException(status.HTTP_403_FORBIDDEN, "RSU devices may not use this endpoint")
        if ROLE_RANK[principal.role or "viewer"] < ROLE_RANK[role]:
            raise HTTPException(status.HTTP_403_FORBIDDEN, f"this needs the {role} role")
        return principal

    return check


def require_device(principal: Annotated[Principal, Depends(get_principal)]) -> Principal:
    """Dependency: an RSU device credential."""
    if principal.kind != "device":
        raise HTTPException(status.HTTP_403_FORBIDDEN, "this endpoint is for RSU devices")
    return principal


Viewer = Annotated[Principal, Depends(require_role("viewer"))]
Operator = Annotated[Principal, Depends(require_role("operator"))]
Admin = Annotated[Principal, Depends(require_role("admin"))]
Device = Annotated[Principal, Depends(require_device)]
AnyUser = Annotated[Principal, Depends(get_any_user)]
