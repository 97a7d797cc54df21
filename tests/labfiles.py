"""Write small, valid test folders (docs/format.md) for the tests; override anything.

``write_test_folder(tmp_path, dip_deg=60.0)`` writes ``tmp_path/D55-W40-R1/`` with the
three files. A metadata override of ``None`` deletes the key; ``Raw("...")`` is written
into test.toml verbatim. ``markers``/``draws`` replace the rows; ``*_text`` replace a
whole file (bytes are written as they are).
"""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path
from typing import Any


class Raw(str):
    """A test.toml value written verbatim (e.g. ``Raw('"55"')`` or ``Raw("nan")``)."""


DEFAULT_META: dict[str, Any] = {
    "test_id": "D55-W40-R1",
    "dip_deg": 55.0,
    "ore_width": 400.0,
    "repetition": 1,
    "length_unit": "mm",
    "mass_unit": "kg",
    "bulk_density_kg_m3": 1841.0,
    "model_thickness": 300.0,
    "repose_angle_deg": 33.4,
    "scale": 25,
    "date": dt.date(2018, 5, 14),
    "z_demarcation": 250.0,
    "drawpoint_width": 120.0,
    "operator": "A. Tester",
    "notes": "written by tests/labfiles.py",
}


def default_markers(n_markers: int = 12, n_steps: int = 6) -> list[tuple[str, float, float, int | None]]:
    """Markers on a grid; every third one is never drawn, the others in steps 1..n_steps."""
    rows = []
    for i in range(n_markers):
        step = None if i % 3 == 2 else 1 + (i % n_steps)
        rows.append((f"L{i // 10 + 1:02d}-M{i % 10 + 1:02d}", -300.0 + 15.0 * i, 50.0 + 10.0 * (i % 10), step))
    return rows


def default_draws(n_steps: int = 6) -> list[tuple[int, float]]:
    return [(step, round(2.0 + 0.01 * step, 3)) for step in range(1, n_steps + 1)]


def toml_value(value: Any) -> str:
    if isinstance(value, Raw):
        return str(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, (dt.date, int)):
        return value.isoformat() if isinstance(value, dt.date) else str(value)
    if isinstance(value, float):
        return repr(value)
    raise TypeError(f"no TOML rendering for {value!r}")


def render_toml(meta: dict[str, Any]) -> str:
    return "".join(f"{key} = {toml_value(value)}\n" for key, value in meta.items() if value is not None)


def render_csv(header: list[str], rows: list[tuple]) -> str:
    lines = [",".join(header)]
    lines += [",".join("" if v is None else str(v) for v in row) for row in rows]
    return "\n".join(lines) + "\n"


def write_test_folder(
    directory: Path,
    name: str | None = None,
    *,
    markers: list[tuple] | None = None,
    draws: list[tuple] | None = None,
    toml_text: str | bytes | None = None,
    markers_text: str | bytes | None = None,
    draws_text: str | bytes | None = None,
    **meta_overrides: Any,
) -> Path:
    """Write one test folder under ``directory`` and return its path."""
    meta = {**DEFAULT_META, **meta_overrides}
    for key in [k for k, v in meta.items() if v is None]:
        del meta[key]
    folder = Path(directory) / (name or str(meta.get("test_id", "no-test-id")))
    folder.mkdir(parents=True, exist_ok=True)
    contents = {
        "test.toml": render_toml(meta) if toml_text is None else toml_text,
        "markers.csv": render_csv(["marker_id", "x0", "z0", "step"], markers or default_markers())
        if markers_text is None
        else markers_text,
        "draws.csv": render_csv(["step", "mass"], draws or default_draws()) if draws_text is None else draws_text,
    }
    for file_name, content in contents.items():
        data = content if isinstance(content, bytes) else content.encode()
        (folder / file_name).write_bytes(data)
    return folder


def write_batch(
    directory: Path, n_tests: int, n_markers: int = 12, n_steps: int = 6, id_prefix: str = ""
) -> list[Path]:
    """Write ``n_tests`` valid tests (distinct ids; 3 widths x up to 10 dips) under ``directory``."""
    folders = []
    for i in range(n_tests):
        dip, width, rep = 40.0 + 5.0 * (i // 6 % 10), 200.0 + 100.0 * (i // 2 % 3), 1 + i % 2
        test_id = f"{id_prefix}D{dip:.0f}-W{width / 10:.0f}-R{rep}-{i:04d}"
        folders.append(
            write_test_folder(
                directory,
                test_id=test_id,
                dip_deg=dip,
                ore_width=width,
                repetition=rep,
                markers=default_markers(n_markers, n_steps),
                draws=default_draws(n_steps),
            )
        )
    return folders


def analysed_database(root: Path, schemes, *, extra_paths=(), repetitions: int = 2, seed: int = 5) -> Path:
    """A SQLite file under ``root`` with simulated tests of ``schemes`` ingested and analysed.

    ``extra_paths`` are ingested too (e.g. a missing folder, to record a refusal).
    """
    from pipeline.labfiles.simulated import simulate_batch
    from pipeline.store.analysis import analyse_database
    from pipeline.store.db import make_engine, upgrade_to_head
    from pipeline.store.ingest import ingest_paths

    def quiet(_):
        pass

    simulate_batch(root / "batch", list(schemes), repetitions=repetitions, seed=seed)
    path = root / "drawlab.db"
    engine = make_engine(f"sqlite:///{path}")
    upgrade_to_head(engine)
    ingest_paths(engine, [root / "batch", *extra_paths], echo=quiet, echo_err=quiet)
    analyse_database(engine, echo=quiet)
    engine.dispose()
    return path
