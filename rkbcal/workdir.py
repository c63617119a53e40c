"""The work directory that chains the stages: W/case.toml, W/jobs/<id>/, W/<stage>/*.csv.

Stages never parse LIGGGHTS output; they get result dicts from jobs.run_job and
read and write CSVs here.
"""

from __future__ import annotations

import math
import shutil
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable, Mapping, Sequence

import pandas as pd

from . import engine, jobs
from .case import Case, load_case
from .errors import InputError
from .util import atomic_write_text

CASE_NAME = "case.toml"
RUN_COLUMNS = ("point", "repeat", "seed", "status", "repose_angle", "repose_angle_left", "repose_angle_right",
               "repose_angle_std", "fit_r2", "bean_count", "beans_lost", "sim_time", "wall_time",
               "peak_memory_mb", "job_id", "message")


def stage_dir(workdir: str | Path, stage: str) -> Path:
    p = Path(workdir) / stage
    p.mkdir(parents=True, exist_ok=True)
    return p


def init_workdir(workdir: str | Path, case_path: str | Path) -> Case:
    """Validate the case and copy it into W (the first stage does this)."""
    case = load_case(case_path)
    w = Path(workdir)
    w.mkdir(parents=True, exist_ok=True)
    target = w / CASE_NAME
    text = Path(case_path).read_text()
    if not target.exists() or target.read_text() != text:
        atomic_write_text(target, text)
    return load_case(target)


def workdir_case(workdir: str | Path, case_path: str | Path | None = None) -> Case:
    """The case of W; a W with no case takes --case CASE (and keeps a copy)."""
    target = Path(workdir) / CASE_NAME
    if target.is_file():
        return load_case(target)
    if case_path is None:
        raise InputError(f"no {CASE_NAME} in the work directory; allowed: run the previous stage first, "
                         f"or pass --case CASE", file=str(workdir), field="case")
    return init_workdir(workdir, case_path)


def require(path: Path, produced_by: str) -> Path:
    if not path.is_file():
        raise InputError(f"missing; allowed: run `rkbcal {produced_by}` first (or pass --results)", file=str(path))
    return path


def read_csv(path: Path, required: Sequence[str] = ()) -> pd.DataFrame:
    try:
        frame = pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise InputError(f"not a readable CSV: {str(exc).splitlines()[0]}", file=str(path)) from None
    for col in required:
        if col not in frame.columns:
            raise InputError(f"missing column; allowed columns include: {', '.join(required)}",
                             file=str(path), field=col)
    return frame


def read_results(path: str | Path, case: Case, symbols: Sequence[str] | None = None) -> pd.DataFrame:
    """External results (EDEM runs, the paper's tables): one column per factor named by
    its name or symbol (natural units), `repose_angle` in degrees, optional seed/point.
    Factors not given are taken at the case default. Returns columns by symbol."""
    path = Path(path)
    if not path.is_file():
        raise InputError("results file not found", file=str(path))
    raw = read_csv(path, required=("repose_angle",))
    out = pd.DataFrame(index=raw.index)
    given = []
    for f in case.factors:
        col = f.symbol if f.symbol in raw.columns else f.name if f.name in raw.columns else None
        if col is None:
            if symbols and f.symbol in symbols:
                raise InputError(f"missing column for factor {f.symbol} ({f.name})", file=str(path), field=f.symbol)
            out[f.symbol] = f.default
            continue
        out[f.symbol] = _numeric_column(raw, col, path)
        given.append(f.symbol)
    out["repose_angle"] = _numeric_column(raw, "repose_angle", path)
    bad = out.index[(out["repose_angle"] <= 0) | (out["repose_angle"] >= 90)]
    if len(bad):
        i = int(bad[0])
        raise InputError(f"row {i + 2}: value {out.loc[i, 'repose_angle']!r} out of range; allowed: (0, 90) deg",
                         file=str(path), field="repose_angle")
    out["seed"] = raw["seed"].astype(int) if "seed" in raw.columns else 0
    if "point" in raw.columns:
        out["point"] = raw["point"].astype(int)
    else:  # group identical factor settings into points
        keys = out[[f.symbol for f in case.factors]].round(12).astype(str).agg("|".join, axis=1)
        out["point"] = pd.factorize(keys)[0] + 1
    out["status"] = jobs.VALID
    out["job_id"] = "external"
    out.attrs["given"] = given
    return out


def _numeric_column(raw: pd.DataFrame, col: str, path: Path) -> pd.Series:
    values = pd.to_numeric(raw[col], errors="coerce")
    bad = values.index[values.isna()]
    if len(bad):
        i = int(bad[0])
        raise InputError(f"row {i + 2}: value {raw.loc[i, col]!r} is not a number", file=str(path), field=col)
    return values.astype(float)


