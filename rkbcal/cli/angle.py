"""`rkbcal angle`: the repose angle of a dump or a traced lab boundary (a thin click layer over rkbcal.pile)."""

from __future__ import annotations

import click

from ..errors import InputError
from ..limits import MAX_VIEWS
from ..util import fmt_num
from .common import Finite
from .grammar import Command, echo_json, json_option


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


def register(main) -> None:
    main.add_command(angle)
