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
from typing import Any

from .. import __version__, limits
from ..case import Case
from ..errors import InputError
from ..util import atomic_write_json, swap_dir
from . import deck, engine, geometry
from .engine import ENGINE_RECORD

DECK_NAME = "in.rcm"
RESULT_NAME = "result.json"
PARAMS_NAME = "params.json"
FINAL_DUMP = "post/final.dump"
# statuses whose result stands; "failed" and "timeout" are kept as records too,
# and rerun only on request (a deterministic crash would only crash again)
VALID = "ok"
LOST_TOLERANCE = 0.01  # fraction of the beans that may leave the box (deleted: thermo lost ignore)
RETRYABLE = ("failed", "timeout")
ASIDE = ".{job_id}.old.{pid}"  # an old job dir renamed aside while its replacement moves in (_swap_into_place)


@dataclass(frozen=True)
class JobSpec:
    job_id: str
    files: dict  # name -> text
    params: dict  # everything the job stands for, as plain JSON data


def job_spec(case: Case, point: Mapping[str, float], seed: int, ranks: int | None = None) -> JobSpec:
    ranks = int(ranks or case.run.mpi_ranks)
    full = case.point(point)
    dp = deck.deck_params(case, full, seed)
    files = {
        DECK_NAME: deck.render_deck(dp),
        deck.CYLINDER_FILE: geometry.cylinder_stl(case),
        deck.CLUMP_FILE: geometry.clump_text(case),
    }
    if case.geometry.floor == "mesh":
        files[deck.FLOOR_FILE] = geometry.floor_stl(case)
    digest = hashlib.sha256()
    for name in sorted(files):
        digest.update(name.encode() + b"\0" + files[name].encode() + b"\0")
    digest.update(f"ranks={ranks}".encode())  # the domain decomposition changes the trajectory
    job_id = digest.hexdigest()[:16]
    params = {
        "job_id": job_id,
        "case": case.name,
        "seed": int(seed),
        "seed_primes": [dp.seed_template, dp.seed_distribution, dp.seed_insert],
        "mpi_ranks": ranks,
        "point": full,
        "symbols": {f.name: f.symbol for f in case.factors},
        "timestep": dp.timestep,
        "rayleigh_time": case.rayleigh_time(full),
        "bean_count": case.process.bean_count,
        "lift_speed": case.process.lift_speed,
        "ke_threshold": case.process.ke_threshold,
        "measurement_moment": case.process.measurement_moment,
        "rolling_model": case.rolling_model,
        "rolling_convention": case.rolling_convention,
        "rolling_lever": case.rolling_lever,
        "rolling_friction_engine": {"pp": dp.rolling_friction_pp, "pw": dp.rolling_friction_pw},
        "rkbcal_version": __version__,
    }
    # the user's meshes: the STL text above is in the hash; the file it came from is on record
    for key in ("cylinder_mesh", "floor_mesh"):
        if getattr(case.geometry, key) is not None:
            params[key] = getattr(case.geometry, key).record()
    return JobSpec(job_id, files, params)


def job_dir(workdir: str | Path, job_id: str) -> Path:
    return Path(workdir) / "jobs" / job_id


def load_result(path: str | Path) -> dict | None:
    """result.json of a job directory, or None if the job has not finished (or it is unreadable)."""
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
    return data, ""


ANGLE_FIELDS = ("repose_angle", "repose_angle_left", "repose_angle_right", "repose_angle_std")


def as_measured(result: dict, measurand: str) -> dict:
    """The record with its angle fields read by ``measurand`` (case.MEASURANDS), as every stage sees it.

    result.json keeps what the estimator read, whatever a case targets: the band fit in ``repose_angle*``
    (its meaning since the first records) and the paper's whole-boundary fit in ``pile.whole*``, with
    each flank's in ``pile.flanks``. So one job serves cases of either measurand, and the records made
    before the measurand was a case field serve the paper's too. The copy also holds both angles by
    name (``repose_angle_band``, ``repose_angle_whole``) and ``measurand``."""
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
    out = {**result, **(whole if measurand == "whole" else band)}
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
    backend=None,
    stop: engine.Stop | None = None,
    log=None,
) -> dict:
    """Run one RCM simulation unless its job directory already holds a result.

    ``backend``: a :class:`rkbcal.run.backends.Backend`, "local" or "slurm" (None: local).
    ``ranks`` None: the case's run.mpi_ranks; ``timeout`` None: its run.timeout. ``stop``: the run
    context's :class:`engine.Stop`; ``log``: its open :class:`lock.Session` (a line per run), if any.
    A finished run whose driver died before recording it (a scratch dir holding engine.json)
    is analysed and kept, not rerun. Raises engine.Interrupted if the driver is stopping."""
    from . import backends

    be = backends.resolve(backend)

    def record(out: dict) -> None:
        out.update(as_measured(out, case.lab.measurand))  # the stage, its log and runs.csv see the case's angle
        if log is not None:
            log.record(out)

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
        er = be.run(scratch, DECK_NAME, ranks=spec.params["mpi_ranks"], timeout=run_timeout, binary=exe, stop=stop)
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
    """Import the pile analysis (numpy, scipy, pandas: ~0.5 s) while the engine runs, not after."""
    import sys
    import threading

    if "rkbcal.pile" in sys.modules:
        return

    def load():
        try:
            from .. import pile  # noqa: F401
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
    result.update(
        {
            "job_id": spec.job_id,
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
            "estimator_version": _estimator_version(),
        }
    )
    return result


