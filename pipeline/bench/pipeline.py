"""Case ``pipeline``: `drawlab run` on the sample data, cold, unchanged and with one changed test.

Each in a fresh process, against the temporary Prefect server and a warm one (the server
PREFECT_API_URL names, or a `drawlab server` the bench starts); per row the wall time, the
summed step seconds of the run (``compute_s``, from its run_step rows) and the rest
(``overhead_s``). Targets: a no-op run in at most 1 s and a fifth of a cold one; one
changed test against a warm server at most its compute plus 2 s. No error figure.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pipeline.bench.common import row
from pipeline.core.provenance import SOURCE_ROOT

PIPELINE_NOOP_TARGET_S = 1.0  # an unchanged re-run: at most this, and a fifth of a cold run


PIPELINE_WARM_OVERHEAD_TARGET_S = 2.0  # one changed test against a warm server: its compute plus this


def _drawlab_run(work: Path, env: dict) -> dict:
    """One ``drawlab run`` on ``work``'s batch in a fresh process: wall time, the run's summed
    step seconds (compute) and the rest (orchestration overhead), from its run_step rows."""
    import sqlite3

    command = [str(Path(sys.executable).with_name("drawlab")), "run", "--db", f"sqlite:///{work / 'bench.db'}",
               "--data", str(work / "batch"), "--out", str(work / "out"), "--replace"]
    t0 = time.perf_counter()
    proc = subprocess.run(command, capture_output=True, text=True, env=env, cwd=work)
    wall = time.perf_counter() - t0
    with sqlite3.connect(work / "bench.db") as db:
        run_id, = db.execute("SELECT MAX(run_id) FROM pipeline_run").fetchone()
        compute, ran = db.execute("SELECT COALESCE(SUM(seconds), 0), SUM(status = 'ran') FROM run_step "
                                  "WHERE run_id = ?", (run_id,)).fetchone()
    return dict(seconds=wall, compute_s=compute, overhead_s=wall - compute, steps_ran=int(ran or 0),
                exit_code=proc.returncode, prefect_started="prefect: not started" not in proc.stdout)


def bench_pipeline(quick: bool) -> list[dict]:
    """``drawlab run`` on the sample data: cold, unchanged re-run, one changed test; against
    the temporary server, and against the running one PREFECT_API_URL names if set."""
    import shutil

    sample = SOURCE_ROOT / "sample_data"
    rows = []
    for server, env in pipeline_servers():
        with tempfile.TemporaryDirectory(prefix="drawlab-bench-pipeline-") as tmp:
            work = Path(tmp)
            shutil.copytree(sample, work / "batch")
            n_tests = sum(1 for p in (work / "batch").iterdir() if (p / "test.toml").is_file())
            for method in ("cold", "no-op re-run", "one changed test"):
                if method == "one changed test":
                    toml = sorted((work / "batch").glob("*/test.toml"))[0]
                    toml.write_text(toml.read_text() + "# changed for the benchmark\n")
                # the no-op three times, its median kept: a lone run mostly measures the load
                tries = [_drawlab_run(work, env) for _ in range(3 if method == "no-op re-run" else 1)]
                runs_s = [t["seconds"] for t in tries]
                r = dict(sorted(tries, key=lambda t: t["seconds"])[len(tries) // 2])
                rows.append(row("pipeline", method, None, n_tests, r.pop("seconds"), None, server=server,
                                runs_s=runs_s, **r))
    for server in {r["server"] for r in rows}:
        mine = {r["method"]: r for r in rows if r["server"] == server}
        noop, cold = mine["no-op re-run"]["seconds"], mine["cold"]["seconds"]
        met = noop <= PIPELINE_NOOP_TARGET_S and noop <= cold / 5
        mine["no-op re-run"]["goal_met"] = met
        print(f"target {'MET' if met else 'MISSED'}: no-op re-run ({server} server) {noop:.2f} s, at most "
              f"{PIPELINE_NOOP_TARGET_S:g} s and a fifth of the cold run ({cold:.1f} s / 5 = {cold / 5:.2f} s); "
              f"load average {os.getloadavg()[0]:.2f}")
        if server == "warm":
            changed = mine["one changed test"]
            changed["goal_met"] = met = changed["overhead_s"] <= PIPELINE_WARM_OVERHEAD_TARGET_S
            print(f"target {'MET' if met else 'MISSED'}: one changed test (warm server) {changed['seconds']:.1f} s, "
                  f"its compute {changed['compute_s']:.1f} s plus {changed['overhead_s']:.1f} s, at most "
                  f"{PIPELINE_WARM_OVERHEAD_TARGET_S:g} s more")
    return rows


def pipeline_servers():
    """(name, environment) of each server the pipeline case runs against: a temporary one,
    then a warm one, the server PREFECT_API_URL names or else a `drawlab server` the bench
    starts (in a home of its own) and stops afterwards."""
    from pipeline.run import localserver

    with tempfile.TemporaryDirectory(prefix="drawlab-bench-server-") as home:
        plain = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
        yield "temporary", {**plain, localserver.HOME_ENV: str(Path(home) / "none")}
        if os.environ.get("PREFECT_API_URL"):
            yield "warm", dict(os.environ)
            return
        os.environ[localserver.HOME_ENV], saved = home, os.environ.get(localserver.HOME_ENV)
        try:
            localserver.start()
            yield "warm", {**plain, localserver.HOME_ENV: home}
        finally:
            localserver.stop()
            if saved is None:
                os.environ.pop(localserver.HOME_ENV)
            else:
                os.environ[localserver.HOME_ENV] = saved
