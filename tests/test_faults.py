"""Fault tests of ``drawlab run`` as a subprocess: SIGKILL at random points, two runs on one
database at once, and an output folder the process cannot write.

All subprocesses talk to one Prefect API (the test harness, started once for the module).
Kill points are seeded: a number of finished-step lines to wait for, then a delay [s].
"""

from __future__ import annotations

import os
import queue
import random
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

from pipeline.fits import METHODS  # noqa: E402
from pipeline.simulate import simulate_batch, table1_schemes  # noqa: E402

DRAWLAB = str(Path(sys.executable).with_name("drawlab"))
SCHEMES = [table1_schemes()[1], table1_schemes()[4]]  # 55/32 and 50/40: z_L recorded, quick fits
REPETITIONS = 2
RUN_TIMEOUT_S = 600
STEP_LINE = re.compile(r"^\s+(ingest|fit|grid|report)\s+\[\d+/\d+\]")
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

    home = work_dir / "prefect-home"
    home.mkdir()
    with prefect_test_harness():
        yield {**os.environ, "PREFECT_API_URL": PREFECT_API_URL.value(), "PREFECT_HOME": str(home),
               "PREFECT_SERVER_ANALYTICS_ENABLED": "false", "PYTHONUNBUFFERED": "1", "PYTHONFAULTHANDLER": "1"}


@pytest.fixture(scope="module")
def batch(work_dir) -> Path:
    folder = work_dir / "batch"
    simulate_batch(folder, SCHEMES, repetitions=REPETITIONS, seed=31)
    return folder


def command(batch: Path, db: Path, out: Path, *extra: str) -> list[str]:
    return [DRAWLAB, "run", "--data", str(batch), "--db", f"sqlite:///{db}", "--out", str(out), *extra]


def expected_counts(batch: Path) -> dict[str, tuple[int, int]]:
    """test_id -> (markers, draw steps) as the files hold them."""
    def rows(path):
        return len(path.read_text().splitlines()) - 1

    return {f.name: (rows(f / "markers.csv"), rows(f / "draws.csv")) for f in batch.iterdir() if f.is_dir()}


def check_consistent(db: Path, batch: Path) -> dict[int, int]:
    """Integrity, foreign keys, whole tests, whole fit sets; returns fit rows per scheme id."""
    con = sqlite3.connect(db)
    try:
        assert con.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
        assert con.execute("PRAGMA foreign_key_check").fetchall() == []
        tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        if "test" not in tables:  # killed before the schema was committed: nothing to check
            return {}
        want = expected_counts(batch)
        stored = con.execute(
            "SELECT t.test_id, (SELECT COUNT(*) FROM marker m WHERE m.test_pk = t.id),"
            " (SELECT COUNT(*) FROM draw_step d WHERE d.test_pk = t.id) FROM test t").fetchall()
        assert len({r[0] for r in stored}) == len(stored)  # no test twice
        for test_id, n_markers, n_steps in stored:
            assert (n_markers, n_steps) == want[test_id], test_id
        fit_rows = {}
        if "fit_result" not in tables:
            return fit_rows
        for (scheme_id,) in con.execute("SELECT id FROM scheme"):
            tests = [r[0] for r in con.execute("SELECT id FROM test WHERE scheme_id = ?", (scheme_id,))]
            fits = sorted(con.execute("SELECT method, COALESCE(test_pk, 0) FROM fit_result WHERE scheme_id = ?",
                                      (scheme_id,)).fetchall())
            complete = sorted((m, t) for m in METHODS for t in [0, *tests])
            assert fits in ([], complete), (scheme_id, fits)
            points = con.execute("SELECT COUNT(*) FROM iez_boundary_point WHERE scheme_id = ?", (scheme_id,)).fetchone()
            assert fits or points[0] == 0, f"scheme {scheme_id}: IEZ points without fits"
            fit_rows[scheme_id] = len(fits)
        return fit_rows
    finally:
        con.close()


