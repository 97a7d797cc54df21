"""Fault tests of ``drawlab run`` as a subprocess: SIGKILL in each phase of a run, two runs on
one database at once, and an output folder the process cannot write.

All subprocesses talk to one Prefect API (the test harness, started once for the module).
Kill points follow what the run is doing, never a fixed delay: the tests stored in its
database, its output lines, the temporary files (``pipeline.core.tempfiles``) it begins to write.
"""

from __future__ import annotations

import os
import queue
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import closing
from pathlib import Path

import pytest

os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")  # the harness runs in this process

from pipeline.labfiles.simulated import simulate_batch
from pipeline.model.fits import METHODS  # noqa: E402
from pipeline.model.synthetic import table1_schemes  # noqa: E402

DRAWLAB = str(Path(sys.executable).with_name("drawlab"))
SCHEMES = [table1_schemes()[1], table1_schemes()[4]]  # 55/32 and 50/40: z_L recorded, quick fits
REPETITIONS = 2
RUN_TIMEOUT_S = 600
# root writes anywhere: its run drops the capabilities that override file modes
DROP_DAC = ["setpriv", "--bounding-set", "-dac_override,-dac_read_search"]


@pytest.fixture(scope="module")
def work_dir():
    """The module's folder: batch, databases, output folders, PREFECT_HOME."""
    path = Path(tempfile.mkdtemp(prefix="drawlab-faults-"))
    yield path
    shutil.rmtree(path, ignore_errors=True)


@pytest.fixture(scope="module")
def prefect_env(work_dir):
    """Environment for ``drawlab run`` subprocesses: the harness's API, a private PREFECT_HOME."""
    from prefect.settings import PREFECT_API_URL
    from prefect.testing.utilities import prefect_test_harness

    from tests.conftest import PREFECT_STARTUP_TIMEOUT_S

    home = work_dir / "prefect-home"
    home.mkdir()
    with prefect_test_harness(server_startup_timeout=PREFECT_STARTUP_TIMEOUT_S):
        yield {**os.environ, "PREFECT_API_URL": PREFECT_API_URL.value(), "PREFECT_HOME": str(home),
               "PREFECT_SERVER_ANALYTICS_ENABLED": "false", "PYTHONUNBUFFERED": "1", "PYTHONFAULTHANDLER": "1"}


@pytest.fixture(scope="module")
def batch(work_dir) -> Path:
    folder = work_dir / "batch"
    simulate_batch(folder, SCHEMES, repetitions=REPETITIONS, seed=31)
    return folder


def as_url(db: Path | str) -> str:
    """A database URL: a Path is a SQLite file."""
    return f"sqlite:///{db}" if isinstance(db, Path) else db


def sql(db: Path | str, statement: str, **params) -> list:
    """Rows of one read, on either backend (an engine of its own, closed after)."""
    from sqlalchemy import create_engine, text

    engine = create_engine(as_url(db))
    try:
        with engine.connect() as c:
            return c.execute(text(statement), params).all()
    finally:
        engine.dispose()


def command(batch: Path, db: Path | str, out: Path, *extra: str) -> list[str]:
    return [DRAWLAB, "run", "--data", str(batch), "--db", as_url(db), "--out", str(out), *extra]


def expected_counts(batch: Path) -> dict[str, tuple[int, int]]:
    """test_id -> (markers, draw steps) as the files hold them."""
    def rows(path):
        return len(path.read_text().splitlines()) - 1

    return {f.name: (rows(f / "markers.csv"), rows(f / "draws.csv")) for f in batch.iterdir() if f.is_dir()}


