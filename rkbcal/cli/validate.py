"""`rkbcal validate`: DEM runs at the optimum against the lab (a thin click layer over stages.validate)."""

from __future__ import annotations

import click

from ..limits import MAX_REPEATS, MAX_SEED
from ..stages.validate import DEFAULT_MARGIN_PERCENT, POINTS
from .common import (
    Finite,
    dash,
    echo_footer,
    model_workdir_option,
    run_options,
    stage_repeats,
    target_option,
    target_se_option,
)
from .grammar import CASE, Command, case_argument, echo_json_file, json_option


def _at(at_sets) -> list[tuple[str, object]] | None:
    """--set NAME=VALUE ... as (name, value) pairs, in order (None without --set): pairs, not a dict,
    so that a name given twice reaches given_point's check instead of vanishing."""
    from ..case import parse_override

    return [parse_override(s) for s in at_sets] if at_sets else None


def _check_at(kwargs: dict, case) -> None:
    """--set checked against the case before W is locked (nothing written for a bad point)."""
    from ..stages.validate import given_point

    at = _at(kwargs.get("at_sets"))
    if at is not None and case is not None:
        given_point(case, at, kwargs.get("point") or "recommended")


@click.command("validate", cls=Command, renamed={"--case": CASE})
@case_argument()
@model_workdir_option
@click.option(
    "--point",
    default="recommended",
    show_default=True,
    type=click.Choice(POINTS),
    help="Which row of optimize/summary.csv to simulate, or (calibrate) the point of calibrate/summary.csv.",
)
@click.option(
    "--set",
    "at_sets",
    multiple=True,
    metavar="NAME=VALUE",
    help="Set a factor of the point validated instead (e.g. --set C=0.1338 --set D=0.0308, a published set), "
    "the other factors at the case defaults; repeatable; not with --point.",
)
@click.option(
    "--repeats",
    default=None,
    type=click.IntRange(1, MAX_REPEATS),
    help="Simulations per point, seeds FIRST..FIRST+N-1 (default: the case's run.repeats).",
)
@click.option(
    "--first-seed",
    default=0,
    show_default=True,
    type=click.IntRange(0, MAX_SEED),
    metavar="FIRST",
    help="The first seed: fresh seeds at a point another stage ran from seed 0 (calibrate's runs).",
)
@click.option(
    "--alpha",
    default=None,
    type=Finite(0, 1, min_open=True, max_open=True),
    help="Significance level of the t-tests (default: the case's run.alpha).",
)
@target_se_option
@target_option
@click.option(
    "--margin",
    default=DEFAULT_MARGIN_PERCENT,
    show_default=True,
    type=Finite(0, 100, min_open=True, max_open=True),
    metavar="PERCENT",
    help="Equivalence margin of the TOST, percent of the target angle.",
)
@click.option("--no-render", is_flag=True, help="Do not draw validate/pile.png.")
@json_option
@run_options("validate", check=_check_at)
def validate_cmd(
    runner,
    case_path,
    workdir,
    point,
    at_sets,
    repeats,
    first_seed,
    target_se,
    target,
    margin,
    alpha,
    no_render,
    as_json,
):
    """Simulate the optimum and compare it with the lab angle: mean with its 95 % CI, relative error, the
    paper's t-tests with their power, an equivalence test (TOST) within +-MARGIN %; draw the pile. CASE:
    the case, when W holds none (W/case.toml). --json: W/validate/validate.json.

    \b
    Examples:
      rkbcal validate --workdir W --repeats 8
      rkbcal validate cases/rkb.toml --workdir W --set C=0.1338 --set D=0.0308 --first-seed 100
    """
    from ..stages.validate import validate

    repeats = stage_repeats(workdir, case_path, repeats, target_se, floor=2, stage="validate", as_json=as_json)
    out = validate(
        workdir,
        case_path,
        runner=runner,
        point=point,
        repeats=repeats,
        alpha=alpha,
        render=not no_render,
        target=target,
        margin_percent=margin,
        first_seed=first_seed,
        at=_at(at_sets),
    )
    if as_json:
        echo_json_file(out.paths["report"], out.notes, out.paths)
        return
    symbols = [c for c in out.summary.columns if len(c) == 1 and c.isupper()]
    lab = out.case.lab
    what = "target (--target)" if target is not None else f"measured ({lab.readings_label})"
    click.echo(
        f"validate: {what} {out.measured:g} deg, {lab.measurand_label} (lab.measurand {lab.measurand!r}); "
        f"{len(out.runs)} simulation(s)"
    )
    for _, r in out.summary.iterrows():
        shown = ", ".join(f"{s}={dash(r[s], '.5g')}" for s in symbols)
        click.echo(
            f"{r['label']} ({shown}): RSM {dash(r['predicted_repose_angle'], '.4g')} deg; simulated mean "
            f"{dash(r['mean_repose_angle'], '.4g')} deg, sd {dash(r['sd_repose_angle'], '.3g')}, "
            f"n {int(r['n_valid'])}/{int(r['n_runs'])}"
        )
        click.echo(
            f"  mean {dash(r['mean_repose_angle'], '.4g')} deg, 95 % CI {dash(r['mean_ci_low'], '.4g')}.."
            f"{dash(r['mean_ci_high'], '.4g')}; relative error {dash(r['relative_error_signed_percent'], '+.2f')} %,"
            f" 95 % CI {dash(r['relative_error_ci_low_percent'], '+.2f')}.."
            f"{dash(r['relative_error_ci_high_percent'], '+.2f')} %"
            f" (Eq. 3 RE {dash(r['relative_error_percent'], '.2f')} %)"
        )
        pw = f"power {dash(r['welch_power_margin'], '.2f')} to detect ±{r['margin_percent']:g} %"
        click.echo(
            f"  Welch t-test vs lab readings: t {dash(r['welch_t'], '.3g')}, df {dash(r['welch_df'], '.3g')}: "
            f"{r['welch_verdict']}; {pw}"
        )
        click.echo(
            f"  one-sample t-test vs {out.measured:g} deg: t {dash(r['onesample_t'], '.3g')}: "
            f"{r['onesample_verdict']}; power {dash(r['onesample_power_margin'], '.2f')} to detect "
            f"±{r['margin_percent']:g} %"
        )
        click.echo(
            f"  (power at sd {dash(r['power_sd'], '.3g')} deg from {r['power_sd_source']}; a t-test that finds "
            f"no difference does not show a match)"
        )
        click.echo(
            f"  TOST ±{r['margin_percent']:g} % (±{dash(r['margin_deg'], '.3g')} deg) vs {out.measured:g} deg: "
            f"p {dash(r['tost_p'], '.3g')} (lower {dash(r['tost_p_lower'], '.3g')}, upper "
            f"{dash(r['tost_p_upper'], '.3g')}); Welch TOST vs lab readings: p {dash(r['tost_welch_p'], '.3g')}"
        )
        click.echo(f"  equivalence: {r['tost_verdict']}: {r['tost_note']}")
        click.echo(f"  verdict (paper's t-test): {r['verdict']}")
    if "responses" in out.paths:
        import pandas as pd

        for r in pd.read_csv(out.paths["responses"]).to_dict("records"):
            line = (
                f"{r['label']}: {r['response']} mean {dash(r['mean'], '.5g')} {r['unit']} (95 % CI "
                f"{dash(r['mean_ci_low'], '.5g')}..{dash(r['mean_ci_high'], '.5g')}), sd {dash(r['sd'], '.3g')}, "
                f"n {r['n_valid']}"
            )
            if "relative_error_signed_percent" in r and pd.notna(r.get("relative_error_signed_percent")):
                line += (
                    f"; RE {dash(r['relative_error_signed_percent'], '+.2f')} % (95 % CI "
                    f"{dash(r['relative_error_ci_low_percent'], '+.2f')}.."
                    f"{dash(r['relative_error_ci_high_percent'], '+.2f')} %) vs {r['target']:g}; "
                    f"TOST p {dash(r['tost_p'], '.3g')}"
                )
            click.echo(f"{line}: {r['tost_verdict']}")
    if out.render_backend:
        click.echo(f"pile image: {out.paths['pile']} ({out.render_backend})")
    echo_footer(out.notes, out.paths)


def register(main) -> None:
    main.add_command(validate_cmd)
