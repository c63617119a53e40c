"""`rkbcal run`: one raising-cylinder simulation (a thin click layer over run.jobs)."""

from __future__ import annotations

import json

import click

from ..errors import InputError
from ..limits import MAX_SEED
from ..util import fmt_num
from .common import case_with_overrides, run_options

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


@click.command()
@click.argument("case_path", metavar="CASE", type=click.Path())
@click.option(
    "--set",
    "sets",
    multiple=True,
    metavar="NAME=VALUE",
    help="Override a factor (name or symbol, e.g. C=0.3) or a field (process.lift_speed=0.02).",
)
@click.option("--seed", default=0, show_default=True, type=click.IntRange(0, MAX_SEED), help="Repeat seed.")
@click.option("--workdir", default="work", show_default=True, type=click.Path(), help="Work directory.")
@click.option("--retry-failed", is_flag=True, help="Rerun a job whose record says failed or timeout.")
@click.option("--json", "as_json", is_flag=True, help="Print result.json instead of a summary.")
@run_options("run", jobs=False, quiet=False, retries=False)
def run(runner, case_path, sets, seed, workdir, retry_failed, as_json):
    """Run one raising-cylinder simulation of CASE and print its repose angle."""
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
        click.echo(json.dumps(result, indent=2, sort_keys=True))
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
