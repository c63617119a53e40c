"""`rkbcal angle`: the repose angle of a dump or a traced lab boundary (a thin click layer over rkbcal.pile)."""

from __future__ import annotations

import math

import click

from ..errors import InputError
from ..limits import MAX_VIEWS
from ..util import fmt_num
from .common import Finite
from .grammar import Command, case_argument, echo_json, json_option


@click.command("angle", cls=Command)
@click.argument("dump", required=False, type=click.Path())
@click.option("--boundary", type=click.Path(), help="CSV of traced boundary points (side,x,y), instead of a DUMP.")
@click.option("--floor", "floor_z", default=0.0, show_default=True, type=Finite(-1000, 1000), help="Floor height, m.")
@click.option(
    "--views",
    default=None,
    type=click.IntRange(1, MAX_VIEWS),
    help="Side views over 180° (default: pile.DEFAULT_VIEWS, 180).",
)
@click.option(
    "--section",
    is_flag=True,
    help="Section views through the apex (the pile surface's own slope) instead of the silhouette a "
    "photograph sees (docs/estimator.md); dumps only.",
)
@json_option
def angle(dump, boundary, floor_z, views, section, as_json):
    """Repose angle of a pile from a LIGGGHTS DUMP, or from a --boundary CSV (the lab method).
    --json: every value of the measurement, the flanks' fits included.

    \b
    Examples:
      rkbcal angle W/jobs/<job>/post/final.dump --views 36
      rkbcal angle --boundary cases/lab-example/repose_1.csv --json
    """
    from .. import pile

    if bool(dump) == bool(boundary):
        raise InputError("give either a DUMP file or --boundary CSV, not both or neither", field="angle")
    if boundary and section:
        raise InputError(
            "--section measures a dump's pile; a traced --boundary is already a silhouette", field="--section"
        )
    if boundary:
        res = pile.boundary_angle(boundary)
    else:
        atoms = pile.read_dump(dump).atoms
        try:
            res = pile.repose_angle(
                atoms,
                floor_z=floor_z,
                n_views=views or pile.DEFAULT_VIEWS,
                view_slab=pile.SECTION_VIEW_DIAMETERS if section else None,
            )
        except InputError as exc:  # the measurement's own messages name no file
            raise (InputError(str(exc), file=dump) if exc.file is None else exc) from None
    data = res.to_dict()
    if as_json:
        echo_json(data)
        return
    # one "key: value" per line: the band rule's angles (same rule for a trace and a dump), the
    # paper's whole-boundary fit, the quality, then the rest
    first = ["mean", "left", "right", "whole", "whole_left", "whole_right", "quality"]
    if not boundary:
        first[3:3] = ["steep", "steep_azimuth", "gentle", "gentle_azimuth", "radial"]
    for key in first + [k for k in data if k not in first]:
        value = data[key]
        if isinstance(value, (list, tuple, dict)):
            continue
        click.echo(f"{key}: {fmt_num(value, '.6g', floats_only=True)}")


@click.command("measure", cls=Command)
@click.argument("dump", type=click.Path())
@case_argument()
@click.option("--floor", "floor_z", default=0.0, show_default=True, type=Finite(-1000, 1000), help="Floor height, m.")
@json_option
def measure(dump, case_path, floor_z, as_json):
    """Every response a LIGGGHTS DUMP allows: the repose angle of a pile (a final dump), the bulk density of
    a settled fill in the tube (a fill dump, post/fill.dump; a final dump's job directory gives its fill's too).
    CASE: the case the dump is of (its tube and beans), for a fill dump outside a job directory. --json: each
    response's values.

    \b
    Examples:
      rkbcal measure W/jobs/<job>/post/final.dump
      rkbcal measure fill.dump cases/rkb.toml --json
    """
    from pathlib import Path

    from .. import bulk_density, pile

    path = Path(dump)
    atoms = pile.read_dump(path).atoms
    job = path.parent.parent if path.parent.name == "post" else None
    is_fill = path.name.endswith("fill.dump")
    out: dict = {}
    if not is_fill:
        try:
            out["repose_angle"] = pile.repose_angle(atoms, floor_z=floor_z).to_dict()
        except InputError as exc:
            raise (InputError(str(exc), file=dump) if exc.file is None else exc) from None
    fill = path if is_fill else (job / "post" / "fill.dump" if job is not None else None)
    has_fill = fill is not None and fill.is_file()
    inputs = _fill_inputs(case_path, job if has_fill else None)  # a job's files are read only for its fill
    if fill is not None and has_fill and inputs is not None:
        fill_atoms = atoms if fill == path else pile.read_dump(fill).atoms
        try:
            bd = bulk_density.bulk_density(fill_atoms, floor_z=floor_z, **inputs)
        except InputError as exc:  # the measurement's own messages name no file: the fill's
            raise (InputError(exc.message, file=str(fill), field=exc.field) if exc.file is None else exc) from None
        out["bulk_density"] = {"file": str(fill), **bd.to_dict()}
    elif is_fill:
        raise InputError(
            "a fill dump outside a job directory needs its case; allowed: rkbcal measure DUMP CASE",
            file=dump,
            field="CASE",
        )
    if as_json:
        echo_json(out)
        return
    if "repose_angle" in out:
        a = out["repose_angle"]
        click.echo(
            f"repose_angle: {fmt_num(a['mean'], '.4g')} deg by the band fit, {fmt_num(a['whole'], '.4g')} deg by "
            f"the whole-boundary fit (quality {a['quality']})"
        )
    if "bulk_density" in out:
        b = out["bulk_density"]
        click.echo(
            f"bulk_density: {fmt_num(b['value'], '.5g')} kg/m^3 below the fill's surface at "
            f"{fmt_num(b['surface_height'] * 1e3, '.4g')} mm, solid fraction {fmt_num(b['solid_fraction'], '.4g')} "
            f"(quality {b['quality']}; {b['file']})"
        )
    else:
        click.echo("bulk_density: not measured (no fill dump beside it, or no CASE given)")


