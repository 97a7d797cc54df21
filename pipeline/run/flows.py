"""Prefect 3 flows: the only module that imports Prefect.

Tasks are thin adapters around the pipeline's functions: each opens the database by URL
(so it can run in another process, e.g. on a Dask worker), does its step and records a
``run_step`` row per subject as it finishes it. Work that is cheap per subject but writes
goes to one task, so no task waits on another's lock: one ingest task stores every
planned test (each in its own transaction), one grid task writes every planned grid
(computed in parallel threads). A fit is seconds of its own, so each scheme's analysis is
a task, which reads and stores here and computes in a worker process when several schemes
are due (``pipeline.run.workers``), the longest first. Incremental behaviour does not use Prefect's cache: the flow gets the run's plan
(``pipeline.run.plan``, from content keys) and gives tasks only the planned subjects; the
others are recorded skipped with the plan's reasons. A task still checks its own exact
key (a test's file hash, a scheme's inputs hash, a grid's parameter and scene key, the
report's content key) and may skip too. An empty plan never reaches this module:
``drawlab run`` records that run without Prefect. Only steps that do I/O on files are
tried again: each test and grid file inside its task, the report by Prefect's retries.

Stopping (Ctrl-C, ``stop_on_ctrl_c``): ``pipeline.core.stopping.stop_tasks`` makes every
running task of this process stop at its next Python instruction and every later SQL
statement of a task fail, so open transactions roll back within moments;
``record_interrupted`` then marks the run.
``temporary_server`` runs Prefect's local API server in a session of its own, so a
Ctrl-C to the terminal's process group reaches drawlab only, not the server it needs.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")  # offline: no telemetry errors
os.environ.setdefault("DO_NOT_TRACK", "1")  # Prefect's client: no first-run usage notice, no events

from prefect import flow, get_run_logger, task  # noqa: E402
from prefect.futures import as_completed  # noqa: E402

from pipeline.core.stopping import (
    note_run_begun,
    noticing_ctrl_c,
    refuse_sql_when_stopping,
    run_begun,
    stop_tasks,
    stoppable,
    stopping,
    wait_for_tasks,
)
from pipeline.store.runlog import StepOutcome  # noqa: E402

#: Called as hook(step, done, total, outcome) when a step finishes; set by the CLI.
PROGRESS_HOOKS: list[Callable[[str, int, int, StepOutcome], None]] = []


def _progress(step: str, done: int, total: int, outcome: StepOutcome) -> None:
    for hook in PROGRESS_HOOKS:
        with contextlib.suppress(Exception):  # a terminal that went away (a closed pipe) fails no step
            hook(step, done, total, outcome)


def _quiet_prefect_console() -> None:
    import logging

    from prefect.logging.handlers import PrefectConsoleHandler

    for name in ("", "prefect", "prefect.flow_runs", "prefect.task_runs"):  # "" is the root logger
        for handler in logging.getLogger(name).handlers:
            if isinstance(handler, PrefectConsoleHandler):
                handler.setLevel(logging.CRITICAL + 1)


_ENGINES: dict = {}
_SQLITE_CONNECTIONS: list = []  # every SQLite connection our engines opened (see release_transactions)
_ENGINES_LOCK = threading.Lock()


def _engine(db_url: str):
    """One engine per URL and process, at the latest schema (closed by ``close_engines``)."""
    from sqlalchemy import event

    from pipeline.store import db

    with _ENGINES_LOCK:
        if db_url not in _ENGINES:
            engine = db.make_engine(db_url)
            event.listen(engine, "before_cursor_execute", refuse_sql_when_stopping)
            event.listen(engine, "connect", lambda dbapi_connection, _record: _SQLITE_CONNECTIONS.append(
                dbapi_connection) if isinstance(dbapi_connection, sqlite3.Connection) else None)
            db.upgrade_to_head(engine)
            _ENGINES[db_url] = engine
        return _ENGINES[db_url]


def close_engines() -> None:
    """Checkpoint (SQLite) and dispose every cached engine of this process.

    After it the SQLite file alone holds everything (no rows left in ``-wal``). Dask worker
    processes close theirs at exit (``pipeline.store.db`` does that for every writing engine).
    """
    from pipeline.store.db import close_engine

    with _ENGINES_LOCK:
        engines = list(_ENGINES.values())
        _ENGINES.clear()
    for engine in engines:
        close_engine(engine)


def release_transactions() -> None:
    """Roll back any SQLite transaction a stopped task left open (SQLite has one writer:
    a transaction left by a task cut short mid-commit would block recording the stop)."""
    for connection in list(_SQLITE_CONNECTIONS):
        with contextlib.suppress(Exception):  # closed already, or busy in another thread
            if connection.in_transaction:
                connection.rollback()


RECORD_BUSY_TIMEOUT_S = 3.0  # SQLite: how long recording the stop waits for the write lock


def record_interrupted(db_url: str) -> list[int]:
    """Mark this process's running runs ``interrupted`` (not from a task's thread); their ids.

    SQLite: on a connection of its own that waits at most ``RECORD_BUSY_TIMEOUT_S`` for
    the write lock (a stopped task may still hold it; then the next run marks the run).
    """
    from sqlalchemy import create_engine
    from sqlalchemy.engine import make_url
    from sqlalchemy.orm import Session

    from pipeline.store.runlog import interrupt_runs_of_this_process

    if make_url(db_url).get_backend_name() != "sqlite":
        with Session(_engine(db_url)) as session, session.begin():
            return interrupt_runs_of_this_process(session)
    engine = create_engine(db_url, connect_args={"timeout": RECORD_BUSY_TIMEOUT_S})
    try:
        with Session(engine) as session, session.begin():
            return interrupt_runs_of_this_process(session)
    finally:
        engine.dispose()


EXIT_INTERRUPTED = 130  # 128 + SIGINT, what a shell reports for a Ctrl-C
STOP_GRACE_S = 4.0  # after the first Ctrl-C, exit by this time even if Prefect still waits for a task
STOP_WAIT_S = 2.0  # how long the stopped tasks get to leave before the stop is recorded


@contextlib.contextmanager
def stop_on_ctrl_c(db_url: str, out: Path, say: Callable[[str], object], quiet: bool = True) -> Iterator[None]:
    """Ctrl-C inside: stop the tasks, record the run ``interrupted``, exit 130.

    Nothing is half-written: the tasks' transactions roll back, this process's temporary
    files under ``out`` are removed (grid and report files are renamed into place only
    when complete), the database is checkpointed. The process then ends at once
    (``os._exit``: no waiting for Prefect's background event flush). A second Ctrl-C ends
    it immediately; the next run finds it dead and marks it. Main thread only.
    ``quiet``: hide Prefect's console lines about the tasks it sees crash as they stop.
    """
    import signal

    done = threading.Lock()

    def finish(why: str) -> None:
        # whoever comes first ends the process; the main thread never returns from here
        if not done.acquire(blocking=threading.current_thread() is threading.main_thread()):
            return
        runs: list[int] = []
        wait_for_tasks(STOP_WAIT_S)
        release_transactions()
        unrecorded = ""
        for _attempt in range(2 if run_begun() else 0):  # before the flow began, no run to mark (nor a database)
            try:
                runs, unrecorded = record_interrupted(db_url), ""
                break
            except Exception as exc:  # exiting anyway: the next run finds this one dead and marks it
                cause = getattr(exc, "orig", None) or exc  # the driver's one line, not the SQL
                unrecorded = f" (not recorded now: {cause}; the next run will)"
                time.sleep(0.2)
                release_transactions()
        from pipeline.core.tempfiles import remove_leftovers

        with contextlib.suppress(Exception):
            remove_leftovers(out, own=True)
        with contextlib.suppress(Exception):
            close_engines()
        if runs or unrecorded:
            say(f"interrupted ({why}): run {', '.join(map(str, runs)) or '-'} recorded as interrupted{unrecorded}; "
                "finished steps are kept, unfinished ones rolled back")
        else:  # stopped before the flow recorded its run (the temporary server was starting, say)
            say(f"interrupted ({why}) before the run started: nothing recorded, no step ran")
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(EXIT_INTERRUPTED)

    def on_sigint(_signum, _frame) -> None:
        if stopping():
            os._exit(EXIT_INTERRUPTED)  # the second Ctrl-C: at once
        if quiet:
            _quiet_prefect_console()
        stop_tasks()
        timer = threading.Timer(STOP_GRACE_S, finish, args=(f"Ctrl-C; a task was still running after "
                                                            f"{STOP_GRACE_S:g} s",))
        timer.daemon = True
        timer.start()
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        yield
    except KeyboardInterrupt:
        if not stopping():  # once only: a second StopRun could land in a task's own rollback
            stop_tasks()
        finish("Ctrl-C")
    finally:
        signal.signal(signal.SIGINT, previous)


def _record_all(db_url: str, run_id: int, outcomes: list[StepOutcome]) -> list[StepOutcome]:
    """Write the steps' rows in one transaction of their own."""
    from pipeline.store.db import session_factory
    from pipeline.store.runlog import record_step

    if outcomes:
        with session_factory(_engine(db_url)).begin() as session:
            for outcome in outcomes:
                record_step(session, run_id, outcome)
    return outcomes


def _record(db_url: str, run_id: int, outcome: StepOutcome) -> StepOutcome:
    """Write the step's row in its own transaction."""
    return _record_all(db_url, run_id, [outcome])[0]


INGEST_ATTEMPTS = 3  # a test whose storing fails for a moment (a locked database) is tried again
INGEST_RETRY_S = 1.0


def _ingest_status(status: str) -> str:
    return {"stored": "ran", "replaced": "ran", "skipped": "skipped", "refused": "failed"}[status]


@task(name="ingest", task_run_name="ingest-{n_tests}-tests")
def ingest_task(db_url: str, folders: list[str], subjects: list[str], replace: bool, run_id: int,
                n_tests: int = 0) -> list[StepOutcome]:
    """Every planned test, one after the other, in one task: the one writer of the batch.

    Each test is stored in its own transaction (``ingest_folder``) and its step recorded as
    soon as it is done, so a stop keeps the tests finished before it. A test whose storing
    raises is tried ``INGEST_ATTEMPTS`` times, then recorded failed, and the batch goes on.
    """
    from pipeline.run.plan import UNCHANGED_TEST
    from pipeline.store.db import session_factory
    from pipeline.store.ingest import ingest_folder

    with stoppable():
        logger = get_run_logger()
        steps: list[StepOutcome] = []
        with session_factory(_engine(db_url))() as session:
            for folder, subject in zip(folders, subjects):
                t0 = time.perf_counter()
                for attempt in range(1, INGEST_ATTEMPTS + 1):
                    try:
                        o = ingest_folder(session, Path(folder), replace=replace)
                        break
                    except Exception as exc:  # refusals are outcomes: this is the database or the disk
                        if attempt == INGEST_ATTEMPTS:
                            o = None
                            reason = f"{type(exc).__name__}: {exc}"
                        else:
                            time.sleep(INGEST_RETRY_S)
                if o is None:
                    step = StepOutcome("ingest", subject, "failed", reason, time.perf_counter() - t0)
                else:  # a refusal is reported once, in the run's summary: here only in Prefect's log
                    logger.info(o.message)
                    for line in o.warnings:
                        logger.info(line)
                    status = _ingest_status(o.status)
                    step = StepOutcome("ingest", o.test_id or subject, status,
                                       UNCHANGED_TEST if status == "skipped" else o.message,
                                       time.perf_counter() - t0)
                steps.append(_record(db_url, run_id, step))
                _progress("ingest", len(steps), len(folders), step)
        return steps


def fit_step(label: str, outcome) -> StepOutcome:
    """The fit step of an analysis that ran: failed when the default fit failed, and a
    suspect (or boundary) default fit says so in its reason. Its seconds are the whole
    analysis but its contours: reading the markers, every fit, the flow laws, the held-out
    check and storing the results."""
    fit = outcome.default_fit
    seconds = outcome.seconds - outcome.contour_seconds
    if fit is None:
        return StepOutcome("fit", label, "failed", f"{label}: no default fit ({outcome.reason})",
                           seconds)
    if fit.status == "failed":
        return StepOutcome("fit", label, "failed", f"{label}: {fit.method} fit failed: {fit.message}",
                           seconds)
    if fit.status == "ok":
        return StepOutcome("fit", label, "ran", f"{fit.method} fit ok: {fit.message}".rstrip(": "),
                           seconds)
    word = "suspect" if fit.status == "suspect" else f"{fit.status}, suspect"
    return StepOutcome("fit", label, "ran", f"{fit.method} fit {word}: {fit.message}", seconds)


@task(name="analyse", task_run_name="analyse-{label}")
def analyse_task(db_url: str, scheme_id: int, label: str, unit: str, force: bool, run_id: int,
                 laws: tuple[str, ...] | None = None, out: str | None = None) -> list[StepOutcome]:
    """Fit (both methods, pooled and per repetition), then contours and agreement. What the
    old fit made (forecasts, stopes, design predictions) goes, with its files under ``out``;
    the fit step's note says so."""
    import dataclasses

    from pipeline.run.workers import compute_function
    from pipeline.store.analysis import analyse_one, describe

    with stoppable():
        logger = get_run_logger()
        o = analyse_one(_engine(db_url), scheme_id, unit=unit, force=force, laws=laws,
                        out=None if out is None else Path(out), compute=compute_function())
        logger.info(describe(o))
        if o.status == "ran":
            fit = fit_step(label, o)
            if note := o.replaced_note():
                logger.info(note)
                fit = dataclasses.replace(fit, notes=(note,))
            contour = StepOutcome("contour", label, "ran", "experimental and theoretical IEZ", o.contour_seconds)
            steps = [fit, contour]
        else:
            steps = [StepOutcome("fit", label, o.status, o.reason, o.seconds),
                     StepOutcome("contour", label, o.status, o.reason, 0.0)]
        return [_record(db_url, run_id, s) for s in steps]


@task(name="grid", task_run_name="grids-{n_schemes}-schemes")
def grid_task(db_url: str, scheme_ids: list[int], out: str, run_id: int, n_schemes: int = 0) -> list[StepOutcome]:
    """The default grids of ``scheme_ids``: computed in parallel threads and written by this
    task alone (``pipeline.store.grids.write_grids``), a step recorded per scheme."""
    from pipeline.store.grids import write_grids

    with stoppable():
        logger = get_run_logger()
        steps: list[StepOutcome] = []
        for g in write_grids(_engine(db_url), scheme_ids, Path(out) / "grids"):
            status = {"written": "ran", "unchanged": "skipped", "skipped-no-fit": "skipped"}.get(g.status, "failed")
            logger.info(f"{g.label}: grid {g.status} ({g.reason})")
            steps.append(_record(db_url, run_id, StepOutcome("grid", g.label, status, g.reason, g.seconds)))
            _progress("grid", len(steps), len(scheme_ids), steps[-1])
        return steps


@task(name="report", retries=2, retry_delay_seconds=1)
def report_task(db_url: str, out: str, run_id: int) -> StepOutcome:
    from pipeline.publish.report import write_report_if_changed

    with stoppable():
        t0 = time.perf_counter()
        try:
            status, reason = write_report_if_changed(db_url, Path(out))
        except PermissionError as exc:  # not transient: no retry, a clear failed step
            status, reason = "failed", f"cannot write: {exc}"
        return _record(db_url, run_id, StepOutcome("report", "all", status, reason, time.perf_counter() - t0))


def _outcome_of(future, step: str, subject: str, db_url: str, run_id: int):
    """A task's result, or a failed outcome carrying its exception (a failure is a result).

    A task that raised recorded no ``run_step`` of its own: its failure is recorded here, so
    that the run's status counts it.
    """
    if stopping():
        raise KeyboardInterrupt
    try:
        return future.result()
    except Exception as exc:  # the task failed after its retries
        if stopping():
            raise KeyboardInterrupt from None
        failure = StepOutcome(step, subject, "failed", f"{type(exc).__name__}: {exc}", 0.0)
        try:
            return _record(db_url, run_id, failure)
        except Exception:  # the database itself is what failed: the summary still says so
            return failure


def _outcomes_of(future, step: str, subject: str, db_url: str, run_id: int, total: int) -> list[StepOutcome]:
    """The steps of a task that does many subjects; one failed step if the task itself raised.

    Progress was said by the task as each subject finished when it ran in this process; a
    task run elsewhere (a Dask worker) is said here, at its end.
    """
    result = _outcome_of(future, step, subject, db_url, run_id)
    outcomes = result if isinstance(result, list) else [result]
    for done, outcome in enumerate(outcomes, start=1):
        if outcome.process != os.getpid() or not isinstance(result, list):
            _progress(step, done, max(total, len(outcomes)), outcome)
    return outcomes


def _recorded_skips(db_url: str, run_id: int, planned_skips) -> list[StepOutcome]:
    """Steps the plan decided need not run: recorded skipped with their reasons, without a
    task, all in one transaction (a commit each cost a run tens of milliseconds per step)."""
    return _record_all(db_url, run_id, [StepOutcome(s.step, s.subject, "skipped", s.reason, 0.0)
                                        for s in planned_skips])


def _task_runner():
    """Threads for the tasks: one per core (each analysis thread waits on one worker process,
    or computes itself holding the GIL, so more threads only wait, each holding a database
    connection; Prefect's own default is
    unbounded: 100 schemes once ran 100 fits at a time and ran out of connections).
    PREFECT_TASK_RUNNER_THREAD_POOL_MAX_WORKERS, when set, wins."""
    from prefect.task_runners import ThreadPoolTaskRunner

    if os.environ.get("PREFECT_TASK_RUNNER_THREAD_POOL_MAX_WORKERS"):
        return ThreadPoolTaskRunner()
    return ThreadPoolTaskRunner(max_workers=max(2, os.cpu_count() or 2))


@flow(name="drawlab-run", task_runner=_task_runner())
def drawlab_run(data: str, db_url: str, out: str = "out", replace: bool = False, unit: str = "dm",
                force: bool = False, grids: bool = True, report: bool = True, plan: dict | None = None,
                laws: list[str] | None = None) -> dict:
    """Ingest every changed test under ``data``, analyse every changed scheme, write grids and the report.

    Only the steps of the plan (``pipeline.run.plan``; given as ``Plan.to_dict()``, or made here)
    get a task; the others are recorded skipped with the plan's reasons. When tests were
    ingested, the schemes are planned again from what was stored. First marks
    ``interrupted`` the runs of this host whose process is gone and removes their temporary
    files under ``out``. Returns ``{"run_id": ..., "status": ..., "steps": [StepOutcome,
    ...], "found_dead": [run ids], "removed": [paths]}``.
    """
    from pipeline.core.provenance import code_version
    from pipeline.core.tempfiles import remove_leftovers
    from pipeline.run.plan import Plan, make_plan, remember_verified, write_last_run
    from pipeline.run.workers import analysis_workers
    from pipeline.store.analysis import costliest_first
    from pipeline.store.db import display_url, session_factory
    from pipeline.store.runlog import finish_run, last_run_text, mark_dead_runs, start_run

    note_run_begun()  # a Ctrl-C from now on may find a run of this process to mark
    laws = None if laws is None else tuple(laws)  # the flow laws to compare (None: all; law_names.chosen_laws)
    options = dict(unit=unit, force=force, grids=grids, report=report, laws=laws)
    the_plan = Plan.from_dict(plan) if plan is not None else make_plan(db_url, Path(data), Path(out), **options)
    logger = get_run_logger()
    engine = _engine(db_url)
    sessions = session_factory(engine)
    with sessions.begin() as session:
        found_dead = mark_dead_runs(session)
        run_id = start_run(session, code_version(), str(Path(out).resolve()))
    removed = remove_leftovers(Path(out))
    if found_dead:
        logger.info(f"runs {', '.join(map(str, found_dead))} had stopped (process gone): marked interrupted")
    logger.info(f"run {run_id}: data {data}, output {out}; {len(the_plan.todo)} steps planned")
    steps: list[StepOutcome] = _recorded_skips(db_url, run_id, [s for s in the_plan.skipped if s.step == "ingest"])
    planned = the_plan.planned("ingest")
    if planned:
        future = ingest_task.submit(db_url, [s.folder for s in planned], [s.subject for s in planned], replace,
                                    run_id, n_tests=len(planned))
        steps += _outcomes_of(future, "ingest", "all tests", db_url, run_id, len(planned))
        # the stored tests changed: plan the schemes (and what follows) again
        the_plan = make_plan(db_url, None, Path(out), **options)

    steps += _recorded_skips(db_url, run_id, [s for s in the_plan.skipped if s.step in ("fit", "contour", "grid")])
    fits = {s.scheme_id: s.subject for s in the_plan.planned("fit")}
    grids_due = {s.scheme_id: s.subject for s in the_plan.planned("grid")}
    if len(fits) > 1:  # the longest first: a long analysis started last would run alone at the end
        with sessions() as session:
            fits = {sid: fits[sid] for sid in costliest_first(session, list(fits))}
    # the fits in worker processes (reading and storing here), and the report's figures after them
    with analysis_workers(len(fits)):
        analyses = {analyse_task.submit(db_url, sid, label, unit, force, run_id, laws, out): (sid, label)
                    for sid, label in fits.items()}
        for done, fut in enumerate(as_completed(list(analyses)), start=1):
            sid, label = analyses[fut]
            result = _outcome_of(fut, "fit", label, db_url, run_id)
            outcomes = result if isinstance(result, list) else [result]
            steps.extend(outcomes)
            _progress("fit", done, len(analyses), outcomes[0])
            if outcomes[0].status == "failed":
                grids_due.pop(sid, None)
        if grids_due:  # grids take milliseconds: one task after the fits, one writer
            future = grid_task.submit(db_url, list(grids_due), out, run_id, n_schemes=len(grids_due))
            steps += _outcomes_of(future, "grid", "all schemes", db_url, run_id, len(grids_due))
        if report:
            changed = any(s.status != "skipped" for s in steps)
            if the_plan.planned("report") or changed:
                steps.append(_outcome_of(report_task.submit(db_url, out, run_id), "report", "all", db_url, run_id))
                _progress("report", 1, 1, steps[-1])
            else:
                steps += _recorded_skips(db_url, run_id, [s for s in the_plan.skipped if s.step == "report"])

    with sessions.begin() as session:
        status = finish_run(session, run_id)
    try:  # the run is recorded: a file that cannot be written is said, not a failed run
        with sessions() as session:
            remember_verified(session, Path(out), display_url(db_url), steps)
        write_last_run(Path(out), last_run_text(run_id, status, steps))
    except OSError as exc:
        logger.warning(f"cannot write the run log or the verified keys under {out}: {exc}")
    logger.info(f"run {run_id} {status}")
    return {"run_id": run_id, "status": status, "steps": steps, "found_dead": found_dead,
            "removed": [str(p) for p in removed]}


@flow(name="drawlab-inbox")
def drawlab_inbox(inbox: str, db_url: str, out: str = "out", unit: str = "dm") -> dict:
    """The scheduled job: ingest whatever was dropped into ``inbox``, then run the pipeline."""
    return drawlab_run(data=inbox, db_url=db_url, out=out, unit=unit)


SERVER_START_TIMEOUT_S = 120  # a first start creates Prefect's database: slow on a busy machine


@contextlib.contextmanager
def temporary_server() -> Iterator[str]:
    """A temporary local Prefect API server for the duration; yields its API URL.

    Like the one Prefect starts by itself, but in a session of its own (and, on Linux,
    stopped by the kernel if drawlab dies), so a Ctrl-C to the terminal stops drawlab
    while the server it reports to stays up until drawlab has recorded the stop.
    """
    from prefect.server.api.server import SubprocessASGIServer
    from prefect.settings import PREFECT_API_URL, temporary_settings

    class OwnSessionServer(SubprocessASGIServer):
        def _run_uvicorn_command(self) -> subprocess.Popen:
            real_popen = subprocess.Popen

            def popen(*args, **kwargs):
                return real_popen(*args, preexec_fn=_own_session_dying_with_parent, **kwargs)

            subprocess.Popen = popen  # only for this one call, made before any task runs
            try:
                return super()._run_uvicorn_command()
            finally:
                subprocess.Popen = real_popen

    server = OwnSessionServer()
    server.start(timeout=SERVER_START_TIMEOUT_S)
    try:
        with temporary_settings(updates={PREFECT_API_URL: server.api_url}):
            yield server.api_url
    finally:
        drain_prefect_workers()  # send the last logs and events while the server still listens
        server.stop()


def import_engines() -> None:
    """Import the parts of Prefect a run loads when it starts its flow (the warm runner: once)."""
    import prefect.flow_engine  # noqa: F401
    import prefect.task_engine  # noqa: F401
    import prefect.task_runners  # noqa: F401


def drain_prefect_workers(timeout_s: float = 5.0) -> None:
    """Send Prefect's pending log lines and events to the API now (not at the process's exit)."""
    from prefect.events.worker import EventsWorker
    from prefect.logging.handlers import APILogWorker

    for worker in (APILogWorker, EventsWorker):
        with contextlib.suppress(Exception):  # never started, or the server is gone already
            worker.drain_all(timeout=timeout_s)


def _own_session_dying_with_parent() -> None:
    """In the server's child process before exec: a new session; SIGTERM when the parent dies."""
    os.setsid()
    if sys.platform.startswith("linux"):
        with contextlib.suppress(Exception):
            ctypes.CDLL(None).prctl(1, 15)  # PR_SET_PDEATHSIG = 1, SIGTERM = 15


DEPLOYMENT_NAME = "nightly"


def serve_inbox(inbox: str, db_url: str, out: str, cron: str, unit: str = "dm") -> bool:
    """Serve the inbox flow on ``cron`` until stopped (blocks); whether a Ctrl-C stopped it
    (Prefect's ``serve`` returns alike after a Ctrl-C and after SIGTERM). Needs a real
    Prefect server (PREFECT_API_URL)."""
    with noticing_ctrl_c() as ctrl_c:
        drawlab_inbox.serve(name=DEPLOYMENT_NAME, cron=cron,
                            parameters={"inbox": inbox, "db_url": db_url, "out": out, "unit": unit})
    return bool(ctrl_c)
