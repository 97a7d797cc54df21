"""The design figure: every legend inside the figure, whatever the panels' shapes."""

from __future__ import annotations

import numpy as np

from pipeline.model.design.information import ModelPoint
from pipeline.model.design.proposals import Proposal
from pipeline.model.synthetic import table1_schemes
from pipeline.publish.design import design_plot
from pipeline.publish.figures import png_bytes

SPEC = table1_schemes()[0]
POINT = ModelPoint(SPEC.params, 0.12)


def proposal(name: str, half_width: float, top: float, levels: int) -> Proposal:
    z = np.repeat(np.linspace(0.5, top, levels), 9)
    x = np.tile(np.linspace(-half_width, half_width, 9), levels) + np.where(z > SPEC.params.z_l, (z - SPEC.params.z_l) * SPEC.params.cot_dip, 0)
    return Proposal(name, None, POINT, x.size, 2, 1.0, positions=(x, z))


def test_every_legend_lies_inside_the_figure():
    # panels of different shapes, as the as-tested layout, a layout file and the greedy design give
    proposals = [proposal("as_tested", 4.5, 6.0, 12), proposal("fine", 3.0, 6.0, 23), proposal("greedy:fine", 1.0, 6.0, 23)]
    fig = design_plot(proposals, "D55-W40", ore_width=4.0)
    assert png_bytes(fig)[:4] == b"\x89PNG"  # where the PNG has them: a second draw may move them
    legends = [*fig.legends, *(ax.get_legend() for ax in fig.axes if ax.get_legend() is not None)]
    assert legends
    box = fig.bbox
    for legend in legends:
        extent = legend.get_window_extent()
        assert box.x0 - 0.5 <= extent.x0 and extent.x1 <= box.x1 + 0.5, (extent, box)
        assert box.y0 - 0.5 <= extent.y0 and extent.y1 <= box.y1 + 0.5, (extent, box)
