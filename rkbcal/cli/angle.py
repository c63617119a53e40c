"""`rkbcal angle`: the repose angle of a dump or a traced lab boundary (a thin click layer over rkbcal.pile)."""

from __future__ import annotations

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
    inputs = _fill_inputs(case_path, job)
    if fill is not None and fill.is_file() and inputs is not None:
        fill_atoms = atoms if fill == path else pile.read_dump(fill).atoms
        bd = bulk_density.bulk_density(fill_atoms, floor_z=floor_z, **inputs)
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
    bean.clump), else None."""
    import json

    from .. import bulk_density
    from ..case import load_case
    from ..clump import clump_union

    if case_path:
        return bulk_density.case_inputs(load_case(case_path))
    try:
        params = json.loads((job / "params.json").read_text())
        rows = (job / "bean.clump").read_text().split("\n")
        spheres = tuple(tuple(float(v) for v in row.split()) for row in rows if row.strip())
        return {
            "tube_radius": 0.5 * float(params["tube_diameter"]),
            "bean_volume": clump_union(spheres)[0],
            "bean_density": float(params["bean_density"]),
        }
    except (TypeError, OSError, ValueError, KeyError):  # no job directory, or one from before params held these
        return None


def register(main) -> None:
    main.add_command(angle)
    main.add_command(measure)
