"""Theoretical grid throughput: a 1000 x 1000 scene of every variable for one scheme.

Run: python benchmarks/bench_grid.py [--cells 1000] [--repeats 5]
     [--db sqlite:///drawlab.db --scheme D55-W40]
Without --db the model is Table 1's 55 degree / 40 cm scheme (lengths in dm, z_L 2.5 dm)
over the sample data's marker domain and draw heights. Prints compute and write times
(best of --repeats), points per second, the share of cells whose velocities were
skipped, the naive route (pipeline.model.theory on every cell) for comparison, and the largest
|d ln Q0| of the grid's log_discharge against the plain broadcast formula written in
pipeline.bench.main (independent of the grid path), over cells where Q0 is a finite double.
Targets on the 2-core reference machine: compute <= 0.5 s, write <= 1 s.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline.bench.scaling import REF_PLAIN, grid_difference, plain_broadcast_log_discharge
from pipeline.grids.compute import GridCounters, compute_grid
from pipeline.grids.dataset import scheme_dataset
from pipeline.grids.scene import default_scene
from pipeline.model.synthetic import table1_schemes
from pipeline.model.theory import iez_outline, log_discharge, velocity
from pipeline.store.grids import read_all_inputs, write_grid


def best_of(repeats: int, fn):
    times, result = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return min(times), result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=int, default=1000, help="columns and levels of the scene")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--db", help="take the fit from this database (with --scheme)")
    parser.add_argument("--scheme", default="D55-W40")
    args = parser.parse_args()

    if args.db:
        from pipeline.store.db import make_engine

        inputs = next(i for i in read_all_inputs(make_engine(args.db)) if i.label == args.scheme)
        params, unit, scene = inputs.params, inputs.length_unit, inputs.default_scene()
    else:
        inputs = None
        params, unit = table1_schemes()[0].params, "dm"
        scene = default_scene(params, (-4.5, 8.4, 6.0), np.arange(1, 12) * 0.5)
    scene = scene.replace(x_count=args.cells, z_count=args.cells)

    compute_grid(params, scene.replace(x_count=8, z_count=8), length_unit=unit)  # warm up imports
    work = GridCounters()
    compute_s, ds = best_of(args.repeats, lambda: compute_grid(params, scene, length_unit=unit))
    compute_grid(params, scene, length_unit=unit, counters=work)
    if inputs is not None:
        ds = scheme_dataset(inputs, scene)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "grid.nc"
        write_s, _ = best_of(args.repeats, lambda: write_grid(ds, path))
        size_mb = path.stat().st_size / 1e6

    def naive():
        x, z = scene.x[None, :], scene.z[:, None]
        return (log_discharge(x, z, params), velocity(x, z, params),
                iez_outline(np.asarray(scene.heights)[:, None], scene.z[None, :], params))

    with np.errstate(all="ignore"):
        naive_s, _ = best_of(max(1, args.repeats // 2), naive)
    n = scene.cells
    print(f"scene: {scene.z_count} x {scene.x_count} = {n:,} cells ({unit}), variables {', '.join(scene.variables)}, "
          f"{len(scene.heights)} draw heights")
    print(f"compute: {compute_s:.3f} s ({n / compute_s / 1e6:.1f} M points/s; target <= 0.5 s)")
    print(f"write:   {write_s:.3f} s ({size_mb:.1f} MB netCDF4, {n / write_s / 1e6:.1f} M points/s; target <= 1 s)")
    print(f"skipped: {work.cells_skipped / n:.1%} of cells had no velocity evaluated "
          f"(cutoff ln Q0 <= {ds.attrs['velocity_cutoff_log_discharge']:.3f}); zone B levels {work.zone_b_levels}"
          f"/{work.levels}; outline pairs {work.outline_pairs}")
    print(f"naive (pipeline.model.theory on every cell): {naive_s:.3f} s ({naive_s / compute_s:.1f} x the grid route)")
    if "log_discharge" in ds:
        with np.errstate(all="ignore"):
            plain = plain_broadcast_log_discharge(scene.x, scene.z, params)
        diff, compared = grid_difference(ds["log_discharge"].values, plain)
        print(f"values:  max |d ln Q0| {diff:.2e} against the {REF_PLAIN} ({compared:,} cells with a finite Q0)")


if __name__ == "__main__":
    main()
