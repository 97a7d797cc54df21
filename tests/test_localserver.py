"""`drawlab server start|stop|status`: a real Prefect server in the background, used by `drawlab run`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import urllib.request
from pathlib import Path

import pytest

from pipeline.labfiles.simulated import simulate_batch
from pipeline.model.synthetic import table1_schemes
from pipeline.run import localserver

DRAWLAB = str(Path(sys.executable).with_name("drawlab"))


@pytest.fixture
def server_home(tmp_path, monkeypatch):
    home = tmp_path / "server-home"
    monkeypatch.setenv(localserver.HOME_ENV, str(home))
    monkeypatch.delenv("PREFECT_API_URL", raising=False)
    yield home
    localserver.stop()  # never leave one running, whatever failed


def drawlab(*args, cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    return subprocess.run([DRAWLAB, *args], capture_output=True, text=True, cwd=cwd, env=env, timeout=600)


def flow_run_count(api_url: str) -> int:
    request = urllib.request.Request(f"{api_url}/flow_runs/count", data=b"{}", method="POST",
                                     headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=10) as response:
        return json.loads(response.read())


def test_no_server_is_not_an_error(server_home, tmp_path):
    status = drawlab("server", "status", cwd=tmp_path)
    assert status.returncode == 3 and status.stdout.startswith("not running")
    stopped = drawlab("server", "stop", cwd=tmp_path)
    assert stopped.returncode == 0 and "no drawlab server was running" in stopped.stdout


def test_a_stale_record_is_dropped_and_its_pid_left_alone(server_home, tmp_path):
    other = subprocess.Popen(["sleep", "60"])  # alive, but no Prefect server
    try:
        server_home.mkdir()
        state = localserver.ServerState(pid=other.pid, port=1, api_url="http://127.0.0.1:1/api",
                                        prefect_version="0", python=sys.executable, started_at=0.0)
        (server_home / localserver.STATE_FILE).write_text(json.dumps(state.__dict__))
        assert drawlab("server", "stop", cwd=tmp_path).stdout.startswith("no drawlab server was running")
        assert other.poll() is None and not (server_home / localserver.STATE_FILE).exists()
    finally:
        other.kill()
        other.wait()


def test_start_run_against_it_and_stop(server_home, tmp_path):
    started = drawlab("server", "start", cwd=tmp_path)
    assert started.returncode == 0 and started.stdout.startswith("started: Prefect server"), started.stderr
    state = localserver.read_state()
    assert state is not None and localserver.healthy(state.api_url)
    assert (server_home / "prefect").is_dir()  # Prefect's own state under the server's home
    again = drawlab("server", "start", cwd=tmp_path)
    assert again.returncode == 0 and again.stdout.startswith("already running") and localserver.read_state() == state
    assert drawlab("server", "status", cwd=tmp_path).returncode == 0

    simulate_batch(tmp_path / "data", [table1_schemes()[4]], repetitions=2, seed=3)
    before = flow_run_count(state.api_url)
    done = drawlab("run", "--data", "data", "--db", "r.db", "--out", "out", cwd=tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    assert f"prefect: server {state.api_url}" in done.stdout
    assert flow_run_count(state.api_url) == before + 1  # the run reported to the warm server

    stopped = drawlab("server", "stop", cwd=tmp_path)
    assert stopped.returncode == 0 and f"pid {state.pid}" in stopped.stdout
    assert not localserver._is_server_process(state.pid) and localserver.read_state() is None
    assert drawlab("server", "status", cwd=tmp_path).returncode == 3
    # gone: the next run falls back to a temporary server, no error
    fallback = drawlab("run", "--data", "data", "--db", "r.db", "--out", "out", "--force", cwd=tmp_path)
    assert fallback.returncode == 0 and "temporary local server" in fallback.stdout, fallback.stderr


def latest_run(db: Path) -> tuple:
    import sqlite3

    with sqlite3.connect(db) as c:
        return c.execute("SELECT run_id, status, pid FROM pipeline_run ORDER BY run_id DESC LIMIT 1").fetchone()


def runs(db: Path) -> dict[int, str]:
    import sqlite3

    with sqlite3.connect(db) as c:
        return dict(c.execute("SELECT run_id, status FROM pipeline_run").fetchall())


def wait_for(predicate, timeout_s: float) -> bool:
    import time

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.2)
    return predicate()


def running_client(*args, cwd: Path) -> subprocess.Popen:
    """A `drawlab run` whose stdout is read until the run itself has started (its Prefect line)."""
    env = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    proc = subprocess.Popen([DRAWLAB, "run", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=cwd, env=env)
    for line in proc.stdout:
        if line.startswith("prefect:"):
            assert "(warm runner" in line, line
            return proc
    raise AssertionError(f"the run ended before it started: {proc.wait()} {proc.stderr.read()}")


def test_the_warm_runner_serves_runs_passes_stops_on_and_steps_aside_for_other_code(server_home, tmp_path):
    import signal

    from pipeline.core.tempfiles import process_alive
    from pipeline.run.warm import protocol as warmrun

    assert drawlab("server", "start", cwd=tmp_path).returncode == 0
    runner = localserver.runner_pid()
    assert runner is not None and (server_home / warmrun.SOCKET_FILE).exists()
    assert f"warm runner: pid {runner}" in drawlab("server", "status", cwd=tmp_path).stdout
    simulate_batch(tmp_path / "data", [table1_schemes()[i] for i in (0, 4)], repetitions=2, seed=3)
    args = ("--data", "data", "--db", "r.db", "--out", "out")

    done = drawlab("run", *args, cwd=tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "(warm runner: drawlab server)" in done.stdout and "fit     2 ran" in done.stdout
    run_id, status, pid = latest_run(tmp_path / "r.db")
    assert status == "completed" and pid != runner and not process_alive(pid)  # a child of its own, gone
    assert (tmp_path / "out" / "report" / "report.html").is_file()
    noop = drawlab("run", *args, cwd=tmp_path)
    assert noop.returncode == 0 and "prefect: not started" in noop.stdout and latest_run(tmp_path / "r.db")[0] == 2

    import socket  # a client that gives up before it says go: its run never starts (no run twice)

    with socket.socket(socket.AF_UNIX) as sock, open(os.devnull, "r+") as null:
        sock.connect(str(server_home / warmrun.SOCKET_FILE))
        env = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
        same = json.loads((server_home / warmrun.STATE_FILE).read_text())["interpreter"]  # as a console script's
        warmrun.send(sock, {"argv": ["run", *args, "--force"], "cwd": str(tmp_path), "env": env, "interpreter": same},
                     [null.fileno()] * 3)
        unstarted = warmrun.recv(sock)[0]["pid"]
    assert wait_for(lambda: not process_alive(unstarted), 10) and latest_run(tmp_path / "r.db")[0] == 2

    bad = tmp_path / "bad"
    simulate_batch(bad, [table1_schemes()[4]], repetitions=1, seed=5)
    next(bad.glob("*/markers.csv")).write_text("this is not a marker file\n")
    refused = drawlab("run", "--data", "bad", "--db", "bad.db", "--out", "badout", cwd=tmp_path)
    assert refused.returncode == 1 and "(warm runner" in refused.stdout  # the exit status comes through

    client = running_client(*args, "--force", cwd=tmp_path)  # Ctrl-C in the terminal: the client's SIGINT
    assert wait_for(lambda: latest_run(tmp_path / "r.db")[:2] == (3, "running"), 60)
    client.send_signal(signal.SIGINT)
    assert client.wait(timeout=60) == 130
    said = client.stderr.read()  # the run's own words, on the client's terminal
    _, status, pid = latest_run(tmp_path / "r.db")
    assert wait_for(lambda: not process_alive(pid), 10)
    # rarely a stopped task still holds SQLite's write lock: then it says so, and the next run marks it
    assert (status, "run 3 recorded as interrupted" in said) in (("interrupted", True), ("running", False)), said
    assert status == "interrupted" or "not recorded now: database is locked; the next run will" in said, said

    client = running_client(*args, "--force", cwd=tmp_path)  # the client killed: its run stops and says so
    assert wait_for(lambda: latest_run(tmp_path / "r.db")[:2] == (4, "running"), 60)
    assert runs(tmp_path / "r.db")[3] == "interrupted"  # now, or by this run's start
    client.kill()
    client.wait()
    assert wait_for(lambda: latest_run(tmp_path / "r.db")[1] == "interrupted"
                    and latest_run(tmp_path / "r.db")[0] == 4, 60)
    assert wait_for(lambda: not process_alive(latest_run(tmp_path / "r.db")[2]), 10)

    state = json.loads((server_home / warmrun.STATE_FILE).read_text())
    (server_home / warmrun.STATE_FILE).write_text(json.dumps({**state, "key": "other code"}))
    plain = drawlab("run", *args, "--force", cwd=tmp_path)  # another code than the runner's: not delegated
    assert plain.returncode == 0 and "(warm runner" not in plain.stdout and "prefect: server" in plain.stdout
    assert latest_run(tmp_path / "r.db")[1] == "completed"

    assert drawlab("server", "stop", cwd=tmp_path).returncode == 0
    assert wait_for(lambda: not process_alive(runner), 10) and not (server_home / warmrun.SOCKET_FILE).exists()
