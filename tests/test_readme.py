"""The README's Quick start and CI must stay in step: CI runs the README's test command."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def quick_start_commands() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```(?:sh|bash)?\n(.*?)```", section, re.S).group(1)
    return [line for line in block.splitlines() if line.strip() and not line.startswith("#")]


def test_quick_start_has_exactly_two_commands():
    commands = quick_start_commands()
    assert len(commands) == 2
    assert "drawlab run" in commands[0]
    assert "pytest" in commands[1]


def test_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    test_command = quick_start_commands()[1].replace("pip install -e", "pip install -q -e")
    assert test_command in ci


# --- the command table against the real CLI ---------------------------------------

FLAG_WITH_VALUE = re.compile(r'(?<![\w-])(--[a-z][a-z0-9-]*)(?:[ =]("[^"]*"|[^\s\]]+))?')


def command_table() -> list[tuple[str, str]]:
    """(command, its usage cell without 'drawlab ') of every row of the README's table of commands."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Commands", 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in section.splitlines():
        match = re.match(r"\|\s*`drawlab ([a-z]+)([^`]*)`\s*\|", line)
        if match:
            rows.append((match.group(1), match.group(2).replace("\\|", "|")))
    return rows


def help_text(*args: str) -> str:
    from typer.testing import CliRunner

    from pipeline.cli import app

    result = CliRunner().invoke(app, [*args, "--help"], env={"COLUMNS": "240", "NO_COLOR": "1", "TERM": "dumb"})
    assert result.exit_code == 0, result.output
    return " ".join(result.output.split())  # click rewraps help: a value may span two lines


def flag_claims(usage: str) -> list[tuple[str, list[str]]]:
    """Each flag in a usage cell with the literal values the README shows for it.

    Upper-case words (DIR, URL, ADDRESS) are placeholders, not values; ``a|b`` lists
    alternatives; a quoted value is one value.
    """
    claims = []
    for flag, value in FLAG_WITH_VALUE.findall(usage):
        values = [] if not value or value.startswith("--") else value.strip('"').split("|") if value[0] != '"' \
            else [value.strip('"')]
        claims.append((flag, [v for v in values if v and not re.fullmatch(r"[A-Z][A-Z_.]*", v)]))
    return claims


def test_the_command_table_has_one_row_per_command_of_the_cli():
    import typer.main

    from pipeline.cli import app

    names = [name for name, _ in command_table()]
    assert len(names) == len(set(names))
    assert set(names) == set(typer.main.get_command(app).commands)


def test_every_flag_and_value_in_the_command_table_is_in_the_commands_help():
    rows = command_table()
    assert rows and sum(len(flag_claims(usage)) for _, usage in rows) >= 10  # the parser found the flags
    problems = []
    import typer.main

    from pipeline.cli import app

    groups = typer.main.get_command(app).commands
    for command, usage in rows:
        text = help_text(command)
        for sub in getattr(groups[command], "commands", {}):  # a group (drawlab server): its commands' too
            text += help_text(command, sub)
        for flag, values in flag_claims(usage):
            if not re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", text):
                problems.append(f"drawlab {command}: no {flag} in its --help")
            problems += [f"drawlab {command} {flag}: value {v!r} not in its --help" for v in values if v not in text]
    assert not problems, "\n".join(problems)


def test_a_groups_row_gives_each_flag_to_the_command_it_follows():
    """``server start [--port 4200]|stop|status``: --port is start's; stop and status have none."""
    import typer.main

    from pipeline.cli import app

    groups = typer.main.get_command(app).commands
    problems = []
    for command, usage in command_table():
        if not hasattr(groups[command], "commands"):
            continue
        for piece in re.split(r"\|(?=[a-z]+\b)", usage.strip()):
            sub = piece.split()[0]
            assert sub in groups[command].commands, (command, sub)
            text = help_text(command, sub)
            problems += [f"drawlab {command} {sub}: no {flag} in its --help" for flag, _ in flag_claims(piece)
                         if not re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", text)]
    assert not problems, "\n".join(problems)


def test_the_flag_parser_reads_placeholders_alternatives_and_quoted_values():
    assert flag_claims('[--data DIR] [--format table|csv|json] [--cron "0 2 * * *"] [--force] [--dask ADDRESS|local]') \
        == [("--data", []), ("--format", ["table", "csv", "json"]), ("--cron", ["0 2 * * *"]), ("--force", []),
            ("--dask", ["local"])]


# --- nothing points outside the repository -----------------------------------------

OUTSIDE = "shared" + "/"  # spelled in two pieces so this file does not match itself


def tracked_text_files() -> list[Path]:
    import subprocess

    try:
        listed = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
        paths = [ROOT / p for p in listed.decode().split("\0") if p]
    except (OSError, subprocess.CalledProcessError):  # not a git checkout (an unpacked sdist)
        skip = {".git", ".venv", "out", "__pycache__", ".pytest_cache", ".hypothesis"}
        paths = [p for p in ROOT.rglob("*") if p.is_file() and not skip & set(p.relative_to(ROOT).parts)]
    out = []
    for path in paths:
        try:
            path.read_bytes().decode("utf-8")
        except (UnicodeDecodeError, FileNotFoundError):
            continue  # binary (PNG) or deleted in the working tree
        out.append(path)
    return out


def test_no_tracked_text_file_points_at_the_shared_notes():
    files = tracked_text_files()
    assert any(p.name == "README.md" for p in files) and len(files) > 50
    hits = [f"{p.relative_to(ROOT)}:{n}" for p in files
            for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1) if OUTSIDE in line]
    assert not hits, "these lines point at notes users do not have: " + ", ".join(hits)


def test_the_readme_links_the_docs_it_names():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    for doc in ("docs/theory.md", "docs/format.md", "docs/grids.md", "docs/views.md"):
        assert f"]({doc})" in text, doc
    assert (ROOT / "docs" / "theory.md").is_file()


def test_the_main_commands_row_lists_every_one_of_its_options():
    import typer.main

    from pipeline.cli import app

    usage = dict(command_table())["run"]
    listed = {flag for flag, _ in flag_claims(usage)}
    options = {opt for p in typer.main.get_command(app).commands["run"].params for opt in p.opts if opt.startswith("--")}
    assert options - {"--help"} <= listed, sorted(options - {"--help"} - listed)