def _fill_inputs(case_path, job) -> dict | None:
    """The tube and the beans of a fill: from CASE, else from the dump's job directory (its params.json and
    bean.clump, each value checked as the case checks it: one line naming the file and the field), else
    None (no job directory, or one from before params.json held the tube and the beans)."""
    from .. import bulk_density
    from ..case import MAX_DENSITY, MAX_LENGTH, MIN_DENSITY, Bean, load_case
    from ..clump import clump_union
    from ..run.deck import CLUMP_FILE
    from ..run.jobs import PARAMS_NAME

    if case_path:
        return bulk_density.case_inputs(load_case(case_path))
    if job is None or not ((job / PARAMS_NAME).is_file() and (job / CLUMP_FILE).is_file()):
        return None
    params = _job_params(job / PARAMS_NAME)
    if params is None:
        return None
    spheres = _job_clump(job / CLUMP_FILE)
    name = str(job / PARAMS_NAME)
    density = _job_number(name, "bean_density", params["bean_density"], MIN_DENSITY, MAX_DENSITY, " kg/m3")
    bean = Bean(spheres=spheres, density=density)
    d = _job_number(name, "tube_diameter", params["tube_diameter"], 0.0, MAX_LENGTH, " m", lo_open=True)
    if d < 2.0 * bean.length:  # the case's rule: insertion needs room for a whole bean inside the tube
        raise InputError(
            f"value {d:g} m is smaller than the bean; allowed: >= {2.0 * bean.length:.4g} m (twice the length "
            f"{bean.length * 1e3:.3g} mm of the bean of {CLUMP_FILE})",
            file=name,
            field="tube_diameter",
        )
    try:
        volume = clump_union(spheres)[0]
    except InputError as exc:
        raise InputError(exc.message, file=str(job / CLUMP_FILE), field=exc.field) from None
    return {"tube_radius": 0.5 * d, "bean_volume": volume, "bean_density": density}


def _job_params(path) -> dict | None:
    """A job's params.json as a JSON object; None when it holds no tube_diameter or bean_density (a job from
    before params.json held them); one line naming the file when it cannot be read as one."""
    import json

    try:
        params = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror or exc}; allowed: a JSON object", file=str(path)) from None
    except (UnicodeDecodeError, ValueError, RecursionError):  # json.JSONDecodeError is a ValueError
        raise InputError("not JSON text; allowed: a JSON object of the job's parameters", file=str(path)) from None
    if not isinstance(params, dict):
        what = "array" if isinstance(params, list) else "string" if isinstance(params, str) else "value"
        raise InputError(
            f"a JSON {what}, not an object; allowed: a JSON object of the job's parameters", file=str(path)
        )
    return params if "tube_diameter" in params and "bean_density" in params else None


def _job_number(file: str, field: str, value, lo: float, hi: float, unit: str, lo_open: bool = False) -> float:
    """A number of params.json in [lo, hi] (lo_open: (lo, hi]), not a bool; one line naming the file and field."""
    import json

    from ..case import range_problem

    allowed = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]{unit}"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        shown = json.dumps(value)  # as the file has it: null, true, "abc"
        raise InputError(f"value {shown[:40]} is not a number; allowed: {allowed}", file=file, field=field)
    try:
        v = float(value)
    except OverflowError:  # a JSON integer of 400 digits
        v = math.inf
    problem = range_problem(v, lo, hi, lo_open=lo_open, unit=unit)
    if problem:
        raise InputError(problem, file=file, field=field)
    return v


def _job_clump(path) -> tuple[tuple[float, float, float, float], ...]:
    """A job's bean.clump: a sphere a line, x y z r in m, within the case's limits for a bean's spheres
    (rkbcal.case: MIN_SPHERE_MM, MAX_SPHERE_MM, MAX_SPHERES); one line naming the file, the line and the
    value otherwise."""
    from ..case import MAX_SPHERE_MM, MAX_SPHERES, MIN_SPHERE_MM, range_problem

    name, bound = str(path), MAX_SPHERE_MM * 1e-3
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror or exc}; allowed: lines of x y z r in m", file=name) from None
    except UnicodeDecodeError:
        raise InputError("not a UTF-8 text file; allowed: lines of x y z r in m", file=name) from None
    spheres = []
    for n, line in enumerate(text.splitlines(), start=1):
        cells = line.split()
        if not cells:
            continue
        if len(cells) != 4:
            raise InputError(f"line {n}: {len(cells)} values; allowed: 4 (x y z r, in m)", file=name, field="spheres")
        row = []
        for col, cell in zip("xyzr", cells):
            try:
                v = float(cell)
            except ValueError:
                raise InputError(
                    f"line {n}: value {cell[:40]!r} is not a number; allowed: a number in m", file=name, field=col
                ) from None
            if col == "r":
                problem = range_problem(v, MIN_SPHERE_MM * 1e-3, bound, unit=" m")
            else:
                problem = None if abs(v) <= bound else f"value {v:g} m is out of range; allowed: |{col}| <= {bound:g} m"
            if problem:
                raise InputError(f"line {n}: {problem}", file=name, field=col)
            row.append(v)
        spheres.append((row[0], row[1], row[2], row[3]))
    if not 1 <= len(spheres) <= MAX_SPHERES:
        raise InputError(
            f"{len(spheres)} spheres; allowed: 1..{MAX_SPHERES} lines of x y z r, in m", file=name, field="spheres"
        )
    return tuple(spheres)


def register(main) -> None:
    main.add_command(angle)
    main.add_command(measure)
