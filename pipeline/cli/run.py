"""`drawlab run` and `drawlab serve`: the pipeline, now or on a schedule."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from pipeline.cli.options import DbOption, FitUnitOption

#: Set by ``run`` once a flow's results are written and reported: ``pipeline.cli.app.entry``
#: then ends the process at once. Prefect, SciPy, xarray and matplotlib loaded make the
#: interpreter's own teardown take 1-3 s, for nothing (the database is closed, files are
#: renamed into place, the server has every log line and event).
EXIT_AT_ONCE: list[int] = []


def run(
    data: Annotated[Path, typer.Option("--data", metavar="DIR", help="Folder of test folders to ingest.")] = Path("sample_data"),
    db: DbOption = None,
    out: Annotated[Path, typer.Option("--out", metavar="DIR", help="Folder for grids and reports.")] = Path("out"),
    replace: Annotated[bool, typer.Option("--replace", help="Replace stored tests whose content changed.")] = False,
    fit_unit: FitUnitOption = "dm",
    force: Annotated[bool, typer.Option("--force", help="Re-analyse schemes even if their inputs are unchanged.")] = False,
    dask: Annotated[
        Optional[str],
        typer.Option("--dask", metavar="ADDRESS", help="Run per-scheme tasks on Dask: a scheduler ADDRESS, or 'local' for a local cluster."),
    ] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Show Prefect's own log lines too.")] = False,
    show_plan: Annotated[
        bool, typer.Option("--plan", help="Print what would run and why, and change nothing (no file, no row).")
    ] = False,
    models: Annotated[Optional[str], typer.Option(
        "--models", metavar="LAWS", help="Flow laws to compare, e.g. two_zone,one_zone,... (default: all of two_zone, one_zone, kinematic, "
                             "ellipse); two_zone, the default fit, is always fitted.")] = None,
) -> None:
    """The main job, as a Prefect flow: ingest DATA, fit every changed scheme, write grids and the report.

    First the plan, from content keys alone: unchanged inputs are skipped (and said so);
    when nothing changed, the run is recorded without starting Prefect. Otherwise the
    planned steps run as a Prefect flow, without a server (a temporary local one is
    started) or against the one PREFECT_API_URL names. Exit status 1 when any test was
    refused or any step failed.
    """
    from pipeline.core.names import chosen_laws

    try:
        laws = chosen_laws(models)
    except ValueError as exc:
        typer.echo(f"error: --models: {exc}", err=True)
        raise typer.Exit(2) from None
    from pipeline.run.launch import run_command

    launched = run_command(data, db, out, replace=replace, fit_unit=fit_unit, force=force, dask=dask, verbose=verbose,
                           show_plan=show_plan, laws=laws)
    if launched.exit_at_once:
        EXIT_AT_ONCE.append(launched.code)
    raise typer.Exit(launched.code)


def serve(
    inbox: Annotated[Path, typer.Option("--inbox", metavar="DIR", help="Folder where new test folders are dropped.")],
    cron: Annotated[str, typer.Option("--cron", metavar="CRON", help="When to run, as a cron expression (server time).")] = "0 2 * * *",
    db: DbOption = None,
    out: Annotated[Path, typer.Option("--out", metavar="DIR", help="Folder for grids and reports.")] = Path("out"),
    fit_unit: FitUnitOption = "dm",
) -> None:
    """Serve a scheduled deployment that ingests the inbox and runs the pipeline (blocks).

    Prefect schedules fire only with a real server: `drawlab server start`, or one of your
    own that PREFECT_API_URL names (e.g. http://127.0.0.1:4200/api). See deploy/ for
    example service units.
    """
    import os

    from pipeline.run.launch import absolute_url
    from pipeline.run.localserver import running_api_url
    from pipeline.store import db as dbmod

    if not os.environ.get("PREFECT_API_URL") and (warm := running_api_url()):
        os.environ["PREFECT_API_URL"] = warm  # `drawlab server start`
    if not os.environ.get("PREFECT_API_URL"):
        typer.echo("error: schedules need a running Prefect server: `drawlab server start`, or a server of "
                   "your own named by PREFECT_API_URL=http://HOST:4200/api (deploy/ has service units)", err=True)
        raise typer.Exit(2)
    inbox.mkdir(parents=True, exist_ok=True)
    url = absolute_url(dbmod.resolve_url(db))
    from pipeline.run import flows

    typer.echo(f"serving deployment drawlab-inbox/{flows.DEPLOYMENT_NAME} on cron {cron!r}: inbox {inbox}, "
               f"database {dbmod.display_url(url)}")
    try:
        stopped = flows.serve_inbox(str(inbox.resolve()), url, str(out.resolve()), cron, fit_unit)
    except KeyboardInterrupt:  # before Prefect's serve was there to catch it
        stopped = True
    if stopped:
        typer.echo("stopped serving (Ctrl-C)", err=True)
        raise typer.Exit(130)
