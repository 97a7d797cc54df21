"""Run the DEM twin's multi-sublevel draw (``pipeline.labfiles.dem_stope``) and write its netCDF.

    python benchmarks/stope_dem_run.py OUT.nc [--seed 1] [--count 3] [--interval 16] [--ore-width 20]
        [--top 16] [--fill-height 40] [--cutoff 0.5] [--grain-size-mm 5]

Lengths in grain diameters d. The result is what ``benchmarks/stope_dem_compare.py`` reads.
It is written only when the run finishes (a temporary file renamed), so Ctrl-C leaves nothing.
"""

from __future__ import annotations

import argparse
import os
import pickle
import sys
import time
from pathlib import Path

from pipeline.labfiles.dem_stope import StopeDrawSettings, result_dataset, simulate_stope_draw


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--count", type=int, default=3)
    ap.add_argument("--interval", type=float, default=16.0)
    ap.add_argument("--ore-width", type=float, default=20.0)
    ap.add_argument("--top", type=float, default=16.0)
    ap.add_argument("--fill-height", type=float, default=40.0)
    ap.add_argument("--cutoff", type=float, default=0.5)
    ap.add_argument("--grain-size-mm", type=float, default=5.0)
    a = ap.parse_args()
    s = StopeDrawSettings(seed=a.seed, count=a.count, interval=a.interval, ore_width=a.ore_width, top=a.top,
                          fill_height=a.fill_height, cutoff=a.cutoff)
    last = [0.0]

    def progress(phase: str, done: int, total: int) -> None:
        now = time.monotonic()
        if now - last[0] > 10:
            print(f"{phase}: {done}" + (f" of {total} steps" if total else " grains drawn"), file=sys.stderr, flush=True)
            last[0] = now

    r = simulate_stope_draw(s, progress)
    with open(a.out.with_name(a.out.name + ".pickle"), "wb") as fh:  # the raw result, before anything can fail
        pickle.dump(r, fh)
    ds = result_dataset(r, a.grain_size_mm / 1000.0)
    tmp = a.out.with_name(a.out.name + ".partial")
    ds.to_netcdf(tmp)
    os.replace(tmp, a.out)
    for k, (why, w) in enumerate(zip(r.stop_reason, r.step_waste), start=1):
        took = r.sublevel == k
        print(f"sublevel {k}: {int(took.sum())} grains, {int((took & r.ore).sum())} ore, {len(w)} steps, stop {why}")
    print(f"{r.ids.size} grains, {r.timings['total']:.0f} s; wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