def check_consistent(db: Path | str, batch: Path) -> dict[int, int]:
    """Integrity, foreign keys, whole tests, whole fit sets; returns fit rows per scheme id."""
    from sqlalchemy import create_engine, inspect

    if isinstance(db, Path):
        with closing(sqlite3.connect(db)) as con:
            assert con.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
            assert con.execute("PRAGMA foreign_key_check").fetchall() == []
    else:  # PostgreSQL enforces its foreign keys: every one must still be in force
        assert sql(db, "SELECT conname FROM pg_constraint c JOIN pg_namespace n ON n.oid = c.connamespace "
                       "WHERE c.contype = 'f' AND NOT c.convalidated AND n.nspname = current_schema()") == []
    engine = create_engine(as_url(db))
    try:
        tables = set(inspect(engine).get_table_names())
    finally:
        engine.dispose()
    if "test" not in tables:  # killed before the schema was committed: nothing to check
        return {}
    want = expected_counts(batch)
    stored = sql(db, "SELECT t.test_id, (SELECT COUNT(*) FROM marker m WHERE m.test_pk = t.id),"
                     " (SELECT COUNT(*) FROM draw_step d WHERE d.test_pk = t.id) FROM test t")
    assert len({r[0] for r in stored}) == len(stored)  # no test twice
    for test_id, n_markers, n_steps in stored:
        assert (n_markers, n_steps) == want[test_id], test_id
    fit_rows = {}
    if "fit_result" not in tables:
        return fit_rows
    for (scheme_id,) in sql(db, "SELECT id FROM scheme"):
        tests = [r[0] for r in sql(db, "SELECT id FROM test WHERE scheme_id = :s", s=scheme_id)]
        fits = sorted(tuple(r) for r in sql(db, "SELECT method, COALESCE(test_pk, 0) FROM fit_result "
                                                "WHERE scheme_id = :s", s=scheme_id))
        complete = sorted((m, t) for m in METHODS for t in [0, *tests])
        assert fits in ([], complete), (scheme_id, fits)
        points = sql(db, "SELECT COUNT(*) FROM iez_boundary_point WHERE scheme_id = :s", s=scheme_id)[0][0]
        assert fits or points == 0, f"scheme {scheme_id}: IEZ points without fits"
        fit_rows[scheme_id] = len(fits)
    return fit_rows


class FileWatch:
    """inotify (Linux, through libc) on folders: which files were created there, as they are."""

    IN_CREATE, IN_MOVED_TO = 0x100, 0x80

    def __init__(self, *folders: Path) -> None:
        import ctypes
        import ctypes.util
        import struct

        self._libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        self._fd = self._libc.inotify_init()
        assert self._fd >= 0, ctypes.get_errno()
        self._struct = struct
        for folder in folders:
            folder.mkdir(parents=True, exist_ok=True)
            wd = self._libc.inotify_add_watch(self._fd, str(folder).encode(), self.IN_CREATE | self.IN_MOVED_TO)
            assert wd >= 0, ctypes.get_errno()

    def next_created(self, timeout_s: float) -> str | None:
        """The name of the next file created in a watched folder; None after ``timeout_s``."""
        import select

        if not select.select([self._fd], [], [], timeout_s)[0]:
            return None
        data = os.read(self._fd, 65536)
        _wd, _mask, _cookie, length = self._struct.unpack_from("iIII", data)
        return data[16:16 + length].rstrip(b"\0").decode()

    def close(self) -> None:
        os.close(self._fd)


def start_run(cmd, env) -> tuple[subprocess.Popen, queue.Queue]:
    """``cmd`` in its own process group; its stdout lines arrive on the queue (None at its end)."""
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout] + [lines.put(None)], daemon=True).start()
    return proc, lines


def kill(proc: subprocess.Popen) -> bool:
    """SIGKILL the run's process group; whether the run was still going when it landed."""
    alive = proc.poll() is None
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    return alive and proc.returncode == -signal.SIGKILL


def kill_at_line(proc, lines, pattern: re.Pattern) -> list[str]:
    """Kill at the first output line matching ``pattern``; fail if the run ends before one."""
    seen = []
    while (line := lines.get(timeout=RUN_TIMEOUT_S)) is not None:
        seen.append(line.rstrip())
        if pattern.match(line):
            assert kill(proc), "the run ended before the kill landed"
            return seen
    proc.wait(timeout=60)
    pytest.fail(f"the kill point ({pattern.pattern}) was never reached:\n" + "\n".join(seen[-40:]))


def drained(lines: queue.Queue) -> str:
    """What the run printed so far (its last lines), for a failure message."""
    out = []
    while True:
        try:
            line = lines.get_nowait()
        except queue.Empty:
            return "".join(x for x in out[-60:] if x)
        out.append(line)


