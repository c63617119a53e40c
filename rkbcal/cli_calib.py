"""CLI for the calibration stages: `rkbcal optimize`, `rkbcal validate` (a thin click layer)."""

from __future__ import annotations


import click
import pandas as pd

from .cli_common import num
from .cli_common import progress as _progress
from .cli_common import Finite, case_option, echo_footer, run_options
from .limits import MAX_ITERATIONS, MAX_OPT_SEEDS, MAX_POPULATION, MAX_REPEATS, MIN_POPULATION

from .stages.optimize import REGIONS, SPACES, THRESHOLD_COLUMN
from .stages.validate import DEFAULT_MARGIN_PERCENT, POINTS
from .cli_noise import stage_repeats, target_se_option


def _f(v, fmt=".6g") -> str:
    return num(v, fmt, nan="-")


_target = click.option("--target", default=None, type=Finite(0, 90, min_open=True, max_open=True), metavar="DEG",
                       help="Target angle instead of the lab's (W/case.toml's lab.repose_angle_mean), deg.")

_workdir = click.option("--workdir", default="work", show_default=True, type=click.Path(file_okay=False),
                        help="Work directory (holds case.toml, ccd/model.json, ...).")


@click.command("optimize")
@_workdir
@case_option
@click.option("--seeds", default=5, show_default=True, type=click.IntRange(1, MAX_OPT_SEEDS),
              help="Runs per algorithm, seeds 0..N-1.")
@click.option("--iterations", default=1000, show_default=True, type=click.IntRange(1, MAX_ITERATIONS))
@click.option("--population", default=30, show_default=True, type=click.IntRange(MIN_POPULATION, MAX_POPULATION))
@click.option("--region", default="factorial", show_default=True, type=click.Choice(REGIONS),
              help="factorial: the CCD's coded [-1, 1] box (as the paper); axial: [-alpha, alpha].")
@click.option("--space", default="coded", show_default=True, type=click.Choice(SPACES),
              help="Coordinates the swarms move in (GWO is faster in coded units; FPA does not care).")
@_target
def optimize_cmd(workdir, case_path, seeds, iterations, population, region, space, target):
    """GWO and FPA on the CCD model (Table 7), the set of all optima, and the recommended point."""
    from .stages.optimize import RULE, optimize_stage

    out = optimize_stage(workdir, case_path, seeds=seeds, iterations=iterations, population=population,
                         region=region, space=space, target=target)
    symbols = list(out.region.symbols)
    click.echo(f"optimize: target {out.target:g} deg ({'--target' if target is not None else 'lab'}), "
               f"{out.region.describe()}; "
               f"{seeds} seed(s) x {iterations} iterations x population {population}, {space} units")
    click.echo(f"{'algorithm':<12} " + " ".join(f"{s:>10}" for s in symbols)
               + f" {'RPA':>9} {'RE':>10} {'it<1e-6':>8} {'median':>7} {'min':>5} {'max':>5} {'reached':>8}")
    for _, r in out.summary.iterrows():
        extra = ""
        if r["algorithm"] != "recommended":
            extra = (f" {_f(r[THRESHOLD_COLUMN + '_median'], '.0f'):>7} {_f(r[THRESHOLD_COLUMN + '_min'], '.0f'):>5}"
                     f" {_f(r[THRESHOLD_COLUMN + '_max'], '.0f'):>5} {int(r['seeds_reaching_1e-6'])}/{seeds:<6}")
        its = r[THRESHOLD_COLUMN]
        click.echo(f"{r['algorithm']:<12} " + " ".join(f"{_f(r[s], '.5g'):>10}" for s in symbols)
                   + f" {_f(r['predicted_repose_angle'], '.5g'):>9} {_f(r['relative_error'], '.2e'):>10}"
                   f" {'-' if pd.isna(its) else str(int(its)):>8}" + extra)
    for name in (n for n in out.runs):
        r = out.summary[out.summary["algorithm"] == name].iloc[0]
        click.echo(f"spread of {name} over seeds: " + ", ".join(
            f"{s} {_f(r[s + '_min'], '.4g')}..{_f(r[s + '_max'], '.4g')} (sd {_f(r[s + '_sd'], '.2g')})"
            for s in symbols))
    span = ", ".join(f"{s} {_f(lo, '.5g')}..{_f(hi, '.5g')}" for s, (lo, hi) in out.span.items())
    click.echo(f"solutions: {len(out.solutions)} points with predicted RPA = {out.target:g} deg in the region "
               f"({out.n_branches} branch(es)); span {span}")
    rec = ", ".join(f"{s}={_f(v, '.5g')}" for s, v in out.recommended.items())
    click.echo(f"recommended: {rec} (rule: {RULE}); the optimisers' answers differ only by where on the "
               f"solution set they landed")
    echo_footer(out.notes, out.paths)


