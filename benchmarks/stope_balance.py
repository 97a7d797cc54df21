"""The stope tracker's mass balance per increment, split cells against whole, by resolution.

The 4-sublevel example of ``drawlab bench --case stope`` (docs/stope.md, Checks): Table 1's
55/40 parameters read in dm, at 1:25. For each resolution it prints the points tracked, the
run's CPU time, the worst per-increment balance error of each sublevel and the error at each
stop (both against the law's IEZ area by quadrature), and cumulative recovery and dilution.

    python benchmarks/stope_balance.py 48 56 80 [--no-split] [--layout best]
    python benchmarks/stope_balance.py --plot docs/stope_balance.png

``--plot FILE`` draws, at the default resolution, each increment's tracked area over the
law's, per sublevel, with cells split and whole (the figure in docs/stope.md).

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
    ap.add_argument("--plot", metavar="FILE", help="draw the per-increment balance, split and whole")
    args = ap.parse_args()
    lay = parse_layout(MINE, "bench")
    if args.layout == "best":
        lay = lay.with_design(interval=7.2, offset=1.0, cutoff=0.6)
    params = mine_params(PAPER_55_40, "dm", lay)
    if args.plot:
        plot(lay, params, args.plot)
        return
    pct = lambda v: " ".join(f"{100 * x:.2f}" for x in v)  # noqa: E731
    for res in args.resolution:
        t0 = time.process_time()
        run = run_layout(lay, params, resolution=res, split=not args.no_split)
        cpu = time.process_time() - t0
        print(f"resolution {res}: {run.points.size} points, CPU {cpu:.2f} s; "
              f"balance per increment % {pct(run.balance_error())}; at the stops % {pct(run.balance_at_stop())}; "
              f"R cum {np.round(run.recovery_cum(), 4).tolist()}, D cum {np.round(run.dilution_cum(), 4).tolist()}")


def plot(lay, params, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = {"cells whole": run_layout(lay, params, split=False, details=False),
            "cells split (default)": run_layout(lay, params, details=False)}
    fig, axes = plt.subplots(1, lay.count, figsize=(3.0 * lay.count, 3.0), sharey=True, constrained_layout=True)
    for k, ax in enumerate(axes):
        for (label, run), colour in zip(runs.items(), ("tab:orange", "tab:blue")):
            s = run.sublevels[k]
            upto = s.drawn <= s.stop * (1 + 1e-12)
            ax.plot(s.drawn[upto] / s.stop, 100 * (s.area[upto] / s.exact_area[upto] - 1), color=colour, lw=1,
                    label=label)
        ax.axhspan(-0.5, 0.5, color="0.9", zorder=0)
        ax.set_title(f"sublevel {k + 1}")
        ax.set_xlabel("Q / Q at the stop")
    axes[0].set_ylabel("area drawn / law's IEZ area - 1 [%]")
    axes[0].legend(loc="lower left", fontsize=8)
    fig.suptitle(f"mass balance per increment, resolution {lay.resolution} (grey: the 0.5 % target)", fontsize=10)
    fig.savefig(path, dpi=110)
    print(f"plot: {path}")


if __name__ == "__main__":
    main()
