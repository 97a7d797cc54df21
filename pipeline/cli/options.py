"""What every command shares: common options, and the command classes behind the help pages
and the one-line usage errors.

``DrawlabGroup`` turns click's usage errors (an unknown option, a bad or missing value, an
unknown command) into one line on stderr, ``error: ...`` (``usage_line``), and exit status 2.
``DrawlabCommand`` writes a command's usage line and arguments with their metavars
(``PATH...``, not typer's ``{paths}...`` and ``<list[Path]>``). Every option that takes a
value has a metavar that says what to give (URL, DIR, FILE, N); flags have none.
"""

from __future__ import annotations

import contextlib
import difflib
import importlib
from collections.abc import Iterator
from typing import Annotated, Optional

import typer
from typer.core import TyperCommand, TyperGroup

DbOption = Annotated[
    Optional[str],
    typer.Option("--db", metavar="URL",
                 help="SQLAlchemy database URL (default: $DRAWLAB_DB or sqlite:///drawlab.db)."),
]


def _length_unit(value: str) -> str:
    from pipeline.core.units import LENGTH_UNITS

    if value not in LENGTH_UNITS:
        raise typer.BadParameter(f"{value!r} is not one of {', '.join(LENGTH_UNITS)}", param_hint="--fit-unit")
    return value


FitUnitOption = Annotated[
    str, typer.Option("--fit-unit", metavar="UNIT", callback=_length_unit,
                      help="Length unit the model parameters are fitted and stated in: mm|cm|dm|m.")
]


def scheme_label(ctx: typer.Context, param: typer.CallbackParam, value: str | None) -> str | None:
    """A ``--scheme`` (or LABEL) callback: the canonical label (``d55-w40`` is ``D55-W40``), the
    one rule of ``pipeline.core.names.require_scheme_label``; a BadParameter when it is none."""
    from pipeline.core.names import require_scheme_label

    if value is None:
        return None
    try:
        return require_scheme_label(value)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint=_param_name(param)) from None


CatalogFormat = Annotated[str, typer.Option("--format", metavar="FORMAT", help="table, csv or json.")]

#: click's exceptions, wherever this typer keeps its click (a copy of its own, or the click package)
_click_errors = importlib.import_module(typer.BadParameter.__module__)


def _sentence(text: str) -> str:
    """A message of click's or pydantic's as a clause of one line: no capital, no full stop."""
    text = " ".join(str(text).split()).rstrip(".")
    text = text.replace(". Did you mean", "; did you mean")
    return text[:1].lower() + text[1:] if text[1:2].islower() else text


def _argument_name(param) -> str:
    name = param.metavar or param.name.upper()
    return name + "..." if param.nargs != 1 else name


def _param_name(param) -> str:
    """How the user writes a parameter: its longest option name, or an argument's metavar."""
    if param is None:
        return "a value"
    if param.param_type_name == "option":
        return max(param.opts, key=len)
    return _argument_name(param)


def _close_options(typed: str, ctx) -> list[str]:
    """The command's options closest to a mistyped one (difflib on the names without dashes)."""
    names = [o for p in ctx.command.get_params(ctx) for o in (*p.opts, *p.secondary_opts) if o.startswith("--")]
    found = difflib.get_close_matches(typed.lstrip("-"), [n[2:] for n in names], n=2, cutoff=0.6)
    return ["--" + name for name in found]


def usage_line(err) -> str:
    """A click usage error as the one line after ``error: ``: the command, the option, what is wrong."""
    ctx = err.ctx  # None for a value missing after an option: the message names the option
    where = ctx.command_path if ctx is not None else None
    if isinstance(err, _click_errors.NoSuchOption) and where:
        close = _close_options(err.option_name, ctx)
        hint = f"; did you mean {' or '.join(close)}?" if close else f" (see {where} --help)"
        return f"{where} has no option {err.option_name}{hint}"
    if isinstance(err, _click_errors.MissingParameter) and where:
        return f"{where}: {_param_name(err.param)} is missing (see {where} --help)"
    if isinstance(err, _click_errors.BadParameter):
        hint = err.param_hint if err.param_hint is not None else _param_name(err.param)
        hint = hint if isinstance(hint, str) else " / ".join(hint)
        message = _sentence(err.message)
        errors = getattr(err.__cause__, "errors", None)  # typer's pydantic coercion knows the value given
        if callable(errors) and message.startswith("input should") and errors() \
                and (given := errors()[0].get("input")) is not None:
            message = f"{given!r} should{message[len('input should'):]}"
        return f"{hint}: {message}"
    return f"{where}: {_sentence(err.message)}" if where else _sentence(err.message)


@contextlib.contextmanager
def _one_line_usage_errors() -> Iterator[None]:
    try:
        yield
    except _click_errors.NoArgsIsHelpError:
        raise  # a group called alone shows its help
    except _click_errors.UsageError as err:
        typer.echo(f"error: {usage_line(err)}", err=True)
        raise typer.Exit(2) from None


class DrawlabGroup(TyperGroup):
    """A command group whose usage errors are one line (``usage_line``), exit status 2; the
    errors of its commands and sub-groups come through it too."""

    def make_context(self, *args, **kwargs):
        with _one_line_usage_errors():
            return super().make_context(*args, **kwargs)

    def invoke(self, ctx):
        with _one_line_usage_errors():
            return super().invoke(ctx)


class DrawlabCommand(TyperCommand):
    """A command whose usage line and argument list name arguments by their metavar
    (``drawlab ingest [OPTIONS] PATH...``)."""

    def collect_usage_pieces(self, ctx) -> list[str]:
        pieces = [self.options_metavar] if self.options_metavar else []
        for param in self.get_params(ctx):
            if param.param_type_name == "argument":
                name = _argument_name(param)
                pieces.append(name if param.required else f"[{name}]")
            else:
                pieces.extend(param.get_usage_pieces(ctx))
        return pieces

    def format_options(self, ctx, formatter) -> None:
        arguments, options = [], []
        for param in self.get_params(ctx):
            record = param.get_help_record(ctx)
            if record is None:
                continue
            if param.param_type_name == "argument":
                arguments.append((_argument_name(param), record[1]))
            else:
                options.append(record)
        for title, rows in (("Arguments", arguments), ("Options", options)):
            if rows:
                with formatter.section(title):
                    formatter.write_dl(rows)
