"""The record of pipeline runs: ``pipeline_run`` and one ``run_step`` per step and subject.

Functions take a session and never commit; ``record_step`` is the one place a step's
outcome is written, whichever process ran it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from models import PipelineRun, RunStep
from models.tables import utc_now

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


def start_run(session: Session, code_version: str) -> int:
    """A new run; its run_id grows with each run."""
    run = PipelineRun(status="running", code_version=code_version)
    session.add(run)
    session.flush()
    return run.run_id


def record_step(session: Session, run_id: int, outcome: StepOutcome) -> None:
    if outcome.step not in STEPS:
        raise ValueError(f"unknown step {outcome.step!r}; known: {', '.join(STEPS)}")
    session.add(RunStep(run_id=run_id, step=outcome.step, subject=outcome.subject, status=outcome.status,
                        reason=outcome.reason, seconds=outcome.seconds))


def finish_run(session: Session, run_id: int) -> str:
    """Close the run: status 'failed' if any of its steps failed, else 'completed'."""
    n_failed = session.scalar(
        select(func.count()).select_from(RunStep).where(RunStep.run_id == run_id, RunStep.status == "failed")
    )
    status = "failed" if n_failed else "completed"
    session.execute(update(PipelineRun).where(PipelineRun.run_id == run_id)
                    .values(status=status, finished_at=utc_now()))
    return status


def run_steps(session: Session, run_id: int) -> list[StepOutcome]:
    rows = session.execute(select(RunStep).where(RunStep.run_id == run_id).order_by(RunStep.id)).scalars()
    return [StepOutcome(r.step, r.subject, r.status, r.reason or "", r.seconds or 0.0) for r in rows]
