"""The command line: a thin click layer. Only this module prints or exits."""

from __future__ import annotations

import json
import sys

import click

from . import __version__
from .cli_common import Finite
from .cli_common import run_options as _run_options
from .errors import InputError
from .limits import MAX_SEED, MAX_VIEWS

EXIT_BAD_INPUT = 2


# Stage commands live beside their stages and are imported on first use, so that
# `rkbcal run` does not pay for statsmodels and matplotlib at start-up.
LAZY_COMMANDS = {"screen": "cli_doe", "ascent": "cli_doe", "ccd": "cli_doe", "optimize": "cli_calib",
                 "validate": "cli_calib", "lab": "cli_lab", "study": "cli_lab", "report": "cli_report",
                 "full-run": "cli_report", "calibrate": "cli_calibrate",
                 "noise": "cli_noise"}


class OneLineUsageError(click.UsageError):
    """A click usage error (bad option value, missing argument, unknown option or command)
    shown as rkbcal shows bad input: one line ``rkbcal: error: ...``, exit code 2."""

    def __init__(self, exc: click.UsageError):
        super().__init__(exc.format_message(), exc.ctx)
        self.exit_code = EXIT_BAD_INPUT

    def show(self, file=None) -> None:
        ctx = self.ctx
        where = ctx.command_path.split(" ", 1)[1] + ": " if ctx is not None and " " in ctx.command_path else ""
        hint = f" (see `{ctx.command_path} --help`)" if ctx is not None else ""
        message = " ".join(self.format_message().split())  # one line, whatever click wrapped
        click.echo(f"rkbcal: error: {where}{message}{hint}", err=True)


def _one_line(exc: click.UsageError) -> click.UsageError:
    if isinstance(exc, (OneLineUsageError, click.exceptions.NoArgsIsHelpError)):
        return exc  # `rkbcal` alone shows the help, as every click program does
    return OneLineUsageError(exc)


class _Group(click.Group):
    """Map rkbcal's InputError, and click's usage errors, to one line on stderr and exit code 2;
    load stage commands lazily."""

    def make_context(self, info_name, args, parent=None, **extra):
        try:
            return super().make_context(info_name, args, parent=parent, **extra)
        except click.UsageError as exc:  # `rkbcal --bogus`
            raise _one_line(exc) from None

    def list_commands(self, ctx):
        return sorted(set(super().list_commands(ctx)) | {n for n in LAZY_COMMANDS if self._load(n)})

    def get_command(self, ctx, name):
        self._load(name)
        return super().get_command(ctx, name)

    lazy = True  # the top level loads the stage commands; a command group of its own does not

    def _load(self, name) -> bool:
        if name in self.commands:
            return True
        if not self.lazy or name not in LAZY_COMMANDS:
            return False
        import importlib

        module = f"{__package__}.{LAZY_COMMANDS[name]}"
        try:
            importlib.import_module(module).register(self)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            return False
        return name in self.commands

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except InputError as exc:
            click.echo(f"rkbcal: error: {' '.join(str(exc).split())}", err=True)
            ctx.exit(EXIT_BAD_INPUT)
        except OSError as exc:  # a path the system refuses (too long, not permitted, ...) where it is first used
            from .util import os_error_input

            bad = os_error_input(exc)
            if bad is None:
                raise
            click.echo(f"rkbcal: error: {' '.join(str(bad).split())}", err=True)
            ctx.exit(EXIT_BAD_INPUT)
        except click.UsageError as exc:  # a sub-command's options and arguments
            raise _one_line(exc) from None


@click.group(cls=_Group)
@click.version_option(__version__, prog_name="rkbcal")
def main():
    """Calibrate DEM parameters of crop seeds against a measured angle of repose (LIGGGHTS, RCM)."""


def _load(case_path, sets=()):
    from .case import load_case, parse_override

    overrides = dict(parse_override(s) for s in sets)
    return load_case(case_path, overrides)


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


@main.command()
@click.argument("case_path", metavar="CASE", type=click.Path())
@click.option("--set", "sets", multiple=True, metavar="NAME=VALUE",
              help="Override a factor (name or symbol, e.g. C=0.3) or a field (process.lift_speed=0.02).")
