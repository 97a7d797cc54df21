"""Plausibility checks of one parsed test (pure: numpy only, no database).

A test can follow the format (``pipeline.labfiles.reader``) and still be implausible: nothing
drawn, a step weighed in grams where the file says kg, a marker typed outside the model,
a marker logged in the wrong step. ``check_test(record)`` returns ``PlausibilityWarning`` items;
they never refuse a test. The rules and thresholds (conservative: the bundled sample
data raise none) are described in docs/format.md, "Plausibility warnings":

- ``none_drawn`` / ``all_drawn``: no marker, or every marker, has a draw step.
- ``step_mass``: a step's mass is more than ``STEP_MASS_FACTOR`` times, or less than
  1/``STEP_MASS_FACTOR`` of, the test's median step mass (a unit slip is a factor 1000).
- ``outside_model``: a marker outside the box ``model_x_min`` .. ``model_x_max`` and
  0 .. ``model_height`` of test.toml (only the limits given are checked).
- ``inconsistent_step``: a drawn marker A and a marker B lying between A and the
  drawpoint (within ``RAY_ANGLE_DEG`` of A's direction, at most ``RAY_NEAR_FRACTION`` of
  its distance). The discharged quantity grows with the distance from the drawpoint, so
  B leaves first; A is flagged when the mass drawn when it left is below
  1/``INCONSISTENT_FACTOR`` of the mass drawn when B left (B never drawn: of the total).

- ``unit_slip`` (``unit_slips``, against the stored tests that ``pipeline.store.ingest``
  looks up): the test's total mass, or its highest marker, is near 10, 100 or 1000 times (or
  as small a part of) that of its scheme's other tests (none: of the tests of its dip),
  within a factor 10**``SLIP_TOLERANCE``, the stored tests agreeing within
  ``CONSISTENT``; the unit that would explain it is named.

The duplicate-repetition check needs the database and lives in ``pipeline.store.ingest``.
Lengths in m, masses in kg.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pipeline.core.units import LENGTH_UNITS, MASS_UNITS
from pipeline.labfiles.reader import DRAWS_FILE, MARKERS_FILE, TEST_FILE, TestRecord

KINDS = ("none_drawn", "all_drawn", "step_mass", "outside_model", "inconsistent_step", "duplicate_repetition",
         "scheme_joined", "unit_slip")
STEP_MASS_FACTOR = 10.0
RAY_ANGLE_DEG = 2.0
RAY_NEAR_FRACTION = 0.7
INCONSISTENT_FACTOR = 5.0
SLIP_POWERS = (1, 2, 3)  # a unit slip multiplies by 10, 100 or 1000
SLIP_TOLERANCE = 0.2  # [log10]: a ratio within a factor 1.6 of 10**k
CONSISTENT = 3.0  # the stored tests compared must agree within this factor


@dataclass(frozen=True)
class PlausibilityWarning:
    """One plausibility warning; ``file``/``line``/``field`` where it applies."""

    __test__ = False

    kind: str
    message: str
    file: str | None = None
    line: int | None = None
    field: str | None = None

    def describe(self, test_id: str) -> str:
        """One line: ``warning D55-W40-R1: draws.csv line 7, field mass: ...``."""
        where = self.file or ""
        if self.line is not None:
            where += f" line {self.line}"
        if self.field is not None:
            where += f"{',' if where else ''} field {self.field}"
        return f"warning {test_id}: {where}: {self.message}" if where else f"warning {test_id}: {self.message}"


def check_test(record: TestRecord) -> list[PlausibilityWarning]:
    """Every plausibility warning of ``record``, in the order of ``KINDS``."""
    return [*_drawn_counts(record), *_step_masses(record), *_outside_model(record), *_inconsistent_steps(record)]


def _in_unit(record: TestRecord, value_m: float) -> str:
    return f"{value_m * LENGTH_UNITS[record.length_unit]:g} {record.length_unit}"


def _line(lines: list[int] | None, index: int) -> int | None:
    return None if lines is None else lines[index]


def _drawn_counts(record: TestRecord) -> list[PlausibilityWarning]:
    n_drawn = record.n_drawn
    if n_drawn == 0:
        reason = f"none of the {record.n_markers} markers was drawn (an empty step column?)"
        return [PlausibilityWarning("none_drawn", reason, MARKERS_FILE, None, "step")]
    if n_drawn == record.n_markers:
        reason = f"all {record.n_markers} markers were drawn (undrawn markers have an empty step cell)"
        return [PlausibilityWarning("all_drawn", reason, MARKERS_FILE, None, "step")]
    return []


def _step_masses(record: TestRecord) -> list[PlausibilityWarning]:
    mass = record.draw_mass_kg
    if mass.size < 3:  # a median of one or two steps says nothing
        return []
    median = float(np.median(mass))
    odd = np.flatnonzero((mass > STEP_MASS_FACTOR * median) | (mass < median / STEP_MASS_FACTOR))
    warnings = []
    for index in odd.tolist():
        ratio = mass[index] / median
        reason = (
            f"step {index + 1} weighs {mass[index]:.6g} kg, {ratio:.3g} times the median step"
            f" ({median:.6g} kg): a unit slip (g and kg) or a typing error?"
        )
        warnings.append(PlausibilityWarning("step_mass", reason, DRAWS_FILE, _line(record.draw_lines, index), "mass"))
    return warnings


def _outside_model(record: TestRecord) -> list[PlausibilityWarning]:
    x, z = record.x0_m, record.z0_m
    low, high, top = record.model_x_min_m, record.model_x_max_m, record.model_height_m
    no = np.zeros(record.n_markers, dtype=bool)
    beyond_x = (no if low is None else x < low) | (no if high is None else x > high)
    beyond_z = no if top is None else z > top
    outside = beyond_x | beyond_z
    if not outside.any():
        return []
    first = int(np.flatnonzero(outside)[0])
    box = f"x {_limit(record, low)} .. {_limit(record, high)}, z 0 .. {_limit(record, top)}"
    reason = (
        f"{int(outside.sum())} of {record.n_markers} markers lie outside the model ({box} in test.toml),"
        f" first {record.marker_ids[first]} at x0 = {_in_unit(record, x[first])}, z0 = {_in_unit(record, z[first])}"
    )
    field = "x0" if beyond_x[first] else "z0"
    return [PlausibilityWarning("outside_model", reason, MARKERS_FILE, _line(record.marker_lines, first), field)]


def _limit(record: TestRecord, value_m: float | None) -> str:
    return "?" if value_m is None else _in_unit(record, value_m)


def _inconsistent_steps(record: TestRecord) -> list[PlausibilityWarning]:
    steps = np.array([0 if s is None else s for s in record.marker_steps])
    if not steps.any():
        return []
    total = float(record.cumulative_mass_kg[-1])
    left_at = np.where(steps > 0, record.cumulative_mass_kg[np.maximum(steps, 1) - 1], total)  # kg
    r = np.hypot(record.x0_m, record.z0_m)
    a, b = _pairs_along_rays(np.arctan2(record.x0_m, record.z0_m), np.radians(RAY_ANGLE_DEG))
    # A drawn, B between A and the drawpoint, B left much later than A
    bad = (steps[a] > 0) & (r[b] <= RAY_NEAR_FRACTION * r[a]) & (left_at[b] > INCONSISTENT_FACTOR * left_at[a])
    if not bad.any():
        return []
    flagged = np.unique(a[bad])
    first = int(flagged[0])
    partner = int(b[bad][a[bad] == first].min())
    partner_step = record.marker_steps[partner]
    partner_text = f"in step {partner_step}" if partner_step is not None else "never drawn"
    count = "1 drawn marker" if flagged.size == 1 else f"{flagged.size} drawn markers"
    reason = (
        f"{count} left long before a marker between it and the drawpoint:"
        f" first {record.marker_ids[first]} in step {record.marker_steps[first]},"
        f" {record.marker_ids[partner]} (closer to the drawpoint) {partner_text};"
        " a mistyped step or position?"
    )
    return [PlausibilityWarning("inconsistent_step", reason, MARKERS_FILE, _line(record.marker_lines, first), "step")]


@dataclass(frozen=True)
class StoredScale:
    """How large a stored test's numbers are, in SI: what a new test's are compared with."""

    test_id: str
    scheme: str  # its label
    total_mass_kg: float
    top_marker_m: float  # the highest marker's z0


def unit_slips(record: TestRecord, scheme: str, stored: Sequence[StoredScale]) -> list[PlausibilityWarning]:
    """``unit_slip`` warnings of ``record`` (of scheme ``scheme``) against ``stored``: the other
    stored tests of its dip. Its scheme's own tests are the reference; without them, every
    test of the dip. Names the slip, e.g. "mass_unit 'g' where 'kg' was meant?", taking the
    stored tests to be right."""
    own = [s for s in stored if s.scheme == scheme]
    group = own or list(stored)
    if not group:
        return []
    others = sorted({s.scheme for s in group})
    where = ("its scheme's other tests" if own else
             f"the tests of dip {record.dip_deg:g} in scheme{'s' if len(others) > 1 else ''} {', '.join(others)}")
    found = []
    total = float(record.cumulative_mass_kg[-1]) if record.cumulative_mass_kg.size else 0.0
    mass = _slip(total, [s.total_mass_kg for s in group], MASS_UNITS, record.mass_unit)
    if mass is not None:
        k, unit, ref = mass
        found.append(PlausibilityWarning("unit_slip", f"total mass {total:.3g} kg is {_times(k)} {where} "
                                         f"({ref:.3g} kg): {_guess('mass_unit', record.mass_unit, unit)}",
                                         TEST_FILE, None, "mass_unit"))
    top = float(np.max(record.z0_m)) if record.z0_m.size else 0.0
    length = _slip(top, [s.top_marker_m for s in group], LENGTH_UNITS, record.length_unit)
    if length is not None:
        k, unit, ref = length
        alone = "" if own else f", and the test is alone in scheme {scheme}"
        found.append(PlausibilityWarning("unit_slip", f"markers reach {top:.3g} m above the drawpoint, {_times(k)} "
                                         f"{where} ({ref:.3g} m){alone}: "
                                         f"{_guess('length_unit', record.length_unit, unit)}",
                                         TEST_FILE, None, "length_unit"))
    return found


def _slip(value: float, stored: list[float], units: dict[str, float], declared: str) -> tuple[int, str | None, float] | None:
    """(k, unit, reference) when ``value`` is near 10**k times the stored tests' median (k != 0),
    with the unit whose reading of the file's numbers gives the reference (None: no unit does)."""
    stored = [v for v in stored if v is not None and v > 0]
    if not stored or not value > 0 or max(stored) > CONSISTENT * min(stored):
        return None
    ref = float(np.median(stored))
    power = math.log10(value / ref)
    k = round(power)
    if abs(k) not in SLIP_POWERS or abs(power - k) > SLIP_TOLERANCE:
        return None
    # the numbers written are value x units[declared]; read in u they are value x units[declared] / units[u]
    unit = next((u for u, per in units.items() if math.isclose(per, units[declared] * 10.0**k, rel_tol=1e-9)), None)
    return k, unit, ref


