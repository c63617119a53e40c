"""`rkbcal noise`: N seeds at one point, the per-run sd (a thin click layer over stages.noise)."""

from __future__ import annotations

import click

from ..limits import MAX_REPEATS
from .common import dash, echo_footer, response_option, run_options
from .grammar import Command, case_argument, echo_json_file, json_option


@click.command("noise", cls=Command, renamed={"--seeds": "--repeats"})
@case_argument()
@click.option(
    "--set",
    "sets",
    multiple=True,
    metavar="NAME=VALUE",
    help="Override a factor (the point measured, e.g. C=0.13) or a field of the case, as `rkbcal run --set`; "
    "repeatable.",
)
@click.option(
    "--repeats",
    "seeds",
    required=True,
    type=click.IntRange(2, MAX_REPEATS),
    help="Simulations at the point, seeds 0..N-1 (8 or more for an sd worth quoting).",
)
@click.option(
    "--workdir",
    default="work",
    show_default=True,
    type=click.Path(file_okay=False),
    help="Work directory (jobs/ are shared with the stages; writes noise/).",
)
@click.option("--no-plot", is_flag=True, help="Do not draw noise/noise.png.")
@response_option
@json_option
@run_options("noise")
def noise_cmd(runner, case_path, sets, seeds, workdir, no_plot, response, as_json):
    """Run N seeds at one point: per-run sd of the angle with its 95 % CI, the mean with its CI, the
    estimator's share of the variance and the cost per run (CASE may be left out when W holds one).
    --json: W/noise/noise.json. --response NAME heads the printout (and the --target-se examples) with
    that response, in its unit, from the same runs; noise.json stays one file for all of them.

    \b
    Examples:
      rkbcal noise cases/rkb.toml --repeats 8 --workdir W
      rkbcal noise cases/rkb.toml --repeats 12 --set C=0.13 --set D=0.03 --workdir W --jobs 2
    """
    from ..case import parse_override
    from ..stages.noise import noise

    out = noise(
        workdir,
        case_path,
        runner=runner,
        seeds=seeds,
        sets=dict(parse_override(s) for s in sets),
        plot=not no_plot,
        response=response,
    )
    if as_json:
        echo_json_file(out.files["report"], out.notes, out.files)
        return
    r = out.report
    point = ", ".join(f"{s}={v:.5g}" for s, v in r["point"].items())
    if r.get("headline_response"):
        _echo_headline(r, r["headline_response"], seeds, point)
        echo_footer(out.notes, out.files)
        return
    click.echo(f"noise: case {r['case']}, {r['n']} valid of {r['n_runs']} runs (seeds 0..{seeds - 1}) at {point}")
    from ..case import MEASURANDS

    u = out.unit  # the experiment's first response's
    angle = out.response == "repose_angle"  # the pile's angle, read by the case's measurand
    if angle:
        label = MEASURANDS[r.get("measurand", "band")]
        click.echo(f"angles ({label}): " + ", ".join(f"{a:.2f}" for a in r["angles"]) + " deg")
    else:
        click.echo(f"{out.response}: " + ", ".join(f"{a:.5g}" for a in r["angles"]) + f" {u}")
    click.echo(
        f"mean {dash(r['mean'], '.4g')} {u}, 95 % CI {dash(r['mean_ci'][0], '.4g')}.."
        f"{dash(r['mean_ci'][1], '.4g')} (SE {dash(r['se_of_mean'], '.3g')})"
    )
    click.echo(
        f"per-run sd {dash(r['sd'], '.3g')} {u}, 95 % CI {dash(r['sd_ci'][0], '.3g')}.."
        f"{dash(r['sd_ci'][1], '.3g')} (chi-square, {r['n'] - 1} dof)"
    )
    e = r["estimator"]
    if e["runs_with_flanks"]:
        share = e["variance_share"]
        click.echo(
            f"estimator: rms sd/sqrt(n) of the flank fits {dash(e['rms_flank_se'], '.3g')} deg over "
            f"{e['runs_with_flanks']} runs; at most {dash(100 * share, '.3g')} % of the run-to-run variance "
            f"(an upper bound, docs/noise.md)"
        )
    elif angle:
        click.echo("estimator: no pile.flanks in the runs' result.json; share unknown")
    for rec in (r.get("responses") or {}).values():
        click.echo(_response_line(rec))
    click.echo(_cost_line(r))
    ex = ", ".join(f"SE {k} {u}: {v}" for k, v in r["repeats_for_target_se"].items())
    click.echo(f"repeats per point for --target-se: {ex}")
    echo_footer(out.notes, out.files)


