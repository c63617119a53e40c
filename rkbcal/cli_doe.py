"""CLI for the DOE stages: `rkbcal screen`, `rkbcal ascent`, `rkbcal ccd` (a thin click layer)."""

from __future__ import annotations

import click

from .cli_common import num as _f
from .cli_common import progress as _progress
from .cli_common import RESULTS_CONVENTION, Finite, case_option, echo_footer, run_options
from .limits import MAX_ASCENT_STEP, MAX_CENTER_POINTS, MAX_REPEATS, MAX_STEPS
from .stages.ascent import DEFAULT_STEP, DEFAULT_STEPS
from .stages.ccd import DEFAULT_CENTER_POINTS
from .cli_noise import stage_repeats, target_se_option


def _common(func):
    opts = [
        click.option("--workdir", default="work", show_default=True, type=click.Path(file_okay=False),
                     help="Work directory (holds case.toml, jobs/ and one folder per stage)."),
        click.option("--repeats", default=None, type=click.IntRange(1, MAX_REPEATS),
                     help="Repeats per design point, each with its own seed (default: the case's run.repeats)."),
        click.option("--results", default=None, type=click.Path(dir_okay=False),
                     help="Analyse this CSV instead of simulating (factor columns by symbol or name in natural "
                          "units, repose_angle in deg, optional seed/point)."),
        RESULTS_CONVENTION,
        target_se_option,
    ]
    for opt in reversed(opts):
        func = opt(func)
    return func


def _footer(out) -> None:
    echo_footer(out.notes, out.files, out.failed)


def _runs_line(stage: str, out) -> str:
    src = "external results" if out.external else "simulations"
    return (f"{stage}: case {out.case_name}, {len(out.design)} points, {out.n_runs} {src} "
            f"({out.n_valid} valid, {len(out.failed)} failed)")


@click.command("screen")
@click.argument("case_path", metavar="CASE", required=False, type=click.Path(dir_okay=False))
@_common
@run_options("screen")
@click.option("--alpha", default=None, type=Finite(0, 1, min_open=True, max_open=True),
              help="Significance level (default: the case's run.alpha).")
@click.option("--center-points", default=1, show_default=True, type=click.IntRange(0, MAX_CENTER_POINTS),
              help="Centre points added to the Plackett-Burman design.")
def screen_cmd(case_path, workdir, jobs_n, repeats, results, results_convention, target_se, ranks, timeout, quiet,
               alpha, center_points):
    """Plackett-Burman screening of the case's factors (copies CASE into the work directory;
    CASE may be left out when W already holds one)."""
    from .stages.screen import screen

    repeats = stage_repeats(workdir, case_path, repeats, target_se, stage="screen", results=results)
    out = screen(case_path, workdir, jobs=jobs_n, results=results, results_convention=results_convention, repeats=repeats, alpha=alpha,
                 center_points=center_points, ranks=ranks, timeout=timeout,
                 progress=None if quiet else _progress)
    click.echo(_runs_line("screen", out))
    click.echo(f"first-order model: intercept {_f(out.result.intercept)}, R2 {_f(out.result.r2)}, "
               f"adj R2 {_f(out.result.adj_r2)}, residual df {out.result.df_resid}")
    click.echo(f"{'rank':>4} {'factor':<24} {'coef':>9} {'effect':>9} {'t':>8} {'F':>9} {'p':>8}")
    for r in out.effects.sort_values("rank").itertuples():
        mark = " *" if r.significant else ""
        click.echo(f"{r.rank:>4} {r.symbol + ' ' + r.name:<24} {_f(r.coefficient):>9} {_f(r.effect):>9} "
                   f"{_f(r.t):>8} {_f(r.F):>9} {_f(r.p):>8}{mark}")
    click.echo(f"pareto order: {' > '.join(out.pareto_order)}")
    click.echo(f"significant (p < {out.alpha:g}): {', '.join(out.significant) or 'none'}")
    if not out.significant:
        click.echo("note: nothing significant; `rkbcal ascent --factors C,D` forces the factors to move, "
                   "`--alpha` selects by a larger level")
    _footer(out)


@click.command("ascent")
@_common
@run_options("ascent")
@case_option
@click.option("--step", default=DEFAULT_STEP, show_default=True, type=Finite(min=0, max=MAX_ASCENT_STEP, min_open=True),
              help="Coded move of the base factor (largest |coefficient|) per step.")
@click.option("--steps", default=DEFAULT_STEPS, show_default=True, type=click.IntRange(2, MAX_STEPS),
              help="Points on the path, the start included (Table 5 has 8).")
@click.option("--factors", default=None, metavar="C,D",
              help="Factors to move (symbols or names), instead of the screening's significant ones.")
@click.option("--alpha", default=None, type=Finite(0, 1, min_open=True, max_open=True),
              help="Move the factors with screening p < ALPHA instead of W/screen/significant.csv.")
@click.option("--direction", default="auto", show_default=True, type=click.Choice(["auto", "up", "down"]),
              help="auto: toward the measured RPA from the first-order model's prediction at the start.")
