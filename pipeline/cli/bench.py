"""`drawlab bench`: run time against error."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer


def bench(
    quick: Annotated[bool, typer.Option("--quick", help="A short run of every case but the pipeline: under a minute on 2 cores at load 3.")] = False,
    case: Annotated[
        Optional[list[str]],
        typer.Option("--case", metavar="NAME", help="Run only this case (repeatable): discharge, outline, fit, scaling, pipeline, forecast, design, "
                     "and, only when asked, scale (minutes of drawlab runs on 30 and 100 simulated schemes) and dem "
                     "(the DEM twin on LAMMPS: wall time at 1,000/4,000/10,000 grains, ~25 min; --quick ~2 min)."),
    ] = None,
    json_path: Annotated[Optional[Path], typer.Option("--json", metavar="FILE", help="Write the rows as JSON here.")] = None,
    out: Annotated[Path, typer.Option("--out", metavar="DIR", help="Folder for the PNG plots.")] = Path("out/bench"),
    scale_sizes: Annotated[Optional[str], typer.Option(
        "--scale-sizes", metavar="N,N", help="The scale case's numbers of schemes, e.g. 30,100 (--quick: 6,12).")] = None,
) -> None:
    """Benchmark run time against error: discharge, outline, fit, scaling, and the pipeline's runs.

    Tables go to the terminal, the rows to OUT/bench.json (or --json) and one plot per case
    to OUT/bench_CASE.png; OUT is out/bench unless --out says otherwise. The pipeline case
    (cold, no-op and one changed test, each a whole `drawlab run`) takes a few minutes, so
    --quick leaves it out unless --case pipeline asks for it.
    """
    from pipeline.bench import CASES, default_cases
    from pipeline.bench.main import main as bench_main
    from pipeline.bench.scale import parse_sizes
    from pipeline.core.errors import UserError

    unknown = [c for c in case or () if c not in CASES]
    if unknown:
        raise UserError(f"--case {unknown[0]!r} is not one of {', '.join(CASES)}")
    try:
        sizes = parse_sizes(scale_sizes) if scale_sizes else None
    except ValueError as exc:
        raise UserError(f"--scale-sizes: {exc}") from None
    cases = tuple(case) if case else default_cases(quick)
    raise typer.Exit(bench_main(quick=quick, json_path=json_path, out=out, cases=cases, scale_sizes=sizes))
