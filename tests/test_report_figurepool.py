"""The report's missed figures drawn in worker processes: the same bytes, the same errors, no worker left behind."""

from __future__ import annotations

import multiprocessing
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from pipeline.core.errors import UserError
from pipeline.model.synthetic import table1_schemes
from pipeline.publish import figures
from pipeline.publish.report.figurecache import fg, figure_cache
from pipeline.publish.report.figurepool import MIN_POOL_FIGURES, WORKERS_ENV, worker_count
from tests.labfiles import analysed_database

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def db_path(tmp_path_factory):
    """Two schemes x 2 repetitions analysed: 7 figures (overview, and iez, residuals, repeatability each)."""
    return analysed_database(tmp_path_factory.mktemp("pool"), [table1_schemes()[0], table1_schemes()[4]])


def spawned_workers() -> list[int]:
    """This process's worker processes still running (a killed one not yet reaped is not)."""
    return [p.pid for p in multiprocessing.active_children() if running(p.pid)]


def test_the_pool_draws_every_figure_byte_for_byte_as_this_process_does(db_path, tmp_path, monkeypatch):
    from pipeline.publish.report import read_report_data, write_report
    from pipeline.publish.report.document import build_document
    from pipeline.publish.report.render import FIGURE_CACHE

    data = read_report_data(f"sqlite:///{db_path}")
    monkeypatch.setenv(WORKERS_ENV, "1")
    write_report(data, tmp_path / "here")
    monkeypatch.setenv(WORKERS_ENV, "2")
    with figure_cache(tmp_path / "pool" / FIGURE_CACHE) as cache:
        build_document(data)
        assert len(cache.pending) == 7 and worker_count(len(cache.pending)) == 2
    assert cache.workers == 2 and cache.drawn == 7  # drawn by two worker processes
    write_report(data, tmp_path / "pool")  # every figure from that cache now
    assert not spawned_workers()

    for folder in ("figures", FIGURE_CACHE):
        here = {p.name: p.read_bytes() for p in (tmp_path / "here" / folder).glob("*.png")}
        pool = {p.name: p.read_bytes() for p in (tmp_path / "pool" / folder).glob("*.png")}
        assert len(here) == 7 and here == pool, folder
    html = (tmp_path / "here" / "report.html").read_text(encoding="utf-8")
    assert html.count("<img ") == 7 and html == (tmp_path / "pool" / "report.html").read_text(encoding="utf-8")


def residual_args(i: int, n: int = 400) -> tuple:
    rng = np.random.default_rng(i)
    return (f"scheme {i}", "dm", rng.integers(1, 6, n).astype(float), rng.normal(size=n), rng.random(n) < 0.5)


@pytest.mark.parametrize("workers", ["1", "2"])
def test_a_figure_that_raises_raises_its_own_error_and_keeps_the_ones_drawn(tmp_path, monkeypatch, workers):
    bad = ("t", "dm", np.arange(3.0), np.arange(4.0), np.ones(3, bool))  # arrays of different lengths
    with pytest.raises(Exception) as drawn_here:
        figures.residual_figure(*bad)
    monkeypatch.setenv(WORKERS_ENV, workers)
    with pytest.raises(type(drawn_here.value)) as in_report:
        with figure_cache(tmp_path) as cache:
            good = [fg.residual_figure(*residual_args(i)) for i in range(3)]
            fg.residual_figure(*bad)
    assert str(in_report.value) == str(drawn_here.value)
    assert cache.workers == (2 if workers == "2" else 0)
    assert {p.name for p in tmp_path.glob("*.png")} == {g.path.name for g in good}  # drawn before it: kept
    assert all(g.png == figures.residual_figure(*residual_args(i)) for i, g in enumerate(good))
    assert not list(tmp_path.glob("*.tmp*")) and not spawned_workers()


def test_a_cache_file_that_cannot_be_written_stops_the_workers_at_once(tmp_path, monkeypatch):
    monkeypatch.setenv(WORKERS_ENV, "2")
    with pytest.raises(FileNotFoundError) as failed:
        with figure_cache(tmp_path) as cache:
            for i in range(20):
                fg.residual_figure(*residual_args(i))
            first = next(iter(cache.pending.values()))
            first.path = tmp_path / "no such folder" / first.path.name
    assert failed.traceback and not spawned_workers()  # the traceback alive, the workers not


def test_worker_count_pays_for_workers_only_with_enough_figures_and_idle_cores(monkeypatch):
    monkeypatch.delenv(WORKERS_ENV, raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 4)
    assert worker_count(MIN_POOL_FIGURES - 1, load=0.0) == 0
    assert worker_count(MIN_POOL_FIGURES, load=0.0) == 4
    assert worker_count(MIN_POOL_FIGURES, load=1.0) == 4  # the load of this process alone
    assert worker_count(MIN_POOL_FIGURES, load=2.6) == 2  # others keep 1.6 cores busy
    assert worker_count(500, load=4.0) == 0  # others keep three cores busy: one is left, ours
    monkeypatch.setenv(WORKERS_ENV, "1")
    assert worker_count(500, load=0.0) == 0
    monkeypatch.setenv(WORKERS_ENV, "64")  # asked for: neither the threshold nor the load applies
    assert worker_count(3, load=9.0) == 3
    assert worker_count(500, load=9.0) == 4
    for raw in ("0", "two", "-1"):
        monkeypatch.setenv(WORKERS_ENV, raw)
        with pytest.raises(UserError, match=WORKERS_ENV):
            worker_count(20)


