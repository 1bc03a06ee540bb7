"""``rfbump user``: the management server's accounts, straight in its database.

For whoever runs the server: create the first admin of a production server
(which starts with no account unless ``RFBUMP_ADMIN_PASSWORD`` is set), the
operators and viewers, and disable, re-enable, demote, reset or delete them,
with the server running or not. The database is ``--database-url`` or
``RFBUMP_DATABASE_URL``, as for ``rfbump serve``; every change is in the audit
log with the actor ``cli:<login name of the shell user>``. Admins can do the
same over the API (``/api/v1/users``) and on the dashboard's Users page.
"""

from __future__ import annotations

import json
import pathlib
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Annotated, Any

import typer

from rfbump.errors import ConfigError, ParameterError, ServerError

user_app = typer.Typer(
    rich_markup_mode=None,
    help="Accounts of the management server (viewer, operator, admin).",
    no_args_is_help=True,
)

DbOpt = Annotated[
    str | None,
    typer.Option(
        "--database-url",
        help="The server's database (default: RFBUMP_DATABASE_URL, else sqlite:///rfbump-server.db).",
    ),
]
NameArg = Annotated[str, typer.Argument(metavar="NAME", help="The account's user name.")]
PasswordFileOpt = Annotated[
    pathlib.Path | None,
    typer.Option(
        "--password-file",
        help="Read the password from this file's first line (- for standard input); "
        "default: ask twice on the terminal.",
    ),
]
ROLES = ("viewer", "operator", "admin")


def register(app: typer.Typer) -> None:
    """Add the ``user`` command group."""
    app.add_typer(user_app, name="user")


def _actor() -> str:
    import getpass

    try:
        return f"cli:{getpass.getuser()}"[:80]
    except (KeyError, OSError):  # no name for this uid (a container)
        return "cli"


@contextmanager
def _db(database_url: str | None) -> Iterator[tuple[Any, Any]]:
    """A session on the server's database (migrated to the newest schema) and its settings."""
    from rfbump.server.config import load_settings
    from rfbump.server.db import make_engine, make_sessionmaker, upgrade

    cfg = load_settings(database_url=database_url)
    engine = make_engine(cfg.database_url)
    try:
        upgrade(engine)
        with make_sessionmaker(engine)() as db:
            yield db, cfg
    finally:
        engine.dispose()


def _run(database_url: str | None, change: Callable[[Any, Any], str]) -> None:
    """Apply one account change in one transaction; its refusal is one line, exit 2."""
    from sqlalchemy.exc import DBAPIError

    from rfbump.server.services import AccountError

    try:
        with _db(database_url) as (db, cfg):
            try:
                message = change(db, cfg)
            except AccountError as exc:
                db.rollback()
                raise ServerError(str(exc)) from None
            db.commit()
    except DBAPIError as exc:
        raise ServerError(f"database: {str(exc.orig).strip().splitlines()[0]}") from None
    typer.echo(message)


def _password(password_file: pathlib.Path | None) -> str:
    if password_file is None:
        if not sys.stdin.isatty():
            raise ParameterError("--password-file", "not given", "a file, or - for stdin")
        first = typer.prompt("password", hide_input=True)
        if typer.prompt("again", hide_input=True) != first:
            raise ParameterError("password", "<not shown>", "the same twice")
        text = first
    elif str(password_file) == "-":
        text = sys.stdin.readline().rstrip("\r\n")
    else:
        try:
            with open(password_file, encoding="utf-8") as fh:
                text = fh.readline().rstrip("\r\n")
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"cannot read the password: {exc}", file=str(password_file)) from None
    from pydantic import ValidationError

    from rfbump.server.schemas import PasswordSet

    try:
        return PasswordSet(password=text).password
    except ValidationError as exc:
        raise ServerError(f"password refused: {exc.errors()[0]['msg']}") from None


def _role(role: str) -> str:
    if role not in ROLES:
        raise ParameterError("--role", role, " | ".join(ROLES))
    return role


@user_app.command("add")
def add(
    name: NameArg,
    role: Annotated[str, typer.Option("--role", help="viewer, operator or admin.")],
    password_file: PasswordFileOpt = None,
    database_url: DbOpt = None,
) -> None:
    """Create an account."""
    from pydantic import ValidationError

    from rfbump.server import services
    from rfbump.server.schemas import UserCreate

    password = _password(password_file)
    try:
        body = UserCreate(username=name, password=password, role=_role(role))  # type: ignore[arg-type]
    except ValidationError as exc:
        raise ParameterError("NAME", name, "letters, digits and . _ @ - (at most 64)") from exc

    def change(db: Any, cfg: Any) -> str:
        from sqlalchemy import select

        from rfbump.server.models import User

        if db.scalar(select(User.id).where(User.username == body.username)) is not None:
            raise services.AccountError(f"user {body.username!r} exists")
        services.create_user(db, body.username, password, body.role, _actor(), cfg.argon2_cost)
        return f"created {body.role} {body.username!r}"

    _run(database_url, change)


@user_app.command("list")
def list_users(
    database_url: DbOpt = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """List the accounts."""
    from sqlalchemy import select

    from rfbump.server.models import User

    with _db(database_url) as (db, _cfg):
        rows = [
            {"id": u.id, "username": u.username, "role": u.role, "disabled": u.disabled}
            for u in db.scalars(select(User).order_by(User.id))
        ]
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    for r in rows:
        state = "disabled" if r["disabled"] else "enabled"
        typer.echo(f"{r['id']:>4}  {r['username']:<24} {r['role']:<9} {state}")


def _update(database_url: str | None, name: str, **change: Any) -> None:
    from rfbump.server import services

    def apply(db: Any, _cfg: Any) -> str:
        user = services.user_by_name(db, name)
        services.update_user(db, user, _actor(), **change)
        return f"{user.username!r}: {user.role}, {'disabled' if user.disabled else 'enabled'}"

    _run(database_url, apply)


@user_app.command("set-role")
def set_role(
    name: NameArg,
    role: Annotated[str, typer.Argument(metavar="ROLE", help="viewer, operator or admin.")],
    database_url: DbOpt = None,
) -> None:
    """Change an account's role (its sessions end; the last enabled admin stays one)."""
    _update(database_url, name, role=_role(role))


@user_app.command("disable")
def disable(name: NameArg, database_url: DbOpt = None) -> None:
    """Stop an account from logging in (its sessions end; not the last enabled admin)."""
    _update(database_url, name, disabled=True)


@user_app.command("enable")
def enable(name: NameArg, database_url: DbOpt = None) -> None:
    """Let a disabled account log in again."""
    _update(database_url, name, disabled=False)


@user_app.command("reset-password")
def reset_password(
    name: NameArg, password_file: PasswordFileOpt = None, database_url: DbOpt = None
) -> None:
    """Give an account a new password (its sessions end)."""
    from rfbump.server import services

    password = _password(password_file)

    def apply(db: Any, cfg: Any) -> str:
        user = services.user_by_name(db, name)
        services.set_password(db, user, password, _actor(), cfg.argon2_cost)
        return f"new password set for {user.username!r}"

    _run(database_url, apply)


@user_app.command("delete")
def delete(name: NameArg, database_url: DbOpt = None) -> None:
    """Delete an account (its audit entries stay; not the last enabled admin)."""
    from rfbump.server import services

    def apply(db: Any, _cfg: Any) -> str:
        user = services.user_by_name(db, name)
        services.delete_user(db, user, _actor())
        return f"deleted {name!r}"

    _run(database_url, apply)
