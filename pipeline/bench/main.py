"""`drawlab bench`'s run: the chosen cases, their tables, plots, targets and accuracy checks.

``main`` runs each case of ``pipeline.bench.REGISTRY`` that was asked for, prints its
table and draws its plot, then every target with its figures and references, and fails
(exit 1) when an accuracy check fails (``ACCURACY_LIMITS``). Speed targets are reported,
not enforced: they depend on the machine's load.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from pipeline.bench import DEFAULT_CASES
from pipeline.bench import case as case_of
from pipeline.bench.common import print_table
from pipeline.bench.discharge import REF_50_DIGITS, TARGET_REL_ERROR
from pipeline.bench.fit import REF_TRUTH
from pipeline.bench.scaling import REF_PLAIN

# rows whose error figure is an accuracy check: the run fails (exit 1) above these limits
ACCURACY_LIMITS = {key: TARGET_REL_ERROR for key in (("discharge", "closed_form"), ("discharge", "closed_form_float64"),
                                                     ("outline", "direct"), ("scaling", "grid_cells"),
                                                     ("scaling", "grid_throughput"))}
# forecast: |dR|, |dD| <= 0.005 against a 0.5 mm cell count; dilution entry within 0.5 %
ACCURACY_LIMITS.update({("forecast", "fitted curve"): 0.005, ("forecast", "sampled curves' quadrature"): 0.005,
                        ("forecast", "dilution entry"): 0.005})
# stope: one sublevel against the forecast, and a lattice twice as fine, within 0.005
ACCURACY_LIMITS.update({("stope", "one sublevel against the forecast"): 0.005,
                        ("stope", "cumulative recovery, lattice x2"): 0.005})
# the reference of cases whose rows do not name one themselves
DEFAULT_REFERENCE = {"fit": REF_TRUTH}


def plot_case(case: str, rows: list[dict], out: Path) -> Path:
    """PNG of time against error (scaling: time against size), log-log; the legend names each reference."""
    if case == "scale":
        from pipeline.bench.scale import plot_scale

        return plot_scale(rows, out)
    if case == "dem":
        from pipeline.bench.dem import plot_dem

        return plot_dem(rows, out)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    spec = case_of(case)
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
            xs, ys = [r["max_rel_error"] for r in mine], [r[spec.y] for r in mine]
        label = method if reference is None else f"{method} vs {reference}"
        ax.loglog(xs, ys, "o-" if case == "scaling" else "o", label=label)
        if case == "fit":
            for r, xv, yv in zip(mine, xs, ys):
                ax.annotate(f"{r['sigma']:g}/{r['row_spacing_mm']:g}", (xv, yv), fontsize=6)
    ax.set_xlabel(spec.x_label)
    ax.set_ylabel({"seconds_per_point": "seconds per point", "seconds": "seconds"}[spec.y]
                  + (" (per fit; labels sigma/row spacing mm)" if case == "fit" else ""))
    ax.set_title(f"drawlab bench: {case}")
    ax.grid(True, which="both", alpha=0.3)
    if groups:
        ax.legend(fontsize=7)
    else:  # a case without error figures (design, pipeline): its numbers are in the table
        ax.text(0.5, 0.5, spec.x_label, ha="center", va="center", transform=ax.transAxes, fontsize=8)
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
        from pipeline.bench.scale import print_targets

        print_targets([r for r in rows if r["case"] == "scale"])
    if any(r["case"] == "dem" for r in rows):
        from pipeline.bench.dem import print_targets as print_dem_targets

        print_dem_targets([r for r in rows if r["case"] == "dem"])
    for r in rows:
        if "target" not in r:
            continue
        verdict = "MET" if r["target_met"] else "MISSED"
        if r["case"] == "fit":  # a speed target: reported, not enforced
            print(f"target {verdict}: {r['method']} fit {r['target']}: median {1000 * r['seconds']:.0f} ms "
                  f"(CPU {1000 * r['cpu_seconds']:.0f} ms, max {1000 * r['seconds_max']:.0f} ms), "
                  f"load average {r['load_average'][0]:.2f}")
        elif r["case"] == "forecast":
            from pipeline.bench.forecast import print_target
            print_target(r)
        elif r["case"] == "stope":
            from pipeline.bench.stope import print_target as print_stope_target
            print_stope_target(r)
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
                print(f"  pipeline.grids.compute.grid_log_discharge: {pr['grids.grid_log_discharge'] / 1e6:.1f} M/s, "
                      f"max |d ln Q0| {pr['grids_max_abs_diff']:.2e} against the {REF_PLAIN}")
            print("  ns per cell: " + ", ".join(f"{k} {v:.2f}" for k, v in pr["ns_per_cell"].items())
                  + f"; zone B share {pr['zone_b_share']:.2f}; SIMD-exp logaddexp would differ by up to "
                  f"{pr['vector_exp_max_ulp']} ulp")
            print(f"  BLAS: {json.dumps(pr['blas'])}")
            if "skipped" in un:
                print(f"  without OPENBLAS_CORETYPE/L2_SIZE: not probed ({un['skipped']})")
            elif "grid_path" in un:
                print(f"  without OPENBLAS_CORETYPE/L2_SIZE: grid path {un['grid_path'] / 1e6:.1f} M/s, plain "
                      f"{un['plain_broadcast'] / 1e6:.1f} M/s; BLAS {json.dumps(un['blas'])}")
            else:
                print(f"  without OPENBLAS_CORETYPE/L2_SIZE: probe failed: {un}")
    return ok


def main(quick: bool = False, json_path: Path | None = None, out: Path = Path("out/bench"),
         cases: tuple[str, ...] = DEFAULT_CASES, scale_sizes: tuple[int, ...] | None = None) -> int:
    """Run the cases; tables to stdout, JSON (``json_path``, default out/bench.json) and PNGs.

    Every row with an error figure names what it is measured against (``reference``).
    Returns 0, or 1 when an accuracy check fails (``ACCURACY_LIMITS``). Speed targets are
    reported, not enforced: they depend on the machine's load. ``scale_sizes``: the scale
    case's numbers of schemes (default: ``pipeline.bench.scale.chosen_sizes``).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    json_path = Path(json_path) if json_path is not None else out / "bench.json"
    t_start = time.perf_counter()
    print(f"drawlab bench ({'quick' if quick else 'full'}), load average {os.getloadavg()[0]:.2f}, "
          f"{os.cpu_count()} cores")
    rows: list[dict] = []
    for name in cases:
        t0 = time.perf_counter()
        mine = case_of(name).run(quick, scale_sizes)
        for r in mine:
            if r.get("max_rel_error") is not None and name in DEFAULT_REFERENCE:
                r.setdefault("reference", DEFAULT_REFERENCE[name])
        rows.extend(mine)
        print_table(f"{name} ({time.perf_counter() - t0:.1f} s)", mine, list(case_of(name).columns))
        print(f"plot: {plot_case(name, mine, out)}")
    print()
    ok = report_targets(rows)
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(rows, indent=1, default=str) + "\n", encoding="utf-8")
    print(f"rows: {json_path}; total {time.perf_counter() - t_start:.1f} s, load average {os.getloadavg()[0]:.2f}")
    return 0 if ok else 1
