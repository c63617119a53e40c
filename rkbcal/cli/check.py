"""`rkbcal check`: validate a case and print what it derives."""

from __future__ import annotations

import click

from .common import case_with_overrides


@click.command()
@click.argument("case_path", metavar="CASE", type=click.Path())
@click.option(
    "--set",
    "sets",
    multiple=True,
    metavar="NAME=VALUE",
    help="Override a factor (name or symbol, e.g. C=0.3) or a field (process.lift_speed=0.02).",
)
def check(case_path, sets):
    """Validate CASE and print the derived time step and bean count."""
    from ..case import case_summary

    case = case_with_overrides(case_path, sets)
    s = case_summary(case)
    if case.numerics.timestep_fraction > 0.2:
        click.echo(
            f"rkbcal: warning: {case_path}: numerics.timestep_fraction: {case.numerics.timestep_fraction:g} "
            f"is above 0.2 of the Rayleigh time; contacts may be under-resolved",
            err=True,
        )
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
    if not case.lab.setup_stated:
        click.echo(
            f"rkbcal: warning: {case_path}: lab: the lab's tube and fill are not both stated; the "
            f"simulated angle depends on them",
            err=True,
        )
    click.echo(f"target: {s['target']}")
    click.echo(f"lab set-up: {s['lab_setup']}")
    g = case.geometry
    for what, mesh in (("tube", g.cylinder_mesh), ("floor", g.floor_mesh)):
        if mesh is not None:
            lo, hi = mesh.bounds
            size = (
                f"inner diameter {2e3 * mesh.inner_radius:.4g} mm, height {hi[2] * 1e3:.4g} mm"
                if what == "tube"
                else f"x {lo[0] * 1e3:.4g}..{hi[0] * 1e3:.4g} mm, y {lo[1] * 1e3:.4g}..{hi[1] * 1e3:.4g} mm, "
                f"top z {hi[2] * 1e3:.3g} mm"
            )
            click.echo(
                f"{what} mesh: {mesh.given} ({len(mesh.triangles)} triangles, scale {mesh.scale:g} m per unit, "
                f"{size}, sha256 {mesh.sha256[:12]})"
            )
    for sym, f in s["factors"].items():
        click.echo(f"  {sym} {f['name']:<22} default {f['default']:<10g} levels {f['low']:g} .. {f['high']:g}")


def register(main) -> None:
    main.add_command(check)
