"""``drawlab stope`` against a granular-physics (DEM) multi-sublevel draw: per-sublevel R and D.

Open item of issue 27 (docs/stope.md, *Against physics*): the DEM twin (branch ``dem``)
draws isolated tests only; a multi-sublevel run needs a stepped floor with one drawpoint
per sublevel, opened one after another. Once such a run exists, this script compares:

1. the DEM result, a netCDF with, per grain, ``x0``, ``y0`` (starting position, grain
   diameters d), ``diameter``, ``ore`` (1/0) and ``sublevel`` (the sublevel that drew it,
   1 = highest; -1 never), and per sublevel ``drawpoint_x``, ``drawpoint_y``; global
   attributes ``dip_deg``, ``ore_width`` (horizontal, d), ``top`` (the ore's top above
   sublevel 1, d), ``interval`` (d), ``offset`` (the drifts' distance from the footwall, d),
   ``cutoff`` and ``d_m`` (the grain diameter in m of the lab model it stands for);
2. a drawlab database holding the scheme fitted to the *isolated* DEM tests of the same
   material (``drawlab simulate --engine dem ...``, then ``drawlab run``).

It writes the layout file of the DEM geometry (lengths in m of the lab model, scale 1),
runs ``drawlab stope`` (no samples), and prints, per sublevel, recovery (of its slice) and
dilution from the DEM (grain area as mass) and from drawlab, and their differences.

    python benchmarks/stope_dem_compare.py RESULT.nc --db lab.db --scheme D55-W40 [--out DIR]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np
import xarray as xr
from sqlalchemy import create_engine, text


def dem_figures(ds: xr.Dataset) -> tuple[np.ndarray, np.ndarray]:
    """Per sublevel: recovery of its own slice and dilution, from the grains (mass = area)."""
    area = np.pi * ds["diameter"].values ** 2 / 4
    ore, by = ds["ore"].values.astype(bool), ds["drawn_by"].values
    dz = ds["drawpoint_y"].values
    top = float(ds.attrs["top"]) + float(dz[0])
    y0 = ds["y0"].values
    rec, dil = [], []
    for k in range(dz.size):
        hi = top if k == 0 else dz[k - 1]
        slice_ore = area[ore & (y0 >= dz[k]) & (y0 < hi)].sum()
        took = by == k + 1
        rec.append(area[took & ore].sum() / slice_ore)
        dil.append(area[took & ~ore].sum() / area[took].sum())
    return np.array(rec), np.array(dil)


def layout_text(ds: xr.Dataset) -> str:
    a, m = ds.attrs, float(ds.attrs["d_m"])
    return (f'name = "dem"\nlength_unit = "m"\nscale = 1\n[ore_body]\ndip_deg = {float(a["dip_deg"])!r}\n'
            f'width = {float(a["ore_width"]) * m!r}\ntop = {float(a["top"]) * m!r}\n[sublevels]\n'
            f'interval = {float(a["interval"]) * m!r}\ncount = {ds.sizes["sublevel"]}\n'
            f'offset = {float(a["offset"]) * m!r}\ncutoff = {float(a["cutoff"])!r}\n')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("result", type=Path)
    ap.add_argument("--db", required=True)
    ap.add_argument("--scheme", required=True)
    ap.add_argument("--out", type=Path, default=Path("out/stope_dem"))
    args = ap.parse_args()
    with xr.open_dataset(args.result) as ds:
        ds = ds.load()
    args.out.mkdir(parents=True, exist_ok=True)
    layout = args.out / "dem.toml"
    layout.write_text(layout_text(ds))
    drawlab = Path(sys.executable).parent / "drawlab"
    done = subprocess.run([str(drawlab), "stope", "--scheme", args.scheme, "--layout", str(layout), "--db", args.db,
                           "--out", str(args.out), "--samples", "0"], capture_output=True, text=True)
    print(done.stdout, done.stderr, sep="")
    if done.returncode:
        return done.returncode
    url = args.db if "://" in args.db else f"sqlite:///{args.db}"
    with create_engine(url).connect() as c:
        rows = c.execute(text("SELECT sublevel, recovery, dilution FROM stope_level WHERE scheme = :s AND "
                              "layout = 'dem' ORDER BY sublevel"), {"s": args.scheme}).all()
    r_dem, d_dem = dem_figures(ds)
    print("sublevel  R_dem  R_drawlab   dR    D_dem  D_drawlab   dD")
    for (k, r, d), rd, dd in zip(rows, r_dem, d_dem):
        print(f"{k:8d}  {rd:5.3f}  {r:9.3f}  {r - rd:+.3f}  {dd:5.3f}  {d:9.3f}  {d - dd:+.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
