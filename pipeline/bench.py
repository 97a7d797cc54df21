"""Benchmarks of the closed forms, the IEZ outline, the fits and the pipeline (issues 8, 17).

The cases below, and ``design`` and ``forecast`` further down; each prints a table, adds JSON rows ``{case, method, tolerance, n_points,
seconds, seconds_per_point, max_rel_error, reference, ...}`` and draws a PNG of time against
error (``scaling``: time against size) into ``out``. Every error figure names what it is
measured against in ``reference``:

- ``discharge``: ln Q0 in closed form (``log_discharge``) against the numerical route
  (``log_discharge_reference``: trace ODE and quadrature, solve_ivp at rtol 1e-12), the
  independent reference for the formula; and against the same closed forms in 50-digit
  mpmath, which measures floating-point error only. The numerical route's own convergence:
  rtol 1e-6 and 1e-9 against 1e-12, and 1e-12 against 1e-13. Errors are |d ln Q0| (the
  relative error of Q0) on points where Q0 is a finite double. Parameters from a box around
  Table 1 read in dm; markers up to 6 dm high and within 3 flow widths of the flow axis.
- ``outline``: the IEZ by direct solve (``iez_outline``) against bisection on the numerical
  route (on each level, x where the numerical ln Q0 equals that of the apex, ln Q_F, also
  numerical); contouring a sampled ln Q0 grid (contourpy) at several resolutions against
  the direct solve. Error = largest horizontal distance [dm], relative to the IEZ half-width.
- ``fit``: ``paper``, ``censored`` and ``robust`` across scatter sigma and marker row
  spacing, a few seeds of three pooled repetitions each; errors are relative parameter
  errors against the simulation's truth. Then the default fit's median time, clean and
  with lab errors, with z_L given (target 150 ms) and estimated (target 2 s).
- ``scaling``: simulate + ingest (temp SQLite) + analyse against tests and markers, and
  ln Q0 over n x n grids by the grid path (per-level factors, ``combine``) against a plain
  broadcast formula written here from the closed forms (values: largest |d ln Q0|; time);
  fitted log-log exponents; the grid throughput target and the BLAS build and threads in
  use (measured again without OPENBLAS_CORETYPE/L2_SIZE).
- ``pipeline``: ``drawlab run`` on the sample data in a fresh process, cold, unchanged
  (no-op) and with one changed test, against the temporary Prefect server (and a running
  one if PREFECT_API_URL is set); per row the wall time, the summed step seconds of the run
  (``compute_s``, from its run_step rows) and the rest (``overhead_s``). No error figure.
- ``scale`` (only on request, ``--case scale``): ``drawlab run`` on simulated archives of 30
  and 100 schemes, cold and after one changed test, with peak memory and the figures redrawn
  (``pipeline/bench_scale.py``); plot ``bench_scale.png`` of time and memory against schemes.

Targets: closed form >= 1000x faster per point than the numerical route, with |d ln Q0| <=
1e-10 against it; a grid at >= 50 M points/s on one core; a no-op ``drawlab run`` in at most
1 s and a fifth of a cold one. Speed figures depend on machine
load (the load average is printed). Run: ``python -m pipeline.bench [--quick] [--json P] [--out D]
[--case C] [--scale-sizes 30,100]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from pipeline.theory import (TwoZoneParams, iez_outline, level_coefficients, log_apex_discharge, log_discharge,
                             log_discharge_reference)
from pipeline.theory.discharge import combine

CASES = ("discharge", "outline", "fit", "scaling", "pipeline", "forecast")
TARGET_SPEEDUP = 1000.0
TARGET_REL_ERROR = 1e-10
TARGET_GRID_POINTS_PER_S = 50e6
RTOLS = (1e-6, 1e-9, 1e-12)
REFERENCE_RTOL = 1e-12  # the numerical route's tightest tolerance: the closed form's reference
CONVERGENCE_RTOL = 1e-13  # what the tightest tolerance itself is compared with


def numerical_reference(rtol: float) -> str:
    return f"numerical route (solve_ivp, rtol {rtol:g})"


# what every error figure is measured against (the rows' ``reference`` field)
REF_NUMERICAL = numerical_reference(REFERENCE_RTOL)
REF_50_DIGITS = "closed form at 50 digits (float error only)"
REF_BISECTION = "bisection on the numerical route"
REF_PLAIN = "plain broadcast formula"
REF_DIRECT = "direct solve (iez_outline)"
REF_TRUTH = "simulation truth (known parameters)"
LN_MAX, LN_TINY = math.log(np.finfo(float).max), math.log(np.finfo(float).tiny)
# a box around Table 1 read in dm (z_L ours, as in pipeline.simulate)
BOX = dict(alpha=(0.6, 1.5), beta=(0.6, 6.0), alpha1=(0.2, 0.5), beta1=(0.85, 1.05), f=(2.5, 3.7),
           z_l=(1.5, 2.6), dip_deg=(45.0, 55.0))


def best_of(fn, repeats: int) -> float:
    """Shortest wall time [s] of ``repeats`` calls of ``fn``."""
    best = math.inf
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def row(case, method, tolerance, n_points, seconds, max_rel_error, **extra) -> dict:
    """One JSON row; seconds [s], seconds_per_point [s]."""
    return dict(case=case, method=method, tolerance=tolerance, n_points=int(n_points), seconds=float(seconds),
                seconds_per_point=float(seconds) / max(int(n_points), 1),
                max_rel_error=None if max_rel_error is None or not np.isfinite(max_rel_error) else float(max_rel_error),
                **extra)


# --- discharge ----------------------------------------------------------------------


def box_params(rng: np.random.Generator, n: int) -> list[TwoZoneParams]:
    """``n`` parameter sets drawn uniformly from BOX (lengths in dm)."""
    return [TwoZoneParams(**{k: float(rng.uniform(*v)) for k, v in BOX.items()}) for _ in range(n)]


def marker_points(p: TwoZoneParams, rng: np.random.Generator, n: int, widths: float = 3.0, z_max: float = 6.0):
    """(x, z) [dm]: levels in (0.05, z_max], offsets within ``widths`` flow widths of the axis."""
    z = rng.uniform(0.05, z_max, n)
    in_b = z > p.z_l
    width = np.sqrt(np.where(in_b, p.beta1 * z**p.alpha1, p.beta * z**p.alpha))
    x = np.where(in_b, (z - p.z_l) * p.cot_dip, 0.0) + rng.uniform(-widths, widths, n) * width
    return x, z


def ln_q0_mp(x0: float, z0: float, p: TwoZoneParams, digits: int = 50) -> float:
    """The closed forms of ln Q0 [ln dm**2] (``pipeline.theory.discharge``) evaluated verbatim in ``digits`` digits."""
    import mpmath as mp

    with mp.workdps(digits):
        x0, z0 = mp.mpf(x0), mp.mpf(z0)
        a, b, a1, b1, f, zl = (mp.mpf(v) for v in (p.alpha, p.beta, p.alpha1, p.beta1, p.f, p.z_l))
        cot = mp.mpf(0) if p.dip_deg == 90.0 else 1 / mp.tan(mp.radians(mp.mpf(p.dip_deg)))

        def q_a(x, z):
            return 2 / (a + 2) * mp.sqrt(mp.pi * b) * z ** (a / 2 + 1) * mp.exp(x**2 / (b * z**a))

        if z0 <= zl:
            return float(mp.log(q_a(x0, z0)))
        s0 = x0 - (z0 - zl) * cot
        q_b = (f * mp.sqrt(mp.pi * b1) * 2 / (a1 + 2) * (z0 ** (a1 / 2 + 1) - zl ** (a1 / 2 + 1))
               * mp.exp(s0**2 / (b1 * z0**a1)))
        return float(mp.log(q_a(s0 * (zl / z0) ** (a1 / 2), zl) + q_b))


def _finite_q0(ln_q: np.ndarray) -> np.ndarray:
    return (ln_q < LN_MAX) & (ln_q > LN_TINY)


def _reference_values(pts, rtol: float) -> tuple[list[float], float]:
    """ln Q0 by the numerical route at ``rtol`` for each (x, z, p), and the seconds it took."""
    t0 = time.perf_counter()
    with warnings.catch_warnings():  # the ODE's rejected trial steps may overflow exp(): retried
        warnings.simplefilter("ignore", RuntimeWarning)
        got = [log_discharge_reference(x, z, p, rtol=rtol) for x, z, p in pts]
    return got, time.perf_counter() - t0


def _max_diff(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a, float) - np.asarray(b, float))))


def bench_discharge(quick: bool) -> list[dict]:
    """The closed form against the numerical route (independent) and against itself at 50
    digits (float error only); the numerical route's convergence against its tightest rtol."""
    rng = np.random.default_rng(8)
    n_sets, n_per_set, repeats = (2, 100_000, 5) if quick else (8, 1_000_000, 15)
    n_mp, n_ref = (200, 10) if quick else (2000, 30)
    sets = box_params(rng, n_sets)
    seconds, n_total = 0.0, 0
    for p in sets:
        x, z = marker_points(p, rng, n_per_set)
        seconds += best_of(lambda: log_discharge(x, z, p), repeats)
        n_total += x.size
    # points where Q0 is a finite double (the 50-digit value decides)
    float_errs, ref_pts = [], []
    for i in range(n_mp):
        p = sets[i % n_sets]
        x, z = (float(v[0]) for v in marker_points(p, rng, 1))
        want = ln_q0_mp(x, z, p)
        if not _finite_q0(np.array(want)):
            continue
        float_errs.append(abs(float(log_discharge(x, z, p)) - want))
        if len(ref_pts) < n_ref:
            ref_pts.append((x, z, p))
    by_rtol = {rtol: _reference_values(ref_pts, rtol) for rtol in (*RTOLS, CONVERGENCE_RTOL)}
    truth = by_rtol[REFERENCE_RTOL][0]
    closed = [float(log_discharge(x, z, p)) for x, z, p in ref_pts]
    unit = dict(error_unit="|d ln Q0|", repeats=repeats)
    cf = row("discharge", "closed_form", None, n_total, seconds, _max_diff(closed, truth),
             n_error_points=len(ref_pts), reference=REF_NUMERICAL, label="closed form vs the numerical route", **unit)
    cf_float = row("discharge", "closed_form_float64", None, n_total, seconds, max(float_errs),
                   n_error_points=len(float_errs), reference=REF_50_DIGITS,
                   label="closed form, float64 vs 50 digits", **unit)
    rows = [cf, cf_float]
    for rtol in RTOLS:
        got, sec = by_rtol[rtol]
        # convergence: each rtol against the tightest one, the tightest against a tighter run
        against = CONVERGENCE_RTOL if rtol == REFERENCE_RTOL else REFERENCE_RTOL
        r = row("discharge", "reference", rtol, len(ref_pts), sec, _max_diff(got, by_rtol[against][0]),
                n_error_points=len(ref_pts), reference=numerical_reference(against), error_unit="|d ln Q0|")
        r["speedup_closed_form"] = r["seconds_per_point"] / cf["seconds_per_point"]
        rows.append(r)
    slowest_ok = min(r["speedup_closed_form"] for r in rows[2:])
    cf["target"] = (f">= {TARGET_SPEEDUP:g}x faster than the reference at every rtol, |d ln Q0| <= "
                    f"{TARGET_REL_ERROR:g} against the {REF_NUMERICAL} and the {REF_50_DIGITS}")
    cf["target_met"] = bool(slowest_ok >= TARGET_SPEEDUP and cf["max_rel_error"] <= TARGET_REL_ERROR
                            and cf_float["max_rel_error"] <= TARGET_REL_ERROR)
    cf["speedup_min"] = slowest_ok
    cf["max_float_error"] = cf_float["max_rel_error"]
    return rows


