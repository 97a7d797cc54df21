"""Tables for people and scripts: aligned text, rich tables on a terminal, CSV or JSON.

``write_rows`` writes what ``drawlab query``, ``tests`` and ``schemes`` print;
``plain_value`` turns database values into JSON/CSV-friendly ones (datetimes as ISO
8601, Decimal as float, NaN as None, bytes as hex); ``render_sections`` prints the
catalog's sections; ``summary_table`` and ``run_summary`` end a `drawlab run`.
"""

from __future__ import annotations

import csv
import datetime as dt
import decimal
import json
import math
import sys
from typing import TextIO

FORMATS = ("table", "csv", "json")


def plain_value(value):
    """A JSON/CSV-friendly value: datetimes as ISO 8601, Decimal as float, NaN as None."""
    if isinstance(value, (dt.datetime, dt.date, dt.time)):
        return value.isoformat()
    if isinstance(value, decimal.Decimal):
        return float(value)
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (bytes, memoryview)):
        return bytes(value).hex()
    return value


def _cell(value) -> str:
    if value is None:
        return "NULL"
    if isinstance(value, float):
        return format(value, ".6g")
    return str(plain_value(value))


def write_rows(columns: list[str], rows: list[tuple], fmt: str, out: TextIO) -> None:
    """Write rows as an aligned text table, CSV (empty cell = NULL) or a JSON array of objects."""
    if fmt == "csv":
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow(columns)
        writer.writerows([["" if v is None else plain_value(v) for v in row] for row in rows])
    elif fmt == "json":
        json.dump([{c: plain_value(v) for c, v in zip(columns, row)} for row in rows], out, indent=1)
        out.write("\n")
    else:
        cells = [[_cell(v) for v in row] for row in rows]
        widths = [max([len(c), *(len(r[i]) for r in cells)]) for i, c in enumerate(columns)]
        numeric = [all(isinstance(r[i], (int, float)) or r[i] is None for r in rows) for i in range(len(columns))]

        def line(values):
            return "  ".join(v.rjust(w) if num else v.ljust(w)
                             for v, w, num in zip(values, widths, numeric)).rstrip()

        if columns:
            out.write(line(columns) + "\n" + "  ".join("-" * w for w in widths) + "\n")
        for row in cells:
            out.write(line(row) + "\n")
        out.write(f"({len(rows)} row{'s' if len(rows) != 1 else ''})\n")


NOT_IDENTIFIED = "n.i."  # marks an estimate the data do not determine


def with_uncertainty(value, se) -> str:
    """``value ± se`` to the uncertainty's precision: the SE with one significant figure (two
    when it begins with 1 or 2), the value to the same decimal place; scientific notation
    where that would take more than 6 decimals or the SE is 1e5 or more. Never 0.000 ± 0.000."""
    if value is None or not math.isfinite(value):
        return "-"
    if se is None or not math.isfinite(se) or se <= 0:
        return f"{value:.4g}"
    exponent = math.floor(math.log10(se))
    figures = 2 if f"{se:e}"[0] in "12" else 1
    decimals = figures - 1 - exponent
    vanishes = value != 0 and abs(value) < 0.5 * 10.0 ** -max(decimals, 0)  # would print as 0
    if decimals > 6 or se >= 1e5 or abs(value) >= 1e6 or vanishes:
        mantissa = max(1, math.floor(math.log10(abs(value))) - exponent + figures - 1) if value else figures - 1
        return f"{value:.{mantissa}e} ± {se:.{figures - 1}e}"
    decimals = max(decimals, 0)
    return f"{value:.{decimals}f} ± {se:.{decimals}f}"


def unidentified_in_row(row: dict) -> set[str]:
    """The parameters of a fit row (scheme_fit) the data do not determine (``identified``)."""
    from pipeline.model.identification import unidentified

    names = ("alpha", "beta", "alpha1", "beta1", "f", "sigma", "p_misread", "p_lost")

    def values(suffix):
        return {n: (math.nan if row.get(n + suffix) is None else row[n + suffix]) for n in names if n in row}

    return set(unidentified(values(""), values("_se"), values("_ci_low"), values("_ci_high")))


