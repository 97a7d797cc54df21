"""The `drawlab` command line: a thin shell over the pipeline's functions."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from pipeline import __version__

app = typer.Typer(
    help=(
        "drawlab: ingest isolated draw tests, fit the two-zone stochastic-medium model, "
        "and publish the results.\n\nEvery command that touches the database brings it to "
        "the latest schema first. The database is `sqlite:///drawlab.db` in the working "
        "directory unless --db or the DRAWLAB_DB environment variable says otherwise."
    ),
    no_args_is_help=True,
    add_completion=False,
)

DbOption = Annotated[
    Optional[str],
    typer.Option("--db", help="SQLAlchemy database URL (default: $DRAWLAB_DB or sqlite:///drawlab.db)."),
]


def _version(value: bool) -> None:
    if value:
        typer.echo(f"drawlab {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    """drawlab command line."""


@app.command()
def init(db: DbOption = None) -> None:
    """Create the database, or bring it to the latest schema; nothing else."""
    from pipeline import db as dbmod

    url = dbmod.resolve_url(db)
    engine = dbmod.make_engine(url)
    dbmod.upgrade_to_head(engine)
    typer.echo(f"database at head: {dbmod.display_url(url)}")


@app.command()
def ingest(
    paths: Annotated[list[Path], typer.Argument(help="Test folders, or batch folders holding test folders (nested).")],
    db: DbOption = None,
    replace: Annotated[
        bool, typer.Option("--replace", help="Replace a stored test whose content changed (marks its results stale).")
    ] = False,
) -> None:
    """Validate and store recorded tests, each in its own transaction.

    A refused test is reported on stderr (test, file, line, field, reason) and recorded;
    the other tests are still stored. Exit status 1 when anything was refused.
    """
    from pipeline import db as dbmod
    from pipeline.ingest import ingest_paths

    engine = dbmod.make_engine(dbmod.resolve_url(db))
    dbmod.upgrade_to_head(engine)
    outcomes = ingest_paths(engine, paths, replace=replace, echo=typer.echo, echo_err=lambda m: typer.echo(m, err=True))
    refused = sum(o.status == "refused" for o in outcomes)
    raise typer.Exit(1 if refused else 0)


FitUnitOption = Annotated[
    str, typer.Option("--fit-unit", help="Length unit the model parameters are fitted and stated in: mm|cm|dm|m.")
]


def _summary_table(rows: list[dict], outcomes) -> str:
    """A Table 1-like summary of the stored default fits (rows of the scheme_fit view)."""
    status = {(round(o.dip_deg, 6), round(o.ore_width_m, 6)): o.status for o in outcomes}
    head = (f"{'scheme':<10}{'this run':<10}{'fit':<9}{'z_L':>7} {'':<4}{'alpha':>14}{'beta':>14}{'r_A':>6}"
            f"{'alpha1':>14}{'beta1':>14}{'f':>14}{'r_B':>6}{'sigma':>7}")
    units = sorted({r["length_unit"] for r in rows}) or ["-"]
    lines = [f"fitted parameters (lengths in {', '.join(units)}; value+-standard error):", head, "-" * len(head)]

    def pm(row, name):
        v, se = row[name], row[f"{name}_se"]
        if v is None:
            return f"{'-':>14}"
        return f"{v:8.3f}+-{se:<5.3f}" if se is not None else f"{v:8.3f}{'':7}"

    def num(v, fmt):
        return format(v, fmt) if v is not None else f"{'-':>{fmt[:-4] or 6}}"

    for r in rows:
        label = f"D{r['dip_deg']:g}-W{r['ore_width_m'] * 100:g}"
        ran = status.get((round(r["dip_deg"], 6), round(r["ore_width_m"], 6)), "-")
        src = "est" if r["z_l_source"] == "estimated" else "rec"
        lines.append(
            f"{label:<10}{ran:<10}{r['status']:<9}{num(r['z_l'], '7.3f')} {src:<4}{pm(r, 'alpha')}{pm(r, 'beta')}"
            f"{num(r['r_a'], '6.3f')}{pm(r, 'alpha1')}{pm(r, 'beta1')}{pm(r, 'f')}{num(r['r_b'], '6.3f')}"
            f"{num(r['sigma'], '7.3f')}"
        )
        if r["status"] != "ok":
            lines.append(f"{'':<10}{r['message']}")
    lines.append("z_L: rec = mean of the tests' recorded z_demarcation, est = estimated from the markers")
    return "\n".join(lines)


@app.command()
def run(
    data: Annotated[Path, typer.Option("--data", help="Folder of test folders to ingest.")] = Path("sample_data"),
    db: DbOption = None,
    out: Annotated[Path, typer.Option("--out", help="Folder for files the run writes.")] = Path("out"),
    replace: Annotated[bool, typer.Option("--replace", help="Replace stored tests whose content changed.")] = False,
    fit_unit: FitUnitOption = "dm",
    force: Annotated[bool, typer.Option("--force", help="Re-analyse schemes even if their inputs are unchanged.")] = False,
) -> None:
    """The main job: ingest DATA, then fit every scheme whose tests changed, and summarise.

    Exit status 1 when any test was refused or any scheme's analysis failed.
    """
    from pipeline import db as dbmod
    from pipeline.analysis import analyse_database
    from pipeline.fits import DEFAULT_METHOD
    from pipeline.fits.observations import LENGTH_UNITS_M
    from pipeline.ingest import ingest_paths

    if fit_unit not in LENGTH_UNITS_M:
        raise typer.BadParameter(f"{fit_unit!r} is not one of {', '.join(LENGTH_UNITS_M)}", param_hint="--fit-unit")
    if not data.exists():
        typer.echo(f"error: data folder {data} does not exist (give one with --data)", err=True)
        raise typer.Exit(2)
    url = dbmod.resolve_url(db)
    engine = dbmod.make_engine(url)
    dbmod.upgrade_to_head(engine)
    typer.echo(f"database: {dbmod.display_url(url)}")
    typer.echo(f"ingest {data}:")
    outcomes = ingest_paths(engine, [data], replace=replace, echo=lambda m: typer.echo("  " + m),
                            echo_err=lambda m: typer.echo("  " + m, err=True))
    refused = sum(o.status == "refused" for o in outcomes)
    typer.echo(f"analyse (method {DEFAULT_METHOD} and paper, lengths in {fit_unit}):")
    results = analyse_database(engine, unit=fit_unit, force=force, echo=lambda m: typer.echo("  " + m))
    from pipeline.analysis import default_fits

    typer.echo(_summary_table(default_fits(engine), results))
    failed = [r for r in results if r.status == "failed"]
    ran = sum(r.status == "ran" for r in results)
    skipped = sum(r.status == "skipped" for r in results)
    typer.echo(f"done: {ran} schemes analysed, {skipped} unchanged, {len(failed)} failed, {refused} tests refused. "
               f"Query the results with SQL, e.g. SELECT * FROM scheme_fit (views: docs/views.md).")
    raise typer.Exit(1 if refused or failed else 0)


@app.command()
def simulate(
    out: Annotated[Path, typer.Argument(help="Folder to write the batch into (created if missing).")],
    preset: Annotated[str, typer.Option(help="Schemes to simulate: 'table1' (the paper's six schemes).")] = "table1",
    repetitions: Annotated[int, typer.Option(min=1, help="Tests per scheme.")] = 3,
    seed: Annotated[int, typer.Option(help="Seed of every random stream.")] = 2018,
    sigma: Annotated[float, typer.Option(min=0.0, help="Log-normal scatter of each marker's discharge.")] = 0.12,
    step_mass: Annotated[float, typer.Option(min=1e-6, help="Nominal mass of a draw step [kg].")] = 2.0,
    step_cv: Annotated[float, typer.Option(min=0.0, help="Log-normal scatter of a step's mass.")] = 0.05,
    scheme: Annotated[
        Optional[list[str]],
        typer.Option(
            help="Custom scheme 'dip_deg,width_mm,alpha,beta,alpha1,beta1,f,z_l' with lengths in dm "
            "(repeatable; replaces the preset)."
        ),
    ] = None,
) -> None:
    """Write synthetic tests in the lab's format from known parameters (seeded, byte-reproducible)."""
    from pipeline import simulate as sim
    from pipeline.theory import TwoZoneParams

    if scheme:
        specs = []
        for text in scheme:
            try:
                d, w, a, b, a1, b1, f, zl = (float(v) for v in text.split(","))
                specs.append(sim.SchemeSpec(d, w, TwoZoneParams(a, b, a1, b1, f, zl, d)))
            except ValueError as exc:
                raise typer.BadParameter(f"{text!r}: {exc}", param_hint="--scheme") from None
    elif preset == "table1":
        specs = sim.table1_schemes()
    else:
        raise typer.BadParameter(f"unknown preset {preset!r} (known: table1)", param_hint="--preset")
    layout = sim.with_layout(sim.Layout(), sigma=sigma, step_mass_kg=step_mass, step_mass_cv=step_cv)
    folders = sim.simulate_batch(out, specs, repetitions=repetitions, seed=seed, layout=layout)
    typer.echo(f"wrote {len(folders)} tests of {len(specs)} schemes to {out} (truth in {out / 'TRUTH.csv'})")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
