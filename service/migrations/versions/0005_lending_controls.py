"""The lending controls: a policy's hard rules, exploration budget and mode (live or shadow);
each decision's failing rule, its reasons and, in shadow mode, what the policy would have done.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-14
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("policies") as batch:
        batch.add_column(sa.Column("rules", sa.JSON(), nullable=False, server_default="[]"))
        batch.add_column(sa.Column("exploration_budget", sa.JSON(), nullable=True))
        batch.add_column(sa.Column("mode", sa.String(16), nullable=False, server_default="live"))
    with op.batch_alter_table("decisions") as batch:
        batch.add_column(sa.Column("rule", sa.String(128), nullable=True))
        batch.add_column(sa.Column("reasons", sa.JSON(), nullable=True))
        batch.add_column(sa.Column("policy_accept", sa.Boolean(), nullable=True))


def downgrade() -> None:
    # Plain DROP COLUMN (SQLite >= 3.35 has it): batch mode would rebuild 'policies', which the
    # other tables reference, and SQLite refuses that with foreign keys on.
    for column in ("policy_accept", "reasons", "rule"):
        op.drop_column("decisions", column)
    for column in ("mode", "exploration_budget", "rules"):
        op.drop_column("policies", column)
