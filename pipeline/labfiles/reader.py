"""Reader and validator of the lab's test folders (see docs/format.md); pure, no database.

``read_test_folder(path)`` returns a ``TestRecord`` in SI units (lengths in m, masses in
kg, angles in degrees) or raises ``RecordError`` naming the file, line and field of the
first problem. Nothing else escapes for bad input. ``find_test_folders(paths)`` walks
batch folders (nested) and yields the test folders in them.
"""

from __future__ import annotations

import csv
import datetime as dt
import difflib
import hashlib
import math
import re
import tomllib
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pipeline.core.units import LENGTH_UNITS, MASS_UNITS  # divisors to metres / kilograms

if TYPE_CHECKING:  # numpy loads when a folder is read, not for the walk and hashes (`drawlab run --plan`)
    import numpy as np

TEST_FILE = "test.toml"
MARKERS_FILE = "markers.csv"
DRAWS_FILE = "draws.csv"
#: The three files of a test, in the order their bytes enter ``content_sha256``.
TEST_FILES = (TEST_FILE, MARKERS_FILE, DRAWS_FILE)

ID_MAX_LENGTH = 100  # same as models.tables.ID_MAX_LENGTH (kept free of a models import)
MAX_REPETITION = 1_000_000

MARKER_COLUMNS = ("marker_id", "x0", "z0", "step")
DRAW_COLUMNS = ("step", "mass")
_SPACES = frozenset(" \t\f\v")
#: Column separators a CSV file may use, with the names messages give them.
DELIMITERS = {",": "comma", ";": "semicolon", "\t": "tab"}
#: What people write in the step column of markers.csv for "never drawn" (instead of nothing).
_UNDRAWN_WORDS = frozenset({"na", "n/a", "nan", "none", "null", "-", "--", "never", "not drawn", "undrawn"})
_UNDRAWN_HINT = "leave the cell empty for a marker that was never drawn"
FORMAT_DOC = "docs/format.md"


class RecordError(ValueError):
    """A test folder that does not follow the lab's format.

    ``str()`` is one line: ``D55-W40-R1: markers.csv line 14, field z0: 'abc' is not a number``
    (the folder path stands in for the test id when that is not known).
    """

    def __init__(
        self,
        path: Path | str,
        file: str | None,
        line: int | None,
        field: str | None,
        reason: str,
        test_id: str | None = None,
    ) -> None:
        self.path = Path(path)
        self.file = file
        self.line = line
        self.field = field
        self.reason = reason
        self.test_id = test_id
        super().__init__(str(self))

    def __reduce__(self):  # picklable, e.g. across processes
        return type(self), (self.path, self.file, self.line, self.field, self.reason, self.test_id)

    def __str__(self) -> str:
        where = self.file or ""
        if self.line is not None:
            where += f" line {self.line}"
        if self.field is not None:
            where += f"{',' if where else ''} field {self.field}"
        label = self.test_id or str(self.path)
        reason = " ".join(self.reason.split())  # always one line
        return f"{label}: {where.strip()}: {reason}" if where else f"{label}: {reason}"