def _estimator_version() -> str:
    from .. import pile

    return pile.ESTIMATOR_VERSION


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
    """A record whose angle (or failure to find one) came from another version of the estimator
    (pile.ESTIMATOR_VERSION); records of runs that never produced a dump are not stale."""
    from .. import pile

    if cached.get("status") in ("failed", "timeout"):
        return False
    return cached.get("estimator_version") != pile.ESTIMATOR_VERSION


def _reanalyse(case: Case, spec: JobSpec, final: Path, previous: dict | None = None) -> tuple[dict | None, str]:
    """A job dir whose result.json is unreadable, or measured by another estimator (``previous``),
    but whose run is all there (engine.json, the log, a readable post/final.dump): analyse it again
    and rewrite result.json (atomically).

    Returns (result, "") or (None, why it cannot be analysed again)."""
    from .. import pile

    rec = final / ENGINE_RECORD
    try:
        run_info = json.loads(rec.read_text())
        if not isinstance(run_info, dict):
            return None, f"{ENGINE_RECORD} holds no engine record"
        if (final / DECK_NAME).read_text() != spec.files[DECK_NAME]:
            return None, f"its {DECK_NAME} is not this job's deck"
        if not (final / engine.LOG_NAME).is_file():
            return None, f"it has no {engine.LOG_NAME}"
        pile.read_dump(final / FINAL_DUMP)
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
            same = (scratch / DECK_NAME).read_text() == spec.files[DECK_NAME]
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
    """Turn a finished engine run into result.json data (never raises)."""
    from .. import pile

    log_path = path / engine.LOG_NAME
    log_text = log_path.read_text(errors="replace") if log_path.exists() else ""
    info = engine.parse_log(log_text)
    m = info.markers
    per_bean = len(case.bean.spheres)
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
        "beans_requested": case.process.bean_count,
        "beans_inserted": int(m["inserted_spheres"] // per_bean) if "inserted_spheres" in m else None,
        "bean_count": None,
        "beans_lost": None,
        "sim_time": m.get("sim_time"),
        "lift_start_time": m.get("lift_start_time"),
        "stop_reason": m.get("stop_reason"),
        "ke_final": m.get("ke_total"),
        "cylinder_gap": m.get("cylinder_gap"),
        "rayleigh_fraction": info.rayleigh_fraction_max,
        "warnings": info.warnings,
        "repose_angle": None,
        "repose_angle_left": None,
        "repose_angle_right": None,
        "repose_angle_std": None,
        "repose_angle_radial": None,
        "fit_r2": None,
        "repose_angle_quality": None,  # "good" or "poor: <why>" (pile.quality)
        "pile": None,
        "log_tail": "",
    }
    stdout = path / engine.STDOUT_NAME

    note = f" ({er.note})" if er.note else ""

    def fail(status: str, message: str) -> dict:
        res["status"] = status
        res["message"] = message
        src = log_path if log_text else stdout if stdout.is_file() and stdout.stat().st_size else path / "slurm.out"
        res["log_tail"] = engine.tail(src)
        return res

    if er.timed_out:
        return fail("timeout", f"wall-clock timeout after {er.wall_time:.0f} s{note}")
    if er.returncode != 0 or info.errors or "stop_reason" not in m:
        why = info.errors[0] if info.errors else f"exit code {er.returncode}, no stop marker in the log"
        return fail("failed", f"LIGGGHTS failed: {why}{note}")
    try:
        dump = pile.read_dump(path / FINAL_DUMP)
    except InputError as exc:
        return fail("bad_dump", str(exc))
    atoms = dump.atoms
    beans = int(atoms["mol"].nunique()) if "mol" in atoms else int(len(atoms) // per_bean)
    res["bean_count"] = beans
    if res["beans_inserted"] is not None:
        res["beans_lost"] = res["beans_inserted"] - beans
    try:
        angle = pile.repose_angle(atoms, floor_z=0.0)
        res.update(
            {
                "repose_angle": angle.mean,
                "repose_angle_left": angle.left,
                "repose_angle_right": angle.right,
                "repose_angle_std": angle.std,
                "repose_angle_radial": angle.radial,
                "fit_r2": angle.r2,
                "repose_angle_quality": angle.quality,
                "pile": angle.to_dict(),
            }
        )
    except InputError as exc:
        return fail("bad_dump", f"no repose angle: {exc}")
    if (res["beans_inserted"] or 0) < case.process.bean_count:
        return fail("short_insertion", f"only {res['beans_inserted']} of {case.process.bean_count} beans inserted")
    if (res["beans_lost"] or 0) > LOST_TOLERANCE * case.process.bean_count:
        return fail(
            "lost_beans",
            f"{res['beans_lost']} of {res['beans_inserted']} beans left the simulation box "
            f"(more than {100 * LOST_TOLERANCE:g} %): the pile is incomplete",
        )
    if res["cylinder_gap"] is not None and res["cylinder_gap"] < 0 and case.process.measurement_moment is not None:
        return fail(
            "not_settled",
            f"the cylinder had not cleared the pile at the measurement moment "
            f"{case.process.measurement_moment} s (gap {res['cylinder_gap']:.4f} m)",
        )
    if m.get("stop_reason") == "max_time":
        return fail(
            "not_settled",
            f"kinetic energy {m.get('ke_total')} J not below "
            f"{case.process.ke_threshold} J by max_time {case.process.max_time} s",
        )
    return res
