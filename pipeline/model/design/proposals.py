"""Proposed layouts for the next experiment: their predicted precision and what reaches a target.

Pure: from the expected information of the default fit's likelihood
(``pipeline.model.design.information``) at the scheme's fitted parameters or a layout's
own ``[parameters]``. ``design`` returns one ``Proposal`` per layout (as tested, each layout
file, the greedy design of ``pipeline.model.design.advice``), each with the repetitions and
the largest step mass that reach the targets. Lengths in the parameters' unit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from pipeline.core.errors import UserError
from pipeline.core.units import LENGTH_UNITS_M, area_density_kg_m2
from pipeline.model.design.advice import (
    candidate_grid,
    candidate_information,
    greedy_design,
    largest_step,
    repetitions_needed,
    target_weights,
)
from pipeline.model.design.information import (
    ModelPoint,
    Precision,
    TestPlan,
    marker_information,
    precision,
    predict,
)
from pipeline.model.design.layout import Layout
from pipeline.model.theory import TwoZoneParams

CANDIDATE_LEVELS, CANDIDATE_ROWS = 25, 80  # 2000 candidate positions
FINEST_STEP_FACTOR = 10  # the step-mass search goes down to a tenth of the layout's step


class DesignInputError(ValueError):
    """The scheme cannot be designed for (unknown, no tests, no usable fit)."""


@dataclass(frozen=True)
class AsTested:
    """A scheme's stored tests as one plan per test, and the draw as the lab did it."""

    scheme_id: int
    label: str
    dip_deg: float
    ore_width_m: float
    plans: tuple[TestPlan, ...]  # in the fit unit, one repetition each
    mean_step_mass_kg: float
    mean_total_mass_kg: float
    bulk_density_kg_m3: float  # mean over the tests
    model_thickness_m: float
    n_markers: int  # per test (rounded mean)

    @property
    def repetitions(self) -> int:
        return len(self.plans)


@dataclass
class Proposal:
    """One layout's predicted precision and what it takes to reach the targets."""

    name: str
    prediction: Precision
    point: ModelPoint
    n_markers: int
    repetitions: int
    step_mass_kg: float
    repetitions_needed: int | None = None
    largest_step_kg: float | None = None
    positions: tuple | None = None  # (x, z) [unit] of one test, for the figure


def unit_mass_ln(bulk_density_kg_m3: float, model_thickness_m: float, unit: str) -> float:
    """ln of the mass [kg] of one ``unit``**2 of discharge (per unit model thickness)."""
    return float(np.log(area_density_kg_m2(bulk_density_kg_m3, model_thickness_m) * LENGTH_UNITS_M[unit] ** 2))


def parse_targets(raw: list[str]) -> dict:
    """``alpha1=0.10`` -> {"alpha1": 0.10}: a relative standard error per parameter."""
    known = ("alpha", "beta", "alpha1", "beta1", "f", "sigma", "p_misread", "p_lost")
    out = {}
    for item in raw or ():
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or name not in known:
            raise UserError(f"--target {item!r}: give NAME=RELATIVE_SE with NAME one of {', '.join(known)}")
        try:
            out[name] = float(value)
        except ValueError:
            raise UserError(f"--target {item!r}: {value!r} is not a number") from None
        if not 0 < out[name] < 10 or not math.isfinite(out[name]):
            raise UserError(f"--target {item!r}: a relative standard error in (0, 10), e.g. 0.10 for 10 %")
    return out


def layout_point(layout: Layout, fitted: ModelPoint | None, dip_deg: float, path: Path) -> ModelPoint:
    """The layout's own [parameters], else the scheme's fit."""
    given = layout.parameters
    if not given:
        if fitted is None:
            raise UserError(f"{path}: parameters: the scheme has no usable default fit; give a [parameters] table")
        return fitted
    try:
        params = TwoZoneParams(given["alpha"], given["beta"], given["alpha1"], given["beta1"], given["f"],
                               given["z_l"], given.get("dip_deg", dip_deg))
    except ValueError as err:
        raise UserError(f"{path}: parameters: {err}") from None
    return ModelPoint(params, given["sigma"], given.get("p_misread", 0.0), given.get("p_lost", 0.0), given["unit"])


def resolve(layout: Layout, tested: AsTested, path: Path) -> Layout:
    """The layout with what it left out taken as tested; a draw that cannot be is refused by key."""
    full = layout.with_defaults(step_mass_kg=tested.mean_step_mass_kg, total_mass_kg=tested.mean_total_mass_kg,
                                repetitions=tested.repetitions, bulk_density_kg_m3=tested.bulk_density_kg_m3,
                                model_thickness_m=tested.model_thickness_m)
    if full.step_mass_kg > full.total_mass_kg:
        raise UserError(f"{path}: step_mass: must not exceed total_mass ({full.total_mass_kg:g} kg), "
                        f"got {full.step_mass_kg:g} kg")
    if full.total_mass_kg / full.step_mass_kg > 100_000:
        raise UserError(f"{path}: step_mass: gives more than 100000 steps")
    return full


def layout_plan(layout: Layout, point: ModelPoint) -> tuple[TestPlan, float]:
    """One test of ``layout`` in the point's unit, and ln of the mass of one unit**2 of discharge."""
    metre = LENGTH_UNITS_M[point.unit]
    x, z = layout.positions_m(point.params.z_l * metre, point.params.cot_dip)
    ln_unit = unit_mass_ln(layout.bulk_density_kg_m3, layout.model_thickness_m, point.unit)
    ln_cum = np.log(layout.cumulative_mass_kg()) - ln_unit
    return TestPlan(x / metre, z / metre, ln_cum, layout.repetitions), ln_unit