def check(case_path, sets):
    """Validate CASE and print the derived time step and bean count."""
    from .case import case_summary

    case = _load(case_path, sets)
    s = case_summary(case)
    if case.numerics.timestep_fraction > 0.2:
        click.echo(f"rkbcal: warning: {case_path}: numerics.timestep_fraction: {case.numerics.timestep_fraction:g} "
                   f"is above 0.2 of the Rayleigh time; contacts may be under-resolved", err=True)
    click.echo(f"case: {s['name']} ({case_path}) is valid")
    click.echo(f"beans: {s['bean_count']} x {s['spheres_per_bean']} spheres "
               f"(bean length {s['bean_length_mm']} mm, volume {s['bean_volume_mm3']} mm3)")
    click.echo(f"rayleigh time: {s['rayleigh_time_s']:.4g} s; time step: {s['timestep_s']:.4g} s "
               f"({s['timestep_fraction']:g} of Rayleigh)")
    k = s["rolling_scale"]
    conv = (f"D and G are EDEM's coefficients (lever {s['rolling_lever']}, {k['lever_arm_m'] * 1e3:.3g} mm): "
            f"the deck gets D x {k['factor_pp']:.4g}, G x {k['factor_pw']:.4g}"
            if s["rolling_convention"] == "edem" else "D and G are LIGGGHTS's coefficients, passed through")
    click.echo(f"rolling model: {s['rolling_model']}; {conv}")
    if not case.lab.setup_stated:
        click.echo(f"rkbcal: warning: {case_path}: lab: the lab's tube and fill are not both stated; the "
                   f"simulated angle depends on them", err=True)
    click.echo(f"lab set-up: {s['lab_setup']}")
    for sym, f in s["factors"].items():
        click.echo(f"  {sym} {f['name']:<22} default {f['default']:<10g} levels {f['low']:g} .. {f['high']:g}")


RESULT_KEYS = ("status", "repose_angle", "repose_angle_left", "repose_angle_right", "repose_angle_std",
               "repose_angle_radial", "fit_r2", "bean_count", "beans_lost", "sim_time", "stop_reason",
               "ke_final", "wall_time", "peak_memory_mb", "liggghts_version", "job_id", "cached")


@main.command()
@click.argument("case_path", metavar="CASE", type=click.Path())
@click.option("--set", "sets", multiple=True, metavar="NAME=VALUE",
              help="Override a factor (name or symbol, e.g. C=0.3) or a field (process.lift_speed=0.02).")
@click.option("--seed", default=0, show_default=True, type=click.IntRange(0, MAX_SEED),
              help="Repeat seed.")
@click.option("--workdir", default="work", show_default=True, type=click.Path(), help="Work directory.")
@click.option("--retry-failed", is_flag=True, help="Rerun a job whose record says failed or timeout.")
@click.option("--json", "as_json", is_flag=True, help="Print result.json instead of a summary.")
@_run_options("run", jobs=False, quiet=False, retries=False)
def run(case_path, sets, seed, workdir, ranks, timeout, retry_failed, as_json):
    """Run one raising-cylinder simulation of CASE and print its repose angle."""
    from .jobs import VALID, job_dir, run_job

    case = _load(case_path, sets)
    result = run_job(case, case.defaults(), seed, workdir, ranks=ranks, timeout=timeout,
                     retry_failed=retry_failed)
    path = job_dir(workdir, result["job_id"])
    if as_json:
        click.echo(json.dumps(result, indent=2, sort_keys=True))
    else:
        for key in RESULT_KEYS:
            click.echo(f"{key}: {_fmt(result.get(key))}")
        click.echo(f"job: {path}")
    if result["status"] != VALID:
        last = (result.get("log_tail") or "").strip().splitlines()[-1:] or [""]
        note = f" {result['cached_note']}" if result.get("cached_note") else ""
        raise InputError(f"run {result['status']}: {result['message']}{note} (log tail: {last[0].strip()!r}; "
                         f"full record in {path / 'result.json'})", file=case_path)


