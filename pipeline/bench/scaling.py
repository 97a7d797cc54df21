"""Case ``scaling``: run time against size, and the grid path's throughput.

Simulate + ingest (temp SQLite) + analyse against tests and markers; ln Q0 over n x n grids
by the grid path (per-level factors, ``combine``) against a plain broadcast formula written
here from the closed forms (values: largest |d ln Q0|; time); fitted log-log exponents; the
grid throughput target (>= 50 M points/s on one core) and the BLAS build and threads in use
(measured again without OPENBLAS_CORETYPE/L2_SIZE).
"""

from __future__ import annotations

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

from pipeline.bench.common import best_of, row
from pipeline.bench.discharge import finite_q0
from pipeline.model.theory import TwoZoneParams, level_coefficients
from pipeline.model.theory.discharge import combine

TARGET_GRID_POINTS_PER_S = 50e6


REF_PLAIN = "plain broadcast formula"


def plain_broadcast_log_discharge(x, z, p: TwoZoneParams) -> np.ndarray:
    """ln Q0 [ln L**2] on levels ``z`` (rows) x offsets ``x`` (columns) [L], written out from the
    closed forms in ``pipeline.model.theory.discharge``'s docstring with plain numpy broadcasting.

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
    finite = finite_q0(plain)
    return float(np.max(np.abs(grid - plain)[finite])), int(finite.sum())


def grid_axes(n: int, p: TwoZoneParams):
    """An n x n scene [dm]: x over the Table 1 marker band, z in (0, 6]."""
    return np.linspace(-4.5, 8.4, n), np.linspace(6.0 / n, 6.0, n)


def grid_throughput(n: int = 1000, repeats: int = 7) -> dict:
    """Points per second of ln Q0 over an n x n grid, one core: the grid path and the plain
    broadcast formula, and the largest |d ln Q0| between them."""
    from pipeline.model.synthetic import table1_schemes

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
        from pipeline.grids.compute import grid_log_discharge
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
    from pipeline.labfiles.simulated import simulate_batch
    from pipeline.model.synthetic import table1_schemes
    from pipeline.store.analysis import analyse_database
    from pipeline.store.db import make_engine, upgrade_to_head
    from pipeline.store.ingest import ingest_paths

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
    from pipeline.model.synthetic import table1_schemes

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
    from pipeline.model.synthetic import Layout

    rows = []
    for n_tests in ((1, 4) if quick else (1, 10, 100)):
        r = _pipeline_time(n_tests, Layout())
        rows.append(row("scaling", "tests", None, r["tests"], r["total_s"], None, **r))
    # 108, 996, 9996 markers of one test, on the same 900 mm band (--quick: 3348 at most)
    for per_side in ((4, 41, 139) if quick else (4, 41, 416)):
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
    unset = {"skipped": "--quick"} if quick else _probe_without_openblas_env()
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
