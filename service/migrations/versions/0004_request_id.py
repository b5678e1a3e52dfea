"""The client's idempotency key of a decide (``request_id``), stored with its decisions: the same
key again returns them instead of deciding anew.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-14
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("decisions") as batch:
        batch.add_column(sa.Column("request_id", sa.String(128), nullable=True))
    op.create_index("ix_decisions_policy_request", "decisions", ["policy_id", "request_id"])


def downgrade() -> None:
    op.drop_index("ix_decisions_policy_request", table_name="decisions")
    op.drop_column("decisions", "request_id")  # not batch: see 0005's downgrade