def run_and_kill(cmd, env, lines_before_kill: int, delay_s: float) -> tuple[bool, list[str]]:
    """Start ``cmd``; SIGKILL its process group after that many step lines plus ``delay_s``.

    Returns (killed, stdout lines seen). A run that ends first is not killed.
    """
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            start_new_session=True)
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout] + [lines.put(None)], daemon=True).start()
    seen, steps, deadline = [], 0, time.monotonic() + RUN_TIMEOUT_S
    started = False
    while True:
        line = lines.get(timeout=max(1.0, deadline - time.monotonic()))
        if line is None:
            proc.wait(timeout=60)
            return False, seen
        seen.append(line.rstrip())
        started |= line.startswith("prefect:")
        steps += bool(STEP_LINE.match(line))
        if started and steps >= lines_before_kill:
            break
    time.sleep(delay_s)
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(timeout=60)
    return proc.returncode == -signal.SIGKILL, seen


def scheme_count(db: Path) -> int:
    with closing(sqlite3.connect(db)) as con:
        return con.execute("SELECT COUNT(*) FROM scheme").fetchone()[0]


def test_sigkill_at_random_points_leaves_a_consistent_database_and_the_next_run_finishes(
        prefect_env, batch, work_dir):
    rng = random.Random(20181105)
    db, out = work_dir / "kill.db", work_dir / "kill-out"
    kills = []
    # one kill point per phase: start-up and ingest (4 lines), fits (2), grids and report (3)
    for first, last in ((0, 4), (4, 6), (6, 8)):
        point = (rng.randrange(first, last), rng.uniform(0.0, 1.0))  # -v: skipped steps print lines too
        killed, seen = run_and_kill(command(batch, db, out, "-v"), prefect_env, *point)
        kills.append((point, killed, [s for s in seen if STEP_LINE.match(s)][-1:]))
        if db.exists():
            check_consistent(db, batch)
    assert any(k for _, k, _ in kills), f"no run was killed: {kills}"
    done = subprocess.run(command(batch, db, out), env=prefect_env, capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S)
    fit_rows = check_consistent(db, batch)
    n_tests = len(expected_counts(batch))
    assert len(fit_rows) == len(SCHEMES) == scheme_count(db)
    assert all(n == len(METHODS) * (1 + REPETITIONS) for n in fit_rows.values()), fit_rows
    with closing(sqlite3.connect(db)) as con:
        assert con.execute("SELECT COUNT(*) FROM test").fetchone()[0] == n_tests
    assert done.returncode == 0, f"kills {kills}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"


def test_two_runs_on_one_database_at_once_both_finish_and_lose_nothing(prefect_env, batch, work_dir):
    db, out = work_dir / "twice.db", work_dir / "twice-out"
    procs = [subprocess.Popen(command(batch, db, out), env=prefect_env, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for _ in range(2)]
    outputs = [p.communicate(timeout=RUN_TIMEOUT_S)[0] for p in procs]
    fit_rows = check_consistent(db, batch)
    with closing(sqlite3.connect(db)) as con:
        assert con.execute("SELECT COUNT(*) FROM test").fetchone()[0] == len(expected_counts(batch))
        assert sorted(r[0] for r in con.execute("SELECT run_id FROM pipeline_run")) == [1, 2]
    assert len(fit_rows) == len(SCHEMES)
    assert all(n == len(METHODS) * (1 + REPETITIONS) for n in fit_rows.values()), fit_rows
    for p, text in zip(procs, outputs):
        assert p.returncode == 0, text[-3000:]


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


def test_after_run_and_ingest_the_database_file_alone_holds_every_row(prefect_env, batch, work_dir):
    db, out = work_dir / "alone.db", work_dir / "alone-out"
    done = subprocess.run(command(batch, db, out), env=prefect_env, capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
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


def run_status(db: Path) -> list[tuple[int, str]]:
    with closing(sqlite3.connect(db)) as con:
        return con.execute("SELECT run_id, status FROM pipeline_run ORDER BY run_id").fetchall()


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
        from pipeline.db import make_engine, session_factory
        from pipeline.runlog import mark_dead_runs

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
