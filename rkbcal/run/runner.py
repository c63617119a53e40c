"""The run context: one object that holds everything a simulation depends on.

A :class:`Runner` holds the work directory (its lock and the stage logs), the backend
(this machine or SLURM), how many runs go at once, the MPI ranks, the timeout, the
retries, the progress callback and the stop switch. It has one way to run
simulations -- :meth:`Runner.run`, a list of :class:`Task` (case, point, seed) in and one
result per task out, with exactly those seeds -- and :meth:`Runner.run_points`, a
design table in and a runs table out, built on it.

Every stage that simulates takes a runner; the CLI builds one from the shared run
options (``rkbcal.cli.common.run_options``); a notebook builds its own::

    from rkbcal.run.runner import Runner
    from rkbcal.stages.screen import screen
    out = screen("work", "cases/smoke.toml", runner=Runner("work", jobs=2))

The library's defaults are the CLI's: ``jobs`` None means cores // ranks on this machine
(every pending run on SLURM), one retry of a failed run, the case's ranks and timeout.
Nothing here is process-wide: two runners on two work directories do not share state.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .. import limits
from ..case import Case
from ..errors import InputError
from ..limits import MAX_REPEATS, MAX_RETRIES, check_int, check_seed
from . import backends, engine, jobs, lock
from .workdir import ROLLING_COLUMN, clean_workdir, run_columns

if TYPE_CHECKING:  # pandas costs 0.3 s to import; `rkbcal run` never needs it
    import pandas as pd

DEFAULT_RETRIES = 1  # the CLI's --retries: a failed run is tried once more, with seed + 1000
Progress = Callable[[int, int, dict, str], None]  # (done, total, result, label)


# a failed run is retried at a new, recorded seed: the rule is the runner's, where retries are made
RETRY_SEED_STEP = 1000  # attempt k of a run uses seed + 1000 k


def retry_seed(seed: int, attempt: int) -> int:
    """The seed of retry `attempt` (0 = the first try) of a run: deterministic, so an interrupted
    stage resumed later asks for exactly the jobs an uninterrupted one ran."""
    return int(seed) + RETRY_SEED_STEP * int(attempt)


def retry_note(last: dict, attempt: int, first: dict | None) -> str:
    """The message of a retried run: which attempt, what the first one was, then its own message."""
    note = f"retry {attempt} (seed +{RETRY_SEED_STEP * attempt})"
    if first is not None:
        note += f" after job {first.get('job_id')} {first.get('status')}"
    own = str(last.get("message") or "")
    return f"{note}: {own}" if own else note


@dataclass
class Task:
    """One simulation: a case, a point (factor symbol or name -> natural value) and its seed.

    ``info`` is merged into the result handed to the progress callback (e.g. design_point,
    repeat, part, speed); ``label`` is shown before it on the progress line."""

    case: Case
    point: Mapping[str, float]
    seed: int
    info: dict = field(default_factory=dict)
    label: str = ""


class Runner:
    """The execution context of simulations in one work directory (see the module docstring)."""

    def __init__(
        self,
        workdir: str | Path,
        *,
        backend: backends.Backend | str | None = None,
        jobs: int | None = None,
        ranks: int | None = None,
        timeout: float | None = None,
        retries: int = DEFAULT_RETRIES,
        retry_failed: bool = False,
        progress: Progress | None = None,
    ):
        self.workdir = Path(workdir)
        self.backend = backends.resolve(backend)
        self.jobs = None if jobs is None else check_int(jobs, 1, limits.MAX_JOBS, field="--jobs")
        self.ranks = None if ranks is None else check_int(ranks, 1, limits.MAX_MPI_RANKS, field="--mpi")
        if timeout is not None:
            timeout = limits.check_float(
                timeout, limits.MIN_TIMEOUT, limits.MAX_TIMEOUT, field="--timeout", what="a wall-clock limit", unit=" s"
            )
        self.timeout = timeout
        self.retries = check_int(retries, 0, MAX_RETRIES, field="--retries")
        self.retry_failed = bool(retry_failed)
        self.progress = progress
        self.stop = engine.Stop()
        self._lock = lock.WorkdirLock(self.workdir, on_first=clean_workdir)
        self._sessions: list[lock.Session] = []

    # ------------------------------------------------------------------ describing
    def describe(self) -> str:
        """What goes into the start line of a stage log: backend, jobs, ranks, retries."""
        jobs_s = f" jobs {self.jobs}" if self.jobs is not None else ""
        return (
            f"backend {self.backend.describe()}{jobs_s}"
            + (f" mpi {self.ranks}" if self.ranks else "")
            + f" retries {self.retries}"
            + (" retry-failed" if self.retry_failed else "")
        )

    def counts(self) -> dict:
        """Runs running and queued now, for a progress display."""
        return self.backend.counts(self.stop)

    def workers(self, case: Case) -> int:
        """Runs at once: ``jobs``, else the backend's default for the case's ranks."""
        return self.jobs if self.jobs is not None else self.backend.default_jobs(self.ranks or case.run.mpi_ranks)

    # ------------------------------------------------------------------ the lock and the logs
    @contextmanager
    def session(self, stage: str, *, what: str | None = None, detail: str | None = None) -> Iterator[lock.Session]:
        """W's lock plus ``W/<stage>/stage.log`` for the block. The same stage already open in this
        runner is reused (the CLI opens it, the stage's runs find it); another stage nests its own
        log under the same lock (the runs go to the innermost log)."""
        if self._sessions and self._sessions[-1].stage == stage:
            with self._lock.held(what or f"rkbcal {stage}"):
                yield self._sessions[-1]
            return
        with lock.session(self._lock, stage, what=what, detail=self.describe() if detail is None else detail) as s:
            self._sessions.append(s)
            try:
                yield s
            finally:
                self._sessions.pop()

    @property
    def log(self) -> lock.Session | None:
        """The innermost open stage log, if any."""
        return self._sessions[-1] if self._sessions else None

    # ------------------------------------------------------------------ running
    def interrupt(self) -> None:
        """Stop every run in flight and start no new one (Ctrl-C, SIGTERM)."""
        self.stop.set()

    def run(
        self, tasks: Sequence[Task], *, stage: str, retries: int | None = None, progress: Progress | None = None
    ) -> list[dict]:
        """Run every task with exactly its seed, at most :meth:`workers` at a time. Finished jobs
        come back from their directories at once; the engine is looked up only if some job has
        no result yet.

        A run whose status is not ok is retried up to ``retries`` times (None: the runner's)
        with seed + 1000 x attempt; the result of the last attempt is kept, with ``attempt``.
        ``progress`` (None: the runner's) is called once per finished attempt with (done,
        total, result + task.info + attempt + stage, task.label); total grows with the retries.

        Returns one result dict per task, in task order, whatever order they finished in."""
        n_retries = self.retries if retries is None else check_int(retries, 0, MAX_RETRIES, field="--retries")
        report = self.progress if progress is None else progress
        if not tasks:
            return []
        top = max(int(t.seed) for t in tasks) + RETRY_SEED_STEP * n_retries
        try:
            check_seed(top)
        except InputError:
            raise InputError(
                f"{len(tasks)} runs with {n_retries} retries would need seeds up to {top}; allowed: "
                f"seeds <= {limits.MAX_SEED}: fewer repeats, centre points or retries",
                field="--repeats",
            ) from None
        with self.session(stage) as log:
            # each job's spec once: it says whether the job is pending, and the first attempt runs it
            specs = [jobs.job_spec(t.case, t.point, t.seed, self.ranks) for t in tasks]
            pending = [
                t for t, sp in zip(tasks, specs) if jobs.load_result(jobs.job_dir(self.workdir, sp.job_id)) is None
            ]
            if pending:
                self.backend.find_engine()  # fail fast, before any job directory is made
                case0 = pending[0].case
                self.backend.prepare(
                    ranks=int(self.ranks or case0.run.mpi_ranks), timeout=float(self.timeout or case0.run.timeout)
                )
            if not self.stop.active():
                self.stop.clear()  # a new batch: re-arm after an earlier interrupted one

            def one(i: int, attempt: int) -> dict:
                t = tasks[i]
                return jobs.run_job(
                    t.case,
                    t.point,
                    retry_seed(t.seed, attempt),
                    self.workdir,
                    ranks=self.ranks,
                    timeout=self.timeout,
                    backend=self.backend,
                    retry_failed=self.retry_failed,
                    stop=self.stop,
                    log=log,
                    spec=specs[i] if attempt == 0 else None,
                )

            results: list[dict | None] = [None] * len(tasks)
            attempts = [0] * len(tasks)
            first: list[dict | None] = [None] * len(tasks)
            done, total = 0, len(tasks)
            pool = ThreadPoolExecutor(max_workers=min(self.workers(tasks[0].case), len(tasks)))
            futures = {pool.submit(one, i, 0): i for i in range(len(tasks))}
            try:
                while futures:
                    finished, _ = wait(list(futures), return_when=FIRST_COMPLETED)
                    for fut in finished:
                        i = futures.pop(fut)
                        r = fut.result()
                        done += 1
                        a = attempts[i]
                        if a == 0:
                            first[i] = r
                        if r.get("status") != jobs.VALID and a < n_retries:
                            attempts[i] = a + 1
                            total += 1
                            futures[pool.submit(one, i, a + 1)] = i
                        elif a:
                            r = {**r, "message": retry_note(r, a, first[i])}
                        results[i] = {**r, "attempt": a}
                        if report:
                            shown = {**r, **tasks[i].info, "attempt": a, "stage": stage}
                            report(done, total, shown, tasks[i].label)
            except BaseException:
                for fut in futures:
                    fut.cancel()
                self.stop.set()
                pool.shutdown(wait=True, cancel_futures=True)
                if not self.stop.active():
                    self.stop.clear()
                raise
            pool.shutdown(wait=True)
        return [r for r in results if r is not None]

    def run_points(
        self,
        case: Case,
        design: pd.DataFrame,
        *,
        stage: str,
        repeats: int | None = None,
        retries: int | None = None,
        first_seed: int = 0,
    ) -> pd.DataFrame:
        """Run every design point (natural columns by symbol, a ``point`` column) ``repeats`` times
        (None: the case's run.repeats), seeds first_seed..first_seed+repeats-1 (fresh seeds at a point
        another stage already ran with seeds from 0). A setting that occurs several times in
        the design (centre points) gets fresh seeds for each occurrence (repeats..2*repeats-1 for
        the second, ...), so replicates differ. The progress result also holds ``design_point``
        and ``repeat``.

        Returns one row per simulation, in design order (workdir.run_columns, the symbols, the rolling
        convention, and ``attempt`` when retries are on)."""
        import pandas as pd

        repeats = check_int(repeats or case.run.repeats, 1, MAX_REPEATS, field="--repeats")
        first_seed = check_seed(first_seed, field="--first-seed")
        n_retries = self.retries if retries is None else retries
        symbols = [f.symbol for f in case.factors if f.symbol in design.columns]
        tasks: list[Task] = []
        meta: list[tuple[int, int, dict]] = []
        seen: dict[tuple, int] = {}
        for _, drow in design.iterrows():
            point = {s: float(drow[s]) for s in symbols}
            # a design point repeated in the design (CCD centre runs) is a replicate, not the same
            # simulation: its n-th occurrence takes the seeds after those of the earlier ones
            pkey = tuple(round(point[s], 12) for s in symbols)
            occurrence = seen.get(pkey, 0)
            seen[pkey] = occurrence + 1
            for rep in range(repeats):
                pnum = int(drow["point"])
                seed = first_seed + occurrence * repeats + rep
                tasks.append(Task(case, point, seed, {"design_point": pnum, "repeat": rep}))
                meta.append((pnum, rep, point))
        results = self.run(tasks, stage=stage, retries=n_retries)
        run_cols = run_columns(case)
        rows = []
        for task, (pnum, rep, point), r in zip(tasks, meta, results):
            a = int(r.get("attempt") or 0)
            row: dict[str, Any] = {"point": pnum, "repeat": rep, "seed": retry_seed(task.seed, a)}
            row.update({s: point[s] for s in symbols})
            for key in run_cols:
                if key not in row:
                    row[key] = r.get(key)
            row["attempt"] = a
            row[ROLLING_COLUMN] = case.rolling_convention  # what D and G mean, for a later --results
            rows.append(row)
        columns = ["point", "repeat", "seed", *symbols, *run_cols[3:], ROLLING_COLUMN]
        if n_retries:
            columns.append("attempt")
        return pd.DataFrame(rows, columns=columns)


def runner_for(workdir: str | Path, runner: Runner | None) -> Runner:
    """The runner a stage uses: the one given (for the same W), else one with the library's defaults."""
    if runner is None:
        return Runner(workdir)
    if Path(workdir).resolve() != runner.workdir.resolve():
        raise InputError(
            f"the runner is for {runner.workdir}, not {workdir}; allowed: a runner of the same work directory",
            field="workdir",
        )
    return runner
