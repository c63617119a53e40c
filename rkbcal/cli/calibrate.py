"""CLI for `rkbcal calibrate`: direct GP-based calibration on DEM runs (a thin click layer)."""

from __future__ import annotations

from types import MappingProxyType

import click

from ..limits import MAX_BUDGET, MAX_SEED
from .common import Finite, dash, echo_footer, results_convention_option, run_options
from .grammar import (
    CASE,
    Command,
    case_argument,
    echo_json_file,
    fraction_to_percent,
    json_option,
    percent_to_fraction,
)

RENAMED = MappingProxyType(
    {
        "--case": CASE,
        "--seed": "--design-seed",
        "--tolerance": ("--tolerance-percent", fraction_to_percent),  # was a fraction: 0.01 = 1 %
        "--results": "--extra-results",
    }
)


@click.command("calibrate", cls=Command, renamed=RENAMED)
@case_argument()
@click.option(
    "--workdir",
    default="work",
    show_default=True,
    type=click.Path(file_okay=False),
    help="Work directory (holds case.toml, jobs/ and one folder per stage).",
)
@click.option(
    "--budget",
    default=40,
    show_default=True,
    type=click.IntRange(1, MAX_BUDGET),
    help="Most DEM runs this stage may make (design, search, repeats, confirmation).",
)
@click.option(
    "--tolerance-percent",
    "tolerance",
    default=1.0,
    show_default=True,
    type=Finite(0, 100, min_open=True, max_open=True),
    help="Relative error |RPA - RPA_measured| / RPA_measured to reach, percent of the target (1 = 1 %).",
)
@run_options("calibrate", retries=False)
@click.option(
    "--batch",
    default=None,
    type=click.IntRange(1, MAX_BUDGET),
    help="Runs chosen per round (default: the batch of the calibration already in W, else --jobs). "
    "Decisions depend on it, so a resume keeps it.",
)
@click.option(
    "--factors",
    default=None,
    metavar="C,D",
    help="Factors to calibrate (symbols or names); default W/screen/significant.csv, else C,D.",
)
@click.option(
    "--initial",
    default=None,
    type=click.IntRange(0, MAX_BUDGET),
    help="Size of the first space-filling design (default 2k+1, less the reused points in the box).",
)
@click.option(
    "--design-seed",
    "seed",
    default=0,
    show_default=True,
    type=click.IntRange(0, MAX_SEED),
    help="Seed of the first design, the candidate points and the GP restarts (not of the simulations).",
)
@click.option(
    "--extra-results",
    "results",
    default=None,
    type=click.Path(dir_okay=False),
    help="Observations used as data in addition to the stage's own runs (CSV: factor columns by symbol or name, "
    "repose_angle in deg).",
)
@results_convention_option("--extra-results")
@click.option(
    "--scale",
    default="auto",
    show_default=True,
    type=click.Choice(["auto", "linear"]),
    help="auto: search a positive factor spanning high/low >= 4 on a log scale.",
)
@click.option(
    "--target",
    "target",
    default=None,
    type=Finite(0, 90, min_open=True, max_open=True),
    metavar="DEG",
    help="Repose angle to match, deg (default: the case's measured lab angle).",
)
@click.option(
    "--noise-sd",
    "noise_sd",
    default=None,
    type=Finite(0, 90, min_open=True, max_open=True),
    metavar="DEG",
    help="Per-run sd of the angle, deg; the GP's noise is fixed at it (default: "
    "W/noise/noise.json of this case, else the case's run.noise_sd, else fitted).",
)
@json_option
def calibrate_cmd(
    runner,
    case_path,
    workdir,
    budget,
    tolerance,
    batch,
    factors,
    initial,
    seed,
    results,
    results_convention,
    scale,
    target,
    noise_sd,
    as_json,
):
    """Calibrate the significant factors directly on DEM runs with a Gaussian-process surrogate.

    Stops when the posterior gives the best point a >= 95 % probability of meeting the tolerance and a
    confirmation run agrees (status converged), or when the budget is spent or the target is out of the
    box's reach: an empty 95 % solution set, and 8 runs near the closest approach whose own t-interval
    excludes the band (status not_converged, exit code 0; the best point so far is in
    W/calibrate/summary.csv). --json: W/calibrate/calibrate.json (the iteration lines go to stderr).

    \b
    Examples:
      rkbcal calibrate cases/rkb.toml --workdir W --factors C,D --budget 40
      rkbcal calibrate cases/rkb.toml --workdir W --noise-sd 1.39 --tolerance-percent 2 --design-seed 1 --json
    """
    from ..stages.calibrate import calibrate

    header_done: list[bool] = []

    def on_step(row):
        if not header_done:
            click.echo(
                f"{'iter':>4} {'runs':>4} "
                + " ".join(f"{s:>9}" for s in symbols_of(row))
                + f" {'pred':>7} {'sd':>6} {'RE %':>6} {'P':>6} {'noise':>6}  next",
                err=as_json,
            )
            header_done.append(True)
        click.echo(
            f"{int(row['iteration']):>4} {int(row['runs_used']):>4} "
            + " ".join(f"{dash(row[s], '.5g'):>9}" for s in symbols_of(row))
            + f" {dash(row['predicted_repose_angle'], '.4g'):>7} {dash(row['predicted_sd'], '.2g'):>6}"
            f" {dash(100 * row['relative_error_predicted'], '.2f'):>6} {dash(row['probability'], '.3f'):>6}"
            f" {dash(row['noise_sd'], '.2g'):>6}  {row.get('action') or ''}",
            err=as_json,
        )

    def symbols_of(row):
        return [k for k in row if len(k) == 1 and k.isupper()]

    out = calibrate(
        workdir,
        case_path,
        runner=runner,
        factors=factors,
        budget=budget,
        tolerance=percent_to_fraction(tolerance),
        batch=batch,
        initial=initial,
        seed=seed,
        results=results,
        results_convention=results_convention,
        scale=scale,
        on_step=on_step,
        target=target,
        noise_sd=noise_sd,
    )
    if as_json:
        echo_json_file(out.files["report"], out.notes, out.files)
        return
    box = ", ".join(f"{r.symbol} {dash(r.low)}..{dash(r.high)} ({r.scale})" for r in out.box.itertuples())
    where = "the lab angle" if out.target_source == "lab" else "--target"
    click.echo(
        f"calibrate: case {out.case_name}, {box}; target {dash(out.target)} deg ({where}) "
        f"+- {100 * out.tolerance:g} % ({dash(out.tolerance * out.target, '.3g')} deg), "
        f"measured by the {out.measurand_label}"
    )
    if out.noise is not None:
        click.echo(f"noise: measured, {out.noise.describe()}; the GP's white noise is fixed at it")
    else:
        click.echo(
            f"noise: fitted by the GP ({dash(out.noise_sd, '.2g')} deg), NOT measured; run `rkbcal noise "
            f"CASE --workdir {workdir} --repeats 8` (or give --noise-sd) for a noise level the "
            f"confirmation can trust"
        )
    s = out.summary.iloc[0]
    click.echo(f"status: {out.status} ({out.reason})")
    if out.converged:
        click.echo(
            "  converged means the surrogate's P >= 0.95 at the best point; it is not an equivalence test. "
            f"Validate the point: rkbcal validate --workdir {workdir} --point calibrate --first-seed 100 --repeats 32"
        )
    best = ", ".join(f"{k}={dash(v, '.5g')}" for k, v in out.best.items())
    click.echo(
        f"best: {best}: predicted {dash(out.predicted)} +- {dash(out.predicted_sd, '.2g')} deg "
        f"(P {dash(out.probability, '.3f')}), simulated mean {dash(out.simulated)} deg "
        f"(sd {dash(out.simulated_sd, '.2g')}, n {out.n_at_best}), RE {dash(100 * out.relative_error, '.2f')} %"
    )
    click.echo(
        f"runs: {out.runs_used} of a budget of {out.budget} ({out.runs_new} new, {len(out.failed)} failed), "
        f"{out.runs_reused} reused; seed scatter: GP {dash(out.noise_sd, '.2g')} deg, repeats "
        f"{dash(out.noise_sd_repeats, '.2g')} deg (df {out.noise_df})"
    )
    if len(out.solutions):
        span = ", ".join(
            f"{k} {dash(out.solutions[k].min(), '.4g')}..{dash(out.solutions[k].max(), '.4g')}" for k in out.symbols
        )
        sure = int((out.solutions["probability"] >= 0.95).sum())
        click.echo(
            f"solutions: {len(out.solutions)} points where the posterior mean is {dash(out.target)} deg "
            f"({int(out.solutions['branch'].nunique())} branch(es)); span {span}; {sure} with P >= 0.95 "
            f"(one angle does not identify {len(out.symbols)} factors)"
        )
    else:
        st = out.solution_set_stats
        span = f" (it spans {dash(st['mean_min'])}..{dash(st['mean_max'])} deg)" if st else ""
        click.echo(f"solutions: none: the posterior mean does not reach {dash(out.target)} deg in the box{span}")
    st = out.solution_set_stats
    if st and st["set_points"]:
        ranges = ", ".join(
            f"{k} {dash(st[f'{k}_set_min'], '.4g')}..{dash(st[f'{k}_set_max'], '.4g')}" for k in out.symbols
        )
        band = (
            ", ".join(
                f"{k} {dash(st[f'{k}_band_min'], '.4g')}..{dash(st[f'{k}_band_max'], '.4g')}" for k in out.symbols
            )
            if st["band_points"]
            else "none"
        )
        click.echo(
            f"solution set (95 %: |mean - target| <= tolerance + {dash(st['set_quantile'], '.3g')} sd): "
            f"{ranges}; {100 * st['set_fraction']:.3g} % of the box ({st['set_points']} of "
            f"{st['grid_points']} grid points, W/calibrate/solution_set.csv); posterior mean within the "
            f"tolerance: {band}"
        )
    elif st:
        click.echo("solution set: empty: the posterior excludes the target band everywhere in the box")
    click.echo(f"kernel: {s['kernel']}")
    echo_footer(out.notes, out.files, out.failed)


def register(main) -> None:
    main.add_command(calibrate_cmd)
