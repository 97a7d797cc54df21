"""What a result was made from: the code version and content hashes of inputs."""

from __future__ import annotations

import hashlib
from functools import lru_cache
from pathlib import Path

from pipeline import __version__

_PACKAGE = Path(__file__).resolve().parent


@lru_cache(maxsize=1)
def code_version() -> str:
    """drawlab's version plus a digest of the computing code (theory, stats, fits, laws,
    contours, the analysis, the comparison of laws and the held-out check).

    Any edit to that code changes the digest, so incremental runs recompute what it made.
    """
    digest = hashlib.sha256()
    for folder in ("theory", "stats", "fits", "laws"):
        for path in sorted((_PACKAGE / folder).glob("*.py")):
            digest.update(path.name.encode())
            digest.update(path.read_bytes())
    for name in ("contours.py", "analysis.py", "comparison.py", "validation.py"):
        digest.update((_PACKAGE / name).read_bytes())
    return f"{__version__}+{digest.hexdigest()[:12]}"


GRID_SOURCES = ("grids.py", "scene.py", "gridstore.py")  # the modules a grid file's code key covers


def report_sources() -> list[Path]:
    """The modules and templates that draw and render the report, in the order its keys hash them."""
    report = _PACKAGE / "report"
    return [_PACKAGE / "figures.py", *sorted(report.glob("*.py")), *sorted((report / "templates").iterdir())]


def scheme_inputs_sha256(test_hashes, unit: str, laws: tuple[str, ...] | None = None) -> str:
    """What a scheme's results are made from: its tests' content hashes, the fit unit, the
    flow laws compared (None: all, ``law_names.chosen_laws``), the code."""
    from pipeline.law_names import laws_key

    return combined_sha256(unit, laws_key(laws), code_version(), *sorted(test_hashes))


def combined_sha256(*parts: str) -> str:
    """One hash of several strings, order-sensitive, unambiguous."""
    digest = hashlib.sha256()
    for part in parts:
        digest.update(len(part).to_bytes(8, "little"))
        digest.update(part.encode())
    return digest.hexdigest()
