"""The `drawlab` command line: a thin shell over the pipeline's functions."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from pipeline import __version__

app = typer.Typer(
    help=(
        "drawlab: ingest isolated draw tests, fit the two-zone stochastic-medium model, "
        "and publish the results.\n\nEvery command that touches the database brings it to "
        "the latest schema first. The database is `sqlite:///drawlab.db` in the working "
        "directory unless --db or the DRAWLAB_DB environment variable says otherwise."
    ),
    no_args_is_help=True,
    add_completion=False,
)

DbOption = Annotated[
    Optional[str],
    typer.Option("--db", help="SQLAlchemy database URL (default: $DRAWLAB_DB or sqlite:///drawlab.db)."),
]


def _version(value: bool) -> None:
    if value:
        typer.echo(f"drawlab {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    """drawlab command line."""


@app.command()
def init(db: DbOption = None) -> None:
    """Create the database, or bring it to the latest schema; nothing else."""
    from pipeline import db as dbmod

    url = dbmod.resolve_url(db)
    engine = dbmod.make_engine(url)
    try:
        dbmod.upgrade_to_head(engine)
    finally:
        engine.dispose()
    typer.echo(f"database at head: {dbmod.display_url(url)}")


@app.command()
def ingest(
    paths: Annotated[list[Path], typer.Argument(help="Test folders, or batch folders holding test folders (nested).")],
    db: DbOption = None,
    replace: Annotated[
        bool, typer.Option("--replace", help="Replace a stored test whose content changed (marks its results stale).")
    ] = False,
) -> None:
    """Validate and store recorded tests, each in its own transaction.

    A refused test is reported on stderr (test, file, line, field, reason) and recorded;
    the other tests are still stored. Plausibility warnings are printed one line each
    after their test and stored with it (view test_warning); they refuse nothing. Exit
    status 1 when anything was refused. The format: docs/format.md.
    """
    from pipeline import db as dbmod
    from pipeline.ingest import ingest_paths

    engine = dbmod.make_engine(dbmod.resolve_url(db))
    try:
        dbmod.upgrade_to_head(engine)
        outcomes = ingest_paths(
            engine, paths, replace=replace, echo=typer.echo, echo_err=lambda m: typer.echo(m, err=True)
        )
    finally:
        engine.dispose()
    refused = sum(o.status == "refused" for o in outcomes)
    raise typer.Exit(1 if refused else 0)


FitUnitOption = Annotated[
    str, typer.Option("--fit-unit", help="Length unit the model parameters are fitted and stated in: mm|cm|dm|m.")
]


def _summary_table(rows: list[dict], steps) -> str:
    """A Table 1-like summary of the stored default fits (rows of the scheme_fit view), as text.

    A rich table, one column per quantity with value ± standard error, a status column, and
    below it the message of every fit that is not ok. Without a terminal (a pipe, a log,
    a test) it is laid out 200 columns wide, so nothing wraps.
    """
    import io
    import shutil

    from rich import box
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    status = {s.subject: s.status for s in steps if s.step == "fit"}
    units = sorted({r["length_unit"] for r in rows}) or ["-"]
    unit = units[0] if len(units) == 1 else "L"
    table = Table(box=box.SIMPLE, title=Text(f"fitted parameters (lengths in {', '.join(units)}; value ± standard error)"),
                  title_justify="left", pad_edge=False)
    for name, justify in (("scheme", "left"), ("this run", "left"), ("status", "left"), (f"z_L [{unit}]", "right"),
                          ("alpha", "right"), (f"beta [{unit}^(2-alpha)]", "right"), ("r_A", "right"),
                          ("alpha1", "right"), (f"beta1 [{unit}^(2-alpha1)]", "right"), ("f", "right"),
                          ("r_B", "right"), ("sigma", "right")):
        table.add_column(Text(name), justify=justify, no_wrap=True)  # Text: "[mm]" is not markup

    def pm(row, name):
        value, se = row[name], row.get(f"{name}_se")
        if value is None:
            return "-"
        return f"{value:.3f} ± {se:.3f}" if se is not None else f"{value:.3f}"

    def num(value):
        return "-" if value is None else f"{value:.3f}"

    messages = []
    for r in rows:
        label = r["scheme"]
        source = "est" if r["z_l_source"] == "estimated" else "rec"
        table.add_row(label, status.get(label, "-"), r["status"], f"{num(r['z_l'])} {source}", pm(r, "alpha"),
                      pm(r, "beta"), num(r["r_a"]), pm(r, "alpha1"), pm(r, "beta1"), pm(r, "f"), num(r["r_b"]),
                      num(r["sigma"]))
        if r["status"] != "ok":
            messages.append(f"{label} ({r['status']}): {r.get('message') or 'no message recorded'}")
    width = shutil.get_terminal_size((200, 24)).columns if sys.stdout.isatty() else 200
    buffer = io.StringIO()
    console = Console(file=buffer, width=width, color_system=None, force_terminal=False, highlight=False)
    console.print(table)
    for message in messages:
        console.print(message, markup=False, soft_wrap=True)
    console.print("z_L: rec = mean of the tests' recorded z_demarcation, est = estimated from the markers")
    return "\n".join(line.rstrip() for line in buffer.getvalue().rstrip().splitlines())


def _absolute_url(url: str) -> str:
    """A SQLite URL with an absolute path, so tasks in other processes open the same file."""
    from sqlalchemy.engine import make_url

    u = make_url(url)
    if u.get_backend_name() == "sqlite" and u.database and u.database != ":memory:" \
            and not u.database.startswith("file:") and not Path(u.database).is_absolute():
        u = u.set(database=str(Path(u.database).resolve()))
    return u.render_as_string(hide_password=False)


def _run_url(db: str | None) -> str:
    """``drawlab run``'s database URL, absolute: an existing SQLite file named plainly is taken
    as it is, without SQLAlchemy (so ``run --plan`` starts quickly); anything else goes
    through ``pipeline.db.resolve_url``, which checks it and says what is wrong."""
    from pipeline.dbdefaults import sqlite_file_url
    from pipeline.query import direct_sqlite_file

    path = direct_sqlite_file(db)
    if path is not None:  # as _absolute_url writes it: a relative path resolved, an absolute one kept
        return sqlite_file_url(path if path.is_absolute() else path.resolve())
    from pipeline import db as dbmod

    return _absolute_url(dbmod.resolve_url(db))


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
                typer.echo(f"  {step:<7} [{done}/{total}] {line} (why: see FAILED in the summary below)")
            elif outcome.status != "skipped" or self.verbose:  # skips are counted in the summary
                typer.echo(f"  {step:<7} [{done}/{total}] {line}: {outcome.reason}")
            return
        if step not in self.tasks:
            self.tasks[step] = self.bar.add_task(step, total=total, last="")
        self.bar.update(self.tasks[step], completed=done, last=line)


def _run_summary(steps) -> str:
    """What ran, what was skipped and why, what failed."""
    from collections import Counter

    lines = ["steps:"]
    for step in ("ingest", "fit", "contour", "grid", "report"):
        mine = [s for s in steps if s.step == step]
        if not mine:
            continue
        counts = Counter(s.status for s in mine)
        lines.append(f"  {step:<8}" + ", ".join(f"{counts[k]} {k}" for k in ("ran", "skipped", "failed") if counts[k]))
        reasons = Counter(s.reason for s in mine if s.status == "skipped")
        for reason, n in reasons.most_common(3):
            lines.append(f"{'':<12}skipped x{n}: {reason}")
        for s in mine:
            if s.status == "failed":  # the one place a failure's reason is printed
                reason = s.reason.removeprefix(f"{s.subject}: ")
                lines.append(f"{'':<12}FAILED {s.subject}: {reason}")
    return "\n".join(lines)


@app.command()
def run(
    data: Annotated[Path, typer.Option("--data", help="Folder of test folders to ingest.")] = Path("sample_data"),
    db: DbOption = None,
    out: Annotated[Path, typer.Option("--out", help="Folder for grids and reports.")] = Path("out"),
    replace: Annotated[bool, typer.Option("--replace", help="Replace stored tests whose content changed.")] = False,
    fit_unit: FitUnitOption = "dm",
    force: Annotated[bool, typer.Option("--force", help="Re-analyse schemes even if their inputs are unchanged.")] = False,
    dask: Annotated[
        Optional[str],
        typer.Option("--dask", help="Run per-scheme tasks on Dask: a scheduler ADDRESS, or 'local' for a local cluster."),
    ] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Show Prefect's own log lines too.")] = False,
    show_plan: Annotated[
        bool, typer.Option("--plan", help="Print what would run and why, and change nothing (no file, no row).")
    ] = False,
    models: Annotated[Optional[str], typer.Option(
        "--models", help="Flow laws to compare, e.g. two_zone,one_zone,... (default: all of two_zone, one_zone, kinematic, "
                             "ellipse); two_zone, the default fit, is always fitted.")] = None,
) -> None:
    """The main job, as a Prefect flow: ingest DATA, fit every changed scheme, write grids and the report.

    First the plan, from content keys alone: unchanged inputs are skipped (and said so);
    when nothing changed, the run is recorded without starting Prefect. Otherwise the
    planned steps run as a Prefect flow, without a server (a temporary local one is
    started) or against the one PREFECT_API_URL names. Exit status 1 when any test was
    refused or any step failed.
    """
    from pipeline.labformat import LENGTH_UNITS, find_test_folders  # the fit units too, without scipy

    if fit_unit not in LENGTH_UNITS:
        raise typer.BadParameter(f"{fit_unit!r} is not one of {', '.join(LENGTH_UNITS)}", param_hint="--fit-unit")
    from pipeline.law_names import chosen_laws

    try:
        laws = chosen_laws(models)
    except ValueError as exc:
        typer.echo(f"error: --models: {exc}", err=True)
        raise typer.Exit(2) from None
    if dask:
        from prefect_dask import DaskTaskRunner  # a missing extra is said before anything starts
    url = _run_url(db)
    if not data.is_dir():
        typer.echo(f"error: data folder {data} does not exist (looked for {data.resolve()}; give one with --data)",
                   err=True)
        raise typer.Exit(2)
    if not any(True for _ in find_test_folders([data])):
        typer.echo(f"error: no test folder found under {data.resolve()} (a test folder holds test.toml, "
                   "markers.csv and draws.csv)", err=True)
        raise typer.Exit(1)
    from pipeline.dbread import shown_url
    from pipeline.plan import make_plan

    try:
        plan = make_plan(url, data.resolve(), out.resolve(), unit=fit_unit, force=force, untouched=show_plan,
                         laws=laws)
    except KeyboardInterrupt:  # the plan only reads
        typer.echo("interrupted (Ctrl-C) while planning: nothing changed", err=True)
        raise typer.Exit(130) from None
    if show_plan:  # the make -n of drawlab: nothing written, not even the output folder
        typer.echo(f"database: {shown_url(url)}; data: {data}; output: {out}")
        typer.echo(plan.describe())
        raise typer.Exit(0)
    problem = _unwritable(out)
    if problem:
        typer.echo(f"error: output folder {out} {problem} (choose another with --out)", err=True)
        raise typer.Exit(2)
    typer.echo(f"database: {shown_url(url)}; data: {data}; output: {out}")
    if plan.empty:
        raise typer.Exit(_run_without_tasks(url, out.resolve(), plan))
    import contextlib
    import os

    if not verbose:  # Prefect still logs everything to its API (the UI names each scheme)
        os.environ.setdefault("PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL", "WARNING")
    server = os.environ.get("PREFECT_API_URL")
    warm = None
    if not server:
        from pipeline.localserver import running_api_url

        if warm := running_api_url():  # `drawlab server start`: no server start per run
            server = os.environ["PREFECT_API_URL"] = warm  # the environment: Dask workers inherit it
    if not server and not verbose:
        # the temporary server may log a cancelled event flush as it stops at exit: a
        # shutdown race inside Prefect that loses nothing of ours; --verbose shows it
        os.environ.setdefault("PREFECT_LOGGING_SERVER_LEVEL", "CRITICAL")
    from pipeline.warmrun import CHILD_ENV

    warm_note = " (warm runner: drawlab server)" if os.environ.get(CHILD_ENV) else ""
    if warm and not warm_note:
        from pipeline.localserver import runner_record

        if (record := runner_record()) and not record[1]:
            warm_note = " (its warm runner has older code: drawlab server start renews it)"
    typer.echo(f"prefect: {'server ' + server + warm_note if server else 'temporary local server (none running: see drawlab server)'}")
    from pipeline import flows

    flow_fn = flows.drawlab_run
    if dask:
        runner = (DaskTaskRunner(cluster_kwargs={"n_workers": 2, "processes": True, "threads_per_worker": 1})
                  if dask == "local" else DaskTaskRunner(address=dask))
        flow_fn = flow_fn.with_options(task_runner=runner)
    # Ctrl-C: outside the temporary server, so the server outlives the stop being recorded
    with flows.stop_on_ctrl_c(url, out.resolve(), lambda m: typer.echo(m, err=True), quiet=not verbose), \
            (contextlib.nullcontext() if server else flows.temporary_server()), _Progress(verbose) as progress:
        flows.PROGRESS_HOOKS.append(progress)
        try:
            result = flow_fn(data=str(data.resolve()), db_url=url, out=str(out.resolve()), replace=replace,
                             unit=fit_unit, force=force, plan=plan.to_dict(),
                             laws=None if laws is None else list(laws))
        finally:
            flows.PROGRESS_HOOKS.remove(progress)
    flows.close_engines()  # the database file alone now holds everything
    code = _report_run(url, result)
    flows.drain_prefect_workers()  # the last logs and events are with the server now
    _EXIT_AT_ONCE.append(code)
    raise typer.Exit(code)


def _report_run(url: str, result: dict) -> int:
    """The run's summary and the fitted parameters on stdout; the exit code."""
    from pipeline import db as dbmod
    from pipeline.plan import scheme_fit_rows

    steps = result["steps"]
    if result.get("found_dead"):
        dead = result["found_dead"]
        typer.echo(f"run{'s' if len(dead) > 1 else ''} {', '.join(map(str, dead))} had stopped without finishing "
                   "(process gone): recorded as interrupted")
    typer.echo(_run_summary(steps))
    summary_engine = dbmod.make_engine(url)
    try:
        with summary_engine.connect() as connection:
            from sqlalchemy.orm import Session

            typer.echo(_summary_table(scheme_fit_rows(Session(connection)), steps))
    finally:
        summary_engine.dispose()
    failed = sum(s.status == "failed" for s in steps)
    typer.echo(f"run {result['run_id']} {result['status']}: {failed} failed steps. "
               "Query the results with SQL, e.g. drawlab query \"SELECT * FROM scheme_fit\" (views: docs/views.md).")
    return 1 if failed else 0


