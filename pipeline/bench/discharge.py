"""Case ``discharge``: ln Q0 in closed form against the numerical route and 50-digit mpmath.

ln Q0 in closed form (``log_discharge``) against the numerical route
(``log_discharge_reference``: trace ODE and quadrature, solve_ivp at rtol 1e-12), the
independent reference for the formula; and against the same closed forms in 50-digit
mpmath, which measures floating-point error only. The numerical route's own convergence:
rtol 1e-6 and 1e-9 against 1e-12, and 1e-12 against 1e-13. Errors are |d ln Q0| (the
relative error of Q0) on points where Q0 is a finite double. Parameters from a box around
Table 1 read in dm; markers up to 6 dm high and within 3 flow widths of the flow axis.
Target: the closed form >= 1000x faster per point, with |d ln Q0| <= 1e-10.
"""

from __future__ import annotations

import math
import time
import warnings

import numpy as np

from pipeline.bench.common import best_of, row
from pipeline.model.theory import TwoZoneParams, log_discharge, log_discharge_reference

TARGET_SPEEDUP = 1000.0


TARGET_REL_ERROR = 1e-10


RTOLS = (1e-6, 1e-9, 1e-12)


REFERENCE_RTOL = 1e-12  # the numerical route's tightest tolerance: the closed form's reference


CONVERGENCE_RTOL = 1e-13  # what the tightest tolerance itself is compared with


def numerical_reference(rtol: float) -> str:
    return f"numerical route (solve_ivp, rtol {rtol:g})"


# what every error figure is measured against (the rows' ``reference`` field)
REF_NUMERICAL = numerical_reference(REFERENCE_RTOL)


REF_50_DIGITS = "closed form at 50 digits (float error only)"


LN_MAX, LN_TINY = math.log(np.finfo(float).max), math.log(np.finfo(float).tiny)


# a box around Table 1 read in dm (z_L ours, as in pipeline.model.synthetic)
BOX = dict(alpha=(0.6, 1.5), beta=(0.6, 6.0), alpha1=(0.2, 0.5), beta1=(0.85, 1.05), f=(2.5, 3.7),
           z_l=(1.5, 2.6), dip_deg=(45.0, 55.0))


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
    """The closed forms of ln Q0 [ln dm**2] (``pipeline.model.theory.discharge``) evaluated verbatim in ``digits`` digits."""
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


def finite_q0(ln_q: np.ndarray) -> np.ndarray:
    return (ln_q < LN_MAX) & (ln_q > LN_TINY)


def _reference_values(pts, rtol: float) -> tuple[list[float], float]:
    """ln Q0 by the numerical route at ``rtol`` for each (x, z, p), and the seconds it took."""
    t0 = time.perf_counter()
    with warnings.catch_warnings():  # the ODE's rejected trial steps may overflow exp(): retried
        warnings.simplefilter("ignore", RuntimeWarning)
        got = [log_discharge_reference(x, z, p, rtol=rtol) for x, z, p in pts]
    return got, time.perf_counter() - t0


def max_diff(a, b) -> float:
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
        if not finite_q0(np.array(want)):
            continue
        float_errs.append(abs(float(log_discharge(x, z, p)) - want))
        if len(ref_pts) < n_ref:
            ref_pts.append((x, z, p))
    by_rtol = {rtol: _reference_values(ref_pts, rtol) for rtol in (*RTOLS, CONVERGENCE_RTOL)}
    truth = by_rtol[REFERENCE_RTOL][0]
    closed = [float(log_discharge(x, z, p)) for x, z, p in ref_pts]
    unit = dict(error_unit="|d ln Q0|", repeats=repeats)
    cf = row("discharge", "closed_form", None, n_total, seconds, max_diff(closed, truth),
             n_error_points=len(ref_pts), reference=REF_NUMERICAL, label="closed form vs the numerical route", **unit)
    cf_float = row("discharge", "closed_form_float64", None, n_total, seconds, max(float_errs),
                   n_error_points=len(float_errs), reference=REF_50_DIGITS,
                   label="closed form, float64 vs 50 digits", **unit)
    rows = [cf, cf_float]
    for rtol in RTOLS:
        got, sec = by_rtol[rtol]
        # convergence: each rtol against the tightest one, the tightest against a tighter run
        against = CONVERGENCE_RTOL if rtol == REFERENCE_RTOL else REFERENCE_RTOL
        r = row("discharge", "reference", rtol, len(ref_pts), sec, max_diff(got, by_rtol[against][0]),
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
