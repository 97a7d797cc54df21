"""``drawlab grid``: write the theoretical grids of fitted schemes, and say what was written."""

from __future__ import annotations

import sys
from pathlib import Path

from pipeline.core.names import require_scheme_label
from pipeline.grids.scene import SceneError
from pipeline.store.grids import read_all_inputs, write_default_grids


def grid_command(scheme: str | None, scene_file: Path | None, db: str | None, out: Path,
                 **scene_overrides) -> int:
    """``drawlab grid [--scheme D55-W40] [--scene FILE]``: write the grids; the exit status.

    ``scheme`` is a label (dip in degrees, width in cm); None: every scheme. The scene is
    each scheme's default scene, updated by ``scene_file`` and ``scene_overrides`` (Scene
    field names, e.g. x_count=1000; None values ignored). Exit status 0 when every grid was
    written or unchanged, 1 when a grid failed or the scheme has no usable fit, 2 for
    usage errors (unknown scheme, bad scene).
    """
    from pipeline.store import db as dbmod

    def err(message: str) -> None:
        print(f"error: {message}", file=sys.stderr)

    try:
        label = None if scheme is None else require_scheme_label(scheme)
    except ValueError as exc:
        err(f"--scheme: {exc}")
        return 2
    if scene_file is not None and not Path(scene_file).is_file():
        err(f"scene file {scene_file} does not exist")
        return 2
    engine = dbmod.make_engine(dbmod.resolve_url(db))
    try:
        dbmod.upgrade_to_head(engine)
        known = [i.label for i in read_all_inputs(engine)]
        wanted = None
        if scheme is not None:
            wanted = [label]
            if wanted[0] not in known:
                err(f"no scheme {scheme} in the database (known: {', '.join(known) or 'none; run drawlab run first'})")
                return 2
        elif not known:
            err("no schemes in the database (run drawlab run first)")
            return 1
        try:
            outcomes = write_default_grids(engine, out, scene_file=scene_file, scene_overrides=scene_overrides,
                                           labels=wanted)
        except SceneError as exc:
            err(str(exc))
            return 2
    finally:
        engine.dispose()
    bad = [o for o in outcomes if o.status == "failed" or (scheme is not None and o.status == "skipped-no-fit")]
    return 1 if bad else 0
