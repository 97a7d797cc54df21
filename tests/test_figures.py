"""Report figures drawn from awkward numbers: axes that one absurd value cannot stretch."""

from __future__ import annotations

import math

from pipeline.publish.figures import repeatability_figure, repeatability_plot, robust_limits

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def fit(repetition, alpha1, low, high):
    return {"repetition": repetition, "alpha1": alpha1, "alpha1_ci_low": low, "alpha1_ci_high": high}


def test_one_absurd_repetition_keeps_the_axis_sane_and_is_marked_at_its_edge():
    repetitions = [fit(1, 0.42, 0.38, 0.46), fit(2, 0.45, 0.40, 0.50), fit(3, 1.3e161, -2e162, 2e162)]
    pooled = fit(None, 0.43, 0.41, 0.45)
    fig = repeatability_plot("D55-W40", "dm", repetitions, pooled, {"alpha1": 0.420}, names=("alpha1",))
    (ax,) = fig.axes
    bottom, top = ax.get_ylim()
    assert 0.0 < bottom < 0.38 and 0.50 < top < 1.0  # every sane value shown, nothing stretched
    marked = [line for line in ax.lines if line.get_gid() == "outside"]
    assert len(marked) == 1 and marked[0].get_marker() == "^"
    x, y = marked[0].get_xydata()[0]
    assert x == 2.0 and y > 0.9 and marked[0].get_transform() == ax.get_xaxis_transform()  # R3's, at the top
    assert "1.3e+161" in [t.get_text() for t in ax.texts]
    assert repeatability_figure("D55-W40", "dm", repetitions, pooled, None)[:8] == PNG_MAGIC


def test_robust_limits_without_outliers_span_every_value_and_interval():
    bottom, top = robust_limits([1.0, 1.2, 0.9], [(0.5, 1.5), (1.0, 1.4)])
    assert bottom < 0.5 and top > 1.5
    bottom, top = robust_limits([0.0, 0.0], [(0.0, 0.0)])
    assert bottom < 0.0 < top and math.isfinite(bottom) and math.isfinite(top)
    bottom, top = robust_limits([1.0, float("inf"), 1.1, -1e300], [])
    assert -1.0 < bottom < 1.0 < 1.1 < top < 3.0
