"""A cold ``drawlab run`` of this checkout beside another revision's, in the same minutes.

    python benchmarks/cold_ab.py [--base HEAD~1] [--rounds 2] [--data sample_data]

The other revision's code is unpacked (``git archive``) into a temporary folder and run with
this interpreter, its folder first on ``PYTHONPATH``; the runs alternate (base, this, base,
this, ...) so both see the same load. Each run: a new SQLite file and output folder, the
temporary Prefect server, as the README's first command runs. Per run: wall, CPU (user +
system of the run and its children), the fit steps' summed seconds and the report step's,
the 1-minute load average before it. Lines as it goes, then the medians.
"""

from __future__ import annotations

import argparse
import os
import resource
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def unpack(revision: str, into: Path) -> str:
    """``revision``'s tree under ``into``; its short hash."""
    short = subprocess.run(["git", "rev-parse", "--short", revision], cwd=ROOT, check=True,
                           capture_output=True, text=True).stdout.strip()
    archive = subprocess.run(["git", "archive", revision], cwd=ROOT, check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return short


def cold_run(code: Path | None, data: Path, work: Path) -> dict:
    work.mkdir(parents=True)
    env = dict(os.environ)
    if code is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(code), *filter(None, [env.get("PYTHONPATH")])])
    db = work / "run.db"
    load = os.getloadavg()[0]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "pipeline.cli", "run", "--data", str(data), "--db",
                           f"sqlite:///{db}", "--out", str(work / "out")], cwd=work, env=env,
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"the run in {work} exited {done.returncode}:\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")
    with sqlite3.connect(db) as con:
        steps = dict(con.execute("SELECT step, SUM(seconds) FROM run_step GROUP BY step").fetchall())
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall": wall, "cpu": cpu, "fit": steps.get("fit", 0.0), "report": steps.get("report", 0.0), "load": load}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", default="HEAD~1", help="the revision to compare with (default HEAD~1)")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--data", type=Path, default=ROOT / "sample_data")
    args = parser.parse_args()
    rows: dict[str, list[dict]] = {}
    with tempfile.TemporaryDirectory(prefix="drawlab-cold-ab-") as tmp:
        base_code = Path(tmp) / "base"
        base_code.mkdir()
        base = f"base {unpack(args.base, base_code)}"
        this = "this checkout"
        for round_ in range(1, args.rounds + 1):
            for name, code in ((base, base_code), (this, None)):
                row = cold_run(code, args.data.resolve(), Path(tmp) / f"{name.split()[0]}-{round_}")
                rows.setdefault(name, []).append(row)
                print(f"{name:>14} round {round_}: wall {row['wall']:6.1f} s, CPU {row['cpu']:6.1f} s, fit steps "
                      f"{row['fit']:6.1f} s, report {row['report']:5.1f} s (load before {row['load']:.1f})", flush=True)
    print("medians:")
    for name, runs in rows.items():
        med = {k: statistics.median(r[k] for r in runs) for k in ("wall", "cpu", "fit", "report")}
        print(f"{name:>14}: wall {med['wall']:.1f} s, CPU {med['cpu']:.1f} s, fit steps {med['fit']:.1f} s, "
              f"report {med['report']:.1f} s")


if __name__ == "__main__":
    main()
