"""``drawlab stope`` against the DEM twin's multi-sublevel draws: per-sublevel R and D.

Inputs (docs/stope.md, *Against physics*):

1. one or more results of ``benchmarks/stope_dem_run.py`` (the same geometry, different
   seeds): per grain ``x0``, ``y0`` (start, in grain diameters d), ``diameter``, ``ore``,
   ``drawn_by`` (the sublevel that drew it, 0 the openings' development, -1 never),
   ``exit_rank``; per sublevel ``drawpoint_x``, ``drawpoint_y``; attributes ``dip_deg``,
   ``ore_width``, ``top``, ``interval``, ``offset``, ``cutoff``, ``step_grains``, ``d_m``;
2. a drawlab database in which the *isolated* DEM tests of the same grains were ingested
   and fitted (``drawlab simulate --engine dem ...``, then ``drawlab run``).

It writes the layout file of the DEM geometry (lengths in m of the lab model, scale 1),
runs ``drawlab stope --samples 0`` and prints, per sublevel, recovery of its own slice and
dilution (grain area as mass) of each DEM run, their mean, drawlab's, and the differences.
The DEM draws whole steps of ``step_grains`` grains (a loader's buckets) and stops after the
first whose waste share reaches the cut-off; drawlab stops where its waste share crosses
the cut-off between increments. So the DEM's figures are given both as drawn and at the
crossing (linear between the steps' midpoints, as drawlab finds its stop); the differences
are taken at the crossing. The openings' development (ore removed to cut each opening,
about 5 % of a slice) is counted in the slice's ore, not drawn, as drawlab has no drift.

    python benchmarks/stope_dem_compare.py RUN.nc [RUN2.nc ...] --db lab.db --scheme D55-W24.56
        [--out DIR] [--plot FIGURE.png] [--trend FIGURE.png]

Runs of several geometries (intervals) are grouped by their ``interval``; each group is
compared on its own, and ``--trend`` draws the cumulative figures against the interval.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np
import xarray as xr
from sqlalchemy import create_engine, text


def crossing(waste: np.ndarray, cutoff: float, step: int) -> float:
    """Grains drawn where the steps' waste share first reaches ``cutoff``, linear between midpoints."""
    w = waste[np.isfinite(waste)]
    hit = np.flatnonzero(w >= cutoff)
    if hit.size == 0:
        return float(w.size * step)
    i = int(hit[0])
    if i == 0:  # as drawlab: the end of the first increment
        return float(step)
    return (i - 0.5 + (cutoff - w[i - 1]) / (w[i] - w[i - 1])) * step


def dem_figures(ds: xr.Dataset) -> dict[str, np.ndarray]:
    """Per sublevel: recovery of its own slice and dilution, as drawn and at the crossing (mass = area)."""
    area = np.pi * ds["diameter"].values ** 2 / 4
    ore, by, rank = ds["ore"].values.astype(bool), ds["drawn_by"].values, ds["exit_rank"].values
    dz = ds["drawpoint_y"].values
    y0 = ds["y0"].values
    step = int(ds.attrs["step_grains"])
    out = {k: [] for k in ("R", "D", "R_x", "D_x", "development", "slice_ore", "ore_x", "drawn_x")}
    for k in range(dz.size):
        hi = float(ds.attrs["top"]) + float(dz[0]) if k == 0 else dz[k - 1]
        in_slice = ore & (y0 >= dz[k]) & (y0 < hi)
        slice_ore = area[in_slice].sum()
        took = np.flatnonzero(by == k + 1)
        took = took[np.argsort(rank[took])]
        if took.size == 0:
            raise SystemExit(f"sublevel {k + 1} of the DEM run (seed {ds.attrs['seed']}) drew nothing: "
                             f"{ds['stop_reason'].values[k]}")
        out["R"].append(area[took][ore[took]].sum() / slice_ore)
        out["D"].append(area[took][~ore[took]].sum() / area[took].sum())
        n = crossing(ds["step_waste"].values[k], float(ds.attrs["cutoff"]), step)
        whole, part = int(n), n - int(n)
        a_ore = np.cumsum(np.where(ore[took], area[took], 0.0))
        a_all = np.cumsum(area[took])

        def at(c):
            lo = c[whole - 1] if whole >= 1 else 0.0
            return lo + part * (c[min(whole, c.size - 1)] - lo)

        out["R_x"].append(at(a_ore) / slice_ore)
        out["D_x"].append(1.0 - at(a_ore) / at(a_all))
        out["slice_ore"].append(slice_ore)
        out["ore_x"].append(at(a_ore))
        out["drawn_x"].append(at(a_all))
        out["development"].append(area[in_slice & (by == 0)].sum() / slice_ore)
    out = {k: np.array(v) for k, v in out.items()}
    out["R_cum_x"] = out["ore_x"].sum() / out["slice_ore"].sum()
    out["D_cum_x"] = 1.0 - out["ore_x"].sum() / out["drawn_x"].sum()
    return out


