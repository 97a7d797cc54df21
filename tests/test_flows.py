"""The Prefect flow, against a real (test-harness) Prefect API: steps counted, not timed."""

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("PREFECT_HOME", tempfile.mkdtemp(prefix="drawlab-prefect-"))
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")

import pytest  # noqa: E402
from sqlalchemy import text  # noqa: E402

from pipeline.labfiles.simulated import simulate_batch
from pipeline.model.synthetic import table1_schemes  # noqa: E402
from pipeline.run import flows  # noqa: E402
from pipeline.store.db import make_engine  # noqa: E402

SCHEMES = [table1_schemes()[1], table1_schemes()[4]]  # 55/32 and 50/40
DRAWLAB = str(Path(sys.executable).with_name("drawlab"))


@pytest.fixture(scope="module", autouse=True)
def prefect_api():
    from prefect.testing.utilities import prefect_test_harness

    from tests.conftest import PREFECT_STARTUP_TIMEOUT_S

    with prefect_test_harness(server_startup_timeout=PREFECT_STARTUP_TIMEOUT_S):
        yield


@pytest.fixture
def batch(tmp_path):
    simulate_batch(tmp_path / "batch", SCHEMES, repetitions=2, seed=9)
    return tmp_path / "batch"


def run(batch, tmp_path, db_url=None, **kw):
    db_url = db_url or f"sqlite:///{tmp_path / 'flow.db'}"
    return flows.drawlab_run(data=str(batch), db_url=db_url, out=str(tmp_path / "out"),
                             grids=kw.pop("grids", False), report=kw.pop("report", False), **kw), db_url


def in_this_process(monkeypatch):
    """Analyses in the task threads, where a monkeypatched function reaches them (a worker
    process imports the real one)."""
    from pipeline.run.workers import WORKERS_ENV

    monkeypatch.setenv(WORKERS_ENV, "1")


def counts(result, step):
    mine = [s for s in result["steps"] if s.step == step]
    return {k: sum(s.status == k for s in mine) for k in ("ran", "skipped", "failed")}


def test_first_run_runs_everything_and_records_each_step(batch, tmp_path, db_url):
    result, _ = run(batch, tmp_path, db_url)
    assert result["status"] == "completed" and result["run_id"] == 1
    assert counts(result, "ingest") == {"ran": 4, "skipped": 0, "failed": 0}
    assert counts(result, "fit") == {"ran": 2, "skipped": 0, "failed": 0}
    assert counts(result, "contour") == {"ran": 2, "skipped": 0, "failed": 0}
    with make_engine(db_url).connect() as c:
        rows = c.execute(text("SELECT step, subject, status FROM run_step WHERE run_id = 1")).all()
        assert {(r.step, r.subject) for r in rows if r.step == "fit"} == {("fit", "D55-W32"), ("fit", "D50-W40")}
        assert c.execute(text("SELECT status FROM pipeline_run WHERE run_id = 1")).scalar() == "completed"
        # where its grids are, for drawlab export --out elsewhere
        assert c.execute(text("SELECT out_dir FROM pipeline_run WHERE run_id = 1")).scalar() == str(tmp_path / "out")


def test_unchanged_rerun_fits_nothing_and_says_why(batch, tmp_path, db_url):
    run(batch, tmp_path, db_url)
    result, _ = run(batch, tmp_path, db_url)
    assert result["run_id"] == 2
    assert counts(result, "ingest") == {"ran": 0, "skipped": 4, "failed": 0}
    assert counts(result, "fit") == {"ran": 0, "skipped": 2, "failed": 0}
    with make_engine(db_url).connect() as c:
        reasons = c.execute(text("SELECT DISTINCT reason FROM run_step WHERE run_id = 2 AND step = 'fit'")).all()
    assert reasons == [("inputs and code unchanged",)]


