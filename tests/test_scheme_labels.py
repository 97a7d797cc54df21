"""One rule for scheme labels on every command: any case, normalised (``d55-w40`` is
``D55-W40``); anything else is refused in one line that says what a label looks like."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.core.names import require_scheme_label
from pipeline.model.synthetic import table1_schemes
from tests.labfiles import analysed_database
from tests.stope.layouts import band_layout


@pytest.fixture(scope="module")
def db_path(tmp_path_factory):
    return analysed_database(tmp_path_factory.mktemp("labels"), [table1_schemes()[0]], repetitions=2)


def invoke(*args: str):
    return CliRunner().invoke(app, list(args), prog_name="drawlab")


def commands(label: str, db, out, layout) -> dict[str, list[str]]:
    """Every command that takes a scheme label, quick settings."""
    return {
        "schemes": ["schemes", label, "--db", str(db)],
        "grid": ["grid", "--scheme", label, "--db", str(db), "--out", str(out), "--x-count", "20", "--z-count", "20"],
        "forecast": ["forecast", "--scheme", label, "--db", str(db), "--out", str(out), "--draws", "20",
                     "--samples", "0"],
        "design": ["design", "--scheme", label, "--db", str(db), "--out", str(out), "--budget-markers", "20"],
        "stope": ["stope", "--scheme", label, "--layout", str(layout), "--db", str(db), "--out", str(out),
                  "--samples", "0"],
    }


@pytest.mark.parametrize("command", ["schemes", "grid", "forecast", "design", "stope"])
def test_every_command_takes_a_label_in_any_case(command, db_path, tmp_path):
    layout = tmp_path / "band.toml"
    layout.write_text(band_layout(resolution=24))
    typed = invoke(*commands("d55-W40.0", db_path, tmp_path / "out", layout)[command])
    assert typed.exit_code == 0, typed.output
    assert "D55-W40" in typed.stdout and "d55" not in typed.output.lower().replace("d55-w40", "")
    if command == "schemes":  # the same page as for the label as stored
        assert typed.stdout == invoke(*commands("D55-W40", db_path, tmp_path / "out", layout)[command]).stdout


@pytest.mark.parametrize("command, name", [("schemes", "LABEL"), ("grid", "--scheme"), ("forecast", "--scheme"),
                                           ("design", "--scheme"), ("stope", "--scheme")])
def test_every_command_refuses_what_is_no_label_in_the_same_words(command, name, db_path, tmp_path):
    layout = tmp_path / "band.toml"
    layout.write_text(band_layout(resolution=24))
    result = invoke(*commands("55-40", db_path, tmp_path / "out", layout)[command])
    assert result.exit_code == 2, result.output
    assert result.stderr == (f"error: {name}: '55-40' is not a scheme label like D55-W40 (dip in degrees, ore "
                             "width in cm, in any case)\n")
    assert not (tmp_path / "out").exists()


def test_the_rule():
    assert require_scheme_label(" d55-w40 ") == "D55-W40"
    assert require_scheme_label("D55.0-W40.0") == "D55-W40"
    assert require_scheme_label("d45-w32.5") == "D45-W32.5"
    for text in ("55-40", "D55W40", "D55-W", ""):
        with pytest.raises(ValueError, match="is not a scheme label like D55-W40"):
            require_scheme_label(text)
