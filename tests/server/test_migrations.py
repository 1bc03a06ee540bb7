"""The Alembic migrations build exactly the schema the models describe, and go back down."""

from __future__ import annotations

from sqlalchemy import Engine, inspect

from rfbump.server.db import MIGRATIONS_DIR, make_engine, upgrade
from rfbump.server.models import Base


def _downgrade(engine: Engine, revision: str) -> None:
    from alembic import command
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.downgrade(cfg, revision)


def _login_indexes(engine: Engine) -> set[str]:
    return {str(ix["name"]) for ix in inspect(engine).get_indexes("login_attempts")}


def test_migrations_match_the_models_and_downgrade(db_url) -> None:
    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext

    engine = make_engine(db_url)
    try:
        upgrade(engine)
        with engine.connect() as conn:
            diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
        assert diff == []
        assert "ix_login_attempts_at" in _login_indexes(engine)
        _downgrade(engine, "0001")
        assert "ix_login_attempts_at" not in _login_indexes(engine)
        upgrade(engine)
        assert "ix_login_attempts_at" in _login_indexes(engine)
    finally:
        engine.dispose()