# --- outline -------------------------------------------------------------------------


def contour_crossings(lines: list[np.ndarray], levels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Leftmost and rightmost x where the polylines cross each level z (NaN: no crossing)."""
    left = np.full(levels.size, np.nan)
    right = np.full(levels.size, np.nan)
    for line in lines:
        if len(line) < 2:
            continue
        x0, z0, x1, z1 = line[:-1, 0], line[:-1, 1], line[1:, 0], line[1:, 1]
        lo, hi = np.minimum(z0, z1)[:, None], np.maximum(z0, z1)[:, None]
        hit = (lo <= levels) & (levels < hi)  # segments x levels
        seg, lev = np.nonzero(hit)
        t = (levels[lev] - z0[seg]) / (z1[seg] - z0[seg])
        xc = x0[seg] + t * (x1[seg] - x0[seg])
        np.fmin.at(left, lev, xc)
        np.fmax.at(right, lev, xc)
    return left, right


def bisect_boundary(x_guess: float, z: float, ln_qf: float, side: int, p: TwoZoneParams, scale: float,
                    rel_start: float = 1e-7, rel_stop: float = 1e-8, rtol: float = REFERENCE_RTOL) -> float:
    """x [L] where the numerical route's ln Q0 equals ``ln_qf`` on level ``z``, on ``side`` (+1
    right, -1 left) of the flow axis.

    The bracket starts at ``x_guess`` +- ``rel_start * scale`` and grows until the numerical
    route changes sign across it (so a wrong guess costs evaluations, not accuracy); it is
    halved until ``rel_stop * scale`` wide, and the crossing interpolated linearly inside.
    """
    axis = float(max(0.0, (z - p.z_l) * p.cot_dip))

    def excess(x: float) -> float:
        return log_discharge_reference(x, z, p, rtol=rtol) - ln_qf

    def clip(x: float) -> float:  # stay on this side of the axis, where ln Q0 is monotone in x
        return max(x, axis) if side > 0 else min(x, axis)

    half_width = rel_start * scale
    for _ in range(40):
        lo, hi = clip(x_guess - half_width), clip(x_guess + half_width)
        f_lo, f_hi = excess(lo), excess(hi)
        if (f_lo <= 0.0) != (f_hi <= 0.0):
            break
        half_width *= 16.0
    else:
        raise RuntimeError(f"no crossing of ln Q_F near x = {x_guess} on level z = {z}")
    while hi - lo > rel_stop * scale:
        mid = 0.5 * (lo + hi)
        f_mid = excess(mid)
        if (f_mid <= 0.0) == (f_lo <= 0.0):
            lo, f_lo = mid, f_mid
        else:
            hi, f_hi = mid, f_mid
    return lo + (hi - lo) * f_lo / (f_lo - f_hi)


def outline_reference(height: float, z: np.ndarray, p: TwoZoneParams, left: np.ndarray, right: np.ndarray,
                      scale: float) -> tuple[np.ndarray, np.ndarray, float]:
    """IEZ boundary by bisection on the numerical route at levels ``z`` [L]: (left, right, ln Q_F).

    Q_F too comes from the numerical route (at the apex). ``left``/``right`` only seed the brackets.
    """
    apex_x = float(max(0.0, (height - p.z_l) * p.cot_dip))
    with warnings.catch_warnings():  # the ODE's rejected trial steps may overflow exp(): retried
        warnings.simplefilter("ignore", RuntimeWarning)
        ln_qf = log_discharge_reference(apex_x, height, p, rtol=REFERENCE_RTOL)
        ref_left = np.array([bisect_boundary(float(x), float(zz), ln_qf, -1, p, scale) for x, zz in zip(left, z)])
        ref_right = np.array([bisect_boundary(float(x), float(zz), ln_qf, +1, p, scale) for x, zz in zip(right, z)])
    return ref_left, ref_right, ln_qf


def bench_outline(quick: bool) -> list[dict]:
    import contourpy

    from pipeline.simulate import table1_schemes

    schemes = [table1_schemes()[0], table1_schemes()[5]]  # 55/40 and 45/40, dm
    resolutions = (50, 100, 200) if quick else (50, 100, 200, 400, 800, 1600)
    n_levels, repeats = (200, 3) if quick else (1000, 7)
    checked = (0.8,) if quick else (0.25, 0.6, 0.9)  # levels bisected, as shares of the height
    rows = []
    for spec in schemes:
        p = spec.params
        for height in (2.0, 5.5):  # dm: apex in zone A, in zone B
            z = np.linspace(0.02 * height, 0.95 * height, n_levels)
            sec = best_of(lambda: iez_outline(height, z, p), repeats)
            left, right = iez_outline(height, z, p)
            half = 0.5 * float(np.max(right - left))
            label = dict(scheme=spec.scheme_code(), height_dm=height)
            z_check = np.asarray(checked) * height
            got_left, got_right = iez_outline(height, z_check, p)
            t0 = time.perf_counter()
            ref_left, ref_right, ln_qf_ref = outline_reference(height, z_check, p, got_left, got_right, half)
            ref_sec = time.perf_counter() - t0
            err = _max_diff(np.r_[got_left, got_right], np.r_[ref_left, ref_right])
            rows.append(row("outline", "direct", None, n_levels, sec, err / half, levels=n_levels,
                            max_abs_error_dm=err, n_error_points=2 * z_check.size, reference=REF_BISECTION,
                            reference_rtol=REFERENCE_RTOL, **label))
            rows.append(row("outline", "bisection", 1e-8, 2 * z_check.size, ref_sec, None, levels=z_check.size,
                            ln_qf_difference=abs(ln_qf_ref - float(log_apex_discharge(height, p))), **label))
            margin = 0.1 * float(right.max() - left.min())
            ln_qf = float(log_apex_discharge(height, p))
            for n in resolutions:
                xg = np.linspace(left.min() - margin, right.max() + margin, n)
                zg = np.linspace(0.01 * height, 1.02 * height, n)

                def contour():
                    grid = combine(level_coefficients(zg[:, None], p), xg)
                    return contourpy.contour_generator(xg, zg, grid, line_type="Separate").lines(ln_qf)

                sec = best_of(contour, repeats)
                cl, cr = contour_crossings(contour(), z)
                err = float(np.nanmax(np.abs(np.r_[cl - left, cr - right])))
                rows.append(row("outline", "contour", float(xg[1] - xg[0]), n * n, sec, err / half, levels=n,
                                max_abs_error_dm=err, missing_levels=int(np.isnan(cl).sum() + np.isnan(cr).sum()),
                                n_error_points=2 * n_levels, reference=REF_DIRECT, **label))
    return rows


# --- fit -----------------------------------------------------------------------------


def bench_fit(quick: bool) -> list[dict]:
    from pipeline.fits import fit_scheme
    from pipeline.simulate import Layout, simulated_observations, table1_schemes

    spec = table1_schemes()[0]  # 55/40, z_L 2.5 dm given
    n_seeds = 2 if quick else 5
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
    rows += bench_default_fit_time(spec, n_seeds)
    rows += bench_heldout_time(spec, n_seeds)
    return rows


def bench_heldout_time(spec, n_seeds: int) -> list[dict]:
    """Median wall time of one scheme's held-out check (three folds from the pooled default
    fit, z_L given), beside the pooled fit it starts from; coverage_90 of the PITs."""
    from pipeline.fits import DEFAULT_METHOD, fit_scheme
    from pipeline.simulate import Layout, simulated_observations
    from pipeline.validation import validate_scheme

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


def bench_default_fit_time(spec, n_seeds: int) -> list[dict]:
    """Median wall and CPU time of one scheme's default fit (sample layout, three
    repetitions), with z_L given and estimated, against the targets."""
    from pipeline.fits import DEFAULT_METHOD, fit_scheme
    from pipeline.simulate import Layout, contaminate_observations, simulated_observations

    rows = []
    for given, target in ((True, TARGET_FIT_GIVEN_S), (False, TARGET_FIT_ESTIMATED_S)):
        wall, cpu, statuses = [], [], []
        for s in range(n_seeds):
            obs = simulated_observations(spec, Layout(), [100 + 3 * s + k for k in range(3)])
            for o in (obs, contaminate_observations(obs, 0.02, 0.05, seed=s)):  # clean and with lab errors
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
                        statuses={k: statuses.count(k) for k in sorted(set(statuses))},
                        target=f"median <= {target:g} s ({label})", target_met=bool(np.median(wall) <= target),
                        load_average=list(os.getloadavg())))
    return rows


# --- scaling and grid throughput ----------------------------------------------------------


def plain_broadcast_log_discharge(x, z, p: TwoZoneParams) -> np.ndarray:
    """ln Q0 [ln L**2] on levels ``z`` (rows) x offsets ``x`` (columns) [L], written out from the
    closed forms in ``pipeline.theory.discharge``'s docstring with plain numpy broadcasting.

    Independent of ``level_coefficients``/``combine`` (no shared code, z0**p1 - z_l**p1 taken
    directly): the grid path's check for values and its baseline for time.
    zone A: Q0 = 2/(alpha+2) sqrt(pi beta) z**(alpha/2+1) exp(x**2 / (beta z**alpha));
    zone B: Q0 = Q_A(x_L, z_l) + f sqrt(pi beta1) 2/(alpha1+2) (z**p1 - z_l**p1) exp(s**2 / (beta1 z**alpha1)),
    s = x - (z - z_l) cot(dip), x_L**2 = s**2 (z_l/z)**alpha1, p1 = alpha1/2 + 1.
    """
    x = np.asarray(x, dtype=float).reshape(1, -1)
    z = np.asarray(z, dtype=float).reshape(-1, 1)
    out = np.empty((z.shape[0], x.shape[1]))
    in_b = z[:, 0] > p.z_l
    c_a = math.log(2.0 / (p.alpha + 2.0) * math.sqrt(math.pi * p.beta))
    za = z[~in_b]
    out[~in_b] = c_a + (p.alpha / 2 + 1) * np.log(za) + x**2 / (p.beta * za**p.alpha)
    if in_b.any():
        zb, p1 = z[in_b], p.alpha1 / 2 + 1
        s2 = (x - (zb - p.z_l) * p.cot_dip) ** 2
        ln_q_l = c_a + (p.alpha / 2 + 1) * math.log(p.z_l) + s2 * (p.z_l / zb) ** p.alpha1 / (p.beta * p.z_l**p.alpha)
        c_b = math.log(p.f * math.sqrt(math.pi * p.beta1) * 2.0 / (p.alpha1 + 2.0))
        ln_q_b = c_b + np.log(zb**p1 - p.z_l**p1) + s2 / (p.beta1 * zb**p.alpha1)
        out[in_b] = np.logaddexp(ln_q_l, ln_q_b)
    return out


def grid_path_log_discharge(x, z, p: TwoZoneParams) -> np.ndarray:
    """ln Q0 on the grid as the pipeline computes it: per-level factors, ``combine``'s grid path."""
    return combine(level_coefficients(np.reshape(z, (-1, 1)), p), x)


