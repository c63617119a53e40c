"""`rkbcal ascent`: steepest ascent (a thin click layer over stages.ascent)."""

from __future__ import annotations

import click

from ..limits import MAX_ASCENT_STEP, MAX_STEPS
from ..stages.ascent import DEFAULT_STEP, DEFAULT_STEPS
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


def _check_response(kwargs: dict, case) -> None:
    """--response against the case (a known name, a lab mean of it to walk toward), before W is locked."""
    if case is not None and kwargs.get("response") is not None:
        from ..run.workdir import lab_value, stage_response
        from ..stages.ascent import STAGE

        lab_value(case, stage_response(case, kwargs["response"], STAGE)[0])


@click.command("ascent", cls=Command, renamed={"--case": CASE})
@case_argument()
@doe_options
@run_options("ascent", check=_check_response)
@click.option(
    "--step",
    default=DEFAULT_STEP,
    show_default=True,
    type=Finite(min=0, max=MAX_ASCENT_STEP, min_open=True),
    help="Coded move of the base factor (largest |coefficient|) per step.",
)
@click.option(
    "--steps",
    default=DEFAULT_STEPS,
    show_default=True,
    type=click.IntRange(2, MAX_STEPS),
    help="Points on the path, the start included (Table 5 has 8).",
)
@click.option(
    "--factors",
    default=None,
    metavar="C,D",
    help="Factors to move (symbols or names), instead of the screening's significant ones.",
)
@click.option(
    "--alpha",
    default=None,
    type=Finite(0, 1, min_open=True, max_open=True),
    help="Significance level of the screening: move the factors with p < ALPHA instead of W/screen/significant.csv.",
)
@click.option(
    "--direction",
    default="auto",
    show_default=True,
    type=click.Choice(["auto", "up", "down"]),
    help="auto: toward the measured RPA (the lab's mean of --response) from the first-order model's prediction "
    "at the start.",
)
@response_option
@json_option
def ascent_cmd(
    runner,
    case_path,
    workdir,
    repeats,
    results,
    results_convention,
    target_se,
    step,
    steps,
    factors,
    alpha,
    direction,
    response,
    as_json,
):
    """Steepest ascent along the significant factors; writes the CCD region. CASE: the case, when W
    holds none (W/case.toml). --json: W/ascent/summary.json. --response NAME walks the first-order model of
    W/screen-NAME toward the lab's mean of NAME, into W/ascent-NAME.

    \b
    Examples:
      rkbcal ascent --workdir W
      rkbcal ascent cases/rkb.toml --workdir W --results tests/data/paper/table5.csv --factors C,D
    """
    from ..stages.ascent import ascent

    repeats = stage_repeats(
        workdir, case_path, repeats, target_se, stage="ascent", results=results, as_json=as_json, response=response
    )
    out = ascent(
        workdir,
        case_path,
        runner=runner,
        results=results,
        results_convention=results_convention,
        repeats=repeats,
        step=step,
        steps=steps,
        factors=factors,
        alpha=alpha,
        direction=direction,
        response=response,
    )
    if as_json:
        echo_json_file(out.files["summary"], out.notes, out.files)
        return
    angle = out.response == "repose_angle"
    y, of = ("RPA", "") if angle else (out.response, f" of {out.response}")
    click.echo(runs_line("ascent", out))
    if not out.external:
        word = "ascent" if out.sign > 0 else "descent"
        coefs = ", ".join(f"{s} {fmt_num(c)}" for s, c in out.coefficients.items())
        click.echo(
            f"direction: steepest {word} of the first-order model{of} (coefficients {coefs}); "
            f"base {out.base}, step {out.step:g} coded"
        )
    width = max(8, len(y))
    click.echo(f"{'point':>5} " + " ".join(f"{s:>10}" for s in out.symbols) + f" {y:>{width}} {'RE %':>7}")
    for _, r in out.path.iterrows():
        mark = "  <- best" if r["best"] else ""
        click.echo(
            f"{int(r['point']):>5} "
            + " ".join(f"{fmt_num(r[s]):>10}" for s in out.symbols)
            + f" {fmt_num(r[out.response]):>{width}} {fmt_num(100 * r['relative_error'], '.2f'):>7}{mark}"
        )
    click.echo(
        f"best: point {out.best_point}, {y} {fmt_num(out.best_angle)} {out.unit} vs measured {fmt_num(out.measured)} "
        f"(relative error {100 * out.best_relative_error:.2f} %)"
    )
    click.echo(
        "region: " + ", ".join(f"{r.symbol} {fmt_num(r.low)}..{fmt_num(r.high)}" for r in out.region.itertuples())
    )
    stage_footer(out)


def register(main) -> None:
    main.add_command(ascent_cmd)
