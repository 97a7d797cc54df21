"""The independent reference of the forecast tests: a fine cell count.

Cells of ``cell`` [L] over a box; a cell belongs to IEZ(Q) when ln Q0 at its centre is at
most ln Q, to the ore when matplotlib's point-in-polygon test says its centre is inside.
Nothing here uses pipeline.model.forecast.
"""

from __future__ import annotations

import numpy as np
from matplotlib.path import Path as MPath

from pipeline.model.theory import log_discharge


class CellCount:
    def __init__(self, vertices, params, x_range, z_top, cell):
        xs = np.arange(x_range[0], x_range[1], cell) + 0.5 * cell
        zs = np.arange(0.0, z_top, cell) + 0.5 * cell
        x, z = np.meshgrid(xs, zs)
        self.lq0 = log_discharge(x, z, params)
        closed = np.vstack([vertices, vertices[:1]])
        self.ore = MPath(closed).contains_points(np.c_[x.ravel(), z.ravel()]).reshape(x.shape)
        self.cell_area = cell * cell
        self.x, self.z = x, z

    def areas(self, q):
        """(area of IEZ(q), area of ore inside it) per q [L**2]."""
        out = []
        for lq in np.log(np.atleast_1d(q)):
            m = self.lq0 <= lq
            out.append((m.sum() * self.cell_area, (m & self.ore).sum() * self.cell_area))
        return np.array(out).T

    def min_waste_discharge(self):
        return float(np.exp(self.lq0[~self.ore].min()))
