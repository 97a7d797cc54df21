"""The ``forecast`` case of ``drawlab bench``: one geometry, 400 draw points, 200 samples.

Timed: ``pipeline.model.forecast.curve.forecast`` on the 55 deg / 0.40 m scheme's default band
with Table 1's 55/40 parameters read in dm and a log-scale covariance of the sample data's
fitted standard errors (target: under 2 s on one core; the work is element-wise numpy, one
thread). Errors, against an independent reference: recovery and dilution on all 400
points against a 0.5 mm cell count (cell centres tested with ln Q0 in closed form and
matplotlib's point-in-polygon), for the fitted curve (8 Gauss-Legendre nodes a piece)
and for the sampled curves' quadrature (``SAMPLE_NODES``); the dilution entry against the
smallest Q0 over the waste cells and 200001 points along each waste-bordering edge.
"""

from __future__ import annotations

import os
import statistics
import time

import numpy as np

from pipeline.model.forecast.areas import iez_areas
from pipeline.model.forecast.curve import DRAW_TOP, SAMPLE_NODES, forecast
from pipeline.model.forecast.defaults import default_geometry
from pipeline.model.theory import TwoZoneParams, iez_outline, log_discharge

REF_CELLS = "0.5 mm cell count"
REF_BRUTE = "brute force (waste cells and dense edge points)"
TARGET_S = 2.0
PAPER_55_40 = TwoZoneParams(alpha=1.427, beta=0.663, alpha1=0.420, beta1=1.027, f=3.40, z_l=2.5, dip_deg=55.0)
# relative standard errors of the sample data's 55/40 default fit (README's run summary)
LOG_SE = np.array([0.009 / 1.434, 0.004 / 0.663, 0.150 / 0.548, 0.172 / 0.866, 0.053 / 3.432])
CELL_DM = 0.005


def _cells(vertices, p, top):
    from matplotlib.path import Path as MPath

    left, right = iez_outline(top, np.linspace(1e-3, top, 400), p)
    xs = np.arange(min(np.nanmin(left), vertices[:, 0].min()) - 0.1,
                   max(np.nanmax(right), vertices[:, 0].max()) + 0.1, CELL_DM) + 0.5 * CELL_DM
    zs = np.arange(0.0, top + 0.1, CELL_DM) + 0.5 * CELL_DM
    x, z = np.meshgrid(xs, zs)
    lq0 = log_discharge(x, z, p)
    ore = MPath(np.vstack([vertices, vertices[:1]])).contains_points(np.c_[x.ravel(), z.ravel()]).reshape(x.shape)
    return lq0, ore


def bench_forecast(quick: bool) -> list[dict]:
    p = PAPER_55_40
    v = default_geometry(55.0, 0.40).in_unit("dm")
    cov = np.diag(LOG_SE ** 2)
    wall, cpu = [], []
    for _ in range(3 if quick else 5):
        t0, c0 = time.perf_counter(), time.process_time()
        fc = forecast(v, p, draws=400, log_cov=cov, samples=200, seed=0)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    lq0, ore = _cells(v, p, DRAW_TOP * v[:, 1].max())
    ore_cells = ore.sum() * CELL_DM ** 2
    flat_q, flat_ore = np.sort(lq0.ravel()), np.sort(lq0[ore])
    iez_c = np.searchsorted(flat_q, np.log(fc.drawn), side="right") * CELL_DM ** 2
    ore_c = np.searchsorted(flat_ore, np.log(fc.drawn), side="right") * CELL_DM ** 2
    r_c, d_c = ore_c / ore_cells, 1.0 - ore_c / iez_c
    err_r, err_d = np.abs(fc.recovery - r_c).max(), np.abs(fc.dilution - d_c).max()
    s = iez_areas(np.log(fc.drawn), v, p, nodes=SAMPLE_NODES, derivatives=False)
    err_rs = np.abs(s.ore / fc.ore_area - r_c).max()
    err_ds = np.abs(1.0 - s.ore / s.iez - d_c).max()
    t = np.linspace(0.0, 1.0, 200_001)
    edge = min(float(np.exp(np.nanmin(log_discharge(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), p))))
               for a, b in zip(v, np.roll(v, -1, axis=0)) if not (a[1] == 0 and b[1] == 0))
    brute = min(edge, float(np.exp(lq0[~ore].min())))
    entry_err = abs(fc.dilution_entry.drawn / brute - 1.0)
    median = statistics.median(wall)
    common = dict(case="forecast", n_points=400, samples=200, seconds_per_point=median / 400,
                  load_average=os.getloadavg())
    rows = [
        dict(common, method="fitted curve", tolerance=8, seconds=median, cpu_seconds=statistics.median(cpu),
             seconds_max=max(wall), max_rel_error=float(max(err_r, err_d)), error_recovery=float(err_r),
             error_dilution=float(err_d), reference=REF_CELLS, target=f"400 draws x 200 samples < {TARGET_S:g} s",
             target_met=bool(median < TARGET_S)),
        dict(common, method="sampled curves' quadrature", tolerance=SAMPLE_NODES, seconds=median,
             max_rel_error=float(max(err_rs, err_ds)), error_recovery=float(err_rs), error_dilution=float(err_ds),
             reference=REF_CELLS),
        dict(common, method="dilution entry", tolerance=None, seconds=median, max_rel_error=float(entry_err),
             reference=REF_BRUTE),
    ]
    return rows


def print_target(r: dict) -> None:
    print(f"target {'MET' if r['target_met'] else 'MISSED'}: forecast {r['target']}: median {r['seconds']:.2f} s "
          f"(CPU {r['cpu_seconds']:.2f} s, max {r['seconds_max']:.2f} s); max |dR| {r['error_recovery']:.1e}, "
          f"|dD| {r['error_dilution']:.1e} on all 400 points against the {r['reference']} (target 0.005); "
          f"load average {r['load_average'][0]:.2f}")