def kill_while_writing(proc, lines, folders: list[Path]) -> Path | None:
    """Kill as soon as a temporary file (a write in progress) appears in one of ``folders``.

    The killed process cannot rename it any more: the temporary file still there afterwards
    proves the kill landed mid-write, and is returned. None when the writer renamed it
    before the kill landed (a small file under load is written in well under a millisecond):
    the run was still killed in that step, but not provably mid-write.
    """
    watch = FileWatch(*folders)
    try:
        deadline = time.monotonic() + RUN_TIMEOUT_S
        while time.monotonic() < deadline:
            name = watch.next_created(1.0)
            if name is not None and name.endswith(".tmp"):
                assert kill(proc), "the run ended before the kill landed"
                break
            if name is None and proc.poll() is not None:
                proc.wait(timeout=60)
                time.sleep(0.5)  # the reader thread's last lines
                pytest.fail(f"the run ended (exit {proc.returncode}) before writing under {folders}:\n{drained(lines)}")
        else:
            pytest.fail(f"no file was written under {folders}")
    finally:
        watch.close()
    written = [f / name for f in folders if (f / name).exists()]
    return written[0] if written else None


KILL_ATTEMPTS = 6  # runs tried for a kill that must land mid-write before the test fails


def kill_mid_write(cmd, env, folders: list[Path], after_kill, what: str, last: str | None = None) -> Path | None:
    """Runs killed while writing under ``folders`` until one kill provably lands mid-write.

    ``last``: the file the step writes last (the report's ``report.html``). A kill that came
    after one small file was renamed but before ``last`` exists still landed inside the step.
    """
    for attempt in range(1, KILL_ATTEMPTS + 1):
        proc, lines = start_run(cmd, env)
        tmp = kill_while_writing(proc, lines, folders)
        if tmp is not None:
            after_kill(f"while writing {what}: {tmp.name} left behind (attempt {attempt})")
            return tmp
        if last is not None and not any((f / last).exists() for f in folders):
            after_kill(f"while writing {what}: killed after its first file, before {last} (attempt {attempt})")
            return None
        after_kill(f"during {what}, after a file was renamed into place (attempt {attempt}: not mid-write)",
                   counts=False)
        for folder in folders:  # whole files (just checked): removed, so that the next run writes them again
            for done in folder.glob("*"):
                if done.is_file() and not done.name.endswith(".tmp"):
                    done.unlink()
    pytest.fail(f"no kill of {KILL_ATTEMPTS} landed while {what} was being written")


class RowCounter:
    """Counts rows of a table while a run writes, without writing: 0 while there is no table."""

    def __init__(self, db: Path | str) -> None:
        self.db, self.con = db, None

    def __call__(self, table: str) -> int:
        try:
            if self.con is None:
                self.con = self._connect()
            return self.con.execute(f"SELECT COUNT(*) FROM {table}").fetchone()[0]
        except Exception:  # no database or no table yet, or locked for a moment: not there yet
            self.close()
            return 0

    def _connect(self):
        if isinstance(self.db, Path):
            return sqlite3.connect(f"file:{self.db}?mode=ro", uri=True, timeout=0.05)
        import psycopg
        from sqlalchemy.engine import make_url

        url = make_url(self.db)
        return psycopg.connect(host=url.host, port=url.port, user=url.username, password=url.password,
                               dbname=url.database, options=url.query.get("options", ""), autocommit=True)

    def close(self) -> None:
        if self.con is not None:
            self.con.close()
        self.con = None


