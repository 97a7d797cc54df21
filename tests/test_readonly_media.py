"""A database copied to read-only storage (a read-only mount, CD, shared drive) reads as it
is: every writing command leaves the file in rollback-journal mode, the read-only commands
open a file still in WAL mode ``immutable`` there and create nothing beside it, and
``drawlab run`` refuses it in one line.

The read-only folder is real: chmod 0555 on the folder and 0444 on the file; as root, who
writes through those, ``chattr +i`` on both too (the kernel then refuses root as well).
Where neither holds the tests that need it skip, saying so."""

from __future__ import annotations

import contextlib
import os
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.model.synthetic import table1_schemes
from pipeline.store.db import checkpoint, make_engine, upgrade_to_head
from pipeline.store.ingest import ingest_paths
from tests.labfiles import analysed_database

DRAWLAB = Path(sys.executable).parent / "drawlab"
REPO = Path(__file__).resolve().parents[1]
JOURNAL_BYTE_OFFSET, ROLLBACK_FORMAT, WAL_FORMAT = 18, 1, 2  # https://www.sqlite.org/fileformat.html


def quiet(_):
    pass


def journal_bytes(path: Path) -> tuple[int, int]:
    """The header's file format bytes 18 and 19: (1, 1) rollback journal, (2, 2) WAL."""
    with open(path, "rb") as file:
        file.seek(JOURNAL_BYTE_OFFSET)
        return tuple(file.read(2))


def side_files(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(("-wal", "-shm", "-journal")))


def drawlab(*args, cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "DRAWLAB_DB"}
    return subprocess.run([str(DRAWLAB), *map(str, args)], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=300)


def _chattr(flag: str, *paths: Path) -> bool:
    if shutil.which("chattr") is None:
        return False
    done = subprocess.run(["chattr", flag, *map(str, paths)], capture_output=True)
    return done.returncode == 0


def _refuses_writes(folder: Path) -> bool:
    try:
        (folder / "probe").touch()
    except OSError:
        return True
    (folder / "probe").unlink()
    return False


@contextlib.contextmanager
def on_read_only_media(db: Path, folder: Path):
    """A copy of ``db`` alone in ``folder``, made read-only for this process (root included)."""
    folder.mkdir()
    copy = Path(shutil.copy2(db, folder / db.name))
    copy.chmod(0o444)
    folder.chmod(0o555)
    immutable = os.geteuid() == 0 and _chattr("+i", copy, folder)
    try:
        if not _refuses_writes(folder):
            pytest.skip("cannot make a read-only folder here (root without chattr +i)")
        yield copy
    finally:
        if immutable:
            _chattr("-i", copy, folder)
        folder.chmod(0o755)
        copy.chmod(0o644)


@pytest.fixture(scope="module")
def analysed(tmp_path_factory) -> Path:
    """One analysed scheme, as the library's writing functions leave it, its grid in ``grids/``."""
    from pipeline.store.grids import write_default_grids

    db = analysed_database(tmp_path_factory.mktemp("media"), [table1_schemes()[0]])
    engine = make_engine(f"sqlite:///{db}")
    try:
        assert [o.status for o in write_default_grids(engine, db.parent, echo=quiet)] == ["written"]
    finally:
        engine.dispose()
    return db


