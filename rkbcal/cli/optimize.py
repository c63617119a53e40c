"""`rkbcal optimize`: GWO and FPA on the CCD's surface (a thin click layer over stages.optimize)."""

from __future__ import annotations

import click
import pandas as pd

from ..limits import MAX_ITERATIONS, MAX_OPT_SEEDS, MAX_POPULATION, MIN_POPULATION
from ..stages.optimize import REGIONS, SPACES, THRESHOLD_COLUMN
from .common import (
    dash,
    echo_footer,
    model_workdir_option,
    response_option,
    target_option,
)
from .grammar import CASE, Command, case_argument, echo_json_file, json_option


@click.command("optimize", cls=Command, renamed={"--case": CASE, "--seeds": "--optimizer-seeds"})
@case_argument()
@model_workdir_option
@click.option(
    "--optimizer-seeds",
    "seeds",
    default=5,
    show_default=True,
    type=click.IntRange(1, MAX_OPT_SEEDS),
    help="Independent runs of each optimiser (GWO, FPA) on the model, optimiser seeds 0..N-1 (no simulation).",
)
@click.option(
    "--iterations",
    default=1000,
    show_default=True,
    type=click.IntRange(1, MAX_ITERATIONS),
    help="Iterations of each optimiser run.",
)
@click.option(
    "--population",
    default=30,
    show_default=True,
    type=click.IntRange(MIN_POPULATION, MAX_POPULATION),
    help="Wolves (GWO) or flowers (FPA) per optimiser run.",
)
@click.option(
    "--region",
    default="factorial",
    show_default=True,
    type=click.Choice(REGIONS),
    help="factorial: the CCD's coded [-1, 1] box (as the paper); axial: [-a, a], a the CCD's axial distance.",
)
@click.option(
    "--space",
    default="coded",
    show_default=True,
    type=click.Choice(SPACES),
    help="Coordinates the swarms move in (GWO is faster in coded units; FPA does not care).",
)
@target_option
@response_option
@json_option
def optimize_cmd(case_path, workdir, seeds, iterations, population, region, space, target, response, as_json):
    """GWO and FPA on the CCD model (Table 7), the set of all optima, and the recommended point. CASE: the
    case, when W holds none (W/case.toml). --json: W/optimize/optimize.json. --response NAME optimises the
    surface of W/ccd-NAME against the lab's mean of NAME (or --target), into W/optimize-NAME.

    \b
    Examples:
      rkbcal optimize --workdir W
      rkbcal optimize --workdir W --optimizer-seeds 10 --iterations 500 --target 22.5
    """
    from ..stages.optimize import RULE, optimize

    out = optimize(
        workdir,
        case_path,
        seeds=seeds,
        iterations=iterations,
        population=population,
        region=region,
        space=space,
        target=target,
        response=response,
    )
    if as_json:
        echo_json_file(out.files["report"], out.notes, out.files)
        return
    from ..case import MEASURANDS

    angle = out.response == "repose_angle"
    y = "RPA" if angle else out.response
    width = max(9, len(y))
    symbols = list(out.region.symbols)
    of = MEASURANDS[out.measurand] if angle else f"of {out.response}"  # which angle, or which response
    click.echo(
        f"optimize: target {out.target:g} {out.unit} ({'--target' if target is not None else 'lab'}), {of}; "
        f"{out.region.describe()}; "
        f"{seeds} seed(s) x {iterations} iterations x population {population}, {space} units"
    )
    click.echo(
        f"{'algorithm':<12} "
        + " ".join(f"{s:>10}" for s in symbols)
        + f" {y:>{width}} {'RE':>10} {'it<1e-6':>8} {'median':>7} {'min':>5} {'max':>5} {'reached':>8}"
    )
    for _, r in out.summary.iterrows():
        extra = ""
        if r["algorithm"] != "recommended":
            extra = (
                f" {dash(r[THRESHOLD_COLUMN + '_median'], '.0f'):>7} {dash(r[THRESHOLD_COLUMN + '_min'], '.0f'):>5}"
                f" {dash(r[THRESHOLD_COLUMN + '_max'], '.0f'):>5} {int(r['seeds_reaching_1e-6'])}/{seeds:<6}"
            )
        its = r[THRESHOLD_COLUMN]
        click.echo(
            f"{r['algorithm']:<12} "
            + " ".join(f"{dash(r[s], '.5g'):>10}" for s in symbols)
            + f" {dash(r['predicted_' + out.response], '.5g'):>{width}} {dash(r['relative_error'], '.2e'):>10}"
            f" {'-' if pd.isna(its) else str(int(its)):>8}" + extra
        )
    for name in (n for n in out.runs):
        r = out.summary[out.summary["algorithm"] == name].iloc[0]
        click.echo(
            f"spread of {name} over seeds: "
            + ", ".join(
                f"{s} {dash(r[s + '_min'], '.4g')}..{dash(r[s + '_max'], '.4g')} (sd {dash(r[s + '_sd'], '.2g')})"
                for s in symbols
            )
        )
    span = ", ".join(f"{s} {dash(lo, '.5g')}..{dash(hi, '.5g')}" for s, (lo, hi) in out.span.items())
    click.echo(
        f"solutions: {len(out.solutions)} points with predicted {y} = {out.target:g} {out.unit} in the region "
        f"({out.n_branches} branch(es)); span {span}"
    )
    rec = ", ".join(f"{s}={dash(v, '.5g')}" for s, v in out.recommended.items())
    click.echo(
        f"recommended: {rec} (rule: {RULE}); the optimisers' answers differ only by where on the "
        f"solution set they landed"
    )
    echo_footer(out.notes, out.files)


def register(main) -> None:
    main.add_command(optimize_cmd)
