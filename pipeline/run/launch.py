"""`drawlab run` behind its options: the plan, the Prefect server, the flow, the summary.

``run_command`` makes the plan (``pipeline.run.plan``); an empty plan is recorded without
Prefect (``run_without_tasks``); otherwise it chooses the Prefect server (``PREFECT_API_URL``,
the warm `drawlab server`, or a temporary one), sets the environment a quiet run needs,
runs ``pipeline.run.flows.drawlab_run`` (on Dask when asked) with progress on the
terminal and Ctrl-C handled, and prints what ran, was skipped and failed, and the fitted
parameters. It returns the exit status; ``Launched.exit_at_once`` tells the CLI that the
process may end without the interpreter's seconds of teardown.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

from pipeline.publish.tables import run_summary, summary_table


def _say(message: str, err: bool = False) -> None:
    print(message, file=sys.stderr if err else sys.stdout, flush=True)


@dataclass(frozen=True)
class Launched:
    """A run's exit status, and whether it used Prefect (then every engine is closed, every
    log line and event sent, and the process can end at once)."""

    code: int
    exit_at_once: bool = False


def absolute_url(url: str) -> str:
    """A SQLite URL with an absolute path, so tasks in other processes open the same file."""
    from sqlalchemy.engine import make_url

    u = make_url(url)
    if u.get_backend_name() == "sqlite" and u.database and u.database != ":memory:" \
            and not u.database.startswith("file:") and not Path(u.database).is_absolute():
        u = u.set(database=str(Path(u.database).resolve()))
    return u.render_as_string(hide_password=False)


def run_url(db: str | None) -> str:
    """``drawlab run``'s database URL, absolute: an existing SQLite file named plainly is taken
    as it is, without SQLAlchemy (so ``run --plan`` starts quickly); anything else goes
    through ``pipeline.store.db.resolve_url``, which checks it and says what is wrong."""
    from pipeline.store.defaults import sqlite_file_url
    from pipeline.store.readonly import direct_sqlite_file

    path = direct_sqlite_file(db)
    if path is not None:  # as _absolute_url writes it: a relative path resolved, an absolute one kept
        return sqlite_file_url(path if path.is_absolute() else path.resolve())
    from pipeline.store import db as dbmod

    return absolute_url(dbmod.resolve_url(db))


def _read_only_database(url: str) -> str | None:
    """Why a run cannot write the SQLite file ``url`` names (None: it can, or not SQLite)."""
    from pipeline.store.defaults import plain_sqlite_path, sqlite_unwritable

    path = plain_sqlite_path(url)
    why = None if path is None else sqlite_unwritable(path)
    if why is None:
        return None
    return (f"database {path} cannot be written: {why}; copy it to writable storage or give another --db "
            "(query, tests, schemes, report and export read it where it is)")


def _unwritable(folder: Path) -> str | None:
    """Why files cannot be written under ``folder`` (None if they can); creates it if missing."""
    import os
    import tempfile

    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        return f"is not writable ({exc.strerror or exc})"
    if not os.access(folder, os.W_OK):
        return "is not writable"
    return None


class _Progress:
    """A progress bar per step on a terminal, a line per finished step elsewhere."""

    def __init__(self, verbose: bool = False) -> None:
        self.bar = None
        self.verbose = verbose
        self.tasks: dict[str, object] = {}
        if sys.stdout.isatty():
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self.bar = Progress(TextColumn("{task.description:<8}"), BarColumn(), MofNCompleteColumn(),
                                TimeElapsedColumn(), TextColumn("{task.fields[last]}"))

    def __enter__(self):
        if self.bar:
            self.bar.start()
        return self

    def __exit__(self, *exc) -> None:
        if self.bar:
            self.bar.stop()

    def __call__(self, step: str, done: int, total: int, outcome) -> None:
        line = f"{outcome.subject} {outcome.status}"
        if self.bar is None:
            if outcome.status == "failed":  # its reason is printed once, in the summary
                _say(f"  {step:<7} [{done}/{total}] {line} (why: see FAILED in the summary below)")
            elif outcome.status != "skipped" or self.verbose:  # skips are counted in the summary
                _say(f"  {step:<7} [{done}/{total}] {line}: {outcome.reason}")
            for note in outcome.notes:  # as it happens: a Ctrl-C later does not take it back
                _say(f"  note: {note}")
            return
        for note in outcome.notes:
            self.bar.console.print(f"note: {note}", markup=False, highlight=False)
        if step not in self.tasks:
            self.tasks[step] = self.bar.add_task(step, total=total, last="")
        self.bar.update(self.tasks[step], completed=done, last=line)


def run_command(data: Path, db: str | None, out: Path, *, replace: bool, fit_unit: str, force: bool,
                dask: str | None, verbose: bool, show_plan: bool, laws: tuple[str, ...] | None) -> Launched:
    """`drawlab run` with checked options; the exit status (0, 1 when a test was refused or a
    step failed, 2 for an unusable data or output folder, 130 after Ctrl-C)."""
    from pipeline.labfiles.reader import find_test_folders

    if dask:
        from prefect_dask import DaskTaskRunner  # a missing extra is said before anything starts
    url = run_url(db)
    if not show_plan and (problem := _read_only_database(url)):
        _say(f"error: {problem}", err=True)
        return Launched(2)
    if not data.is_dir():
        _say(f"error: data folder {data} does not exist (looked for {data.resolve()}; give one with --data)", err=True)
        return Launched(2)
    if not any(True for _ in find_test_folders([data])):
        _say(f"error: no test folder found under {data.resolve()} (a test folder holds test.toml, "
             "markers.csv and draws.csv)", err=True)
        return Launched(1)
    from pipeline.run.plan import make_plan
    from pipeline.store.readonly import shown_url

    try:
        plan = make_plan(url, data.resolve(), out.resolve(), unit=fit_unit, force=force, untouched=show_plan,
                         laws=laws)
    except KeyboardInterrupt:  # the plan only reads
        _say("interrupted (Ctrl-C) while planning: nothing changed", err=True)
        return Launched(130)
    if show_plan:  # the make -n of drawlab: nothing written, not even the output folder
        _say(f"database: {shown_url(url)}; data: {data}; output: {out}")
        _say(plan.describe())
        return Launched(0)
    problem = _unwritable(out)
    if problem:
        _say(f"error: output folder {out} {problem} (choose another with --out)", err=True)
        return Launched(2)
    _say(f"database: {shown_url(url)}; data: {data}; output: {out}")
    if plan.empty:
        return Launched(run_without_tasks(url, out.resolve(), plan))
    import contextlib

    if not verbose:  # Prefect still logs everything to its API (the UI names each scheme)
        os.environ.setdefault("PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL", "WARNING")
    server = os.environ.get("PREFECT_API_URL")
    warm = None
    if not server:
        from pipeline.run.localserver import running_api_url

        if warm := running_api_url():  # `drawlab server start`: no server start per run
            server = os.environ["PREFECT_API_URL"] = warm  # the environment: Dask workers inherit it
    if not server and not verbose:
        # the temporary server may log a cancelled event flush as it stops at exit: a
        # shutdown race inside Prefect that loses nothing of ours; --verbose shows it
        os.environ.setdefault("PREFECT_LOGGING_SERVER_LEVEL", "CRITICAL")
    from pipeline.run.warm.protocol import CHILD_ENV

    warm_note = " (warm runner: drawlab server)" if os.environ.get(CHILD_ENV) else ""
    if warm and not warm_note:
        from pipeline.run.localserver import runner_record

        if (record := runner_record()) and not record[1]:
            warm_note = " (its warm runner has older code: drawlab server start renews it)"
    where = "server " + server + warm_note if server else "temporary local server (none running: see drawlab server)"
    _say(f"prefect: {where}")
    try:
        from pipeline.run import flows  # Prefect's imports take seconds
    except KeyboardInterrupt:
        _say("interrupted (Ctrl-C) before the run started: nothing recorded, nothing changed", err=True)
        return Launched(130)

    flow_fn = flows.drawlab_run
    if dask:
        runner = (DaskTaskRunner(cluster_kwargs={"n_workers": 2, "processes": True, "threads_per_worker": 1})
                  if dask == "local" else DaskTaskRunner(address=dask))
        flow_fn = flow_fn.with_options(task_runner=runner)
    # Ctrl-C: outside the temporary server, so the server outlives the stop being recorded
    with flows.stop_on_ctrl_c(url, out.resolve(), lambda m: _say(m, err=True), quiet=not verbose), \
            (contextlib.nullcontext() if server else flows.temporary_server()), _Progress(verbose) as progress:
        flows.PROGRESS_HOOKS.append(progress)
        try:
            result = flow_fn(data=str(data.resolve()), db_url=url, out=str(out.resolve()), replace=replace,
                             unit=fit_unit, force=force, plan=plan.to_dict(),
                             laws=None if laws is None else list(laws))
        finally:
            flows.PROGRESS_HOOKS.remove(progress)
    flows.close_engines()  # the database file alone now holds everything
    code = report_run(url, result)
    flows.drain_prefect_workers()  # the last logs and events are with the server now
    return Launched(code, exit_at_once=True)


def report_run(url: str, result: dict) -> int:
    """The run's summary and the fitted parameters on stdout; the exit code."""
    from pipeline.run.plan import scheme_fit_rows
    from pipeline.store.readonly import read_only_engine

    steps = result["steps"]
    if result.get("found_dead"):
        dead = result["found_dead"]
        _say(f"run{'s' if len(dead) > 1 else ''} {', '.join(map(str, dead))} had stopped without finishing "
                   "(process gone): recorded as interrupted")
    _say(run_summary(steps))
    summary_engine = read_only_engine(url)  # a writable engine would put the file back in WAL mode
    try:
        with summary_engine.connect() as connection:
            from sqlalchemy.orm import Session

            _say(summary_table(scheme_fit_rows(Session(connection)), steps))
    finally:
        summary_engine.dispose()
    failed = sum(s.status == "failed" for s in steps)
    _say(f"run {result['run_id']} {result['status']}: {failed} failed steps. "
               "Query the results with SQL, e.g. drawlab query \"SELECT * FROM scheme_fit\" (views: docs/views.md).")
    return 1 if failed else 0


