"""`rkbcal study`: the lift-speed and measurement-moment study (a thin click layer over stages.study)."""

from __future__ import annotations

import click

from ..case import MAX_SIM_TIME
from ..limits import MAX_REPEATS, MAX_TOLERANCE_DEG
from ..stages.study import (
    DEFAULT_DUMP_INTERVAL,
    DEFAULT_FIXED_MOMENT,
    DEFAULT_SPEEDS,
    DEFAULT_TOLERANCE,
    SPEED_RULES,
)
from ..util import fmt_num
from .common import Finite, echo_footer, run_options
from .grammar import Command, case_argument, echo_json, json_option


def _check_response(kwargs: dict, case) -> None:
    """--response against the case, before W is locked (no W, no stage.log for a refused response)."""
    if case is not None and kwargs.get("response") is not None:
        from ..stages.study import study_response

        study_response(case, kwargs["response"])


@click.command("study", cls=Command, renamed={"--tolerance": "--tolerance-deg"})
@case_argument(required=True)
@click.option(
    "--workdir",
    default="work",
    show_default=True,
    type=click.Path(file_okay=False),
    help="Work directory (holds case.toml, jobs/ and study/).",
)
@click.option(
    "--speeds",
    default=",".join(f"{s:g}" for s in DEFAULT_SPEEDS),
    show_default=True,
    metavar="V1,V2,...",
    help="Lift speeds of the sweep, m/s.",
)
@click.option(
    "--repeats",
    default=None,
    type=click.IntRange(1, MAX_REPEATS),
    help="Simulations per lift speed, seeds 0..N-1 (default: the case's run.repeats; the ANOVA needs 2 or more).",
)
@click.option(
    "--moment-dump-interval",
    "dump_interval",
    default=DEFAULT_DUMP_INTERVAL,
    show_default=True,
    type=Finite(min=0, max=MAX_SIM_TIME, min_open=True),
    help="Seconds between dumps of the moment run.",
)
@click.option(
    "--fixed-moment",
    default=DEFAULT_FIXED_MOMENT,
    show_default=True,
    type=Finite(min=0, max=MAX_SIM_TIME, min_open=True),
    help="End of the moment run, s (the paper's 12 s).",
)
@click.option(
    "--tolerance-deg",
    "tolerance",
    default=DEFAULT_TOLERANCE,
    show_default=True,
    type=Finite(min=0, max=MAX_TOLERANCE_DEG, min_open=True),
    help="RPA tolerance, deg: for a stable RPA and for a speed to match the slowest.",
)
@click.option(
    "--speed-rule",
    default="tolerance",
    show_default=True,
    type=click.Choice(SPEED_RULES),
    help="tolerance: fastest speed within --tolerance-deg of the slowest; ttest: fastest speed not "
    "significantly different from the slowest (Welch, needs 2+ repeats).",
)
@click.option(
    "--alpha",
    default=None,
    type=Finite(0, 1, min_open=True, max_open=True),
    help="Significance level (default: the case's run.alpha).",
)
@click.option(
    "--response",
    default=None,
    metavar="NAME",
    help="The response to analyse, by name (default: repose_angle, the only one the study takes: the bulk density "
    "is read from the fill before the lift, which neither the lift speed nor the moment can change).",
)
@json_option
@run_options("study", check=_check_response)
def study_cmd(
    runner,
    case_path,
    workdir,
    speeds,
    repeats,
    dump_interval,
    fixed_moment,
    tolerance,
    speed_rule,
    alpha,
    response,
    as_json,
):
    """Lift-speed sweep (Figure 8) and measurement-moment run (Figure 10); writes W/study/. --json: the
    sweep's summary rows, its ANOVA, the chosen speed, the moment, the recommendation rows, the failed
    runs, the notes and the files.

    \b
    Examples:
      rkbcal study cases/smoke.toml --workdir W --repeats 2
      rkbcal study cases/rkb.toml --workdir W --speeds 0.005,0.01,0.02 --tolerance-deg 0.5 --speed-rule ttest
    """
    from ..stages.study import study

    out = study(
        workdir,
        case_path,
        runner=runner,
        speeds=speeds,
        repeats=repeats,
        dump_interval=dump_interval,
        fixed_moment=fixed_moment,
        tolerance=tolerance,
        speed_rule=speed_rule,
        alpha=alpha,
        response=response,
    )
    n_ok = int((out.runs["status"] == "ok").sum())
    if as_json:
        echo_json(
            {
                "stage": "study",
                "case": out.case_name,
                "speeds": out.speeds,
                "repeats": out.repeats,
                "tolerance_deg": out.tolerance,
                "alpha": out.alpha,
                "n_runs": len(out.runs),
                "n_valid": n_ok,
                "summary": out.summary,
                "anova": out.anova,
                "speed": out.speed,
                "moment": out.moment,
                "recommendation": out.recommendation,
                "failed": out.failed,
                "notes": out.notes,
                "files": out.files,
            }
        )
        return
    click.echo(
        f"study: case {out.case_name}, {len(out.speeds)} speeds x {out.repeats} repeats "
        f"({n_ok} valid, {len(out.failed)} failed)"
    )
    click.echo(
        f"{'speed m/s':>9} {'n':>3} {'RPA mean':>9} {'sd':>7} {'delta':>7} {'t rest s':>9} {'wall s':>8} {'mem MB':>7}"
    )
    for r in out.summary.itertuples():
        click.echo(
            f"{r.speed:>9g} {r.n_valid:>3} {fmt_num(r.repose_angle_mean):>9} {fmt_num(r.repose_angle_sd):>7} "
            f"{fmt_num(r.delta_vs_slowest, '+.3g'):>7} {fmt_num(r.time_to_rest_mean):>9} "
            f"{fmt_num(r.wall_time_mean):>8} {fmt_num(r.peak_memory_mb_mean):>7}"
        )
    a = out.anova
    click.echo(
        f"one-way ANOVA: F {fmt_num(a['F'])}, p {fmt_num(a['p'])} (df {fmt_num(a['df_between'])}, "
        f"{fmt_num(a['df_within'])})"
    )
    m = out.moment
    click.echo(
        f"moment: tube clear {fmt_num(m['t_clear'])} s, KE < threshold from {fmt_num(m['t_ke'])} s, "
        f"RPA stable from {fmt_num(m['t_rpa'])} s -> t* {fmt_num(m['t_star'])} s "
        f"(RPA {fmt_num(m['rpa_at_t_star'])}); adaptive stop {fmt_num(m['adaptive_stop'])} s "
        f"(RPA {fmt_num(m['rpa_at_adaptive_stop'])}); fixed moment "
        f"{fmt_num(m['fixed_moment'])} s (RPA {fmt_num(m['rpa_at_fixed_moment'])})"
    )
    for r in out.recommendation.itertuples():
        if r.item in ("lift_speed", "measurement_moment"):
            click.echo(f"recommended {r.item}: {fmt_num(r.value)} {r.unit} ({r.rule})")
    if out.speed.get("speed") == out.speed.get("speed") and m["t_star"] == m["t_star"]:
        click.echo(
            f"use: --set process.lift_speed={fmt_num(out.speed['speed'])} "
            f"--set process.measurement_moment={fmt_num(m['t_star'])}"
        )
    for f in out.failed:
        click.echo(f"failed: speed {f['speed']:g} seed {f['seed']} {f['status']} job {f['job_id']}: {f['message']}")
    echo_footer(out.notes, out.files)


def register(main) -> None:
    main.add_command(study_cmd)