def summary_table(rows: list[dict], steps) -> str:
    """A Table 1-like summary of the stored default fits (rows of the scheme_fit view), as text.

    A rich table, one column per quantity with value ± standard error, a status column, and
    below it the message of every fit that is not ok. Without a terminal (a pipe, a log,
    a test) it is laid out 200 columns wide, so nothing wraps.
    """
    import io
    import shutil

    from rich import box
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    status = {s.subject: s.status for s in steps if s.step == "fit"}
    units = sorted({r["length_unit"] for r in rows}) or ["-"]
    unit = units[0] if len(units) == 1 else "L"
    table = Table(box=box.SIMPLE, title=Text(f"fitted parameters (lengths in {', '.join(units)}; value ± standard error)"),
                  title_justify="left", pad_edge=False)
    for name, justify in (("scheme", "left"), ("this run", "left"), ("status", "left"), (f"z_L [{unit}]", "right"),
                          ("alpha", "right"), (f"beta [{unit}^(2-alpha)]", "right"), ("r_A", "right"),
                          ("alpha1", "right"), (f"beta1 [{unit}^(2-alpha1)]", "right"), ("f", "right"),
                          ("r_B", "right"), ("sigma", "right")):
        table.add_column(Text(name), justify=justify, no_wrap=True)  # Text: "[mm]" is not markup

    def num(value):
        return "-" if value is None else f"{value:.3g}" if abs(value) < 1e-3 else f"{value:.3f}"

    messages, unidentified = [], False
    for r in rows:
        shaky = unidentified_in_row(r)
        unidentified |= bool(shaky)

        def pm(name):
            cell = with_uncertainty(r[name], r.get(f"{name}_se"))
            return f"{cell} {NOT_IDENTIFIED}" if name in shaky else cell

        label = r["scheme"]
        source = "est" if r["z_l_source"] == "estimated" else "rec"
        table.add_row(label, status.get(label, "-"), r["status"], f"{num(r['z_l'])} {source}", pm("alpha"),
                      pm("beta"), num(r["r_a"]), pm("alpha1"), pm("beta1"), pm("f"), num(r["r_b"]),
                      pm("sigma"))
        if r["status"] != "ok":
            messages.append(f"{label} ({r['status']}): {r.get('message') or 'no message recorded'}")
    width = shutil.get_terminal_size((200, 24)).columns if sys.stdout.isatty() else 200
    buffer = io.StringIO()
    console = Console(file=buffer, width=width, color_system=None, force_terminal=False, highlight=False)
    console.print(table)
    for message in messages:
        console.print(message, markup=False, soft_wrap=True)
    if unidentified:
        console.print(f"{NOT_IDENTIFIED}: not identified by the markers (the check identified, docs/theory.md)")
    console.print("z_L: rec = mean of the tests' recorded z_demarcation, est = estimated from the markers")
    return "\n".join(line.rstrip() for line in buffer.getvalue().rstrip().splitlines())


def run_summary(steps) -> str:
    """What ran, what was skipped and why, what failed."""
    from collections import Counter

    lines = ["steps:"]
    for step in ("ingest", "fit", "contour", "grid", "report"):
        mine = [s for s in steps if s.step == step]
        if not mine:
            continue
        counts = Counter(s.status for s in mine)
        lines.append(f"  {step:<8}" + ", ".join(f"{counts[k]} {k}" for k in ("ran", "skipped", "failed") if counts[k]))
        reasons = Counter(s.reason for s in mine if s.status == "skipped")
        for reason, n in reasons.most_common(3):
            lines.append(f"{'':<12}skipped x{n}: {reason}")
        for s in mine:
            if s.status == "failed":  # the one place a failure's reason is printed
                reason = s.reason.removeprefix(f"{s.subject}: ")
                lines.append(f"{'':<12}FAILED {s.subject}: {reason}")
    return "\n".join(lines)


def _catalog_cell(value) -> str:
    if value is None:
        return ""
    return format(value, ".6g") if isinstance(value, float) else str(value)


def render_sections(sections, fmt: str) -> None:
    """Sections of pipeline.publish.catalog as rich tables, CSV (``# title`` before each when several) or JSON."""
    if fmt == "json":
        data = {s.title: (s.as_dicts()[0] if s.record else s.as_dicts()) for s in sections}
        out = next(iter(data.values())) if len(sections) == 1 else data
        print(json.dumps(out, indent=1, default=plain_value))
    elif fmt == "csv":
        for i, section in enumerate(sections):
            if len(sections) > 1:
                sys.stdout.write(("\n" if i else "") + f"# {section.title}\n")
            write_rows(list(section.columns), list(section.rows), "csv", sys.stdout)
    elif not sys.stdout.isatty():  # a pipe or a file: plain aligned text, nothing cut to a width
        for i, section in enumerate(sections):
            sys.stdout.write(("\n" if i else "") + f"{section.title}\n")
            if section.record:
                width = max(len(c) for c in section.columns)
                for name, value in zip(section.columns, section.rows[0]):
                    sys.stdout.write(f"  {name.ljust(width)}  {_catalog_cell(value)}".rstrip() + "\n")
            else:
                write_rows(list(section.columns), list(section.rows), "table", sys.stdout)
    else:
        from rich.console import Console
        from rich.table import Table

        console = Console()
        for section in sections:
            table = Table(title=section.title, title_justify="left")
            if section.record:
                table.add_column("field")
                table.add_column("value", overflow="fold")
                for name, value in zip(section.columns, section.rows[0]):
                    table.add_row(name, _catalog_cell(value))
            else:
                for name in section.columns:
                    numeric = all(isinstance(r[section.columns.index(name)], (int, float)) for r in section.rows
                                  if r[section.columns.index(name)] is not None)
                    table.add_column(name, justify="right" if numeric and section.rows else "left")
                for row in section.rows:
                    table.add_row(*(_catalog_cell(v) for v in row))
                table.caption = f"{len(section.rows)} row{'s' if len(section.rows) != 1 else ''}"
            console.print(table)
