"""Job directories: one per (case, design point, seed), named by a content hash.

Like signac: the directory name is a hash of everything that determines the
result (the rendered deck, the meshes, the clump file, the MPI layout), the
parameters sit next to the outputs as params.json, and a job with a result.json
is never run again. Only this module decides whether a run is needed.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import socket
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .. import experiments, limits
from ..case import Case
from ..errors import InputError
from ..util import atomic_write_json, swap_dir
from . import engine
from .engine import ENGINE_RECORD

if TYPE_CHECKING:
    from . import backends, lock

RESULT_NAME = "result.json"
PARAMS_NAME = "params.json"
# statuses whose result stands; "failed" and "timeout" are kept as records too,
# and rerun only on request (a deterministic crash would only crash again)
VALID = "ok"
RETRYABLE = ("failed", "timeout")
ASIDE = ".{job_id}.old.{pid}"  # an old job dir renamed aside while its replacement moves in (_swap_into_place)


@dataclass(frozen=True)
class JobSpec:
    job_id: str
    files: dict  # name -> text
    params: dict  # everything the job stands for, as plain JSON data
    deck_name: str = "in.rcm"  # the file among ``files`` the engine reads


def job_spec(case: Case, point: Mapping[str, float], seed: int, ranks: int | None = None) -> JobSpec:
    """The job of one run: the experiment's input files, their hash (the job id) and params.json."""
    ranks = int(ranks or case.run.mpi_ranks)
    exp = experiments.of(case)
    full = case.point(point)
    run_input = exp.write_input(case, full, seed)
    files = run_input.files
    digest = hashlib.sha256()
    for name in sorted(files):
        digest.update(name.encode() + b"\0" + exp.identity_text(name, files[name]).encode() + b"\0")
    digest.update(f"ranks={ranks}".encode())  # the domain decomposition changes the trajectory
    job_id = digest.hexdigest()[:16]
    params = {
        "job_id": job_id,
        "case": case.name,
        "experiment": exp.kind,
        "seed": int(seed),
        "mpi_ranks": ranks,
        "point": full,
        "symbols": {f.name: f.symbol for f in case.factors},
        **run_input.params,
    }
    return JobSpec(job_id, files, params, exp.deck_name)


def _same_deck(text: str, spec: JobSpec) -> bool:
    """A job dir's deck is this job's (a run from before a snapshot-only line was added is too)."""
    exp = experiments.of_record(spec.params)
    return exp.identity_text(spec.deck_name, text) == exp.identity_text(spec.deck_name, spec.files[spec.deck_name])


def job_dir(workdir: str | Path, job_id: str) -> Path:
    return Path(workdir) / "jobs" / job_id


def load_result(path: str | Path) -> dict | None:
    """result.json of a job directory as every reader sees it (:func:`flat_view`), or None if the job has
    not finished (or it is unreadable)."""
    return _read_result(Path(path))[0]


def _read_result(path: Path) -> tuple[dict | None, str]:
    """(result, "") ; (None, "") when there is no result.json; (None, why) when there is one but
    it is unreadable -- a torn write cannot happen (atomic), but a hand edit or a full disk can."""
    p = path / RESULT_NAME
    if not p.is_file():
        return None, ""
    try:
        data = json.loads(p.read_text())  # UnicodeDecodeError is a ValueError too
    except (ValueError, OSError) as exc:
        return None, f"{RESULT_NAME} unreadable ({type(exc).__name__}: {str(exc).splitlines()[0][:80]})"
    if not isinstance(data, dict) or "status" not in data:
        return None, f"{RESULT_NAME} holds no result record"
    return flat_view(data), ""


ANGLE_FIELDS = ("repose_angle", "repose_angle_left", "repose_angle_right", "repose_angle_std")


def flat_view(result: dict) -> dict:
    """A record as every reader sees it: result.json holds each response once, under ``responses``; its
    experiment's :meth:`~rkbcal.experiments.Experiment.flat_view` adds the flat fields the readers use (the
    raising cylinder's ``repose_angle*``). An unknown experiment's record is its own view."""
    try:
        exp = experiments.of_record(result)
    except InputError:
        return result
    return exp.flat_view(result)