def grid_difference(grid: np.ndarray, plain: np.ndarray) -> tuple[float, int]:
    """Largest |d ln Q0| between two grids over cells where Q0 is a finite double, and their count."""
    finite = _finite_q0(plain)
    return float(np.max(np.abs(grid - plain)[finite])), int(finite.sum())


def grid_axes(n: int, p: TwoZoneParams):
    """An n x n scene [dm]: x over the Table 1 marker band, z in (0, 6]."""
    return np.linspace(-4.5, 8.4, n), np.linspace(6.0 / n, 6.0, n)


def grid_throughput(n: int = 1000, repeats: int = 7) -> dict:
    """Points per second of ln Q0 over an n x n grid, one core: the grid path and the plain
    broadcast formula, and the largest |d ln Q0| between them."""
    from pipeline.simulate import table1_schemes

    p = table1_schemes()[0].params
    x, z = grid_axes(n, p)
    lc = lambda: level_coefficients(z[:, None], p)  # noqa: E731
    c = lc()
    result = dict(n_points=n * n, zone_b_share=float(c.in_zone_b.mean()), blas=blas_info())
    result["grid_path"] = n * n / best_of(lambda: grid_path_log_discharge(x, z, p), repeats)
    result["plain_broadcast"] = n * n / best_of(lambda: plain_broadcast_log_discharge(x, z, p), repeats)
    plain = plain_broadcast_log_discharge(x, z, p)
    result["max_abs_diff"], result["n_compared"] = grid_difference(grid_path_log_discharge(x, z, p), plain)
    try:  # the grid module's own route, for comparison (optional)
        from pipeline.grids import grid_log_discharge
    except ImportError:
        pass
    else:
        result["grids.grid_log_discharge"] = n * n / best_of(lambda: grid_log_discharge(level_coefficients(z, p), x),
                                                             repeats)
        result["grids_max_abs_diff"] = grid_difference(grid_log_discharge(level_coefficients(z, p), x), plain)[0]
    # where combine's time goes, per cell [ns]
    s2 = np.square(x - c.u)
    t1, t2 = c.a1 + c.k1 * s2, c.a2 + c.k2 * s2
    out = np.logaddexp(t1, t2)
    steps = {"level_coefficients": lc, "square(x - u)": lambda: np.square(x - c.u),
             "a1 + k1 s2": lambda: c.a1 + c.k1 * s2, "a2 + k2 s2": lambda: c.a2 + c.k2 * s2,
             "logaddexp": lambda: np.logaddexp(t1, t2), "isnan + any": lambda: np.isnan(out).any()}
    result["ns_per_cell"] = {k: 1e9 * best_of(f, repeats) / (n * n) for k, f in steps.items()}
    vec = np.maximum(t1, t2) + np.log1p(np.exp(-np.abs(t1 - t2)))  # SIMD exp/log1p: not bit-identical
    result["vector_exp_max_ulp"] = int(np.max(np.abs(vec.view(np.int64) - out.view(np.int64))))
    return result


