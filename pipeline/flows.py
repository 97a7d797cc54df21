"""Prefect 3 flows: the only module that imports Prefect.

Tasks are thin adapters around the pipeline's functions: each opens the database by URL
(so it can run in another process, e.g. on a Dask worker), does one step for one
subject and records a ``run_step`` row. Incremental behaviour does not use Prefect's
cache: every step has a content key of its own (a test's file hash, a scheme's inputs
hash, a grid's parameter and scene key), checked against the database or the file it
would write, so an unchanged step is skipped and recorded as such with its reason.
Retries are only on steps that do I/O on files (ingest, grid, report).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path

os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")  # offline: no telemetry errors

from prefect import flow, get_run_logger, task  # noqa: E402
from prefect.futures import as_completed  # noqa: E402

from pipeline.runlog import StepOutcome  # noqa: E402

#: Called as hook(step, done, total, outcome) when a step finishes; set by the CLI.
PROGRESS_HOOKS: list[Callable[[str, int, int, StepOutcome], None]] = []


def _progress(step: str, done: int, total: int, outcome: StepOutcome) -> None:
    for hook in PROGRESS_HOOKS:
        hook(step, done, total, outcome)


@lru_cache(maxsize=8)
def _engine(db_url: str):
    """One engine per URL and process, at the latest schema."""
    from pipeline import db

    engine = db.make_engine(db_url)
    db.upgrade_to_head(engine)
    return engine


def _record(db_url: str, run_id: int, outcome: StepOutcome) -> StepOutcome:
    from pipeline.db import session_factory
    from pipeline.runlog import record_step

    with session_factory(_engine(db_url)).begin() as session:
        record_step(session, run_id, outcome)
    return outcome


@task(name="ingest", retries=2, retry_delay_seconds=1, task_run_name="ingest-{name}")
def ingest_task(db_url: str, folder: str, replace: bool, name: str, run_id: int) -> StepOutcome:
    from pipeline.ingest import ingest_paths

    logger = get_run_logger()
    t0 = time.perf_counter()
    outcomes = ingest_paths(_engine(db_url), [Path(folder)], replace=replace, echo=logger.info,
                            echo_err=logger.warning)
    o = outcomes[0]
    status = {"stored": "ran", "replaced": "ran", "skipped": "skipped", "refused": "failed"}[o.status]
    reason = "already stored with identical content" if status == "skipped" else o.message
    return _record(db_url, run_id, StepOutcome("ingest", o.test_id or name, status, reason,
                                               time.perf_counter() - t0))


@task(name="analyse", task_run_name="analyse-{label}")
def analyse_task(db_url: str, scheme_id: int, label: str, unit: str, force: bool, run_id: int) -> list[StepOutcome]:
    """Fit (both methods, pooled and per repetition), then contours and agreement."""
    from pipeline.analysis import analyse_one, describe

    logger = get_run_logger()
    o = analyse_one(_engine(db_url), scheme_id, unit=unit, force=force)
    logger.info(describe(o))
    if o.status == "ran":
        fit_reason = (f"{o.default_fit.method} fit {o.default_fit.status}: {o.default_fit.message}"
                      if o.default_fit else o.reason)
        steps = [StepOutcome("fit", label, "ran", fit_reason, o.fit_seconds),
                 StepOutcome("contour", label, "ran", "experimental and theoretical IEZ", o.contour_seconds)]
    else:
        steps = [StepOutcome("fit", label, o.status, o.reason, o.seconds),
                 StepOutcome("contour", label, o.status, o.reason, 0.0)]
    return [_record(db_url, run_id, s) for s in steps]


@task(name="grid", retries=2, retry_delay_seconds=1, task_run_name="grid-{label}")
def grid_task(db_url: str, scheme_id: int, label: str, out: str, run_id: int) -> StepOutcome:
    from pipeline.gridstore import write_scheme_grid

    t0 = time.perf_counter()
    try:
        g = write_scheme_grid(_engine(db_url), scheme_id, Path(out) / "grids")
    except PermissionError as exc:  # not transient: no retry, a clear failed step
        return _record(db_url, run_id, StepOutcome("grid", label, "failed", f"cannot write: {exc}",
                                                   time.perf_counter() - t0))
    status = {"written": "ran", "unchanged": "skipped", "skipped-no-fit": "skipped"}.get(g.status, "failed")
    get_run_logger().info(f"{label}: grid {g.status} ({g.reason})")
    return _record(db_url, run_id, StepOutcome("grid", label, status, g.reason, time.perf_counter() - t0))


@task(name="report", retries=2, retry_delay_seconds=1)
def report_task(db_url: str, out: str, run_id: int) -> StepOutcome:
    from pipeline.report import write_report_if_changed

    t0 = time.perf_counter()
    try:
        status, reason = write_report_if_changed(db_url, Path(out))
    except PermissionError as exc:  # not transient: no retry, a clear failed step
        status, reason = "failed", f"cannot write: {exc}"
    return _record(db_url, run_id, StepOutcome("report", "all", status, reason, time.perf_counter() - t0))


def _outcome_of(future, step: str, subject: str):
    """A task's result, or a failed outcome carrying its exception (a failure is a result)."""
    try:
        return future.result()
    except Exception as exc:  # the task failed after its retries
        return StepOutcome(step, subject, "failed", f"{type(exc).__name__}: {exc}", 0.0)


