"""What a result was made from: the code version and content hashes of inputs."""

from __future__ import annotations

import hashlib
from functools import lru_cache
from pathlib import Path

from pipeline import __version__

PACKAGE = Path(__file__).resolve().parents[1]  # the folder of ``pipeline``
SOURCE_ROOT = PACKAGE.parent  # where ``pipeline``, ``models`` and ``migrations`` sit side by side

#: The computing code behind a scheme's results: the pure model and the analysis.
_COMPUTING = ("model/theory", "model/stats", "model/fits", "model/laws", "analysis")


@lru_cache(maxsize=1)
def code_version() -> str:
    """drawlab's version plus a digest of the computing code (theory, stats, fits, laws and the
    analysis: contours, one scheme's analysis, the comparison of laws and the held-out check).

    Any edit to that code changes the digest, so incremental runs recompute what it made.
    """
    digest = hashlib.sha256()
    for folder in _COMPUTING:
        for path in sorted((PACKAGE / folder).glob("*.py")):
            digest.update(path.name.encode())
            digest.update(path.read_bytes())
    return f"{__version__}+{digest.hexdigest()[:12]}"


def grid_sources() -> list[Path]:
    """The modules a grid file's code key covers: the grid computation and the grid files' code."""
    return [*sorted((PACKAGE / "grids").glob("*.py")), PACKAGE / "store" / "grids.py"]


def report_sources() -> list[Path]:
    """The modules and templates that draw and render the report, in the order its keys hash them."""
    report = PACKAGE / "publish" / "report"
    return [PACKAGE / "publish" / "figures.py", *sorted(report.glob("*.py")), *sorted((report / "templates").iterdir())]


def scheme_inputs_sha256(test_hashes, unit: str, laws: tuple[str, ...] | None = None) -> str:
    """What a scheme's results are made from: its tests' content hashes, the fit unit, the
    flow laws compared (None: all, ``pipeline.core.names.chosen_laws``), the code."""
    from pipeline.core.names import laws_key

    return combined_sha256(unit, laws_key(laws), code_version(), *sorted(test_hashes))


def combined_sha256(*parts: str) -> str:
    """One hash of several strings, order-sensitive, unambiguous."""
    digest = hashlib.sha256()
    for part in parts:
        digest.update(len(part).to_bytes(8, "little"))
        digest.update(part.encode())
    return digest.hexdigest()
