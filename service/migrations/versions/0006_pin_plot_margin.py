"""PLOT's default margin changed in round 11 of the study (docs/RESULTS.md): the plain margin on
the screen's probability became one on Laplace's rule of succession (``margin_laplace``). A
policy stores only the hyper-parameters its creator gave and is rebuilt from them with the
code's defaults, so without this its decisions would change mid-run. Every ``plot`` policy
that did not set ``margin_laplace`` keeps the margin it was created with: ``false``.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-15
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

PINNED = "margin_laplace"
_POLICIES = sa.table(
    "policies", sa.column("id", sa.Integer), sa.column("algorithm"), sa.column("params", sa.JSON)
)


def _rewrite(change: Callable[[dict[str, Any]], dict[str, Any] | None]) -> None:
    """Apply ``change(params) -> params or None`` (None: unchanged) to every plot policy."""
    bind = op.get_bind()
    rows = bind.execute(
        sa.select(_POLICIES.c.id, _POLICIES.c.params).where(_POLICIES.c.algorithm == "plot")
    ).all()
    for policy_id, params in rows:
        changed = change(dict(params or {}))
        if changed is not None:
            bind.execute(
                sa.update(_POLICIES).where(_POLICIES.c.id == policy_id).values(params=changed)
            )


def upgrade() -> None:
    _rewrite(lambda params: None if PINNED in params else {**params, PINNED: False})


def downgrade() -> None:
    # the code before this revision has no such parameter and decides with the plain margin;
    # a policy created with margin_laplace=true cannot be represented there and keeps the key
    # (that code refuses to load it, rather than decide otherwise)
    def unpin(params: dict[str, Any]) -> dict[str, Any] | None:
        if params.get(PINNED) is not False:
            return None
        return {k: v for k, v in params.items() if k != PINNED}

    _rewrite(unpin)
