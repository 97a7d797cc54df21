"""Is a rough z_L profile the optimiser's doing or the data's?

For every scheme of a database (after ``drawlab run`` or ``drawlab ingest``), the pooled
robust fit's z_L profile is made three ways on the same grid (``candidate_levels``):

- walk: each level started from the level below (a single start per level);
- drawlab: ``estimate_z_l`` as the pipeline makes it (walks both ways, fresh starts, the
  spread of better optima, bump refits);
- many: at every level the best of drawlab's own fit and fits from every other level's
  optimum and from the paper's start (an exhaustive multi-start reference: each level
  starts from all ~N optima the profile found anywhere).

It prints, per scheme, how far the walk and drawlab lie above the multi-start reference
(the largest gap over the levels, in -ln L), and the profile's roughness: the largest
departure of a level of the reference from the line through its two neighbours, split
into levels whose neighbours straddle a marker's height and levels whose do not. A fine scan (``--fine``) around the reference's best level then
tells a kink from a jump: with local optima gone, a profile that is still jagged where z_L
crosses a marker's height is rough in the data (markers change zone), not in the search.

    python benchmarks/zl_profile_study.py --db drawlab.db [--scheme D55-W24.56] [--fine 0.02]
"""

from __future__ import annotations

import argparse

import numpy as np

from pipeline.model.fits import FITTERS
from pipeline.model.fits.demarcation import candidate_levels, estimate_z_l
from pipeline.model.fits.observations import MarkerObservations
from pipeline.model.fits.robust import fit_robust
from pipeline.store.analysis import load_scheme, scheme_ids
from pipeline.store.db import make_engine, reading_session


def walk_profile(obs: MarkerObservations, grid: np.ndarray) -> np.ndarray:
    out, start = [], None
    for z in grid:
        res = FITTERS["robust"](obs, float(z), start)
        out.append(res.objective if res.usable else np.inf)
        start = res.estimate if res.usable else start
    return np.array(out)


def many_start_profile(obs, grid, drawlab_results: dict[float, dict], drawlab_obj: np.ndarray) -> np.ndarray:
    starts = list(drawlab_results.values())
    out = drawlab_obj.copy()
    for i, z in enumerate(grid):
        for start in starts + [None]:
            res = FITTERS["robust"](obs, float(z), start) if start is None else fit_robust(obs, float(z), start=start)
            if res.usable:
                out[i] = min(out[i], res.objective)
    return out


def study(obs: MarkerObservations, fine: float) -> dict:
    best, z_all, obj_all = estimate_z_l(obs, FITTERS["robust"])
    grid = candidate_levels(obs)
    on_grid = np.array([obj_all[np.argmin(np.abs(z_all - z))] for z in grid])
    estimates = {float(z): e for z, e in best.z_l_profile_estimates.items()}
    walk = walk_profile(obs, grid)
    many = many_start_profile(obs, grid, estimates, on_grid)
    levels = np.unique(obs.z)  # each marker changes zone where z_L passes its own height
    fitted = np.isfinite(many)  # levels where no fit exists (a zone without markers) are left out
    with np.errstate(invalid="ignore"):
        walk_gap, drawlab_gap = (np.where(fitted, v - many, np.nan) for v in (walk, on_grid))
    # roughness: how far a level lies above (or below) the line through its neighbours
    m = np.where(fitted, many, np.nan)
    t = (grid[1:-1] - grid[:-2]) / (grid[2:] - grid[:-2])
    steps = np.abs(m[1:-1] - ((1 - t) * m[:-2] + t * m[2:]))
    crosses = np.array([np.any((levels > a) & (levels <= b)) for a, b in zip(grid[:-2], grid[2:])])
    out = {
        "z_l": best.z_l, "z_l_low": best.z_l_low, "z_l_high": best.z_l_high, "message": best.message,
        "walk_gap": float(np.nanmax(walk_gap)), "drawlab_gap": float(np.nanmax(drawlab_gap)),
        "drawlab_levels_above": int(np.sum(drawlab_gap > 1e-3)), "levels": int(fitted.sum()),
        "jump_crossing": float(np.nanmax(steps[crosses])) if crosses.any() else np.nan,
        "jump_between": float(np.nanmax(steps[~crosses])) if (~crosses).any() else np.nan,
        "best_level": float(grid[np.nanargmin(np.where(fitted, many, np.nan))]),
        "gap_at": float(grid[np.nanargmax(drawlab_gap)]),
        "gap_above_best": float(many[np.nanargmax(drawlab_gap)] - np.nanmin(np.where(fitted, many, np.nan))),
    }
    if fine > 0:  # a fine scan across the marker levels nearest the best
        near = levels[np.argsort(np.abs(levels - out["best_level"]))[:2]]
        scan = []
        for level in near:
            for z in level + np.arange(-4, 5) * fine:
                start = estimates[min(estimates, key=lambda v: abs(v - z))]
                res = fit_robust(obs, float(z), start=start)
                scan.append((float(z), res.objective if res.usable else np.inf, float(level)))
        out["fine"] = scan
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--db", required=True)
    ap.add_argument("--scheme", default=None)
    ap.add_argument("--fine", type=float, default=0.02, help="fine-scan step [dm] (0: none)")
    args = ap.parse_args()
    engine = make_engine(args.db if "://" in args.db else f"sqlite:///{args.db}")
    with reading_session(engine) as session:
        schemes = [load_scheme(session, sid) for sid in scheme_ids(session)]
    for data in schemes:
        if args.scheme and data.label != args.scheme:
            continue
        r = study(data.observations, args.fine)
        print(f"{data.label}: z_L {r['z_l']:.3f} dm [{r['z_l_low']:.3f}, {r['z_l_high']:.3f}] "
              f"(reference best level {r['best_level']:.3f}); {r['message'] or ''}")
        print(f"  above the multi-start reference (-ln L): walk {r['walk_gap']:.2f}, "
              f"drawlab {r['drawlab_gap']:.3f} ({r['drawlab_levels_above']} of {r['levels']} levels; the largest at "
              f"{r['gap_at']:.3f} dm, where the reference lies {r['gap_above_best']:.2f} above its best)")
        print(f"  largest departure of a level from the line through its neighbours (-ln L): where z_L crosses a "
              f"marker's height {r['jump_crossing']:.2f}, elsewhere {r['jump_between']:.2f}")
        for z, o, level in r.get("fine", ()):
            print(f"    fine z_L {z:.3f} (marker level {level:.3f}): -ln L {o:.3f}")


if __name__ == "__main__":
    main()
