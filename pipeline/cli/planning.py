"""`drawlab forecast`, `drawlab stope` and `drawlab design`: what the fitted model says about ore and experiments."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from pipeline.cli.options import DbOption, scheme_label


def design(
    scheme: Annotated[str, typer.Option("--scheme", metavar="LABEL", callback=scheme_label,
                                        help="The scheme, e.g. D55-W40 (drawlab schemes lists them).")],
    layout: Annotated[
        Optional[list[Path]], typer.Option("--layout", metavar="FILE", help="A layout file (TOML, docs/design.md); repeatable.")
    ] = None,
    target: Annotated[
        Optional[list[str]], typer.Option("--target", metavar="NAME=REL_SE", help=(
            "A parameter and the relative standard error to reach, e.g. alpha1=0.10 for 10 %; repeatable."))
    ] = None,
    budget_markers: Annotated[
        Optional[int], typer.Option("--budget-markers", metavar="N", help="Markers a test of the greedy design may hold.")
    ] = None,
    db: DbOption = None,
    out: Annotated[Path, typer.Option("--out", metavar="DIR", help="The figure goes to OUT/design/.")] = Path("out"),
) -> None:
    """Predicted standard errors of the default fit for the layout as tested and proposed layouts.

    From the expected information of the default fit's likelihood at the scheme's fitted
    parameters (or a layout's [parameters]). Also a greedy choice of marker positions
    (D-optimal, or A-optimal on the --target parameters), the repetitions and the largest
    step mass that reach the targets. Rows in the view design_prediction; figure
    OUT/design/design_SCHEME.png. See docs/design.md.
    """
    from pipeline.publish.design import design_command

    _settled(lambda: design_command(scheme, list(layout or ()), list(target or ()), budget_markers, db, out,
                                    echo=typer.echo), db, out)


def forecast(
    scheme: Annotated[str, typer.Option("--scheme", metavar="LABEL", callback=scheme_label,
                                        help="Scheme label such as D55-W40.")],
    geometry: Annotated[
        Optional[Path], typer.Option("--geometry", metavar="FILE", help="Ore geometry TOML (docs/forecast.md); default: the scheme's band.")
    ] = None,
    db: DbOption = None,
    out: Annotated[Path, typer.Option(
        "--out", metavar="DIR", help="The netCDF goes to OUT/forecast/; an up-to-date report in OUT/report/ is renewed.")] = Path("out"),
    draws: Annotated[int, typer.Option("--draws", metavar="N", help="Points of the curves.")] = 400,
    samples: Annotated[int, typer.Option("--samples", metavar="N", help="Parameter samples for the 5/50/95 % bands (0: none).")] = 200,
    seed: Annotated[int, typer.Option("--seed", metavar="N", help="Seed of the parameter samples.")] = 0,
) -> None:
    """Ore recovery and dilution against the drawn quantity, from the scheme's default fit (docs/forecast.md)."""
    from pipeline.publish.forecast import forecast_command

    _settled(lambda: forecast_command(scheme, geometry, db, out, draws=draws, samples=samples, seed=seed,
                                      echo=typer.echo), db, out)


def stope(
    scheme: Annotated[str, typer.Option("--scheme", metavar="LABEL", callback=scheme_label,
                                        help="Scheme label such as D55-W40.")],
    layout: Annotated[Path, typer.Option("--layout", metavar="FILE", help="Stope layout TOML: ore body, sublevels, drifts (docs/stope.md).")],
    search: Annotated[
        bool, typer.Option("--search", help="Try the layout file's grid of intervals, offsets and cut-offs first.")
    ] = False,
    db: DbOption = None,
    out: Annotated[Path, typer.Option("--out", metavar="DIR", help="The netCDF and figures go to OUT/stope/.")] = Path("out"),
    samples: Annotated[int, typer.Option("--samples", metavar="N", help="Parameter samples for the 5/50/95 % bands (0: none).")] = 200,
    seed: Annotated[int, typer.Option("--seed", metavar="N", help="Seed of the parameter samples.")] = 0,
) -> None:
    """Recovery, dilution and ore left per sublevel of a stope layout, from the scheme's default fit (docs/stope.md).

    Lagrangian tracking of the ore body's material through the sublevels' draws, highest
    first, each in its drawpoint's frame; with --search, the best layout of a grid within
    the file's dilution limit. Views stope_level, stope_summary, stope_search; netCDF and
    figures in OUT/stope/.
    """
    from pipeline.publish.stope import stope_command

    _settled(lambda: stope_command(scheme, layout, db, out, do_search=search, samples=samples, seed=seed,
                                   echo=typer.echo), db, out)


def _settled(command, db, out: Path) -> None:
    """Run a command that stores rows the report shows (forecasts, stopes, design predictions)
    and exit with its code; a report under ``out`` that was up to date before is renewed, so
    the next ``drawlab run`` has nothing to do."""
    from pipeline.run.settle import renew_report, report_is_current

    current = report_is_current(db, out)
    code = command()
    if code == 0 and current:
        renew_report(db, out, echo=typer.echo)
    raise typer.Exit(code)
