"""Calibration of the held-out check on clean two-zone data: coverage and the PIT test.

For each scheme of the recovery benchmark (Table 1's six, read in dm, plus two parameter
sets not in Table 1) and each seed, three repetitions are simulated from the two-zone
model (sample-data layout, sigma = 0.12, z_L recorded), the default fit is made, and
``pipeline.analysis.heldout.validate_scheme`` leaves each repetition out. When the model is true
the held-out PITs are uniform, so the reference is the uniform distribution itself: the
share of PITs in [0.05, 0.95] should be 0.90, and the KS test should reject at 1 % in
about 1 % of seeds. Prints per scheme the coverage (mean, min, max over seeds), the
share of seeds whose KS p-value is below 0.01, the mean log score, the pooled fit's and
the folds' time; with --json writes every row.

    python benchmarks/bench_validation.py --seeds 10 [--schemes 0 1] [--dirty] [--json out/bench_validation.json]
    python benchmarks/bench_validation.py --summarise out/part1.json out/part2.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from bench_recovery import EXTRA, LOST, MISREAD  # the same eight schemes (run as a script: benchmarks/ is on the path)

from pipeline.analysis.comparison import compare_laws
from pipeline.analysis.heldout import validate_scheme
from pipeline.model.fits import DEFAULT_METHOD, fit_scheme
from pipeline.model.synthetic import Layout, contaminate_observations, simulated_observations, table1_schemes


def run(seeds: int, schemes=None, laws: bool = False, dirty: bool = False) -> list[dict]:
    rows = []
    for si, spec in enumerate(table1_schemes() + EXTRA):
        if schemes and si not in schemes:
            continue
        z_l = spec.params.z_l
        for seed in range(seeds):
            obs = simulated_observations(spec, Layout(), [5000 + 1000 * si + 3 * seed + k for k in range(3)])
            if dirty:  # the recovery benchmark's lab errors in every test
                obs = contaminate_observations(obs, MISREAD, LOST, seed=10_000 * si + seed)
            t0 = time.perf_counter()
            pooled = fit_scheme(obs, DEFAULT_METHOD, z_l)
            t1 = time.perf_counter()
            fits = compare_laws(obs, z_l, two_zone_fit=pooled) if laws else []
            t2 = time.perf_counter()
            sv = validate_scheme(obs, pooled, fits, lambda _: z_l, f"bench-{si}-{seed}")
            check = sv.checks[0]
            rows.append(dict(scheme=spec.scheme_code(), seed=seed, status=check.status, n_markers=check.n_markers,
                             coverage_90=check.coverage_90, log_score=check.log_score,
                             ks_statistic=check.ks_statistic, ks_p_value=check.ks_p_value,
                             pooled_residual_sd=float(np.nanstd(sv.residual)) if sv.residual is not None else None,
                             fit_seconds=t1 - t0, laws_seconds=t2 - t1, validation_seconds=sv.seconds,
                             preferred=next((lf.model for lf in fits if lf.preferred), None)))
            print(f"{spec.scheme_code()} seed {seed}: coverage {check.coverage_90:.3f}, KS p {check.ks_p_value:.3f}, "
                  f"folds {sv.seconds:.2f} s", flush=True)
    return rows


def summarise(rows: list[dict]) -> str:
    lines = ["| scheme | seeds | coverage_90 mean (min–max) | KS p < 0.01 | log score | pooled fit s | folds s |",
             "|---|---|---|---|---|---|---|"]
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(r["scheme"], []).append(r)
    def line(name, rs):
        done = [r for r in rs if r["status"] != "failed"]  # a failed check (the pooled fit failed) has no PITs
        cov = np.array([r["coverage_90"] for r in done], float)
        rej = np.mean([r["ks_p_value"] < 0.01 for r in done])
        failed = f", {len(rs) - len(done)} failed" if len(done) < len(rs) else ""
        return (f"| {name} | {len(rs)}{failed} | {cov.mean():.3f} ({cov.min():.3f}–{cov.max():.3f}) | {100 * rej:.1f} % "
                f"| {np.mean([r['log_score'] for r in done]):.3f} | {np.median([r['fit_seconds'] for r in rs]):.2f} "
                f"| {np.median([r['validation_seconds'] for r in done]):.2f} |")

    for scheme, rs in by.items():
        lines.append(line(scheme, rs))
    lines.append(line("all", rows))
    cov = np.array([r["coverage_90"] for r in rows], float)
    in_band = np.mean((cov >= 0.85) & (cov <= 0.95))
    lines.append(f"coverage in [0.85, 0.95]: {100 * in_band:.1f} % of scheme-seeds (failed checks count as outside); "
                 f"folds' time median {np.median([r['validation_seconds'] for r in rows]):.2f} s, "
                 f"max {np.max([r['validation_seconds'] for r in rows]):.2f} s")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--schemes", type=int, nargs="*")
    ap.add_argument("--laws", action="store_true", help="also compare the laws (the preferred one is validated too)")
    ap.add_argument("--dirty", action="store_true", help="with 2 %% misread steps and 5 %% lost markers in every test")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--summarise", type=Path, nargs="*")
    args = ap.parse_args()
    if args.summarise:
        rows = [r for p in args.summarise for r in json.loads(p.read_text())]
    else:
        rows = run(args.seeds, args.schemes, args.laws, args.dirty)
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(rows, indent=1))
    print(summarise(rows))


if __name__ == "__main__":
    main()