def as_measured(result: dict, measurand: str) -> dict:
    """The record with its angle fields read by ``measurand`` (case.MEASURANDS), as every stage sees it.

    result.json keeps what the estimator read, whatever a case targets: the band fit in ``repose_angle*``
    of the :func:`flat_view` (its meaning since the first records) and the paper's whole-boundary fit in
    ``pile.whole*``, with each flank's in ``pile.flanks``. So one job serves cases of either measurand, and
    the records made before the measurand was a case field serve the paper's too. The copy also holds both
    angles by name (``repose_angle_band``, ``repose_angle_whole``) and ``measurand``. ``result``: a record
    as written, or its flat view."""
    result = flat_view(result)
    found = result.get("pile")
    pile_d: dict = found if isinstance(found, dict) else {}
    band = {k: result.get(k) for k in ANGLE_FIELDS}
    whole = {
        "repose_angle": pile_d.get("whole"),
        "repose_angle_left": pile_d.get("whole_left"),
        "repose_angle_right": pile_d.get("whole_right"),
        "repose_angle_std": _flank_sd(pile_d.get("flanks"), "whole"),
    }
    if result.get("repose_angle") is None:  # no angle at all (a failed run): nothing to read either way
        whole = dict.fromkeys(ANGLE_FIELDS)
    out = {**result, **experiments.response_row(result, {"repose_angle": measurand})}
    out.update(whole if measurand == "whole" else band)
    out["measurand"] = measurand
    out["repose_angle_band"] = band["repose_angle"]
    out["repose_angle_whole"] = whole["repose_angle"]
    return out


def _flank_sd(flanks, kind: str) -> float | None:
    """The sd over every flank of every view of one reading (pile.PileAngle.to_dict's flank table)."""
    import statistics

    if not isinstance(flanks, dict):
        return None
    values = [
        float(v)
        for side in ("left", "right")
        for v in flanks.get(f"{side}_{kind}") or ()
        if isinstance(v, (int, float)) and math.isfinite(v)
    ]
    return statistics.stdev(values) if len(values) > 1 else None


def scratch_dir(jobs_root: Path, job_id: str = "*") -> Path:
    """The private directory in ``jobs_root`` where this process runs ``job_id`` (``"*"``: a glob
    pattern of this process's runs, for a watcher); :func:`run_job` renames it into place."""
    return jobs_root / f".{job_id}.{socket.gethostname()}.{os.getpid()}.tmp"


def run_job(
    case: Case,
    point: Mapping[str, float],
    seed: int,
    workdir: str | Path,
    *,
    ranks: int | None = None,
    timeout: float | None = None,
    binary: str | None = None,
    retry_failed: bool = False,
    backend: backends.Backend | str | None = None,
    stop: engine.Stop | None = None,
    log: lock.Session | None = None,
    spec: JobSpec | None = None,
) -> dict:
    """Run one RCM simulation unless its job directory already holds a result.

    ``backend``: a :class:`rkbcal.run.backends.Backend`, "local" or "slurm" (None: local).
    ``ranks`` None: the case's run.mpi_ranks; ``timeout`` None: its run.timeout. ``stop``: the run
    context's :class:`engine.Stop`; ``log``: its open :class:`lock.Session` (a line per run), if any.
    ``spec``: this job's :func:`job_spec` when the caller has it already (the deck is rendered once).
    A finished run whose driver died before recording it (a scratch dir holding engine.json)
    is analysed and kept, not rerun. Raises engine.Interrupted if the driver is stopping."""
    from . import backends

    be = backends.resolve(backend)

    def record(out: dict) -> None:
        out.update(as_measured(out, case.lab.measurand))  # the stage, its log and runs.csv see the case's angle
        if log is not None:
            log.record(out)

    if spec is None or spec.params["seed"] != int(seed):
        spec = job_spec(case, point, seed, ranks)
    final = job_dir(workdir, spec.job_id)
    cached, unreadable = _read_result(final)
    rerun_note, remeasured = "", False
    if unreadable:
        # the dump of a finished run is worth far more than its result.json: analyse it again
        cached, why_not = _reanalyse(case, spec, final)
        if cached is None:
            rerun_note = f"job {spec.job_id}: {unreadable} and {why_not}: running it again"
            _warn(log, rerun_note)
    if cached is not None and stale_estimate(cached):
        # measured by an older estimator: every angle of a stage must come from one estimator, and the
        # dump is still there, so measure it again (a fraction of a second) instead of mixing
        fresh, _ = _reanalyse(case, spec, final, previous=cached)
        if fresh is not None:
            cached, remeasured = fresh, True
    if cached is not None and _retry_reason(cached, retry_failed, timeout, binary, be.find_engine) is None:
        out = {**cached, "cached": True}
        hint = _cached_message(cached)
        if hint != str(cached.get("message") or ""):
            out["cached_note"] = hint  # not in `message`: a resumed stage writes the same runs.csv
        if unreadable or remeasured:
            out["reanalysed"] = True
        record(out)
        return out
    adopted = _adopt(case, spec, final)
    if adopted is not None and _retry_reason(adopted, retry_failed, timeout, binary, be.find_engine) is None:
        record(adopted)
        return adopted
    exe = be.find_engine(binary)  # a missing engine is bad input, not a failed run
    run_timeout = limits.check_float(
        timeout or case.run.timeout,
        limits.MIN_TIMEOUT,
        limits.MAX_TIMEOUT,
        field="--timeout",
        what="a wall-clock limit",
        unit=" s",
    )
    be.prepare(ranks=spec.params["mpi_ranks"], timeout=run_timeout)

    # run in a private scratch dir and rename it into place: a job dir that exists
    # with a result.json is always complete
    scratch = scratch_dir(final.parent, spec.job_id)
    if scratch.exists():
        shutil.rmtree(scratch)
    try:
        (scratch / "post").mkdir(parents=True)
        for name, text in spec.files.items():
            (scratch / name).write_text(text)
        atomic_write_json(scratch / PARAMS_NAME, spec.params)
        started = time.time()
        _prefetch_analysis()
        er = be.run(scratch, spec.deck_name, ranks=spec.params["mpi_ranks"], timeout=run_timeout, binary=exe, stop=stop)
        # the limit and the engine go into the record: a timeout or failure is final only for them
        run_info = {
            **er.to_dict(),
            "started_at": started,
            "backend": be.name,
            "run_timeout": run_timeout,
            **_engine_identity(exe),
        }
        atomic_write_json(scratch / ENGINE_RECORD, run_info)
    except BaseException:  # stopped or refused before the engine finished: nothing worth keeping
        if not (scratch / ENGINE_RECORD).is_file():
            shutil.rmtree(scratch, ignore_errors=True)
        raise
    result = _record(scratch, final, case, spec, er, run_info, note=rerun_note)
    out = {**result, "cached": False}
    record(out)
    return out