def test_a_replaced_test_reruns_only_its_scheme(batch, tmp_path, db_url):
    run(batch, tmp_path, db_url)
    changed = tmp_path / "changed"
    shutil.copytree(batch, changed)
    with open(changed / "D50-W40-R2" / "test.toml", "a") as fh:
        fh.write("drawpoint_width = 120.0\n")
    result, _ = run(changed, tmp_path, db_url, replace=True)
    assert counts(result, "ingest") == {"ran": 1, "skipped": 3, "failed": 0}
    fits = {s.subject: s.status for s in result["steps"] if s.step == "fit"}
    assert fits == {"D50-W40": "ran", "D55-W32": "skipped"}


def test_a_failing_scheme_does_not_stop_the_others(batch, tmp_path, monkeypatch):
    import pipeline.store.analysis as analysis
    from pipeline.model.fits import METHODS

    real = analysis.analyse_scheme

    def broken_for_50_degrees(data, unit="dm", methods=METHODS, **options):
        if data.dip_deg == 50.0:
            raise FloatingPointError("injected fault")
        return real(data, unit, methods, **options)

    monkeypatch.setattr(analysis, "analyse_scheme", broken_for_50_degrees)
    in_this_process(monkeypatch)
    result, db_url = run(batch, tmp_path)
    fits = {s.subject: (s.status, s.reason) for s in result["steps"] if s.step == "fit"}
    assert fits["D55-W32"][0] == "ran"
    assert fits["D50-W40"] == ("failed", "FloatingPointError: injected fault")
    assert result["status"] == "completed_with_failures"
    with make_engine(db_url).connect() as c:
        assert c.execute(text("SELECT COUNT(*) FROM scheme_fit")).scalar() == 1


def test_refused_tests_are_failed_ingest_steps(batch, tmp_path):
    (batch / "D55-W32-R1" / "draws.csv").write_text("step,mass\n1,-2.0\n")
    result, _ = run(batch, tmp_path)
    failed = [s for s in result["steps"] if s.step == "ingest" and s.status == "failed"]
    assert len(failed) == 1 and "draws.csv" in failed[0].reason and "mass" in failed[0].reason
    assert counts(result, "fit") == {"ran": 2, "skipped": 0, "failed": 0}  # the other tests still fit