def _run_without_tasks(url: str, out: Path, plan) -> int:
    """An empty plan: the run and its skipped steps recorded in one transaction, no Prefect."""
    from pipeline import db as dbmod
    from pipeline.plan import at_head_without_alembic, write_last_run
    from pipeline.provenance import code_version
    from pipeline.runlog import StepOutcome, last_run_text, record_run_without_tasks
    from pipeline.tempfiles import remove_leftovers

    typer.echo("prefect: not started (nothing changed)")
    steps = [StepOutcome(s.step, s.subject, "skipped", s.reason, 0.0) for s in plan.skipped]
    engine = dbmod.make_engine(url)
    try:
        if not at_head_without_alembic(engine):
            dbmod.upgrade_to_head(engine)
        try:
            with dbmod.session_factory(engine).begin() as session:
                run_id, status, dead = record_run_without_tasks(session, code_version(), steps)
        except KeyboardInterrupt:  # the transaction rolled back: no run recorded, nothing changed
            typer.echo("interrupted (Ctrl-C): nothing recorded, nothing changed", err=True)
            return 130
    finally:
        dbmod.close_engine(engine)
    removed = remove_leftovers(out)
    try:
        write_last_run(out, last_run_text(run_id, status, steps))
    except OSError as exc:
        typer.echo(f"warning: cannot write {out / 'report'}/last_run.txt: {exc}", err=True)
    return _report_run(url, {"run_id": run_id, "status": status, "steps": steps, "found_dead": dead,
                             "removed": [str(p) for p in removed]})