@dataclass(frozen=True, eq=False)
class TestRecord:
    """One test read from its folder, in SI units. Marker arrays share one index."""

    __test__ = False  # not a pytest test class

    path: Path
    test_id: str
    dip_deg: float
    ore_width_m: float
    repetition: int
    length_unit: str  # the unit the files use (values below are converted)
    mass_unit: str
    bulk_density_kg_m3: float
    model_thickness_m: float
    repose_angle_deg: float
    scale: float
    date: dt.date
    z_demarcation_m: float | None
    drawpoint_width_m: float | None
    operator: str | None
    notes: str | None
    marker_ids: list[str]
    x0_m: np.ndarray  # m
    z0_m: np.ndarray  # m, > 0
    marker_steps: list[int | None]  # draw step that discharged the marker; None: never drawn
    marker_extra: list[dict[str, str]] | None  # unrecognised columns, per marker
    draw_mass_kg: np.ndarray  # kg drawn in step i + 1
    cumulative_mass_kg: np.ndarray  # kg drawn in steps 1 .. i + 1
    draw_extra: list[dict[str, str]] | None  # unrecognised columns, per step
    content_sha256: str  # see content_sha256()
    # the physical model's box (optional keys; x from the drawpoint's centre line), m
    model_x_min_m: float | None = None
    model_x_max_m: float | None = None
    model_height_m: float | None = None
    # the ore body's walls: x of each wall line at the drawpoint's level, m; each rises at dip_deg
    footwall_x0_m: float | None = None
    hanging_wall_x0_m: float | None = None
    marker_lines: list[int] | None = None  # line of each marker in markers.csv
    draw_lines: list[int] | None = None  # line of each step (in step order) in draws.csv

    @property
    def n_markers(self) -> int:
        return len(self.marker_ids)

    @property
    def n_drawn(self) -> int:
        return self.n_markers - self.marker_steps.count(None)

    @property
    def n_steps(self) -> int:
        return len(self.draw_mass_kg)


# --- walking batches ----------------------------------------------------------------


def is_test_folder(path: Path) -> bool:
    """A folder holding any of the three files is a test (a missing one is then reported)."""
    return path.is_dir() and any((path / name).exists() for name in TEST_FILES)


def find_test_folders(paths: Iterable[Path | str]) -> Iterator[Path]:
    """Yield every test folder in ``paths`` (tests or batches, nested), each once, sorted.

    A path naming one of the three files stands for its folder. Hidden folders are
    skipped; a path that does not exist yields nothing (the caller reports it).
    """
    seen: set[Path] = set()

    def walk(folder: Path) -> Iterator[Path]:
        real = folder.resolve()
        if real in seen:
            return
        seen.add(real)
        if is_test_folder(folder):
            yield folder
            return
        try:
            children = sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith("."))
        except OSError:
            return
        for child in children:
            yield from walk(child)

    for path in map(Path, paths):
        if path.is_file() and path.name in TEST_FILES:
            path = path.parent
        if path.is_dir():
            yield from walk(path)


# --- reading one folder ---------------------------------------------------------------


def content_sha256(files: dict[str, bytes]) -> str:
    """SHA-256 over the three files: for each, in ``TEST_FILES`` order, its name, a NUL,
    its length in decimal, a NUL, then its bytes."""
    digest = hashlib.sha256()
    for name in TEST_FILES:
        data = files[name]
        digest.update(f"{name}\0{len(data)}\0".encode())
        digest.update(data)
    return digest.hexdigest()


def read_test_folder(path: Path | str) -> TestRecord:
    """Read and validate one test folder; raise ``RecordError`` on the first problem."""
    import numpy as np

    path = Path(path)
    files = {TEST_FILE: _read_bytes(path, TEST_FILE, None)}
    meta = _parse_test_toml(path, files[TEST_FILE])
    test_id = meta["test_id"]
    for name in (MARKERS_FILE, DRAWS_FILE):
        files[name] = _read_bytes(path, name, test_id)
    draws = _parse_draws(path, files[DRAWS_FILE], test_id, MASS_UNITS[meta["mass_unit"]])
    markers = _parse_markers(
        path, files[MARKERS_FILE], test_id, LENGTH_UNITS[meta["length_unit"]], len(draws["mass"])
    )
    return TestRecord(
        path=path,
        **meta,
        marker_ids=markers["ids"],
        x0_m=markers["x0"],
        z0_m=markers["z0"],
        marker_steps=markers["steps"],
        marker_extra=markers["extra"],
        draw_mass_kg=draws["mass"],
        cumulative_mass_kg=np.cumsum(draws["mass"]),
        draw_extra=draws["extra"],
        content_sha256=content_sha256(files),
        marker_lines=markers["lines"],
        draw_lines=draws["lines"],
    )


