"""drawlab serve against a real `prefect server` on loopback: the schedule exists and a run fires.

Prefect schedules fire only with a real server, so this test starts one, serves the
deployment in a subprocess, checks its cron schedule and triggers a run of it.
"""

import datetime
import os
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import pytest
from sqlalchemy import text

from pipeline.labfiles.simulated import simulate_batch
from pipeline.model.synthetic import table1_schemes
from pipeline.store.db import make_engine

BIN = Path(sys.executable).parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.5)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(scope="module")
def prefect_server():
    port = free_port()
    home = tempfile.mkdtemp(prefix="drawlab-prefect-server-")
    env = {**os.environ, "PREFECT_HOME": home, "PREFECT_SERVER_ANALYTICS_ENABLED": "false"}
    env.pop("PREFECT_API_URL", None)
    log = open(Path(home) / "server.log", "w")
    server = subprocess.Popen([str(BIN / "prefect"), "server", "start", "--host", "127.0.0.1", "--port", str(port)],
                              env=env, stdout=log, stderr=subprocess.STDOUT)
    api = f"http://127.0.0.1:{port}/api"

    def healthy():
        try:
            with urllib.request.urlopen(f"{api}/health", timeout=2) as r:
                return r.status == 200
        except OSError:
            return server.poll() is not None and pytest.fail((Path(home) / "server.log").read_text())

    wait_for(healthy, 120, "prefect server")
    yield {**env, "PREFECT_API_URL": api}
    server.terminate()
    server.wait(30)
    log.close()


def test_serve_registers_the_cron_schedule_and_a_triggered_run_ingests_the_inbox(prefect_server, tmp_path):
    inbox = tmp_path / "inbox"
    simulate_batch(inbox, [table1_schemes()[1]], repetitions=2, seed=3)
    db_url = f"sqlite:///{tmp_path / 'served.db'}"
    served = subprocess.Popen([str(BIN / "drawlab"), "serve", "--inbox", str(inbox), "--cron", "0 2 * * *",
                               "--db", db_url, "--out", str(tmp_path / "out")],
                              env=prefect_server, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        check = ("import asyncio, json\n"
                 "from prefect.client.orchestration import get_client\n"
                 "async def main():\n"
                 "    async with get_client() as c:\n"
                 "        d = await c.read_deployment_by_name('drawlab-inbox/nightly')\n"
                 "        print(json.dumps([s.schedule.cron for s in d.schedules]))\n"
                 "asyncio.run(main())\n")

        def deployment():
            done = subprocess.run([sys.executable, "-c", check], env=prefect_server, capture_output=True, text=True)
            return done.stdout.strip() if done.returncode == 0 else None

        assert wait_for(deployment, 120, "the deployment") == '["0 2 * * *"]'
        trigger = subprocess.run(
            [str(BIN / "prefect"), "deployment", "run", "drawlab-inbox/nightly", "--watch", "--watch-timeout", "240"],
            env=prefect_server, capture_output=True, text=True, timeout=300)
        assert trigger.returncode == 0, trigger.stdout + trigger.stderr
        with make_engine(db_url).connect() as c:
            assert c.execute(text("SELECT COUNT(*) FROM test")).scalar() == 2
            assert c.execute(text("SELECT COUNT(*) FROM scheme_fit")).scalar() == 1
    finally:
        served.terminate()
        served.wait(30)


def test_ctrl_c_stops_serve_with_exit_status_130(prefect_server, tmp_path):
    """Prefect's serve returns as if it had ended after a Ctrl-C: drawlab still says it was
    stopped and exits 130, as a shell expects of a Ctrl-C."""
    import signal

    polled_since = ("import asyncio, datetime, sys\n"
                    "from prefect.client.orchestration import get_client\n"
                    "async def main():\n"
                    "    async with get_client() as c:\n"
                    "        d = await c.read_deployment_by_name('drawlab-inbox/nightly')\n"
                    "        since = datetime.datetime.fromisoformat(sys.argv[1])\n"
                    "        print(d.last_polled is not None and d.last_polled > since)\n"
                    "asyncio.run(main())\n")
    started = datetime.datetime.now(datetime.timezone.utc).isoformat()
    served = subprocess.Popen([str(BIN / "drawlab"), "serve", "--inbox", str(tmp_path / "inbox"),
                               "--db", f"sqlite:///{tmp_path / 'served.db'}", "--out", str(tmp_path / "out")],
                              env={**prefect_server, "PYTHONUNBUFFERED": "1"}, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True, start_new_session=True)
    seen = []
    for line in served.stdout:  # Prefect's own line once the deployment is served
        seen.append(line)
        if "is being served" in line:
            break
    else:
        pytest.fail("drawlab serve ended before serving:\n" + "".join(seen))

    def polling():  # the runner asks the server for due runs: Prefect's serve loop is running
        done = subprocess.run([sys.executable, "-c", polled_since, started], env=prefect_server,
                              capture_output=True, text=True)
        return done.stdout.strip() == "True"

    wait_for(polling, 120, "the runner's first poll")
    os.killpg(served.pid, signal.SIGINT)
    rest, _ = served.communicate(timeout=120)  # a limit, not a measurement
    text = "".join(seen) + rest
    assert served.returncode == 130, text
    assert "stopped serving (Ctrl-C)" in text and "Traceback" not in text, text


def test_serve_without_a_server_refuses_clearly(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    done = subprocess.run([str(BIN / "drawlab"), "serve", "--inbox", str(tmp_path / "inbox")],
                          env=env, capture_output=True, text=True)
    assert done.returncode == 2 and "drawlab server start" in done.stderr