@app.command()
def grid(
    scheme: Annotated[
        Optional[str], typer.Option("--scheme", help="Scheme label such as D55-W40 (default: every fitted scheme).")
    ] = None,
    scene: Annotated[Optional[Path], typer.Option("--scene", help="TOML file describing the grid (docs/grids.md).")] = None,
    db: DbOption = None,
    out: Annotated[Path, typer.Option("--out", help="Grids go to OUT/grids/.")] = Path("out"),
    x_count: Annotated[Optional[int], typer.Option(help="Cells along x (overrides the scene).")] = None,
    z_count: Annotated[Optional[int], typer.Option(help="Cells along z (overrides the scene).")] = None,
    variables: Annotated[
        Optional[str], typer.Option(help="Comma-separated: log_discharge,zone,velocity_x,velocity_z,iez.")
    ] = None,
    heights: Annotated[Optional[str], typer.Option(help="Comma-separated draw heights for IEZ outlines (fit unit).")] = None,
) -> None:
    """Write the theoretical grid (CF netCDF) of fitted schemes; unchanged files are left alone."""
    from pipeline.gridstore import grid_command

    overrides = {"x_count": x_count, "z_count": z_count}
    if variables:
        overrides["variables"] = tuple(v.strip() for v in variables.split(",") if v.strip())
    if heights:
        try:
            overrides["heights"] = tuple(float(v) for v in heights.split(","))
        except ValueError:
            raise typer.BadParameter(f"{heights!r} is not a list of numbers", param_hint="--heights") from None
    raise typer.Exit(grid_command(scheme, scene, db, out, **{k: v for k, v in overrides.items() if v is not None}))


