"""`drawlab server start|stop|status`: a real Prefect server in the background, used by `drawlab run`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import urllib.request
from pathlib import Path

import pytest

from pipeline import localserver
from pipeline.simulate import simulate_batch, table1_schemes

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
