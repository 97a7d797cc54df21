"""The ``dem`` case of ``drawlab bench``: the DEM twin (``drawlab simulate --engine dem``).

Only when asked (``--case dem``: minutes of LAMMPS). One LAMMPS run at a time, in this
process, at 55 deg without a hanging wall, 30 % drawn, seed 1 unless said:

- **wall time against grain count** (1,000 / 4,000 / 10,000 grains; ``--quick`` 400 / 1,000)
  with frozen-grain walls, split into settling (LAMMPS runs until the bed is at rest, twice),
  drawing (LAMMPS runs while the drawpoint is open), I/O (the test folder: the three lab
  files and the raw netCDF) and the rest (set-up, reading grains back, overlaps); the load
  average before and after; LAMMPS time per grain and time step; the largest overlap;
- the same with LAMMPS's granular region walls (``fix wall/gran/region``) at 1,000 and 4,000
  grains (``--quick`` 400): which walls are faster;
- the heap test that gives the angle of repose (orifice 20 d; ``--quick`` 12 d);
- **reproducibility**: the 1,000-grain test (``--quick`` 400) run again with the same seed
  in this process: exit order, exit steps and settled positions compared bit for bit;
- **the drawn zone against the walls**: three repetitions (seeds 1-3) at 4,000 grains
  (``--quick`` 1,000) written as test folders, ingested into a temporary SQLite database
  and fitted with the default method (pipeline.model.fits.fit_scheme, z_L estimated); for
  four draw amounts Q (a quarter, half, three quarters and all of the smallest repetition's
  drawn bulk area), the DEM's own outline: the initial positions of the grains drawn by Q,
  their leftmost and rightmost x per height band of 2 d, the mean over the repetitions
  (from the raw results, no fit), beside the fitted two-zone outline of the IEZ whose apex
  discharge is Q (pipeline.model.theory.iez_outline), and the walls.

The figure ``bench_dem.png``: wall time against grains (left), the drawn zone (right).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from pipeline.bench.common import row

COUNTS, QUICK_COUNTS = (1000, 4000, 10000), (400, 1000)
REGION_COUNTS, QUICK_REGION_COUNTS = (1000, 4000), (400,)
OUTLINE_COUNT, QUICK_OUTLINE_COUNT = 4000, 1000
REPRO_COUNT, QUICK_REPRO_COUNT = 1000, 400
HEAP_ORIFICE, QUICK_HEAP_ORIFICE = 20.0, 12.0
DIP, DRAW_SHARE, SEEDS = 55.0, 0.3, (1, 2, 3)
SHARES_OF_DRAW = (0.25, 0.5, 0.75, 1.0)
BAND_D = 2.0  # height bands of the DEM outline [d]
FIT_UNIT = "dm"


def _load() -> float:
    return round(os.getloadavg()[0], 2)


def timed_test(n: int, seed: int, walls: str, folder: Path, mapping, repetition: int = 1):
    """One DEM test, then its test folder written into ``folder``: (row, result, test folder)."""
    from pipeline.labfiles import dem, dem_folders

    s = dem.draw_settings(n_grains=n, dip_deg=DIP, seed=seed, draw_fraction=DRAW_SHARE, walls=walls)
    load0 = _load()
    result = dem.simulate_draw(s)
    t0 = time.perf_counter()
    written = dem_folders.write_test(folder, result, mapping, repetition, overwrite=True)
    io_s = time.perf_counter() - t0
    load1 = _load()
    t = result.timings
    total = t["total"] + io_s
    steps = result.steps["settle"] + result.steps["draw"]
    r = row("dem", f"{'frozen-grain' if walls == 'grains' else 'region'} walls", None, result.ids.size, total, None,
            seed=seed, settle_s=t["settle"], draw_s=t["draw"], io_s=io_s, other_s=t["python"],
            settle_share=t["settle"] / total, draw_share=t["draw"] / total, io_share=io_s / total,
            settle_steps=result.steps["settle"], draw_steps=result.steps["draw"], drawn=int(result.exit_id.size),
            us_per_grain_step=1e6 * (t["settle"] + t["draw"]) / max(steps, 1) / result.ids.size,
            max_overlap_pct=100 * max(result.max_overlap_settled, result.max_overlap_draw),
            kn=result.settings["material"]["kn"], fill_height_d=result.settings["fill_height"],
            stop=result.stop_reason, load=f"{load0:.2f}-{load1:.2f}", load_before=load0, load_after=load1)
    return r, result, written


def drawn_outline(raws: list, q_mm2: float, band_mm: float, height_mm: float) -> dict:
    """The DEM's own drawn zone for a drawn bulk area ``q_mm2``: per height band, the mean
    over the repetitions of the leftmost and rightmost initial x of the grains drawn by then
    (NaN where no repetition drew a grain of that band); and the highest drawn grain."""
    edges = np.arange(0.0, height_mm + band_mm, band_mm)
    lefts, rights, tops = [], [], []
    for raw in raws:
        ids = raw["grain_id"].values
        where = {int(g): k for k, g in enumerate(ids)}
        order = np.array([where[int(g)] for g in raw["exit_grain_id"].values], int)
        d = raw["diameter"].values[order]
        bulk = np.cumsum(math.pi / 4 * d**2) / raw.attrs["packing_fraction"]
        k = int(np.searchsorted(bulk, q_mm2)) + 1  # grains drawn once q is reached
        drawn = order[:k]
        x, z = raw["x0"].values[drawn], raw["z0"].values[drawn]
        band = np.digitize(z, edges) - 1
        lo = np.full(edges.size - 1, np.nan)
        hi = np.full(edges.size - 1, np.nan)
        for b in np.unique(band[(band >= 0) & (band < lo.size)]):
            lo[b], hi[b] = x[band == b].min(), x[band == b].max()
        lefts.append(lo)
        rights.append(hi)
        tops.append(float(z.max()))
    with warnings.catch_warnings():  # the mean of a band no repetition drew from is NaN, and says so
        warnings.simplefilter("ignore", RuntimeWarning)
        left, right = np.nanmean(lefts, axis=0), np.nanmean(rights, axis=0)
    return {"z_mm": (0.5 * (edges[1:] + edges[:-1])).tolist(), "left_mm": left.tolist(),
            "right_mm": right.tolist(), "top_mm": float(np.mean(tops))}


def model_outline(params, q_mm2: float, height_mm: float) -> dict:
    """The fitted two-zone IEZ whose apex discharge is ``q_mm2``: its height and its left and
    right boundary per level [mm]."""
    from scipy.optimize import brentq

    from pipeline.model.theory import iez_outline, log_apex_discharge

    mm = 100.0  # mm in a dm, the fit's unit
    ln_q = math.log(q_mm2 / mm**2)
    f = lambda h: float(log_apex_discharge(h, params)) - ln_q  # noqa: E731
    lo, hi = 1e-3, 10 * height_mm / mm
    if f(lo) > 0 or f(hi) < 0:
        return {"height_mm": None, "z_mm": [], "left_mm": [], "right_mm": []}
    h = brentq(f, lo, hi, xtol=1e-9)
    z = np.linspace(h / 200, h, 200)
    left, right = iez_outline(h, z, params)
    return {"height_mm": h * mm, "z_mm": (z * mm).tolist(), "left_mm": (left * mm).tolist(),
            "right_mm": (right * mm).tolist()}


def fit_folders(batch: Path):
    """Ingest the test folders under ``batch`` into a temporary SQLite database, as drawlab
    ingest would, and fit the scheme with the default method (z_L estimated)."""
    from pipeline.model.fits import DEFAULT_METHOD, fit_scheme
    from pipeline.store.analysis import load_scheme, scheme_ids
    from pipeline.store.db import make_engine, session_factory, upgrade_to_head
    from pipeline.store.ingest import ingest_paths

    engine = make_engine(f"sqlite:///{batch.parent / 'bench_dem.db'}")
    try:
        upgrade_to_head(engine)
        outcomes = ingest_paths(engine, [batch], echo=lambda *_: None, echo_err=print)
        if any(o.status == "refused" for o in outcomes):
            raise RuntimeError("a simulated test was refused by ingest")
        with session_factory(engine)() as session:
            (scheme_id,) = scheme_ids(session)
            obs = load_scheme(session, scheme_id, FIT_UNIT).observations
    finally:
        engine.dispose()
    return fit_scheme(obs, DEFAULT_METHOD)


def bench_dem(quick: bool) -> list[dict]:
    from pipeline.labfiles import dem, dem_folders

    counts = QUICK_COUNTS if quick else COUNTS
    region = QUICK_REGION_COUNTS if quick else REGION_COUNTS
    outline_n = QUICK_OUTLINE_COUNT if quick else OUTLINE_COUNT
    repro_n = QUICK_REPRO_COUNT if quick else REPRO_COUNT
    work = Path(tempfile.mkdtemp(prefix="drawlab-bench-dem-"))
    rows: list[dict] = []
    import xarray  # noqa: F401  (imported once here, so that the I/O share measures writing, not importing)

    try:
        version = dem.lammps_version()
        heap = dem.heap_settings(dem.Material(), 1, QUICK_HEAP_ORIFICE if quick else HEAP_ORIFICE)
        load0 = _load()
        h = dem.heap_test(heap)
        rows.append(row("dem", "heap test", None, h.n_grains, h.seconds, None, repose_deg=h.angle_deg,
                        flanks_deg=[h.left_deg, h.right_deg], orifice_d=heap.orifice_height,
                        load=f"{load0:.2f}-{_load():.2f}", lammps_version=version))
        print(f"  heap test: {h.angle_deg:.1f} deg, {h.seconds:.1f} s", flush=True)
        mapping = dem_folders.LabMapping(repose_angle_deg=h.angle_deg, repose_source="bench heap test",
                                         **({"level_spacing": 25.0} if quick else {}))
        batch, scratch = work / "batch", work / "scratch"
        results = {}
        for n in counts:
            r, result, _ = timed_test(n, 1, "grains", batch if n == outline_n else scratch / f"n{n}", mapping)
            rows.append(r)
            results[n] = result
            print(f"  {r['method']} {r['n_points']} grains: {r['seconds']:.1f} s (load {r['load']})", flush=True)
        for n in region:
            r, _, _ = timed_test(n, 1, "region", scratch / f"region{n}", mapping)
            rows.append(r)
            print(f"  {r['method']} {r['n_points']} grains: {r['seconds']:.1f} s (load {r['load']})", flush=True)

        first = results.get(repro_n) or timed_test(repro_n, 1, "grains", scratch / "repro1", mapping)[1]
        r, again, _ = timed_test(repro_n, 1, "grains", scratch / "repro2", mapping)
        same = {k: bool(np.array_equal(getattr(first, k), getattr(again, k)))
                for k in ("exit_id", "exit_step", "x0", "y0", "diameter")}
        rows.append(row("dem", "reproducibility", None, again.ids.size, r["seconds"], None,
                        identical=all(same.values()), compared=same, drawn=int(again.exit_id.size),
                        load=r["load"], seed=1))
        print(f"  same seed twice, {again.ids.size} grains: identical {same}", flush=True)

        for rep, seed in enumerate(SEEDS, start=1):
            if rep == 1 and outline_n in results:
                continue
            r, _, _ = timed_test(outline_n, seed, "grains", batch, mapping, repetition=rep)
            rows.append({**r, "method": "frozen-grain walls (repetition)", "repetition": rep})
            print(f"  repetition {rep}: {r['seconds']:.1f} s (load {r['load']})", flush=True)
        rows.append(drawn_zone_row(batch, mapping))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return rows


def drawn_zone_row(batch: Path, mapping) -> dict:
    """The drawn zone of the repetitions in ``batch`` (raw results) beside the fitted outline."""
    from pipeline.labfiles import dem_folders

    t0 = time.perf_counter()
    fit = fit_folders(batch)
    raws = [dem_folders.read_raw(p) for p in sorted(batch.iterdir())]
    height = max(float(r.attrs["grain_size"]) * float(json.loads(r.attrs["settings_json"])["fill_height"])
                 for r in raws)
    bulk = []
    for raw in raws:
        d = raw["diameter"].values
        bulk.append(float(np.sum(math.pi / 4 * d[np.isin(raw["grain_id"].values, raw["exit_grain_id"].values)] ** 2)
                          / raw.attrs["packing_fraction"]))
    amounts = [share * min(bulk) for share in SHARES_OF_DRAW]
    band = BAND_D * mapping.grain_size
    params = fit.params() if fit.usable else None
    outlines = [{"q_mm2": q, "dem": drawn_outline(raws, q, band, height),
                 "model": model_outline(params, q, height) if params is not None else None} for q in amounts]
    first = raws[0]
    walls = [dict(name=str(n), x=[float(a), float(c)], z=[float(b), float(e)]) for n, a, b, c, e in zip(
        first["wall_name"].values, first["wall_x_start"].values, first["wall_z_start"].values,
        first["wall_x_end"].values, first["wall_z_end"].values)]
    markers = []
    for folder in sorted(batch.iterdir()):
        for line in (folder / "markers.csv").read_text().splitlines()[1:]:
            _, x, z, step, _ = line.split(",")
            markers.append([float(x), float(z), int(step) if step else 0])
    return row("dem", "drawn zone", None, sum(r.sizes["grain"] for r in raws), time.perf_counter() - t0, None,
               tests=len(raws), fit_method=fit.method, fit_status=fit.status, fit_message=fit.message,
               fit_unit=FIT_UNIT, estimate={k: float(v) for k, v in fit.estimate.items()},
               z_l_dm=fit.z_l, r_a=fit.r_a, r_b=fit.r_b, outlines=outlines, walls=walls, height_mm=height,
               markers=markers, settings=json.loads(first.attrs["settings_json"]), dip_deg=DIP)


# --- the figure -------------------------------------------------------------------------


def plot_dem(rows: list[dict], out: Path) -> Path:
    """bench_dem.png: wall time against grains (left), the drawn zone against the walls (right)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13, 5.6))
    FigureCanvasAgg(fig)
    times, zone = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1, 1.5]})
    for method, marker in (("frozen-grain walls", "o"), ("region walls", "s")):
        mine = sorted((r for r in rows if r["method"] == method), key=lambda r: r["n_points"])
        if not mine:
            continue
        n = [r["n_points"] for r in mine]
        line = times.loglog(n, [r["seconds"] for r in mine], f"{marker}-", label=f"{method}: total")[0]
        if method == "frozen-grain walls":
            for key, style in (("settle_s", "--"), ("draw_s", ":"), ("io_s", "-.")):
                times.loglog(n, [r[key] for r in mine], f"{marker}{style}", color=line.get_color(), alpha=0.7,
                             label=f"{method}: {key[:-2].replace('io', 'I/O')}")
            for r in mine:
                times.annotate(f"load {r['load']}", (r["n_points"], r["seconds"]), fontsize=6,
                               textcoords="offset points", xytext=(4, -8))
    times.set_xlabel("grains (55 deg, no hanging wall, 30 % drawn)")
    times.set_ylabel("wall time [s]")
    times.set_title("DEM twin: wall time against grain count", fontsize=9)
    times.grid(True, which="both", alpha=0.3)
    times.legend(fontsize=7)

    zrow = next((r for r in rows if r["method"] == "drawn zone"), None)
    if zrow is not None:
        for wall in zrow["walls"]:
            if wall["name"] == "drawpoint":
                zone.plot(wall["x"], wall["z"], color="tab:red", lw=3, solid_capstyle="butt", label="drawpoint")
            else:
                zone.plot(wall["x"], wall["z"], "k-", lw=1.6)
        mk = np.array(zrow["markers"], float).reshape(-1, 3)
        zone.scatter(mk[mk[:, 2] == 0, 0], mk[mk[:, 2] == 0, 1], s=5, c="0.75", label="markers, not drawn")
        zone.scatter(mk[mk[:, 2] > 0, 0], mk[mk[:, 2] > 0, 1], s=5, c="0.35", label="markers, drawn")
        colours = ["tab:blue", "tab:orange", "tab:green", "tab:purple"]
        for o, colour in zip(zrow["outlines"], colours):
            q = o["q_mm2"] / 1e4
            d = o["dem"]
            z, left, right = (np.array(d[k], float) for k in ("z_mm", "left_mm", "right_mm"))
            zone.plot(np.concatenate([left, right[::-1]]), np.concatenate([z, z[::-1]]), "-", color=colour, lw=1.4,
                      label=f"DEM drawn zone, Q = {q:.2f} dm²")
            m = o.get("model")
            if m and m["height_mm"] is not None:
                mz, ml, mr = (np.array(m[k], float) for k in ("z_mm", "left_mm", "right_mm"))
                zone.plot(np.concatenate([ml, mr[::-1]]), np.concatenate([mz, mz[::-1]]), "--", color=colour,
                          lw=1.2, label=f"fitted two-zone IEZ, height {m['height_mm']:.0f} mm")
        if np.isfinite(zrow.get("z_l_dm") or np.nan):
            zone.axhline(zrow["z_l_dm"] * 100, color="0.5", lw=0.8, ls=":", label=f"z_L (fit) {zrow['z_l_dm'] * 100:.0f} mm")
        est = zrow["estimate"]
        zone.set_title(f"drawn zone: DEM (solid, initial positions of the grains drawn, mean of {zrow['tests']} "
                       f"repetitions) vs fitted two-zone IEZ (dashed)\n{zrow['fit_method']} fit {zrow['fit_status']}: "
                       f"alpha {est.get('alpha', np.nan):.3g}, beta {est.get('beta', np.nan):.3g}, "
                       f"alpha1 {est.get('alpha1', np.nan):.3g}, beta1 {est.get('beta1', np.nan):.3g}, "
                       f"f {est.get('f', np.nan):.3g} (dm)", fontsize=8)
        top = zrow["height_mm"]
        foot = next(w for w in zrow["walls"] if w["name"] == "footwall")
        x_top = foot["x"][0] + (top - foot["z"][0]) * (foot["x"][1] - foot["x"][0]) / (foot["z"][1] - foot["z"][0])
        x_left = min(min(w["x"]) for w in zrow["walls"])
        zone.set_xlim(x_left - 10, x_top + 10)
        zone.set_ylim(-10, top * 1.04)
        zone.axhline(top, color="0.6", lw=0.8, label="levelled surface")
        zone.set_aspect("equal")
        zone.set_xlabel("x from the drawpoint's centre [mm] (footwall on +x)")
        zone.set_ylabel("z above the floor [mm]")
        zone.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    path = Path(out) / "bench_dem.png"
    fig.savefig(path, dpi=120)
    return path


