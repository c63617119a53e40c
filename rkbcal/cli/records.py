"""`rkbcal records save|restore`: run records without dumps (a thin click layer over run.records)."""

from __future__ import annotations

import click

from . import SubGroup
from .grammar import echo_json, json_option


@click.group(cls=SubGroup)
def records():
    """Save a work directory's run records (no dumps) to a folder that can be committed, or restore them.

    \b
    Examples:
      rkbcal records save W docs/data/my-run
      rkbcal records restore docs/data/my-run W
    """


@records.command("save")
@click.argument("workdir", type=click.Path(file_okay=False))
@click.argument("dest", type=click.Path(file_okay=False))
@json_option
def records_save(workdir, dest, as_json):
    """Copy each job's params.json and result.json, the stage CSV/JSON/log files and case.toml of WORKDIR
    into DEST, replacing DEST whole. Read-only on WORKDIR: it may be run while a stage is running.
    --json: the counts (jobs, stage_files) with both folders.

    \b
    Examples:
      rkbcal records save W docs/data/my-run
    """
    from ..run.lock import check_workdir
    from ..run.records import save_records

    check_workdir(workdir)
    n = save_records(workdir, dest)
    if as_json:
        echo_json({**n, "workdir": workdir, "dest": dest})
        return
    click.echo(f"saved {n['jobs']} job records and {n['stage_files']} stage files of {workdir} into {dest}")


@records.command("restore")
@click.argument("src", type=click.Path(file_okay=False))
@click.argument("workdir", type=click.Path(file_okay=False))
@json_option
def records_restore(src, workdir, as_json):
    """Put the records saved in SRC into WORKDIR (created if missing); nothing there is overwritten.
    A stage run on WORKDIR then skips every restored job, so a stopped chain or calibration resumes.
    --json: the counts (jobs, kept, stage_files, stale) with both folders.

    \b
    Examples:
      rkbcal records restore docs/data/calibration-rkb/work-cal-rkb W
    """
    from ..run.lock import check_workdir, hold
    from ..run.records import check_source, restore_records

    check_source(src)
    check_workdir(workdir)
    with hold(workdir, "rkbcal records restore"):
        n = restore_records(src, workdir)
    if as_json:
        echo_json({**n, "src": src, "workdir": workdir})
    else:
        click.echo(
            f"restored {n['jobs']} job records ({n['kept']} already there) and {n['stage_files']} stage files "
            f"into {workdir}"
        )
    if n["stale"]:
        click.echo(
            f"rkbcal: warning: {n['stale']} restored jobs were measured by another estimator version and "
            "have no dump to measure again: their angles stand as recorded",
            err=True,
        )


def register(main) -> None:
    main.add_command(records)
