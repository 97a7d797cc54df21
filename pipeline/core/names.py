"""Names that every layer speaks: scheme labels, flow-law names, default grid file names.

Free of SQLAlchemy, NumPy and SciPy, so `drawlab run --plan` can label its steps at
start-up; ``models.tables`` re-exports ``scheme_label`` as the default of ``scheme.label``.
"""

from __future__ import annotations

import re

# --- scheme labels -------------------------------------------------------------------------

#: A scheme label as users write it: dip in degrees, ore width in cm (``D55-W40``).
SCHEME_LABEL = re.compile(r"^D(\d+(?:\.\d+)?)-W(\d+(?:\.\d+)?)$", re.IGNORECASE)


def scheme_label(dip_deg: float, ore_width_m: float) -> str:
    """A scheme's short name, as in the test ids: 'D55-W40' (dip in degrees, width in cm)."""
    return f"D{dip_deg:g}-W{round(ore_width_m * 100, 6):g}"


def parse_scheme_label(text: str) -> str | None:
    """The canonical label of what a user typed (``d55-w40`` -> ``D55-W40``), None when it is
    not a label at all."""
    m = SCHEME_LABEL.match(text.strip())
    if not m:
        return None
    return scheme_label(float(m.group(1)), float(m.group(2)) / 100)


def require_scheme_label(text: str) -> str:
    """``parse_scheme_label`` for what a user gave: the canonical label, or ValueError saying
    what a label looks like. Every command that takes a scheme label goes through it."""
    label = parse_scheme_label(text)
    if label is None:
        raise ValueError(f"{text!r} is not a scheme label like D55-W40 (dip in degrees, ore width in cm, "
                         "in any case)")
    return label


def default_grid_name(dip_deg: float, width_m: float) -> str:
    """The default scene's grid file name (``pipeline.store.grids.grid_path`` puts it in its folder)."""
    width = f"{width_m:.2f}" if round(width_m, 2) == width_m else f"{width_m:g}"
    return f"drawlab_grid_dip{dip_deg:g}_width{width}m.nc"


# --- flow laws ----------------------------------------------------------------------------
# The plan and the CLI need the names at start-up; ``pipeline.model.laws`` holds the laws.

LAW_NAMES = ("two_zone", "one_zone", "kinematic", "ellipse")
DEFAULT_LAW = "two_zone"  # always fitted: it is the default fit


def chosen_laws(models: str | None) -> tuple[str, ...] | None:
    """The laws a ``--models`` value names, in LAW_NAMES order with two_zone always in;
    None for every law (no option, or all of them named). Raises ValueError naming an
    unknown law."""
    if models is None:
        return None
    names = [m.strip() for m in models.split(",") if m.strip()]
    for name in names:
        if name not in LAW_NAMES:
            raise ValueError(f"unknown law {name!r} (known: {', '.join(LAW_NAMES)})")
    chosen = tuple(n for n in LAW_NAMES if n in names or n == DEFAULT_LAW)
    return None if chosen == LAW_NAMES else chosen


def laws_key(laws: tuple[str, ...] | None) -> str:
    """The part of a scheme's inputs key that says which laws were compared."""
    return "laws:" + ",".join(LAW_NAMES if laws is None else laws)
