"""The terminal summary after `drawlab run`: a table whose columns stay apart whatever the fit unit."""

from __future__ import annotations

import re

import pytest

from pipeline.publish.tables import summary_table as _summary_table

COLUMNS = 12  # scheme, this run, status, z_L, alpha, beta, r_A, alpha1, beta1, f, r_B, sigma


@pytest.fixture(scope="module")
def mm_fits(tmp_path_factory):
    """The default fits of 55°/16 cm analysed with lengths in mm (beta1 in the thousands)."""
    from sqlalchemy.orm import Session

    from pipeline.labfiles.simulated import simulate_batch
    from pipeline.model.synthetic import table1_schemes
    from pipeline.run.plan import scheme_fit_rows
    from pipeline.store.analysis import analyse_database
    from pipeline.store.db import make_engine, upgrade_to_head
    from pipeline.store.ingest import ingest_paths

    root = tmp_path_factory.mktemp("summary")
    simulate_batch(root / "batch", [table1_schemes()[3]], repetitions=2, seed=5)
    engine = make_engine(f"sqlite:///{root / 'drawlab.db'}")
    upgrade_to_head(engine)
    ingest_paths(engine, [root / "batch"], echo=lambda _: None, echo_err=lambda _: None)
    analyse_database(engine, unit="mm", echo=lambda _: None)
    with Session(engine) as session:
        rows = scheme_fit_rows(session)
    engine.dispose()
    return rows


def body_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if re.match(r"\s*D\d\S*\s{2,}", line)]


def test_columns_stay_apart_with_values_in_the_thousands(mm_fits):
    fit = mm_fits[0]
    assert fit["length_unit"] == "mm" and fit["beta1"] > 1000  # the case that ran together
    text = _summary_table(mm_fits, [])
    assert "lengths in mm" in text and "beta [mm^(2-alpha)]" in text
    (line,) = body_lines(text)
    cells = re.split(r"\s{2,}", line.strip())
    assert len(cells) == COLUMNS, cells
    assert cells[8] == f"{fit['beta1']:.3f} ± {fit['beta1_se']:.3f}"
    assert cells[5] == f"{fit['beta']:.3f} ± {fit['beta_se']:.3f}"
    assert cells[4] == f"{fit['alpha']:.3f} ± {fit['alpha_se']:.3f}"
    assert cells[2] == fit["status"]
    header = next(line for line in text.splitlines() if line.lstrip().startswith("scheme"))
    assert len(re.split(r"\s{2,}", header.strip())) == COLUMNS


def test_a_fit_that_is_not_ok_has_its_status_and_message_below_the_table(mm_fits):
    bad = dict(mm_fits[0], status="boundary", message="alpha1 reached its lower bound 0.05")
    text = _summary_table([mm_fits[0], bad], [])
    lines = text.splitlines()
    assert [re.split(r"\s{2,}", line.strip())[2] for line in body_lines(text)] == [mm_fits[0]["status"], "boundary"]
    message = next(i for i, line in enumerate(lines) if "alpha1 reached its lower bound 0.05" in line)
    assert lines[message].startswith("D55-W16 (boundary): ")
    assert message > max(i for i, line in enumerate(lines) if line.lstrip().startswith("D55-W16  "))
