"""Recovery benchmark of the fits: simulate known schemes, fit, compare with the truth.

For each scheme (Table 1's six, read in dm, plus parameter sets not in Table 1) and each
seed, three repetitions are simulated with the sample-data layout (sigma = 0.12), once
clean and once with lab errors in every test (2 % of drawn markers with a misread step,
5 % recorded undrawn: ``simulate.contaminate_observations``). ``censored`` and ``robust``
are fitted with z_L given and estimated, ``paper`` with z_L given on clean data. Prints,
per case and parameter: bias and spread of the relative error (usable fits), the largest
|error|, the worst scheme's bias, the share of fits whose 95 % interval covers the truth
and whose estimate lies within 3 SE (a failed fit counts as not covering), the shares of
failed and suspect fits, and the fit time. Writes every row as JSON with --json.

    python benchmarks/bench_recovery.py --seeds 20 [--json out/bench_recovery.json]
    python benchmarks/bench_recovery.py --summarise out/part1.json out/part2.json
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np

from pipeline.model.fits import FLOW_PARAMETERS, fit_scheme
from pipeline.model.synthetic import (
    Layout,
    SchemeSpec,
    contaminate_observations,
    simulated_observations,
    table1_schemes,
)
from pipeline.model.theory import TwoZoneParams

EXTRA = [
    SchemeSpec(60.0, 300.0, TwoZoneParams(1.2, 1.2, 0.6, 0.8, 2.5, 2.0, 60.0)),
    SchemeSpec(40.0, 200.0, TwoZoneParams(0.9, 3.0, 0.35, 1.3, 4.0, 1.8, 40.0)),
]
MISREAD, LOST = 0.02, 0.05
NAMES = (*FLOW_PARAMETERS, "sigma")


def cases(estimate_z_l: bool, methods) -> list[tuple[str, str, bool]]:
    """(data, method, z_L given?)"""
    out = [("clean", "paper", True)] if "paper" in methods else []
    for data in ("clean", "dirty"):
        for method in methods:
            if method == "paper":
                continue
            out.append((data, method, True))
            if estimate_z_l:
                out.append((data, method, False))
    return out


def run(seeds: int, estimate_z_l: bool = True, methods=("censored", "robust", "paper"), schemes=None) -> list[dict]:
    rows = []
    all_schemes = table1_schemes() + EXTRA
    for si, spec in enumerate(all_schemes):
        if schemes and si not in schemes:
            continue
        for seed in range(seeds):
            obs = simulated_observations(spec, Layout(), [1000 * si + 3 * seed + k for k in range(3)])
            data = {"clean": obs, "dirty": contaminate_observations(obs, MISREAD, LOST, seed=10_000 * si + seed)}
            for kind, method, given in cases(estimate_z_l, methods):
                z_l = spec.params.z_l if given else None
                t0 = time.perf_counter()
                res = fit_scheme(data[kind], method, z_l)
                seconds = time.perf_counter() - t0
                row = dict(scheme=spec.scheme_code(), seed=seed, data=kind, method=method,
                           z_l_source="given" if given else "estimated", status=res.status,
                           checks_failed=list(res.checks_failed), seconds=seconds, z_l=res.z_l,
                           z_l_low=res.z_l_low, z_l_high=res.z_l_high, z_l_true=spec.params.z_l,
                           p_misread=res.estimate.get("p_misread"), p_lost=res.estimate.get("p_lost"))
                for name in NAMES:
                    truth = 0.12 if name == "sigma" else getattr(spec.params, name)
                    row[name] = res.estimate[name]
                    row[f"{name}_true"] = truth
                    row[f"{name}_se"] = res.se[name]
                    row[f"{name}_covered"] = bool(res.ci_low[name] <= truth <= res.ci_high[name])
                rows.append(row)
    return rows


def summarise(rows: list[dict]) -> None:
    groups = sorted({(r["data"], r["method"], r["z_l_source"]) for r in rows})
    print(f"{'data':<6}{'method':<9}{'z_L':<10}{'param':<8}{'bias%':>7}{'spread%':>8}{'max|e|%':>8}"
          f"{'worst scheme bias%':>20}{'cover95':>8}{'in3SE':>6}")
    for data, method, src in groups:
        case = [r for r in rows if (r["data"], r["method"], r["z_l_source"]) == (data, method, src)]
        sel = [r for r in case if r["status"] != "failed"]
        n_failed, n_suspect = len(case) - len(sel), sum(r["status"] == "suspect" for r in case)
        for name in NAMES:
            if not sel:
                break
            err = np.array([r[name] / r[f"{name}_true"] - 1 for r in sel])
            within = sum(abs(r[name] - r[f"{name}_true"]) <= 3 * r[f"{name}_se"] for r in sel) / len(case)
            cover = sum(r[f"{name}_covered"] for r in sel) / len(case)  # a failed fit covers nothing
            by_scheme = {}
            for r, e in zip(sel, err):
                by_scheme.setdefault(r["scheme"], []).append(e)
            worst = max(by_scheme.items(), key=lambda kv: abs(np.mean(kv[1])))
            print(f"{data:<6}{method:<9}{src:<10}{name:<8}{100 * err.mean():7.2f}{100 * err.std():8.2f}"
                  f"{100 * np.abs(err).max():8.1f}{worst[0]:>13} {100 * np.mean(worst[1]):6.2f}"
                  f"{cover:8.2f}{within:6.2f}")
        secs = np.array([r["seconds"] for r in case])
        extra = ""
        if src == "estimated" and sel:
            dz = np.array([abs(r["z_l"] - r["z_l_true"]) for r in sel])
            zc = np.mean([r["z_l_low"] <= r["z_l_true"] <= r["z_l_high"] for r in sel])
            extra = (f"; |z_L error| mean {dz.mean():.3f} dm, max {dz.max():.3f} dm, "
                     f"z_L interval covers {zc:.2f}")
        if sel and sel[0].get("p_lost") is not None:
            pm = np.array([r["p_misread"] for r in sel])
            pl = np.array([r["p_lost"] for r in sel])
            extra += f"; p_misread mean {pm.mean():.4f}, p_lost mean {pl.mean():.4f}"
        print(f"{'':<25}{len(case)} fits: failed {n_failed} ({n_failed / len(case):.0%}), suspect {n_suspect} "
              f"({n_suspect / len(case):.0%}); time per fit median {1000 * np.median(secs):.0f} ms, "
              f"max {1000 * secs.max():.0f} ms{extra}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--no-estimate", action="store_true", help="skip the z_L-estimated fits")
    ap.add_argument("--methods", default="censored,robust,paper", help="comma-separated fit methods")
    ap.add_argument("--schemes", default="", help="comma-separated scheme indices (default: all 8)")
    ap.add_argument("--summarise", nargs="+", type=Path, metavar="JSON",
                    help="only print the table of rows written earlier with --json (several runs pooled)")
    args = ap.parse_args()
    if args.summarise:
        summarise([r for path in args.summarise for r in json.loads(path.read_text())])
        return
    warnings.simplefilter("ignore", RuntimeWarning)
    t0 = time.perf_counter()
    schemes = [int(s) for s in args.schemes.split(",") if s]
    rows = run(args.seeds, not args.no_estimate, tuple(args.methods.split(",")), schemes)
    summarise(rows)
    print(f"total {time.perf_counter() - t0:.1f} s")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=1, default=float))


if __name__ == "__main__":
    main()
