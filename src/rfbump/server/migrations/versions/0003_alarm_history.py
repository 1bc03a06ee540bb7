"""Alarm history: the alarms recorded as open, and every raise and clear event.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-13
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None

_BIGID = sa.BigInteger().with_variant(sa.Integer(), "sqlite")


def upgrade() -> None:
    op.create_table(
        "alarms_open",
        sa.Column(
            "rsu_id", sa.BigInteger(), sa.ForeignKey("rsus.id", ondelete="CASCADE"),
            primary_key=True,
        ),
        sa.Column("kind", sa.String(32), primary_key=True),
        sa.Column("raised_ms", sa.BigInteger(), nullable=False),
        sa.Column("message", sa.String(200), nullable=False),
    )  # fmt: skip
    op.create_table(
        "alarm_events",
        sa.Column("id", _BIGID, primary_key=True),
        sa.Column(
            "rsu_id", sa.BigInteger(), sa.ForeignKey("rsus.id", ondelete="CASCADE"),
            nullable=False,
        ),
        sa.Column("kind", sa.String(32), nullable=False),
        sa.Column("event", sa.String(8), nullable=False),
        sa.Column("at_ms", sa.BigInteger(), nullable=False),
        sa.Column("since_ms", sa.BigInteger(), nullable=True),
        sa.Column("message", sa.String(200), nullable=False),
    )  # fmt: skip
    op.create_index("ix_alarm_events_rsu_at", "alarm_events", ["rsu_id", "at_ms"])
    op.create_index("ix_alarm_events_at", "alarm_events", ["at_ms"])


def downgrade() -> None:
    op.drop_index("ix_alarm_events_at", "alarm_events")
    op.drop_index("ix_alarm_events_rsu_at", "alarm_events")
    op.drop_table("alarm_events")
    op.drop_table("alarms_open")
