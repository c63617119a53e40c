"""CLI for `rkbcal calibrate`: direct GP-based calibration on DEM runs (a thin click layer)."""

from __future__ import annotations

import math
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


class NamedNumber(click.ParamType):
    """``VALUE`` (the experiment's first response, the angle) or ``NAME=VALUE``: a (name or None, finite
    number) pair; the stage checks the name and the range for that response."""

    name = "[NAME=]VALUE"

    def convert(self, value, param, ctx):
        if isinstance(value, tuple):
            return value
        text = str(value)
        name, sep, number = text.partition("=")
        if not sep:
            name, number = "", text
        name = name.strip()
        if sep and not name:
            self.fail(f"{text!r} has no response name before '='; allowed: VALUE or NAME=VALUE", param, ctx)
        try:
            f = float(number)
        except ValueError:
            self.fail(f"{text!r} is not VALUE or NAME=VALUE with a number VALUE", param, ctx)
        if not math.isfinite(f):
            self.fail(f"{text!r} is not a finite number; allowed: a finite number", param, ctx)
        return (name or None, f)


def _by_name(pairs, option: str) -> tuple[float | None, dict[str, float]]:
    """(the bare value: the first response's, {name: value}) of a repeated NamedNumber option."""
    first: float | None = None
    named: dict[str, float] = {}
    for name, value in pairs:
        if name is None:
            if first is not None:
                raise click.BadParameter("a bare VALUE is given twice; allowed: one, and NAME=VALUE for the others")
            first = value
        elif name in named:
            raise click.BadParameter(f"{name} is given twice; allowed: one value per response", param_hint=option)
        else:
            named[name] = value
    return first, named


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
    multiple=True,
    type=NamedNumber(),
    help="Value to match: DEG, the repose angle in deg, or NAME=VALUE for a response by name in its unit "
    "(bulk_density=780, kg/m^3); repeat for several targets at once (default: the lab's mean of every "
    "response the case's [lab] measured).",
)
@click.option(
    "--response",
    "responses",
    multiple=True,
    metavar="NAME",
    help="The response to analyse, by name, matched at the lab's mean; repeat for several (with --target: "
    "added to its targets).",
)
@click.option(
    "--noise-sd",
    "noise_sd",
    multiple=True,
    type=NamedNumber(),
    help="Per-run sd of the angle, deg, or NAME=SD for another response in its unit; the GP's noise is fixed "
    "at it (default: W/noise/noise.json of this case, else the case's run.noise_sd, else fitted).",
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
    responses,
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
      rkbcal calibrate cases/rkb.toml --workdir W --target 22.1 --target bulk_density=780 --budget 60
    """
    from ..stages.calibrate import calibrate

    first, named = _by_name(target, "--target")
    sd_first, sd_named = _by_name(noise_sd, "--noise-sd")
    if sd_first is not None and not 0 < sd_first < 90:
        raise click.BadParameter(f"{sd_first:g} is not in the range 0<x<90", param_hint="'--noise-sd'")
    if first is not None and not 0 < first < 90:
        raise click.BadParameter(f"{first:g} is not in the range 0<x<90", param_hint="'--target'")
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
        predicted = next(v for k, v in row.items() if k.startswith("predicted_") and not k.startswith("predicted_sd"))
        click.echo(
            f"{int(row['iteration']):>4} {int(row['runs_used']):>4} "
            + " ".join(f"{dash(row[s], '.5g'):>9}" for s in symbols_of(row))
            + f" {dash(predicted, '.4g'):>7} {dash(row['predicted_sd'], '.2g'):>6}"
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
        target=first,
        targets=named,
        responses=responses,
        noise_sd=sd_first,
        noise_sds=sd_named,
    )
    if as_json:
        echo_json_file(out.files["report"], out.notes, out.files)
        return
    box = ", ".join(f"{r.symbol} {dash(r.low)}..{dash(r.high)} ({r.scale})" for r in out.box.itertuples())
    u = out.unit
    if out.response == "repose_angle":
        where = "the lab angle" if out.target_source == "lab" else "--target"
        measured = f", measured by the {out.measurand_label}"
    else:
        where, measured = ("the lab's mean" if out.target_source == "lab" else "--target"), ""
    click.echo(
        f"calibrate: case {out.case_name}, {box}; target {out.response + ' ' if out.targets else ''}"
        f"{dash(out.target)} {u} ({where}) +- {100 * out.tolerance:g} % ({dash(out.tolerance * out.target, '.3g')} "
        f"{u}){measured}"
    )
    for t in out.targets[1:]:
        click.echo(
            f"  and {t['response']} {dash(t['value'])} {t['unit']} "
            f"({'the lab' + chr(39) + 's mean' if t['source'] == 'lab' else '--target'}) +- {100 * out.tolerance:g} % "
            f"({dash(t['delta'], '.3g')} {t['unit']}): one GP per response, P the product of theirs"
        )
    if out.noise is not None:
        click.echo(f"noise: measured, {out.noise.describe()}; the GP's white noise is fixed at it")
    else:
        click.echo(
            f"noise: fitted by the GP ({dash(out.noise_sd, '.2g')} {u}), NOT measured; run `rkbcal noise "
            f"CASE --workdir {workdir} --repeats 8` (or give --noise-sd) for a noise level the "
            f"confirmation can trust"
        )
    for t in out.targets[1:]:
        nz = t["noise"]
        said = f"measured, sd {dash(nz['sd'], '.3g')} {t['unit']} ({nz['source']})" if nz["sd"] else "fitted by its GP"
        click.echo(f"noise of {t['response']}: {said}")
    s = out.summary.iloc[0]
    click.echo(f"status: {out.status} ({out.reason})")
    if out.converged:
        click.echo(
            "  converged means the surrogate's P >= 0.95 at the best point; it is not an equivalence test. "
            f"Validate the point: rkbcal validate --workdir {workdir} --point calibrate --first-seed 100 --repeats 32"
        )
    best = ", ".join(f"{k}={dash(v, '.5g')}" for k, v in out.best.items())
    if out.targets:
        click.echo(f"best: {best}: P {dash(out.probability, '.3f')} of meeting every target")
        for t in out.targets:
            at, sim = t["at_best"], t["simulated"]
            re = 100 * (sim["mean"] - t["value"]) / t["value"] if sim["n"] else float("nan")
            click.echo(
                f"  {t['response']}: predicted {dash(at.get('mu'))} +- {dash(at.get('sd'), '.2g')} {t['unit']} "
                f"(P {dash(at.get('probability'), '.3f')}), simulated mean {dash(sim['mean'])} {t['unit']} "
                f"(sd {dash(sim['sd'], '.2g')}, n {sim['n']}), RE {dash(re, '.2f')} %"
            )
    else:
        click.echo(
            f"best: {best}: predicted {dash(out.predicted)} +- {dash(out.predicted_sd, '.2g')} {u} "
            f"(P {dash(out.probability, '.3f')}), simulated mean {dash(out.simulated)} {u} "
            f"(sd {dash(out.simulated_sd, '.2g')}, n {out.n_at_best}), RE {dash(100 * out.relative_error, '.2f')} %"
        )
    click.echo(
        f"runs: {out.runs_used} of a budget of {out.budget} ({out.runs_new} new, {len(out.failed)} failed), "
        f"{out.runs_reused} reused; seed scatter: GP {dash(out.noise_sd, '.2g')} {u}, repeats "
        f"{dash(out.noise_sd_repeats, '.2g')} {u} (df {out.noise_df})"
    )
    if len(out.solutions):
        span = ", ".join(
            f"{k} {dash(out.solutions[k].min(), '.4g')}..{dash(out.solutions[k].max(), '.4g')}" for k in out.symbols
        )
        sure = int((out.solutions["probability"] >= 0.95).sum())
        why = f" (one {out.response.replace('_', ' ')} does not identify {len(out.symbols)} factors)"
        click.echo(
            f"solutions: {len(out.solutions)} points where the posterior mean is {dash(out.target)} {u} "
            f"({int(out.solutions['branch'].nunique())} branch(es)); span {span}; {sure} with P >= 0.95"
            + ("" if out.targets else why)
        )
    else:
        st = out.solution_set_stats
        span = f" (it spans {dash(st['mean_min'])}..{dash(st['mean_max'])} {u})" if st else ""
        click.echo(f"solutions: none: the posterior mean does not reach {dash(out.target)} {u} in the box{span}")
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
    js = out.joint_set_stats
    if js:
        own = "; ".join(
            f"{name} {dash(100 * v['set_fraction'], '.3g')} % (area {dash(v['set_area'], '.3g')})"
            for name, v in js["by_response"].items()
        )
        ranges = ", ".join(
            f"{k} {dash(js[f'{k}_set_min'], '.4g')}..{dash(js[f'{k}_set_max'], '.4g')}" for k in out.symbols
        )
        click.echo(
            f"joint set (in every target's 95 % set): {ranges if js['set_points'] else 'empty'}; "
            f"{dash(100 * js['set_fraction'], '.3g')} % of the box, area {dash(js['set_area'], '.3g')} "
            f"({dash(js['area_against_primary'], '.3g')} of {out.response}'s alone; W/calibrate/joint_set.csv); "
            f"each response's own set: {own}"
        )
    click.echo(f"kernel: {s['kernel']}")
    echo_footer(out.notes, out.files, out.failed)


def register(main) -> None:
    main.add_command(calibrate_cmd)
