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
    response_option,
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
    """--set, and --target for --response (its range, or the lab's mean of the response), checked against
    the case before W is locked (nothing written for a bad point or target)."""
    from ..stages.validate import given_point, validation_target

    at = _at(kwargs.get("at_sets"))
    if at is not None and case is not None:
        given_point(case, at, kwargs.get("point") or "recommended")
    if case is None:
        return  # the stage says there is no case
    from ..run.workdir import stage_response

    resp, folder = stage_response(case, kwargs.get("response"), "validate")
    if folder == "validate":  # the angle: --target in (0, 90) deg; the lab's mean is the stage's to check
        if kwargs.get("target") is not None:
            validation_target(case, None, kwargs["target"])
        return
    validation_target(case, resp, kwargs.get("target"))  # its range, or the lab's mean of it
    if kwargs.get("target_se") is not None:
        from ..stages.noise import resolve_repeats

        workdir = kwargs.get("workdir") or "work"
        resolve_repeats(workdir, case, kwargs.get("repeats"), kwargs["target_se"], response=resp.name)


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
@response_option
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
    response,
    as_json,
):
    """Simulate the optimum and compare it with the lab angle: mean with its 95 % CI, relative error, the
    paper's t-tests with their power, an equivalence test (TOST) within +-MARGIN %; draw the pile. CASE:
    the case, when W holds none (W/case.toml). --json: W/validate/validate.json. --response NAME tests that
    response instead, at the optimum of W/optimize-NAME against the lab's mean of NAME, into W/validate-NAME.

    \b
    Examples:
      rkbcal validate --workdir W --repeats 8
      rkbcal validate cases/rkb.toml --workdir W --set C=0.1338 --set D=0.0308 --first-seed 100
    """
    from ..stages.validate import validate

    repeats = stage_repeats(
        workdir, case_path, repeats, target_se, floor=2, stage="validate", as_json=as_json, response=response
    )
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
        response=response,
    )
    if as_json:
        echo_json_file(out.files["report"], out.notes, out.files)
        return
    symbols = [c for c in out.summary.columns if len(c) == 1 and c.isupper()]
    lab = out.case.lab
    what = "target (--target)" if target is not None else f"measured ({lab.readings_label})"
    y, u = out.response, out.unit  # the response tested and its unit: the angle, deg, by default
    angle = y == "repose_angle"
    if angle:
        click.echo(
            f"validate: {what} {out.measured:g} deg, {lab.measurand_label} (lab.measurand {lab.measurand!r}); "
            f"{len(out.runs)} simulation(s)"
        )
    else:
        click.echo(f"validate: {y}, {what} {out.measured:g} {u}; {len(out.runs)} simulation(s)")
    for _, r in out.summary.iterrows():
        shown = ", ".join(f"{s}={dash(r[s], '.5g')}" for s in symbols)
        click.echo(
            f"{r['label']} ({shown}): RSM {dash(r[f'predicted_{y}'], '.4g')} {u}; simulated mean "
            f"{dash(r[f'mean_{y}'], '.4g')} {u}, sd {dash(r[f'sd_{y}'], '.3g')}, "
            f"n {int(r['n_valid'])}/{int(r['n_runs'])}"
        )
        click.echo(
            f"  mean {dash(r[f'mean_{y}'], '.4g')} {u}, 95 % CI {dash(r['mean_ci_low'], '.4g')}.."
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
            f"  one-sample t-test vs {out.measured:g} {u}: t {dash(r['onesample_t'], '.3g')}: "
            f"{r['onesample_verdict']}; power {dash(r['onesample_power_margin'], '.2f')} to detect "
            f"±{r['margin_percent']:g} %"
        )
        click.echo(
            f"  (power at sd {dash(r['power_sd'], '.3g')} {u} from {r['power_sd_source']}; a t-test that finds "
            f"no difference does not show a match)"
        )
        margin = r["margin_deg"] if angle else r["margin"]
        click.echo(
            f"  TOST ±{r['margin_percent']:g} % (±{dash(margin, '.3g')} {u}) vs {out.measured:g} {u}: "
            f"p {dash(r['tost_p'], '.3g')} (lower {dash(r['tost_p_lower'], '.3g')}, upper "
            f"{dash(r['tost_p_upper'], '.3g')}); Welch TOST vs lab readings: p {dash(r['tost_welch_p'], '.3g')}"
        )
        click.echo(f"  equivalence: {r['tost_verdict']}: {r['tost_note']}")
        click.echo(f"  verdict (paper's t-test): {r['verdict']}")
    if "responses" in out.files:
        import pandas as pd

        for r in pd.read_csv(out.files["responses"]).to_dict("records"):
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
        click.echo(f"pile image: {out.files['pile']} ({out.render_backend})")
    echo_footer(out.notes, out.files)


def register(main) -> None:
    main.add_command(validate_cmd)
