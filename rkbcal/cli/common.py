"""Printing helpers and the run options shared by the click modules.

``run_options(stage)`` is the one definition of the options of every command that
runs simulations (--jobs, --mpi, --timeout, --retries, --backend and the SLURM
options, --quiet). From them it builds one :class:`rkbcal.run.runner.Runner` and hands
it to the command as ``runner``, inside a *run context*: W locked with its
``W/<stage>/stage.log`` open (``Runner.session``), the runner's progress shown by a
display, and SIGTERM/SIGHUP turned into a clean stop (every run killed or cancelled,
finished runs kept, exit code 143) as Ctrl-C is (exit code 130).
"""

from __future__ import annotations

import contextlib
import functools
import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import click

from ..errors import InputError
from ..limits import (
    MAX_JOBS,
    MAX_MPI_RANKS,
    MAX_REPEATS,
    MAX_RETRIES,
    MAX_TIMEOUT,
    MIN_TIMEOUT,
)
from ..util import fmt_num


class Finite(click.FloatRange):
    """A number option, optionally bounded, that refuses nan and inf (click's FloatRange lets
    nan through every bound: nan < 1 is false)."""

    def __init__(self, min=None, max=None, min_open=False, max_open=False):
        super().__init__(min, max, min_open=min_open, max_open=max_open)

    def convert(self, value, param, ctx):
        try:
            f = float(value)
        except (TypeError, ValueError):
            return super().convert(value, param, ctx)  # click's own "is not a valid float"
        if not math.isfinite(f):
            self.fail(
                f"{value!r} is not a finite number; allowed: a finite number"
                + (f" in the range {self._describe_range()}" if self.min is not None or self.max is not None else ""),
                param,
                ctx,
            )
        return super().convert(value, param, ctx)


# a number for the terminal with a missing value as "-" (util.fmt_num, the one number formatter)
dash = functools.partial(fmt_num, nan="-")


def echo_footer(notes, files, failed=()) -> None:
    """The end of a stage's printout: its failed runs, its notes, and the folder of its files."""
    for f in failed:
        click.echo(f"failed: point {f['point']} seed {f['seed']} {f['status']} job {f['job_id']}: {f['message']}")
    for note in notes:
        click.echo(f"note: {note}")
    folder = next(iter(files.values())).parent
    click.echo(f"files: {folder}/ ({', '.join(p.name for p in files.values())})")


def run_line(done: int, total: int, result: dict, label: str = "") -> str:
    """``[done/total] label status angle job ID (cached) message`` for one finished simulation."""
    angle = result.get("repose_angle")
    shown = f"{angle:.2f} deg" if isinstance(angle, (int, float)) else "-"
    tail = " (cached)" if result.get("cached") else ""
    msg = f" {result.get('message')}" if result.get("status") != "ok" and result.get("message") else ""
    if result.get("status") == "ok" and str(result.get("message") or "").startswith("retry "):
        msg = f" ({result['message']})"
    label = f"{label} " if label else ""
    return f"[{done}/{total}] {label}{result.get('status')} {shown} job {result.get('job_id')}{tail}{msg}"


def echo_run_line(done: int, total: int, result: dict, label: str = "") -> None:
    """Progress without a display: one stderr line per finished simulation."""
    click.echo(run_line(done, total, result, label), err=True)