def test_run_command_against_the_api_ingests_fits_and_summarises(batch, tmp_path, db_url):
    from prefect.settings import PREFECT_API_URL

    env = {**os.environ, "PREFECT_API_URL": PREFECT_API_URL.value()}
    db = db_url
    cmd = [DRAWLAB, "run", "--data", str(batch), "--db", db, "--out", str(tmp_path / "out")]
    done = subprocess.run(cmd, capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    assert "ingest  4 ran" in done.stdout and "fit     2 ran" in done.stdout
    assert "D55-W32" in done.stdout and "D50-W40" in done.stdout and "run 1 completed" in done.stdout
    again = subprocess.run(cmd, capture_output=True, text=True, env=env)
    assert again.returncode == 0, again.stderr
    assert "ingest  4 skipped" in again.stdout and "fit     2 skipped" in again.stdout
    assert "skipped x2: inputs and code unchanged" in again.stdout
    missing = subprocess.run([DRAWLAB, "run", "--data", str(tmp_path / "nope"), "--db", db],
                             capture_output=True, text=True, env=env)
    assert missing.returncode == 2 and "does not exist" in missing.stderr


def test_a_forced_run_says_which_results_of_the_old_fit_it_removed_and_removes_their_files(batch, tmp_path):
    from prefect.settings import PREFECT_API_URL

    env = {**os.environ, "PREFECT_API_URL": PREFECT_API_URL.value()}
    db, out = str(tmp_path / "lab.db"), tmp_path / "out"
    cmd = [DRAWLAB, "run", "--data", str(batch), "--db", db, "--out", str(out)]
    assert subprocess.run(cmd, capture_output=True, text=True, env=env).returncode == 0
    made = subprocess.run([DRAWLAB, "forecast", "--scheme", "D55-W32", "--db", db, "--out", str(out), "--draws", "30",
                           "--samples", "0"], capture_output=True, text=True, env=env)
    assert made.returncode == 0, made.stderr
    nc = out / "forecast" / "drawlab_forecast_D55-W32_default.nc"
    assert nc.exists()
    forced = subprocess.run([*cmd, "--force"], capture_output=True, text=True, env=env)
    assert forced.returncode == 0, forced.stderr
    notes = [line.strip() for line in forced.stdout.splitlines() if line.strip().startswith("note: ")]
    assert notes == [f"note: D55-W32: refitted (--force), so what its old fit made is removed: forecast default and "
                     f"1 file ({nc}); drawlab forecast, stope or design makes them anew from the new fit"], forced.stdout
    assert not nc.exists()  # rows and files agree
    with make_engine(f"sqlite:///{db}").connect() as c:
        assert c.execute(text("SELECT COUNT(*) FROM forecast_summary")).scalar() == 0


@pytest.fixture
def four_schemes(tmp_path):
    """Four schemes x 2 repetitions: 8 ingest and 4 fit tasks, enough to occupy two workers."""
    simulate_batch(tmp_path / "four", [table1_schemes()[i] for i in (0, 1, 3, 4)], repetitions=2, seed=9)
    return tmp_path / "four"


def test_dask_runs_the_tasks_in_two_worker_processes(four_schemes, tmp_path, monkeypatch):
    from prefect.settings import PREFECT_API_URL
    from prefect_dask import DaskTaskRunner

    monkeypatch.setenv("PREFECT_API_URL", PREFECT_API_URL.value())  # the workers report to the same API
    runner = DaskTaskRunner(cluster_kwargs={"n_workers": 2, "processes": True, "threads_per_worker": 1})
    db_url = f"sqlite:///{tmp_path / 'dask.db'}"
    result = flows.drawlab_run.with_options(task_runner=runner)(
        data=str(four_schemes), db_url=db_url, out=str(tmp_path / "out"), grids=False, report=False)
    assert result["status"] == "completed"
    processes = {s.process for s in result["steps"] if s.step in ("ingest", "fit")}
    assert os.getpid() not in processes and len(processes) == 2, processes  # both workers, never this process
    assert counts(result, "ingest") == {"ran": 8, "skipped": 0, "failed": 0}
    assert counts(result, "fit") == {"ran": 4, "skipped": 0, "failed": 0}
    with make_engine(db_url).connect() as c:
        assert c.execute(text("SELECT COUNT(*) FROM scheme_fit")).scalar() == 4


def test_run_command_with_a_local_dask_cluster_stores_every_fit(batch, tmp_path):
    from prefect.settings import PREFECT_API_URL

    env = {**os.environ, "PREFECT_API_URL": PREFECT_API_URL.value()}
    db = f"sqlite:///{tmp_path / 'dask-cli.db'}"
    done = subprocess.run([DRAWLAB, "run", "--dask", "local", "--data", str(batch), "--db", db, "--out",
                           str(tmp_path / "out")], capture_output=True, text=True, env=env, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "ingest  4 ran" in done.stdout and "fit     2 ran" in done.stdout and "run 1 completed" in done.stdout
    with make_engine(db).connect() as c:
        assert c.execute(text("SELECT status FROM pipeline_run")).all() == [("completed",)]
        assert c.execute(text("SELECT COUNT(*) FROM scheme_fit")).scalar() == 2
        assert c.execute(text("SELECT COUNT(*) FROM run_step WHERE step = 'fit' AND status = 'ran'")).scalar() == 2


def test_unchanged_rerun_leaves_grid_files_untouched(batch, tmp_path, db_url):
    first, _ = run(batch, tmp_path, db_url, grids=True, report=True)
    assert counts(first, "grid") == {"ran": 2, "skipped": 0, "failed": 0}
    assert counts(first, "report") == {"ran": 1, "skipped": 0, "failed": 0}
    grids = sorted((tmp_path / "out" / "grids").glob("*.nc"))
    assert len(grids) == 2
    before = {g: (g.stat().st_mtime_ns, g.stat().st_ino) for g in grids}
    second, _ = run(batch, tmp_path, db_url, grids=True, report=True)
    assert counts(second, "fit") == {"ran": 0, "skipped": 2, "failed": 0}
    assert counts(second, "grid") == {"ran": 0, "skipped": 2, "failed": 0}
    assert {g: (g.stat().st_mtime_ns, g.stat().st_ino) for g in grids} == before


def _default_fit_of_50_degrees(monkeypatch, change):
    """Make the pooled default fit of the 50-degree scheme come back changed."""
    import pipeline.analysis.scheme as analysis

    real = analysis.fit_scheme

    def fit(obs, method, z_l=None, **options):
        result = real(obs, method, z_l, **options)
        pooled = obs.dip_deg == 50.0 and len(set(obs.test_index.tolist())) > 1
        return change(result) if pooled and method == analysis.DEFAULT_METHOD else result

    monkeypatch.setattr(analysis, "fit_scheme", fit)
    in_this_process(monkeypatch)


def test_a_failed_default_fit_is_a_failed_step_and_the_run_completed_with_failures(batch, tmp_path, monkeypatch):
    from pipeline.model.fits.result import failed

    _default_fit_of_50_degrees(monkeypatch, lambda r: failed(r.method, "injected: no convergence", r.unit, r.dip_deg,
                                                             n_tests=r.n_tests))
    result, db_url = run(batch, tmp_path)
    fits = {s.subject: (s.status, s.reason) for s in result["steps"] if s.step == "fit"}
    from pipeline.model.fits import DEFAULT_METHOD

    assert fits["D50-W40"] == ("failed", f"D50-W40: {DEFAULT_METHOD} fit failed: injected: no convergence")
    assert fits["D55-W32"][0] == "ran"
    assert result["status"] == "completed_with_failures"
    with make_engine(db_url).connect() as c:
        assert c.execute(text("SELECT status FROM pipeline_run")).scalar() == "completed_with_failures"
        assert c.execute(text("SELECT status FROM run_step WHERE step = 'fit' AND subject = 'D50-W40'")).scalar() \
            == "failed"


def test_a_suspect_default_fit_ran_and_says_it_is_suspect(batch, tmp_path, monkeypatch):
    import dataclasses

    from pipeline.model.fits import DEFAULT_METHOD

    _default_fit_of_50_degrees(monkeypatch, lambda r: dataclasses.replace(r, status="suspect",
                                                                          message="at a bound: beta1"))
    result, _ = run(batch, tmp_path)
    fits = {s.subject: (s.status, s.reason) for s in result["steps"] if s.step == "fit"}
    assert fits["D50-W40"] == ("ran", f"{DEFAULT_METHOD} fit suspect: at a bound: beta1")
    assert "suspect" not in fits["D55-W32"][1]
    assert result["status"] == "completed"


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_a_run_whose_process_is_gone_is_marked_interrupted_and_its_temporary_files_removed(batch, tmp_path):
    import socket

    from pipeline.core.tempfiles import temporary_name

    first, db_url = run(batch, tmp_path)
    dead, host = _dead_pid(), socket.gethostname()
    with make_engine(db_url).begin() as c:
        for pid, hostname in ((dead, host), (dead, "another-host"), (os.getpid(), host)):
            c.execute(text("INSERT INTO pipeline_run (started_at, status, code_version, pid, hostname) "
                           "VALUES (CURRENT_TIMESTAMP, 'running', 'x', :pid, :host)"), {"pid": pid, "host": hostname})
    grids = tmp_path / "out" / "grids"
    grids.mkdir(parents=True)
    stale = grids / f".drawlab_grid_dip55_width0.32m.nc.{dead}.140.tmp"  # the name older versions used
    stale_here = temporary_name(grids / "x.nc").with_name(f".x.nc.{socket.gethostname()}-{dead}.7.tmp")
    live = temporary_name(grids / "y.nc")  # this process: alive
    elsewhere = grids / f".z.nc.another-host-{dead}.7.tmp"
    for path in (stale, stale_here, live, elsewhere):
        path.write_bytes(b"half")
    second, _ = run(batch, tmp_path)
    assert second["found_dead"] == [2]
    with make_engine(db_url).connect() as c:
        statuses = dict(c.execute(text("SELECT run_id, status FROM pipeline_run")).all())
    assert statuses == {1: "completed", 2: "interrupted", 3: "running", 4: "running", 5: "completed"}
    assert not stale.exists() and not stale_here.exists() and live.exists() and elsewhere.exists()


def test_a_refused_test_is_printed_once(batch, tmp_path):
    from prefect.settings import PREFECT_API_URL

    (batch / "D55-W32-R1" / "draws.csv").write_text("step,mass\n1,-2.0\n")
    env = {**os.environ, "PREFECT_API_URL": PREFECT_API_URL.value()}
    done = subprocess.run([DRAWLAB, "run", "--data", str(batch), "--db", f"sqlite:///{tmp_path / 'r.db'}", "--out",
                           str(tmp_path / "out")], capture_output=True, text=True, env=env)
    assert done.returncode == 1
    text = done.stdout + done.stderr
    assert text.count("draws.csv") == 1 and "FAILED D55-W32-R1" in done.stdout, text


def test_run_on_a_folder_without_tests_says_so_and_exits_1(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    done = subprocess.run([DRAWLAB, "run", "--data", str(empty), "--db", f"sqlite:///{tmp_path / 'e.db'}"],
                          capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 1
    assert done.stderr.strip() == (f"error: no test folder found under {empty} (a test folder holds test.toml, "
                                   "markers.csv and draws.csv)")
    assert "lengths in -" not in done.stdout


def test_the_default_data_folder_missing_names_the_folder_looked_for(tmp_path):
    done = subprocess.run([DRAWLAB, "run", "--db", f"sqlite:///{tmp_path / 'd.db'}"], capture_output=True, text=True,
                          cwd=tmp_path)
    assert done.returncode == 2
    assert done.stderr.strip() == (f"error: data folder sample_data does not exist (looked for "
                                   f"{tmp_path / 'sample_data'}; give one with --data)")


def test_prefect_shows_no_usage_notice_on_a_first_run(tmp_path):
    """Prefect prints its notice on a terminal only, the first time: run under a pseudo-terminal."""
    import pty

    env = {k: v for k, v in os.environ.items() if k not in ("DO_NOT_TRACK", "CI") and not k.startswith("PREFECT_")}
    env["PREFECT_HOME"] = str(tmp_path / "fresh-home")
    controller, terminal = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-c", "import pipeline.run.flows; print('imported')"], stdout=terminal,
                            stderr=terminal, env=env)
    os.close(terminal)
    chunks = []
    while True:
        try:
            chunk = os.read(controller, 4096)
        except OSError:  # the terminal closed
            break
        if not chunk:
            break
        chunks.append(chunk)
    proc.wait(timeout=120)
    os.close(controller)
    text = b"".join(chunks).decode(errors="replace")
    assert "imported" in text and "anonymous usage" not in text, text


def test_a_task_that_raises_is_a_recorded_failed_step_and_the_run_completed_with_failures(batch, tmp_path,
                                                                                          monkeypatch):
    import pipeline.store.grids as gridstore

    def broken(*_args, **_kw):
        raise RuntimeError("injected: grid writer broke")

    monkeypatch.setattr(gridstore, "write_grid", broken)
    result, db_url = run(batch, tmp_path, grids=True)
    assert counts(result, "grid") == {"ran": 0, "skipped": 0, "failed": 2}
    assert result["status"] == "completed_with_failures"
    with make_engine(db_url).connect() as c:
        assert c.execute(text("SELECT status FROM pipeline_run")).scalar() == "completed_with_failures"
        rows = c.execute(text("SELECT status, reason FROM run_step WHERE step = 'grid'")).all()
    assert [r.status for r in rows] == ["failed", "failed"]
    assert all(r.reason == "RuntimeError: injected: grid writer broke" for r in rows)