@app.command()
def query(
    sql: Annotated[Optional[str], typer.Argument(help="One read-only SQL statement; omit to list the views.")] = None,
    db: DbOption = None,
    fmt: Annotated[str, typer.Option("--format", help="table, csv or json.")] = "table",
    timeout: Annotated[
        float, typer.Option("--timeout", min=0.0, help="Stop the query after this many seconds (0: no limit).")
    ] = 30.0,
) -> None:
    """Run one read-only SQL query on the results (writes, ATTACH, PRAGMA and a second statement are refused).

    Exit status 0 done, 1 the database reported an error, 2 refused or stopped at --timeout.
    """
    from pipeline.query import query_command

    raise typer.Exit(query_command(sql, db, fmt, timeout_s=timeout))


@app.command()
def export(
    fmt: Annotated[str, typer.Option("--format", help="csv, parquet or netcdf.")] = "csv",
    out: Annotated[Path, typer.Option("--out", help="Exports go to OUT/export/FORMAT/.")] = Path("out"),
    db: DbOption = None,
) -> None:
    """Export fits, marker discharges, IEZ points and agreement as tidy tables, plus every grid as a netCDF group."""
    from pipeline.export import export_command

    raise typer.Exit(export_command(fmt, out, db))


CatalogFormat = Annotated[str, typer.Option("--format", help="table, csv or json.")]


