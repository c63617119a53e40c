"""`rkbcal full-run`: the whole chain, unattended (a thin click layer over rkbcal.pipeline)."""

from __future__ import annotations

import click

from ..errors import InputError
from ..limits import MAX_ASCENT_STEP, MAX_CENTER_POINTS, MAX_REPEATS, MAX_STEPS
from ..pipeline import PRESETS
from .common import Finite, run_options
from .grammar import Command, case_argument, echo_json, json_option
from .report import print_report, report_json


def _check_full_run(kwargs, case) -> None:
    from ..pipeline import check_factors

    if case is not None:
        check_factors(case, kwargs.get("factors"))


@click.command("full-run", cls=Command)
@case_argument(required=True)
@click.option(
    "--workdir",
    default="work",
    show_default=True,
    type=click.Path(file_okay=False),
    help="Work directory; a second call resumes (finished simulations are never rerun).",
)
@click.option(
    "--lab",
    default=None,
    type=click.Path(exists=True),
    help="Folder (or CSV) of lab readings, analysed into W/lab/ first (see docs/lab.md).",
)
@click.option(
    "--preset",
    default="paper",
    show_default=True,
    type=click.Choice(sorted(PRESETS)),
    help="paper: the case's repeats, 8 ascent steps, 5 CCD centre points; smoke: 1 repeat, 3 steps, "
    "2 centre points, 2 validation repeats.",
)
@click.option(
    "--repeats",
    default=None,
    type=click.IntRange(1, MAX_REPEATS),
    help="Simulations per design point in screen, ascent and ccd (overrides the preset).",
)
@click.option(
    "--steps",
    default=None,
    type=click.IntRange(2, MAX_STEPS),
    help="Points on the ascent path, the start included (overrides the preset).",
)
@click.option(
    "--step",
    default=None,
    type=Finite(min=0, max=MAX_ASCENT_STEP, min_open=True),
    help="Coded move of the ascent's base factor per step (default 0.5).",
)
@click.option(
    "--center-points",
    default=None,
    type=click.IntRange(1, MAX_CENTER_POINTS),
    help="Centre runs of the CCD (overrides the preset).",
)
@click.option(
    "--validate-repeats",
    default=None,
    type=click.IntRange(1, MAX_REPEATS),
    help="Simulations at the recommended point (default: preset, else the case's run.repeats).",
)
@click.option(
    "--factors",
    default=None,
    metavar="C,D",
    help="Force the ascent's factors instead of the rule (significant, topped up by |t| to two).",
)
@json_option
@run_options("pipeline", check=_check_full_run, label=lambda result, label: label or result.get("stage", ""))
def full_run_cmd(
    runner, case_path, workdir, lab, preset, repeats, steps, step, center_points, validate_repeats, factors, as_json
):
    """lab -> screen -> ascent -> ccd -> optimize -> validate on W unattended, then W/report/report.html.
    --json: the chain's record (W/pipeline/full_run.json) with the report's figures under "report"; the
    stages' lines go to stderr.

    \b
    Examples:
      rkbcal full-run cases/smoke.toml --workdir W --preset smoke
      rkbcal full-run cases/rkb.toml --workdir W --lab cases/lab-example --jobs 2
    """
    from ..pipeline import full_run, load_record
    from ..report import write_report

    options = {
        "ascent_steps": steps,
        "ascent_step": step,
        "ccd_center_points": center_points,
        "validate_repeats": validate_repeats,
        "factors": factors,
        "ranks": runner.ranks,
        "timeout": runner.timeout,
    }
    try:
        full_run(
            workdir,
            case_path,
            runner=runner,
            lab=lab,
            repeats=repeats,
            preset=preset,
            stage_options=options,
            echo=(lambda line: click.echo(line, err=True)) if as_json else click.echo,
        )
    except InputError:
        # the chain stopped at a stage: the report still shows what finished (and the stopped stage)
        if (load_record(workdir) or {}).get("status") == "failed":
            try:
                res = write_report(workdir)
                click.echo(f"report (partial): {res.path}", err=as_json)
            except InputError:
                pass
        raise
    if as_json:
        echo_json({**(load_record(workdir) or {}), "report": report_json(write_report(workdir))})
        return
    click.echo("== report")
    print_report(write_report(workdir))


def register(main) -> None:
    main.add_command(full_run_cmd)
