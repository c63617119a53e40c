"""A stand-in for ``jobs.run_job`` for tests and benchmarks of the statistics stages.

It writes real job directories (the real job id, ``params.json``, ``result.json``), so
the stage code runs unchanged: design, job hashing, reuse of finished jobs, CSVs. The
repose angle comes from a known response instead of LIGGGHTS. Nothing that claims the
DEM pipeline works may use it; the integration tests run the real engine.

Subclass and override :meth:`SyntheticEngine.respond`, or pass ``response(point, seed)``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

from .run import engine, jobs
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
        atomic_write_json(d / jobs.PARAMS_NAME, spec.params)
        atomic_write_json(d / jobs.RESULT_NAME, result)
        return {**result, "cached": False}


def _no_engine_needed(binary=None) -> str:
    return "/bin/true"


def install(monkeypatch, fake: SyntheticEngine) -> SyntheticEngine:
    """Put `fake` in place of jobs.run_job for one pytest test (undone by monkeypatch)."""
    monkeypatch.setattr(jobs, "run_job", fake)
    monkeypatch.setattr(engine, "find_liggghts", _no_engine_needed)
    return fake


@contextlib.contextmanager
def installed(fake: SyntheticEngine) -> Iterator[SyntheticEngine]:
    """Put `fake` in place of jobs.run_job inside a with block (benchmark scripts)."""
    saved = jobs.run_job, engine.find_liggghts
    jobs.run_job, engine.find_liggghts = fake, _no_engine_needed
    try:
        yield fake
    finally:
        jobs.run_job, engine.find_liggghts = saved