@flow(name="drawlab-run")
def drawlab_run(data: str, db_url: str, out: str = "out", replace: bool = False, unit: str = "dm",
                force: bool = False, grids: bool = True, report: bool = True) -> dict:
    """Ingest every test under ``data``, analyse every scheme, write grids and the report.

    Returns ``{"run_id": ..., "status": ..., "steps": [StepOutcome, ...]}``.
    """
    from pipeline.analysis import scheme_ids
    from pipeline.db import session_factory
    from pipeline.labformat import find_test_folders
    from pipeline.provenance import code_version
    from pipeline.runlog import finish_run, start_run

    logger = get_run_logger()
    engine = _engine(db_url)
    sessions = session_factory(engine)
    with sessions.begin() as session:
        run_id = start_run(session, code_version())
    logger.info(f"run {run_id}: data {data}, output {out}")
    steps: list[StepOutcome] = []

    folders = list(find_test_folders([Path(data)]))
    futures = {ingest_task.submit(db_url, str(f), replace, f.name, run_id): f.name for f in folders}
    for done, fut in enumerate(as_completed(list(futures)), start=1):
        steps.append(_outcome_of(fut, "ingest", futures[fut]))
        _progress("ingest", done, len(futures), steps[-1])

    from pipeline.analysis import load_scheme_labels

    with sessions() as session:
        labels = load_scheme_labels(session, scheme_ids(session))
    analyses = {analyse_task.submit(db_url, sid, label, unit, force, run_id): (sid, label)
                for sid, label in labels}
    later = {}
    for done, fut in enumerate(as_completed(list(analyses)), start=1):
        sid, label = analyses[fut]
        result = _outcome_of(fut, "fit", label)
        outcomes = result if isinstance(result, list) else [result]
        steps.extend(outcomes)
        _progress("fit", done, len(analyses), outcomes[0])
        if grids and outcomes[0].status != "failed":
            later[grid_task.submit(db_url, sid, label, out, run_id)] = label
    for done, fut in enumerate(as_completed(list(later)), start=1):
        steps.append(_outcome_of(fut, "grid", later[fut]))
        _progress("grid", done, len(later), steps[-1])
    if report:
        steps.append(_outcome_of(report_task.submit(db_url, out, run_id), "report", "all"))
        _progress("report", 1, 1, steps[-1])

    with sessions.begin() as session:
        status = finish_run(session, run_id)
    logger.info(f"run {run_id} {status}")
    return {"run_id": run_id, "status": status, "steps": steps}


@flow(name="drawlab-inbox")
def drawlab_inbox(inbox: str, db_url: str, out: str = "out", unit: str = "dm") -> dict:
    """The scheduled job: ingest whatever was dropped into ``inbox``, then run the pipeline."""
    return drawlab_run(data=inbox, db_url=db_url, out=out, unit=unit)


DEPLOYMENT_NAME = "nightly"


def serve_inbox(inbox: str, db_url: str, out: str, cron: str, unit: str = "dm") -> None:
    """Serve the inbox flow on ``cron`` (blocks). Needs a real Prefect server (PREFECT_API_URL)."""
    drawlab_inbox.serve(name=DEPLOYMENT_NAME, cron=cron,
                        parameters={"inbox": inbox, "db_url": db_url, "out": out, "unit": unit})
