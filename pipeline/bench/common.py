"""What every bench case shares: timing, one JSON row, a plain text table."""

from __future__ import annotations

import math
import time

import numpy as np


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


def fmt_value(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def print_table(title: str, rows: list[dict], columns: list[str]) -> None:
    if any(r.get("reference") for r in rows) and "reference" not in columns:
        columns = [*columns, "reference"]  # what each error figure is measured against
    cells = [[fmt_value(r.get(c)) for c in columns] for r in rows]
    widths = [max(len(c), *(len(line[i]) for line in cells)) for i, c in enumerate(columns)]
    print(f"\n== {title}")
    print("  ".join(c.rjust(w) for c, w in zip(columns, widths)))
    for line in cells:
        print("  ".join(v.rjust(w) for v, w in zip(line, widths)))
