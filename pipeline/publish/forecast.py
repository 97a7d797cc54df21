"""``drawlab forecast``: compute, store and write one scheme's forecast, and say what it found."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from sqlalchemy.orm import Session

from pipeline.core.errors import UserError
from pipeline.core.names import require_scheme_label
from pipeline.model.forecast.defaults import default_geometry
from pipeline.model.forecast.geometry import GeometryError, OreGeometry, load_geometry
from pipeline.model.forecast.scheme import ForecastInputs, compute, not_finite, status_of, warnings_of
from pipeline.store.forecasts import (
    forecast_dataset,
    forecast_path,
    read_forecast_inputs,
    store_forecast,
    write_forecast_file,
)


def parse_label(scheme: str) -> str:
    """The scheme label ``--scheme`` names; UserError when it is not one."""
    try:
        return require_scheme_label(scheme)
    except ValueError as exc:
        raise UserError(f"--scheme: {exc}") from None


def load_geometry_option(path: Path | None, inputs: ForecastInputs) -> OreGeometry:
    """The ``--geometry`` file, or the scheme's default geometry; refusals as one-line UserErrors."""
    if path is None:
        return default_geometry(inputs.dip_deg, inputs.ore_width_m)
    if not Path(path).is_file():
        raise UserError(f"--geometry: {path} is not a file")
    try:
        return load_geometry(path)
    except GeometryError as exc:
        raise UserError(f"{path}: {exc}") from None


def forecast_command(scheme: str, geometry: Path | None, db: str | None, out: Path, *, draws: int, samples: int,
                     seed: int, echo=print) -> int:
    """``drawlab forecast``: compute, store and write one scheme's forecast; the exit status."""
    from pipeline.store import db as dbmod

    if draws < 2:
        raise UserError(f"--draws must be at least 2, got {draws}")
    if samples < 0:
        raise UserError(f"--samples must be 0 or more, got {samples}")
    if not 0 <= seed < 2**31:
        raise UserError(f"--seed must be between 0 and {2**31 - 1}, got {seed}")
    label = parse_label(scheme)
    engine = dbmod.make_engine(dbmod.resolve_url(db))
    try:
        dbmod.upgrade_to_head(engine)
        with Session(engine) as session:
            inputs = read_forecast_inputs(session, label)
            geom = load_geometry_option(geometry, inputs)
            fc = compute(inputs, geom, draws=draws, samples=samples, seed=seed)
            if bad := not_finite(fc):  # the model overflowed somewhere: say so, store nothing
                print(f"error: {label} on geometry {geom.name}: {bad}; nothing stored", file=sys.stderr)
                return 1
            store_forecast(session, inputs, geom, fc, samples=samples, seed=seed)
            session.commit()
            warnings = warnings_of(inputs, geom, fc)
            status, message = status_of(inputs, fc, samples, warnings)
        path = write_forecast_file(forecast_dataset(inputs, geom, fc), forecast_path(out, label, geom.name))
        dbmod.checkpoint(engine)
    finally:
        engine.dispose()
    u = inputs.length_unit
    e = fc.dilution_entry
    echo(f"{label} on geometry {geom.name} ({u}): ore area {fc.ore_area:.4g} {u}2; "
         f"dilution entry at Q = {e.drawn:.4g} {u}2 ({e.drawn * inputs.kg_per_drawn:.4g} kg)")
    if math.isfinite(fc.stop_drawn):
        echo(f"stop (waste fraction {fc.cutoff:g}) at Q = {fc.stop_drawn:.4g} {u}2 "
             f"({fc.stop_drawn * inputs.kg_per_drawn:.4g} kg): recovery {fc.recovery_at_stop:.3f}, "
             f"dilution {fc.dilution_at_stop:.3f}")
    for line in warnings:
        echo(f"warning: {line}")
    echo(f"status {status}{': ' + message if message else ''}")
    echo(f"wrote {path}")
    return 0
