"""The check ``residuals`` (pipeline.model.stats.structure) on simulated two-zone data.

Per seed, three repetitions of a scheme are simulated from the two-zone model (sample-data
layout, sigma = 0.12), the default fit is made with z_L given (the true one: estimating it
costs ~3 s per fit), its randomized quantile residuals are computed as
``pipeline.analysis.heldout`` computes the pooled fit's (``predictor_of_fit``, ``marker_pits``,
``uniforms_for``), and the check is run (999 permutations). Cases:

- clean: the model itself; the check should fail in at most 1 % of seeds (its level).
- dirty: 2 % misread and 5 % lost records (``contaminate_observations``): record errors are
  part of the robust model, so the check should still pass at its level.
- wall E: a footwall at the scheme's dip from E dm right of the drawpoint,
  x = E + z cot(dip); drawn markers beyond it stay undrawn (a dead zone the symmetric
  model cannot follow; the case of issue 23, where a DEM engine's truncated zone made the
  robust fit call markers on one flank lost).
- late D: the right flank (x > 0) at levels up to 1.5 dm comes out later, its ln discharge
  + D (sigma is 0.12), re-stepped on the test's own schedule.
- wall 0.4 + dirty: both.

Prints the share of seeds whose check failed (with a Clopper-Pearson 95 % interval) and of
each family, then recall and precision of the robust fit's misread/lost suspects against
the records altered by contamination, before and after the cluster rule relabels the
suspects of a flagged cluster as misfits, and for the wall cases how many walled markers
became suspects and how many of those the rule calls misfits.

    python benchmarks/bench_residuals.py --seeds 200 [--jobs 2] [--json out/bench_residuals.json]

Measured with --seeds 200 --jobs 2 (16 min on 2 cores shared with other work; 2200 fits):
the check failed on 1 of 800 clean scheme fits (0.125 %, 95 % CI 0.003-0.69 %; per scheme
0-0.5 %) and on 3 of 400 dirty ones (0.75 %, 0.15-2.2 %); it caught wall 0.4 dm in 100 %,
wall 0.6 dm in 97.5 %, late +0.15 in 91.5 %, late +0.10 in 25.5 % of seeds, and wall 0.4 +
dirty in 94.3 % (8 of 200 robust fits failed there). Recall/precision of misread/lost:
dirty 82.1 %/96.7 % before and 82.0 %/96.7 % after the cluster rule; wall 0.4 + dirty
84.1 %/61.0 % before, 81.2 %/87.1 % after; 99.9 % of the wall's suspects became misfits.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from scipy.stats import binomtest

from pipeline.analysis.heldout import marker_pits, predictor_of_fit, uniforms_for
from pipeline.model.fits import DEFAULT_METHOD, fit_scheme
from pipeline.model.stats.structure import (
    check_fit_residuals,
    relabel_suspects,
    suspect_mask,
)
from pipeline.model.synthetic import (
    Layout,
    contaminate_observations,
    pool_tests,
    simulate_test,
    table1_schemes,
)

MISREAD, LOST = 0.02, 0.05
LATE_BELOW_DM = 1.5
LAYOUT = Layout()


def wall(offset_dm: float):
    """Drawn markers beyond x = offset + z cot(dip) [dm] are recorded undrawn."""
    def alter(test, spec):
        beyond = test.x0_mm / 100 > offset_dm + test.z0_mm / 100 * spec.params.cot_dip
        test.step = np.where(beyond, 0, test.step)
    return alter


def late(shift: float, below_dm: float = LATE_BELOW_DM):
    """The right flank's markers at z <= below come out later: ln discharge + shift."""
    def alter(test, spec):
        m = (test.x0_mm > 1e-9) & (test.z0_mm / 100 <= below_dm + 1e-9)
        cum = np.cumsum(test.mass_kg)
        step = np.searchsorted(cum, np.exp(test.observed_ln_mass_kg + shift)) + 1
        step[step > cum.size] = 0
        test.step = np.where(m, step, test.step)
    return alter


CASES = {  # name: (scheme index, alteration, contaminated)
    "wall 0.4 dm": (0, wall(0.4), False),
    "wall 0.6 dm": (0, wall(0.6), False),
    "late +0.15": (0, late(0.15), False),
    "late +0.10": (0, late(0.10), False),
    "dirty": (0, None, True),
    "dirty D45": (5, None, True),
    "wall 0.4 dm + dirty": (0, wall(0.4), True),
}


def simulate(si: int, seed: int, alter):
    """Pooled observations of three repetitions, and which markers the alteration changed."""
    spec = table1_schemes()[si]
    tests, changed = [], []
    for k in range(3):
        test = simulate_test(spec, k + 1, LAYOUT, np.random.default_rng(7000 + 1000 * si + 3 * seed + k))
        before = test.step.copy()
        if alter is not None:
            alter(test, spec)
        changed.append(test.step != before)
        tests.append(test)
    return spec, pool_tests(tests, LAYOUT, spec.dip_deg), np.concatenate(changed)