def _times(k: int) -> str:
    return f"{10 ** k} times" if k > 0 else f"1/{10 ** -k} of"


def _guess(field: str, declared: str, meant: str | None) -> str:
    if meant is None:
        return f"a unit slip or a typing error? ({field} is '{declared}')"
    return f"{field} '{declared}' where '{meant}' was meant?"


def _pairs_along_rays(angle: np.ndarray, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (a, b), a != b, whose directions from the drawpoint differ by at most
    ``tolerance`` (radians); found in angle order, so the cost follows the pairs found."""
    order = np.argsort(angle, kind="stable")
    sorted_angle = angle[order]
    low = np.searchsorted(sorted_angle, sorted_angle - tolerance, side="left")
    high = np.searchsorted(sorted_angle, sorted_angle + tolerance, side="right")
    counts = high - low
    a_sorted = np.repeat(np.arange(angle.size), counts)
    starts = np.repeat(low - np.cumsum(counts) + counts, counts)
    b_sorted = starts + np.arange(a_sorted.size)
    keep = a_sorted != b_sorted
    return order[a_sorted[keep]], order[b_sorted[keep]]


__all__ = ["INCONSISTENT_FACTOR", "KINDS", "STEP_MASS_FACTOR", "PlausibilityWarning", "StoredScale", "check_test",
           "unit_slips"]