def _cost_line(r: dict) -> str:
    c = r["cost"]
    cpu, wall = c["cpu_time_s"], c["wall_time_s"]
    return (
        f"cost per run: cpu {dash(cpu['mean'], '.4g')} s, wall {dash(wall['mean'], '.4g')} s, simulated "
        f"{dash(c['sim_time_s']['mean'], '.3g')} s (total cpu {dash(cpu['total'], '.4g')} s)"
    )


def _response_line(rec: dict) -> str:
    """One response's mean and per-run sd with their CIs, as a line beside the headline."""
    poor = f"; {rec['n_poor']} of them poor quality" if rec.get("n_poor") else ""
    if rec.get("n", 0) < 2:
        return f"{rec['title']}: read in {rec.get('n', 0)} run(s), too few for an sd{poor}"
    return (
        f"{rec['title']}: mean {dash(rec['mean'], '.5g')} {rec['unit']}, 95 % CI "
        f"{dash(rec['mean_ci'][0], '.5g')}..{dash(rec['mean_ci'][1], '.5g')}; "
        f"per-run sd {dash(rec['sd'], '.3g')} {rec['unit']}, 95 % CI "
        f"{dash(rec['sd_ci'][0], '.3g')}..{dash(rec['sd_ci'][1], '.3g')} ({rec['n']} runs{poor})"
    )


def _echo_headline(r: dict, name: str, seeds: int, point: str) -> None:
    """The printout with ``name`` (--response, not the angle) at its head, every line in its unit; the angle
    and the other responses follow in one line each."""
    from ..case import MEASURANDS

    h = r["responses"][name]
    u = h["unit"]
    poor = f"; {h['n_poor']} of them poor quality" if h.get("n_poor") else ""
    click.echo(
        f"noise: case {r['case']}, {name} ({h['title']}), {h['n']} valid of {r['n_runs']} runs "
        f"(seeds 0..{seeds - 1}) at {point}"
    )
    click.echo(f"{name}: " + ", ".join(f"{v:.5g}" for v in h["values"]) + f" {u}")
    click.echo(
        f"mean {dash(h['mean'], '.5g')} {u}, 95 % CI {dash(h['mean_ci'][0], '.5g')}.."
        f"{dash(h['mean_ci'][1], '.5g')} (SE {dash(h['se_of_mean'], '.3g')})"
    )
    click.echo(
        f"per-run sd {dash(h['sd'], '.3g')} {u}, 95 % CI {dash(h['sd_ci'][0], '.3g')}.."
        f"{dash(h['sd_ci'][1], '.3g')} (chi-square, {h['n'] - 1} dof{poor})"
    )
    angle = {
        "title": f"angle of repose ({MEASURANDS[r.get('measurand', 'band')]})",
        "unit": "deg",
        **{k: r[k] for k in ("n", "mean", "mean_ci", "sd", "sd_ci")},
    }
    click.echo(_response_line(angle))
    e = r["estimator"]
    if e["runs_with_flanks"]:
        click.echo(
            f"  its estimator: rms sd/sqrt(n) of the flank fits {dash(e['rms_flank_se'], '.3g')} deg over "
            f"{e['runs_with_flanks']} runs; at most {dash(100 * e['variance_share'], '.3g')} % of the angle's "
            f"run-to-run variance (an upper bound, docs/noise.md)"
        )
    for other, rec in (r.get("responses") or {}).items():
        if other != name:
            click.echo(_response_line(rec))
    click.echo(_cost_line(r))
    ex = ", ".join(f"SE {k} {u}: {v}" for k, v in (h.get("repeats_for_target_se") or {}).items())
    click.echo(f"repeats per point for a target SE of {name}: {ex or '-'}")


def register(main) -> None:
    main.add_command(noise_cmd)