def one(args) -> dict:
    name, si, dirty, seed = args
    alter = CASES[name][1] if name in CASES else None  # looked up here: closures do not pickle
    spec, obs, planted = simulate(si, seed, alter)
    altered = np.zeros(obs.x.size, bool)
    if dirty:
        contaminated = contaminate_observations(obs, MISREAD, LOST, seed)
        altered = contaminated.step != obs.step
        obs = contaminated
    t0 = time.perf_counter()
    fit = fit_scheme(obs, DEFAULT_METHOD, spec.params.z_l)
    fit_s = time.perf_counter() - t0
    row = {"case": name, "scheme": spec.scheme_code(), "seed": seed, "status": fit.status, "fit_seconds": fit_s}
    if not fit.usable:
        return row
    _, residual, _ = marker_pits(obs, predictor_of_fit(fit), uniforms_for(f"bench-{name}-{seed}", obs.x.size))
    t0 = time.perf_counter()
    check = check_fit_residuals(obs, fit, residual, rng=seed)
    before = suspect_mask(obs.test_index, obs.marker_id, fit.suspects)
    after = suspect_mask(obs.test_index, obs.marker_id, relabel_suspects(obs, fit.suspects, check))
    row.update(check_seconds=time.perf_counter() - t0, passed=check.passed,
               **{t.name: t.verdict for t in check.tests}, message=check.message,
               n_informative=check.n_informative, n_suspects=int(before.sum()), n_misfit=int((before & ~after).sum()),
               n_altered=int(altered.sum()), tp_before=int((before & altered).sum()),
               tp_after=int((after & altered).sum()), n_after=int(after.sum()),
               n_planted=int(planted.sum()), planted_suspect=int((planted & before).sum()),
               planted_misfit=int((planted & before & ~after).sum()))
    return row


def run(seeds: int, schemes, jobs: int) -> list[dict]:
    work = [(f"clean {table1_schemes()[si].scheme_code()}", si, False, s) for si in schemes for s in range(seeds)]
    work += [(name, si, dirty, s) for name, (si, _, dirty) in CASES.items() for s in range(seeds)]
    if jobs > 1:
        with ProcessPoolExecutor(jobs) as pool:
            return list(pool.map(one, work, chunksize=4))
    return [one(w) for w in work]


def share(k: int, n: int) -> str:
    if n == 0:
        return "-"
    ci = binomtest(k, n).proportion_ci(0.95)
    return f"{k / n:6.1%} [{ci.low:.1%}, {ci.high:.1%}]"


def summarise(rows: list[dict]) -> None:
    cases = list(dict.fromkeys(r["case"] for r in rows))
    print("\nThe check 'residuals' at 1 % per scheme (family-wise; each family at 1/3 %)")
    print(f"{'case':<22}{'seeds':>6}  {'check failed [95 % CI]':<26}{'asym':>6}{'clust':>7}{'trend':>7}"
          f"{'inform.':>9}{'suspects':>9}{'fit s':>7}{'check s':>8}")
    for c in cases:
        rs = [r for r in rows if r["case"] == c and "passed" in r]
        n = len(rs)
        failed = sum(not r["passed"] for r in rs)
        fam = [sum(r[f] == "fail" for r in rs) / max(n, 1) for f in ("asymmetry", "clustering", "trend")]
        print(f"{c:<22}{n:>6}  {share(failed, n):<26}{fam[0]:>6.1%}{fam[1]:>7.1%}{fam[2]:>7.1%}"
              f"{np.mean([r['n_informative'] for r in rs]):>9.0f}{np.mean([r['n_suspects'] for r in rs]):>9.1f}"
              f"{np.mean([r['fit_seconds'] for r in rs]):>7.2f}{np.mean([r['check_seconds'] for r in rs]):>8.3f}")
        if (u := sum(1 for r in rows if r["case"] == c and "passed" not in r)):
            print(f"{'':<22}  ({u} fits failed, left out)")

    print(f"\nMisread/lost suspects against the records altered ({MISREAD:.0%} misread, {LOST:.0%} lost), "
          "pooled over seeds; 'after': suspects of a flagged cluster relabelled misfit")
    print(f"{'case':<22}{'altered':>8}{'suspects':>9}{'recall':>8}{'precision':>10}{'misfit':>8}"
          f"{'recall':>8}{'precision':>10}   (per seed: altered, suspects; before | after)")
    for c in cases:
        rs = [r for r in rows if r["case"] == c and "passed" in r and r["n_altered"]]
        if not rs:
            continue
        alt, tp_b, tp_a = (sum(r[k] for r in rs) for k in ("n_altered", "tp_before", "tp_after"))
        s_b, s_a = sum(r["n_suspects"] for r in rs), sum(r["n_after"] for r in rs)
        print(f"{c:<22}{alt / len(rs):>8.1f}{s_b / len(rs):>9.1f}{tp_b / alt:>8.1%}{tp_b / max(s_b, 1):>10.1%}"
              f"{sum(r['n_misfit'] for r in rs) / len(rs):>8.1f}{tp_a / alt:>8.1%}{tp_a / max(s_a, 1):>10.1%}")

    walls = [c for c in cases if c.startswith("wall")]
    if walls:
        print("\nMarkers the wall kept undrawn (per seed, mean): how many the robust fit calls misread/lost, "
              "and how many of those the cluster rule calls misfit")
        print(f"{'case':<22}{'walled':>8}{'suspect':>9}{'misfit':>8}{'misfit share':>14}")
        for c in walls:
            rs = [r for r in rows if r["case"] == c and "passed" in r]
            ps, pm = sum(r["planted_suspect"] for r in rs), sum(r["planted_misfit"] for r in rs)
            print(f"{c:<22}{np.mean([r['n_planted'] for r in rs]):>8.1f}{ps / len(rs):>9.1f}{pm / len(rs):>8.1f}"
                  f"{pm / max(ps, 1):>14.1%}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--schemes", type=int, nargs="*", default=[0, 3, 4, 5], help="Table 1 rows for the clean case")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    t0 = time.perf_counter()
    rows = run(args.seeds, args.schemes, args.jobs)
    summarise(rows)
    print(f"\n{args.seeds} seeds, {len(rows)} fits in {time.perf_counter() - t0:.0f} s ({args.jobs} processes)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=1, default=float))


if __name__ == "__main__":
    main()
