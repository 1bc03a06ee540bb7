"""Login throttling per account, per address and per known device, with backoff.

One row per throttle key (``user:<name>``, ``addr:<address>``,
``device:<nonce>``): consecutive failures and the time of the last one. A
login reserves its attempt here (locked row, committed) before the password
is checked, so simultaneous attempts cannot all pass the limit.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-24
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "login_throttle",
        sa.Column("key", sa.String(100), primary_key=True),
        sa.Column("failures", sa.Integer(), nullable=False),
        sa.Column("last_ms", sa.BigInteger(), nullable=False),
    )
    op.create_index("ix_login_throttle_last", "login_throttle", ["last_ms"])


def downgrade() -> None:
    op.drop_index("ix_login_throttle_last", "login_throttle")
    op.drop_table("login_throttle")
