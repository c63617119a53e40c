"""`rkbcal run`: one raising-cylinder simulation (a thin click layer over run.jobs)."""

from __future__ import annotations

import click

from ..errors import InputError
from ..limits import MAX_SEED
from ..util import fmt_num
from .common import case_with_overrides, run_options, set_option
from .grammar import Command, case_argument, echo_json, json_option

RESULT_KEYS = (
    "status",
    "repose_angle",
    "repose_angle_left",
    "repose_angle_right",
    "repose_angle_std",
    "repose_angle_radial",
    "fit_r2",
    "bean_count",
    "beans_lost",
    "sim_time",
    "stop_reason",
    "ke_final",
    "wall_time",
    "peak_memory_mb",
    "liggghts_version",
    "job_id",
    "cached",
)


@click.command("run", cls=Command)
@case_argument(required=True)
@set_option
@click.option(
    "--seed",
    default=0,
    show_default=True,
    type=click.IntRange(0, MAX_SEED),
    help="Seed of the simulation (the repeat: bean insertion and contact noise).",
)
@click.option(
    "--workdir",
    default="work",
    show_default=True,
    type=click.Path(),
    help="Work directory (the run goes to W/jobs/, shared with the stages).",
)
@click.option(
    "--retry-failed",
    is_flag=True,
    help="Rerun a job whose cached record says failed or timeout (at its own seed), instead of reusing that record.",
)
@json_option
@run_options("run", jobs=False, quiet=False, retries=False)
def run(runner, case_path, sets, seed, workdir, retry_failed, as_json):
    """Run one raising-cylinder simulation of CASE and print its repose angle and run record. A run already
    in W/jobs/ with the same case, point and seed is reused. --json: the run's result.json.

    \b
    Examples:
      rkbcal run cases/smoke.toml --workdir W
      rkbcal run cases/rkb.toml --set C=0.13 --set D=0.03 --seed 3 --mpi 2 --json
    """
    from ..run.jobs import VALID, job_dir, run_job

    case = case_with_overrides(case_path, sets)
    result = run_job(
        case,
        case.defaults(),
        seed,
        workdir,
        ranks=runner.ranks,
        timeout=runner.timeout,
        retry_failed=retry_failed,
        backend=runner.backend,
        stop=runner.stop,
        log=runner.log,
    )
    path = job_dir(workdir, result["job_id"])
    if as_json:
        echo_json(result)
    else:
        for key in RESULT_KEYS:
            click.echo(f"{key}: {fmt_num(result.get(key), '.6g', floats_only=True)}")
        click.echo(f"job: {path}")
    if result["status"] != VALID:
        last = (result.get("log_tail") or "").strip().splitlines()[-1:] or [""]
        note = f" {result['cached_note']}" if result.get("cached_note") else ""
        raise InputError(
            f"run {result['status']}: {result['message']}{note} (log tail: {last[0].strip()!r}; "
            f"full record in {path / 'result.json'})",
            file=case_path,
        )


def register(main) -> None:
    main.add_command(run)