def layout_name(ds: xr.Dataset) -> str:
    return f"dem-H{float(ds.attrs['interval']):g}"


def layout_text(ds: xr.Dataset) -> str:
    a, m = ds.attrs, float(ds.attrs["d_m"])
    return (f'name = "{layout_name(ds)}"\nlength_unit = "m"\nscale = 1\n[ore_body]\ndip_deg = {float(a["dip_deg"])!r}\n'
            f'width = {float(a["ore_width"]) * m!r}\ntop = {float(a["top"]) * m!r}\n[sublevels]\n'
            f'interval = {float(a["interval"]) * m!r}\ncount = {ds.sizes["sublevel"]}\n'
            f'offset = {float(a["offset"]) * m!r}\ncutoff = {float(a["cutoff"])!r}\n')


def drawlab_stope(ds: xr.Dataset, db: str, scheme: str, out: Path) -> tuple[np.ndarray, np.ndarray, str]:
    """drawlab's per-sublevel recovery and dilution on the DEM's layout, and what it printed."""
    out.mkdir(parents=True, exist_ok=True)
    layout = out / f"{layout_name(ds)}.toml"
    layout.write_text(layout_text(ds))
    drawlab = Path(sys.executable).parent / "drawlab"
    done = subprocess.run([str(drawlab), "stope", "--scheme", scheme, "--layout", str(layout), "--db", db,
                           "--out", str(out), "--samples", "0"], capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"drawlab stope failed (exit {done.returncode}):\n{done.stdout}{done.stderr}")
    url = db if "://" in db else f"sqlite:///{db}"
    with create_engine(url).connect() as c:
        rows = c.execute(text("SELECT sublevel, recovery, dilution, recovery_cum, dilution_cum FROM stope_level "
                              "WHERE scheme = :s AND layout = :l ORDER BY sublevel"),
                         {"s": scheme, "l": layout_name(ds)}).all()
    cum = (rows[-1][3], rows[-1][4])
    return np.array([r[1] for r in rows]), np.array([r[2] for r in rows]), cum, done.stdout + done.stderr


