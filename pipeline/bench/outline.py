"""Case ``outline``: the IEZ by direct solve against bisection on the numerical route.

On each level, x where the numerical ln Q0 equals that of the apex (ln Q_F, also numerical);
and contouring a sampled ln Q0 grid (contourpy) at several resolutions against the direct
solve. Error = largest horizontal distance [dm], relative to the IEZ half-width.
"""

from __future__ import annotations

import time
import warnings

import numpy as np

from pipeline.bench.common import best_of, row
from pipeline.bench.discharge import REFERENCE_RTOL, max_diff
from pipeline.model.theory import (
    TwoZoneParams,
    iez_outline,
    level_coefficients,
    log_apex_discharge,
    log_discharge_reference,
)
from pipeline.model.theory.discharge import combine

REF_BISECTION = "bisection on the numerical route"


REF_DIRECT = "direct solve (iez_outline)"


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

    from pipeline.model.synthetic import table1_schemes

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
            err = max_diff(np.r_[got_left, got_right], np.r_[ref_left, ref_right])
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
