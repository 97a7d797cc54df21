"""The user's mistakes on the command line: one line on stderr and exit status 2, never a
traceback; a plain path is a SQLite file."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.core.errors import UserError
from pipeline.store.db import resolve_url

DRAWLAB_EXE = Path(sys.executable).parent / "drawlab"
REPO = Path(__file__).parents[1]


def run_cli(*args: str, cwd: Path, python: str | None = None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "DRAWLAB_DB"}
    command = [sys.executable, "-c", python, *args] if python else [str(DRAWLAB_EXE), *args]
    return subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def assert_one_line_error(done: subprocess.CompletedProcess, *words: str) -> str:
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), done.stderr
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize(
    "command",
    [["init"], ["ingest", "tests"], ["query", "SELECT 1"], ["export"], ["report"], ["run", "--data", "."]],
    ids=lambda c: c[0],
)
def test_db_in_a_missing_folder(tmp_path, command):
    done = run_cli(*command, "--db", str(tmp_path / "nowhere" / "lab.db"), cwd=tmp_path)
    assert_one_line_error(done, "--db", f"folder {tmp_path / 'nowhere'} does not exist")
    assert "prefect" not in done.stdout  # run stopped before starting anything
    assert not (tmp_path / "nowhere").exists()


def test_an_unknown_law_in_models_is_refused(tmp_path):
    done = run_cli("run", "--data", str(REPO / "sample_data"), "--db", str(tmp_path / "x.db"), "--models",
                   "two_zone,x", cwd=tmp_path)
    line = assert_one_line_error(done, "--models: unknown law 'x' (known: two_zone, one_zone, kinematic, ellipse)")
    assert line == "error: --models: unknown law 'x' (known: two_zone, one_zone, kinematic, ellipse)"
    assert not (tmp_path / "x.db").exists()


def test_a_file_that_is_not_a_database_is_left_alone(tmp_path):
    notes = tmp_path / "notes.db"
    notes.write_text("my notes, not a database\n")
    done = run_cli("init", "--db", str(notes), cwd=tmp_path)
    assert_one_line_error(done, "is not a SQLite database")
    assert notes.read_text() == "my notes, not a database\n"


@pytest.mark.parametrize(
    "url, words",
    [
        ("notaurl", "'notaurl' is neither a database URL"),
        ("mysql+nodriver://x/y", "unknown database kind"),
        ("postgresql+psycopg://user:secret@host:notaport/x", "is not a valid database URL"),
        ("postgresql+psycopg://user:secret@no-such-host.invalid/x", "cannot connect to the database"),
    ],
)
def test_db_that_is_no_url(tmp_path, url, words):
    line = assert_one_line_error(run_cli("init", "--db", url, cwd=tmp_path), words)
    assert "secret" not in line


def test_db_as_a_plain_path_is_a_sqlite_file(tmp_path):
    (tmp_path / "sub").mkdir()
    done = run_cli("init", "--db", "sub/lab.db", cwd=tmp_path)
    assert done.returncode == 0 and done.stdout.strip() == "database at head: sqlite:///sub/lab.db", done.stderr
    assert (tmp_path / "sub" / "lab.db").read_bytes().startswith(b"SQLite format 3\0")
    assert resolve_url(str(tmp_path / "sub" / "lab.db")) == f"sqlite:///{tmp_path}/sub/lab.db"
    assert resolve_url("sqlite://") == "sqlite://"  # in memory: nothing to check


def test_environment_url_is_checked_too(tmp_path, monkeypatch):
    monkeypatch.setenv("DRAWLAB_DB", "sqlite:////no/such/folder/x.db")
    with pytest.raises(UserError, match=r"^\$DRAWLAB_DB sqlite:////no/such/folder/x.db: folder /no/such/folder"):
        resolve_url(None)


@pytest.mark.parametrize("command", [["simulate", "{out}", "--repetitions", "1"], ["export", "--out", "{out}"]])
def test_out_where_nothing_can_be_written(tmp_path, command):
    (tmp_path / "a_file").write_text("")
    out = str(tmp_path / "a_file" / "sub")
    if command[0] == "export":  # a database to export from, so the output folder is what fails
        assert run_cli("init", "--db", str(tmp_path / "lab.db"), cwd=tmp_path).returncode == 0
    done = run_cli(*[part.format(out=out) for part in command], "--db", str(tmp_path / "lab.db"), cwd=tmp_path) \
        if command[0] == "export" else run_cli(*[part.format(out=out) for part in command], cwd=tmp_path)
    assert_one_line_error(done, "cannot write", "a_file", "choose another --out folder")


def test_dask_without_the_extra_says_how_to_install(tmp_path):
    (tmp_path / "data").mkdir()
    python = (  # the extra is installed here: hide it as an uninstalled package looks
        "import sys; sys.modules['prefect_dask'] = None; sys.argv[0] = 'drawlab';"
        " from pipeline.cli import entry; entry()"
    )
    done = run_cli("run", "--dask", "local", "--data", "data", "--db", "lab.db", cwd=tmp_path, python=python)
    assert_one_line_error(done, "'dask' extra", 'pip install -e ".[dask]"')


def test_user_error_from_anywhere_below_becomes_one_line(tmp_path):
    python = (
        "import typer, sys; from pipeline import cli; from pipeline.core.errors import UserError\n"
        "@cli.app.command()\ndef boom():\n    raise UserError('markers.csv line 3, field z0: bad\\nvalue')\n"
        "sys.argv = ['drawlab', 'boom']; cli.entry()"
    )
    done = run_cli(cwd=tmp_path, python=python)
    assert assert_one_line_error(done) == "error: markers.csv line 3, field z0: bad value"


def test_a_bug_keeps_its_traceback(tmp_path):
    python = (
        "import sys; from pipeline import cli\n"
        "@cli.app.command()\ndef bug():\n    raise OSError(5, 'I/O error', 'x')\n"
        "sys.argv = ['drawlab', 'bug']; cli.entry()"
    )
    done = run_cli(cwd=tmp_path, python=python)
    assert done.returncode == 1 and "Traceback" in done.stderr


def test_db_naming_a_folder(tmp_path, monkeypatch):
    (tmp_path / "results").mkdir()
    monkeypatch.chdir(tmp_path)
    with pytest.raises(UserError, match=r"^--db sqlite:///results: results is a folder, not a database file$"):
        resolve_url("results")
