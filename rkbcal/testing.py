"""Stand-in engines for tests and benchmarks of everything above LIGGGHTS.

:class:`SyntheticBackend` (the tests' engine) is a :class:`rkbcal.run.backends.Backend`: a test
gives it to the runner (``Runner(w, backend=SyntheticBackend(response))``, or
``main(obj={"backend": b})`` for the CLI) instead of patching a function. ``jobs.run_job`` runs
unchanged -- job hashing, the scratch directory, ``engine.json``, the swap into place -- and the
backend writes what LIGGGHTS would, by the case's experiment's stand-in
(:meth:`rkbcal.experiments.Experiment.stand_in`; the raising cylinder's: ``log.liggghts`` with the
deck's ``RKBCAL`` markers and a thermo table, and ``post/final.dump``, a pile whose flanks rise at the
response's angle, :func:`rkbcal.synthetic.lattice_cone`). ``jobs.analyse`` then reads them as it reads a real
run: the status logic and the 180-view estimator, which reads these piles 0.04-0.1 deg low, so
a test asserts a response to about 0.2 deg, not exactly. Subclass and override
:meth:`SyntheticBackend.respond`, or pass ``response(point, seed)``.

:class:`SyntheticEngine` with :func:`installed` is for benchmark scripts only: it stands in
for ``jobs.run_job`` itself (no dump, no estimator, the response exact), for strategy
benchmarks of 10^4 runs where the estimator's 0.3 s per run would be the whole cost.

Nothing that claims the DEM pipeline works may use either; the integration tests run the real engine.
"""

from __future__ import annotations

import contextlib
import json
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from . import experiments
from .run import backends, engine, jobs
from .util import atomic_write_json

Response = Callable[[dict, int], float]


class SyntheticEngine:
    """Callable like ``jobs.run_job``. ``started`` counts the runs it did not find finished."""

    wall_time = 0.01

    def __init__(self, response: Response | None = None, fail: Callable[[dict, int], bool] | None = None):
        self.response = response
        self.fail = fail or (lambda point, seed: False)
        self.started = 0

    def respond(self, case, spec: jobs.JobSpec, seed: int, job_dir) -> dict:
        """The result fields of one run (``repose_angle`` at least); may write files into job_dir."""
        point = spec.params["point"]
        if self.fail(point, seed):
            return {"status": "failed", "message": "synthetic failure", "repose_angle": None}
        assert self.response is not None  # given, or this method overridden
        return {"repose_angle": float(self.response(point, seed))}

    def before_run(self, spec: jobs.JobSpec, seed: int) -> None:
        """Called before a run starts (e.g. raise KeyboardInterrupt to emulate Ctrl-C)."""

    def __call__(self, case, point, seed, workdir, *, ranks=None, timeout=None, **_):
        spec = jobs.job_spec(case, point, seed, ranks)
        d = jobs.job_dir(workdir, spec.job_id)
        cached = jobs.load_result(d)
        if cached is not None:
            return {**cached, "cached": True}
        self.before_run(spec, seed)
        self.started += 1
        d.mkdir(parents=True, exist_ok=True)
        result = {
            "status": "ok",
            "message": "",
            "job_id": spec.job_id,
            "seed": int(seed),
            "point": spec.params["point"],
            "wall_time": self.wall_time,
            "bean_count": case.process.bean_count,
            "mpi_ranks": spec.params["mpi_ranks"],
        }
        result.update(self.respond(case, spec, int(seed), d))
        # as run_job's records: the angle once, in ``responses`` (exact: no estimator); readers see the flat view
        angle = result.pop("repose_angle", None)
        result["responses"] = {
            "repose_angle": {"unit": "deg", "value": angle, "quality": None, "estimator_version": None}
        }
        atomic_write_json(d / jobs.PARAMS_NAME, spec.params)
        atomic_write_json(d / jobs.RESULT_NAME, result)
        return {**jobs.flat_view(result), "cached": False}


def _no_engine_needed(binary=None) -> str:
    return "/bin/true"


@contextlib.contextmanager
def installed(fake: SyntheticEngine) -> Iterator[SyntheticEngine]:
    """Put `fake` in place of jobs.run_job inside a with block (benchmark scripts)."""
    saved = jobs.run_job, engine.find_liggghts
    jobs.run_job, engine.find_liggghts = fake, _no_engine_needed
    try:
        yield fake
    finally:
        jobs.run_job, engine.find_liggghts = saved