def _read_bytes(path: Path, name: str, test_id: str | None) -> bytes:
    try:
        return (path / name).read_bytes()
    except FileNotFoundError:
        reason = "file is missing"
    except IsADirectoryError:
        reason = "is a folder, not a file"
    except OSError as err:
        reason = f"cannot be read: {err.strerror}"
    raise RecordError(path, name, None, None, reason, test_id)


def _save_as(name: str) -> str:
    """How to save a file again so that it reads: Excel's "CSV UTF-8" for a table, an
    editor's UTF-8 for test.toml (TOML is UTF-8 text)."""
    if name.endswith(".csv"):
        return f'save it as "CSV UTF-8" (see {FORMAT_DOC})'
    return f"save it as UTF-8 text (a text editor's encoding UTF-8; see {FORMAT_DOC})"


def _decode(path: Path, name: str, data: bytes, test_id: str | None) -> str:
    """The file's text, no NUL characters: UTF-8 (with or without a byte-order mark) or
    UTF-16 with a byte-order mark (what Excel's "Unicode text" writes)."""
    utf16 = data[:2] in (b"\xff\xfe", b"\xfe\xff")
    try:
        text = data.decode("utf-16") if utf16 else data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        encoding = "UTF-16 (it starts with a UTF-16 byte-order mark)" if utf16 else "UTF-8 or UTF-16"
        line = None if utf16 else data[: err.start].count(b"\n") + 1
        byte = data[err.start : err.start + 1]
        reason = f"is not {encoding} text (byte {byte!r} at offset {err.start}); {_save_as(name)}"
        raise RecordError(path, name, line, None, reason, test_id) from None
    if "\0" in text and data.count(b"\0") * 3 >= len(data):  # every other byte: UTF-16 sans BOM
        reason = f"looks like UTF-16 text without a byte-order mark; {_save_as(name)}"
        raise RecordError(path, name, None, None, reason, test_id)
    if "\0" in text:
        line = text[: text.index("\0")].count("\n") + 1
        raise RecordError(path, name, line, None, "contains a NUL character", test_id=test_id)
    return text


def decode_text(path: Path, name: str, data: bytes) -> str:
    """A lab file's text as the reader decodes it (UTF-8 with or without a BOM, UTF-16 with
    one); RecordError when it is neither."""
    return _decode(path, name, data, None)


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


def _show(value: Any) -> str:
    """A short quoted rendering of an offending value for messages."""
    if isinstance(value, (dict, list)):
        return f"a TOML {'table' if isinstance(value, dict) else 'array'}"
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


# --- test.toml --------------------------------------------------------------------------

_REQUIRED_KEYS = (
    "test_id",
    "dip_deg",
    "ore_width",
    "repetition",
    "length_unit",
    "mass_unit",
    "bulk_density_kg_m3",
    "model_thickness",
    "repose_angle_deg",
    "scale",
    "date",
)
_OPTIONAL_KEYS = (
    "z_demarcation",
    "drawpoint_width",
    "model_x_min",
    "model_x_max",
    "model_height",
    "footwall_x0",
    "hanging_wall_x0",
    "operator",
    "notes",
)
#: Every key of test.toml the reader knows (docs/format.md describes each one).
TEST_KEYS = _REQUIRED_KEYS + _OPTIONAL_KEYS
# `key =`, `key.sub =` or a `[key]` table header: where a top-level key is defined
_KEY_LINE = re.compile(r"""^\s*(?:\[+\s*)?(["']?)([A-Za-z0-9_-]+)\1\s*[=.\]]""")
_TOML_POSITION = re.compile(r"\s*\(at line (\d+), column (\d+)\)")