def run_points(case: Case, design: pd.DataFrame, workdir: str | Path, *, repeats: int | None = None,
               jobs_n: int = 1, ranks: int | None = None, timeout: float | None = None,
               progress: Callable[[int, int, dict], None] | None = None) -> pd.DataFrame:
    """Run every design point (natural columns by symbol) `repeats` times, seeds 0..repeats-1,
    at most `jobs_n` at a time. Finished jobs come back from their directories at once, and
    the engine is looked up only if some job has no result yet.

    A setting that occurs several times in the design (centre points) gets fresh seeds for
    each occurrence (repeats..2*repeats-1 for the second, ...), so replicates differ.

    Returns one row per simulation, in design order, whatever order they finished in."""
    repeats = int(repeats or case.run.repeats)
    symbols = [f.symbol for f in case.factors if f.symbol in design.columns]
    tasks = []
    seen: dict[tuple, int] = {}
    for _, row in design.iterrows():
        point = {s: float(row[s]) for s in symbols}
        # a design point repeated in the design (CCD centre runs) is a replicate, not the same
        # simulation: its n-th occurrence takes the seeds after those of the earlier ones
        key = tuple(round(point[s], 12) for s in symbols)
        occurrence = seen.get(key, 0)
        seen[key] = occurrence + 1
        for rep in range(repeats):
            tasks.append((int(row["point"]), rep, occurrence * repeats + rep, point))
    if pending_jobs(case, [(t[3], t[2]) for t in tasks], workdir, ranks=ranks):
        engine.find_liggghts()  # fail fast, before any job directory is made

    def one(task):
        pnum, rep, seed, point = task
        return jobs.run_job(case, point, seed, workdir, ranks=ranks, timeout=timeout)

    results: list[dict | None] = [None] * len(tasks)
    done = 0
    with ThreadPoolExecutor(max_workers=max(1, int(jobs_n))) as pool:
        futures = {pool.submit(one, t): i for i, t in enumerate(tasks)}
        try:
            from concurrent.futures import as_completed

            for fut in as_completed(futures):
                i = futures[fut]
                results[i] = fut.result()
                done += 1
                if progress:
                    progress(done, len(tasks), results[i])
        except BaseException:
            for fut in futures:
                fut.cancel()
            engine.kill_all()
            raise
    rows = []
    for (pnum, rep, seed, point), r in zip(tasks, results):
        row = {"point": pnum, "repeat": rep, "seed": seed}
        row.update({s: point[s] for s in symbols})
        for key in RUN_COLUMNS:
            if key not in row:
                row[key] = r.get(key)
        rows.append(row)
    return pd.DataFrame(rows, columns=["point", "repeat", "seed", *symbols, *RUN_COLUMNS[3:]])


def pending_jobs(case: Case, points_seeds: Sequence[tuple[Mapping[str, float], int]], workdir: str | Path, *,
                 ranks: int | None = None) -> int:
    """How many of (point, seed) have no result.json yet (cached runs need no engine)."""
    n = 0
    for point, seed in points_seeds:
        spec = jobs.job_spec(case, point, seed, ranks)
        if jobs.load_result(jobs.job_dir(workdir, spec.job_id)) is None:
            n += 1
    return n


def valid_runs(runs: pd.DataFrame, where: str) -> pd.DataFrame:
    ok = runs[(runs["status"] == jobs.VALID) & runs["repose_angle"].notna()]
    if ok.empty:
        failed = runs[runs["status"] != jobs.VALID]
        detail = "; ".join(f"{r.job_id}: {r.status} {r.message}" for r in failed.head(3).itertuples())
        raise InputError(f"all {len(runs)} runs failed ({detail})", file=where)
    return ok


def point_means(runs: pd.DataFrame, symbols: Sequence[str]) -> pd.DataFrame:
    """Mean angle per design point over its valid repeats."""
    g = runs.groupby("point", sort=True)
    out = g[list(symbols)].first()
    out["repose_angle"] = g["repose_angle"].mean()
    out["repose_angle_sd"] = g["repose_angle"].std()
    out["n"] = g["repose_angle"].count()
    return out.reset_index()


def relative_error(angle: float, measured: float) -> float:
    return abs(angle - measured) / measured if measured and not math.isnan(measured) else float("nan")


def measured_angle(case: Case) -> float:
    if math.isnan(case.lab.repose_angle_mean):
        raise InputError("missing measured repose angle; allowed: lab.repose_angle_mean or lab.repose_angles",
                         file=case.path, field="lab")
    return case.lab.repose_angle_mean


def remove_stale_tmp(workdir: str | Path) -> None:
    """Scratch dirs of runs killed mid-way (they never hold a result)."""
    root = Path(workdir) / "jobs"
    if root.is_dir():
        for p in root.glob(".*.tmp"):
            shutil.rmtree(p, ignore_errors=True)