def _count_in_a_daemon(answer) -> None:
    answer.put(worker_count(500))


def test_a_daemonic_process_draws_in_process(monkeypatch):
    """A Dask worker is daemonic (drawlab run --dask): a pool there would fail to start."""
    monkeypatch.setenv(WORKERS_ENV, "2")
    ctx = multiprocessing.get_context("spawn")
    answer = ctx.Queue()
    daemon = ctx.Process(target=_count_in_a_daemon, args=(answer,), daemon=True)
    daemon.start()
    try:
        assert answer.get(timeout=120) == 0
    finally:
        daemon.join(10)
    assert worker_count(500) == (2 if (os.cpu_count() or 1) >= 2 else 0)  # here, not daemonic: the pool


def test_a_wrong_worker_count_is_one_line_and_exit_2(db_path, tmp_path):
    env = {**os.environ, WORKERS_ENV: "many"}
    done = subprocess.run([sys.executable, "-m", "pipeline.cli", "report", "--out", str(tmp_path),
                           "--db", f"sqlite:///{db_path}"], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [
        f"error: {WORKERS_ENV}='many': not a whole number ≥ 1 of processes that draw the report's figures "
        "(1: in drawlab's own process)"]


# --- nothing left running: a child process draws many figures and is stopped ------------

CHILD = textwrap.dedent("""
    import os, signal, sys, threading
    from pathlib import Path
    from tests.test_report_figurepool import residual_args
    from pipeline.publish.report.figurecache import fg, figure_cache

    mode, folder = sys.argv[1], Path(sys.argv[2])

    def report():
        with figure_cache(folder):
            for i in range(60):
                fg.residual_figure(*residual_args(i))

    if mode == "stoprun":  # as drawlab run: the report in a task thread, Ctrl-C stops the tasks
        from pipeline.core.stopping import stoppable, stop_tasks, wait_for_tasks

        def task():
            with stoppable():
                report()

        def on_sigint(*_):
            from tests.test_report_figurepool import spawned_workers

            stop_tasks()
            wait_for_tasks(10.0)  # the task has left: its workers must be gone before os._exit
            print(f"stopped, workers left {len(spawned_workers())}", flush=True)
            os._exit(130)

        signal.signal(signal.SIGINT, on_sigint)
        thread = threading.Thread(target=task)
        thread.start()
        while thread.is_alive():
            thread.join(0.1)
    else:
        report()
    print("finished", flush=True)
""")


def children_of(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(entry.name))
    return found


def running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie runs no more (a container's init may never reap it)


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


@pytest.mark.skipif(not Path("/proc/self/stat").exists() or (os.cpu_count() or 1) < 2, reason="needs /proc, 2 cores")
@pytest.mark.parametrize("how", ["kill", "sigint", "stoprun"])
def test_no_worker_outlives_a_stopped_report(tmp_path, how):
    env = {**os.environ, WORKERS_ENV: "2", "PYTHONPATH": str(ROOT)}
    child = subprocess.Popen([sys.executable, "-c", CHILD, how, str(tmp_path / "cache")], cwd=ROOT, env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    helpers: list[int] = []
    try:
        deadline, workers = time.monotonic() + 120, []
        while time.monotonic() < deadline and child.poll() is None:
            workers = [p for p in children_of(child.pid) if "spawn_main" in cmdline(p)]
            if len(workers) == 2 and list((tmp_path / "cache").glob("*.png")):  # drawing has begun
                break
            time.sleep(0.05)
        assert len(workers) == 2 and child.poll() is None, "the child never had two drawing workers"
        helpers = children_of(child.pid)  # the workers and multiprocessing's resource tracker
        child.send_signal(signal.SIGKILL if how == "kill" else signal.SIGINT)
        out, err = child.communicate(timeout=60)
        assert "finished" not in out and child.returncode != 0, (out, err)
        if how == "stoprun":
            assert "stopped, workers left 0" in out and child.returncode == 130, (out, err)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(running(p) for p in helpers):
            time.sleep(0.1)
        assert not [cmdline(p) for p in helpers if running(p)]
        assert "KeyboardInterrupt" not in err.split("Traceback")[-1] or how == "sigint"  # no worker's traceback
        assert err.count("Traceback") <= 1, err
        for png in (tmp_path / "cache").glob("*.png"):  # each cache file whole or absent
            assert png.read_bytes().endswith(b"IEND\xaeB`\x82"), png
        if how != "kill":  # a killed writer may leave its temporary file (tempfiles.remove_leftovers)
            assert not list((tmp_path / "cache").glob(".*.tmp"))
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        for pid in helpers:  # what a failed run of this test left: not the next test's load
            if running(pid) and "multiprocessing" in cmdline(pid):
                os.kill(pid, signal.SIGKILL)