class _TomlFields:
    """Typed access to the keys of one test.toml, raising RecordError with the key's line."""

    def __init__(self, path: Path, doc: dict[str, Any], key_lines: dict[str, int]) -> None:
        self.path, self.doc, self.key_lines = path, doc, key_lines
        self.test_id: str | None = None

    def fail(self, key: str, reason: str) -> RecordError:
        return RecordError(self.path, TEST_FILE, self.key_lines.get(key), key, reason, self.test_id)

    def text(
        self, key: str, *, choices: Sequence[str] | None = None, max_length: int | None = None
    ) -> str | None:
        value = self.doc.get(key)
        if value is None:
            return None
        if not isinstance(value, str):
            raise self.fail(key, f"{_show(value)} is not text (write it in quotes)")
        if "\0" in value:
            raise self.fail(key, "contains a NUL character")
        if choices is not None and value not in choices:
            raise self.fail(key, f"unknown unit {value!r} (expected one of {' | '.join(choices)})")
        if max_length is not None and len(value) > max_length:
            raise self.fail(key, f"is longer than {max_length} characters")
        return value

    def number(
        self, key: str, *, above: float | None = None, at_most: float | None = None, unit: str = ""
    ) -> float | None:
        value = self.doc.get(key)
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"{_show(value)} is not a number")
        try:
            number = float(value)
        except OverflowError:
            raise self.fail(key, f"{value} is too large") from None
        if not math.isfinite(number):
            raise self.fail(key, f"{value} is not a finite number")
        if above is not None and not number > above:
            raise self.fail(key, f"must be above {above:g}{unit}, found {value}")
        if at_most is not None and not number <= at_most:
            raise self.fail(key, f"must be at most {at_most:g}{unit}, found {value}")
        return number

    def length_m(self, key: str, per_m: float) -> float | None:
        """A positive length in length_unit, converted to m (and still positive in m)."""
        value = self.number(key, above=0.0)
        if value is None:
            return None
        if not value / per_m > 0.0:
            raise self.fail(key, f"{value} is too small")
        return value / per_m

    def signed_length_m(self, key: str, per_m: float) -> float | None:
        """A length in length_unit that may be negative (an x coordinate), in m."""
        value = self.number(key)
        return None if value is None else value / per_m

    def integer(self, key: str, *, low: int, high: int) -> int | None:
        value = self.doc.get(key)
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"{_show(value)} is not a whole number")
        if not low <= value <= high:
            raise self.fail(key, f"must lie in {low}..{high}, found {value}")
        return value

    def date(self, key: str) -> dt.date | None:
        value = self.doc.get(key)
        if value is None:
            return None
        if isinstance(value, dt.datetime) or not isinstance(value, dt.date):
            raise self.fail(key, f"{_show(value)} is not a TOML date like 2018-05-14 (no quotes, no time)")
        return value


