"""The terminal summary after `drawlab run`: a table whose columns stay apart whatever the fit unit."""

from __future__ import annotations

import re

import pytest

from pipeline.publish.tables import summary_table as _summary_table
from pipeline.publish.tables import unidentified_in_row, with_uncertainty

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
    shaky = unidentified_in_row(fit)

    def shown(name):
        return with_uncertainty(fit[name], fit[f"{name}_se"]) + (" n.i." if name in shaky else "")

    assert cells[8] == shown("beta1") and cells[5] == shown("beta") and cells[4] == shown("alpha")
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


@pytest.mark.parametrize("value, se, shown", [
    (1.434, 0.009, "1.434 ± 0.009"),  # one figure of the SE, the value to its place
    (0.548, 0.150, "0.55 ± 0.15"),  # two when the SE begins with 1 or 2
    (1.1e-4, 2.2e-4, "0.00011 ± 0.00022"),  # small, never 0.000 ± 0.000
    (1.0e-6, 6.1e-5, "1.0e-06 ± 6e-05"),  # a value that would print as 0: scientific
    (23700.0, 1.2e9, "2.4e+04 ± 1.2e+09"),
    (2.5, None, "2.5"),
    (None, 0.1, "-"),
])
def test_values_are_shown_to_their_uncertainty(value, se, shown):
    assert with_uncertainty(value, se) == shown


def test_an_unidentified_parameter_is_marked_and_explained(mm_fits):
    fit = mm_fits[0]
    shaky = dict(fit, beta1=1.1e-4, beta1_se=2.2e-4, beta1_ci_low=1e-5, beta1_ci_high=1e-3, status="suspect",
                 message="beta1 not identified: SE 2.0× its value")
    text = _summary_table([shaky], [])
    assert "0.00011 ± 0.00022 n.i." in text and "n.i.: not identified by the markers" in text
    clear = dict(fit)  # every parameter known to 10 %
    for name in ("alpha", "beta", "alpha1", "beta1", "f", "sigma"):
        clear.update({name: 1.0, f"{name}_se": 0.1, f"{name}_ci_low": 0.82, f"{name}_ci_high": 1.22})
    for name in ("p_misread", "p_lost"):
        clear.update({name: 0.0, f"{name}_se": 0.001, f"{name}_ci_low": 0.0, f"{name}_ci_high": 0.004})
    assert not unidentified_in_row(clear) and "n.i." not in _summary_table([clear], [])