def _catalog_cell(value) -> str:
    if value is None:
        return ""
    return format(value, ".6g") if isinstance(value, float) else str(value)


def _render_sections(sections, fmt: str) -> None:
    """Sections of pipeline.catalog as rich tables, CSV (``# title`` before each when several) or JSON."""
    import json

    from pipeline.query import _plain, write_rows

    if fmt == "json":
        data = {s.title: (s.as_dicts()[0] if s.record else s.as_dicts()) for s in sections}
        out = next(iter(data.values())) if len(sections) == 1 else data
        typer.echo(json.dumps(out, indent=1, default=_plain))
    elif fmt == "csv":
        for i, section in enumerate(sections):
            if len(sections) > 1:
                sys.stdout.write(("\n" if i else "") + f"# {section.title}\n")
            write_rows(list(section.columns), list(section.rows), "csv", sys.stdout)
    elif not sys.stdout.isatty():  # a pipe or a file: plain aligned text, nothing cut to a width
        for i, section in enumerate(sections):
            sys.stdout.write(("\n" if i else "") + f"{section.title}\n")
            if section.record:
                width = max(len(c) for c in section.columns)
                for name, value in zip(section.columns, section.rows[0]):
                    sys.stdout.write(f"  {name.ljust(width)}  {_catalog_cell(value)}".rstrip() + "\n")
            else:
                write_rows(list(section.columns), list(section.rows), "table", sys.stdout)
    else:
        from rich.console import Console
        from rich.table import Table

        console = Console()
        for section in sections:
            table = Table(title=section.title, title_justify="left")
            if section.record:
                table.add_column("field")
                table.add_column("value", overflow="fold")
                for name, value in zip(section.columns, section.rows[0]):
                    table.add_row(name, _catalog_cell(value))
            else:
                for name in section.columns:
                    numeric = all(isinstance(r[section.columns.index(name)], (int, float)) for r in section.rows
                                  if r[section.columns.index(name)] is not None)
                    table.add_column(name, justify="right" if numeric and section.rows else "left")
                for row in section.rows:
                    table.add_row(*(_catalog_cell(v) for v in row))
                table.caption = f"{len(section.rows)} row{'s' if len(section.rows) != 1 else ''}"
            console.print(table)


def _catalog(read, db: str | None, fmt: str) -> int:
    """Run ``read(session)`` on a read-only session and render its sections; the exit code."""
    from sqlalchemy import text
    from sqlalchemy.exc import SQLAlchemyError
    from sqlalchemy.orm import Session

    from pipeline.catalog import CatalogError
    from pipeline.db import display_url, resolve_url
    from pipeline.query import FORMATS, read_only_engine

    if fmt not in FORMATS:
        typer.echo(f"error: unknown format {fmt!r}; known: {', '.join(FORMATS)}", err=True)
        return 2
    url = resolve_url(db)
    try:
        engine = read_only_engine(url)
    except (FileNotFoundError, ValueError) as exc:
        typer.echo(f"error: {exc}", err=True)
        return 2
    try:
        with Session(engine) as session:
            if engine.dialect.name != "sqlite":
                session.execute(text("SET TRANSACTION READ ONLY"))
            sections = read(session)
            session.rollback()
    except CatalogError as exc:
        typer.echo(f"error: {exc}", err=True)
        return 2
    except SQLAlchemyError as exc:
        typer.echo(f"error: reading {display_url(url)} failed: {exc}", err=True)
        return 1
    finally:
        engine.dispose()
    _render_sections(sections if isinstance(sections, list) else [sections], fmt)
    return 0


@app.command()
def tests(
    test_id: Annotated[Optional[str], typer.Argument(help="One test's detail, e.g. D55-W40-R1.")] = None,
    db: DbOption = None,
    fmt: CatalogFormat = "table",
) -> None:
    """List the stored tests (markers, drawn, steps, total mass, stale, warnings), or show one test."""
    from pipeline import catalog

    raise typer.Exit(_catalog(lambda s: catalog.describe_test(s, test_id) if test_id else catalog.list_tests(s),
                              db, fmt))


