"""`rkbcal screen`: Plackett-Burman screening (a thin click layer over stages.screen)."""

from __future__ import annotations

import click

from ..limits import MAX_CENTER_POINTS
from ..util import fmt_num
from .common import (
    Finite,
    doe_options,
    response_option,
    run_options,
    runs_line,
    stage_footer,
    stage_repeats,
)
from .grammar import Command, case_argument, echo_json_file, json_option


@click.command("screen", cls=Command)
@case_argument()
@doe_options
@run_options("screen")
@click.option(
    "--alpha",
    default=None,
    type=Finite(0, 1, min_open=True, max_open=True),
    help="Significance level (default: the case's run.alpha).",
)
@click.option(
    "--center-points",
    default=1,
    show_default=True,
    type=click.IntRange(0, MAX_CENTER_POINTS),
    help="Centre points added to the Plackett-Burman design.",
)
@response_option
@json_option
def screen_cmd(
    runner, case_path, workdir, repeats, results, results_convention, target_se, alpha, center_points, response, as_json
):
    """Plackett-Burman screening of the case's factors (copies CASE into the work directory;
    CASE may be left out when W already holds one). --json: W/screen/summary.json.

    \b
    Examples:
      rkbcal screen cases/rkb.toml --workdir W --repeats 2
      rkbcal screen cases/rkb.toml --workdir W --results tests/data/stages/table3_corrected_pa.csv
    """
    from ..stages.screen import screen

    repeats = stage_repeats(
        workdir, case_path, repeats, target_se, stage="screen", results=results, as_json=as_json, response=response
    )
    out = screen(
        workdir,
        case_path,
        runner=runner,
        results=results,
        results_convention=results_convention,
        repeats=repeats,
        alpha=alpha,
        center_points=center_points,
        response=response,
    )
    if as_json:
        echo_json_file(out.files["summary"], out.notes, out.files)
        return
    click.echo(runs_line("screen", out))
    click.echo(
        f"first-order model of {out.response} ({out.unit}): intercept {fmt_num(out.result.intercept)}, "
        f"R2 {fmt_num(out.result.r2)}, "
        f"adj R2 {fmt_num(out.result.adj_r2)}, residual df {out.result.df_resid}"
    )
    click.echo(f"{'rank':>4} {'factor':<24} {'coef':>9} {'effect':>9} {'t':>8} {'F':>9} {'p':>8}")
    for r in out.effects.sort_values("rank").itertuples():
        mark = " *" if r.significant else ""
        click.echo(
            f"{r.rank:>4} {r.symbol + ' ' + r.name:<24} {fmt_num(r.coefficient):>9} {fmt_num(r.effect):>9} "
            f"{fmt_num(r.t):>8} {fmt_num(r.F):>9} {fmt_num(r.p):>8}{mark}"
        )
    click.echo(f"pareto order: {' > '.join(out.pareto_order)}")
    click.echo(f"significant (p < {out.alpha:g}): {', '.join(out.significant) or 'none'}")
    if not out.significant:
        click.echo(
            "note: nothing significant; `rkbcal ascent --factors C,D` forces the factors to move, "
            "`--alpha` selects by a larger level"
        )
    stage_footer(out)


def register(main) -> None:
    main.add_command(screen_cmd)
