"""Indexes for pruning: login attempts by time, tokens by expiry.

The login rate limit only needs the attempts of its window; older ones are
deleted (past ``RFBUMP_LOGIN_RETENTION_S``) and expired tokens with them, at
each login. These indexes keep those deletes from scanning the tables.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-13
"""

from __future__ import annotations

from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_index("ix_login_attempts_at", "login_attempts", ["at_ms"])
    op.create_index("ix_auth_tokens_expires", "auth_tokens", ["expires_ms"])


def downgrade() -> None:
    op.drop_index("ix_auth_tokens_expires", "auth_tokens")
    op.drop_index("ix_login_attempts_at", "login_attempts")
