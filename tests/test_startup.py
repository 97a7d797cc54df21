"""Start-up: the quick commands load no heavy library (what is imported is checked, never how long)."""

import subprocess
import sys

import pytest

HEAVY = ("prefect", "matplotlib", "xarray", "netCDF4", "pandas", "scipy", "alembic")
PROBE = """import sys
from pipeline.cli import app
try:
    app(sys.argv[1:])
except SystemExit:
    pass
print('IMPORTED', sorted(m for m in %r if m in sys.modules))
""" % (HEAVY,)


def imported_by(*args: str, cwd=None) -> list[str]:
    proc = subprocess.run([sys.executable, "-c", PROBE, *args], capture_output=True, text=True, cwd=cwd, timeout=120)
    line = [x for x in proc.stdout.splitlines() if x.startswith("IMPORTED")][-1]
    return eval(line.removeprefix("IMPORTED "))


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
    probe = PROBE.replace(repr(HEAVY), repr(("sqlalchemy", "numpy")))
    proc = subprocess.run([sys.executable, "-c", probe, "query", "--db", str(tmp_path / "q.db"), "SELECT 1"],
                          capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert proc.stdout.splitlines()[-1] == "IMPORTED []", proc.stdout + proc.stderr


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
    probe = PROBE.replace(repr(HEAVY), repr(HEAVY + ("sqlalchemy", "numpy")))
    proc = subprocess.run([sys.executable, "-c", probe, "run", "--plan", "--db", "lab.db", "--data", "batch"],
                          capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert "skip  ingest  x1: already stored with identical content" in proc.stdout, proc.stdout + proc.stderr
    assert "run   fit     D55-W40: not analysed yet" in proc.stdout
    assert proc.stdout.splitlines()[-1] == "IMPORTED []", proc.stdout
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no out/, no -wal, no -shm
