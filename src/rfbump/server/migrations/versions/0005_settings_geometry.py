"""The zone's surveyed geometry in every stored settings document.

Desired and reported settings are JSON documents (``shadows.desired``,
``shadows.reported``); the settings now have seven more keys (the zone start
and RSU position, the marker: see :data:`rfbump.rsu.settings.GEOMETRY_DEFAULTS`).
A document stored before lacks them. Filling them in with their defaults
(nothing surveyed, no marker) makes every stored document the one the API
would store today: ``set_desired`` compares the stored document with the new
one to skip a change that changes nothing, and a document without the keys
would never compare equal, so an unchanged save would bump the version and
write an audit entry. The defaults mean what the old documents meant.

Downgrading removes the keys again, but refuses (naming the RSU) while any
document holds a surveyed position or a marker: the old schema cannot keep
them, and a downgrade must not lose an operator's survey silently.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-24
"""

from __future__ import annotations

from typing import Any

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None

#: The keys and their defaults, as this migration knows them (not imported: a
#: migration must keep meaning what it meant when it was written).
GEOMETRY_DEFAULTS: dict[str, Any] = {
    "zone_lat_deg": None,
    "zone_lon_deg": None,
    "rsu_lat_deg": None,
    "rsu_lon_deg": None,
    "marker_enabled": False,
    "marker_distance_m": None,
    "marker_rate_hz": 100.0,
}

_shadows = sa.table(
    "shadows",
    sa.column("rsu_id", sa.BigInteger()),
    sa.column("desired", sa.JSON()),
    sa.column("reported", sa.JSON()),
)


def _rewrite(change: Any) -> None:
    conn = op.get_bind()
    rows = conn.execute(sa.select(_shadows.c.rsu_id, _shadows.c.desired, _shadows.c.reported))
    for rsu_id, desired, reported in rows.fetchall():
        new_desired = change(rsu_id, "desired", desired)
        new_reported = None if reported is None else change(rsu_id, "reported", reported)
        if new_desired != desired or new_reported != reported:
            conn.execute(
                sa.update(_shadows)
                .where(_shadows.c.rsu_id == rsu_id)
                .values(desired=new_desired, reported=new_reported)
            )


def upgrade() -> None:
    _rewrite(lambda _id, _which, doc: {**GEOMETRY_DEFAULTS, **doc})


def _without_geometry(rsu_id: int, which: str, doc: dict[str, Any]) -> dict[str, Any]:
    kept = {k: doc[k] for k in GEOMETRY_DEFAULTS if k in doc and doc[k] != GEOMETRY_DEFAULTS[k]}
    if kept:
        raise RuntimeError(
            f"cannot downgrade below 0005: the {which} settings of RSU {rsu_id} hold a "
            f"survey or a marker ({', '.join(sorted(kept))}) that the old schema cannot keep; "
            "clear them first"
        )
    return {k: v for k, v in doc.items() if k not in GEOMETRY_DEFAULTS}


def downgrade() -> None:
    _rewrite(_without_geometry)
