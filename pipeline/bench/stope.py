"""The ``stope`` case of ``drawlab bench``: the speed targets of ``drawlab stope`` and its checks.

Timed (wall and CPU, median of repeats; the load average is printed): a 4-sublevel layout
(the 55 deg / 10 m mine at 1:25 of ``tests/stope``'s layouts: H = 12 m, drifts 5 m from the
footwall) with 200 parameter samples (target under 10 s), and a search over the default
grid of 100 layouts (target under a minute), with Table 1's 55/40 parameters read in dm and
the sample data's standard errors (``--quick``: 50 samples and one cut-off of the grid, 25
layouts, each against a quarter of its target: the same time a sample or a layout). Errors, each against its own reference: one sublevel on
``drawlab forecast``'s default geometry against the forecast's R and D (target 0.005); the
cumulative recovery at the default resolution against a lattice twice as fine (target
0.005); the mass balance per increment and at the stop against the law's IEZ (quadrature).
"""

from __future__ import annotations

import os
import statistics
import time
from dataclasses import replace

import numpy as np

from pipeline.model.forecast.curve import forecast
from pipeline.model.forecast.defaults import default_geometry
from pipeline.model.stope.bands import bands
from pipeline.model.stope.layout import parse_layout
from pipeline.model.stope.search import search
from pipeline.model.stope.track import mine_params, run_layout
from pipeline.model.theory import TwoZoneParams

PAPER_55_40 = TwoZoneParams(alpha=1.427, beta=0.663, alpha1=0.420, beta1=1.027, f=3.40, z_l=2.5, dip_deg=55.0)
LOG_SE = np.array([0.009 / 1.434, 0.004 / 0.663, 0.150 / 0.548, 0.172 / 0.866, 0.053 / 3.432])
TARGET_BANDS_S, TARGET_SEARCH_S = 10.0, 60.0
REF_FORECAST = "drawlab forecast on its default geometry"
REF_FINE = "a lattice twice as fine"
REF_LAW = "the law's IEZ area (quadrature)"

MINE = '''name = "bench"
length_unit = "m"
scale = 25
[ore_body]
dip_deg = 55
width = 10
top = 15
[sublevels]
interval = 12
count = 4
offset = 5
'''
BAND = '''length_unit = "m"
[ore_body]
dip_deg = 55
width = 0.4
top = 0.6
[sublevels]
interval = 0.3
count = 1
offset = 0.2
'''


def _timed(fn, repeats: int):
    wall, cpu, out = [], [], None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return out, statistics.median(wall), statistics.median(cpu), max(wall)


def bench_stope(quick: bool) -> list[dict]:
    lay = parse_layout(MINE, "bench")
    p = mine_params(PAPER_55_40, "dm", lay)
    cov = np.diag(LOG_SE ** 2)

    samples = 50 if quick else 200
    target_bands = TARGET_BANDS_S * samples / 200

    def four_with_bands():
        run = run_layout(lay, p)
        return run, bands(lay, PAPER_55_40, "dm", cov, run, samples=samples, seed=0)

    (run, b), s_bands, c_bands, m_bands = _timed(four_with_bands, 1 if quick else 3)
    grid = replace(lay.search, cutoff=lay.search.cutoff[:1]) if quick else lay.search
    target_search = TARGET_SEARCH_S * grid.size / lay.search.size  # the same time a layout
    found, s_search, c_search, m_search = _timed(lambda: search(lay, p, grid), 1)
    load = os.getloadavg()
    fc = forecast(default_geometry(55.0, 0.40).in_unit("dm"), PAPER_55_40, draws=400, samples=0, seed=0)
    band = parse_layout(BAND, "band")
    one = run_layout(band, mine_params(PAPER_55_40, "dm", band))
    err_r, err_d = abs(one.recovery()[0] - fc.recovery_at_stop), abs(one.dilution()[0] - fc.dilution_at_stop)
    fine = run_layout(lay, p, resolution=2 * lay.resolution, details=False)
    conv = float(np.max(np.abs(fine.recovery_cum() - run.recovery_cum())))
    common = dict(case="stope", load_average=load, n_points=int(run.points.size))
    return [
        dict(common, method=f"4 sublevels x {samples} samples", samples=samples, sublevels=4, seconds=s_bands,
             cpu_seconds=c_bands, seconds_max=m_bands, target=f"< {target_bands:g} s",
             target_met=bool(s_bands < target_bands), max_rel_error=None, reference=None),
        dict(common, method=f"search of {len(found.candidates)} layouts", samples=0, layouts=len(found.candidates),
             seconds=s_search, cpu_seconds=c_search, seconds_max=m_search, target=f"< {target_search:g} s",
             target_met=bool(s_search < target_search), max_rel_error=None, reference=None),
        dict(common, method="one sublevel against the forecast", seconds=None, max_rel_error=float(max(err_r, err_d)),
             error_recovery=float(err_r), error_dilution=float(err_d), reference=REF_FORECAST),
        dict(common, method="cumulative recovery, lattice x2", seconds=None, max_rel_error=conv, reference=REF_FINE),
        dict(common, method="mass balance per increment", seconds=None,
             max_rel_error=float(np.nanmax(run.balance_error())), reference=REF_LAW,
             per_sublevel=[float(v) for v in run.balance_error()]),
        dict(common, method="mass balance at the stop", seconds=None,
             max_rel_error=float(np.nanmax(run.balance_at_stop())), reference=REF_LAW,
             law_balance=[float(v) for v in run.law_balance()]),
    ]


def print_target(r: dict) -> None:
    print(f"target {'MET' if r['target_met'] else 'MISSED'}: stope {r['method']} {r['target']}: median "
          f"{r['seconds']:.2f} s (CPU {r['cpu_seconds']:.2f} s, max {r['seconds_max']:.2f} s); "
          f"load average {r['load_average'][0]:.2f}")
