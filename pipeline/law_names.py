"""The flow laws' names and the ``--models`` choice, without importing the laws (no SciPy).

The plan and the CLI need them at start-up; ``pipeline.laws`` holds the laws themselves.
"""

from __future__ import annotations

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
