"""`drawlab bench`: run time against error, one module per case, one registry of cases.

Each case prints a table, adds JSON rows ``{case, method, tolerance, n_points, seconds,
seconds_per_point, max_rel_error, reference, ...}`` and draws a PNG of time against error
(``scaling``: time against size). Every error figure names what it is measured against in
``reference``. A case's module is imported only when it runs (``Case.run``), so the
registry costs nothing at start-up. Speed figures depend on machine load (the load
average is printed). Run: ``python -m pipeline.bench [--quick] [--json P] [--out D]
[--case C] [--scale-sizes 30,100]`` or ``drawlab bench``.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass


@dataclass(frozen=True)
class Case:
    """One benchmark case: where its runner lives and how its rows are shown."""

    name: str
    module: str  # under pipeline.bench
    runner: str
    columns: tuple[str, ...]  # the table's columns
    x_label: str  # the plot's x axis
    y: str = "seconds"  # the plot's y: a row's "seconds" or "seconds_per_point"
    on_request: bool = False  # only when --case names it
    takes_sizes: bool = False  # the runner takes the scale sizes

    def run(self, quick: bool, scale_sizes: tuple[int, ...] | None = None) -> list[dict]:
        runner = getattr(importlib.import_module(f"pipeline.bench.{self.module}"), self.runner)
        return runner(quick, scale_sizes) if self.takes_sizes else runner(quick)


REGISTRY = (
    Case("discharge", "discharge", "bench_discharge",
         ("method", "tolerance", "n_points", "seconds", "seconds_per_point", "max_rel_error", "n_error_points",
          "speedup_closed_form"),
         "max |d ln Q0| (relative error of Q0) against the legend's reference", y="seconds_per_point"),
    Case("outline", "outline", "bench_outline",
         ("scheme", "height_dm", "method", "tolerance", "levels", "n_points", "seconds", "max_abs_error_dm",
          "max_rel_error", "n_error_points", "missing_levels"),
         "max horizontal error / IEZ half-width, against the legend's reference"),
    Case("fit", "fit", "bench_fit",
         ("method", "sigma", "row_spacing_mm", "n_points", "seeds", "seconds", "max_rel_error",
          "max_rel_error_alpha1", "max_rel_error_beta1", "statuses"),
         "max relative error of alpha, beta, f"),
    Case("scaling", "scaling", "bench_scaling",
         ("method", "n_points", "seconds", "seconds_per_point", "loglog_exponent", "analyse_s", "points_per_s",
          "points_per_s_plain", "max_rel_error"),
         "size (tests, markers, grid cells)"),
    Case("pipeline", "pipeline", "bench_pipeline",
         ("method", "server", "n_points", "seconds", "overhead_s", "compute_s", "steps_ran", "exit_code"),
         "(no error figure: wall time, overhead and compute per row in the table)"),
    Case("forecast", "forecast", "bench_forecast",
         ("method", "tolerance", "n_points", "samples", "seconds", "max_rel_error", "error_recovery",
          "error_dilution", "reference"),
         "max |dR|, |dD| (absolute) or relative dilution-entry error, against the legend's reference"),
    Case("stope", "stope", "bench_stope",
         ("method", "n_points", "samples", "seconds", "cpu_seconds", "max_rel_error", "reference"),
         "max |dR|, |dD| or relative mass balance error, against the legend's reference"),
    Case("design", "design", "bench_design", ("method", "n_points", "seconds", "seconds_per_point"),
         "(no error figure: the accuracy of predictions is benchmarks/bench_design.py's)"),
    Case("scale", "scale", "bench_scale",
         ("method", "server", "schemes", "tests", "seconds", "compute_s", "overhead_s", "ingest_phase_s", "cpu_s",
          "peak_rss_mb", "figures_drawn", "steps_ran", "steps_failed"),
         "schemes", on_request=True, takes_sizes=True),  # minutes of `drawlab run`s: only when asked
    Case("dem", "dem", "bench_dem",
         ("method", "n_points", "seconds", "settle_s", "draw_s", "io_s", "other_s", "settle_share", "draw_share",
          "io_share", "us_per_grain_step", "max_overlap_pct", "stop", "load", "repose_deg", "identical",
          "fit_status"),
         "grains", on_request=True),  # minutes of LAMMPS (the DEM twin): only when asked
)
CASES = tuple(c.name for c in REGISTRY)
ON_REQUEST = tuple(c.name for c in REGISTRY if c.on_request)
DEFAULT_CASES = tuple(c for c in CASES if c not in ON_REQUEST)
QUICK_CASES = tuple(c for c in DEFAULT_CASES if c != "pipeline")  # its drawlab runs take minutes


def default_cases(quick: bool) -> tuple[str, ...]:
    """The cases run when no --case is given."""
    return QUICK_CASES if quick else DEFAULT_CASES


def case(name: str) -> Case:
    return next(c for c in REGISTRY if c.name == name)
