"""`drawlab server start|stop|status`: the warm Prefect server and its warm runner."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from pipeline.cli.options import DrawlabCommand, DrawlabGroup

server_app = typer.Typer(
    cls=DrawlabGroup,
    rich_markup_mode=None,
    help=(
        "A warm local Prefect server that `drawlab run` uses while it is up (127.0.0.1 only; state "
        "under ~/.local/share/drawlab/server or $DRAWLAB_SERVER_HOME). Without one each run starts "
        "a temporary server; worth it on a workstation that runs drawlab many times a day."
    ),
    no_args_is_help=True,
)


@server_app.command("start", cls=DrawlabCommand)
def server_start(
    port: Annotated[Optional[int], typer.Option("--port", metavar="PORT", help="TCP port (default 4200, or a free one).")] = None,
) -> None:
    """Start the server in the background unless it is up; prints where."""
    from pipeline.run.localserver import ServerError, start

    try:
        state, started = start(port)
    except ServerError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
    typer.echo(("started: " if started else "already running: ") + state.describe())
    typer.echo(_runner_line())


@server_app.command("stop", cls=DrawlabCommand)
def server_stop() -> None:
    """Stop the server (no server running is not an error)."""
    from pipeline.run.localserver import ServerError, stop

    try:
        state = stop()
    except ServerError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
    typer.echo(f"stopped the Prefect server (pid {state.pid})" if state else "no drawlab server was running")


@server_app.command("status", cls=DrawlabCommand)
def server_status() -> None:
    """Whether the server is up and answering; exit status 0 if so, 3 if not."""
    from pipeline.run.localserver import healthy, read_state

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
    from pipeline.run.localserver import runner_record

    record = runner_record()
    if record is None:
        return "warm runner: not running (drawlab server start starts it; runs still use the server)"
    pid, current = record
    if not current:
        return f"warm runner: pid {pid} has older drawlab code or packages: not used (drawlab server start renews it)"
    return f"warm runner: pid {pid} (drawlab run starts there, without seconds of imports)"