def print_targets(rows: list[dict]) -> None:
    """The 4,000-grain target (a few minutes), the walls compared, reproducibility."""
    by = {(r["method"], r["n_points"]): r for r in rows}
    four = [r for r in rows if r["method"] == "frozen-grain walls" and 3500 <= r["n_points"] <= 4500]
    for r in four:
        verdict = "MET" if r["seconds"] <= 300 else "MISSED"
        print(f"target {verdict}: a 4,000-grain test at 55 deg in a few minutes (<= 300 s): {r['seconds']:.0f} s "
              f"(settling {r['settle_share']:.0%}, drawing {r['draw_share']:.0%}, I/O {r['io_share']:.1%}), "
              f"load {r['load']}")
    for (method, n), r in sorted(by.items()):
        if method == "region walls":
            g = next((x for x in rows if x["method"] == "frozen-grain walls" and abs(x["n_points"] - n) < 0.2 * n), None)
            if g:
                print(f"walls: region walls {r['seconds']:.1f} s vs frozen grains {g['seconds']:.1f} s at ~{n} grains "
                      f"({r['seconds'] / g['seconds']:.2f}x)")
    for r in rows:
        if r["method"] == "reproducibility":
            print(f"target {'MET' if r['identical'] else 'MISSED'}: the same seed twice in one process gives a "
                  f"bit-identical exit order ({r['n_points']} grains, {r['drawn']} drawn): {r['compared']}")