# --------------------------------------------------------------------------- the backend

SYNTHETIC_VERSION = "LIGGGHTS-PUBLIC 3.8.0"
OUTCOMES = ("ok", "failed", "timeout", "not_settled", "lost_beans", "short_insertion", "bad_dump")


@dataclass
class Outcome:
    """How one synthetic run turns out: ``status`` one of OUTCOMES, the value of the experiment's first
    response when the run has one (the raising cylinder's: the pile's angle, deg), the other responses by
    name (the raising cylinder's ``bulk_density``, kg/m3: without it no fill is written, "not measured"),
    and the wall and CPU time (s) the run reports."""

    status: str = "ok"
    value: float | None = None
    wall_time: float = 0.01
    cpu_time: float | None = 0.01
    responses: dict[str, float] = field(default_factory=dict)


class SyntheticBackend(backends.Backend):
    """A backend whose runs write a LIGGGHTS log and final dump of a pile at ``response(point, seed)``
    degrees (see the module docstring). ``fail(point, seed)`` True makes that run fail as LIGGGHTS
    does (an ERROR line, exit code 1). ``started`` counts the runs it made. ``pile_beans``: the size of the
    lattice pile in beans of 7 spheres (default the case's bean count, between 100, below which a pile is
    too small to read, and 200, above which it only costs more to read); its spheres carry the case's
    bean count of ``mol`` ids, so every run inserts and keeps exactly the beans the case asks for."""

    name = "synthetic"
    wall_time = 0.01
    version = SYNTHETIC_VERSION  # the log's "LIGGGHTS (Version ...)": no ")" or "," (they end it)

    def __init__(
        self,
        response: Response | None = None,
        fail: Callable[[dict, int], bool] | None = None,
        *,
        pile_beans: int | None = None,
    ):
        self.response = response
        self.fail = fail or (lambda point, seed: False)
        self.pile_beans = pile_beans
        self.started = 0
        self._count = threading.Lock()

    # ------------------------------------------------------------------ what a test overrides
    def respond(self, point: dict, seed: int, params: dict) -> Outcome | float:
        """The outcome of one run: an angle (deg) or an :class:`Outcome`."""
        if self.fail(point, seed):
            return Outcome("failed")
        assert self.response is not None  # given, or this method overridden
        return float(self.response(point, seed))

    def before_run(self, params: dict) -> None:
        """Called as a run starts, before ``started`` counts it, under the backend's lock (e.g. raise
        KeyboardInterrupt after N runs to emulate Ctrl-C)."""

    # ------------------------------------------------------------------ the Backend interface
    def find_engine(self, binary: str | None = None) -> str:
        return __file__  # no LIGGGHTS needed; a real file, so the record's engine stamp is real too

    def run(self, job_dir, deck, *, ranks, timeout, binary=None, stop=None):
        job_dir = Path(job_dir)
        if stop is not None and stop.is_set():
            raise engine.Interrupted("stopping")
        params = json.loads((job_dir / jobs.PARAMS_NAME).read_text())
        with self._count:  # one at a time, so a hook that stops after N runs starts no more than N
            self.before_run(params)
            self.started += 1
        point, seed = dict(params["point"]), int(params["seed"])
        out = self.respond(point, seed, params)
        if not isinstance(out, Outcome):
            out = Outcome("ok", float(out), wall_time=self.wall_time, cpu_time=self.wall_time)
        if out.status not in OUTCOMES:
            raise ValueError(f"Outcome.status {out.status!r}; allowed: {', '.join(OUTCOMES)}")
        experiments.of_record(params).stand_in(job_dir, out, params, version=self.version, pile_beans=self.pile_beans)
        return engine.EngineRun(
            returncode=1 if out.status == "failed" else None if out.status == "timeout" else 0,
            timed_out=out.status == "timeout",
            wall_time=float(out.wall_time),
            peak_memory_mb=1.0,
            peak_memory_total_mb=float(ranks),
            argv=("synthetic", "-in", deck),
            cpu_time=out.cpu_time,
        )
