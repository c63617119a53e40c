"""`rkbcal report`: the HTML report of a work directory (a thin click layer over rkbcal.report)."""

from __future__ import annotations

import click

from .grammar import Command, echo_json, json_option


@click.command("report", cls=Command)
@click.option(
    "--workdir",
    default="work",
    show_default=True,
    type=click.Path(file_okay=False),
    help="Work directory (holds case.toml and the stages' folders).",
)
@click.option(
    "--out",
    default=None,
    type=click.Path(),
    help="Output folder (report.html inside) or a .html path [default: W/report].",
)
@json_option
def report_cmd(workdir, out, as_json):
    """One self-contained HTML report of W: case, lab, every stage's tables and figures, cost, versions.
    --json: the report's path, its key figures, the sections' statuses and the cost.

    \b
    Examples:
      rkbcal report --workdir W
      rkbcal report --workdir W --out W-report.html
    """
    from ..report import write_report

    res = write_report(workdir, out)
    if as_json:
        echo_json(report_json(res))
    else:
        print_report(res)


def report_json(res) -> dict:
    """The printed figures of a report as plain data (rkbcal report --json and rkbcal full-run --json)."""
    return {
        "path": str(res.path),
        "key_figures": dict(res.key_figures),
        "sections": dict(res.sections),
        "cost": res.cost,
    }


def print_report(res) -> None:
    """The key figures, the sections' statuses and the path (rkbcal report and rkbcal full-run)."""
    for name, text in res.key_figures:
        click.echo(f"{name}: {text}")
    shown = ", ".join(f"{k} {v}" for k, v in res.sections.items())
    click.echo(f"sections: {shown}")
    click.echo(f"report: {res.path}")


def register(main) -> None:
    main.add_command(report_cmd)
