"""`rkbcal run`: one raising-cylinder simulation (a thin click layer over run.jobs)."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from ..errors import InputError
from ..limits import MAX_SEED
from ..util import fmt_num
from .common import _clock, case_with_overrides, run_options, set_option, status_line
from .grammar import Command, case_argument, echo_json, json_option

if TYPE_CHECKING:
    from ..run.progress import RunWatcher


def _n(v, fmt: str) -> str:
    return fmt_num(v, fmt) if isinstance(v, (int, float)) and not isinstance(v, bool) else "?"


def response_lines(result: dict) -> list[str]:
    """Each response of a run's record: its value and unit, its standard error where the estimator gave one,
    its quality (the experiments other than the raising cylinder, whose pile gets the lines below)."""
    out = []
    for name, rec in (result.get("responses") or {}).items():
        if not isinstance(rec, dict):
            continue
        se = rec.get("se")
        se_text = f" (SE {_n(se, '.3g')})" if isinstance(se, (int, float)) else ""
        out.append(
            f"{name}: {_n(rec.get('value'), '.4g')} {rec.get('unit') or ''}{se_text} "
            f"(quality {rec.get('quality') or '?'})"
        )
    return out


def summary_lines(result: dict, measurand_label: str) -> list[str]:
    """What one run measured and cost, with units; the flanks named for what they are."""
    if (result.get("experiment") or "rcm") != "rcm":
        lines = response_lines(result)
        lines.append(
            f"run: {result.get('status')} at {_n(result.get('sim_time'), '.3g')} s simulated; "
            f"{result.get('beans_inserted', '?')} of {result.get('beans_requested', '?')} beans inserted"
            + (f"; {result.get('message')}" if result.get("message") else "")
        )
        return lines + _cost_lines(result)
    found = result.get("pile")
    p: dict = found if isinstance(found, dict) else {}
    lines = [
        f"repose angle: {_n(result.get('repose_angle'), '.2f')} deg, {measurand_label} "
        f"(quality {result.get('repose_angle_quality') or '?'})",
        f"  band fit {_n(result.get('repose_angle_band'), '.2f')} deg, whole-boundary fit "
        f"{_n(result.get('repose_angle_whole'), '.2f')} deg: each the mean over {p.get('n_views', '?')} views "
        f"x 2 flanks; this angle's sd over the flanks {_n(result.get('repose_angle_std'), '.2f')} deg",
    ]
    if p.get("steep") is not None:
        lines.append(
            f"  band fit by side: steep {_n(p.get('steep'), '.2f')} deg (azimuth {_n(p.get('steep_azimuth'), '.0f')} "
            f"deg), gentle {_n(p.get('gentle'), '.2f')} deg (azimuth {_n(p.get('gentle_azimuth'), '.0f')} deg)"
        )
    if p:
        lines.append(
            f"pile: apex {_n(p.get('apex_height', math.nan) * 1e3, '.1f')} mm above the floor, "
            f"{p.get('n_spheres', '?')} spheres ({p.get('n_strays', '?')} strays left out), "
            f"band-fit R2 {_n(p.get('r2'), '.3f')}"
        )
    bd = (result.get("responses") or {}).get("bulk_density")
    if isinstance(bd, dict):
        lines.append(
            f"bulk density: {_n(bd.get('value'), '.1f')} kg/m^3 of the settled fill before the lift, up to its "
            f"surface {_n((bd.get('surface_height') or math.nan) * 1e3, '.1f')} mm (quality {bd.get('quality') or '?'})"
        )
    lines.append(
        f"run: {result.get('status')} ({result.get('stop_reason') or 'no stop reason'}) at "
        f"{_n(result.get('sim_time'), '.3g')} s simulated, KE {_n(result.get('ke_final'), '.2g')} J at the end; "
        f"{result.get('beans_inserted', '?')} of {result.get('beans_requested', result.get('bean_count', '?'))} "
        f"beans inserted, {result.get('beans_lost', '?')} lost"
    )
    return lines + _cost_lines(result)


def _cost_lines(result: dict) -> list[str]:
    lines = []
    cost = (
        f"{_n(result.get('wall_time'), '.0f')} s wall, {_n(result.get('cpu_time'), '.0f')} CPU-s, "
        f"{_n(result.get('peak_memory_mb'), '.0f')} MB peak memory"
    )
    if result.get("cached"):
        when = result.get("finished_at")
        stamp = time.strftime(" on %Y-%m-%d %H:%M UTC", time.gmtime(when)) if isinstance(when, (int, float)) else ""
        lines.append(f"cost: none now: a finished run's record, reused (it cost {cost} when it ran{stamp})")
    else:
        lines.append(f"cost: {cost}")
    lines.append(f"engine: {result.get('liggghts_version') or '?'}; job {result.get('job_id')}")
    return lines


class _Watch:
    """The run's phase, simulated time and kinetic energy on one status line at the bottom of a
    terminal, read from the files of the run under way (run.progress); nothing off a terminal."""

    def __init__(self, workdir, stream=None, refresh: float = 1.0):
        import sys

        from ..run.jobs import scratch_dir

        self.stream = stream or sys.stderr
        self.root = Path(workdir) / "jobs"
        self.pattern = scratch_dir(self.root).name  # this process's run
        self.started = time.monotonic()
        self.watcher: RunWatcher | None = None
        self._live: Any = None
        if self.stream.isatty():
            self._live = status_line(self.stream, self._render, refresh)[1]

    def line(self) -> str:
        from ..run.progress import RunWatcher

        if self.watcher is None and self.root.is_dir():
            found = sorted(self.root.glob(self.pattern))
            if found:
                self.watcher = RunWatcher(found[0])
        state = self.watcher.state().text() if self.watcher is not None else "preparing"
        return f"run: {state} | elapsed {_clock(time.monotonic() - self.started)}"

    def _render(self):
        from rich.text import Text

        return Text(self.line(), no_wrap=True, overflow="ellipsis")

    def close(self) -> None:
        if self._live is not None:
            self._live.stop()
            self._live = None


@click.command("run", cls=Command)
@case_argument(required=True)
@set_option
@click.option(
    "--seed",
    default=0,
    show_default=True,
    type=click.IntRange(0, MAX_SEED),
    help="Seed of the simulation (the repeat: bean insertion and contact noise).",
)
@click.option(
    "--workdir",
    default="work",
    show_default=True,
    type=click.Path(),
    help="Work directory (the run goes to W/jobs/, shared with the stages).",
)
@click.option(
    "--retry-failed",
    is_flag=True,
    help="Rerun a job whose cached record says failed or timeout (at its own seed), instead of reusing that record.",
)
@json_option
@click.option(
    "--quiet",
    "no_status",
    is_flag=True,
    help="No progress on stderr: no status line on the terminal while the run goes.",
)
@run_options("run", jobs=False, quiet=False, retries=False)
def run(runner, case_path, sets, seed, workdir, retry_failed, as_json, no_status):
    """Run one raising-cylinder simulation of CASE and print its repose angle, pile, run and cost. On a
    terminal a status line shows the phase (insert, settle, lift), the simulated time and the kinetic
    energy while it goes. A run already in W/jobs/ with the same case, point and seed is reused.
    --json: the run's result.json.

    \b
    Examples:
      rkbcal run cases/smoke.toml --workdir W
      rkbcal run cases/rkb.toml --set C=0.13 --set D=0.03 --seed 3 --mpi 2 --json
    """
    from ..run.jobs import VALID, job_dir, run_job

    case = case_with_overrides(case_path, sets)
    watch = None if no_status or as_json else _Watch(workdir)
    try:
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
    finally:
        if watch is not None:
            watch.close()
    path = job_dir(workdir, result["job_id"])
    if as_json:
        echo_json(result)
    else:
        for line in summary_lines(result, case.lab.measurand_label):
            click.echo(line)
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
