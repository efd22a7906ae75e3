"""rule firings: one row per episode (rule ids JSON, counts/strengths binary) instead of one row per rule

Revision ID: 0002_episode_rules
Revises: 0001_initial
"""

import json
from itertools import groupby

import numpy as np
import sqlalchemy as sa
from alembic import op

revision = "0002_episode_rules"
down_revision = "0001_initial"
branch_labels = None
depends_on = None

_KEY = ("run_id", "mode", "agent", "episode")


def upgrade() -> None:
    op.create_table(
        "episode_rules",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("run_id", sa.Integer(), nullable=False),
        sa.Column("mode", sa.String(length=20), nullable=False),
        sa.Column("agent", sa.String(length=100), nullable=False),
        sa.Column("episode", sa.Integer(), nullable=False),
        sa.Column("rules", sa.JSON(), nullable=False),
        sa.Column("n_fired", sa.LargeBinary(), nullable=False),
        sa.Column("strength_sum", sa.LargeBinary(), nullable=False),
        sa.ForeignKeyConstraint(["run_id"], ["runs.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("run_id", "mode", "agent", "episode"),
    )
    conn = op.get_bind()
    old = conn.execute(
        sa.text(
            "SELECT run_id, mode, agent, episode, rule, n_fired, strength_sum FROM rule_firings "
            "ORDER BY run_id, mode, agent, episode, id"
        )
    )
    insert = sa.text(
        "INSERT INTO episode_rules (run_id, mode, agent, episode, rules, n_fired, strength_sum) "
        "VALUES (:run_id, :mode, :agent, :episode, :rules, :n_fired, :strength_sum)"
    )
    batch = []
    for key, rows in groupby(old, key=lambda r: tuple(r[:4])):
        rows = list(rows)
        batch.append(
            dict(zip(_KEY, key, strict=True))
            | {
                "rules": json.dumps([r[4] for r in rows]),
                "n_fired": np.asarray([r[5] for r in rows], dtype="<i4").tobytes(),
                "strength_sum": np.asarray([r[6] for r in rows], dtype="<f8").tobytes(),
            }
        )
        if len(batch) >= 5000:
            conn.execute(insert, batch)
            batch = []
    if batch:
        conn.execute(insert, batch)
    with op.batch_alter_table("rule_firings", schema=None) as batch_op:
        batch_op.drop_index("ix_rules_run")
    op.drop_table("rule_firings")


def downgrade() -> None:
    op.create_table(
        "rule_firings",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("run_id", sa.Integer(), nullable=False),
        sa.Column("mode", sa.String(length=20), nullable=False),
        sa.Column("agent", sa.String(length=100), nullable=False),
        sa.Column("episode", sa.Integer(), nullable=False),
        sa.Column("rule", sa.String(length=100), nullable=False),
        sa.Column("n_fired", sa.Integer(), nullable=False),
        sa.Column("strength_sum", sa.Float(), nullable=False),
        sa.ForeignKeyConstraint(["run_id"], ["runs.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id"),
    )
    with op.batch_alter_table("rule_firings", schema=None) as batch_op:
        batch_op.create_index("ix_rules_run", ["run_id", "agent", "episode"], unique=False)
    conn = op.get_bind()
    rows = []
    for r in conn.execute(
        sa.text("SELECT run_id, mode, agent, episode, rules, n_fired, strength_sum FROM episode_rules ORDER BY id")
    ):
        rules = json.loads(r[4]) if isinstance(r[4], str) else r[4]
        counts = np.frombuffer(r[5], dtype="<i4").tolist()
        sums = np.frombuffer(r[6], dtype="<f8").tolist()
        rows += [dict(zip(_KEY, r[:4], strict=True)) | {"rule": str(a), "n": b, "s": c}
                 for a, b, c in zip(rules, counts, sums, strict=True)]  # fmt: skip
    if rows:
        conn.execute(
            sa.text(
                "INSERT INTO rule_firings (run_id, mode, agent, episode, rule, n_fired, strength_sum) "
                "VALUES (:run_id, :mode, :agent, :episode, :rule, :n, :s)"
            ),
            rows,
        )
    op.drop_table("episode_rules")
