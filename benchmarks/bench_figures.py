"""The report's figures one by one, drawn in this process: seconds per figure kind.

    python benchmarks/bench_figures.py [--db sqlite:///drawlab.db] [--rounds 3] [--save DIR]

The report of ``--db`` (by default the database of ``drawlab run`` on the bundled sample
data) is built into a temporary folder with an empty figure cache, so that every figure
is a miss; its figure jobs are kept instead of drawn there, and each is then drawn
``--rounds`` times with ``draw_pickled`` (the call a figure worker makes). ``--save DIR``
writes each job's PNG (``NN_kind.png``), to compare two versions of the drawing code
pixel by pixel. docs/performance.md ("Report figures") has the figures.
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from pipeline.publish.report import build_report, figurepool


def figure_jobs(url: str) -> list:
    """The report's figure jobs (name, pickled arguments), in the report's order."""
    jobs = []

    def keep(todo, workers):
        for job in todo:
            jobs.append((job.name, job.pickled))
            yield job, b""  # an empty PNG in the temporary report: only the jobs are wanted

    figurepool.draw_jobs, original = keep, figurepool.draw_jobs
    try:
        with tempfile.TemporaryDirectory() as out:
            build_report(url, Path(out))
    finally:
        figurepool.draw_jobs = original
    return jobs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", default="sqlite:///drawlab.db")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--save", type=Path)
    args = parser.parse_args()
    jobs = figure_jobs(args.db)
    if not jobs:
        raise SystemExit(f"bench_figures: the report of {args.db} has no figures (run `drawlab run` first)")
    figurepool.draw_pickled(*jobs[0])  # imports and font cache outside the timing
    seconds, means = defaultdict(list), []
    for _ in range(args.rounds):
        total = 0.0
        for k, (name, pickled) in enumerate(jobs):
            t0 = time.perf_counter()
            png = figurepool.draw_pickled(name, pickled)
            dt = time.perf_counter() - t0
            seconds[name].append(dt)
            total += dt
            if args.save:
                args.save.mkdir(parents=True, exist_ok=True)
                (args.save / f"{k:02d}_{name}.png").write_bytes(png)
        means.append(total / len(jobs))
    print(f"{len(jobs)} figures; mean per figure per round: " + ", ".join(f"{m:.3f}" for m in means) + " s")
    for name, values in seconds.items():
        print(f"  {name:24s} x{len(values) // args.rounds:<3d} median {statistics.median(values):.3f} s, "
              f"min {min(values):.3f} s")


if __name__ == "__main__":
    main()
