"""``python -m pipeline.bench``: the benchmark without the CLI (and the grid probe it runs in a
subprocess with other BLAS settings)."""

import argparse
import json
import sys
from pathlib import Path

from pipeline.bench import CASES, default_cases
from pipeline.bench.main import main

parser = argparse.ArgumentParser(description="drawlab bench: run time against error")
parser.add_argument("--quick", action="store_true")
parser.add_argument("--json", type=Path)
parser.add_argument("--out", type=Path, default=Path("out/bench"))
parser.add_argument("--case", action="append", choices=CASES)
parser.add_argument("--scale-sizes", help="the scale case's numbers of schemes, e.g. 30,100")
parser.add_argument("--grid-probe", action="store_true", help=argparse.SUPPRESS)
args = parser.parse_args()
if args.grid_probe:
    from pipeline.bench.scaling import grid_throughput

    r = grid_throughput(1000, 5)
    print(json.dumps({k: r[k] for k in ("grid_path", "plain_broadcast", "blas", "max_abs_diff")}))
    sys.exit(0)
from pipeline.bench.scale import parse_sizes  # noqa: E402

sizes = parse_sizes(args.scale_sizes) if args.scale_sizes else None
sys.exit(main(args.quick, args.json, args.out, tuple(args.case or default_cases(args.quick)), sizes))
