"""Report figures drawn once per content: a run that changes one scheme redraws only its figures.

``fg`` stands in for ``pipeline.publish.figures``: its ``*_figure`` functions (PNG bytes) look
their arguments up in the cache folder that ``figure_cache`` opens, and draw only on a
miss; everything else passes through. The key is a SHA-256 of the function's name, its
pickled arguments and the drawing code (``pipeline/publish/figures.py`` and the matplotlib
version), so a change in data or code draws anew. Outside ``figure_cache``, or for
arguments that do not pickle, the figure is simply drawn.

Inside ``figure_cache`` a miss is not drawn at once: the call returns a ``PendingFigure``
and the block's end draws every pending figure (``figurepool``: in worker processes when
there are enough), writes each to the cache as it comes, and fills in its ``png``;
``png_of`` gives the bytes of either kind.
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

from pipeline.core.tempfiles import write_atomic
from pipeline.publish import figures


@dataclass(eq=False)
class PendingFigure:
    """A figure the cache did not have: ``png`` is None until ``_Cache.draw_pending`` drew it."""

    name: str  # the pipeline.publish.figures function
    pickled: bytes  # its arguments, as keyed
    path: Path  # its cache file
    png: bytes | None = None


def png_of(figure: bytes | PendingFigure) -> bytes:
    """The PNG bytes of a figure, drawn at once or pending and since drawn."""
    if isinstance(figure, PendingFigure):
        if figure.png is None:
            raise RuntimeError(f"{figure.name} for {figure.path.name} was never drawn (outside figure_cache?)")
        return figure.png
    return figure


@dataclass
class _Cache:
    folder: Path
    used: set[str] = field(default_factory=set)
    drawn: int = 0
    reused: int = 0
    pending: dict[str, PendingFigure] = field(default_factory=dict)  # by cache file name
    workers: int = 0  # worker processes that drew the last pending figures (0: this process)

    def draw_pending(self) -> None:
        """Draw every pending figure, each written to the cache (atomically) as soon as it is drawn."""
        from pipeline.publish.report.figurepool import draw_jobs, worker_count

        jobs, self.pending = list(self.pending.values()), {}
        if not jobs:
            return
        self.workers = worker_count(len(jobs))
        # closing: an error or StopRun here ends the workers now, not when the traceback goes
        with contextlib.closing(draw_jobs(jobs, self.workers)) as drawn:
            for job, png in drawn:
                write_atomic(job.path, png)
                job.png = png
                self.drawn += 1


_CURRENT: contextvars.ContextVar[_Cache | None] = contextvars.ContextVar("figure_cache", default=None)


@functools.cache
def drawing_code_version() -> str:
    from importlib.metadata import version  # not matplotlib itself: a second of imports

    digest = hashlib.sha256(version("matplotlib").encode())
    digest.update(Path(figures.__file__).read_bytes())
    return digest.hexdigest()


def _pickled_call(name: str, args: tuple, kwargs: dict) -> bytes | None:
    try:
        return pickle.dumps((name, args, sorted(kwargs.items())), protocol=5)
    except (pickle.PicklingError, TypeError, AttributeError):
        return None


def figure_key(name: str, args: tuple, kwargs: dict) -> str | None:
    """The cache key of ``figures.NAME(*args, **kwargs)``; None when the arguments do not pickle."""
    pickled = _pickled_call(name, args, kwargs)
    return None if pickled is None else _key_of(pickled)


def _key_of(pickled: bytes) -> str:
    return hashlib.sha256(drawing_code_version().encode() + pickled).hexdigest()


def _cached_call(name: str, *args, **kwargs) -> bytes | PendingFigure:
    draw = getattr(figures, name)
    cache = _CURRENT.get()
    pickled = None if cache is None else _pickled_call(name, args, kwargs)
    if pickled is None:
        return draw(*args, **kwargs)
    path = cache.folder / f"{_key_of(pickled)}.png"
    cache.used.add(path.name)
    if path.name in cache.pending:  # the same figure twice in one report: drawn once
        return cache.pending[path.name]
    try:
        png = path.read_bytes()
        cache.reused += 1
        return png
    except OSError:
        pass
    cache.pending[path.name] = PendingFigure(name, pickled, path)
    return cache.pending[path.name]


class _CachedFigures:
    """``pipeline.publish.figures`` with its ``*_figure`` functions going through the cache."""

    def __getattr__(self, name: str):
        attr = getattr(figures, name)
        if name.endswith("_figure") and callable(attr):
            return functools.partial(_cached_call, name)
        return attr


fg = _CachedFigures()


@contextlib.contextmanager
def figure_cache(folder: Path) -> Iterator[_Cache]:
    """Figures asked for inside the block are cached in ``folder``; on a clean exit the
    pending ones are drawn (``_Cache.draw_pending``) and the entries this block did not use
    are removed (the cache holds one report's figures)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cache = _Cache(folder)
    token = _CURRENT.set(cache)
    try:
        yield cache
        cache.draw_pending()
    finally:
        _CURRENT.reset(token)
    for old in folder.glob("*.png"):
        if old.name not in cache.used:
            old.unlink(missing_ok=True)