def test_a_writing_command_leaves_the_file_in_rollback_mode_with_nothing_beside_it(analysed, tmp_path):
    assert journal_bytes(analysed) == (ROLLBACK_FORMAT, ROLLBACK_FORMAT)  # engines disposed, nothing else
    assert side_files(analysed.parent) == []
    batch = analysed.parent / "batch"
    done = drawlab("ingest", batch, "--db", tmp_path / "lab.db", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert journal_bytes(tmp_path / "lab.db") == (ROLLBACK_FORMAT, ROLLBACK_FORMAT)
    assert side_files(tmp_path) == []
    with contextlib.closing(sqlite3.connect(tmp_path / "lab.db")) as plain:  # as pandas and the sqlite3 CLI open it
        assert plain.execute("PRAGMA journal_mode").fetchone() == ("delete",)


def test_the_switch_back_waits_for_the_last_writer_and_breaks_no_concurrent_one(tmp_path):
    url = f"sqlite:///{tmp_path / 'lab.db'}"
    running, finishing = make_engine(url), make_engine(url)
    upgrade_to_head(running)
    with running.connect() as held:  # a run in progress holds the database open
        held.exec_driver_sql("SELECT COUNT(*) FROM scheme").all()
        held.rollback()
        with finishing.begin() as connection:
            connection.exec_driver_sql("INSERT INTO scheme (dip_deg, ore_width_m, label) VALUES (55, 0.4, 'D55-W40')")
        assert checkpoint(finishing) is False  # SQLite refuses the switch while another connection is open
        finishing.dispose()
        assert journal_bytes(tmp_path / "lab.db") == (WAL_FORMAT, WAL_FORMAT)
        with held.begin():  # the run goes on writing, in WAL mode
            held.exec_driver_sql("INSERT INTO scheme (dip_deg, ore_width_m, label) VALUES (50, 0.4, 'D50-W40')")
        assert held.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        held.rollback()
    running.dispose()  # the last one out settles the file
    assert journal_bytes(tmp_path / "lab.db") == (ROLLBACK_FORMAT, ROLLBACK_FORMAT)
    assert side_files(tmp_path) == []
    with contextlib.closing(sqlite3.connect(tmp_path / "lab.db")) as plain:
        assert plain.execute("SELECT COUNT(*) FROM scheme").fetchone() == (2,)


def wal_copy(db: Path, where: Path) -> Path:
    """A copy of ``db`` left in WAL mode (by an older drawlab, or a run that could not switch back)."""
    where.mkdir()
    copy = Path(shutil.copy2(db, where / db.name))
    with contextlib.closing(sqlite3.connect(copy, isolation_level=None)) as connection:
        connection.execute("PRAGMA journal_mode = WAL")
    assert journal_bytes(copy) == (WAL_FORMAT, WAL_FORMAT) and side_files(where) == []
    return copy


READ_COMMANDS = [
    ("query", "SELECT scheme, status FROM scheme_fit"),  # sqlite3 itself
    ("query",),  # the views, through SQLAlchemy
    ("tests",),
    ("schemes", "D55-W40"),
    ("report", "--out", "{out}"),
    ("export", "--out", "{out}"),
]


@pytest.mark.parametrize("mode", ["rollback", "wal"])
def test_the_read_only_commands_read_a_database_on_read_only_media_and_create_nothing_there(analysed, tmp_path,
                                                                                             mode):
    source = analysed if mode == "rollback" else wal_copy(analysed, tmp_path / "wal")
    with on_read_only_media(source, tmp_path / "media") as db:
        before = db.read_bytes()
        for number, command in enumerate(READ_COMMANDS):
            out = tmp_path / f"out{number}"
            if command[0] == "export":  # the grid the export includes
                shutil.copytree(analysed.parent / "grids", out / "grids")
            done = drawlab(*[part.format(out=out) for part in command], "--db", db, cwd=tmp_path)
            assert done.returncode == 0, (command, done.stderr)
            assert "D55-W40" in done.stdout or command[0] in ("report", "export"), (command, done.stdout)
            assert sorted(p.name for p in db.parent.iterdir()) == [db.name], command  # no -wal, no -shm
        assert (tmp_path / "out4" / "report" / "report.html").exists()
        assert (tmp_path / "out5" / "export" / "csv" / "theoretical_grids.nc").exists()
        if mode == "rollback":  # what other programs read too: pandas, the sqlite3 CLI
            with contextlib.closing(sqlite3.connect(db)) as plain:
                assert plain.execute("SELECT COUNT(*) FROM scheme").fetchone() == (1,)
        assert db.read_bytes() == before


def test_run_on_a_read_only_database_is_one_line_error_before_anything_starts(analysed, tmp_path):
    with on_read_only_media(wal_copy(analysed, tmp_path / "wal"), tmp_path / "media") as db:
        done = drawlab("run", "--data", REPO / "sample_data", "--db", db, "--out", tmp_path / "out", cwd=tmp_path)
        assert done.returncode == 2, done.stdout + done.stderr
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"error: database {db} cannot be written: "), done.stderr
        assert "read-only" in lines[0] and "prefect" not in done.stdout and not (tmp_path / "out").exists()
        plan = drawlab("run", "--plan", "--data", REPO / "sample_data", "--db", db, cwd=tmp_path)
        assert plan.returncode == 0 and "plan:" in plan.stdout, plan.stderr  # the plan only reads
        assert sorted(p.name for p in db.parent.iterdir()) == [db.name]