def _span(values) -> str:
    return f"{float(np.min(values)):.3g} to {float(np.max(values)):.3g}"


def check_reach(plan: TestPlan, point: ModelPoint, tested: AsTested, path: Path) -> None:
    """Refuse a layout none of whose markers the draw can reach: each is undrawn for sure
    under the point's law and the layout's total draw, so it tells nothing (often a layout
    in the wrong ``length_unit``). The message gives its markers' extent beside the tested."""
    if np.any(np.trace(marker_information(plan.x, plan.z, plan.ln_cum, point), axis1=1, axis2=2) > 0):
        return
    unit = point.unit
    tested_x = np.concatenate([t.x for t in tested.plans]) if tested.plans else np.zeros(0)
    tested_z = np.concatenate([t.z for t in tested.plans]) if tested.plans else np.zeros(0)
    beside = (f"; the tested markers: x {_span(tested_x)}, z {_span(tested_z)} {unit}" if tested_x.size else "")
    size = float(np.max(np.abs(plan.z)))
    tested_size = float(np.max(np.abs(tested_z))) if tested_z.size else size
    hint = "; is length_unit right?" if not 0.2 <= size / tested_size <= 5 else ""  # units differ by 10 or more
    raise UserError(f"{path}: no marker of the layout lies within the draw's reach, so none would tell anything "
                    f"(its markers: x {_span(plan.x)}, z {_span(plan.z)} {unit}{beside}){hint}")


def advise(p: Proposal, targets: dict, x, z, ln_unit: float, total_mass_kg: float) -> None:
    """Fill in the repetitions and the largest step mass that reach ``targets``."""
    if not targets:
        return
    per_rep = {k: v * math.sqrt(p.repetitions) for k, v in p.prediction.rel_se.items()}
    p.repetitions_needed = repetitions_needed(per_rep, targets)
    p.largest_step_kg = largest_step(x, z, ln_unit, total_mass_kg, p.repetitions, p.point, targets,
                                     finest=p.step_mass_kg / FINEST_STEP_FACTOR)


def _greedy(base: Proposal, plan: TestPlan, ln_unit: float, total_mass_kg: float, step_kg: float,
            targets: dict, budget: int | None) -> Proposal:
    """Greedy positions from a candidate grid around the base layout, with its draw and repetitions."""
    pt = base.point
    x0, z0 = plan.x, plan.z
    axis = np.where(z0 > pt.params.z_l, (z0 - pt.params.z_l) * pt.params.cot_dip, 0.0)
    half = float(np.max(np.abs(x0 - axis)))
    cx, cz = candidate_grid(float(z0.min()), float(z0.max()), half, CANDIDATE_LEVELS, CANDIDATE_ROWS,
                            pt.params.z_l, pt.params.cot_dip)
    infos = candidate_information(cx, cz, plan.ln_cum, pt)
    weights = target_weights(targets, pt) if targets else None
    chosen = greedy_design(infos, budget or x0.size, weights)
    pred = precision(plan.repetitions * chosen.information, pt)
    out = Proposal(f"greedy:{base.name}", pred, pt, int(chosen.chosen.size), plan.repetitions, step_kg,
                   positions=(cx[chosen.chosen], cz[chosen.chosen]))
    advise(out, targets, cx[chosen.chosen], cz[chosen.chosen], ln_unit, total_mass_kg)
    return out


def design(tested: AsTested, fitted: ModelPoint | None, layouts: list[tuple[Path, Layout]], targets: dict,
           budget: int | None) -> list[Proposal]:
    """Every proposal: as tested (when the scheme has a fit), each layout, and the greedy design."""
    out = []
    base = None
    held = sorted(k for k in targets if fitted is not None and k not in fitted.names)
    if held:  # a p on its constraint (0) has no standard error to aim at
        raise UserError(f"--target {held[0]}: the fit holds {held[0]} at its constraint ({fitted.value(held[0]):g}), "
                        "so it has no standard error; aim at a free parameter")
    if fitted is not None:
        pred = predict(tested.plans, fitted)
        p = Proposal("as_tested", pred, fitted, tested.n_markers, tested.repetitions, tested.mean_step_mass_kg,
                     positions=(tested.plans[0].x, tested.plans[0].z))
        ln_unit = unit_mass_ln(tested.bulk_density_kg_m3, tested.model_thickness_m, fitted.unit)
        advise(p, targets, tested.plans[0].x, tested.plans[0].z, ln_unit, tested.mean_total_mass_kg)
        out.append(p)
        base = (p, replace(tested.plans[0], repetitions=tested.repetitions), ln_unit, tested.mean_total_mass_kg,
                tested.mean_step_mass_kg)
    for path, layout in layouts:
        full = resolve(layout, tested, path)
        point = layout_point(full, fitted, tested.dip_deg, path)
        plan, ln_unit = layout_plan(full, point)
        check_reach(plan, point, tested, path)
        p = Proposal(full.name, predict([plan], point), point, int(plan.x.size), plan.repetitions,
                     full.step_mass_kg, positions=(plan.x, plan.z))
        advise(p, targets, plan.x, plan.z, ln_unit, full.total_mass_kg)
        out.append(p)
        if base is None or len(out) == 2:  # the greedy design keeps the first layout's draw
            base = (p, plan, ln_unit, full.total_mass_kg, full.step_mass_kg)
    if base is not None:
        out.append(_greedy(base[0], base[1], base[2], base[3], base[4], targets, budget))
    return out