def kill_during_ingest(proc, db: Path | str, n_tests: int) -> int:
    """Kill after the first test is stored and before the last; the tests stored then.

    Ingest takes a fraction of a second: once the run is recorded (its ingest comes next) the
    run is let go in slices of a few milliseconds (SIGSTOP/SIGCONT), the tests counted while
    it is stopped, and killed at the first count above zero.
    """
    count = RowCounter(db)
    deadline = time.monotonic() + RUN_TIMEOUT_S
    try:
        while not count("pipeline_run"):
            assert proc.poll() is None and time.monotonic() < deadline, "the run ended before it was recorded"
            time.sleep(0.001)
        stored = 0
        while not stored:
            assert proc.poll() is None, "the run ended before the kill point"
            os.killpg(proc.pid, signal.SIGSTOP)
            stored = count("test")
            if not stored:
                os.killpg(proc.pid, signal.SIGCONT)
                time.sleep(0.002)
    finally:
        count.close()
    assert kill(proc), "the run ended before the kill landed"
    assert 0 < stored < n_tests, f"{stored} of {n_tests} tests stored: the kill missed the ingest"
    assert sql(db, "SELECT COUNT(*) FROM test")[0][0] == stored
    return stored


def check_files(out: Path) -> None:
    """Every grid and report file under ``out`` is whole (or absent); temporary files aside."""
    import xarray as xr

    for path in out.rglob("*"):
        if path.name.endswith(".tmp") or not path.is_file():
            continue
        if path.suffix == ".nc":
            with xr.open_dataset(path) as ds:
                assert ds.attrs["parameters_sha256"] and ds["log_discharge"].values.size > 0, path
        elif path.suffix == ".html":
            assert path.read_text(encoding="utf-8").rstrip().endswith("</html>"), path
        elif path.suffix == ".md":
            assert path.read_text(encoding="utf-8").strip(), path
        elif path.suffix == ".png":
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", path


def temporary_files(out: Path) -> list[Path]:
    return sorted(p for p in out.rglob("*") if p.name.endswith(".tmp"))


FIT_VALUES = ("z_l", "alpha", "beta", "r_a", "alpha1", "beta1", "f", "r_b", "sigma", "alpha_se", "beta_se",
              "alpha1_se", "beta1_se", "f_se", "sigma_se", "alpha_ci_low", "alpha_ci_high", "n_markers", "n_drawn")


def fits_of(db: Path | str) -> dict[tuple, dict]:
    """The default pooled fit of each scheme: (dip, width) -> its numbers and status."""
    rows = sql(db, f"SELECT dip_deg, ore_width_m, method, status, {', '.join(FIT_VALUES)} FROM scheme_fit")
    return {(r.dip_deg, r.ore_width_m): dict(r._mapping) for r in rows}


def assert_same_fits(got: dict, want: dict) -> None:
    assert got.keys() == want.keys() and want
    for key, row in want.items():
        for name, value in row.items():
            if isinstance(value, float):
                assert got[key][name] == pytest.approx(value, rel=1e-9, nan_ok=True), (key, name)
            else:
                assert got[key][name] == value, (key, name)