def run_without_tasks(url: str, out: Path, plan) -> int:
    """An empty plan: the run and its skipped steps recorded in one transaction, no Prefect."""
    from pipeline.core.provenance import code_version
    from pipeline.core.tempfiles import remove_leftovers
    from pipeline.run.plan import at_head_without_alembic, write_last_run
    from pipeline.store import db as dbmod
    from pipeline.store.runlog import StepOutcome, last_run_text, record_run_without_tasks

    _say("prefect: not started (nothing changed)")
    steps = [StepOutcome(s.step, s.subject, "skipped", s.reason, 0.0) for s in plan.skipped]
    engine = dbmod.make_engine(url)
    try:
        if not at_head_without_alembic(engine):
            dbmod.upgrade_to_head(engine)
        try:
            with dbmod.session_factory(engine).begin() as session:
                run_id, status, dead = record_run_without_tasks(session, code_version(), steps, str(out))
        except KeyboardInterrupt:  # the transaction rolled back: no run recorded, nothing changed
            _say("interrupted (Ctrl-C): nothing recorded, nothing changed", err=True)
            return 130
    finally:
        dbmod.close_engine(engine)
    removed = remove_leftovers(out)
    try:
        write_last_run(out, last_run_text(run_id, status, steps))
    except OSError as exc:
        _say(f"warning: cannot write {out / 'report'}/last_run.txt: {exc}", err=True)
    return report_run(url, {"run_id": run_id, "status": status, "steps": steps, "found_dead": dead,
                             "removed": [str(p) for p in removed]})
