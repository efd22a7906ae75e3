"""SQLAlchemy 2 tables of the experiment store; portable SQL (SQLite and PostgreSQL)."""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

#: Bump with every alembic migration; a DB whose revision is unknown to the code is refused.
SCHEMA_REVISION = "0002_episode_rules"

RUN_STATUSES = ("running", "completed", "failed", "interrupted", "crashed", "deleted")
#: A deleted run keeps its row (so that its id is never given again) but none of its data.
DELETED = "deleted"
MODES = ("train", "deterministic", "stochastic")


class Base(DeclarativeBase):
    """Declarative base of rltool's tables."""


class Run(Base):
    """One job: what was run, with every resolved parameter, and how it ended."""

    __tablename__ = "runs"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str | None] = mapped_column(String(200), index=True)
    env: Mapped[str] = mapped_column(String(200), index=True)
    algo: Mapped[str] = mapped_column(String(200), index=True)
    seed: Mapped[int] = mapped_column(Integer)
    status: Mapped[str] = mapped_column(String(20), index=True)
    config: Mapped[dict] = mapped_column(JSON)
    env_params: Mapped[dict] = mapped_column(JSON)
    algo_params: Mapped[dict] = mapped_column(JSON)
    versions: Mapped[dict] = mapped_column(JSON)
    tags: Mapped[list] = mapped_column(JSON, default=list)
    parent_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="SET NULL"))
    sweep_id: Mapped[str | None] = mapped_column(String(100), index=True)
    host: Mapped[str] = mapped_column(String(200))
    pid: Mapped[int] = mapped_column(Integer)
    created_at: Mapped[datetime] = mapped_column(DateTime)
    started_at: Mapped[datetime | None] = mapped_column(DateTime)
    finished_at: Mapped[datetime | None] = mapped_column(DateTime)
    heartbeat_at: Mapped[datetime | None] = mapped_column(DateTime)
    n_episodes: Mapped[int] = mapped_column(Integer, default=0)
    n_steps: Mapped[int] = mapped_column(BigInteger, default=0)
    error: Mapped[str | None] = mapped_column(Text)


class Episode(Base):
    """One episode of one agent in one mode, with its TD-error statistics."""

    __tablename__ = "episodes"
    __table_args__ = (UniqueConstraint("run_id", "mode", "agent", "episode"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    mode: Mapped[str] = mapped_column(String(20))
    agent: Mapped[str] = mapped_column(String(100))
    episode: Mapped[int] = mapped_column(Integer)
    step: Mapped[int] = mapped_column(BigInteger)  # env steps of the run when the episode ended
    ret: Mapped[float] = mapped_column("return", Float)
    length: Mapped[int] = mapped_column(Integer)
    td_n: Mapped[int] = mapped_column(Integer, default=0)
    td_mean: Mapped[float | None] = mapped_column(Float)
    td_std: Mapped[float | None] = mapped_column(Float)  # ddof=1
    td_min: Mapped[float | None] = mapped_column(Float)
    td_max: Mapped[float | None] = mapped_column(Float)
    td_abs_mean: Mapped[float | None] = mapped_column(Float)
    learning: Mapped[bool | None] = mapped_column(Boolean)
    success: Mapped[bool | None] = mapped_column(Boolean)
    terminated: Mapped[bool | None] = mapped_column(Boolean)
    wall_s: Mapped[float | None] = mapped_column(Float)
    extra: Mapped[dict | None] = mapped_column(JSON)


#: Element types of ``EpisodeRules.n_fired`` and ``.strength_sum``: little-endian int32 and float64.
N_FIRED_DTYPE = "<i4"
STRENGTH_DTYPE = "<f8"


class EpisodeRules(Base):
    """The rules that fired in one episode of one agent: parallel arrays, one row per episode.

    One row per episode rather than per rule keeps logging cheap (a FACL episode fires hundreds of rules):
    the rule ids are a JSON array (``json_each`` in SQLite lists them), the counts and strength sums
    little-endian int32/float64 arrays (``numpy.frombuffer``). ``rltool.store.read.rule_firings`` unpacks them.
    """

    __tablename__ = "episode_rules"
    __table_args__ = (UniqueConstraint("run_id", "mode", "agent", "episode"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    mode: Mapped[str] = mapped_column(String(20))
    agent: Mapped[str] = mapped_column(String(100))
    episode: Mapped[int] = mapped_column(Integer)
    rules: Mapped[list] = mapped_column(JSON)  # rule ids (numbers or names)
    n_fired: Mapped[bytes] = mapped_column(LargeBinary)  # '<i4': steps with strength > 0, per rule
    strength_sum: Mapped[bytes] = mapped_column(LargeBinary)  # '<f8': sum of the firing strengths, per rule


class Event(Base):
    """Something that happened at an episode: an env change, a learning switch, a checkpoint."""

    __tablename__ = "events"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    mode: Mapped[str] = mapped_column(String(20))
    episode: Mapped[int] = mapped_column(Integer)
    agent: Mapped[str | None] = mapped_column(String(100))
    kind: Mapped[str] = mapped_column(String(50))
    data: Mapped[dict] = mapped_column(JSON)


class Metric(Base):
    """A scalar per update: losses, learning rate, entropy."""

    __tablename__ = "metrics"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    step: Mapped[int] = mapped_column(BigInteger)
    key: Mapped[str] = mapped_column(String(200))
    value: Mapped[float] = mapped_column(Float)


class Artifact(Base):
    """A file kept for a run (checkpoint, snapshot of consequents) with its checksum."""

    __tablename__ = "artifacts"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    kind: Mapped[str] = mapped_column(String(50))
    step: Mapped[int | None] = mapped_column(BigInteger)
    episode: Mapped[int | None] = mapped_column(Integer)
    path: Mapped[str] = mapped_column(Text)
    sha256: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(DateTime)


Index("ix_events_run", Event.run_id, Event.kind)
Index("ix_metrics_run", Metric.run_id, Metric.key, Metric.step)
Index("ix_artifacts_run", Artifact.run_id, Artifact.kind)
