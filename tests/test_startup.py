"""Start-up: the quick commands succeed and load no heavy library (what is imported is checked,
never how long)."""

import subprocess
import sys

import pytest

HEAVY = ("prefect", "matplotlib", "xarray", "netCDF4", "pandas", "scipy", "alembic")
#: ``drawlab ARGS`` in this process (the console script's ``entry``), then its exit status and the
#: heavy modules it imported, on stdout's last line
PROBE = """import sys
from pipeline.cli import entry
try:
    entry()
    code = 0
except SystemExit as done:
    code = 0 if done.code is None else done.code
print('\\nIMPORTED', code, sorted(m for m in %r if m in sys.modules))
""" % (HEAVY,)


def probe(*args: str, modules: tuple[str, ...] = HEAVY, cwd=None) -> list[str]:
    """The modules of ``modules`` that ``drawlab ARGS`` imported; the command must exit 0."""
    code = PROBE.replace(repr(HEAVY), repr(modules))
    proc = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=cwd, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    last = proc.stdout.splitlines()[-1]
    assert last.startswith("IMPORTED "), proc.stdout + proc.stderr
    status, imported = last.removeprefix("IMPORTED ").split(" ", 1)
    assert status == "0", f"drawlab {' '.join(args)} exited {status}: {proc.stdout}{proc.stderr}"
    return eval(imported)


def imported_by(*args: str, cwd=None) -> list[str]:
    return probe(*args, cwd=cwd)


@pytest.mark.parametrize("args", [("--help",), ("run", "--help"), ("query", "--help")])
def test_help_loads_no_heavy_library(args):
    assert imported_by(*args) == []


def test_query_loads_no_heavy_library(tmp_path):
    import sqlite3

    sqlite3.connect(tmp_path / "q.db").execute("CREATE TABLE t (x)").connection.commit()
    assert imported_by("query", "--db", f"sqlite:///{tmp_path / 'q.db'}", "SELECT 1", cwd=tmp_path) == []


def test_query_on_a_sqlite_file_loads_no_sqlalchemy_either(tmp_path):
    import sqlite3

    sqlite3.connect(tmp_path / "q.db").execute("CREATE TABLE t (x)").connection.commit()
    assert probe("query", "--db", str(tmp_path / "q.db"), "SELECT 1", modules=("sqlalchemy", "numpy"),
                 cwd=tmp_path) == []


def test_run_plan_on_a_sqlite_file_loads_no_sqlalchemy_prefect_or_numpy(tmp_path):
    """``drawlab run --plan`` reads a SQLite file through sqlite3 alone (the tests stored, fits to do)."""
    from pipeline.store.db import close_engine, make_engine, upgrade_to_head
    from pipeline.store.ingest import ingest_paths
    from tests.labfiles import write_test_folder

    write_test_folder(tmp_path / "batch")
    engine = make_engine(f"sqlite:///{tmp_path / 'lab.db'}")
    upgrade_to_head(engine)
    ingest_paths(engine, [tmp_path / "batch"], echo=lambda m: None)
    close_engine(engine)  # the file alone, no write-ahead log beside it
    before = sorted(p.name for p in tmp_path.iterdir())
    code = PROBE.replace(repr(HEAVY), repr(HEAVY + ("sqlalchemy", "numpy")))
    proc = subprocess.run([sys.executable, "-c", code, "run", "--plan", "--db", "lab.db", "--data", "batch"],
                          capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "skip  ingest  x1: already stored with identical content" in proc.stdout, proc.stdout + proc.stderr
    assert "run   fit     D55-W40: not analysed yet" in proc.stdout
    assert proc.stdout.splitlines()[-1] == "IMPORTED 0 []", proc.stdout  # exit status 0, nothing heavy
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no out/, no -wal, no -shm
