"""Marker levels: the rows in which a lab places its markers, from recorded heights.

Pure numpy; lengths in whatever unit the heights come in.
"""

from __future__ import annotations

import numpy as np

#: Heights closer than this share of the largest gap between distinct heights are one level.
LEVEL_TOLERANCE = 0.25


def marker_levels(z) -> tuple[np.ndarray, np.ndarray]:
    """(levels, index): the marker levels [U], ascending, and each marker's level.

    A lab places markers in rows, but recorded heights may scatter about a row (measured
    positions, or a granular simulation's grains nearest the grid points): distinct heights
    closer than LEVEL_TOLERANCE of the largest gap between them form one level, stated as
    their median. Rows at exact heights are their own levels.
    """
    z = np.asarray(z, float)
    distinct, index = np.unique(np.round(z, 9), return_inverse=True)
    if distinct.size < 3:
        return distinct, index
    gaps = np.diff(distinct)
    row = np.concatenate([[0], np.cumsum(gaps > LEVEL_TOLERANCE * gaps.max())])
    if row[-1] == distinct.size - 1:  # every height its own level
        return distinct, index
    level_of = row[index]
    levels = np.array([np.median(z[level_of == k]) for k in range(row[-1] + 1)])
    return levels, level_of
