"""The report's held-out sentence, quantile-residual figure and the preferred law's IEZ outline."""

from __future__ import annotations

import numpy as np

from pipeline.model.synthetic import table1_schemes
from pipeline.publish import figures as fg
from pipeline.publish.report import build_report
from pipeline.analysis.outlines import preferred_outlines
from tests.labfiles import analysed_database


def test_the_report_states_the_heldout_check_and_draws_quantile_residuals(tmp_path):
    db = analysed_database(tmp_path, [table1_schemes()[0]], repetitions=2)
    _, md_path = build_report(f"sqlite:///{db}", tmp_path / "out" / "report")
    md = md_path.read_text()
    assert "Held-out check (leave one repetition out): two_zone: the 90 % predictive interval covers" in md
    assert "(2 folds)" in md and "randomized quantile residuals of the pooled fit" in md
    assert (tmp_path / "out" / "report" / "figures" / "residuals_D55-W40.png").stat().st_size > 10_000


def test_the_preferred_laws_outline_is_its_ellipse_and_is_drawn():
    eps = 0.8
    law = dict(model="ellipse", unit="dm", estimate={"epsilon": eps, "sigma": 0.1})
    out = preferred_outlines(law, [3.0], "dm")
    z, right = out[3.0]["z"], out[3.0]["x_right"]
    # the draw body's geometry: x^2 = (H - z)(1 - eps^2) z (docs/laws.md), not the law's code
    assert np.allclose(right**2, (3.0 - z) * (1 - eps**2) * z, rtol=1e-9, atol=1e-12)
    assert np.allclose(out[3.0]["x_left"], -right)
    assert preferred_outlines(dict(law, unit="cm"), [3.0], "dm") is None  # another unit: not drawn
    theory = {3.0: {"z": z, "x_left": -0.5 * right, "x_right": 0.5 * right}}
    plain = fg.iez_figure("t", 90.0, 1.0, "dm", {}, theory)
    both = fg.iez_figure("t", 90.0, 1.0, "dm", {}, theory, alternative=("ellipse", out))
    assert both[:8] == b"\x89PNG\r\n\x1a\n" and both != plain
