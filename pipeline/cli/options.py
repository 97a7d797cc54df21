"""Options that several commands share."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

DbOption = Annotated[
    Optional[str],
    typer.Option("--db", help="SQLAlchemy database URL (default: $DRAWLAB_DB or sqlite:///drawlab.db)."),
]


FitUnitOption = Annotated[
    str, typer.Option("--fit-unit", help="Length unit the model parameters are fitted and stated in: mm|cm|dm|m.")
]


CatalogFormat = Annotated[str, typer.Option("--format", help="table, csv or json.")]