def blas_info() -> dict:
    """BLAS library, core kernel and threads in use (threadpoolctl, else OpenBLAS via ctypes)."""
    info = {k: os.environ.get(k) for k in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "OPENBLAS_NUM_THREADS",
                                            "OMP_NUM_THREADS")}
    try:
        from threadpoolctl import threadpool_info

        info["libraries"] = [{k: d.get(k) for k in ("internal_api", "version", "architecture", "num_threads")}
                             for d in threadpool_info()]
        return info
    except ImportError:
        pass
    import ctypes

    import numpy.linalg  # noqa: F401  (loads numpy's BLAS)

    with open("/proc/self/maps") as fh:
        paths = sorted(set(re.findall(r"(/\S*openblas\S*\.so\S*)", fh.read())))
    info["libraries"] = []
    for path in paths:
        lib = ctypes.CDLL(path)
        names = (f"{pre}_get_corename{suf}" for pre in ("scipy_openblas", "openblas") for suf in ("64_", "", "_64"))
        for name in names:
            if hasattr(lib, name):
                core = getattr(lib, name)
                core.restype = ctypes.c_char_p
                threads = getattr(lib, name.replace("corename", "num_threads"))
                info["libraries"].append(dict(path=Path(path).name, architecture=core().decode(),
                                              num_threads=int(threads())))
                break
    return info