def _parse_test_toml(path: Path, data: bytes) -> dict[str, Any]:
    """test.toml as the metadata fields of ``TestRecord`` (lengths converted to m)."""
    text = _decode(path, TEST_FILE, data, None)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        message = str(err)
        found = _TOML_POSITION.search(message)
        line = int(found[1]) if found else text.count("\n") + 1
        column = f" at column {found[2]}" if found else ""
        reason = _TOML_POSITION.sub("", message)
        raise RecordError(path, TEST_FILE, line, None, f"is not valid TOML{column}: {reason}") from None

    key_lines: dict[str, int] = {}
    for number, line_text in enumerate(text.split("\n"), start=1):
        match = _KEY_LINE.match(line_text)
        if match:
            key_lines.setdefault(match[2], number)
    fields = _TomlFields(path, doc, key_lines)

    test_id = fields.text("test_id", max_length=ID_MAX_LENGTH)
    if test_id is not None:
        if not test_id.strip() or test_id != test_id.strip():
            raise fields.fail("test_id", f"{test_id!r} is empty or has spaces around it")
        fields.test_id = test_id
    known = set(_REQUIRED_KEYS) | set(_OPTIONAL_KEYS)
    unknown = sorted((k for k in doc if k not in known), key=lambda k: key_lines.get(k, 0))
    if unknown:
        close = difflib.get_close_matches(unknown[0], TEST_KEYS, n=1, cutoff=0.6)
        guess = f"did you mean {close[0]!r}? " if close and close[0] not in doc else ""
        raise fields.fail(unknown[0], f"unknown key ({guess or 'a typo? '}see {FORMAT_DOC} for the keys of test.toml)")
    for key in _REQUIRED_KEYS:
        if key not in doc:
            raise fields.fail(key, "required key is missing")

    length_unit = fields.text("length_unit", choices=tuple(LENGTH_UNITS))
    mass_unit = fields.text("mass_unit", choices=tuple(MASS_UNITS))
    per_m = LENGTH_UNITS[length_unit]
    repose = fields.number("repose_angle_deg", above=0.0, at_most=90.0, unit=" degrees")
    if repose >= 90.0:
        raise fields.fail("repose_angle_deg", f"must be below 90 degrees, found {repose:g}")
    dip = fields.number("dip_deg", at_most=90.0, unit=" degrees")
    if not dip > repose:
        raise fields.fail(
            "dip_deg", f"must lie above repose_angle_deg ({repose:g}) and at most 90, found {dip:g}"
        )
    density = fields.number("bulk_density_kg_m3", above=0.0)
    thickness_m = fields.length_m("model_thickness", per_m)
    if not 0.0 < density * thickness_m < math.inf:  # Q divides by this
        raise fields.fail("model_thickness", "bulk_density_kg_m3 * model_thickness is not a usable number")
    x_min = fields.signed_length_m("model_x_min", per_m)
    x_max = fields.signed_length_m("model_x_max", per_m)
    if x_min is not None and x_max is not None and not x_min < x_max:
        reason = f"must be above model_x_min ({doc['model_x_min']}), found {doc['model_x_max']}"
        raise fields.fail("model_x_max", reason)
    footwall = fields.signed_length_m("footwall_x0", per_m)
    hanging = fields.signed_length_m("hanging_wall_x0", per_m)
    if footwall is not None and hanging is not None and not hanging < footwall:
        raise fields.fail("hanging_wall_x0", f"must lie below footwall_x0 ({doc['footwall_x0']}): the footwall is "
                          f"on the +x side of the ore body, found {doc['hanging_wall_x0']}")
    return {
        "test_id": test_id,
        "dip_deg": dip,
        "ore_width_m": fields.length_m("ore_width", per_m),
        "repetition": fields.integer("repetition", low=1, high=MAX_REPETITION),
        "length_unit": length_unit,
        "mass_unit": mass_unit,
        "bulk_density_kg_m3": density,
        "model_thickness_m": thickness_m,
        "repose_angle_deg": repose,
        "scale": fields.number("scale", above=0.0),
        "date": fields.date("date"),
        "z_demarcation_m": fields.length_m("z_demarcation", per_m),
        "drawpoint_width_m": fields.length_m("drawpoint_width", per_m),
        "model_x_min_m": x_min,
        "model_x_max_m": x_max,
        "model_height_m": fields.length_m("model_height", per_m),
        "footwall_x0_m": footwall,
        "hanging_wall_x0_m": hanging,
        "operator": fields.text("operator"),
        "notes": fields.text("notes"),
    }


# --- CSV files ----------------------------------------------------------------------------


