"""`drawlab init`, `drawlab ingest` and `drawlab simulate`: the database and what goes into it."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from pipeline.cli.options import DbOption


def init(db: DbOption = None) -> None:
    """Create the database, or bring it to the latest schema; nothing else."""
    from pipeline.store import db as dbmod

    url = dbmod.resolve_url(db)
    engine = dbmod.make_engine(url)
    try:
        dbmod.upgrade_to_head(engine)
    finally:
        engine.dispose()
    typer.echo(f"database at head: {dbmod.display_url(url)}")


def ingest(
    paths: Annotated[list[Path], typer.Argument(help="Test folders, or batch folders holding test folders (nested).")],
    db: DbOption = None,
    replace: Annotated[
        bool, typer.Option("--replace", help="Replace a stored test whose content changed (marks its results stale).")
    ] = False,
) -> None:
    """Validate and store recorded tests, each in its own transaction.

    A refused test is reported on stderr (test, file, line, field, reason) and recorded;
    the other tests are still stored. Plausibility warnings are printed one line each
    after their test and stored with it (view test_warning); they refuse nothing. Exit
    status 1 when anything was refused. The format: docs/format.md.
    """
    from pipeline.store import db as dbmod
    from pipeline.store.ingest import ingest_paths

    engine = dbmod.make_engine(dbmod.resolve_url(db))
    try:
        dbmod.upgrade_to_head(engine)
        outcomes = ingest_paths(
            engine, paths, replace=replace, echo=typer.echo, echo_err=lambda m: typer.echo(m, err=True)
        )
    finally:
        engine.dispose()
    refused = sum(o.status == "refused" for o in outcomes)
    raise typer.Exit(1 if refused else 0)


def simulate(
    out: Annotated[Path, typer.Argument(help="Folder to write the batch into (created if missing).")],
    preset: Annotated[str, typer.Option(help="Schemes to simulate: 'table1' (the paper's six schemes).")] = "table1",
    repetitions: Annotated[int, typer.Option(min=1, help="Tests per scheme.")] = 3,
    seed: Annotated[int, typer.Option(help="Seed of every random stream.")] = 2018,
    sigma: Annotated[float, typer.Option(min=0.0, help="Log-normal scatter of each marker's discharge.")] = 0.12,
    step_mass: Annotated[float, typer.Option(min=1e-6, help="Nominal mass of a draw step \\[kg].")] = 2.0,
    step_cv: Annotated[float, typer.Option(min=0.0, help="Log-normal scatter of a step's mass.")] = 0.05,
    scheme: Annotated[
        Optional[list[str]],
        typer.Option(
            help="Custom scheme 'dip_deg,width_mm,alpha,beta,alpha1,beta1,f,z_l' with lengths in dm "
            "(repeatable; replaces the preset)."
        ),
    ] = None,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace test folders that already exist (refused otherwise).")
    ] = False,
) -> None:
    """Write synthetic tests in the lab's format from known parameters (seeded, byte-reproducible).

    An existing test folder of the same name is never replaced without --overwrite: the
    command then writes nothing and exits with status 2.
    """
    from pipeline.labfiles import simulated
    from pipeline.model import synthetic as sim
    from pipeline.model.theory import TwoZoneParams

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
    try:
        folders = simulated.simulate_batch(out, specs, repetitions=repetitions, seed=seed, layout=layout,
                                     overwrite=overwrite)
    except simulated.ExistingTestFolder as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo(f"wrote {len(folders)} tests of {len(specs)} schemes to {out} (truth in {out / 'TRUTH.csv'})")