def _pipeline_time(n_tests: int, layout) -> dict:
    """Seconds to simulate, ingest (temp SQLite) and analyse ``n_tests`` tests."""
    from pipeline.analysis import analyse_database
    from pipeline.db import make_engine, upgrade_to_head
    from pipeline.ingest import ingest_paths
    from pipeline.simulate import simulate_batch, table1_schemes

    schemes = [s for s in table1_schemes() if s.record_z_demarcation]  # z_L given: no profile search
    chosen = schemes[:min(n_tests, len(schemes))]
    reps = max(1, n_tests // len(chosen))
    quiet = lambda _m: None  # noqa: E731
    with tempfile.TemporaryDirectory(prefix="drawlab-bench-") as tmp:
        t0 = time.perf_counter()
        simulate_batch(Path(tmp) / "batch", chosen, repetitions=reps, seed=8, layout=layout)
        t1 = time.perf_counter()
        engine = make_engine(f"sqlite:///{Path(tmp) / 'bench.db'}")
        upgrade_to_head(engine)
        t2 = time.perf_counter()
        ingest_paths(engine, [Path(tmp) / "batch"], echo=quiet, echo_err=quiet)
        t3 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            outcomes = analyse_database(engine, echo=quiet)
        t4 = time.perf_counter()
        engine.dispose()
    return dict(tests=len(chosen) * reps, total_s=(t1 - t0) + (t4 - t2), simulate_s=t1 - t0, ingest_s=t3 - t2,
                analyse_s=t4 - t3, migrate_s_excluded=t2 - t1,
                scheme_status=sorted({o.status for o in outcomes}))


def loglog_exponent(sizes, seconds) -> float:
    return float(np.polyfit(np.log(sizes), np.log(seconds), 1)[0])


def grid_rows(sizes, repeats: int = 7) -> list[dict]:
    """ln Q0 over n x n grids (Table 1's 55/40 in dm): the grid path timed against the plain
    broadcast formula, and the largest |d ln Q0| between them."""
    from pipeline.simulate import table1_schemes

    p = table1_schemes()[0].params
    rows = []
    for n in sizes:
        x, z = grid_axes(n, p)
        reps = min(3, repeats) if n > 1000 else repeats
        sec = best_of(lambda: grid_path_log_discharge(x, z, p), reps)
        plain_sec = best_of(lambda: plain_broadcast_log_discharge(x, z, p), reps)
        diff, compared = grid_difference(grid_path_log_discharge(x, z, p), plain_broadcast_log_discharge(x, z, p))
        rows.append(row("scaling", "grid_cells", None, n * n, sec, diff, points_per_s=n * n / sec,
                        points_per_s_plain=n * n / plain_sec, speedup_over_plain=plain_sec / sec,
                        n_error_points=compared, error_unit="|d ln Q0|", reference=REF_PLAIN))
    return rows


def bench_scaling(quick: bool) -> list[dict]:
    from pipeline.simulate import Layout

    rows = []
    for n_tests in ((1, 10) if quick else (1, 10, 100)):
        r = _pipeline_time(n_tests, Layout())
        rows.append(row("scaling", "tests", None, r["tests"], r["total_s"], None, **r))
    for per_side in (4, 41, 416):  # 108, 996, 9996 markers of one test, on the same 900 mm band
        layout = Layout(markers_per_side=per_side, row_spacing_mm=15.0 * 30 / per_side)
        r = _pipeline_time(1, layout)
        n_markers = layout.n_levels * (2 * per_side + 1)
        rows.append(row("scaling", "markers", None, n_markers, r["total_s"], None, **r))
    rows.extend(grid_rows((100, 316, 1000) if quick else (100, 316, 1000, 3162)))
    for method in ("tests", "markers", "grid_cells"):
        mine = [r for r in rows if r["method"] == method]
        slope = loglog_exponent([r["n_points"] for r in mine], [r["seconds"] for r in mine])
        for r in mine:
            r["loglog_exponent"] = slope
    probe = grid_throughput(1000, 5 if quick else 9)
    unset = _probe_without_openblas_env()
    rows.append(row("scaling", "grid_throughput", None, probe["n_points"], probe["n_points"] / probe["grid_path"],
                    probe["max_abs_diff"], n_error_points=probe["n_compared"], error_unit="|d ln Q0|",
                    reference=REF_PLAIN, target=f">= {TARGET_GRID_POINTS_PER_S / 1e6:g} M points/s",
                    target_met=bool(probe["grid_path"] >= TARGET_GRID_POINTS_PER_S),
                    load_average=os.getloadavg(), probe=probe, probe_without_openblas_env=unset))
    return rows


def _probe_without_openblas_env() -> dict:
    """``grid_throughput`` in a subprocess under ``env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE``."""
    cmd = ["env", "-u", "OPENBLAS_CORETYPE", "-u", "OPENBLAS_L2_SIZE", sys.executable, "-m", "pipeline.bench",
           "--grid-probe"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    if done.returncode != 0:
        return dict(error=done.stderr.strip().splitlines()[-1:] or ["no output"])
    return json.loads(done.stdout.strip().splitlines()[-1])


# --- output ----------------------------------------------------------------------------


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def print_table(title: str, rows: list[dict], columns: list[str]) -> None:
    if any(r.get("reference") for r in rows) and "reference" not in columns:
        columns = [*columns, "reference"]  # what each error figure is measured against
    cells = [[_fmt(r.get(c)) for c in columns] for r in rows]
    widths = [max(len(c), *(len(line[i]) for line in cells)) for i, c in enumerate(columns)]
    print(f"\n== {title}")
    print("  ".join(c.rjust(w) for c, w in zip(columns, widths)))
    for line in cells:
        print("  ".join(v.rjust(w) for v, w in zip(line, widths)))


COLUMNS = {
    "discharge": ["method", "tolerance", "n_points", "seconds", "seconds_per_point", "max_rel_error",
                  "n_error_points", "speedup_closed_form"],
    "outline": ["scheme", "height_dm", "method", "tolerance", "levels", "n_points", "seconds", "max_abs_error_dm",
                "max_rel_error", "n_error_points", "missing_levels"],
    "fit": ["method", "sigma", "row_spacing_mm", "n_points", "seeds", "seconds", "max_rel_error",
            "max_rel_error_alpha1", "max_rel_error_beta1", "statuses"],
    "pipeline": ["method", "server", "n_points", "seconds", "overhead_s", "compute_s", "steps_ran", "exit_code"],
    "forecast": ["method", "tolerance", "n_points", "samples", "seconds", "max_rel_error", "error_recovery",
                 "error_dilution", "reference"],
    "scaling": ["method", "n_points", "seconds", "seconds_per_point", "loglog_exponent", "analyse_s",
                "points_per_s", "points_per_s_plain", "max_rel_error"],
}
# rows whose error figure is an accuracy check: the run fails (exit 1) above these limits
ACCURACY_LIMITS = {key: TARGET_REL_ERROR for key in (("discharge", "closed_form"), ("discharge", "closed_form_float64"),
                                                     ("outline", "direct"), ("scaling", "grid_cells"),
                                                     ("scaling", "grid_throughput"))}
# forecast (issue 14): |dR|, |dD| <= 0.005 against a 0.5 mm cell count; dilution entry within 0.5 %
ACCURACY_LIMITS.update({("forecast", "fitted curve"): 0.005, ("forecast", "sampled curves' quadrature"): 0.005,
                        ("forecast", "dilution entry"): 0.005})
# the reference of cases whose rows do not name one themselves
DEFAULT_REFERENCE = {"fit": REF_TRUTH}


Y_OF = {"discharge": "seconds_per_point", "outline": "seconds", "fit": "seconds", "forecast": "seconds"}
X_LABEL = {"discharge": "max |d ln Q0| (relative error of Q0) against the legend's reference",
           "outline": "max horizontal error / IEZ half-width, against the legend's reference",
           "fit": "max relative error of alpha, beta, f", "scaling": "size (tests, markers, grid cells)",
           "pipeline": "(no error figure: wall time, overhead and compute per row in the table)",
           "forecast": "max |dR|, |dD| (absolute) or relative dilution-entry error, against the legend's reference"}


def plot_case(case: str, rows: list[dict], out: Path) -> Path:
    """PNG of time against error (scaling: time against size), log-log; the legend names each reference."""
    if case == "scale":
        from pipeline.bench_scale import plot_scale

        return plot_scale(rows, out)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 4.8))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    shown = [r for r in rows if r["method"] != "grid_throughput"
             and (case == "scaling" or r.get("max_rel_error"))]
    groups = sorted({(r["method"], r.get("reference") if case != "scaling" else None) for r in shown},
                    key=lambda g: (g[0], g[1] or ""))
    for method, reference in groups:
        mine = [r for r in shown if r["method"] == method and (case == "scaling" or r.get("reference") == reference)]
        if case == "scaling":
            xs, ys = [r["n_points"] for r in mine], [r["seconds"] for r in mine]
        else:
            xs, ys = [r["max_rel_error"] for r in mine], [r[Y_OF[case]] for r in mine]
        label = method if reference is None else f"{method} vs {reference}"
        ax.loglog(xs, ys, "o-" if case == "scaling" else "o", label=label)
        if case == "fit":
            for r, xv, yv in zip(mine, xs, ys):
                ax.annotate(f"{r['sigma']:g}/{r['row_spacing_mm']:g}", (xv, yv), fontsize=6)
    ax.set_xlabel(X_LABEL[case])
    ax.set_ylabel({"seconds_per_point": "seconds per point", "seconds": "seconds"}[Y_OF.get(case, "seconds")]
                  + (" (per fit; labels sigma/row spacing mm)" if case == "fit" else ""))
    ax.set_title(f"drawlab bench: {case}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    path = out / f"bench_{case}.png"
    fig.savefig(path, dpi=110)
    return path


def check_accuracy(rows: list[dict]) -> bool:
    """Print every accuracy check that fails (ACCURACY_LIMITS); False when one does."""
    ok = True
    for r in rows:
        limit = ACCURACY_LIMITS.get((r["case"], r["method"]))
        if limit is None:
            continue
        err = r["max_rel_error"]
        if err is None or not err <= limit:
            ok = False
            print(f"accuracy FAILED: {r['case']} {r['method']}: error {err} > {limit:g} against the {r['reference']}")
    return ok


def report_targets(rows: list[dict]) -> bool:
    """Print each target with its figures and references; False when an accuracy check fails."""
    ok = check_accuracy(rows)
    if any(r["case"] == "scale" for r in rows):
        from pipeline.bench_scale import print_targets

        print_targets([r for r in rows if r["case"] == "scale"])
    for r in rows:
        if "target" not in r:
            continue
        verdict = "MET" if r["target_met"] else "MISSED"
        if r["case"] == "fit":  # a speed target: reported, not enforced
            print(f"target {verdict}: {r['method']} fit {r['target']}: median {1000 * r['seconds']:.0f} ms "
                  f"(CPU {1000 * r['cpu_seconds']:.0f} ms, max {1000 * r['seconds_max']:.0f} ms), "
                  f"load average {r['load_average'][0]:.2f}")
        elif r["case"] == "forecast":
            from pipeline.bench_forecast import print_target
            print_target(r)
        elif r["case"] == "discharge":
            print(f"target {verdict}: closed form {r['target']}: min speedup {r['speedup_min']:.0f}x; max |d ln Q0| "
                  f"{r['max_rel_error']:.2e} against the {r['reference']} ({r['n_error_points']} points), "
                  f"{r['max_float_error']:.2e} against the {REF_50_DIGITS}, i.e. closed form, float64 vs 50 digits")
        else:
            pr, un = r["probe"], r["probe_without_openblas_env"]
            print(f"target {verdict}: grid {r['target']}: grid path (combine, blocked) {pr['grid_path'] / 1e6:.1f} "
                  f"M/s, "
                  f"{REF_PLAIN} {pr['plain_broadcast'] / 1e6:.1f} M/s; max |d ln Q0| {pr['max_abs_diff']:.2e} "
                  f"against the {REF_PLAIN} ({pr['n_compared']} cells with a finite Q0); "
                  f"load average {r['load_average'][0]:.2f}")
            if "grids.grid_log_discharge" in pr:
                print(f"  pipeline.grids.grid_log_discharge: {pr['grids.grid_log_discharge'] / 1e6:.1f} M/s, "
                      f"max |d ln Q0| {pr['grids_max_abs_diff']:.2e} against the {REF_PLAIN}")
            print("  ns per cell: " + ", ".join(f"{k} {v:.2f}" for k, v in pr["ns_per_cell"].items())
                  + f"; zone B share {pr['zone_b_share']:.2f}; SIMD-exp logaddexp would differ by up to "
                  f"{pr['vector_exp_max_ulp']} ulp")
            print(f"  BLAS: {json.dumps(pr['blas'])}")
            if "grid_path" in un:
                print(f"  without OPENBLAS_CORETYPE/L2_SIZE: grid path {un['grid_path'] / 1e6:.1f} M/s, plain "
                      f"{un['plain_broadcast'] / 1e6:.1f} M/s; BLAS {json.dumps(un['blas'])}")
            else:
                print(f"  without OPENBLAS_CORETYPE/L2_SIZE: probe failed: {un}")
    return ok



PIPELINE_NOOP_TARGET_S = 1.0  # an unchanged re-run (issue 13): at most this, and a fifth of a cold run
PIPELINE_WARM_OVERHEAD_TARGET_S = 2.0  # one changed test against a warm server: its compute plus this


def _drawlab_run(work: Path, env: dict) -> dict:
    """One ``drawlab run`` on ``work``'s batch in a fresh process: wall time, the run's summed
    step seconds (compute) and the rest (orchestration overhead), from its run_step rows."""
    import sqlite3

    command = [str(Path(sys.executable).with_name("drawlab")), "run", "--db", f"sqlite:///{work / 'bench.db'}",
               "--data", str(work / "batch"), "--out", str(work / "out"), "--replace"]
    t0 = time.perf_counter()
    proc = subprocess.run(command, capture_output=True, text=True, env=env, cwd=work)
    wall = time.perf_counter() - t0
    with sqlite3.connect(work / "bench.db") as db:
        run_id, = db.execute("SELECT MAX(run_id) FROM pipeline_run").fetchone()
        compute, ran = db.execute("SELECT COALESCE(SUM(seconds), 0), SUM(status = 'ran') FROM run_step "
                                  "WHERE run_id = ?", (run_id,)).fetchone()
    return dict(seconds=wall, compute_s=compute, overhead_s=wall - compute, steps_ran=int(ran or 0),
                exit_code=proc.returncode, prefect_started="prefect: not started" not in proc.stdout)


def bench_pipeline(quick: bool) -> list[dict]:
    """``drawlab run`` on the sample data: cold, unchanged re-run, one changed test; against
    the temporary server, and against the running one PREFECT_API_URL names if set."""
    import shutil

    sample = Path(__file__).resolve().parents[1] / "sample_data"
    rows = []
    for server, env in _pipeline_servers():
        with tempfile.TemporaryDirectory(prefix="drawlab-bench-pipeline-") as tmp:
            work = Path(tmp)
            shutil.copytree(sample, work / "batch")
            n_tests = sum(1 for p in (work / "batch").iterdir() if (p / "test.toml").is_file())
            for method in ("cold", "no-op re-run", "one changed test"):
                if method == "one changed test":
                    toml = sorted((work / "batch").glob("*/test.toml"))[0]
                    toml.write_text(toml.read_text() + "# changed for the benchmark\n")
                # the no-op three times, its median kept: a lone run mostly measures the load
                tries = [_drawlab_run(work, env) for _ in range(3 if method == "no-op re-run" else 1)]
                runs_s = [t["seconds"] for t in tries]
                r = dict(sorted(tries, key=lambda t: t["seconds"])[len(tries) // 2])
                rows.append(row("pipeline", method, None, n_tests, r.pop("seconds"), None, server=server,
                                runs_s=runs_s, **r))
    for server in {r["server"] for r in rows}:
        mine = {r["method"]: r for r in rows if r["server"] == server}
        noop, cold = mine["no-op re-run"]["seconds"], mine["cold"]["seconds"]
        met = noop <= PIPELINE_NOOP_TARGET_S and noop <= cold / 5
        mine["no-op re-run"]["goal_met"] = met
        print(f"target {'MET' if met else 'MISSED'}: no-op re-run ({server} server) {noop:.2f} s, at most "
              f"{PIPELINE_NOOP_TARGET_S:g} s and a fifth of the cold run ({cold:.1f} s / 5 = {cold / 5:.2f} s); "
              f"load average {os.getloadavg()[0]:.2f}")
        if server == "warm":
            changed = mine["one changed test"]
            changed["goal_met"] = met = changed["overhead_s"] <= PIPELINE_WARM_OVERHEAD_TARGET_S
            print(f"target {'MET' if met else 'MISSED'}: one changed test (warm server) {changed['seconds']:.1f} s, "
                  f"its compute {changed['compute_s']:.1f} s plus {changed['overhead_s']:.1f} s, at most "
                  f"{PIPELINE_WARM_OVERHEAD_TARGET_S:g} s more")
    return rows


def _pipeline_servers():
    """(name, environment) of each server the pipeline case runs against: a temporary one,
    then a warm one, the server PREFECT_API_URL names or else a `drawlab server` the bench
    starts (in a home of its own) and stops afterwards."""
    from pipeline import localserver

    with tempfile.TemporaryDirectory(prefix="drawlab-bench-server-") as home:
        plain = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
        yield "temporary", {**plain, localserver.HOME_ENV: str(Path(home) / "none")}
        if os.environ.get("PREFECT_API_URL"):
            yield "warm", dict(os.environ)
            return
        os.environ[localserver.HOME_ENV], saved = home, os.environ.get(localserver.HOME_ENV)
        try:
            localserver.start()
            yield "warm", {**plain, localserver.HOME_ENV: home}
        finally:
            localserver.stop()
            if saved is None:
                os.environ.pop(localserver.HOME_ENV)
            else:
                os.environ[localserver.HOME_ENV] = saved


RUNNERS = {"discharge": bench_discharge, "outline": bench_outline, "fit": bench_fit, "scaling": bench_scaling,
           "pipeline": bench_pipeline}


# --- design (issue 15): one prediction and a greedy design over 2000 candidates -----------
DESIGN_PREDICTION_TARGET_S, DESIGN_GREEDY_TARGET_S = 0.2, 10.0


def bench_design(quick: bool) -> list[dict]:
    """The expected information of the sample layout (3 tests of 732 markers, 55/40): one
    prediction; greedy D- and A-optimal (alpha1) designs of 732 markers from 2000
    candidates, candidate information included. Speed targets, printed here (no error
    figure: the predictions' accuracy is benchmarks/bench_design.py's)."""
    from pipeline.design.advice import candidate_grid, candidate_information, greedy_design, target_weights
    from pipeline.design.information import ModelPoint, TestPlan, predict
    from pipeline.simulate import Layout, pool_tests, simulate_test, table1_schemes

    spec, layout = table1_schemes()[0], Layout()
    obs = pool_tests([simulate_test(spec, r + 1, layout, np.random.default_rng([15, r])) for r in range(3)],
                     layout, spec.dip_deg)
    plans = [TestPlan(obs.x[obs.test_index == t], obs.z[obs.test_index == t], obs.ln_cum[t]) for t in range(3)]
    point = ModelPoint(spec.params, layout.sigma)
    times = []
    for _ in range(3 if quick else 7):
        t0 = time.perf_counter()
        predict(plans, point)
        times.append(time.perf_counter() - t0)
    rows = [row("design", "prediction", None, obs.x.size, float(np.median(times)), None,
                target=f"<= {DESIGN_PREDICTION_TARGET_S} s", target_met=bool(np.median(times) <= DESIGN_PREDICTION_TARGET_S))]
    p = spec.params
    for criterion, weights in (("greedy_D", None), ("greedy_A_alpha1", target_weights({"alpha1": 0.1}, point))):
        t0 = time.perf_counter()
        cx, cz = candidate_grid(0.5, 6.0, 4.5, 25, 80, p.z_l, p.cot_dip)
        infos = candidate_information(cx, cz, plans[0].ln_cum, point)
        greedy_design(infos, plans[0].x.size, weights)
        seconds = time.perf_counter() - t0
        rows.append(row("design", criterion, None, cx.size, seconds, None, budget=int(plans[0].x.size),
                        target=f"<= {DESIGN_GREEDY_TARGET_S} s", target_met=bool(seconds <= DESIGN_GREEDY_TARGET_S)))
    for r in rows:
        verdict = "MET" if r["target_met"] else "MISSED"
        print(f"target {verdict}: design {r['method']} {r['target']}: {r['seconds']:.3f} s "
              f"({r['n_points']} {'markers' if r['method'] == 'prediction' else 'candidates'}), "
              f"load average {os.getloadavg()[0]:.2f}")
        r["design_target"] = r.pop("target")  # reported here, not by report_targets
    return rows


CASES = (*CASES, "design")
RUNNERS["design"] = bench_design
COLUMNS["design"] = ["method", "n_points", "seconds", "seconds_per_point"]
X_LABEL["design"] = "(no error figure: the accuracy of predictions is benchmarks/bench_design.py's)"
def _bench_forecast(quick: bool) -> list[dict]:
    from pipeline.bench_forecast import bench_forecast

    return bench_forecast(quick)


RUNNERS["forecast"] = _bench_forecast


# --- scale (issue 13): the pipeline on archives of 30 and 100 simulated schemes ---------------
def _bench_scale(quick: bool, sizes: tuple[int, ...] | None = None) -> list[dict]:
    from pipeline.bench_scale import bench_scale

    return bench_scale(quick, sizes)


CASES = (*CASES, "scale")
ON_REQUEST = ("scale",)  # minutes of `drawlab run`s: only when --case asks for it
DEFAULT_CASES = tuple(c for c in CASES if c not in ON_REQUEST)
RUNNERS["scale"] = _bench_scale
COLUMNS["scale"] = ["method", "server", "schemes", "tests", "seconds", "compute_s", "overhead_s", "ingest_phase_s",
                    "cpu_s", "peak_rss_mb", "figures_drawn", "steps_ran", "steps_failed"]
X_LABEL["scale"] = "schemes"


def main(quick: bool = False, json_path: Path | None = None, out: Path = Path("out/bench"),
         cases: tuple[str, ...] = DEFAULT_CASES, scale_sizes: tuple[int, ...] | None = None) -> int:
    """Run the cases; tables to stdout, JSON (``json_path``, default out/bench.json) and PNGs.

    Every row with an error figure names what it is measured against (``reference``).
    Returns 0, or 1 when an accuracy check fails (``ACCURACY_LIMITS``). Speed targets are
    reported, not enforced: they depend on the machine's load. ``scale_sizes``: the scale
    case's numbers of schemes (default: ``bench_scale.chosen_sizes``).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    json_path = Path(json_path) if json_path is not None else out / "bench.json"
    t_start = time.perf_counter()
    print(f"drawlab bench ({'quick' if quick else 'full'}), load average {os.getloadavg()[0]:.2f}, "
          f"{os.cpu_count()} cores")
    rows: list[dict] = []
    for case in cases:
        t0 = time.perf_counter()
        mine = RUNNERS[case](quick, scale_sizes) if case == "scale" else RUNNERS[case](quick)
        for r in mine:
            if r.get("max_rel_error") is not None and case in DEFAULT_REFERENCE:
                r.setdefault("reference", DEFAULT_REFERENCE[case])
        rows.extend(mine)
        print_table(f"{case} ({time.perf_counter() - t0:.1f} s)", mine, COLUMNS[case])
        print(f"plot: {plot_case(case, mine, out)}")
    print()
    ok = report_targets(rows)
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(rows, indent=1, default=str) + "\n", encoding="utf-8")
    print(f"rows: {json_path}; total {time.perf_counter() - t_start:.1f} s, load average {os.getloadavg()[0]:.2f}")
    return 0 if ok else 1


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--out", type=Path, default=Path("out/bench"))
    parser.add_argument("--case", action="append", choices=CASES)
    parser.add_argument("--scale-sizes", help="the scale case's numbers of schemes, e.g. 30,100")
    parser.add_argument("--grid-probe", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.grid_probe:
        r = grid_throughput(1000, 5)
        print(json.dumps({k: r[k] for k in ("grid_path", "plain_broadcast", "blas", "max_abs_diff")}))
        sys.exit(0)
    from pipeline.bench_scale import parse_sizes

    sizes = parse_sizes(args.scale_sizes) if args.scale_sizes else None
    sys.exit(main(args.quick, args.json, args.out, tuple(args.case or DEFAULT_CASES), sizes))
