"""Run records of a work directory, without the dumps: saved into a folder that can be committed,
and restored into a work directory, where every finished job is then skipped.

A record is what a stage needs to go on and what a reader needs to check it: each job's
``params.json`` and ``result.json`` (the parameters, the seed, the measured angle with its flank
table, the engine's outcome and the tail of its log), the stage folders' CSV, JSON and log files,
and ``case.toml``. The dumps are left out (a 500-bean run's are megabytes): a restored job keeps the
angle measured when it ran. Restoring into a work directory therefore resumes a stage that was
stopped (its finished jobs are not run again, and a stage's decisions depend only on its inputs
and their results), and any stage can be re-analysed from the CSVs with ``--results``.

A record measured by another estimator version (``pile.ESTIMATOR_VERSION``) cannot be measured
again without its dump; :func:`restore_records` counts such jobs so that the caller can say so.
"""

from __future__ import annotations

import filecmp
import os
import shutil
from pathlib import Path

from ..errors import InputError
from ..util import swap_dir
from .jobs import PARAMS_NAME, RESULT_NAME, load_result, stale_estimate
from .workdir import CASE_NAME

JOB_FILES = (PARAMS_NAME, RESULT_NAME)
STAGE_SUFFIXES = (".csv", ".json", ".log", ".txt", ".md", ".html")  # text a stage writes; not plots or dumps
MAX_STAGE_FILE = 2_000_000  # bytes: a larger stage file is not a record (the report's HTML is under 2 MB)


def save_records(workdir: str | os.PathLike, dest: str | os.PathLike) -> dict:
    """Copy the records of ``workdir`` into ``dest``, replacing it whole: the new folder is built
    beside it and swapped in, so a failure leaves the old records or the new ones. Returns counts."""
    w, dest = Path(workdir), Path(dest)
    if not (w / "jobs").is_dir() and not (w / CASE_NAME).is_file():
        raise InputError(f"{w}: not an rkbcal work directory (no jobs/ and no {CASE_NAME})", field="workdir")
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.parent / f".{dest.name}.new.{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    counts = {"jobs": 0, "stage_files": 0}
    if (w / CASE_NAME).is_file():
        shutil.copy2(w / CASE_NAME, tmp / CASE_NAME)
    for job in sorted((w / "jobs").glob("*")) if (w / "jobs").is_dir() else ():
        if job.name.startswith(".") or not (job / RESULT_NAME).is_file():
            continue  # scratch dirs, asides and unfinished jobs are not records
        out = tmp / "jobs" / job.name
        out.mkdir(parents=True)
        for name in JOB_FILES:
            if (job / name).is_file():
                shutil.copy2(job / name, out / name)
        counts["jobs"] += 1
    for stage in sorted(p for p in w.iterdir() if p.is_dir() and p.name != "jobs" and not p.name.startswith(".")):
        for f in sorted(stage.rglob("*")):
            if (
                f.is_file()
                and f.suffix in STAGE_SUFFIXES
                and f.stat().st_size <= MAX_STAGE_FILE
                and not any(part.startswith(".") for part in f.relative_to(w).parts)
            ):
                target = tmp / f.relative_to(w)
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(f, target)
                counts["stage_files"] += 1
    swap_dir(tmp, dest, dest.parent / f".{dest.name}.old.{os.getpid()}")
    return counts


def check_source(src: str | os.PathLike) -> Path:
    """A folder of saved records (InputError otherwise): checked before anything is created."""
    src = Path(src)
    if not (src / "jobs").is_dir() and not (src / CASE_NAME).is_file():
        raise InputError(f"{src}: no saved records here (no jobs/ and no {CASE_NAME})", field="records")
    return src


def restore_records(src: str | os.PathLike, workdir: str | os.PathLike) -> dict:
    """Put saved records back into ``workdir``. Nothing there is overwritten: a job or a stage file
    already present is left alone, and a ``case.toml`` that differs from the saved one is refused
    (the jobs would belong to another case). Each job moves in whole (copied beside, then renamed).
    Returns counts, with ``stale``: restored jobs measured by another estimator version."""
    src, w = check_source(src), Path(workdir)
    if (
        (src / CASE_NAME).is_file()
        and (w / CASE_NAME).is_file()
        and not filecmp.cmp(src / CASE_NAME, w / CASE_NAME, shallow=False)
    ):
        raise InputError(
            f"{w / CASE_NAME}: differs from the saved {src / CASE_NAME}; allowed: a work directory "
            "of the same case, or a new one",
            field="workdir",
        )
    (w / "jobs").mkdir(parents=True, exist_ok=True)
    counts = {"jobs": 0, "kept": 0, "stage_files": 0, "stale": 0}
    if (src / CASE_NAME).is_file() and not (w / CASE_NAME).is_file():
        shutil.copy2(src / CASE_NAME, w / CASE_NAME)
    for job in sorted((src / "jobs").glob("*")) if (src / "jobs").is_dir() else ():
        final = w / "jobs" / job.name
        if final.exists():
            counts["kept"] += 1
            continue
        tmp = w / "jobs" / f".{job.name}.restore.{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(job, tmp)
        os.replace(tmp, final)
        counts["jobs"] += 1
        rec = load_result(final)  # either layout of result.json (jobs.flat_view); None: unreadable
        if rec is not None and stale_estimate(rec):
            counts["stale"] += 1
    for f in sorted(src.rglob("*")):
        rel = f.relative_to(src)
        if f.is_file() and rel.parts[0] not in ("jobs", CASE_NAME):
            target = w / rel
            if not target.exists():
                target.parent.mkdir(parents=True, exist_ok=True)
                tmp = target.with_name(f".{target.name}.restore.{os.getpid()}")
                shutil.copy2(f, tmp)
                os.replace(tmp, target)
                counts["stage_files"] += 1
    return counts
