"""``rfbump serve``: run the road authority's management server."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    """Add the ``serve`` command."""

    @app.command("serve")
    def serve(
        host: str = typer.Option("127.0.0.1", help="Address to listen on."),
        port: int = typer.Option(8000, min=1, max=65535, help="TCP port."),
        database_url: str = typer.Option(
            None,
            "--database-url",
            help="SQLAlchemy URL (default: RFBUMP_DATABASE_URL, else sqlite:///rfbump-server.db; "
            "PostgreSQL: postgresql+psycopg://user:pass@host/db).",
        ),
        workers: int = typer.Option(1, min=1, max=64, help="Worker processes (stateless)."),
        log_level: str = typer.Option("info", help="uvicorn log level."),
        migrate_only: bool = typer.Option(
            False, "--migrate-only", help="Apply the database migrations and exit."
        ),
    ) -> None:
        """Serve the API (/api/v1, OpenAPI at /openapi.json and /docs) and the dashboard.

        Settings come from the environment (RFBUMP_MODE, RFBUMP_SECRET_KEY,
        RFBUMP_ADMIN_PASSWORD, ...); outside development mode the built-in secret
        is refused. In development mode a first start creates an 'admin'
        account and prints its password once.
        """
        import os

        import uvicorn

        from rfbump.server.config import load_settings

        # Validate now so bad settings fail as one line before any socket opens.
        cfg = load_settings(database_url=database_url)
        if database_url:
            os.environ["RFBUMP_DATABASE_URL"] = database_url
        if migrate_only:
            from rfbump.server.db import make_engine, upgrade

            engine = make_engine(cfg.database_url)
            try:
                upgrade(engine)
            finally:
                engine.dispose()
            typer.echo(f"rfbump serve: database at the newest schema ({_redact(cfg.database_url)})")
            return
        if workers > 1 and cfg.is_sqlite:
            typer.echo(
                "rfbump serve: several workers share one SQLite file; use PostgreSQL for load",
                err=True,
            )
        typer.echo(f"rfbump serve: http://{host}:{port}/  (database: {_redact(cfg.database_url)})")
        uvicorn.run(
            "rfbump.server.app:create_app",
            factory=True,
            host=host,
            port=port,
            workers=workers,
            log_level=log_level,
            proxy_headers=False,
        )


def _redact(url: str) -> str:
    """Hide a password in a database URL."""
    from rfbump.server.services import redact_url

    return redact_url(url)