@app.command()
def schemes(
    label: Annotated[Optional[str], typer.Argument(help="One scheme's detail, e.g. D55-W40.")] = None,
    db: DbOption = None,
    fmt: CatalogFormat = "table",
) -> None:
    """List the schemes (tests, default fit status, z_L and its source, last analysed), or show one."""
    from pipeline import catalog

    raise typer.Exit(_catalog(lambda s: catalog.describe_scheme(s, label) if label else catalog.list_schemes(s),
                              db, fmt))


@app.command()
def report(
    out: Annotated[Path, typer.Option("--out", help="The report goes to OUT/report/.")] = Path("out"),
    db: DbOption = None,
) -> None:
    """Write the HTML and Markdown report: Table 1 beside the paper, IEZ figures, residuals, provenance.

    OUT/report/report.html is self-contained (figures inline); report.md links the same
    figures in OUT/report/figures/. It also lists refused inputs, ingest warnings, suspect
    markers and skipped steps. Reads the database only.
    """
    from pipeline.report import report_command

    raise typer.Exit(report_command(out, db))


@app.command()
def bench(
    quick: Annotated[bool, typer.Option("--quick", help="A short run of every case but the pipeline: 35-40 s on a loaded 2-core machine.")] = False,
    case: Annotated[
        Optional[list[str]],
        typer.Option("--case", help="Run only this case (repeatable): discharge, outline, fit, scaling, pipeline, forecast, design, "
                     "and scale (only when asked: minutes of drawlab runs on 30 and 100 simulated schemes)."),
    ] = None,
    json_path: Annotated[Optional[Path], typer.Option("--json", help="Write the rows as JSON here.")] = None,
    out: Annotated[Path, typer.Option("--out", help="Folder for the PNG plots.")] = Path("out/bench"),
    scale_sizes: Annotated[Optional[str], typer.Option(
        "--scale-sizes", help="The scale case's numbers of schemes, e.g. 30,100 (--quick: 6,12).")] = None,
) -> None:
    """Benchmark run time against error: discharge, outline, fit, scaling, and the pipeline's runs.

    Tables go to the terminal, the rows to OUT/bench.json (or --json) and one plot per case
    to OUT/bench_CASE.png; OUT is out/bench unless --out says otherwise. The pipeline case
    (cold, no-op and one changed test, each a whole `drawlab run`) takes a few minutes, so
    --quick leaves it out unless --case pipeline asks for it.
    """
    from pipeline.bench import CASES, DEFAULT_CASES
    from pipeline.bench import main as bench_main
    from pipeline.bench_scale import parse_sizes
    from pipeline.errors import UserError

    unknown = [c for c in case or () if c not in CASES]
    if unknown:
        raise UserError(f"--case {unknown[0]!r} is not one of {', '.join(CASES)}")
    try:
        sizes = parse_sizes(scale_sizes) if scale_sizes else None
    except ValueError as exc:
        raise UserError(f"--scale-sizes: {exc}") from None
    cases = tuple(case) if case else tuple(c for c in DEFAULT_CASES if not (quick and c == "pipeline"))
    raise typer.Exit(bench_main(quick=quick, json_path=json_path, out=out, cases=cases, scale_sizes=sizes))


server_app = typer.Typer(
    help=(
        "A warm local Prefect server that `drawlab run` uses while it is up (127.0.0.1 only; state "
        "under ~/.local/share/drawlab/server or $DRAWLAB_SERVER_HOME). Without one each run starts "
        "a temporary server; worth it on a workstation that runs drawlab many times a day."
    ),
    no_args_is_help=True,
)
app.add_typer(server_app, name="server")


@server_app.command("start")
def server_start(
    port: Annotated[Optional[int], typer.Option("--port", help="TCP port (default 4200, or a free one).")] = None,
) -> None:
    """Start the server in the background unless it is up; prints where."""
    from pipeline.localserver import ServerError, start

    try:
        state, started = start(port)
    except ServerError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
    typer.echo(("started: " if started else "already running: ") + state.describe())
    typer.echo(_runner_line())


@server_app.command("stop")
def server_stop() -> None:
    """Stop the server (no server running is not an error)."""
    from pipeline.localserver import ServerError, stop

    try:
        state = stop()
    except ServerError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
    typer.echo(f"stopped the Prefect server (pid {state.pid})" if state else "no drawlab server was running")


@server_app.command("status")
def server_status() -> None:
    """Whether the server is up and answering; exit status 0 if so, 3 if not."""
    from pipeline.localserver import healthy, read_state

    state = read_state()
    if state is None:
        typer.echo("not running (drawlab run starts a temporary server; `drawlab server start` keeps one warm)")
        raise typer.Exit(3)
    if not healthy(state.api_url):
        typer.echo(f"not answering: pid {state.pid} at {state.api_url} (starting, or stuck: drawlab server stop)")
        raise typer.Exit(3)
    typer.echo(state.describe())
    typer.echo(_runner_line())