@main.command()
@click.argument("dump", required=False, type=click.Path())
@click.option("--boundary", type=click.Path(), help="CSV of traced boundary points (side,x,y).")
@click.option("--floor", "floor_z", default=0.0, show_default=True, type=Finite(-1000, 1000),
              help="Floor height, m.")
@click.option("--views", default=None, type=click.IntRange(1, MAX_VIEWS),
              help="Side views over 180° (default: pile.DEFAULT_VIEWS, 180).")
@click.option("--section", is_flag=True,
              help="Section views through the apex (the pile surface's own slope) instead of the silhouette a "
                   "photograph sees (docs/estimator.md); dumps only.")
@click.option("--json", "as_json", is_flag=True)
def angle(dump, boundary, floor_z, views, section, as_json):
    """Repose angle of a pile from a LIGGGHTS DUMP, or from a --boundary CSV (the lab method)."""
    from . import pile

    if bool(dump) == bool(boundary):
        raise InputError("give either a DUMP file or --boundary CSV, not both or neither", field="angle")
    if boundary and section:
        raise InputError("--section measures a dump's pile; a traced --boundary is already a silhouette",
                         field="--section")
    if boundary:
        res = pile.boundary_angle(boundary)
    else:
        atoms = pile.read_dump(dump).atoms
        try:
            res = pile.repose_angle(atoms, floor_z=floor_z, n_views=views or pile.DEFAULT_VIEWS,
                                    view_slab=pile.SECTION_VIEW_DIAMETERS if section else None)
        except InputError as exc:  # the measurement's own messages name no file
            raise (InputError(str(exc), file=dump) if exc.file is None else exc) from None
    data = res.to_dict()
    if as_json:
        click.echo(json.dumps(data, indent=2, sort_keys=True, default=float))
        return
    # one "key: value" per line: the band rule's angles (same rule for a trace and a dump), the
    # paper's whole-boundary fit, the quality, then the rest
    first = ["mean", "left", "right", "whole", "whole_left", "whole_right", "quality"]
    if not boundary:
        first[3:3] = ["steep", "steep_azimuth", "gentle", "gentle_azimuth", "radial"]
    for key in first + [k for k in data if k not in first]:
        value = data[key]
        if isinstance(value, (list, tuple, dict)):
            continue
        click.echo(f"{key}: {_fmt(value)}")



class _SubGroup(_Group):
    lazy = False


@main.group(cls=_SubGroup)
def records():
    """Save a work directory's run records (no dumps) to a folder that can be committed, or restore them."""


@records.command("save")
@click.argument("workdir", type=click.Path(file_okay=False))
@click.argument("dest", type=click.Path(file_okay=False))
def records_save(workdir, dest):
    """Copy each job's params.json and result.json, the stage CSV/JSON/log files and case.toml of WORKDIR
    into DEST, replacing DEST whole. Read-only on WORKDIR: it may be run while a stage is running."""
    from .lock import check_workdir
    from .records import save_records

    check_workdir(workdir)
    n = save_records(workdir, dest)
    click.echo(f"saved {n['jobs']} job records and {n['stage_files']} stage files of {workdir} into {dest}")


@records.command("restore")
@click.argument("src", type=click.Path(file_okay=False))
@click.argument("workdir", type=click.Path(file_okay=False))
def records_restore(src, workdir):
    """Put the records saved in SRC into WORKDIR (created if missing); nothing there is overwritten.
    A stage run on WORKDIR then skips every restored job, so a stopped chain or calibration resumes."""
    from .lock import check_workdir, hold
    from .records import check_source, restore_records

    check_source(src)
    check_workdir(workdir)
    with hold(workdir, "rkbcal records restore"):
        n = restore_records(src, workdir)
    click.echo(f"restored {n['jobs']} job records ({n['kept']} already there) and {n['stage_files']} stage files "
               f"into {workdir}")
    if n["stale"]:
        click.echo(f"rkbcal: warning: {n['stale']} restored jobs were measured by another estimator version and "
                   "have no dump to measure again: their angles stand as recorded", err=True)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