def plot(path: Path, runs: list[dict], ours: tuple[np.ndarray, np.ndarray], first: xr.Dataset) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12.5, 4.2), gridspec_kw={"width_ratios": [1.25, 1, 1]})
    ax = axes[0]
    by, ore = first["drawn_by"].values, first["ore"].values.astype(bool)
    colours = {-1: "#d9d9d9", 0: "black", 1: "#d62728", 2: "#1f77b4", 3: "#2ca02c", 4: "#9467bd"}
    c = [colours.get(int(v), "#8c564b") for v in by]
    x, y = first["x0"].values, first["y0"].values
    ax.scatter(x[~ore], y[~ore], s=3, c=[c[i] for i in np.flatnonzero(~ore)], marker="o", lw=0)
    ax.scatter(x[ore], y[ore], s=5, c=[c[i] for i in np.flatnonzero(ore)], marker="s", lw=0)
    ax.plot(first["drawpoint_x"].values, first["drawpoint_y"].values, "k^", ms=6)
    a, cot = first.attrs, 1.0 / np.tan(np.radians(float(first.attrs["dip_deg"])))
    yy = np.array([float(y.min()), float(a["top"])])
    for shift in (0.0, -float(a["ore_width"])):  # the footwall (a wall) and the hanging wall (a line in the waste)
        ax.plot(float(a["offset"]) + shift + yy * cot, yy, color="black", lw=0.9, ls="-" if shift == 0 else "--")
    ax.set_aspect("equal")
    ax.set_title("DEM run 1: where each sublevel's grains started\n(squares ore, dots waste; grey not drawn, "
                 "black development)", fontsize=8.5)
    ax.set_xlabel("x [grain diameters]")
    ax.set_ylabel("height above sublevel 1 [grain diameters]")
    k = np.arange(1, len(ours[0]) + 1)
    for ax, key, mine, name in ((axes[1], "R", ours[0], "recovery of the sublevel's slice"),
                                (axes[2], "D", ours[1], "dilution")):
        for j, r in enumerate(runs):
            ax.plot(k + 0.06, r[key], "o", mfc="none", color="0.5", ms=5, label="DEM, as drawn" if j == 0 else None)
            ax.plot(k - 0.06, r[key + "_x"], "s", color="0.25", ms=4, label="DEM, at the crossing" if j == 0 else None)
        ax.plot(k, mine, "-D", color="#d62728", label="drawlab stope (fit of the isolated DEM tests)")
        ax.set_xticks(k)
        ax.set_xlabel("sublevel")
        ax.set_title(name, fontsize=9)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7.5, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def compare(sets: list[xr.Dataset], db: str, scheme: str, out: Path) -> dict:
    """One geometry: drawlab's figures beside the DEM runs', printed; the numbers returned."""
    r_ours, d_ours, cum, said = drawlab_stope(sets[0], db, scheme, out)
    print(said, end="")
    runs = [dem_figures(ds) for ds in sets]
    stack = {k: np.array([r[k] for r in runs]) for k in runs[0]}
    print(f"\n{len(runs)} DEM runs (seeds {', '.join(str(ds.attrs['seed']) for ds in sets)}); "
          f"steps of {sets[0].attrs['step_grains']} grains; mean (sd) over the runs")
    print("sublevel  R_dem drawn   R_dem cross   R_drawlab  dR      D_dem drawn   D_dem cross   D_drawlab  dD"
          "      development")

    def ms(v):
        return f"{v.mean():.3f} ({v.std(ddof=1) if v.size > 1 else 0:.3f})"

    for k in range(r_ours.size):
        dr = r_ours[k] - stack["R_x"][:, k].mean()
        dd = d_ours[k] - stack["D_x"][:, k].mean()
        print(f"{k + 1:8d}  {ms(stack['R'][:, k])}  {ms(stack['R_x'][:, k])}  {r_ours[k]:9.3f}  {dr:+.3f}  "
              f"{ms(stack['D'][:, k])}  {ms(stack['D_x'][:, k])}  {d_ours[k]:9.3f}  {dd:+.3f}  "
              f"{stack['development'][:, k].mean():.3f}")
    print(f"cumulative at the crossing: R {ms(stack['R_cum_x'])} against {cum[0]:.3f} ({cum[0] - stack['R_cum_x'].mean():+.3f}), "
          f"D {ms(stack['D_cum_x'])} against {cum[1]:.3f} ({cum[1] - stack['D_cum_x'].mean():+.3f})")
    return {"runs": runs, "stack": stack, "ours": (r_ours, d_ours), "cum": cum}


def plot_trend(path: Path, by_interval: dict[float, dict], d_m: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.8))
    h = np.array(sorted(by_interval))
    for ax, j, key, name in ((axes[0], 0, "R_cum_x", "recovery after 3 sublevels"),
                             (axes[1], 1, "D_cum_x", "dilution of all drawn")):
        dem = [by_interval[v]["stack"][key] for v in h]
        for x, vals in zip(h, dem):
            ax.plot(np.full(vals.size, x * d_m * 1000), vals, "s", color="0.35", ms=4)
        ax.errorbar(h * d_m * 1000, [v.mean() for v in dem], yerr=[v.std(ddof=1) for v in dem], fmt="-", color="0.2",
                    capsize=3, label="DEM runs (mean, sd), at the crossing")
        ax.plot(h * d_m * 1000, [by_interval[v]["cum"][j] for v in h], "-D", color="#d62728",
                label="drawlab stope (fit of the isolated DEM tests)")
        ax.set_xlabel("sublevel interval H [mm of the lab model]")
        ax.set_title(name, fontsize=9.5)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7.5, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results", type=Path, nargs="+")
    ap.add_argument("--db", required=True)
    ap.add_argument("--scheme", required=True)
    ap.add_argument("--out", type=Path, default=Path("out/stope_dem"))
    ap.add_argument("--plot", type=Path, help="the sections and per-sublevel figures of the first geometry")
    ap.add_argument("--trend", type=Path, help="cumulative recovery and dilution against the interval")
    args = ap.parse_args()
    groups: dict[float, list[xr.Dataset]] = {}
    for p in args.results:
        with xr.open_dataset(p) as ds:
            ds = ds.load()
        groups.setdefault(float(ds.attrs["interval"]), []).append(ds)
    found = {}
    for interval, sets in groups.items():
        print(f"\n== interval H = {interval:g} d ({len(sets)} runs)")
        found[interval] = compare(sets, args.db, args.scheme, args.out)
    if args.plot:
        first = next(iter(found.values()))
        plot(args.plot, first["runs"], first["ours"], next(iter(groups.values()))[0])
        print(f"wrote {args.plot}")
    if args.trend and len(found) > 1:
        plot_trend(args.trend, found, float(next(iter(groups.values()))[0].attrs["d_m"]))
        print(f"wrote {args.trend}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