def _runner_line() -> str:
    from pipeline.localserver import runner_record

    record = runner_record()
    if record is None:
        return "warm runner: not running (drawlab server start starts it; runs still use the server)"
    pid, current = record
    if not current:
        return f"warm runner: pid {pid} has older drawlab code or packages: not used (drawlab server start renews it)"
    return f"warm runner: pid {pid} (drawlab run starts there, without seconds of imports)"


@app.command()
def serve(
    inbox: Annotated[Path, typer.Option("--inbox", help="Folder where new test folders are dropped.")],
    cron: Annotated[str, typer.Option("--cron", help="When to run, as a cron expression (server time).")] = "0 2 * * *",
    db: DbOption = None,
    out: Annotated[Path, typer.Option("--out", help="Folder for grids and reports.")] = Path("out"),
    fit_unit: FitUnitOption = "dm",
) -> None:
    """Serve a scheduled deployment that ingests the inbox and runs the pipeline (blocks).

    Prefect schedules fire only with a real server: `drawlab server start`, or one of your
    own that PREFECT_API_URL names (e.g. http://127.0.0.1:4200/api). See deploy/ for
    example service units.
    """
    import os

    from pipeline import db as dbmod

    from pipeline.localserver import running_api_url

    if not os.environ.get("PREFECT_API_URL") and (warm := running_api_url()):
        os.environ["PREFECT_API_URL"] = warm  # `drawlab server start`
    if not os.environ.get("PREFECT_API_URL"):
        typer.echo("error: schedules need a running Prefect server: `drawlab server start`, or a server of "
                   "your own named by PREFECT_API_URL=http://HOST:4200/api (deploy/ has service units)", err=True)
        raise typer.Exit(2)
    inbox.mkdir(parents=True, exist_ok=True)
    url = _absolute_url(dbmod.resolve_url(db))
    from pipeline import flows

    typer.echo(f"serving deployment drawlab-inbox/{flows.DEPLOYMENT_NAME} on cron {cron!r}: inbox {inbox}, "
               f"database {dbmod.display_url(url)}")
    flows.serve_inbox(str(inbox.resolve()), url, str(out.resolve()), cron, fit_unit)


@app.command()
def simulate(
    out: Annotated[Path, typer.Argument(help="Folder to write the batch into (created if missing).")],
    preset: Annotated[str, typer.Option(help="Schemes to simulate: 'table1' (the paper's six schemes).")] = "table1",
    repetitions: Annotated[int, typer.Option(min=1, help="Tests per scheme.")] = 3,
    seed: Annotated[int, typer.Option(help="Seed of every random stream.")] = 2018,
    sigma: Annotated[float, typer.Option(min=0.0, help="Log-normal scatter of each marker's discharge.")] = 0.12,
    step_mass: Annotated[float, typer.Option(min=1e-6, help="Nominal mass of a draw step \\[kg].")] = 2.0,
    step_cv: Annotated[float, typer.Option(min=0.0, help="Log-normal scatter of a step's mass.")] = 0.05,
    scheme: Annotated[
        Optional[list[str]],
        typer.Option(
            help="Custom scheme 'dip_deg,width_mm,alpha,beta,alpha1,beta1,f,z_l' with lengths in dm "
            "(repeatable; replaces the preset)."
        ),
    ] = None,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace test folders that already exist (refused otherwise).")
    ] = False,
) -> None:
    """Write synthetic tests in the lab's format from known parameters (seeded, byte-reproducible).

    An existing test folder of the same name is never replaced without --overwrite: the
    command then writes nothing and exits with status 2.
    """
    from pipeline import simulate as sim
    from pipeline.theory import TwoZoneParams

    if scheme:
        specs = []
        for text in scheme:
            try:
                d, w, a, b, a1, b1, f, zl = (float(v) for v in text.split(","))
                specs.append(sim.SchemeSpec(d, w, TwoZoneParams(a, b, a1, b1, f, zl, d)))
            except ValueError as exc:
                raise typer.BadParameter(f"{text!r}: {exc}", param_hint="--scheme") from None
    elif preset == "table1":
        specs = sim.table1_schemes()
    else:
        raise typer.BadParameter(f"unknown preset {preset!r} (known: table1)", param_hint="--preset")
    layout = sim.with_layout(sim.Layout(), sigma=sigma, step_mass_kg=step_mass, step_mass_cv=step_cv)
    try:
        folders = sim.simulate_batch(out, specs, repetitions=repetitions, seed=seed, layout=layout,
                                     overwrite=overwrite)
    except sim.ExistingTestFolder as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo(f"wrote {len(folders)} tests of {len(specs)} schemes to {out} (truth in {out / 'TRUTH.csv'})")


