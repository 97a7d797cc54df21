"""Orchestration overhead of `drawlab run`, separate from compute.

Three runs of the CLI on the sample data, each in a fresh working folder unless noted:
  cold   : a fresh PREFECT_HOME, no server (Prefect starts and migrates a temporary one);
  warm   : the same PREFECT_HOME and database again (every step skipped);
  server : against a running `prefect server` (first run, fresh database).
For each: wall time of the command, compute time (the sum of run_step seconds of that
run) and the difference, the orchestration overhead.

    python benchmarks/bench_flow.py [--data sample_data]
"""

from __future__ import annotations

import argparse
import os
import socket
import sqlite3
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

BIN = Path(sys.executable).parent


def timed_run(work: Path, data: Path, env: dict) -> tuple[float, float, int]:
    t0 = time.perf_counter()
    done = subprocess.run([str(BIN / "drawlab"), "run", "--data", str(data), "--db", f"sqlite:///{work / 'b.db'}",
                           "--out", str(work / "out")], env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(done.stdout + done.stderr)
    con = sqlite3.connect(work / "b.db")
    run_id = con.execute("SELECT MAX(run_id) FROM pipeline_run").fetchone()[0]
    compute = con.execute("SELECT COALESCE(SUM(seconds), 0) FROM run_step WHERE run_id = ?", (run_id,)).fetchone()[0]
    ran = con.execute("SELECT COUNT(*) FROM run_step WHERE run_id = ? AND status = 'ran'", (run_id,)).fetchone()[0]
    return wall, compute, ran


def start_server(env: dict) -> tuple[subprocess.Popen, str]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([str(BIN / "prefect"), "server", "start", "--host", "127.0.0.1", "--port", str(port)],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    api = f"http://127.0.0.1:{port}/api"
    for _ in range(240):
        try:
            with urllib.request.urlopen(f"{api}/health", timeout=2):
                return proc, api
        except OSError:
            time.sleep(0.5)
    proc.kill()
    raise SystemExit("prefect server did not start")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("sample_data"))
    args = ap.parse_args()
    data = args.data.resolve()
    base = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    base["PREFECT_SERVER_ANALYTICS_ENABLED"] = "false"
    rows = []
    home = tempfile.mkdtemp(prefix="bench-prefect-")
    work = Path(tempfile.mkdtemp(prefix="bench-run-"))
    env = {**base, "PREFECT_HOME": home}
    rows.append(("cold (temporary server, fresh PREFECT_HOME)", *timed_run(work, data, env)))
    rows.append(("warm re-run (temporary server, unchanged inputs)", *timed_run(work, data, env)))
    server_env = {**base, "PREFECT_HOME": tempfile.mkdtemp(prefix="bench-server-")}
    proc, api = start_server(server_env)
    try:
        work2 = Path(tempfile.mkdtemp(prefix="bench-run-"))
        rows.append(("against a running server (first run)", *timed_run(work2, data, {**server_env, "PREFECT_API_URL": api})))
        rows.append(("against a running server (re-run)", *timed_run(work2, data, {**server_env, "PREFECT_API_URL": api})))
    finally:
        proc.terminate()
    print(f"{'case':<52}{'wall s':>8}{'compute s':>11}{'overhead s':>12}{'steps ran':>11}")
    for name, wall, compute, ran in rows:
        print(f"{name:<52}{wall:8.1f}{compute:11.1f}{wall - compute:12.1f}{ran:11d}")


if __name__ == "__main__":
    main()
