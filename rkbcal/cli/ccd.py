"""`rkbcal ccd`: the rotatable central composite design (a thin click layer over stages.ccd)."""

from __future__ import annotations

import click

from ..limits import MAX_CENTER_POINTS
from ..stages.ccd import DEFAULT_CENTER_POINTS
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
from .grammar import CASE, Command, case_argument, echo_json_file, json_option


@click.command("ccd", cls=Command, renamed={"--case": CASE})
@case_argument()
@doe_options
@run_options("ccd")
@click.option(
    "--center-points",
    default=DEFAULT_CENTER_POINTS,
    show_default=True,
    type=click.IntRange(1, MAX_CENTER_POINTS),
    help="Centre runs of the CCD.",
)
@click.option(
    "--factors",
    default=None,
    metavar="C,D",
    help="Factors of the model when the region comes from --results (default: those that vary).",
)
@click.option(
    "--alpha",
    default=None,
    type=Finite(0, 1, min_open=True, max_open=True),
    help="Significance level for marking model terms (default: the case's run.alpha).",
)
@response_option
@json_option
def ccd_cmd(
    runner,
    case_path,
    workdir,
    repeats,
    results,
    results_convention,
    target_se,
    center_points,
    factors,
    alpha,
    response,
    as_json,
):
    """Rotatable central composite design over the ascent's region; fits the quadratic model. CASE: the
    case, when W holds none (W/case.toml). --json: W/ccd/model.json.

    \b
    Examples:
      rkbcal ccd --workdir W
      rkbcal ccd cases/rkb.toml --workdir W --results tests/data/paper/table6.csv
    """
    from ..stages.ccd import ccd

    repeats = stage_repeats(
        workdir, case_path, repeats, target_se, stage="ccd", results=results, as_json=as_json, response=response
    )
    out = ccd(
        workdir,
        case_path,
        runner=runner,
        results=results,
        results_convention=results_convention,
        repeats=repeats,
        center_points=center_points,
        factors=factors,
        alpha=alpha,
        response=response,
    )
    if as_json:
        echo_json_file(out.files["model"], out.notes, out.files)
        return
    m, st, can = out.model, out.model.statistics, out.model.canonical
    click.echo(runs_line("ccd", out) + f", alpha {out.alpha:.5g}")
    click.echo(
        "region: " + ", ".join(f"{r.symbol} {fmt_num(r.low)}..{fmt_num(r.high)}" for r in out.region.itertuples())
    )
    coded = " ".join(
        f"{'+' if v >= 0 else '-'} {abs(v):.4g}{'' if t == 'Intercept' else '*' + t}" for t, v in m.coefficients.items()
    )
    y = "RPA" if out.response == "repose_angle" else f"{out.response} ({out.unit})"
    click.echo(f"{y} (coded) = {coded.lstrip('+ ')}")
    natural = " ".join(
        f"{'+' if v >= 0 else '-'} {abs(v):.6g}{'' if t == 'Intercept' else '*' + t}"
        for t, v in m.coefficients_natural.items()
    )
    click.echo(f"{y} (natural) = {natural.lstrip('+ ')}")
    click.echo(f"{'source':<12} {'SS':>10} {'df':>3} {'F':>9} {'p':>8}")
    for source, r in m.anova.iterrows():
        click.echo(
            f"{source:<12} {fmt_num(r['sum_sq']):>10} {int(r['df']):>3} {fmt_num(r['F']):>9} {fmt_num(r['p']):>8}"
        )
    click.echo(
        f"R2 {fmt_num(st.r2)}, adj R2 {fmt_num(st.adj_r2)}, pred R2 {fmt_num(st.pred_r2)} "
        f"(PRESS {fmt_num(st.press)}), lack of fit p {fmt_num(st.lack_of_fit_p)}, "
        f"adeq precision {fmt_num(st.adeq_precision)}"
    )
    stat = ", ".join(f"{s}={fmt_num(v)}" for s, v in can.stationary_natural.items())
    click.echo(
        f"canonical: {can.nature}, stationary point {stat} (coded distance {fmt_num(can.distance_coded)}), "
        f"predicted {fmt_num(can.predicted)}; eigenvalues {', '.join(fmt_num(v) for v in can.eigenvalues)}"
    )
    stage_footer(out)


def register(main) -> None:
    main.add_command(ccd_cmd)
