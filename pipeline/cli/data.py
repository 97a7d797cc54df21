"""`drawlab init`, `drawlab ingest` and `drawlab simulate`: the database and what goes into it."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from pipeline.cli.options import DbOption


def init(db: DbOption = None) -> None:
    """Create the database, or bring it to the latest schema; nothing else."""
    from pipeline.store import db as dbmod

    url = dbmod.resolve_url(db)
    engine = dbmod.make_engine(url)
    try:
        dbmod.upgrade_to_head(engine)
    finally:
        engine.dispose()
    typer.echo(f"database at head: {dbmod.display_url(url)}")


def ingest(
    paths: Annotated[list[Path], typer.Argument(metavar="PATH", help="Test folders, or batch folders holding test folders (nested).")],
    db: DbOption = None,
    replace: Annotated[
        bool, typer.Option("--replace", help="Replace a stored test whose content changed (marks its results stale).")
    ] = False,
) -> None:
    """Validate and store recorded tests, each in its own transaction.

    A refused test is reported on stderr (test, file, line, field, reason) and recorded;
    the other tests are still stored. Plausibility warnings are printed one line each
    after their test and stored with it (view test_warning); they refuse nothing. Exit
    status 1 when anything was refused. The format: docs/format.md.
    """
    from pipeline.store import db as dbmod
    from pipeline.store.ingest import ingest_paths

    engine = dbmod.make_engine(dbmod.resolve_url(db))
    try:
        dbmod.upgrade_to_head(engine)
        outcomes = ingest_paths(
            engine, paths, replace=replace, echo=typer.echo, echo_err=lambda m: typer.echo(m, err=True)
        )
    finally:
        engine.dispose()
    refused = sum(o.status == "refused" for o in outcomes)
    raise typer.Exit(1 if refused else 0)


#: --engine dem's defaults: lengths in mm (converted to --length-unit), the rest as they are
DEM_DEFAULTS = dict(dip=55.0, ore_width=None, height=None, grains=4000, grain_size=5.0, drawpoint_width_d=8.0, draw_share=0.3, step_grains=25,
                    marker_spacing=15.0, level_spacing=50.0, friction=0.5, rolling_friction=0.15, walls="grains",
                    heap_orifice_d=20.0, bulk_density=1841.0, thickness=300.0)
DEM_QUICK = dict(grains=400, level_spacing=25.0, heap_orifice_d=12.0)
DEM_OPTIONS = ("dip", "drawpoint_width", "ore_width", "height", "grains", "grain_size", "draw_share", "step_grains",
               "marker_spacing", "level_spacing", "friction", "rolling_friction", "length_unit", "quick", "repose",
               "repose_angle", "walls")
MODEL_OPTIONS = ("preset", "sigma", "step_mass", "step_cv", "scheme")


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _given(ctx: typer.Context, name: str) -> bool:
    """Whether the user gave the option (on the command line or through the environment)."""
    source = ctx.get_parameter_source(name)  # an enum of typer's own click: compared by name
    return source is not None and source.name not in ("DEFAULT", "DEFAULT_MAP")


def simulate(
    ctx: typer.Context,
    out: Annotated[Optional[Path], typer.Argument(
        metavar="OUT", help="Folder to write the batch into (created if missing); not needed with --repose.")] = None,
    engine: Annotated[str, typer.Option(
        metavar="ENGINE", help="'model': tests from drawlab's own flow law and known parameters (the default; how sample_data/ was "
             "made); 'dem': a granular physics twin of the lab model run by LAMMPS (docs/dem.md; needs the 'dem' "
             "extra).")] = "model",
    preset: Annotated[str, typer.Option(metavar="NAME", help="Schemes to simulate: 'table1' (the paper's six schemes).")] = "table1",
    repetitions: Annotated[int, typer.Option(min=1, metavar="N", help="Tests per scheme (dem: seeds SEED, SEED+1, ...).")] = 3,
    seed: Annotated[int, typer.Option(metavar="N", help="Seed of every random stream.")] = 2018,
    sigma: Annotated[float, typer.Option(min=0.0, metavar="X", help="Log-normal scatter of each marker's discharge.")] = 0.12,
    step_mass: Annotated[float, typer.Option(min=1e-6, metavar="KG", help="Nominal mass of a draw step [kg].")] = 2.0,
    step_cv: Annotated[float, typer.Option(min=0.0, metavar="X", help="Log-normal scatter of a step's mass.")] = 0.05,
    scheme: Annotated[
        Optional[list[str]],
        typer.Option(
            metavar="SPEC", help="Custom scheme 'dip_deg,width_mm,alpha,beta,alpha1,beta1,f,z_l' with lengths in dm "
            "(repeatable; replaces the preset)."
        ),
    ] = None,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace test folders that already exist (refused otherwise).")
    ] = False,
    dip: Annotated[Optional[float], typer.Option(
        metavar="DEG", help="dem: footwall dip [degrees from horizontal], above the repose angle, at most 90 (default 55).",
        rich_help_panel="--engine dem")] = None,
    drawpoint_width: Annotated[Optional[float], typer.Option(
        metavar="LENGTH", help="dem: width of the drawpoint in the floor [length unit] (default 8 grain sizes; at 6 the grains "
             "arch).", rich_help_panel="--engine dem")] = None,
    ore_width: Annotated[Optional[float], typer.Option(
        metavar="LENGTH", help="dem: a hanging wall parallel to the footwall at this horizontal distance [length unit], at least "
             "the drawpoint's width (default: none, a vertical side wall at 0.8 x the height left of the "
             "drawpoint).", rich_help_panel="--engine dem")] = None,
    height: Annotated[Optional[float], typer.Option(
        metavar="LENGTH", help="dem: height of the levelled fill [length unit] (default: what --grains needs).",
        rich_help_panel="--engine dem")] = None,
    grains: Annotated[Optional[int], typer.Option(
        metavar="N", help="dem: about this many grains in the settled bed; sets the height (default 4000, --quick 400; not "
             "with --height).", rich_help_panel="--engine dem")] = None,
    grain_size: Annotated[Optional[float], typer.Option(
        metavar="LENGTH", help="dem: mean grain diameter d [length unit] (default 5 mm); diameters uniform in 0.8-1.2 d.",
        rich_help_panel="--engine dem")] = None,
    draw_share: Annotated[Optional[float], typer.Option(
        metavar="SHARE", help="dem: share of the grains drawn before the test stops, above 0, at most 1 (default 0.3).",
        rich_help_panel="--engine dem")] = None,
    step_grains: Annotated[Optional[int], typer.Option(
        metavar="N", help="dem: grains per draw step (default 25); a step's mass from the grains' area, the model thickness "
             "and the bulk density.", rich_help_panel="--engine dem")] = None,
    marker_spacing: Annotated[Optional[float], typer.Option(
        metavar="LENGTH", help="dem: distance of the marker grid's points along a level [length unit] (default 15 mm).",
        rich_help_panel="--engine dem")] = None,
    level_spacing: Annotated[Optional[float], typer.Option(
        metavar="LENGTH", help="dem: distance of the marker levels [length unit], the first at half of it (default 50 mm, --quick "
             "25 mm).", rich_help_panel="--engine dem")] = None,
    friction: Annotated[Optional[float], typer.Option(
        metavar="MU", help="dem: Coulomb friction coefficient of the grains and walls (default 0.5).",
        rich_help_panel="--engine dem")] = None,
    rolling_friction: Annotated[Optional[float], typer.Option(
        metavar="MU", help="dem: rolling resistance coefficient (default 0.15).", rich_help_panel="--engine dem")] = None,
    length_unit: Annotated[Optional[str], typer.Option(
        metavar="UNIT", help="dem: unit of the lengths given here and written in the tests: mm, cm, dm or m (default mm).",
        rich_help_panel="--engine dem")] = None,
    walls: Annotated[Optional[str], typer.Option(
        metavar="KIND", help="dem: 'grains' (rows of frozen grains, rough; the default, faster) or 'region' (LAMMPS granular "
             "region walls, flat).", rich_help_panel="--engine dem")] = None,
    repose_angle: Annotated[Optional[float], typer.Option(
        metavar="DEG", help="dem: write this angle of repose [degrees] instead of running the heap test.",
        rich_help_panel="--engine dem")] = None,
    repose: Annotated[bool, typer.Option(
        "--repose", help="dem: only run the heap test of the grains (with --friction, --rolling-friction, --seed, "
        "--quick) and print their angle of repose; writes nothing.", rich_help_panel="--engine dem")] = False,
    quick: Annotated[bool, typer.Option(
        "--quick", help="dem: a small box (400 grains, levels every 25 mm, a small heap test): seconds a test.",
        rich_help_panel="--engine dem")] = False,
) -> None:
    """Write tests in the lab's format: from drawlab's flow law and known parameters (seeded,
    byte-reproducible), or with --engine dem from a granular (DEM) simulation on LAMMPS.

    An existing test folder of the same name is never replaced without --overwrite: the
    command then writes nothing and exits with status 2. --engine dem writes each test
    folder whole or not at all (Ctrl-C stops cleanly), the raw result beside its lab files
    (dem_raw.nc); the same seed gives the same files (docs/dem.md).
    """
    from pipeline.core.errors import UserError

    if engine not in ("model", "dem"):
        raise UserError(f"--engine: {engine!r} is not one of model, dem")
    wrong = [n for n in (DEM_OPTIONS if engine == "model" else MODEL_OPTIONS) if _given(ctx, n)]
    if wrong:
        raise UserError(f"{_flag(wrong[0])} is an option of --engine {'dem' if engine == 'model' else 'model'}, "
                        f"not of --engine {engine}")
    if engine == "dem":
        _simulate_dem(ctx, out, repetitions=repetitions, seed=seed, overwrite=overwrite, dip=dip,
                      drawpoint_width=drawpoint_width, ore_width=ore_width, height=height, grains=grains,
                      grain_size=grain_size, draw_share=draw_share, step_grains=step_grains,
                      marker_spacing=marker_spacing, level_spacing=level_spacing, friction=friction,
                      rolling_friction=rolling_friction, length_unit=length_unit, walls=walls,
                      repose_angle=repose_angle, repose=repose, quick=quick)
        return
    if out is None:
        raise UserError("OUT is missing: the folder to write the tests into")
    from pipeline.labfiles import simulated
    from pipeline.model import synthetic as sim
    from pipeline.model.theory import TwoZoneParams

    if scheme:
        specs = []
        for text in scheme:
            try:
                d, w, a, b, a1, b1, f, zl = (float(v) for v in text.split(","))
                specs.append(sim.SchemeSpec(d, w, TwoZoneParams(a, b, a1, b1, f, zl, d)))
            except ValueError as exc:
                raise typer.BadParameter(f"{text!r}: {exc}", param_hint="--scheme") from None
    elif preset == "table1":
        specs = sim.table1_schemes()
    else:
        raise typer.BadParameter(f"unknown preset {preset!r} (known: table1)", param_hint="--preset")
    layout = sim.with_layout(sim.Layout(), sigma=sigma, step_mass_kg=step_mass, step_mass_cv=step_cv)
    try:
        folders = simulated.simulate_batch(out, specs, repetitions=repetitions, seed=seed, layout=layout,
                                     overwrite=overwrite)
    except simulated.ExistingTestFolder as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo(f"wrote {len(folders)} tests of {len(specs)} schemes to {out} (truth in {out / 'TRUTH.csv'})")


class _Progress:
    """One line per phase on stderr, rewritten in place on a terminal (else at most every 10 %)."""

    def __init__(self) -> None:
        import sys

        self.tty = sys.stderr.isatty()
        self.last: tuple[str, str] | None = None
        self.shown = -1

    def __call__(self, label: str, phase: str, done: int, total: int) -> None:
        if phase == "draw":
            text = f"{label}: drawing, {done} of {total} grains out"
        else:
            what = {"settle": "settling the fill", "level": "settling after levelling",
                    "heap settle": "settling the silo", "heap": "heap forming"}.get(phase, phase)
            text = f"{label}: {what}, {done} time steps (at most {total})"
        key = (label, phase)
        tenth = int(10 * done / total) if total else 10
        if self.tty:
            typer.echo(f"\r\033[K{text}", err=True, nl=False)
        elif key != self.last or tenth > self.shown:
            typer.echo(text, err=True)
        if key != self.last:
            self.shown = -1
        self.last, self.shown = key, max(self.shown, tenth)

    def close(self) -> None:
        if self.tty and self.last is not None:
            typer.echo("", err=True)
        self.last = None


def _simulate_dem(ctx: typer.Context, out: Optional[Path], *, repetitions: int, seed: int, overwrite: bool,
                  dip, drawpoint_width, ore_width, height, grains, grain_size, draw_share, step_grains,
                  marker_spacing, level_spacing, friction, rolling_friction, length_unit, walls, repose_angle,
                  repose: bool, quick: bool) -> None:
    """--engine dem: check and convert the options (lengths to grain sizes), then run."""
    import math

    from pipeline.core.errors import UserError
    from pipeline.core.units import LENGTH_UNITS

    defaults = {**DEM_DEFAULTS, **(DEM_QUICK if quick else {})}
    unit = length_unit if length_unit is not None else "mm"
    if unit not in LENGTH_UNITS:
        raise UserError(f"--length-unit: {unit!r} is not one of {', '.join(LENGTH_UNITS)}")
    per_mm = LENGTH_UNITS[unit] / LENGTH_UNITS["mm"]  # this unit in one mm

    def value(name, given, low=None, high=None, low_open=True, high_open=False, what="", mm=False):
        v = given if given is not None else (defaults.get(name) * per_mm if mm else defaults.get(name))
        if v is None:
            return None
        if not math.isfinite(v) or (low is not None and (v <= low if low_open else v < low)) or \
                (high is not None and (v >= high if high_open else v > high)):
            raise UserError(f"{_flag(name)}: {v:g} is out of range ({what})")
        return v

    dip_v = value("dip", dip, 0.0, 90.0, what="above 0, at most 90 degrees")
    d = value("grain_size", grain_size, 0.0, what="above 0", mm=True)
    share = value("draw_share", draw_share, 0.0, 1.0, what="above 0, at most 1")
    mu = value("friction", friction, 0.0, low_open=False, what="at least 0")
    mu_r = value("rolling_friction", rolling_friction, 0.0, low_open=False, what="at least 0")
    wall_kind = walls if walls is not None else defaults["walls"]
    if wall_kind not in ("grains", "region"):
        raise UserError(f"--walls: {wall_kind!r} is not one of grains, region")
    if repose_angle is not None:
        value("repose_angle", repose_angle, 0.0, 90.0, high_open=True, what="above 0, below 90 degrees")
        if repose_angle >= dip_v:
            raise UserError(f"--repose-angle: {repose_angle:g} must be below the dip ({dip_v:g}), as in any lab test")
    if repose and out is not None:
        raise UserError("--repose runs the heap test only and writes nothing: leave OUT out")
    if not repose and out is None:
        raise UserError("OUT is missing: the folder to write the tests into")

    from pipeline.labfiles import dem

    material = dem.Material(friction=mu, rolling_friction=mu_r)
    heap = dem.heap_settings(material, seed, defaults["heap_orifice_d"])
    if repose:
        progress = _Progress()
        try:
            result = dem.heap_test(heap, lambda *a: progress("heap test", *a))
        except KeyboardInterrupt:
            progress.close()
            typer.echo("stopped (Ctrl-C): no angle", err=True)
            raise typer.Exit(130) from None
        progress.close()
        typer.echo(f"angle of repose {result.angle_deg:.1f} deg (flanks {result.left_deg:.1f} and "
                   f"{result.right_deg:.1f} deg; heap of {result.n_grains} grains, {result.heap_height:.1f} d high; "
                   f"friction {mu:g}, rolling friction {mu_r:g}, seed {seed}; {result.seconds:.1f} s)")
        return

    step_n = int(value("step_grains", step_grains, 1, low_open=False, what="at least 1"))
    w_dp = value("drawpoint_width", drawpoint_width, 0.0, what="above 0") if drawpoint_width is not None \
        else defaults["drawpoint_width_d"] * d
    if w_dp < 2 * material.d_max * d:
        raise UserError(f"--drawpoint-width: {w_dp:g} {unit} is narrower than two of the largest grains "
                        f"({2 * material.d_max * d:g} {unit}): nothing would flow")
    w_ore = value("ore_width", ore_width, 0.0, what="above 0")
    if w_ore is not None and w_ore < w_dp:
        raise UserError(f"--ore-width: {w_ore:g} {unit} is less than the drawpoint's width ({w_dp:g} {unit}): the "
                        "hanging wall's foot would lie over the drawpoint")
    if height is not None and grains is not None:
        raise UserError("--height and --grains both set the size of the bed: give one of them")
    h = value("height", height, 0.0, what="above 0")
    if h is not None and h < 4 * d:
        raise UserError(f"--height: {h:g} {unit} is less than 4 grain sizes ({4 * d:g} {unit})")
    n = None if h is not None else int(value("grains", grains, 50, low_open=False, what="at least 50"))
    spacing = value("marker_spacing", marker_spacing, 0.0, what="above 0", mm=True)
    levels = value("level_spacing", level_spacing, 0.0, what="above 0", mm=True)
    if spacing < d or levels < d:
        raise UserError(f"--{'marker' if spacing < d else 'level'}-spacing: less than a grain size ({d:g} {unit}): "
                        "two markers would share a grain")

    from pipeline.labfiles import dem_folders as folders
    from pipeline.labfiles.simulated import ExistingTestFolder

    base = dem.draw_settings(n_grains=n, fill_height=None if h is None else h / d, dip_deg=dip_v,
                             drawpoint_width=w_dp / d, ore_width=None if w_ore is None else w_ore / d,
                             material=material, seed=seed, draw_fraction=share, walls=wall_kind)
    mapping = folders.LabMapping(
        length_unit=unit, grain_size=d, level_spacing=levels, marker_spacing=spacing, grains_per_step=step_n,
        bulk_density_kg_m3=defaults["bulk_density"], model_thickness=defaults["thickness"] * per_mm,
        repose_angle_deg=repose_angle if repose_angle is not None else 0.0,
        repose_source="given with --repose-angle" if repose_angle is not None else "")
    progress = _Progress()
    written: list[Path] = []

    def done(folder: Path, result) -> None:
        progress.close()
        written.append(folder)
        t = result.timings
        typer.echo(f"wrote {folder}: {result.ids.size} grains, {result.exit_id.size} drawn ({result.stop_reason}), "
                   f"settling {t['settle']:.1f} s, drawing {t['draw']:.1f} s")

    try:
        batch = folders.simulate_dem_batch(
            out, base, mapping, repetitions, heap=None if repose_angle is not None else heap, overwrite=overwrite,
            progress=progress, on_written=done)
    except ExistingTestFolder as exc:
        raise UserError(str(exc)) from None
    except KeyboardInterrupt:
        progress.close()
        typer.echo(f"stopped (Ctrl-C): {len(written)} of {repetitions} tests written, each whole; "
                   "no folder was left half-written", err=True)
        raise typer.Exit(130) from None
    progress.close()
    source = "given" if repose_angle is not None else "heap test"
    tests = f"{len(batch.folders)} DEM test{'s' if len(batch.folders) != 1 else ''}"
    typer.echo(f"wrote {tests} to {out}; angle of repose {batch.mapping.repose_angle_deg:.1f} deg ({source}); "
               f"raw results in each folder's {folders.RAW_FILE}")
