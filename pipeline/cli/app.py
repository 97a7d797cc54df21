"""The `drawlab` command line: the Typer app, its commands in order, and the error boundary.

The commands live one group per module beside this one and do argument handling only;
the work is done by the layers below.
"""

from __future__ import annotations

import os
import sys
from typing import Annotated

import typer

from pipeline import __version__
from pipeline.cli import bench, data, planning, results, run, server
from pipeline.cli.options import DrawlabCommand, DrawlabGroup

app = typer.Typer(
    cls=DrawlabGroup,  # a mistake in the options: one line, exit status 2
    rich_markup_mode=None,  # plain help: brackets in help texts stay text, paragraphs rewrap
    help=(
        "drawlab: ingest isolated draw tests, fit the two-zone stochastic-medium model, "
        "and publish the results.\n\nEvery command that touches the database brings it to "
        "the latest schema first. The database is `sqlite:///drawlab.db` in the working "
        "directory unless --db or the DRAWLAB_DB environment variable says otherwise."
    ),
    no_args_is_help=True,
    add_completion=False,
    context_settings={"max_content_width": 100},  # a wide terminal gets wider help (click's default: 80)
)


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


for command in (data.init, data.ingest, run.run, results.grid, results.query, results.export, results.tests,
                results.schemes, results.report, bench.bench):
    app.command(cls=DrawlabCommand)(command)
app.add_typer(server.server_app, name="server")
for command in (run.serve, data.simulate, planning.design, planning.forecast, planning.stope):
    app.command(cls=DrawlabCommand)(command)


def _unreachable(err: Exception):
    """A UserError for a failed connection (no statement ran yet), else None."""
    from sqlalchemy.exc import OperationalError

    from pipeline.core.errors import UserError

    if not isinstance(err, OperationalError) or err.statement is not None:
        return None
    reason = " ".join(str(err.orig).split()) if err.orig is not None else "connection failed"
    return UserError(f"cannot connect to the database given by --db or $DRAWLAB_DB: {reason}")


def entry() -> None:
    """The ``drawlab`` console script: ``app`` behind the error boundary.

    A ``pipeline.core.errors.UserError`` raised anywhere below, a missing optional extra and a
    file the user's options point at that cannot be written become one line on stderr
    (``error: ...``) and exit status 2; other exceptions are bugs and keep their traceback.
    """
    from pipeline.core.errors import USER_ERROR_EXIT, UserError, missing_extra, unwritable

    if sys.argv[1:2] == ["run"]:  # `drawlab server start`'s warm runner, when it can serve this run
        from pipeline.run.localserver import home
        from pipeline.run.warm.client import delegate

        if (code := delegate(sys.argv[1:], home())) is not None:
            sys.exit(code)
    try:
        app()
    except SystemExit:
        if run.EXIT_AT_ONCE:  # a run that used Prefect: all written, closed and sent; skip seconds of teardown
            from pipeline.store.db import close_all_engines

            close_all_engines()  # what the skipped exit would do: every SQLite file left self-contained
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(run.EXIT_AT_ONCE[-1])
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