def _prefetch_analysis() -> None:
    """Import the experiments' estimators (numpy, scipy, pandas: ~0.5 s) while the engine runs, not after."""
    import sys
    import threading

    if "rkbcal.experiments.rcm" in sys.modules:
        return

    def load():
        try:
            experiments.get(experiments.DEFAULT_KIND)
        except Exception:  # noqa: BLE001 -- analyse() imports it again and reports any error there
            pass

    threading.Thread(target=load, name="rkbcal-prefetch", daemon=True).start()


def _record(
    scratch: Path, final: Path, case: Case, spec: JobSpec, er: engine.EngineRun, run_info: dict, *, note: str = ""
) -> dict:
    """Analyse a finished scratch dir, write its result.json and rename it into place.

    ``run_info``: the data of its engine.json (started_at, backend, run_timeout, engine_binary)."""
    result = _result_record(scratch, case, spec, er, run_info, time.time())
    if note:
        result["note"] = note
    atomic_write_json(scratch / RESULT_NAME, result)
    _swap_into_place(scratch, final, spec.job_id)
    return result


def _result_record(
    path: Path, case: Case, spec: JobSpec, er: engine.EngineRun, run_info: dict, finished: float
) -> dict:
    """result.json data of a finished run: analyse() plus what identifies the job and the run."""
    result = analyse(path, case, er)
    exp = experiments.of(case)
    result.update(
        {
            "job_id": spec.job_id,
            "experiment": spec.params["experiment"],
            "seed": int(spec.params["seed"]),
            "mpi_ranks": spec.params["mpi_ranks"],
            "point": spec.params["point"],
            "started_at": float(run_info.get("started_at") or finished),
            "finished_at": finished,
            "host": er.host or socket.gethostname(),
            "argv": list(er.argv),
            "backend": str(run_info.get("backend") or "local"),
            "backend_job_id": er.backend_job_id,
            "run_timeout": run_info.get("run_timeout"),
            "engine_binary": run_info.get("engine_binary"),
            "engine_stamp": run_info.get("engine_stamp"),
            # the first response's (the records' field since before there were several), then every one's
            "estimator_version": exp.first_response.estimator_version,
            "estimator_versions": exp.estimator_versions(),
        }
    )
    return result


