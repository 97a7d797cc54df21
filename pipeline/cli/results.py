"""`drawlab grid`, `query`, `export`, `tests`, `schemes` and `report`: what users read."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from pipeline.cli.options import CatalogFormat, DbOption, scheme_label


def grid(
    scheme: Annotated[
        Optional[str], typer.Option("--scheme", metavar="LABEL", callback=scheme_label,
                                    help="Scheme label such as D55-W40 (default: every fitted scheme).")
    ] = None,
    scene: Annotated[Optional[Path], typer.Option("--scene", metavar="FILE", help="TOML file describing the grid (docs/grids.md).")] = None,
    db: DbOption = None,
    out: Annotated[Path, typer.Option("--out", metavar="DIR", help="Grids go to OUT/grids/.")] = Path("out"),
    x_count: Annotated[Optional[int], typer.Option(metavar="N", help="Cells along x (overrides the scene).")] = None,
    z_count: Annotated[Optional[int], typer.Option(metavar="N", help="Cells along z (overrides the scene).")] = None,
    variables: Annotated[
        Optional[str], typer.Option(metavar="NAMES", help="Comma-separated: log_discharge,zone,velocity_x,velocity_z,iez.")
    ] = None,
    heights: Annotated[Optional[str], typer.Option(metavar="HEIGHTS", help="Comma-separated draw heights for IEZ outlines (fit unit).")] = None,
) -> None:
    """Write the theoretical grid (CF netCDF) of fitted schemes; unchanged files are left alone."""
    from pipeline.publish.grids import grid_command

    overrides = {"x_count": x_count, "z_count": z_count}
    if variables:
        overrides["variables"] = tuple(v.strip() for v in variables.split(",") if v.strip())
    if heights:
        try:
            overrides["heights"] = tuple(float(v) for v in heights.split(","))
        except ValueError:
            raise typer.BadParameter(f"{heights!r} is not a list of numbers", param_hint="--heights") from None
    raise typer.Exit(grid_command(scheme, scene, db, out, **{k: v for k, v in overrides.items() if v is not None}))


def query(
    sql: Annotated[Optional[str], typer.Argument(metavar="SQL", help="One read-only SQL statement; omit to list the views.")] = None,
    db: DbOption = None,
    fmt: Annotated[str, typer.Option("--format", metavar="FORMAT", help="table, csv or json.")] = "table",
    timeout: Annotated[
        float, typer.Option("--timeout", min=0.0, metavar="SECONDS", help="Stop the query after this many seconds (0: no limit).")
    ] = 30.0,
) -> None:
    """Run one read-only SQL query on the results (writes, ATTACH, PRAGMA and a second statement are refused).

    Exit status 0 done, 1 the database reported an error, 2 refused or stopped at --timeout.
    """
    from pipeline.publish.query import query_command

    raise typer.Exit(query_command(sql, db, fmt, timeout_s=timeout))


def export(
    fmt: Annotated[str, typer.Option("--format", metavar="FORMAT", help="csv, parquet or netcdf.")] = "csv",
    out: Annotated[Path, typer.Option("--out", metavar="DIR", help="Exports go to OUT/export/FORMAT/.")] = Path("out"),
    db: DbOption = None,
) -> None:
    """Export fits, marker discharges, IEZ points and agreement as tidy tables, plus every grid as a netCDF group."""
    from pipeline.publish.export import export_command

    raise typer.Exit(export_command(fmt, out, db))


def tests(
    test_id: Annotated[Optional[str], typer.Argument(metavar="TEST_ID", help="One test's detail, e.g. D55-W40-R1.")] = None,
    db: DbOption = None,
    fmt: CatalogFormat = "table",
) -> None:
    """List the stored tests (markers, drawn, steps, total mass, stale, warnings), or show one test."""
    from pipeline.publish import catalog

    raise typer.Exit(catalog.catalog_command(
        lambda s: catalog.describe_test(s, test_id) if test_id else catalog.list_tests(s),
        db, fmt))


def schemes(
    label: Annotated[Optional[str], typer.Argument(
        metavar="LABEL", callback=scheme_label, help="One scheme's detail, e.g. D55-W40 (any case).")] = None,
    db: DbOption = None,
    fmt: CatalogFormat = "table",
) -> None:
    """List the schemes (tests, default fit status, z_L and its source, last analysed), or show one."""
    from pipeline.publish import catalog

    raise typer.Exit(catalog.catalog_command(
        lambda s: catalog.describe_scheme(s, label) if label else catalog.list_schemes(s),
        db, fmt))


def report(
    out: Annotated[Path, typer.Option("--out", metavar="DIR", help="The report goes to OUT/report/.")] = Path("out"),
    db: DbOption = None,
) -> None:
    """Write the HTML and Markdown report: Table 1 beside the paper, IEZ figures, residuals, provenance.

    OUT/report/report.html is self-contained (figures inline); report.md links the same
    figures in OUT/report/figures/. It also lists refused inputs, ingest warnings, suspect
    markers and skipped steps. Reads the database only.
    """
    from pipeline.publish.report import report_command

    code = report_command(out, db)
    if code == 0:  # the next run's plan need not check it again
        from pipeline.run.settle import report_written

        report_written(db, out)
    raise typer.Exit(code)
