"""The command line's own pages and mistakes: every usage error is one line `error: ...` with
exit status 2 (a close option named), and every help page reads as written (metavars that
say what to give, brackets kept)."""

from __future__ import annotations

import re

import pytest
import typer.main
from typer.testing import CliRunner

from pipeline.cli import app
from tests.test_cli_errors import assert_one_line_error, run_cli


def command_paths() -> list[tuple[str, ...]]:
    """Every command and group of `drawlab`, as the words that call it."""
    def walk(command, path):
        yield path, command
        for name, sub in getattr(command, "commands", {}).items():
            yield from walk(sub, (*path, name))

    return [path for path, _ in walk(typer.main.get_command(app), ())]


def command_of(path: tuple[str, ...]):
    command = typer.main.get_command(app)
    for name in path:
        command = command.commands[name]
    return command


def invoke(*args: str):
    return CliRunner().invoke(app, list(args), prog_name="drawlab")


def one_line(result) -> str:
    assert result.exit_code == 2, (result.exit_code, result.output)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert not result.stdout, result.stdout
    return lines[0]


@pytest.mark.parametrize("path", command_paths(), ids=lambda p: " ".join(p) or "drawlab")
def test_every_command_refuses_an_unknown_option_in_one_line(path):
    line = one_line(invoke(*path, "--bogus"))
    where = " ".join(("drawlab", *path))
    assert line == f"error: {where} has no option --bogus (see {where} --help)"


@pytest.mark.parametrize("args, expected", [
    (["run", "--fit-units", "dm"], "error: drawlab run has no option --fit-units; did you mean --fit-unit?"),
    (["forecast", "--scheme", "D55-W40", "--sample", "3"],
     "error: drawlab forecast has no option --sample; did you mean --samples?"),
    (["server", "start", "--prot", "4300"], "error: drawlab server start has no option --prot; did you mean --port?"),
    (["rn"], "error: drawlab: no such command 'rn'; did you mean 'run'?"),
])
def test_a_close_match_is_named(args, expected):
    assert one_line(invoke(*args)) == expected


@pytest.mark.parametrize("args, expected", [  # one of each kind of value drawlab checks
    (["forecast", "--scheme", "D55-W40", "--draws", "many"],  # an integer
     "error: --draws: 'many' should be a valid integer, unable to parse string as an integer"),
    (["simulate", "out", "--dip", "steep"], "error: --dip: 'steep' should be a valid number, unable to parse string as a number"),
    (["simulate", "out", "--repetitions", "0"], "error: --repetitions: '0' should be greater than or equal to 1"),
    (["query", "--timeout", "-1"], "error: --timeout: '-1' should be greater than or equal to 0"),
    (["server", "start", "--port", "x"],
     "error: --port: 'x' should be a valid integer, unable to parse string as an integer"),
    (["run", "--fit-unit", "km"], "error: --fit-unit: 'km' is not one of mm, cm, dm, m"),  # checked by the command
    (["serve", "--inbox", "in", "--fit-unit", "km"], "error: --fit-unit: 'km' is not one of mm, cm, dm, m"),
    (["grid", "--heights", "1,x"], "error: --heights: '1,x' is not a list of numbers"),
    (["run", "--data"], "error: option '--data' requires an argument"),
    (["forecast"], "error: drawlab forecast: --scheme is missing (see drawlab forecast --help)"),
    (["ingest"], "error: drawlab ingest: PATH... is missing (see drawlab ingest --help)"),
    (["run", "extra"], "error: drawlab run: got unexpected extra argument(s) (extra)"),
])
def test_a_bad_value_is_one_line_naming_the_option(args, expected, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert one_line(invoke(*args)) == expected
    assert list(tmp_path.iterdir()) == []  # refused before anything was written


@pytest.mark.parametrize("args, words", [
    (["run", "--bogus"], "drawlab run has no option --bogus"),
    (["run", "--fit-unit", "km"], "--fit-unit: 'km' is not one of mm, cm, dm, m"),
    (["simulate", "x", "--repetitions", "0"], "--repetitions: '0' should be greater than or equal to 1"),
    (["query", "--timeout", "-1"], "--timeout: '-1' should be greater than or equal to 0"),
], ids=lambda a: " ".join(a) if isinstance(a, list) else "")
def test_the_drawlab_command_says_a_mistake_in_one_line(tmp_path, args, words):
    assert_one_line_error(run_cli(*args, cwd=tmp_path), words)


# --- help pages ----------------------------------------------------------------------

TYPE_METAVAR = re.compile(r"<[a-z][\w\[\], ]*>|\{\w+\}|\\\[")  # <str>, <list[Path]>, {paths}, a stray \[
BRACKETED = re.compile(r"\[[^\]\n]+\]")


def source_texts(command) -> list[str]:
    return [command.help or "", *(p.help or "" for p in command.params)]


@pytest.mark.parametrize("path", command_paths(), ids=lambda p: " ".join(p) or "drawlab")
def test_every_help_page_reads_as_written(path):
    result = invoke(*path, "--help")
    assert result.exit_code == 0, result.output
    assert not TYPE_METAVAR.findall(result.output), result.output
    command = command_of(path)
    for param in command.params:  # a value names what to give; a flag takes none
        takes_value = not getattr(param, "is_flag", False)
        assert (param.metavar is not None) == takes_value, (param.name, param.metavar)
        if takes_value:
            assert re.fullmatch(r"[A-Z][A-Z_=,]*", param.metavar), param.metavar
    flat = " ".join(result.output.split())
    for text in source_texts(command):  # e.g. "(or a layout's [parameters])", "[kg]"
        for bracketed in BRACKETED.findall(text):
            assert " ".join(bracketed.split()) in flat, (bracketed, result.output)


def test_usage_lines_name_arguments_by_their_metavar():
    assert invoke("ingest", "--help").output.startswith("Usage: drawlab ingest [OPTIONS] PATH...\n")
    assert invoke("query", "--help").output.startswith("Usage: drawlab query [OPTIONS] [SQL]\n")
    design = invoke("design", "--help").output
    assert "(or a layout's [parameters])" in " ".join(design.split())
    assert "--layout FILE" in design and "--db URL" in design and "--out DIR" in design
