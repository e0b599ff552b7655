"""Initial schema: buses, clips, verdicts, augmented sets, training runs, model versions,
aliases and the append-only promotion log (with triggers that refuse UPDATE and DELETE)

Revision ID: 0001
Revises:
Create Date: 2026-12-13 00:30:53.388336
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

# The promotion log is history: refuse UPDATE and DELETE in the database itself, so that no
# code path (nor a hand-typed SQL session) can rewrite who promoted what when.
_PG_FUNCTION = """
CREATE FUNCTION dtccl_append_only() RETURNS trigger AS $$
BEGIN
    RAISE EXCEPTION '% is append-only: % refused', TG_TABLE_NAME, TG_OP;
END;
$$ LANGUAGE plpgsql
"""


def _append_only(table: str) -> None:
    dialect = op.get_bind().dialect.name
    if dialect == "postgresql":
        op.execute(_PG_FUNCTION)
        op.execute(
            f"CREATE TRIGGER {table}_append_only BEFORE UPDATE OR DELETE ON {table} "
            "FOR EACH ROW EXECUTE FUNCTION dtccl_append_only()"
        )
    elif dialect == "sqlite":
        for event in ("UPDATE", "DELETE"):
            op.execute(
                f"CREATE TRIGGER {table}_no_{event.lower()} BEFORE {event} ON {table} "
                f"BEGIN SELECT RAISE(ABORT, '{table} is append-only: {event} refused'); END"
            )


def _drop_append_only(table: str) -> None:
    dialect = op.get_bind().dialect.name
    if dialect == "postgresql":
        op.execute(f"DROP TRIGGER IF EXISTS {table}_append_only ON {table}")
        op.execute("DROP FUNCTION IF EXISTS dtccl_append_only()")
    elif dialect == "sqlite":
        for event in ("update", "delete"):
            op.execute(f"DROP TRIGGER IF EXISTS {table}_no_{event}")


revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "augmented_sets",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("object_sha256", sa.String(length=64), nullable=False),
        sa.Column("config", sa.JSON(), nullable=False),
        sa.Column("counts", sa.JSON(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_augmented_sets")),
    )
    op.create_table(
        "buses",
        sa.Column("id", sa.String(length=128), nullable=False),
        sa.Column("token_sha256", sa.String(length=64), nullable=False),
        sa.Column("description", sa.String(length=200), nullable=False),
        sa.Column("disabled", sa.Boolean(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("running_version", sa.String(length=100), nullable=True),
        sa.Column("last_seen_at", sa.DateTime(timezone=True), nullable=True),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_buses")),
    )
    op.create_table(
        "model_versions",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("model_name", sa.String(length=100), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("parent_id", sa.Integer(), nullable=True),
        sa.Column("artifact_sha256", sa.String(length=64), nullable=False),
        sa.Column("config", sa.JSON(), nullable=False),
        sa.Column("metrics", sa.JSON(), nullable=False),
        sa.Column("description", sa.Text(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["parent_id"],
            ["model_versions.id"],
            name=op.f("fk_model_versions_parent_id_model_versions"),
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_model_versions")),
        sa.UniqueConstraint("model_name", "version", name="uq_model_versions_name"),
    )
    op.create_table(
        "aliases",
        sa.Column("model_name", sa.String(length=100), nullable=False),
        sa.Column("alias", sa.String(length=50), nullable=False),
        sa.Column("version_id", sa.Integer(), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["version_id"], ["model_versions.id"], name=op.f("fk_aliases_version_id_model_versions")
        ),
        sa.PrimaryKeyConstraint("model_name", "alias", name=op.f("pk_aliases")),
    )
    op.create_table(
        "clips",
        sa.Column("id", sa.String(length=200), nullable=False),
        sa.Column("sha256", sa.String(length=64), nullable=False),
        sa.Column("size_bytes", sa.BigInteger(), nullable=False),
        sa.Column("bus_id", sa.String(length=128), nullable=False),
        sa.Column("received_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("route", sa.String(length=200), nullable=False),
        sa.Column("network", sa.String(length=200), nullable=False),
        sa.Column("place", sa.String(length=200), nullable=False),
        sa.Column("scenario_kind", sa.String(length=100), nullable=False),
        sa.Column("scenario_id", sa.String(length=200), nullable=False),
        sa.Column("policy_version", sa.String(length=100), nullable=False),
        sa.Column("trigger_reason", sa.String(length=200), nullable=False),
        sa.Column("takeover_frame", sa.Integer(), nullable=False),
        sa.Column("takeover_time_ns", sa.BigInteger(), nullable=False),
        sa.Column("start_time_ns", sa.BigInteger(), nullable=False),
        sa.Column("frames", sa.Integer(), nullable=False),
        sa.Column("format_version", sa.String(length=50), nullable=False),
        sa.Column("software_version", sa.String(length=100), nullable=False),
        sa.Column("enqueued_at", sa.DateTime(timezone=True), nullable=True),
        sa.ForeignKeyConstraint(["bus_id"], ["buses.id"], name=op.f("fk_clips_bus_id_buses")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_clips")),
        sa.UniqueConstraint("sha256", name=op.f("uq_clips_sha256")),
    )
    op.create_index(op.f("ix_clips_bus_id"), "clips", ["bus_id"], unique=False)
    op.create_index(op.f("ix_clips_received_at"), "clips", ["received_at"], unique=False)
    op.create_table(
        "promotion_log",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("model_name", sa.String(length=100), nullable=False),
        sa.Column("alias", sa.String(length=50), nullable=False),
        sa.Column("from_version_id", sa.Integer(), nullable=True),
        sa.Column("to_version_id", sa.Integer(), nullable=True),
        sa.Column("actor", sa.String(length=100), nullable=False),
        sa.Column("reason", sa.Text(), nullable=False),
        sa.Column("decision", sa.JSON(), nullable=False),
        sa.ForeignKeyConstraint(
            ["from_version_id"],
            ["model_versions.id"],
            name=op.f("fk_promotion_log_from_version_id_model_versions"),
        ),
        sa.ForeignKeyConstraint(
            ["to_version_id"],
            ["model_versions.id"],
            name=op.f("fk_promotion_log_to_version_id_model_versions"),
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_promotion_log")),
    )
    op.create_index(op.f("ix_promotion_log_at"), "promotion_log", ["at"], unique=False)
    op.create_table(
        "training_runs",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("model_name", sa.String(length=100), nullable=False),
        sa.Column("method", sa.String(length=50), nullable=False),
        sa.Column("status", sa.String(length=20), nullable=False),
        sa.Column("parent_version_id", sa.Integer(), nullable=True),
        sa.Column("augmented_set_id", sa.Integer(), nullable=True),
        sa.Column("output_version_id", sa.Integer(), nullable=True),
        sa.Column("config", sa.JSON(), nullable=False),
        sa.Column("metrics", sa.JSON(), nullable=False),
        sa.Column("error", sa.Text(), nullable=False),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("finished_at", sa.DateTime(timezone=True), nullable=True),
        sa.CheckConstraint(
            "status IN ('running', 'succeeded', 'failed')",
            name=op.f("ck_training_runs_status_value"),
        ),
        sa.ForeignKeyConstraint(
            ["augmented_set_id"],
            ["augmented_sets.id"],
            name=op.f("fk_training_runs_augmented_set_id_augmented_sets"),
        ),
        sa.ForeignKeyConstraint(
            ["output_version_id"],
            ["model_versions.id"],
            name=op.f("fk_training_runs_output_version_id_model_versions"),
        ),
        sa.ForeignKeyConstraint(
            ["parent_version_id"],
            ["model_versions.id"],
            name=op.f("fk_training_runs_parent_version_id_model_versions"),
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_training_runs")),
        sa.UniqueConstraint("output_version_id", name=op.f("uq_training_runs_output_version_id")),
    )
    op.create_index(
        op.f("ix_training_runs_model_name"), "training_runs", ["model_name"], unique=False
    )
    op.create_table(
        "augmented_set_clips",
        sa.Column("set_id", sa.Integer(), nullable=False),
        sa.Column("clip_id", sa.String(length=200), nullable=False),
        sa.ForeignKeyConstraint(
            ["clip_id"], ["clips.id"], name=op.f("fk_augmented_set_clips_clip_id_clips")
        ),
        sa.ForeignKeyConstraint(
            ["set_id"],
            ["augmented_sets.id"],
            name=op.f("fk_augmented_set_clips_set_id_augmented_sets"),
        ),
        sa.PrimaryKeyConstraint("set_id", "clip_id", name=op.f("pk_augmented_set_clips")),
    )
    op.create_table(
        "model_version_clips",
        sa.Column("version_id", sa.Integer(), nullable=False),
        sa.Column("clip_id", sa.String(length=200), nullable=False),
        sa.ForeignKeyConstraint(
            ["clip_id"], ["clips.id"], name=op.f("fk_model_version_clips_clip_id_clips")
        ),
        sa.ForeignKeyConstraint(
            ["version_id"],
            ["model_versions.id"],
            name=op.f("fk_model_version_clips_version_id_model_versions"),
        ),
        sa.PrimaryKeyConstraint("version_id", "clip_id", name=op.f("pk_model_version_clips")),
    )
    op.create_table(
        "verdicts",
        sa.Column("clip_id", sa.String(length=200), nullable=False),
        sa.Column("verdict", sa.String(length=20), nullable=False),
        sa.Column("reasons", sa.JSON(), nullable=False),
        sa.Column("failures", sa.Integer(), nullable=False),
        sa.Column("runs", sa.Integer(), nullable=False),
        sa.Column("detail", sa.Text(), nullable=False),
        sa.Column("policy_version", sa.String(length=100), nullable=False),
        sa.Column("decided_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint(
            "verdict IN ('kept', 'casual', 'unusable')", name=op.f("ck_verdicts_verdict_value")
        ),
        sa.ForeignKeyConstraint(["clip_id"], ["clips.id"], name=op.f("fk_verdicts_clip_id_clips")),
        sa.PrimaryKeyConstraint("clip_id", name=op.f("pk_verdicts")),
    )
    op.create_index(op.f("ix_verdicts_verdict"), "verdicts", ["verdict"], unique=False)
    _append_only("promotion_log")


def downgrade() -> None:
    _drop_append_only("promotion_log")
    op.drop_index(op.f("ix_verdicts_verdict"), table_name="verdicts")
    op.drop_table("verdicts")
    op.drop_table("model_version_clips")
    op.drop_table("augmented_set_clips")
    op.drop_index(op.f("ix_training_runs_model_name"), table_name="training_runs")
    op.drop_table("training_runs")
    op.drop_index(op.f("ix_promotion_log_at"), table_name="promotion_log")
    op.drop_table("promotion_log")
    op.drop_index(op.f("ix_clips_received_at"), table_name="clips")
    op.drop_index(op.f("ix_clips_bus_id"), table_name="clips")
    op.drop_table("clips")
    op.drop_table("aliases")
    op.drop_table("model_versions")
    op.drop_table("buses")
    op.drop_table("augmented_sets")