@click.command("validate")
@_workdir
@case_option
@click.option("--point", default="recommended", show_default=True, type=click.Choice(POINTS),
              help="Which row of optimize/summary.csv to simulate.")
@click.option("--repeats", default=None, type=click.IntRange(1, MAX_REPEATS),
              help="Simulations per point, seeds 0..N-1 (default: the case's run.repeats).")
@click.option("--alpha", default=None, type=Finite(0, 1, min_open=True, max_open=True),
              help="Significance level of the t-tests (default: the case's run.alpha).")
@target_se_option
@_target
@click.option("--margin", default=DEFAULT_MARGIN_PERCENT, show_default=True,
              type=Finite(0, 100, min_open=True, max_open=True), metavar="PERCENT",
              help="Equivalence margin of the TOST, percent of the target angle.")
@click.option("--no-render", is_flag=True, help="Do not draw validate/pile.png.")
@run_options("validate", forward=("jobs_n", "timeout", "quiet"))
def validate_cmd(workdir, case_path, point, repeats, target_se, target, margin, jobs_n, alpha, timeout, no_render,
                 quiet):
    """Simulate the optimum and compare it with the lab angle: mean with its 95 % CI, relative error, the
    paper's t-tests with their power, an equivalence test (TOST) within +-MARGIN %; draw the pile."""
    from .stages.validate import validate_stage

    repeats = stage_repeats(workdir, case_path, repeats, target_se, floor=2, stage="validate")
    out = validate_stage(workdir, case_path, point=point, repeats=repeats, jobs_n=jobs_n, alpha=alpha,
                         timeout=timeout, render=not no_render, progress=None if quiet else _progress,
                         target=target, margin_percent=margin)
    symbols = [c for c in out.summary.columns if len(c) == 1 and c.isupper()]
    what = "target (--target)" if target is not None else "measured"
    click.echo(f"validate: {what} {out.measured:g} deg; {len(out.runs)} simulation(s)")
    for _, r in out.summary.iterrows():
        shown = ", ".join(f"{s}={_f(r[s], '.5g')}" for s in symbols)
        click.echo(f"{r['label']} ({shown}): RSM {_f(r['predicted_repose_angle'], '.4g')} deg; simulated mean "
                   f"{_f(r['mean_repose_angle'], '.4g')} deg, sd {_f(r['sd_repose_angle'], '.3g')}, "
                   f"n {int(r['n_valid'])}/{int(r['n_runs'])}")
        click.echo(f"  mean {_f(r['mean_repose_angle'], '.4g')} deg, 95 % CI {_f(r['mean_ci_low'], '.4g')}.."
                   f"{_f(r['mean_ci_high'], '.4g')}; relative error {_f(r['relative_error_signed_percent'], '+.2f')} %,"
                   f" 95 % CI {_f(r['relative_error_ci_low_percent'], '+.2f')}..{_f(r['relative_error_ci_high_percent'], '+.2f')} %"
                   f" (Eq. 3 RE {_f(r['relative_error_percent'], '.2f')} %)")
        pw = f"power {_f(r['welch_power_margin'], '.2f')} to detect ±{r['margin_percent']:g} %"
        click.echo(f"  Welch t-test vs lab readings: t {_f(r['welch_t'], '.3g')}, df {_f(r['welch_df'], '.3g')}: "
                   f"{r['welch_verdict']}; {pw}")
        click.echo(f"  one-sample t-test vs {out.measured:g} deg: t {_f(r['onesample_t'], '.3g')}: "
                   f"{r['onesample_verdict']}; power {_f(r['onesample_power_margin'], '.2f')} to detect "
                   f"±{r['margin_percent']:g} %")
        click.echo(f"  (power at sd {_f(r['power_sd'], '.3g')} deg from {r['power_sd_source']}; a t-test that finds "
                   f"no difference does not show a match)")
        click.echo(f"  TOST ±{r['margin_percent']:g} % (±{_f(r['margin_deg'], '.3g')} deg) vs {out.measured:g} deg: "
                   f"p {_f(r['tost_p'], '.3g')} (lower {_f(r['tost_p_lower'], '.3g')}, upper "
                   f"{_f(r['tost_p_upper'], '.3g')}); Welch TOST vs lab readings: p {_f(r['tost_welch_p'], '.3g')}")
        click.echo(f"  equivalence: {r['tost_verdict']}: {r['tost_note']}")
        click.echo(f"  verdict (paper's t-test): {r['verdict']}")
    if out.render_backend:
        click.echo(f"pile image: {out.paths['pile']} ({out.render_backend})")
    echo_footer(out.notes, out.paths)


def register(main) -> None:
    for cmd in (optimize_cmd, validate_cmd):
        main.add_command(cmd)