@pytest.fixture(scope="module")
def clean_run(prefect_env, batch, work_dir) -> Path:
    """The database of one uninterrupted ``drawlab run`` of the batch."""
    db = work_dir / "clean.db"
    done = subprocess.run(command(batch, db, work_dir / "clean-out"), env=prefect_env, capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return db


def scheme_count(db: Path | str) -> int:
    return sql(db, "SELECT COUNT(*) FROM scheme")[0][0]


LAST_FIT = re.compile(rf"^\s+fit\s+\[{len(SCHEMES)}/{len(SCHEMES)}\]")


def db_of(db_url: str) -> Path | str:
    """The conftest ``db_url`` as these helpers take it: a SQLite file's Path, else the URL."""
    return Path(db_url.removeprefix("sqlite:///")) if db_url.startswith("sqlite:///") else db_url


def test_sigkill_at_each_phase_leaves_whole_files_and_a_consistent_database_and_a_rerun_matches_a_clean_run(
        prefect_env, batch, clean_run, db_url, tmp_path):
    """Four runs killed, each where the run before stopped: during ingest, between the fits and
    the grids, while a grid file is written, while the report is written. A fifth run finishes."""
    db, out = db_of(db_url), tmp_path / "kill-out"
    n_tests = len(expected_counts(batch))
    cmd = command(batch, db, out)
    hit, missed = [], []

    def after_kill(point: str, counts: bool = True) -> None:
        """The kill landed where meant (``counts``): say so; the database and every file are whole."""
        (hit if counts else missed).append(point)
        print(f"kill point {'hit' if counts else 'missed'} ({db_url.split(':')[0]}): {point}")
        check_consistent(db, batch)
        check_files(out)
        # the killed run is still 'running' (nobody could record it); its start marked the one before
        statuses = [status for _, status in run_status(db)]
        assert statuses == ["interrupted"] * (len(hit) + len(missed) - 1) + ["running"], statuses

    proc, _ = start_run(cmd, prefect_env)
    stored = kill_during_ingest(proc, db, n_tests)
    after_kill(f"during ingest: {stored} of {n_tests} tests stored")

    proc, lines = start_run(cmd, prefect_env)
    seen = kill_at_line(proc, lines, LAST_FIT)
    # grids follow each scheme's fit as it finishes, so another scheme's grid may be under way:
    # the last fitted scheme's grid, at least, cannot be whole yet
    whole = list((out / "grids").glob("*.nc")) if (out / "grids").exists() else []
    assert len(whole) < len(SCHEMES), f"every grid was written before the kill: {whole}"
    after_kill(f"between fit and grid: after '{seen[-1].strip()}' ({len(whole)} of {len(SCHEMES)} grids whole)")

    grid_tmp = kill_mid_write(cmd, prefect_env, [out / "grids"], after_kill, "a grid")
    kill_mid_write(cmd, prefect_env, [out / "report"], after_kill, "the report", last="report.html")
    assert not grid_tmp.exists(), "the run after the grid kill did not remove its temporary file"

    done = subprocess.run(cmd, env=prefect_env, capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, f"kills {hit}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    killed = len(hit) + len(missed)
    assert len(hit) == 4 and run_status(db) == [(i, "interrupted") for i in range(1, killed + 1)] + [
        (killed + 1, "completed")], (hit, missed)
    assert not temporary_files(out), temporary_files(out)
    fit_rows = check_consistent(db, batch)
    assert len(fit_rows) == len(SCHEMES) == scheme_count(db)
    assert all(n == len(METHODS) * (1 + REPETITIONS) for n in fit_rows.values()), fit_rows
    assert_complete_files(out)
    assert (out / "report" / "report.html").exists() and len(list((out / "grids").glob("*.nc"))) == len(SCHEMES)
    assert_same_fits(fits_of(db), fits_of(clean_run))


def stored_by_url(url: str) -> tuple[int, dict[int, int], list]:
    """Through SQLAlchemy, on either backend: tests stored, fit rows per scheme id, the runs."""
    from sqlalchemy import select, text

    from models.tables import PipelineRun
    from pipeline.store.db import make_engine

    engine = make_engine(url)
    try:
        with engine.connect() as c:
            n_tests = c.execute(text("SELECT COUNT(*) FROM test")).scalar_one()
            fits = dict(c.execute(text("SELECT scheme_id, COUNT(*) FROM fit_result GROUP BY scheme_id")).all())
            runs = c.execute(select(PipelineRun.run_id, PipelineRun.status, PipelineRun.started_at,
                                    PipelineRun.finished_at).order_by(PipelineRun.run_id)).all()
    finally:
        engine.dispose()
    return n_tests, fits, runs


def test_two_runs_on_one_database_at_once_overlap_both_finish_and_lose_nothing(prefect_env, batch, work_dir,
                                                                               db_url, tmp_path):
    out = tmp_path / "twice-out"
    cmd = [DRAWLAB, "run", "--data", str(batch), "--db", db_url, "--out", str(out)]
    procs = [subprocess.Popen(cmd, env=prefect_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for _ in range(2)]
    outputs = [p.communicate(timeout=RUN_TIMEOUT_S)[0] for p in procs]
    for p, text in zip(procs, outputs):
        assert p.returncode == 0, text[-3000:]
    check_consistent(db_of(db_url), batch)
    n_tests, fit_rows, runs = stored_by_url(db_url)
    assert n_tests == len(expected_counts(batch))
    assert [(r.run_id, r.status) for r in runs] == [(1, "completed"), (2, "completed")]
    (_, _, start_1, end_1), (_, _, start_2, end_2) = runs
    assert start_1 < end_2 and start_2 < end_1, f"the runs did not overlap: {runs}"
    assert len(fit_rows) == len(SCHEMES)
    assert all(n == len(METHODS) * (1 + REPETITIONS) for n in fit_rows.values()), fit_rows
    assert_complete_files(out)


def test_a_read_only_output_folder_gives_a_clear_error_not_a_traceback(prefect_env, batch, work_dir):
    out = work_dir / "read-only-out"
    out.mkdir(mode=0o555)
    out.chmod(0o555)
    db = work_dir / "ro.db"
    root = os.geteuid() == 0
    if root and not shutil.which("setpriv"):
        pytest.skip("running as root without setpriv: a mode-0555 folder is writable to root")
    prefix = DROP_DAC if root else []
    probe = subprocess.run([*prefix, sys.executable, "-c", f"open({str(out / 'probe')!r}, 'w')"], capture_output=True)
    assert probe.returncode != 0  # the folder really is read-only for the run
    done = subprocess.run([*prefix, *command(batch, db, out)], env=prefect_env, capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S)
    text = done.stdout + done.stderr
    assert not list(out.iterdir())  # nothing was written there
    assert done.returncode != 0, text[-3000:]
    assert str(out) in text, text[-3000:]
    assert "Traceback (most recent call last)" not in text, text[-3000:]


def table_rows(db: Path) -> dict[str, int]:
    """Rows of every table, read from ``db`` alone."""
    with closing(sqlite3.connect(db)) as con:
        tables = [r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
        return {t: con.execute(f'SELECT COUNT(*) FROM "{t}"').fetchone()[0] for t in tables}


def copied_alone(db: Path, where: Path) -> Path:
    """A copy of the database file without its -wal and -shm side files, as a user mails it."""
    where.mkdir()
    return Path(shutil.copy2(db, where / db.name))


def rollback_mode_alone(db: Path) -> bool:
    """The file is in rollback-journal mode (header bytes 18, 19 = 1; WAL: 2), nothing beside it:
    it opens anywhere, read-only media included."""
    side = [p for p in db.parent.iterdir() if p.name.startswith(db.name + "-")]
    return db.read_bytes()[18:20] == b"\x01\x01" and not side


def test_after_run_and_ingest_the_database_file_alone_holds_every_row(batch, work_dir, clean_run):
    db = clean_run  # a finished drawlab run's database
    assert rollback_mode_alone(db)
    copy = copied_alone(db, work_dir / "mailed-run")
    rows = table_rows(copy)
    assert rows == table_rows(db)  # the copy has what the database has, side files or not
    assert rows["test"] == len(expected_counts(batch)) and rows["fit_result"] > 0 and rows["run_step"] > 0
    assert rows["pipeline_run"] == 1
    ingest_db = work_dir / "ingest-alone.db"
    one = sorted(p for p in batch.iterdir() if p.is_dir())[0]
    stored = subprocess.run([DRAWLAB, "ingest", str(one), "--db", f"sqlite:///{ingest_db}"], capture_output=True,
                            text=True, timeout=RUN_TIMEOUT_S)
    assert stored.returncode == 0, stored.stderr
    assert rollback_mode_alone(ingest_db)
    rows = table_rows(copied_alone(ingest_db, work_dir / "mailed-ingest"))
    assert rows["test"] == 1 and rows["marker"] == expected_counts(batch)[one.name][0]


def assert_complete_files(out: Path) -> None:
    """Every file under ``out`` is whole: netCDF opens, text decodes; no temporary file left."""
    import xarray as xr

    leftovers = [p for p in out.rglob("*") if p.name.endswith(".tmp")]
    assert not leftovers, leftovers
    for path in out.rglob("*"):
        if path.suffix == ".nc":
            with xr.open_dataset(path) as ds:
                assert ds.attrs["parameters_sha256"] and ds["log_discharge"].values.size > 0
        elif path.suffix in (".html", ".md"):
            assert path.read_text(encoding="utf-8").strip()
        elif path.suffix == ".png":
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def user_env(work_dir: Path) -> dict[str, str]:
    """A user's terminal: no Prefect server set (drawlab starts a temporary one)."""
    home = work_dir / "user-prefect-home"
    home.mkdir(exist_ok=True)
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_API")}
    return {**env, "PREFECT_HOME": str(home), "PYTHONUNBUFFERED": "1"}


def start_and_interrupt(cmd, env, when, signals: int = 1):
    """Start ``cmd`` in its own process group; at the first output line for which ``when``
    is true, send SIGINT ``signals`` times to the group (as a terminal's Ctrl-C does)."""
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    seen = []
    for line in proc.stdout:
        seen.append(line)
        if when(line):
            break
    else:
        pytest.fail("the run ended before the moment to interrupt it:\n" + "".join(seen[-40:]))
    for _ in range(signals):
        os.killpg(proc.pid, signal.SIGINT)
    rest, _ = proc.communicate(timeout=120)  # "within a few seconds": a limit, not a measurement
    return proc.returncode, "".join(seen) + rest


@pytest.fixture(scope="module")
def big_batch(work_dir) -> Path:
    folder = work_dir / "big-batch"
    simulate_batch(folder, table1_schemes(), repetitions=3, seed=5)
    return folder


def run_status(db: Path | str) -> list[tuple[int, str]]:
    return [tuple(r) for r in sql(db, "SELECT run_id, status FROM pipeline_run ORDER BY run_id")]


def test_ctrl_c_mid_run_stops_it_records_it_interrupted_and_leaves_only_whole_files(big_batch, work_dir):
    db, out = work_dir / "ctrl-c.db", work_dir / "ctrl-c-out"
    first_grid = re.compile(r"^\s+grid\s+\[1/\d+\]")  # fits done, grids being written: files at stake
    code, text = start_and_interrupt(command(big_batch, db, out), user_env(work_dir), first_grid.match)
    assert code == 130, text[-3000:]
    recorded = re.search(r"interrupted \(Ctrl-C[^)]*\): run 1 recorded as interrupted;", text)
    # rarely a stopped task still holds SQLite's write lock: then it says so, and the next start marks the run
    later = re.search(r"interrupted \(Ctrl-C[^)]*\): run - recorded as interrupted \(not recorded now: "
                      r"database is locked; the next run will\)", text)
    assert recorded or later, text[-3000:]
    assert "Traceback" not in text and "completed" not in text.split("grid    [1/")[-1], text[-3000:]
    if later:
        assert run_status(db) == [(1, "running")]
        from pipeline.store.db import make_engine, session_factory
        from pipeline.store.runlog import mark_dead_runs

        engine = make_engine(f"sqlite:///{db}")
        with session_factory(engine).begin() as session:
            assert mark_dead_runs(session) == [1]
        engine.dispose()
    assert run_status(db) == [(1, "interrupted")]
    check_consistent(db, big_batch)
    assert_complete_files(out)
    assert table_rows(copied_alone(db, work_dir / "ctrl-c-copy"))["test"] == len(list(big_batch.iterdir())) - 1
    assert not servers_of(user_env(work_dir)["PREFECT_HOME"]), "the temporary Prefect server outlived drawlab"


def servers_of(prefect_home: str) -> list[int]:
    """Pids of Prefect API servers (uvicorn) started with this PREFECT_HOME."""
    found = []
    for proc in Path("/proc").iterdir():
        try:
            cmdline = (proc / "cmdline").read_bytes()
            env = (proc / "environ").read_bytes()
        except OSError:
            continue
        if b"uvicorn" in cmdline and f"PREFECT_HOME={prefect_home}".encode() in env.split(b"\0"):
            found.append(int(proc.name))
    return found


def test_ctrl_c_while_the_temporary_server_starts_records_nothing_and_says_so(batch, work_dir):
    """The run is recorded by the flow, after the temporary server is up: a Ctrl-C before
    that leaves no run to mark, and the message says so (no "run - recorded")."""
    db, out, home = work_dir / "ctrl-c-start.db", work_dir / "ctrl-c-start-out", work_dir / "start-prefect-home"
    home.mkdir()
    env = {**user_env(work_dir), "PREFECT_HOME": str(home), "DRAWLAB_SERVER_HOME": str(work_dir / "no-warm-server")}
    assert subprocess.run([DRAWLAB, "init", "--db", as_url(db)], capture_output=True, timeout=120).returncode == 0
    proc = subprocess.Popen(command(batch, db, out), env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    deadline = time.monotonic() + RUN_TIMEOUT_S  # a limit, not a measurement
    while not servers_of(str(home)) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)  # the temporary server's process is there: drawlab waits for it to answer
    os.killpg(proc.pid, signal.SIGINT)
    text, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, text[-3000:]
    assert "interrupted (Ctrl-C) before the run started: nothing recorded, no step ran" in text, text[-3000:]
    assert "recorded as interrupted" not in text and "Traceback" not in text, text[-3000:]
    assert run_status(db) == []
    while servers_of(str(home)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not servers_of(str(home)), "the temporary Prefect server outlived drawlab"


def analysis_workers_of(tag: str) -> list[int]:
    """Pids of live worker processes (``multiprocessing`` spawn children) whose environment
    carries ``DRAWLAB_FAULT_TAG=tag``."""
    found = []
    for proc in Path("/proc").iterdir():
        try:
            cmdline = (proc / "cmdline").read_bytes()
            env = (proc / "environ").read_bytes()
            state = (proc / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            continue
        if b"spawn_main" in cmdline and f"DRAWLAB_FAULT_TAG={tag}".encode() in env.split(b"\0") and state != "Z":
            found.append(int(proc.name))
    return found


@pytest.mark.parametrize("how", ["ctrl-c", "sigkill"])
def test_a_run_stopped_while_its_workers_fit_leaves_no_worker_behind(how, prefect_env, big_batch, work_dir):
    """Stopped at its first finished fit, the others still computing in worker processes: a
    Ctrl-C to the terminal's group, or SIGKILL to drawlab alone (its workers are not told)."""
    tag = f"{how}-{os.getpid()}-{time.monotonic_ns()}"
    env = {**prefect_env, "DRAWLAB_FAULT_TAG": tag, "DRAWLAB_ANALYSIS_WORKERS": "2"}
    db, out = work_dir / f"workers-{how}.db", work_dir / f"workers-{how}-out"
    proc, lines = start_run(command(big_batch, db, out), env)
    first_fit = re.compile(r"^\s+fit\s+\[1/\d+\]")
    seen = []
    while (line := lines.get(timeout=RUN_TIMEOUT_S)) is not None and not first_fit.match(line):
        seen.append(line)
    assert line is not None, "the run ended before its first fit:\n" + "".join(seen[-40:])
    workers = analysis_workers_of(tag)
    assert workers, "no analysis worker process while the schemes were being fitted"
    if how == "ctrl-c":
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=120) == 130
    else:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    deadline = time.monotonic() + 15  # a worker notices its parent gone at once: a limit, not a measurement
    while analysis_workers_of(tag) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = analysis_workers_of(tag)
    if left:  # clean up before failing
        for pid in left:
            os.kill(pid, signal.SIGKILL)
    assert not left, f"worker processes {left} outlived the {how} of drawlab"
    check_consistent(db, big_batch)


def test_a_second_ctrl_c_exits_at_once_and_the_next_run_marks_the_run_interrupted(prefect_env, big_batch,
                                                                                   work_dir):
    db, out = work_dir / "ctrl-c-twice.db", work_dir / "ctrl-c-twice-out"
    code, text = start_and_interrupt(command(big_batch, db, out), prefect_env,
                                     lambda line: bool(re.match(r"^\s+fit\s+\[1/", line)), signals=2)
    assert code == 130, text[-3000:]
    first = run_status(db)[0][1]
    assert first in ("running", "interrupted")  # the second Ctrl-C may come before the record is written
    check_consistent(db, big_batch)
    done = subprocess.run(command(big_batch, db, out), env=prefect_env, capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S)
    assert run_status(db) == [(1, "interrupted"), (2, "completed")], done.stdout[-3000:]
    assert done.returncode == 0, done.stdout[-3000:]
    assert ("run 1 had stopped without finishing" in done.stdout) == (first == "running"), done.stdout[-3000:]
    assert_complete_files(out)
