"""`rkbcal records save|restore`: run records without dumps (a thin click layer over run.records)."""

from __future__ import annotations

import click

from . import SubGroup


@click.group(cls=SubGroup)
def records():
    """Save a work directory's run records (no dumps) to a folder that can be committed, or restore them."""


@records.command("save")
@click.argument("workdir", type=click.Path(file_okay=False))
@click.argument("dest", type=click.Path(file_okay=False))
def records_save(workdir, dest):
    """Copy each job's params.json and result.json, the stage CSV/JSON/log files and case.toml of WORKDIR
    into DEST, replacing DEST whole. Read-only on WORKDIR: it may be run while a stage is running."""
    from ..run.lock import check_workdir
    from ..run.records import save_records

    check_workdir(workdir)
    n = save_records(workdir, dest)
    click.echo(f"saved {n['jobs']} job records and {n['stage_files']} stage files of {workdir} into {dest}")


@records.command("restore")
@click.argument("src", type=click.Path(file_okay=False))
@click.argument("workdir", type=click.Path(file_okay=False))
def records_restore(src, workdir):
    """Put the records saved in SRC into WORKDIR (created if missing); nothing there is overwritten.
    A stage run on WORKDIR then skips every restored job, so a stopped chain or calibration resumes."""
    from ..run.lock import check_workdir, hold
    from ..run.records import check_source, restore_records

    check_source(src)
    check_workdir(workdir)
    with hold(workdir, "rkbcal records restore"):
        n = restore_records(src, workdir)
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