def _clock(seconds: float | None) -> str:
    if seconds is None or not math.isfinite(seconds):
        return "?"
    s = int(round(seconds))
    h, rest = divmod(s, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def status_line(stream: IO[str], render: Callable[[], Any], refresh: float = 1.0):
    """A line kept at the bottom of a terminal and redrawn from ``render()`` every ``refresh`` s (0: only
    on ``live.refresh()``), erased on ``live.stop()``: rich's Live display, started. Returns (console,
    live); ``console.print`` prints above the line."""
    from rich.console import Console
    from rich.live import Live

    # plain text: no markup ("[1/4]" is not a tag), no highlighting, no colour; a printed line is never
    # wrapped or cropped by rich (the terminal wraps it)
    console = Console(
        file=stream,
        force_terminal=True,
        color_system=None,
        markup=False,
        highlight=False,
        emoji=False,
        soft_wrap=True,
    )
    live = Live(
        get_renderable=render,
        console=console,
        transient=True,
        auto_refresh=refresh > 0,
        refresh_per_second=1.0 / refresh if refresh > 0 else 1.0,
        redirect_stdout=False,
        redirect_stderr=False,
    )  # stdout must stay stdout
    live.start()
    return console, live


class ProgressDisplay:
    """Runs done / total, running (and queued), failed, elapsed and ETA.

    On a terminal: one status line kept at the bottom (redrawn every second) with each
    finished run printed above it. Not on a terminal (a log, CI, a pipe): no status line,
    just the ``[done/total] ...`` line of each finished run. ETA = elapsed / runs simulated
    (not cached) x runs left.

    The terminal part is rich's Live display: it redraws the line from its own thread, prints
    each run's line above it, crops it to the terminal's width and erases it on close."""

    def __init__(
        self,
        stage: str,
        *,
        stream: IO[str] | None = None,
        tty: bool | None = None,
        backend=None,
        refresh: float = 1.0,
        width: int = 24,
    ):
        self.stage = stage
        self.stream = stream or sys.stderr
        self.tty = bool(self.stream.isatty()) if tty is None else tty
        self.backend = backend
        self.width = width
        self.started = time.monotonic()
        self.done = self.total = self.failed = self.cached = 0
        self._mutex = threading.Lock()
        self._console = self._live = None
        if self.tty:
            self._console, self._live = status_line(self.stream, self._render, refresh)

    def __call__(self, done: int, total: int, result: dict, label: str = "") -> None:
        with self._mutex:
            self.done, self.total = done, total
            self.cached += bool(result.get("cached"))
            self.failed += result.get("status") != "ok"
            line = run_line(done, total, result, label)
        if self._console is not None:
            assert self._live is not None  # started with the console; None only after close()
            self._console.print(line)  # above the status line
            self._live.refresh()  # the line with the new counts (none once all are done)
        else:
            self.stream.write(line + "\n")
            self.stream.flush()

    def counts(self) -> dict:
        if self.backend is not None:
            return self.backend.counts()  # the runner's: its backend's counts with its own stop
        return {"running": 0, "queued": 0}

    def status(self) -> str:
        elapsed = time.monotonic() - self.started
        fresh = self.done - self.cached
        left = max(0, self.total - self.done)
        eta = elapsed / fresh * left if fresh > 0 else (0.0 if self.total and not left else None)
        c = self.counts()
        frac = self.done / self.total if self.total else 0.0
        fill = int(round(frac * self.width))
        bar = "#" * fill + "-" * (self.width - fill)
        queued = f", {c['queued']} queued" if c.get("queued") else ""
        total = self.total or "?"
        return (
            f"{self.stage} [{bar}] {self.done}/{total} done, {c.get('running', 0)} running{queued}, "
            f"{self.failed} failed | elapsed {_clock(elapsed)}, eta {_clock(eta)}"
        )

    def _render(self):
        """Live's renderable, asked for at each redraw: the status line while runs are under way, else
        nothing."""
        from rich.console import Group
        from rich.text import Text

        with self._mutex:
            if not self._busy():
                return Group()
            return Text(self.status(), no_wrap=True, overflow="ellipsis")

    def _busy(self) -> bool:
        """Runs are under way (not before the first, not once all are back: the command's own
        output then has the terminal to itself)."""
        if self.total and self.done >= self.total:
            return False
        c = self.counts()
        return bool(self.total > self.done or c.get("running") or c.get("queued"))

    def close(self, outcome: str = "") -> None:
        if self._live is None:
            return
        self._live.stop()  # stops its thread and erases the status line
        assert self._console is not None  # made with the Live display
        if self.total:
            elapsed = _clock(time.monotonic() - self.started)
            self._console.print(
                f"{self.stage}: {self.done}/{self.total} runs ({self.cached} cached, "
                f"{self.failed} failed) in {elapsed}{outcome}"
            )
        self._live = None


# --------------------------------------------------------------------------- run options


class Terminated(KeyboardInterrupt):
    """SIGTERM / SIGHUP of the driver: stop like Ctrl-C."""

    signum = signal.SIGTERM


def _peek_ranks(kwargs: dict) -> int:
    """MPI ranks of the command's case, for the default of --jobs (1 when unknown)."""
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # Python 3.10
        import tomli as tomllib

    paths = [kwargs.get("case_path")]
    if kwargs.get("workdir"):
        paths.append(Path(kwargs["workdir"]) / "case.toml")
    for p in paths:
        if not p or not Path(p).is_file():  # a FIFO or a device would block the open (or never end)
            continue
        try:
            with open(p, "rb") as fh:
                return max(1, int(tomllib.load(fh).get("run", {}).get("mpi_ranks", 1)))
        except (OSError, ValueError, TypeError, tomllib.TOMLDecodeError):
            continue
    return 1


SLURM_OPTIONS = ("partition", "time_limit", "mem", "sbatch_args")


def run_options(
    stage: str,
    *,
    jobs: bool = True,
    mpi: bool = True,
    timeout: bool = True,
    quiet: bool = True,
    retries: bool = True,
    check: Callable[[dict, object], None] | None = None,
    label: Callable[[dict, str], str] | None = None,
):
    """Decorator: the run options of a command that simulates, and its run context.

    The command function gets ``runner`` (a :class:`rkbcal.run.runner.Runner` built from the
    options, its progress going to the display) instead of ``jobs_n``, ``ranks``, ``timeout``,
    ``retries``, ``retry_failed``, ``quiet`` and the backend options. Commands without --retries
    run without retries. ``label(result, label)``: the progress line's label (full-run: the stage).

    ``check(kwargs, case)``: the command's own checks of its options, run by :func:`preflight`
    before W is locked (``case`` is the case it found, or None)."""

    def deco(func):
        @functools.wraps(func)
        def wrapper(**kwargs):
            from ..run.runner import Runner

            be_name = kwargs.pop("backend", "local")
            n_retries = kwargs.pop("retries", None)
            # a command without --retries (`run`) takes its own --retry-failed: leave it to the command
            retry_failed = bool(kwargs.pop("retry_failed", False)) if retries else False
            slurm = {k: kwargs.pop(k, None) for k in SLURM_OPTIONS}
            ranks = kwargs.pop("ranks", None)
            jobs_n = kwargs.pop("jobs_n", None)
            timeout_s = kwargs.pop("timeout", None)
            is_quiet = bool(kwargs.pop("quiet", False))
            backend = make_backend(be_name, ranks_given=ranks is not None, **slurm)
            if be_name == "local":  # (SLURM options without --backend slurm were refused above)
                backend = injected_backend() or backend
            if jobs and jobs_n is None:
                jobs_n = backend.default_jobs(ranks or _peek_ranks(kwargs))
            workdir = kwargs.get("workdir") or "work"
            detail = (
                f"backend {backend.describe()}"
                + (f" jobs {jobs_n}" if jobs else "")
                + (f" mpi {ranks}" if ranks else "")
                + (f" retries {n_retries}" if retries else "")
                + (" retry-failed" if retry_failed else "")
            )
            preflight(kwargs, check)  # bad input stops here: no W, no lock file, no stage.log
            runner = Runner(
                workdir,
                backend=backend,
                jobs=jobs_n if jobs else 1,
                ranks=ranks,
                timeout=timeout_s,
                retries=int(n_retries or 0) if retries else 0,
                retry_failed=retry_failed,
            )
            # a command without --quiet prints its own lines
            ctx = run_context(stage, runner, quiet=is_quiet, detail=detail, display=quiet and not is_quiet, label=label)
            with ctx:
                return func(runner=runner, **kwargs)

        opts = [
            click.option(
                "--backend",
                type=click.Choice(["local", "slurm"]),
                default="local",
                show_default=True,
                help="Where runs execute: this machine, or one sbatch job per run on SLURM.",
            ),
            click.option("--partition", default=None, help="SLURM partition (--backend slurm)."),
            click.option(
                "--time-limit",
                default=None,
                metavar="LIMIT",
                help="SLURM time limit per run, e.g. 30 or 1:00:00 (default: --timeout + 2 min).",
            ),
            click.option("--mem", default=None, metavar="SIZE", help="SLURM memory per run, e.g. 2G."),
            click.option(
                "--sbatch-args",
                default=None,
                metavar="'ARGS'",
                help="More sbatch options, e.g. '--qos=short --account=x' (not --ntasks, --time, "
                "--partition, --mem: use --mpi, --time-limit, --partition, --mem).",
            ),
        ]
        if retries:
            opts.insert(
                0,
                click.option(
                    "--retry-failed",
                    is_flag=True,
                    help="Rerun a job whose cached record says failed or timeout (at its "
                    "own seed), instead of reusing that record.",
                ),
            )
            opts.insert(
                0,
                click.option(
                    "--retries",
                    default=1,
                    show_default=True,
                    type=click.IntRange(0, MAX_RETRIES),
                    help="Retries of a failed run (error, timeout, short insertion, not "
                    "settled), each with seed + 1000 x attempt.",
                ),
            )
        if quiet:
            opts.insert(
                0, click.option("--quiet", is_flag=True, help="No progress on stderr (stage.log is still written).")
            )
        if timeout:
            opts.insert(
                0,
                click.option(
                    "--timeout",
                    default=None,
                    type=Finite(min=MIN_TIMEOUT, max=MAX_TIMEOUT),
                    help="Wall-clock limit per run, s (default: the case's run.timeout).",
                ),
            )
        if mpi:
            opts.insert(
                0,
                click.option(
                    "--mpi",
                    "ranks",
                    default=None,
                    type=click.IntRange(1, MAX_MPI_RANKS),
                    help="MPI ranks per simulation (mpirun -np K; default: the case's run.mpi_ranks).",
                ),
            )
        if jobs:
            opts.insert(
                0,
                click.option(
                    "--jobs",
                    "jobs_n",
                    default=None,
                    type=click.IntRange(1, MAX_JOBS),
                    help="Simulations run concurrently (default: cores // ranks per run "
                    "locally; every pending run with --backend slurm).",
                ),
            )
        for opt in reversed(opts):
            wrapper = opt(wrapper)
        return wrapper

    return deco


def preflight(kwargs: dict, check: Callable[[dict, object], None] | None = None) -> None:
    """Validate what a simulating command was given before its run context takes W's lock
    (which creates W, ``W/.rkbcal.lock`` and ``W/<stage>/stage.log``): the work directory's
    path, the case (CASE or --case, with any --set; else W's own case.toml), and against it a
    --response NAME and a --results file (for that response) and a --factors list; --speeds. The
    command validates them again, in full, when it runs."""
    from ..case import load_case, parse_override
    from ..run import lock

    workdir = kwargs.get("workdir") or "work"
    lock.check_workdir(workdir)
    case_path = kwargs.get("case_path")
    case = None
    if case_path:
        overrides = dict(parse_override(t) for t in kwargs.get("sets") or ())
        case = load_case(case_path, overrides)
    elif (Path(workdir) / "case.toml").is_file():
        case = load_case(Path(workdir) / "case.toml")
    if case is not None:
        from .. import experiments

        # --response NAME (None: the experiment's first) as the stage resolves it, and --results for it
        response = experiments.of(case).response(kwargs.get("response"), file=case.path).name
        if kwargs.get("results"):
            from ..run.workdir import read_results

            read_results(kwargs["results"], case, convention=kwargs.get("results_convention"), response=response)
    if case is not None and kwargs.get("factors"):
        from ..stages import parse_factors

        parse_factors(case, kwargs["factors"])
    if kwargs.get("speeds") is not None:
        from ..stages.study import parse_speeds

        parse_speeds(kwargs["speeds"])
    if kwargs.get("target_se") is not None:
        if kwargs.get("results"):
            raise InputError(
                f"value {kwargs['target_se']:g} chooses the repeats of simulated runs, and --results "
                f"{kwargs['results']} simulates none; allowed: one of --target-se, --results",
                field="--target-se",
            )
        if case is not None:  # no noise known, or more repeats than allowed: before W is touched
            from ..stages.noise import resolve_repeats

            resolve_repeats(workdir, case, kwargs.get("repeats"), kwargs["target_se"], response=response)
    if check is not None:
        check(kwargs, case)


def injected_backend():
    """A backend object a caller put in click's context (``main(obj={"backend": b})``: tests and notebooks
    that drive the CLI with their own backend, e.g. :class:`rkbcal.testing.SyntheticBackend`), or None."""
    ctx = click.get_current_context(silent=True)
    obj = ctx.find_root().obj if ctx is not None else None
    return obj.get("backend") if isinstance(obj, dict) else None


def make_backend(
    name: str = "local", *, ranks_given: bool = False, partition=None, time_limit=None, mem=None, sbatch_args=None
):
    """The backend of --backend and its options; SLURM options without --backend slurm are refused
    (they would be silently ignored)."""
    from ..run import backends

    given = {
        k: v
        for k, v in (
            ("--partition", partition),
            ("--time-limit", time_limit),
            ("--mem", mem),
            ("--sbatch-args", sbatch_args),
        )
        if v is not None
    }
    if name != "slurm":
        if given:
            raise InputError(
                f"{', '.join(given)} only apply to SLURM runs; allowed: add --backend slurm", field=next(iter(given))
            )
        return backends.LOCAL
    return backends.SlurmBackend(
        partition=partition, time_limit=time_limit, mem=mem, sbatch_args=sbatch_args, ranks_given=ranks_given
    )


class run_context:
    """A runner's stage session (lock + stage.log) + progress display + clean stop on SIGINT/SIGTERM/SIGHUP."""

    def __init__(
        self,
        stage: str,
        runner,
        *,
        quiet: bool = False,
        detail: str = "",
        display: bool = True,
        label: Callable[[dict, str], str] | None = None,
    ):
        self.stage, self.runner, self.quiet, self.detail = stage, runner, quiet, detail
        self.display = display and not quiet
        self.label = label
        self._stack: contextlib.ExitStack | None = None
        self._display: ProgressDisplay | None = None

    def __enter__(self):
        from contextlib import ExitStack

        stack = ExitStack()
        runner = self.runner
        try:
            self.session = stack.enter_context(runner.session(self.stage, detail=self.detail))
            runner.stop.clear()
            if threading.current_thread() is threading.main_thread():
                for sig in (signal.SIGTERM, signal.SIGHUP):
                    old = signal.signal(sig, _terminate)
                    stack.callback(signal.signal, sig, old)
            if self.display:
                self._display = ProgressDisplay(self.stage, backend=runner)
            show = self._display if self._display is not None else echo_run_line
            label = self.label
            if self.quiet:
                runner.progress = None
            elif label is None:
                runner.progress = show
            else:
                runner.progress = lambda done, total, result, text="": show(done, total, result, label(result, text))
        except BaseException:
            stack.close()
            raise
        self._stack = stack
        return self

    def __exit__(self, etype, exc, tb):
        display, self._display = self._display, None
        self.runner.progress = None
        if isinstance(exc, KeyboardInterrupt):
            self.runner.interrupt()  # a stage that did not catch it (or it came between runs)
        if display is not None:
            display.close(
                "" if exc is None else " (interrupted)" if isinstance(exc, KeyboardInterrupt) else " (stopped)"
            )
        session = getattr(self, "session", None)
        if self._stack is not None:  # set by __enter__
            self._stack.__exit__(etype, exc, tb)  # signal handlers, the end line of stage.log, the lock
        if (
            isinstance(exc, InputError)
            and session is not None
            and session.failed
            and "failed runs:" not in str(exc)
            and not any(str(f.get("job_id")) in str(exc) for f in session.failed)
        ):
            raise InputError(
                f"{exc}; failed runs: {session.failed_summary()} (log tails in {session.log_path})"
            ) from None
        if isinstance(exc, KeyboardInterrupt):
            code = 143 if isinstance(exc, Terminated) else 130
            what = "terminated" if code == 143 else "interrupted"
            c = session.counts if session is not None else {"runs": 0, "failed": 0}
            click.echo(
                f"rkbcal: {what}: every run was stopped; {c['runs'] - c['failed']} finished run(s) are "
                f"kept in {self.runner.workdir / 'jobs'}; run the same command again to resume",
                err=True,
            )
            raise click.exceptions.Exit(code)
        return False


def _terminate(signum, frame):
    raise Terminated()


def results_convention_option(option: str = "--results"):
    return click.option(
        "--results-convention",
        default=None,
        type=click.Choice(["edem", "liggghts"]),
        help=f"What the rolling-friction columns (D, G) of {option} mean, if the file has no rolling_convention "
        "column: EDEM's coefficients or LIGGGHTS's (docs/rolling-friction.md). It must be the case's.",
    )


# --------------------------------------------------------------------------- options the stage commands share

target_se_option = click.option(
    "--target-se",
    default=None,
    type=Finite(min=0, min_open=True),
    metavar="DEG",
    help="Choose the repeats per design point so that the standard error of each point's mean is at most DEG: "
    "n = ceil((sd/DEG)^2), sd from W/noise/noise.json (`rkbcal noise`) or the case's run.noise_sd "
    "(docs/noise.md). Not with --repeats.",
)


def stage_repeats(
    workdir,
    case_path,
    repeats,
    target_se,
    *,
    floor: int = 1,
    stage: str = "",
    results=None,
    as_json: bool = False,
    response: str | None = None,
):
    """--repeats / --target-se of a stage command: the repeats to pass on, and the printed line (on
    stderr with --json); ``response`` (--response): whose measured sd sets them, ``target_se`` in its unit."""
    if target_se is None:
        return repeats
    from pathlib import Path

    from ..case import load_case
    from ..errors import InputError

    if results is not None:
        raise InputError(
            f"value {target_se:g} chooses the repeats of simulated runs, and --results {results} "
            f"simulates none; allowed: one of --target-se, --results",
            field="--target-se",
        )
    from ..stages.noise import resolve_repeats

    path = Path(workdir) / "case.toml"
    src = case_path if case_path is not None else path if path.is_file() else None
    if src is None:
        raise InputError("--target-se needs the case; allowed: pass CASE", field="--target-se")
    n, line = resolve_repeats(workdir, load_case(src), repeats, target_se, floor=floor, stage=stage, response=response)
    click.echo(line, err=as_json)
    return n


response_option = click.option(
    "--response",
    default=None,
    metavar="NAME",
    help="The response to analyse, by name (default: the experiment's first, repose_angle); another response "
    "of the same runs goes to its own folder, W/<stage>-<NAME> (the raising cylinder's: repose_angle, "
    "bulk_density).",
)


def doe_options(func):
    opts = [
        click.option(
            "--workdir",
            default="work",
            show_default=True,
            type=click.Path(file_okay=False),
            help="Work directory (holds case.toml, jobs/ and one folder per stage).",
        ),
        click.option(
            "--repeats",
            default=None,
            type=click.IntRange(1, MAX_REPEATS),
            help="Simulations per design point, each with its own seed (default: the case's run.repeats).",
        ),
        click.option(
            "--results",
            default=None,
            type=click.Path(dir_okay=False),
            help="Analyse this CSV instead of simulating (factor columns by symbol or name in natural "
            "units, repose_angle in deg, optional seed/point).",
        ),
        results_convention_option(),
        target_se_option,
    ]
    for opt in reversed(opts):
        func = opt(func)
    return func


def stage_footer(out) -> None:
    echo_footer(out.notes, out.files, out.failed)


def runs_line(stage: str, out) -> str:
    from ..case import MEASURANDS

    src = "external results" if out.external else "simulations"
    response = getattr(out, "response", "repose_angle")
    read = f"RPA by the {MEASURANDS[out.measurand]}" if response == "repose_angle" else f"response {response}"
    return (
        f"{stage}: case {out.case_name}, {len(out.design)} points, {out.n_runs} {src} "
        f"({out.n_valid} valid, {len(out.failed)} failed); {read}"
    )


# the stage checks the range, for the response it analyses (workdir.check_target)
target_option = click.option(
    "--target",
    default=None,
    type=Finite(),
    metavar="VALUE",
    help="Target instead of the lab's mean of the response (W/case.toml's lab.repose_angle_mean), in the "
    "response's unit: an angle in (0, 90) deg, or another response inside its range (a bulk density, kg/m^3).",
)

model_workdir_option = click.option(
    "--workdir",
    default="work",
    show_default=True,
    type=click.Path(file_okay=False),
    help="Work directory (holds case.toml, ccd/model.json, ...).",
)


set_option = click.option(
    "--set",
    "sets",
    multiple=True,
    metavar="NAME=VALUE",
    help="Override a factor (name or symbol, e.g. C=0.3) or a field (process.lift_speed=0.02) of the case; repeatable.",
)


def case_with_overrides(case_path, sets=()):
    """The case at `case_path` with `--set NAME=VALUE` overrides."""
    from ..case import load_case, parse_override

    overrides = dict(parse_override(s) for s in sets)
    return load_case(case_path, overrides)