@dataclass
class _Table:
    """The data rows of one CSV file, by column, with the file's line number of each row."""

    path: Path
    file: str
    test_id: str
    columns: dict[str, tuple[str, ...]]
    lines: list[int]
    extra_names: list[str]
    delimiter: str = ","

    def fail(self, row: int | None, field: str | None, reason: str) -> RecordError:
        line = None if row is None else self.lines[row]
        return RecordError(self.path, self.file, line, field, reason, test_id=self.test_id)

    def extra(self) -> list[dict[str, str]] | None:
        """The unrecognised columns as one dict per row, or None when there are none."""
        if not self.extra_names:
            return None
        names = self.extra_names
        return [dict(zip(names, values)) for values in zip(*(self.columns[n] for n in names))]

    def floats(self, name: str, divisor: float = 1.0) -> np.ndarray:
        """Column ``name`` as finite float64 values divided by ``divisor``.

        In a semicolon- or tab-separated file a decimal comma (``1,816``) is a decimal
        point; a value with more than one comma, or a comma and a point, stays refused.
        """
        import numpy as np

        values = self.columns[name]
        joined = "".join(values)
        if "," in joined and self.delimiter != ",":
            values = tuple(
                v.replace(",", ".") if v.count(",") == 1 and "." not in v else v for v in values
            )
            joined = "".join(values)
        try:
            if not joined.isascii() or "_" in joined:
                raise ValueError
            array = np.array(values, dtype=np.float64)
        except ValueError:
            for row, value in enumerate(values):
                if not value.strip():
                    raise self.fail(row, name, "is empty; a number is required") from None
                try:
                    if not value.isascii() or "_" in value:
                        raise ValueError
                    float(value)
                except ValueError:
                    raise self.fail(row, name, self._not_a_number(value)) from None
            raise  # pragma: no cover (numpy and float() disagree)
        bad = np.flatnonzero(~np.isfinite(array))
        if bad.size:
            row = int(bad[0])
            raise self.fail(row, name, f"{_show(values[row])} is not a finite number")
        return array / divisor if divisor != 1.0 else array

    def _not_a_number(self, value: str) -> str:
        reason = f"{_show(value)} is not a number"
        if "," in value and self.delimiter == ",":
            reason += " (write decimals with a point, 1.816, or separate the columns with semicolons)"
        return reason

    def step(self, row: int, name: str, value: str, n_steps: int | None) -> int:
        """One step number: a whole number 1..n_steps (any positive one if n_steps is None).

        ``n_steps`` is given for markers.csv, whose empty cells mean "never drawn" (the
        caller handles them); the messages then say so for NA, 0 or "-".
        """
        text = value.strip()
        markers = n_steps is not None
        if not (text.isascii() and text.isdigit()):
            reason = f"{_show(value)} is not a whole step number (1, 2, 3 ...)"
            if markers and text.lower() in _UNDRAWN_WORDS:
                reason = f"{_show(value)} is not a step number: {_UNDRAWN_HINT}"
            raise self.fail(row, name, reason)
        step = int(text)
        if step < 1:
            hint = f"; {_UNDRAWN_HINT}" if markers else ""
            raise self.fail(row, name, f"step {step} is below 1 (steps count from 1{hint})")
        if n_steps is not None and step > n_steps:
            raise self.fail(
                row, name, f"step {step} does not exist in {DRAWS_FILE} (its steps are 1..{n_steps})"
            )
        return step


def _read_table(path: Path, file: str, data: bytes, test_id: str, required: Sequence[str]) -> _Table:
    """Parse one CSV file: comments (#) and blank lines skipped, columns in any order."""
    text = _decode(path, file, data, test_id)
    if "\r" in text and "\n" not in text:  # old Mac line endings
        text = text.replace("\r", "\n")
    raw = text.split("\n")
    if "\r" in text:
        raw = [line[:-1] if line.endswith("\r") else line for line in raw]
    kept = [  # not blank, not a comment; strip() only for lines that start with a space
        i
        for i, line in enumerate(raw)
        if line and line[0] != "#" and (line[0] not in _SPACES or line.strip()[:1] not in ("", "#"))
    ]
    content = [raw[i] for i in kept]
    lines = [i + 1 for i in kept]
    if not content:
        raise RecordError(path, file, None, None, "is empty (no header line)", test_id=test_id)

    delimiter = _delimiter(content[0], required)
    if '"' not in text and "\r" not in text:  # nothing the csv module would treat specially
        header, *rows = [line.split(delimiter) for line in content]
        return _make_table(path, file, test_id, required, header, rows, lines, delimiter)
    reader = csv.reader(content, delimiter=delimiter, strict=True)
    try:
        header = next(reader)
        rows = list(reader)
    except csv.Error as err:
        line = lines[max(1, min(reader.line_num, len(lines))) - 1]
        raise RecordError(path, file, line, None, f"is not valid CSV: {err}", test_id=test_id) from None
    if reader.line_num != len(rows) + 1:  # a quoted field spanned lines: redo, row by row
        reader = csv.reader(content, delimiter=delimiter, strict=True)
        header, rows, row_lines = next(reader), [], []
        for row in reader:
            rows.append(row)
            row_lines.append(lines[reader.line_num - 1])
        lines = [lines[0], *row_lines]
    return _make_table(path, file, test_id, required, header, rows, lines, delimiter)


