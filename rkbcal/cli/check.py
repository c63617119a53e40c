"""`rkbcal check`: validate a case and print what it derives."""

from __future__ import annotations

import click

from .common import case_with_overrides, set_option
from .grammar import Command, case_argument, echo_json, json_option


@click.command("check", cls=Command)
@case_argument(required=True)
@set_option
@click.option(
    "--workdir",
    type=click.Path(file_okay=False),
    default=None,
    help="A work directory whose finished runs of this case give the cost per run "
    "(default: scaled from the reference runs of cases/rkb.toml).",
)
@json_option
def check(case_path, sets, workdir, as_json):
    """Validate CASE and print what a run of it will be: time step, bean count, rolling model, target,
    tube, fill, lift and the expected CPU-seconds per run. --json: the case summary (case_summary) with
    the case file's path and the cost.

    \b
    Examples:
      rkbcal check cases/smoke.toml --set numerics.timestep_fraction=0.15
      rkbcal check cases/rkb.toml --workdir work/rkb
    """
    from .. import experiments
    from ..case import case_summary

    case = case_with_overrides(case_path, sets)
    exp = experiments.of(case)
    exp.write_input(case, case.defaults(), 0)  # the apparatus' checks against the bean (one line, exit 2)
    s = case_summary(case)
    if case.numerics.timestep_fraction > 0.2:
        click.echo(
            f"rkbcal: warning: {case_path}: numerics.timestep_fraction: {case.numerics.timestep_fraction:g} "
            f"is above 0.2 of the Rayleigh time; contacts may be under-resolved",
            err=True,
        )
    rcm = case.experiment == experiments.DEFAULT_KIND  # the lab set-up below is the raising cylinder's
    if rcm and not case.lab.setup_stated:
        click.echo(f"rkbcal: warning: {case_path}: lab: {s['lab_setup']}", err=True)
    from ..run.cost import case_cost

    cost = case_cost(case, workdir)
    if as_json:
        echo_json({**s, "file": str(case_path), "valid": True, "cost_per_run": cost.to_dict()})
        return
    click.echo(f"case: {s['name']} ({case_path}) is valid")
    click.echo(
        f"beans: {s['bean_count']} x {s['spheres_per_bean']} spheres "
        f"(bean length {s['bean_length_mm']} mm, volume {s['bean_volume_mm3']} mm3)"
    )
    click.echo(
        f"rayleigh time: {s['rayleigh_time_s']:.4g} s; time step: {s['timestep_s']:.4g} s "
        f"({s['timestep_fraction']:g} of Rayleigh)"
    )
    k = s["rolling_scale"]
    conv = (
        f"D and G are EDEM's coefficients (lever {s['rolling_lever']}, {k['lever_arm_m'] * 1e3:.3g} mm): "
        f"the deck gets D x {k['factor_pp']:.4g}, G x {k['factor_pw']:.4g}"
        if s["rolling_convention"] == "edem"
        else "D and G are LIGGGHTS's coefficients, passed through"
    )
    click.echo(f"rolling model: {s['rolling_model']}; {conv}")
    click.echo(f"target: {s['target']}")
    click.echo(f"experiment: {s['experiment']}; responses: " + "; ".join(s["responses"]))
    if rcm and case.lab.setup_stated:  # else said once, on stderr (above): the facts are on the lines below
        click.echo(f"lab set-up: {s['lab_setup']}")
    for line in exp.apparatus_lines(case):
        click.echo(line)
    click.echo(cost.text())
    for sym, f in s["factors"].items():
        click.echo(f"  {sym} {f['name']:<22} default {f['default']:<10g} levels {f['low']:g} .. {f['high']:g}")


def register(main) -> None:
    main.add_command(check)
