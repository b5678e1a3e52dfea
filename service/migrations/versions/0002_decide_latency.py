"""The dashboard's needs: the last decide's latency on the checkpoint, and an index that groups a
policy's decisions by decide batch (the decisions of one decide share their ``created_at``).

Revision ID: 0002
Revises: 0001
Create Date: 2026-01-02
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("checkpoints") as batch:
        # seconds from the decide's start to its commit (train, decide, serialise); NULL for
        # checkpoints written before this revision
        batch.add_column(sa.Column("decide_seconds", sa.Float(), nullable=True))
    op.create_index("ix_decisions_policy_created", "decisions", ["policy_id", "created_at"])


def downgrade() -> None:
    op.drop_index("ix_decisions_policy_created", table_name="decisions")
    with op.batch_alter_table("checkpoints") as batch:
        batch.drop_column("decide_seconds")