@app.command()
def design(
    scheme: Annotated[str, typer.Option("--scheme", help="The scheme, e.g. D55-W40 (drawlab schemes lists them).")],
    layout: Annotated[
        Optional[list[Path]], typer.Option("--layout", help="A layout file (TOML, docs/design.md); repeatable.")
    ] = None,
    target: Annotated[
        Optional[list[str]], typer.Option("--target", help="NAME=REL_SE, e.g. alpha1=0.10 for 10 %; repeatable.")
    ] = None,
    budget_markers: Annotated[
        Optional[int], typer.Option("--budget-markers", help="Markers a test of the greedy design may hold.")
    ] = None,
    db: DbOption = None,
    out: Annotated[Path, typer.Option("--out", help="The figure goes to OUT/design/.")] = Path("out"),
) -> None:
    """Predicted standard errors of the default fit for the layout as tested and proposed layouts.

    From the expected information of the default fit's likelihood at the scheme's fitted
    parameters (or a layout's [parameters]). Also a greedy choice of marker positions
    (D-optimal, or A-optimal on the --target parameters), the repetitions and the largest
    step mass that reach the targets. Rows in the view design_prediction; figure
    OUT/design/design_SCHEME.png. See docs/design.md.
    """
    from pipeline.design.command import design_command

    raise typer.Exit(design_command(scheme, list(layout or ()), list(target or ()), budget_markers, db, out,
                                    echo=typer.echo))


@app.command()
def forecast(
    scheme: Annotated[str, typer.Option("--scheme", help="Scheme label such as D55-W40.")],
    geometry: Annotated[
        Optional[Path], typer.Option("--geometry", help="Ore geometry TOML (docs/forecast.md); default: the scheme's band.")
    ] = None,
    db: DbOption = None,
    out: Annotated[Path, typer.Option("--out", help="The netCDF goes to OUT/forecast/.")] = Path("out"),
    draws: Annotated[int, typer.Option("--draws", help="Points of the curves.")] = 400,
    samples: Annotated[int, typer.Option("--samples", help="Parameter samples for the 5/50/95 % bands (0: none).")] = 200,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the parameter samples.")] = 0,
) -> None:
    """Ore recovery and dilution against the drawn quantity, from the scheme's default fit (docs/forecast.md)."""
    from pipeline.forecast_store import forecast_command

    raise typer.Exit(forecast_command(scheme, geometry, db, out, draws=draws, samples=samples, seed=seed,
                                      echo=typer.echo))


def _unreachable(err: Exception):
    """A UserError for a failed connection (no statement ran yet), else None."""
    from sqlalchemy.exc import OperationalError

    from pipeline.errors import UserError

    if not isinstance(err, OperationalError) or err.statement is not None:
        return None
    reason = " ".join(str(err.orig).split()) if err.orig is not None else "connection failed"
    return UserError(f"cannot connect to the database given by --db or $DRAWLAB_DB: {reason}")


#: Set by ``run`` once a flow's results are written and reported: ``entry`` then ends the
#: process at once. Prefect, SciPy, xarray and matplotlib loaded make the interpreter's own
#: teardown take 1-3 s, for nothing (the database is closed, files are renamed into place,
#: the server has every log line and event).
_EXIT_AT_ONCE: list[int] = []


def entry() -> None:
    """The ``drawlab`` console script: ``app`` behind the error boundary.

    A ``pipeline.errors.UserError`` raised anywhere below, a missing optional extra and a
    file the user's options point at that cannot be written become one line on stderr
    (``error: ...``) and exit status 2; other exceptions are bugs and keep their traceback.
    """
    from pipeline.errors import USER_ERROR_EXIT, UserError, missing_extra, unwritable

    if sys.argv[1:2] == ["run"]:  # `drawlab server start`'s warm runner, when it can serve this run
        from pipeline.localserver import home
        from pipeline.warmrun import delegate

        if (code := delegate(sys.argv[1:], home())) is not None:
            sys.exit(code)
    try:
        app()
    except SystemExit:
        if _EXIT_AT_ONCE:  # a run that used Prefect: all written, closed and sent; skip seconds of teardown
            from pipeline.db import close_all_engines

            close_all_engines()  # what the skipped exit would do: every SQLite file left self-contained
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(_EXIT_AT_ONCE[-1])
        raise
    except UserError as err:
        problem = err
    except ImportError as err:
        if (problem := missing_extra(err)) is None:
            raise
    except OSError as err:
        if (problem := unwritable(err)) is None:
            raise
    except Exception as err:  # a database that cannot be reached is the user's to fix
        if (problem := _unreachable(err)) is None:
            raise
    else:
        return
    typer.echo(f"error: {problem}", err=True)
    sys.exit(USER_ERROR_EXIT)


if __name__ == "__main__":  # pragma: no cover
    entry()
