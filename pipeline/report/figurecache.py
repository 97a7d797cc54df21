"""Report figures drawn once per content: a run that changes one scheme redraws only its figures.

``fg`` stands in for ``pipeline.figures``: its ``*_figure`` functions (PNG bytes) look
their arguments up in the cache folder that ``figure_cache`` opens, and draw only on a
miss; everything else passes through. The key is a SHA-256 of the function's name, its
pickled arguments and the drawing code (``pipeline/figures.py`` and the matplotlib
version), so a change in data or code draws anew. Outside ``figure_cache``, or for
arguments that do not pickle, the figure is simply drawn.
"""

from __future__ import annotations

import contextlib
import contextvars
import functools
import hashlib
import pickle
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from pipeline import figures
from pipeline.tempfiles import write_atomic


@dataclass
class _Cache:
    folder: Path
    used: set[str] = field(default_factory=set)
    drawn: int = 0
    reused: int = 0


_CURRENT: contextvars.ContextVar[_Cache | None] = contextvars.ContextVar("figure_cache", default=None)


@functools.cache
def drawing_code_version() -> str:
    from importlib.metadata import version  # not matplotlib itself: a second of imports

    digest = hashlib.sha256(version("matplotlib").encode())
    digest.update(Path(figures.__file__).read_bytes())
    return digest.hexdigest()


def figure_key(name: str, args: tuple, kwargs: dict) -> str | None:
    """The cache key of ``figures.NAME(*args, **kwargs)``; None when the arguments do not pickle."""
    try:
        pickled = pickle.dumps((name, args, sorted(kwargs.items())), protocol=5)
    except (pickle.PicklingError, TypeError, AttributeError):
        return None
    return hashlib.sha256(drawing_code_version().encode() + pickled).hexdigest()


def _cached_call(name: str, *args, **kwargs) -> bytes:
    draw = getattr(figures, name)
    cache = _CURRENT.get()
    key = None if cache is None else figure_key(name, args, kwargs)
    if key is None:
        return draw(*args, **kwargs)
    path = cache.folder / f"{key}.png"
    cache.used.add(path.name)
    try:
        png = path.read_bytes()
        cache.reused += 1
        return png
    except OSError:
        pass
    png = draw(*args, **kwargs)
    write_atomic(path, png)
    cache.drawn += 1
    return png


class _CachedFigures:
    """``pipeline.figures`` with its ``*_figure`` functions going through the cache."""

    def __getattr__(self, name: str):
        attr = getattr(figures, name)
        if name.endswith("_figure") and callable(attr):
            return functools.partial(_cached_call, name)
        return attr


fg = _CachedFigures()


@contextlib.contextmanager
def figure_cache(folder: Path) -> Iterator[_Cache]:
    """Figures drawn inside the block are cached in ``folder``; on a clean exit the entries
    this block did not use are removed (the cache holds one report's figures)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cache = _Cache(folder)
    token = _CURRENT.set(cache)
    try:
        yield cache
    finally:
        _CURRENT.reset(token)
    for old in folder.glob("*.png"):
        if old.name not in cache.used:
            old.unlink(missing_ok=True)
