"""The stope tracker's mass balance per increment, split cells against whole, by resolution.

The 4-sublevel example of ``drawlab bench --case stope`` (docs/stope.md, Checks): Table 1's
55/40 parameters read in dm, at 1:25. For each resolution it prints the points tracked, the
run's CPU time, the worst per-increment balance error of each sublevel and the error at each
stop (both against the law's IEZ area by quadrature), and cumulative recovery and dilution.

    python benchmarks/stope_balance.py 48 56 80 [--no-split] [--layout best]

``--layout best`` takes the search's best layout instead (H = 7.2 m, drifts 1 m from the
footwall, cut-off 0.6).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from pipeline.bench.stope import MINE, PAPER_55_40, mine_params
from pipeline.model.stope.layout import DEFAULT_RESOLUTION, parse_layout
from pipeline.model.stope.track import run_layout


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("resolution", type=int, nargs="*", default=[DEFAULT_RESOLUTION])
    ap.add_argument("--no-split", action="store_true", help="track the cells whole (as before splitting)")
    ap.add_argument("--layout", choices=("example", "best"), default="example")
    args = ap.parse_args()
    lay = parse_layout(MINE, "bench")
    if args.layout == "best":
        lay = lay.with_design(interval=7.2, offset=1.0, cutoff=0.6)
    params = mine_params(PAPER_55_40, "dm", lay)
    pct = lambda v: " ".join(f"{100 * x:.2f}" for x in v)  # noqa: E731
    for res in args.resolution:
        t0 = time.process_time()
        run = run_layout(lay, params, resolution=res, split=not args.no_split)
        cpu = time.process_time() - t0
        print(f"resolution {res}: {run.points.size} points, CPU {cpu:.2f} s; "
              f"balance per increment % {pct(run.balance_error())}; at the stops % {pct(run.balance_at_stop())}; "
              f"R cum {np.round(run.recovery_cum(), 4).tolist()}, D cum {np.round(run.dilution_cum(), 4).tolist()}")


if __name__ == "__main__":
    main()