def _swap_into_place(scratch: Path, final: Path, job_id: str) -> None:
    """Rename `scratch` to `final`, replacing an older job dir there (a retried run, or an earlier
    half-written or unreadable directory), so that whatever fails `final` is the old job or the new
    one, whole (:func:`rkbcal.util.swap_dir`). An OSError is an InputError naming what is where; the
    new run stays in `scratch`, where _adopt finds it on the next retry."""
    aside = final.parent / ASIDE.format(job_id=job_id, pid=os.getpid())
    try:
        swap_dir(scratch, final, aside)
    except OSError as exc:
        old = f"the previous job dir is at {aside}" if aside.exists() else "the previous job dir (if any) is kept"
        raise InputError(
            f"job {job_id}: cannot move the new run {scratch.name} into place ({exc.strerror or exc}); "
            f"{old}, the new run is kept in {scratch}; allowed: fix the file system "
            f"(space, permissions) and run again",
            file=str(final),
        ) from None


def _engine_identity(exe: str) -> dict:
    """The engine as far as a failed run depends on it: its real path, and size + mtime standing
    in for its version (an upgrade in place rewrites the file; asking the engine costs a run)."""
    real = os.path.realpath(exe)
    try:
        st = os.stat(real)
        stamp = f"{st.st_size}:{st.st_mtime_ns}"
    except OSError:
        stamp = None
    return {"engine_binary": real, "engine_stamp": stamp}


def _recorded_limit(result: dict) -> float | None:
    """The wall-clock limit, s, a timed-out run had: as recorded, else (records from before it was)
    its wall time, which is at least the limit."""
    for key in ("run_timeout", "wall_time"):
        try:
            v = float(result[key])
        except (KeyError, TypeError, ValueError):
            continue
        if v == v:
            return v
    return None


def _retry_reason(
    result: dict,
    retry_failed: bool,
    timeout: float | None,
    binary: str | None,
    find_engine: Callable[[str | None], str] = engine.find_liggghts,
) -> str | None:
    """Why a finished job must run again, or None if its record stands.

    Only "failed" and "timeout" are ever retried, and only for something that may change the
    outcome: asked to (retry_failed), a longer limit than the one a timeout hit (an explicit
    `timeout`: None -- the case's run.timeout -- asks for nothing), or another engine binary than
    the one it failed under (an ok result keeps its job id whatever the engine)."""
    status = result.get("status")
    if status not in RETRYABLE:
        return None
    if retry_failed:
        return "retry_failed"
    if status == "timeout" and timeout is not None:
        limit = _recorded_limit(result)
        if limit is None or float(timeout) > limit:
            return "a longer timeout"
    if result.get("engine_binary"):
        try:
            now = _engine_identity(find_engine(binary))
        except InputError:
            return None  # no engine to rerun it with: the record is still the best answer
        if result["engine_binary"] != now["engine_binary"] or result.get("engine_stamp") not in (
            None,
            now["engine_stamp"],
        ):
            return "another engine"
    return None


def _cached_message(result: dict) -> str:
    """The message of a cached record; for a failed or timed-out one, that it is cached and how
    to run it again."""
    msg = str(result.get("message") or "")
    status = result.get("status")
    if status == "timeout":
        limit = _recorded_limit(result)
        within = f" at the {limit:g} s limit" if limit is not None else ""
        return f"{msg} (cached record{within}; rerun with a longer --timeout, or --retry-failed)"
    if status == "failed":
        return f"{msg} (cached record; rerun with --retry-failed, or with another engine binary)"
    return msg


def _warn(log, text: str) -> None:
    """A one-line warning: Python's warnings, and the run context's open stage.log if there is one."""
    warnings.warn(text, UserWarning, stacklevel=3)
    if log is not None:
        log.write(f"warning: {text}")


def stale_estimate(cached: dict) -> bool:
    """A record whose responses (or failure to find them) came from another version of an estimator of
    its experiment; records of runs that never produced a dump are not stale."""
    if cached.get("status") in ("failed", "timeout"):
        return False
    exp = experiments.of_record(cached)
    if cached.get("estimator_version") != exp.first_response.estimator_version:
        return True
    recorded = cached.get("estimator_versions")
    return isinstance(recorded, dict) and recorded != exp.estimator_versions()