def _delimiter(header: str, required: Sequence[str]) -> str:
    """The column separator of a file, from its header line: the one of comma, semicolon
    and tab that yields the most required column names, then the most columns."""

    def score(delimiter: str) -> tuple[int, int, bool]:
        names = {name.strip().strip('"').lower() for name in header.split(delimiter)}
        return sum(n in names for n in required), header.count(delimiter), delimiter == ","

    return max(DELIMITERS, key=score)


def _separated(delimiter: str) -> str:
    return f"{DELIMITERS[delimiter]}-separated"


def _make_table(
    path: Path,
    file: str,
    test_id: str,
    required: Sequence[str],
    header: list[str],
    rows: list[list[str]],
    lines: list[int],
    delimiter: str = ",",
) -> _Table:
    """Check the header and the width of every row; ``lines`` holds the header's line first.

    Required column names match whatever their case and surrounding spaces.
    """
    table = _Table(path, file, test_id, {}, lines[1:], [], delimiter)
    names = [name.strip() for name in header]
    names = [name.lower() if name.lower() in required else name for name in names]
    header_error = _header_problem(names, required, delimiter)
    if header_error:
        field, reason = header_error
        raise RecordError(path, file, lines[0], field, reason, test_id=test_id)
    if not rows:
        raise RecordError(path, file, lines[0], None, "has a header but no data rows", test_id=test_id)
    width = len(names)
    if min(map(len, rows)) != width or max(map(len, rows)) != width:
        row = next(i for i, r in enumerate(rows) if len(r) != width)
        found = len(rows[row])
        if found < width:
            hint = "truncated line?"
        elif delimiter == ",":
            hint = "decimal commas? write decimals with a point (1.816), or separate the columns with semicolons"
        else:
            hint = "an extra separator?"
        raise table.fail(
            row,
            None,
            f"has {_count(found, 'field')}, the header has {width} ({', '.join(names)};"
            f" {_separated(delimiter)}); {hint}",
        )
    table.columns = dict(zip(names, zip(*rows)))
    table.extra_names = [name for name in names if name not in required]
    return table


def _header_problem(
    names: list[str], required: Sequence[str], delimiter: str = ","
) -> tuple[str | None, str] | None:
    """(field, reason) for a bad header line, or None."""
    for position, name in enumerate(names, start=1):
        if not name:
            return None, f"column {position} of the header has no name"
    duplicated = next((n for i, n in enumerate(names) if n in names[:i]), None)
    if duplicated:
        return duplicated, f"column {duplicated!r} appears twice in the header"
    for name in required:
        if name not in names:
            found = ", ".join(names) if len(names) > 1 else repr(names[0])
            reason = f"required column {name!r} is missing from the header ({found}; read as {_separated(delimiter)})"
            return name, f"{reason}; columns are {', '.join(required)} (see {FORMAT_DOC})"
    return None


