"""Recovery benchmark of the fits: simulate known schemes, fit, compare with the truth.

For each scheme (Table 1's six, read in dm, plus parameter sets not in Table 1) and each
seed, three repetitions are simulated with the sample-data layout (sigma = 0.12) and fitted
by both methods with z_L given, and by the default method with z_L estimated. Prints, per
method and parameter: bias and spread of the relative error, the largest |error|, the
share of fits whose 95 % interval covers the truth and whose estimate lies within 3 SE,
and the fit time. Writes every row as JSON with --json.

    python benchmarks/bench_recovery.py --seeds 20 [--json out/bench_recovery.json]
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np

from pipeline.fits import FLOW_PARAMETERS, fit_scheme
from pipeline.simulate import Layout, SchemeSpec, simulated_observations, table1_schemes
from pipeline.theory import TwoZoneParams

EXTRA = [
    SchemeSpec(60.0, 300.0, TwoZoneParams(1.2, 1.2, 0.6, 0.8, 2.5, 2.0, 60.0)),
    SchemeSpec(40.0, 200.0, TwoZoneParams(0.9, 3.0, 0.35, 1.3, 4.0, 1.8, 40.0)),
]


def run(seeds: int, estimate_z_l: bool = True) -> list[dict]:
    rows = []
    schemes = table1_schemes() + EXTRA
    for si, spec in enumerate(schemes):
        for seed in range(seeds):
            obs = simulated_observations(spec, Layout(), [1000 * si + 3 * seed + k for k in range(3)])
            cases = [("censored", spec.params.z_l), ("paper", spec.params.z_l)]
            if estimate_z_l:
                cases.append(("censored", None))
            for method, z_l in cases:
                t0 = time.perf_counter()
                res = fit_scheme(obs, method, z_l)
                seconds = time.perf_counter() - t0
                row = dict(scheme=spec.scheme_code(), seed=seed, method=method,
                           z_l_source="given" if z_l is not None else "estimated",
                           status=res.status, seconds=seconds, z_l=res.z_l, z_l_true=spec.params.z_l)
                for name in (*FLOW_PARAMETERS, "sigma"):
                    truth = 0.12 if name == "sigma" else getattr(spec.params, name)
                    row[name] = res.estimate[name]
                    row[f"{name}_true"] = truth
                    row[f"{name}_se"] = res.se[name]
                    row[f"{name}_covered"] = bool(res.ci_low[name] <= truth <= res.ci_high[name])
                rows.append(row)
    return rows


def summarise(rows: list[dict]) -> None:
    groups = sorted({(r["method"], r["z_l_source"]) for r in rows})
    print(f"{'method':<10}{'z_L':<10}{'param':<8}{'bias%':>8}{'spread%':>9}{'max|e|%':>9}"
          f"{'cover95':>9}{'in3SE':>7}{'worst scheme |bias|%':>22}")
    for method, src in groups:
        sel = [r for r in rows if r["method"] == method and r["z_l_source"] == src and r["status"] != "failed"]
        n_failed = sum(1 for r in rows if r["method"] == method and r["z_l_source"] == src and r["status"] == "failed")
        for name in (*FLOW_PARAMETERS, "sigma"):
            err = np.array([r[name] / r[f"{name}_true"] - 1 for r in sel])
            within = np.array([abs(r[name] - r[f"{name}_true"]) <= 3 * r[f"{name}_se"] for r in sel])
            cover = np.mean([r[f"{name}_covered"] for r in sel])
            by_scheme = {}
            for r, e in zip(sel, err):
                by_scheme.setdefault(r["scheme"], []).append(e)
            worst = max(by_scheme.items(), key=lambda kv: abs(np.mean(kv[1])))
            print(f"{method:<10}{src:<10}{name:<8}{100 * err.mean():8.2f}{100 * err.std():9.2f}"
                  f"{100 * np.abs(err).max():9.1f}{cover:9.2f}{within.mean():7.2f}"
                  f"{worst[0]:>14} {100 * np.mean(worst[1]):6.2f}")
        secs = np.array([r["seconds"] for r in rows if r["method"] == method and r["z_l_source"] == src])
        extra = ""
        if src == "estimated":
            dz = np.array([abs(r["z_l"] - r["z_l_true"]) for r in sel])
            extra = f"; |z_L error| mean {dz.mean():.3f} dm, max {dz.max():.3f} dm, within 0.5 dm: {np.mean(dz <= 0.5):.2f}"
        print(f"{'':<20}fits {len(sel)} usable, {n_failed} failed; time per fit median "
              f"{1000 * np.median(secs):.0f} ms, max {1000 * secs.max():.0f} ms{extra}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--no-estimate", action="store_true", help="skip the z_L-estimated fits")
    args = ap.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)
    t0 = time.perf_counter()
    rows = run(args.seeds, not args.no_estimate)
    summarise(rows)
    print(f"total {time.perf_counter() - t0:.1f} s")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=1, default=float))


if __name__ == "__main__":
    main()
