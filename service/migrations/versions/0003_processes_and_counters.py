"""Several server processes on one database: a checkpoint revision (a process whose model is
older catches up before it trains) and per-policy counters kept by the writing transactions
(constant-time stats), filled here from the rows already stored.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-14
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

COUNTERS = (
    "decisions",
    "accepted",
    "exploratory",
    "pending",
    "expired",
    "outcomes",
    "repaid",
    "history",
    "history_repaid",
)


def _count(table: str, condition: str) -> str:
    return f"(SELECT COUNT(*) FROM {table} t WHERE t.policy_id = p.id AND {condition})"


def upgrade() -> None:
    with op.batch_alter_table("checkpoints") as batch:
        batch.add_column(sa.Column("revision", sa.Integer(), nullable=False, server_default="0"))
    op.create_table(
        "policy_counters",
        sa.Column("policy_id", sa.Integer(), sa.ForeignKey("policies.id"), primary_key=True),
        *(sa.Column(name, sa.Integer(), nullable=False) for name in COUNTERS),
    )
    # The values the aggregate queries of revision 0002's stats gave, one row per policy.
    # Checkpoints of 0002 get revision 1 (they exist: a process must not take them as none).
    decision = "t.state <> 'history'"
    client = "t.source <> 'history'"
    op.execute(
        f"""
        INSERT INTO policy_counters (policy_id, {", ".join(COUNTERS)})
        SELECT p.id,
            {_count("decisions", decision)},
            {_count("decisions", decision + " AND t.accept")},
            {_count("decisions", decision + " AND t.exploratory")},
            {_count("decisions", "t.state = 'pending'")},
            {_count("decisions", "t.state = 'expired'")},
            {_count("outcomes", client)},
            {_count("outcomes", client + " AND t.repaid")},
            {_count("outcomes", "t.source = 'history'")},
            {_count("outcomes", "t.source = 'history' AND t.repaid")}
        FROM policies p
        """
    )
    op.execute("UPDATE checkpoints SET revision = 1")


def downgrade() -> None:
    op.drop_table("policy_counters")
    with op.batch_alter_table("checkpoints") as batch:
        batch.drop_column("revision")