def _parse_draws(path: Path, data: bytes, test_id: str, mass_divisor: float) -> dict[str, Any]:
    """draws.csv: masses (kg) ordered by step; steps must be exactly 1..n."""
    import numpy as np

    table = _read_table(path, DRAWS_FILE, data, test_id, DRAW_COLUMNS)
    mass = table.floats("mass", mass_divisor)
    not_positive = np.flatnonzero(mass <= 0)
    if not_positive.size:
        row = int(not_positive[0])
        raise table.fail(row, "mass", f"must be above 0, found {table.columns['mass'][row].strip()!r}")
    with np.errstate(over="ignore"):
        total = float(mass.sum())
    if not math.isfinite(total):
        raise table.fail(None, "mass", "the masses add up to more than a float can hold")
    n_steps = len(mass)
    steps = [table.step(row, "step", value, None) for row, value in enumerate(table.columns["step"])]
    if len(set(steps)) != n_steps:
        first_row_of: dict[int, int] = {}
        for row, step in enumerate(steps):
            if step in first_row_of:
                first_line = table.lines[first_row_of[step]]
                raise table.fail(row, "step", f"step {step} appears twice (first on line {first_line})")
            first_row_of[step] = row
    if max(steps) > n_steps:
        row = next(i for i, step in enumerate(steps) if step > n_steps)
        missing = min(set(range(1, n_steps + 1)) - set(steps))
        raise table.fail(
            row,
            "step",
            f"step {steps[row]} but only {n_steps} rows: step {missing} is missing "
            "(steps run 1..n without gaps)",
        )
    order = np.argsort(np.array(steps)) if steps != sorted(steps) else None
    extra = table.extra()
    lines = table.lines
    if order is not None:
        mass = mass[order]
        extra = None if extra is None else [extra[i] for i in order]
        lines = [lines[i] for i in order]
    return {"mass": mass, "extra": extra, "lines": lines}


def _parse_markers(
    path: Path, data: bytes, test_id: str, length_divisor: float, n_steps: int
) -> dict[str, Any]:
    """markers.csv: ids, positions (m, z0 > 0) and discharge steps (None: not drawn)."""
    import numpy as np

    table = _read_table(path, MARKERS_FILE, data, test_id, MARKER_COLUMNS)
    ids = table.columns["marker_id"]
    joined = "".join(ids)
    if joined != joined.strip() or " " in joined or "\t" in joined:
        ids = tuple(value.strip() for value in ids)
    if not all(ids) or max(map(len, ids)) > ID_MAX_LENGTH:
        for row, marker_id in enumerate(ids):
            if not marker_id:
                raise table.fail(row, "marker_id", "is empty")
            if len(marker_id) > ID_MAX_LENGTH:
                raise table.fail(row, "marker_id", f"is longer than {ID_MAX_LENGTH} characters")
    if len(set(ids)) != len(ids):
        first_row_of: dict[str, int] = {}
        for row, marker_id in enumerate(ids):
            if marker_id in first_row_of:
                first_line = table.lines[first_row_of[marker_id]]
                reason = f"duplicate marker_id {marker_id!r} (first on line {first_line})"
                raise table.fail(row, "marker_id", reason)
            first_row_of[marker_id] = row
    x0 = table.floats("x0", length_divisor)
    z0 = table.floats("z0", length_divisor)
    not_above = np.flatnonzero(z0 <= 0)
    if not_above.size:
        row = int(not_above[0])
        raise table.fail(
            row, "z0", f"must be above 0 (above the drawpoint), found {table.columns['z0'][row].strip()!r}"
        )
    steps = _marker_steps(table, n_steps)
    return {"ids": list(ids), "x0": x0, "z0": z0, "steps": steps, "extra": table.extra(), "lines": table.lines}


def _marker_steps(table: _Table, n_steps: int) -> list[int | None]:
    """The step column of markers.csv: None where empty, else a step of draws.csv."""
    values = [value.strip() for value in table.columns["step"]]
    given = [value for value in values if value]
    joined = "".join(given)
    if joined.isascii() and joined.isdigit():  # fast path: all whole numbers
        numbers = list(map(int, given))
        if min(numbers, default=1) >= 1 and max(numbers, default=1) <= n_steps:
            numbers.reverse()
            return [numbers.pop() if value else None for value in values]
    return [table.step(row, "step", value, n_steps) if value else None for row, value in enumerate(values)]


__all__ = [
    "DRAWS_FILE",
    "LENGTH_UNITS",
    "MARKERS_FILE",
    "MASS_UNITS",
    "RecordError",
    "TEST_FILE",
    "TEST_FILES",
    "TEST_KEYS",
    "TestRecord",
    "content_sha256",
    "find_test_folders",
    "is_test_folder",
    "read_test_folder",
]
