"""Predicted standard errors (``pipeline.model.design``) against what fits actually do.

1. ``--seeds N`` (default 50): for each scheme asked for (Table 1's six, read in dm; default
   55/40), N seeds of three repetitions on the sample data's layout (``simulate.Layout()``:
   12 levels of 61 markers, 2 kg steps with 5 % scatter, sigma = 0.12), each fitted by the
   default (``robust``) fit with z_L given. The empirical SD of each estimate over the
   seeds is the reference; the prediction is the expected information of the first seed's
   three tests (their own step masses). Target: within 20 %. An SD from N fits is itself
   uncertain by about 1/sqrt(2(N-1)) (10 % at N = 50), printed as ``sd_se``.
2. ``--sample``: ``drawlab run`` on sample_data/ in a temporary folder, then ``drawlab design``
   for every scheme; the as-tested prediction against the stored fit's SEs (the observed
   information, and for z_L estimated also z_L's uncertainty). Target: within 30 %.

    python benchmarks/bench_design.py --seeds 50 [--schemes 0 1 ...] [--sample] [--json F]
"""

from __future__ import annotations

import argparse
import json
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline.model.design.information import ModelPoint, TestPlan, predict
from pipeline.model.fits import fit_scheme
from pipeline.model.synthetic import Layout, pool_tests, simulate_test, table1_schemes

NAMES = ("alpha", "beta", "alpha1", "beta1", "f", "sigma")
REPS = 3
REPO = Path(__file__).resolve().parents[1]


def simulated(scheme_index: int, seeds: int) -> list[dict]:
    spec = table1_schemes()[scheme_index]
    layout = Layout()
    estimates, first, seconds = [], None, []
    for seed in range(seeds):
        tests = [simulate_test(spec, r + 1, layout, np.random.default_rng([2026, scheme_index, seed, r]))
                 for r in range(REPS)]
        obs = pool_tests(tests, layout, spec.dip_deg)
        first = first or obs
        t0 = time.perf_counter()
        fit = fit_scheme(obs, "robust", spec.params.z_l)
        seconds.append(time.perf_counter() - t0)
        if fit.usable:
            estimates.append([fit.estimate[k] for k in NAMES])
    est = np.array(estimates)
    plans = [TestPlan(first.x[first.test_index == t], first.z[first.test_index == t], first.ln_cum[t])
             for t in range(REPS)]
    t0 = time.perf_counter()
    pred = predict(plans, ModelPoint(spec.params, layout.sigma))
    t_pred = time.perf_counter() - t0
    rows = []
    for j, name in enumerate(NAMES):
        sd = float(est[:, j].std(ddof=1))
        rows.append(dict(scheme=spec.scheme_code(), parameter=name, truth=pred.estimate[name], n_fits=len(est),
                         empirical_sd=sd, sd_se=sd / np.sqrt(2 * (len(est) - 1)), predicted_se=pred.se[name],
                         ratio=pred.se[name] / sd, within_20=abs(pred.se[name] / sd - 1) <= 0.2,
                         mean_estimate=float(est[:, j].mean()), prediction_s=t_pred,
                         median_fit_s=float(np.median(seconds))))
    return rows


def sample() -> list[dict]:
    """drawlab run on sample_data/, then drawlab design for every scheme: prediction vs stored SEs."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        env_cmd = [sys.executable, "-m", "pipeline.cli"]
        subprocess.run([*env_cmd, "run", "--data", str(REPO / "sample_data")], cwd=tmp, check=True,
                       capture_output=True, text=True)
        db = Path(tmp) / "drawlab.db"
        with sqlite3.connect(db) as c:
            c.row_factory = sqlite3.Row
            fits = {r["scheme"]: dict(r) for r in c.execute("SELECT * FROM scheme_fit")}
        for scheme in sorted(fits):
            t0 = time.perf_counter()
            subprocess.run([*env_cmd, "design", "--scheme", scheme], cwd=tmp, check=True, capture_output=True)
            wall = time.perf_counter() - t0
            with sqlite3.connect(db) as c:
                c.row_factory = sqlite3.Row
                pred = {r["parameter"]: dict(r) for r in c.execute(
                    "SELECT * FROM design_prediction WHERE scheme = ? AND layout = 'as_tested'", (scheme,))}
            fit = fits[scheme]
            for name in NAMES:
                stored = fit[f"{name}_se"]
                rows.append(dict(scheme=scheme, parameter=name, z_l_source=fit["z_l_source"], stored_se=stored,
                                 predicted_se=pred[name]["predicted_se"], ratio=pred[name]["predicted_se"] / stored,
                                 within_30=abs(pred[name]["predicted_se"] / stored - 1) <= 0.3,
                                 design_command_s=wall))
    return rows


def table(rows: list[dict], columns: list[str]) -> str:
    def cell(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    lines = [" | ".join(columns), " | ".join("---" for _ in columns)]
    lines += [" | ".join(cell(r[c]) for c in columns) for r in rows]
    return "\n".join(f"| {line} |" for line in lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--schemes", type=int, nargs="*", default=[0])
    parser.add_argument("--sample", action="store_true")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    out = {}
    ok = True
    if args.seeds:
        sim = [r for i in args.schemes for r in simulated(i, args.seeds)]
        print(f"simulated: {args.seeds} seeds x {REPS} repetitions, default fit, z_L given")
        print(table(sim, ["scheme", "parameter", "truth", "mean_estimate", "empirical_sd", "sd_se", "predicted_se",
                          "ratio", "within_20"]))
        print(f"one prediction: {1000 * sim[0]['prediction_s']:.0f} ms; median fit {1000 * sim[0]['median_fit_s']:.0f} ms")
        ok &= all(r["within_20"] for r in sim)
        out["simulated"] = sim
    if args.sample:
        smp = sample()
        print("sample data: as-tested prediction against the stored default fit's SEs")
        print(table(smp, ["scheme", "parameter", "z_l_source", "stored_se", "predicted_se", "ratio", "within_30"]))
        ok &= all(r["within_30"] for r in smp)
        out["sample"] = smp
    if args.json:
        args.json.write_text(json.dumps(out, indent=1, default=str) + "\n")
    print("targets " + ("MET" if ok else "MISSED (see the tables)"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
