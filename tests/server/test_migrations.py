"""The Alembic migrations build exactly the schema the models describe, and go back down."""

from __future__ import annotations

import json
from typing import Any

import pytest
from sqlalchemy import Engine, inspect, text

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


def _shadow_docs(engine: Engine) -> tuple[dict[str, Any], dict[str, Any] | None]:
    with engine.connect() as conn:
        row = conn.execute(text("SELECT desired, reported FROM shadows WHERE rsu_id = 7")).one()
    return tuple(v if v is None or isinstance(v, dict) else json.loads(v) for v in row)  # type: ignore[return-value]


def test_the_geometry_migration_completes_stored_settings_and_keeps_a_survey(db_url) -> None:
    """0005 gives documents stored before it the geometry keys at their defaults (so an
    unchanged save stays a no-op), and a downgrade refuses to drop a survey."""
    from rfbump.rsu.settings import GEOMETRY_DEFAULTS

    engine = make_engine(db_url)
    try:
        upgrade(engine)  # a PostgreSQL database comes migrated (from its template)
        _downgrade(engine, "0004")
        old = {"enabled": True, "zone_speed_kmh": 6.0, "zone_length_m": 20.0,
               "zone_offset_m": 80.0, "carriageway": 92, "timezone": "Africa/Lagos",
               "schedule": []}  # fmt: skip
        with engine.begin() as conn:
            conn.execute(
                text(
                    "INSERT INTO rsus (id, name, road, carriageway, timezone, permissions, "
                    "credential_hash, created_ms) VALUES (7, 'x', '', '', 'Africa/Lagos', '{}', "
                    "'h', 0)"
                )
            )
            conn.execute(
                text(
                    "INSERT INTO shadows (rsu_id, desired, desired_version, desired_ms, "
                    "desired_by, reported, reported_version) VALUES (7, :d, 3, 0, 'op', :r, 3)"
                ),
                {"d": json.dumps(old), "r": json.dumps(old)},
            )
        upgrade(engine)
        desired, reported = _shadow_docs(engine)
        assert desired == reported == {**old, **GEOMETRY_DEFAULTS}
        # what the API stores for the same settings today is that document, key for key
        from rfbump.server.schemas import SettingsIn

        assert SettingsIn.model_validate(old).model_dump() == desired
        # a surveyed zone cannot be downgraded away
        surveyed = {**desired, "zone_lat_deg": 6.6546686, "zone_lon_deg": 3.4043228}
        with engine.begin() as conn:
            conn.execute(
                text("UPDATE shadows SET desired = :d WHERE rsu_id = 7"),
                {"d": json.dumps(surveyed)},
            )
        with pytest.raises(RuntimeError, match="RSU 7 hold a survey"):
            _downgrade(engine, "0004")
        assert _shadow_docs(engine)[0] == surveyed  # nothing lost, nothing half done
        with engine.begin() as conn:
            conn.execute(
                text("UPDATE shadows SET desired = :d WHERE rsu_id = 7"),
                {"d": json.dumps(desired)},
            )
        _downgrade(engine, "0004")
        assert _shadow_docs(engine) == (old, old)
    finally:
        engine.dispose()
