"""Case ``fit``: the fits' accuracy against the simulation's truth, and the default fit's time.

``paper``, ``censored`` and ``robust`` across scatter sigma and marker row spacing, a few
seeds of three pooled repetitions each; errors are relative parameter errors against the
truth. Then the default fit's median time, clean and with lab errors, with z_L given
(target 150 ms) and estimated (target 2 s), and the held-out check's. ``--quick``: two
seeds for the default fit's time with z_L given, one for the rest, and one clean fit with
z_L estimated (each takes seconds: most of the case's time).
"""

from __future__ import annotations

import os
import time
import warnings

import numpy as np

from pipeline.bench.common import row

REF_TRUTH = "simulation truth (known parameters)"


def bench_fit(quick: bool) -> list[dict]:
    from pipeline.model.fits import fit_scheme
    from pipeline.model.synthetic import Layout, simulated_observations, table1_schemes

    spec = table1_schemes()[0]  # 55/40, z_L 2.5 dm given
    n_seeds = 1 if quick else 5
    spacings = ((15.0, 30), (30.0, 15))  # (row spacing mm, markers per side): the same 900 mm band
    rows = []
    for sigma in (0.05, 0.12, 0.25):
        for spacing, per_side in spacings:
            layout = Layout(row_spacing_mm=spacing, markers_per_side=per_side, sigma=sigma)
            obs = [simulated_observations(spec, layout, [3 * s + k + 1 for k in range(3)]) for s in range(n_seeds)]
            for method in ("paper", "censored", "robust"):
                seconds, err_a, err_a1, err_b1, statuses = [], [], [], [], []
                for o in obs:
                    t0 = time.perf_counter()
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore", RuntimeWarning)
                        res = fit_scheme(o, method, spec.params.z_l)
                    seconds.append(time.perf_counter() - t0)
                    statuses.append(res.status)
                    rel = {k: abs(res.estimate[k] / getattr(spec.params, k) - 1.0) for k in
                           ("alpha", "beta", "alpha1", "beta1", "f")}
                    err_a.append(max(rel["alpha"], rel["beta"], rel["f"]))
                    err_a1.append(rel["alpha1"])
                    err_b1.append(rel["beta1"])
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN when every fit failed
                    worst = [float(np.nanmax(e)) for e in (err_a, err_a1, err_b1)]
                rows.append(row("fit", method, None, obs[0].x.size, float(np.mean(seconds)), worst[0],
                                sigma=sigma, row_spacing_mm=spacing, seeds=n_seeds, repetitions=3,
                                max_rel_error_alpha1=worst[1], max_rel_error_beta1=worst[2],
                                statuses={s: statuses.count(s) for s in sorted(set(statuses))}))
    rows += bench_default_fit_time(spec, 2 if quick else n_seeds, estimated_fits=1 if quick else None)
    rows += bench_heldout_time(spec, n_seeds)
    return rows


def bench_heldout_time(spec, n_seeds: int) -> list[dict]:
    """Median wall time of one scheme's held-out check (three folds from the pooled default
    fit, z_L given), beside the pooled fit it starts from; coverage_90 of the PITs."""
    from pipeline.analysis.heldout import validate_scheme
    from pipeline.model.fits import DEFAULT_METHOD, fit_scheme
    from pipeline.model.synthetic import Layout, simulated_observations

    folds, fits, coverage = [], [], []
    for s in range(n_seeds):
        obs = simulated_observations(spec, Layout(), [200 + 3 * s + k for k in range(3)])
        t0 = time.perf_counter()
        pooled = fit_scheme(obs, DEFAULT_METHOD, spec.params.z_l)
        fits.append(time.perf_counter() - t0)
        check = validate_scheme(obs, pooled, [], lambda _: spec.params.z_l, f"bench-{s}")
        folds.append(check.seconds)
        coverage.append(check.checks[0].coverage_90)
    return [row("fit", "held-out folds (two_zone, z_L given)", None, obs.x.size, float(np.median(folds)), None,
                seconds_max=float(np.max(folds)), pooled_fit_seconds=float(np.median(fits)), seeds=n_seeds,
                coverage_90=[round(c, 4) for c in coverage], load_average=list(os.getloadavg()))]


TARGET_FIT_GIVEN_S = 0.150  # one scheme's default fit, median, z_L given


TARGET_FIT_ESTIMATED_S = 2.0  # the same with z_L estimated (the whole profile)


def bench_default_fit_time(spec, n_seeds: int, estimated_fits: int | None = None) -> list[dict]:
    """Median wall and CPU time of one scheme's default fit (sample layout, three
    repetitions), with z_L given and estimated, against the targets. Each seed is fitted
    clean and with lab errors; ``estimated_fits``: only the first so many fits with z_L
    estimated (None: all)."""
    from pipeline.model.fits import DEFAULT_METHOD, fit_scheme
    from pipeline.model.synthetic import Layout, contaminate_observations, simulated_observations

    rows = []
    for given, target in ((True, TARGET_FIT_GIVEN_S), (False, TARGET_FIT_ESTIMATED_S)):
        wall, cpu, statuses = [], [], []
        limit = None if given else estimated_fits
        for s in range(n_seeds):
            obs = simulated_observations(spec, Layout(), [100 + 3 * s + k for k in range(3)])
            for o in (obs, contaminate_observations(obs, 0.02, 0.05, seed=s)):  # clean and with lab errors
                if limit is not None and len(wall) >= limit:
                    break
                t0, c0 = time.perf_counter(), time.process_time()
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    res = fit_scheme(o, DEFAULT_METHOD, spec.params.z_l if given else None)
                wall.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
                statuses.append(res.status)
        label = "z_L given" if given else "z_L estimated"
        rows.append(row("fit", f"{DEFAULT_METHOD} ({label})", None, obs.x.size, float(np.median(wall)), None,
                        seconds_max=float(np.max(wall)), cpu_seconds=float(np.median(cpu)), seeds=n_seeds,
                        fits=len(wall),
                        statuses={k: statuses.count(k) for k in sorted(set(statuses))},
                        target=f"median <= {target:g} s ({label})", target_met=bool(np.median(wall) <= target),
                        load_average=list(os.getloadavg())))
    return rows
