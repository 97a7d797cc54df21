"""``drawlab design``: predicted precision of the layout as tested and of proposed layouts,
advice (greedy positions, repetitions, step mass), the rows of ``design_prediction`` and a
figure. The CLI calls ``design_command``; the maths is in the pure modules beside this one.
"""

from __future__ import annotations

import io
import math
import shutil
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from pipeline.design.advice import (candidate_grid, candidate_information, greedy_design, largest_step,
                                    repetitions_needed, target_weights)
from pipeline.design.information import ModelPoint, Precision, TestPlan, precision, predict
from pipeline.design.layout import Layout, LayoutError, parse_layout
from pipeline.design.store import AsTested, DesignInputError, unit_mass_ln
from pipeline.errors import UserError
from pipeline.fits.observations import LENGTH_UNITS_M
from pipeline.theory import TwoZoneParams

CANDIDATE_LEVELS, CANDIDATE_ROWS = 25, 80  # 2000 candidate positions
FINEST_STEP_FACTOR = 10  # the step-mass search goes down to a tenth of the layout's step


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


def read_layout(path: Path) -> Layout:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise UserError(f"{path}: cannot read the layout file: {getattr(err, 'strerror', None) or err}") from None
    try:
        return parse_layout(text, path.stem)
    except LayoutError as err:
        raise UserError(f"{path}: {err}") from None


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
        p = Proposal(full.name, predict([plan], point), point, int(plan.x.size), plan.repetitions,
                     full.step_mass_kg, positions=(plan.x, plan.z))
        advise(p, targets, plan.x, plan.z, ln_unit, full.total_mass_kg)
        out.append(p)
        if base is None or len(out) == 2:  # the greedy design keeps the first layout's draw
            base = (p, plan, ln_unit, full.total_mass_kg, full.step_mass_kg)
    if base is not None:
        out.append(_greedy(base[0], base[1], base[2], base[3], base[4], targets, budget))
    return out


def _pct(v) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{100 * v:.1f} %"


def design_table(proposals: list[Proposal], stored_se: dict | None, targets: dict) -> str:
    """Side by side: each parameter's predicted relative SE per layout (and the stored fit's)."""
    from rich import box
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    first = proposals[0]
    unit = first.point.unit
    table = Table(box=box.SIMPLE, title=Text(f"predicted relative standard errors of the default fit (value: "
                                             f"{first.name}, lengths in {unit})"), title_justify="left", pad_edge=False)
    table.add_column("parameter", no_wrap=True)
    table.add_column("value", justify="right")
    if stored_se is not None:
        table.add_column("stored fit", justify="right")
    for p in proposals:
        table.add_column(Text(p.name), justify="right", no_wrap=True)
    if targets:
        table.add_column("target", justify="right")
    names = list(dict.fromkeys(n for p in proposals for n in p.prediction.names))  # a layout may free p
    for name in names:
        v = first.point.value(name)
        cells = [name, f"{v:.4g}"]
        if stored_se is not None:
            stored = stored_se.get(name)
            held = name not in first.prediction.names  # a p on its constraint: no relative SE
            cells.append(_pct(stored / v if stored is not None and v and not held else math.nan))
        cells += [_pct(p.prediction.rel_se.get(name)) for p in proposals]
        if targets:
            cells.append(_pct(targets.get(name)))
        table.add_row(*(Text(c) for c in cells))
    extra = [("markers per test", lambda p: str(p.n_markers)), ("repetitions", lambda p: str(p.repetitions)),
             ("step mass [kg]", lambda p: f"{p.step_mass_kg:.3g}")]
    if targets:
        extra += [("repetitions for target", lambda p: "-" if p.repetitions_needed is None else str(p.repetitions_needed)),
                  ("largest step for target [kg]", lambda p: "none" if p.largest_step_kg is None
                   else f"{p.largest_step_kg:.3g}")]
    for label, cell in extra:
        cells = [label, "", *([""] if stored_se is not None else []), *[cell(p) for p in proposals],
                 *([""] if targets else [])]
        table.add_row(*(Text(c) for c in cells))
    width = shutil.get_terminal_size((200, 24)).columns if sys.stdout.isatty() else 200
    buffer = io.StringIO()
    Console(file=buffer, width=width, color_system=None, force_terminal=False, highlight=False).print(table)
    return "\n".join(line.rstrip() for line in buffer.getvalue().rstrip().splitlines())


def strongest_correlation(pred: Precision) -> str:
    """The predicted correlation of largest magnitude, e.g. 'alpha1 and beta1 correlated -0.99'."""
    corr = np.triu(np.nan_to_num(pred.correlation), 1)
    i, j = np.unravel_index(int(np.argmax(np.abs(corr))), corr.shape)
    if not pred.identified:
        return "the information is singular: some parameter is not identified on this layout"
    return f"strongest predicted correlation {pred.names[i]} and {pred.names[j]}: {corr[i, j]:+.2f}"


def design_command(label: str, layout_paths: list[Path], raw_targets: list[str], budget: int | None,
                   db: str | None, out: Path, echo=print) -> int:
    """The body of ``drawlab design`` (exit status)."""
    from sqlalchemy.orm import Session

    from pipeline import db as dbmod
    from pipeline.design.store import find_scheme, load_as_tested, store_prediction, stored_fit

    targets = parse_targets(raw_targets)
    if budget is not None and budget < 1:
        raise UserError(f"--budget-markers: must be at least 1, got {budget}")
    layouts = [(path, read_layout(path)) for path in layout_paths]
    names = [layout.name for _, layout in layouts]
    if len(set(names)) != len(names):
        raise UserError(f"--layout: two layouts are named {sorted(n for n in names if names.count(n) > 1)[0]!r}")
    engine = dbmod.make_engine(dbmod.resolve_url(db))
    try:
        dbmod.upgrade_to_head(engine)
        with Session(engine) as session:
            try:
                scheme = find_scheme(session, label)
                fit = stored_fit(session, scheme)
                if fit is None and not any(layout.parameters for _, layout in layouts):
                    raise DesignInputError(f"--scheme: scheme {label} has no usable default fit (run drawlab run "
                                           "first) and no layout gives [parameters]")
                tested = load_as_tested(session, scheme, fit.point.unit if fit else "dm")
            except DesignInputError as err:
                raise UserError(str(err)) from None
            proposals = design(tested, fit.point if fit else None, layouts, targets, budget)
            for p in proposals:
                store_prediction(session, scheme.id, p.name, p.prediction, n_markers=p.n_markers,
                                 repetitions=p.repetitions, step_mass_kg=p.step_mass_kg, unit=p.point.unit)
            session.commit()
    finally:
        dbmod.checkpoint(engine)
        engine.dispose()
    echo(design_table(proposals, fit.se if fit else None, targets))
    for p in proposals:
        echo(f"{p.name}: {strongest_correlation(p.prediction)}")
    figure = write_figure(proposals, tested, out)
    echo(f"rows in view design_prediction (scheme {label}); figure: {figure}")
    return 0


def write_figure(proposals: list[Proposal], tested: AsTested, out: Path) -> Path:
    """out/design/design_SCHEME.png: each layout's markers over the fitted IEZ."""
    from pipeline.design.figure import design_figure
    from pipeline.tempfiles import write_atomic

    folder = out / "design"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"design_{tested.label}.png"
    data = design_figure(proposals, tested.label, tested.ore_width_m / LENGTH_UNITS_M[proposals[0].point.unit])
    return write_atomic(path, data)