def ascent_cmd(workdir, jobs_n, repeats, results, results_convention, target_se, ranks, timeout, quiet, case_path, step,
               steps, factors, alpha, direction):
    """Steepest ascent along the significant factors; writes the CCD region."""
    from .stages.ascent import ascent

    repeats = stage_repeats(workdir, case_path, repeats, target_se, stage="ascent", results=results)
    out = ascent(workdir, case_path=case_path, jobs=jobs_n, results=results, results_convention=results_convention, repeats=repeats, step=step,
                 steps=steps, factors=factors, alpha=alpha, direction=direction, ranks=ranks, timeout=timeout,
                 progress=None if quiet else _progress)
    click.echo(_runs_line("ascent", out))
    if not out.external:
        word = "ascent" if out.sign > 0 else "descent"
        coefs = ", ".join(f"{s} {_f(c)}" for s, c in out.coefficients.items())
        click.echo(f"direction: steepest {word} of the first-order model (coefficients {coefs}); "
                   f"base {out.base}, step {out.step:g} coded")
    click.echo(f"{'point':>5} " + " ".join(f"{s:>10}" for s in out.symbols) + f" {'RPA':>8} {'RE %':>7}")
    for _, r in out.path.iterrows():
        mark = "  <- best" if r["best"] else ""
        click.echo(f"{int(r['point']):>5} " + " ".join(f"{_f(r[s]):>10}" for s in out.symbols)
                   + f" {_f(r['repose_angle']):>8} {_f(100 * r['relative_error'], '.2f'):>7}{mark}")
    click.echo(f"best: point {out.best_point}, RPA {_f(out.best_angle)} deg vs measured {_f(out.measured)} "
               f"(relative error {100 * out.best_relative_error:.2f} %)")
    click.echo("region: " + ", ".join(f"{r.symbol} {_f(r.low)}..{_f(r.high)}" for r in out.region.itertuples()))
    _footer(out)


@click.command("ccd")
@_common
@run_options("ccd")
@case_option
@click.option("--center-points", default=DEFAULT_CENTER_POINTS, show_default=True,
              type=click.IntRange(1, MAX_CENTER_POINTS),
              help="Centre runs of the CCD.")
@click.option("--factors", default=None, metavar="C,D",
              help="Factors of the model when the region comes from --results (default: those that vary).")
@click.option("--alpha", default=None, type=Finite(0, 1, min_open=True, max_open=True),
              help="Significance level for marking model terms (default: the case's run.alpha).")
def ccd_cmd(workdir, jobs_n, repeats, results, results_convention, target_se, ranks, timeout, quiet, case_path,
            center_points, factors, alpha):
    """Rotatable central composite design over the ascent's region; fits the quadratic model."""
    from .stages.ccd import ccd

    repeats = stage_repeats(workdir, case_path, repeats, target_se, stage="ccd", results=results)
    out = ccd(workdir, case_path=case_path, jobs=jobs_n, results=results, results_convention=results_convention, repeats=repeats,
              center_points=center_points, factors=factors, alpha=alpha, ranks=ranks, timeout=timeout,
              progress=None if quiet else _progress)
    m, st, can = out.model, out.model.statistics, out.model.canonical
    click.echo(_runs_line("ccd", out) + f", alpha {out.alpha:.5g}")
    click.echo("region: " + ", ".join(f"{r.symbol} {_f(r.low)}..{_f(r.high)}" for r in out.region.itertuples()))
    coded = " ".join(f"{'+' if v >= 0 else '-'} {abs(v):.4g}{'' if t == 'Intercept' else '*' + t}"
                     for t, v in m.coefficients.items())
    click.echo(f"RPA (coded) = {coded.lstrip('+ ')}")
    natural = " ".join(f"{'+' if v >= 0 else '-'} {abs(v):.6g}{'' if t == 'Intercept' else '*' + t}"
                       for t, v in m.coefficients_natural.items())
    click.echo(f"RPA (natural) = {natural.lstrip('+ ')}")
    click.echo(f"{'source':<12} {'SS':>10} {'df':>3} {'F':>9} {'p':>8}")
    for source, r in m.anova.iterrows():
        click.echo(f"{source:<12} {_f(r['sum_sq']):>10} {int(r['df']):>3} {_f(r['F']):>9} {_f(r['p']):>8}")
    click.echo(f"R2 {_f(st.r2)}, adj R2 {_f(st.adj_r2)}, pred R2 {_f(st.pred_r2)} (PRESS {_f(st.press)}), "
               f"lack of fit p {_f(st.lack_of_fit_p)}, adeq precision {_f(st.adeq_precision)}")
    stat = ", ".join(f"{s}={_f(v)}" for s, v in can.stationary_natural.items())
    click.echo(f"canonical: {can.nature}, stationary point {stat} (coded distance {_f(can.distance_coded)}), "
               f"predicted {_f(can.predicted)}; eigenvalues {', '.join(_f(v) for v in can.eigenvalues)}")
    _footer(out)


def register(main) -> None:
    for cmd in (screen_cmd, ascent_cmd, ccd_cmd):
        main.add_command(cmd)