def _reanalyse(case: Case, spec: JobSpec, final: Path, previous: dict | None = None) -> tuple[dict | None, str]:
    """A job dir whose result.json is unreadable, or measured by another estimator (``previous``),
    but whose run is all there (engine.json, the log, a readable post/final.dump): analyse it again
    and rewrite result.json (atomically).

    Returns (result, "") or (None, why it cannot be analysed again)."""
    rec = final / ENGINE_RECORD
    try:
        run_info = json.loads(rec.read_text())
        if not isinstance(run_info, dict):
            return None, f"{ENGINE_RECORD} holds no engine record"
        if not _same_deck((final / spec.deck_name).read_text(), spec):
            return None, f"its {spec.deck_name} is not this job's deck"
        if not (final / engine.LOG_NAME).is_file():
            return None, f"it has no {engine.LOG_NAME}"
        experiments.of_record(spec.params).check_outputs(final)
        finished = rec.stat().st_mtime  # engine.json is written as the engine ends
    except (OSError, ValueError) as exc:
        return None, f"no usable run to analyse again ({type(exc).__name__}: {str(exc).splitlines()[0][:80]})"
    except InputError as exc:
        return None, f"its dump is not usable ({str(exc).splitlines()[0][:120]})"
    result = _result_record(final, case, spec, engine.EngineRun.from_dict(run_info), run_info, finished)
    result["reanalysed_at"] = time.time()
    old = previous  # the record already read by run_job (None: it was unreadable)
    if old is not None and old.get("estimator_version") != result["estimator_version"]:
        result["previous_estimate"] = {
            k: old.get(k)
            for k in ("estimator_version", "status", "repose_angle", "repose_angle_left", "repose_angle_right")
        }
    atomic_write_json(final / RESULT_NAME, result)
    return result, ""


def _adopt(case: Case, spec: JobSpec, final: Path) -> dict | None:
    """A scratch dir of this job whose engine finished (engine.json) but whose driver died
    before analysing it: analyse it now instead of running again."""
    parent = final.parent
    if not parent.is_dir():
        return None
    for scratch in sorted(parent.glob(f".{spec.job_id}.*.tmp")):
        rec = scratch / ENGINE_RECORD
        try:
            data = json.loads(rec.read_text())
            same = _same_deck((scratch / spec.deck_name).read_text(), spec)
        except (OSError, ValueError):
            continue
        if not same:
            continue
        if not isinstance(data, dict):
            continue
        er = engine.EngineRun.from_dict(data)
        result = _record(scratch, final, case, spec, er, data)
        return {**result, "cached": False, "adopted": True}
    return None


def analyse(path: Path, case: Case, er: engine.EngineRun) -> dict[str, Any]:
    """Turn a finished engine run into result.json data (never raises): the engine's outcome here, the
    responses and the experiment's own statuses by the case's experiment (rkbcal.experiments)."""
    exp = experiments.of(case)
    log_path = path / engine.LOG_NAME
    log_text = log_path.read_text(errors="replace") if log_path.exists() else ""
    info = engine.parse_log(log_text)
    res: dict[str, Any] = {
        "status": "ok",
        "message": "",
        "liggghts_version": info.version,
        "wall_time": round(er.wall_time, 3),
        "cpu_time": er.cpu_time,
        "peak_memory_mb": round(er.peak_memory_mb, 1),
        "peak_memory_total_mb": round(er.peak_memory_total_mb, 1),
        # a run killed at its limit has no exit code of its own (an engine that traps SIGTERM exits 0)
        "returncode": None if er.timed_out else er.returncode,
        "timed_out": bool(er.timed_out),
        "rayleigh_fraction": info.rayleigh_fraction_max,
        "warnings": info.warnings,
        **exp.blank_record(case),
        "log_tail": "",
    }
    stdout = path / engine.STDOUT_NAME
    note = f" ({er.note})" if er.note else ""

    def tail() -> str:
        src = log_path if log_text else stdout if stdout.is_file() and stdout.stat().st_size else path / "slurm.out"
        return engine.tail(src)

    if er.timed_out:
        res.update(status="timeout", message=f"wall-clock timeout after {er.wall_time:.0f} s{note}", log_tail=tail())
        return res
    if er.returncode != 0 or info.errors or (exp.end_marker and exp.end_marker not in info.markers):
        why = info.errors[0] if info.errors else f"exit code {er.returncode}, no {exp.end_marker} marker in the log"
        res.update(status="failed", message=f"LIGGGHTS failed: {why}{note}", log_tail=tail())
        return res
    exp.read_results(path, case, info, res)
    if res["status"] != "ok":
        res["log_tail"] = tail()
    return res
