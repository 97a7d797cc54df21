"""The record of pipeline runs: ``pipeline_run`` and one ``run_step`` per step and subject.

Functions take a session and never commit; ``record_step`` is the one place a step's
outcome is written, whichever process ran it.

A run's status (``models.RUN_STATUSES``): ``running`` while its process lives;
``completed`` when no step failed; ``completed_with_failures`` when some did (the run
still went to its end); ``interrupted`` when it was stopped (Ctrl-C) or found dead (its
process is gone: SIGKILL, power cut). A run records the pid and host of its process, so
the next run can tell a dead one; a run on another host is never judged by pid.
"""

from __future__ import annotations

import os
import socket
from dataclasses import dataclass, field

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from models import RUN_STATUSES, PipelineRun, RunStep
from models.tables import utc_now
from pipeline.core.tempfiles import process_alive

STEPS = ("ingest", "contour", "fit", "grid", "report")


@dataclass(frozen=True)
class StepOutcome:
    """One step applied to one subject (a test id, a scheme label, or 'all')."""

    step: str
    subject: str
    status: str  # ran | skipped | failed
    reason: str
    seconds: float
    process: int = field(default_factory=os.getpid)  # which process ran it (not stored)
    notes: tuple[str, ...] = ()  # lines for the console as it finishes, e.g. what a refit removed (not stored)


RUNNING, COMPLETED, WITH_FAILURES, INTERRUPTED = RUN_STATUSES


def this_host() -> str:
    return socket.gethostname()


def start_run(session: Session, code_version: str, out_dir: str | None = None) -> int:
    """A new run of this process on this host, writing under ``out_dir`` (absolute); its
    run_id grows with each run."""
    run = PipelineRun(status=RUNNING, code_version=code_version, pid=os.getpid(), hostname=this_host(),
                      out_dir=out_dir)
    session.add(run)
    session.flush()
    return run.run_id


def mark_dead_runs(session: Session) -> list[int]:
    """Mark ``interrupted`` the running runs of this host whose process is gone; their ids.

    Runs of other hosts, and runs without a pid (older versions), are left as they are.
    """
    rows = session.execute(select(PipelineRun.run_id, PipelineRun.pid).where(
        PipelineRun.status == RUNNING, PipelineRun.hostname == this_host(), PipelineRun.pid.is_not(None))).all()
    dead = [run_id for run_id, pid in rows if pid != os.getpid() and not process_alive(pid)]
    if dead:
        session.execute(update(PipelineRun).where(PipelineRun.run_id.in_(dead), PipelineRun.status == RUNNING)
                        .values(status=INTERRUPTED, finished_at=utc_now()))
    return dead


def interrupt_runs_of_this_process(session: Session) -> list[int]:
    """Mark ``interrupted`` this process's running runs (on Ctrl-C); their ids."""
    ids = list(session.execute(select(PipelineRun.run_id).where(
        PipelineRun.status == RUNNING, PipelineRun.hostname == this_host(),
        PipelineRun.pid == os.getpid())).scalars())
    if ids:
        session.execute(update(PipelineRun).where(PipelineRun.run_id.in_(ids))
                        .values(status=INTERRUPTED, finished_at=utc_now()))
    return ids


def record_step(session: Session, run_id: int, outcome: StepOutcome) -> None:
    if outcome.step not in STEPS:
        raise ValueError(f"unknown step {outcome.step!r}; known: {', '.join(STEPS)}")
    session.add(RunStep(run_id=run_id, step=outcome.step, subject=outcome.subject, status=outcome.status,
                        reason=outcome.reason, seconds=outcome.seconds))


def finish_run(session: Session, run_id: int) -> str:
    """Close the run: 'completed_with_failures' if any of its steps failed, else 'completed'."""
    n_failed = session.scalar(
        select(func.count()).select_from(RunStep).where(RunStep.run_id == run_id, RunStep.status == "failed")
    )
    status = WITH_FAILURES if n_failed else COMPLETED
    session.execute(update(PipelineRun).where(PipelineRun.run_id == run_id)
                    .values(status=status, finished_at=utc_now()))
    return status


def run_steps(session: Session, run_id: int) -> list[StepOutcome]:
    rows = session.execute(select(RunStep).where(RunStep.run_id == run_id).order_by(RunStep.id)).scalars()
    return [StepOutcome(r.step, r.subject, r.status, r.reason or "", r.seconds or 0.0) for r in rows]


LAST_RUN_FILE = "last_run.txt"  # in OUT/report: the latest run's steps (kept out of the report itself)


def last_run_text(run_id: int, status: str, steps: list[StepOutcome]) -> str:
    """The latest run's steps as text: counts per step, each skip and failure with its reason."""
    lines = [f"drawlab run {run_id}: {status}"]
    for name in ("ingest", "fit", "contour", "grid", "report"):
        mine = [s for s in steps if s.step == name]
        if mine:
            counts = {k: sum(s.status == k for s in mine) for k in ("ran", "skipped", "failed")}
            lines.append(f"{name}: " + ", ".join(f"{n} {k}" for k, n in counts.items() if n))
            lines.extend(f"  {s.status} {s.subject}: {s.reason}" for s in mine if s.status != "ran")
    return "\n".join(lines) + "\n"


def record_run_without_tasks(session: Session, code_version: str, steps: list[StepOutcome],
                             out_dir: str | None = None) -> tuple[int, str, list[int]]:
    """A whole run whose every step was decided by the plan (nothing to execute): the run,
    its steps and its end, in ``session`` (no commit). Returns (run_id, status, runs found dead)."""
    found_dead = mark_dead_runs(session)
    run_id = start_run(session, code_version, out_dir)
    for outcome in steps:
        record_step(session, run_id, outcome)
    session.flush()
    return run_id, finish_run(session, run_id), found_dead


def grids_of_runs(session: Session) -> list[tuple[int, str]]:
    """(run_id, grids folder) of the runs that recorded their output folder, newest first:
    where ``drawlab run`` wrote the grids (``OUT/grids``)."""
    rows = session.execute(select(PipelineRun.run_id, PipelineRun.out_dir).where(
        PipelineRun.out_dir.is_not(None)).order_by(PipelineRun.run_id.desc())).all()
    return [(run_id, os.path.join(out_dir, "grids")) for run_id, out_dir in rows]
