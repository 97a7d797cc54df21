"""One rule turns drawn mass into discharge: the SQL view applies the same one as the code."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from sqlalchemy import text

from pipeline.core.units import LENGTH_UNITS, LENGTH_UNITS_M, discharge_m2
from pipeline.store.analysis import load_scheme, scheme_ids
from pipeline.store.db import session_factory
from pipeline.store.ingest import ingest_paths

SAMPLE = Path(__file__).resolve().parents[1] / "sample_data"


def test_length_tables_are_one_table():
    assert LENGTH_UNITS_M == {"mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "m": 1.0}
    assert all(LENGTH_UNITS_M[u] * LENGTH_UNITS[u] == 1.0 for u in LENGTH_UNITS)


def test_the_view_and_the_code_give_each_marker_the_same_discharge(engine):
    quiet = lambda _m: None  # noqa: E731
    folders = sorted(p for p in SAMPLE.iterdir() if (p / "test.toml").is_file())[:2]
    ingest_paths(engine, folders, echo=quiet, echo_err=quiet)
    with session_factory(engine)() as session:
        rows = session.execute(text(
            "SELECT md.mass_lo_kg, md.mass_hi_kg, md.q_lo_m2, md.q_hi_m2, t.bulk_density_kg_m3, t.model_thickness_m "
            "FROM marker_discharge md JOIN test t ON t.test_id = md.test_id")).all()
        assert len(rows) > 100
        lo, hi, q_lo, q_hi, rho, thick = (np.array([np.nan if v is None else v for v in c], float) for c in zip(*rows))
        np.testing.assert_allclose(q_lo, discharge_m2(lo, rho, thick), rtol=2e-16, atol=0)
        drawn = np.isfinite(hi)
        assert drawn.any() and not drawn.all()
        np.testing.assert_allclose(q_hi[drawn], discharge_m2(hi[drawn], rho[drawn], thick[drawn]), rtol=2e-16, atol=0)
        # the fits' draw schedules (code) end where the view's undrawn markers begin (SQL)
        data = load_scheme(session, scheme_ids(session)[0], "m")
        undrawn = ~data.observations.drawn
        schedule_end = np.array([data.observations.ln_cum[t][-1] for t in data.observations.test_index[undrawn]])
        np.testing.assert_allclose(data.observations.ln_lo[undrawn], schedule_end, rtol=0, atol=1e-12)
