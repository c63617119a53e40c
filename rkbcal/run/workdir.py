"""The work directory that chains the stages: W/case.toml, W/jobs/<id>/, W/<stage>/*.csv.

Stages never parse LIGGGHTS output; they get result dicts from jobs.run_job and
read and write CSVs here.
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pandas costs 0.3 s to import; `rkbcal run` never needs it
    import pandas as pd

    from ..experiments import Response

from ..case import Case, load_case
from ..errors import InputError
from ..limits import check_int, check_seed
from ..util import atomic_write_bytes, atomic_write_text, check_columns_once, csv_header, ensure_dir, shown
from . import engine, jobs, lock

CASE_NAME = "case.toml"
RUN_COLUMNS = (
    "point",
    "repeat",
    "seed",
    "status",
    "repose_angle",
    "repose_angle_left",
    "repose_angle_right",
    "repose_angle_std",
    "fit_r2",
    "repose_angle_quality",
    "measurand",  # which reading repose_angle* is (case.MEASURANDS); both follow by name
    "repose_angle_band",
    "repose_angle_whole",
    "bean_count",
    "beans_lost",
    "sim_time",
    "wall_time",
    "peak_memory_mb",
    "job_id",
    "message",
)


def run_columns(case: Case) -> tuple[str, ...]:
    """RUN_COLUMNS with a column per response of the case's experiment (and its quality), after the angle's."""
    from .. import experiments

    extra = []
    for r in experiments.of(case).responses:
        extra += [c for c in (r.name, f"{r.name}_quality") if c not in RUN_COLUMNS]
    at = RUN_COLUMNS.index("bean_count")
    return (*RUN_COLUMNS[:at], *extra, *RUN_COLUMNS[at:])


def stage_dir(workdir: str | Path, stage: str) -> Path:
    lock.prepare_workdir(workdir)
    return ensure_dir(
        Path(workdir) / stage,
        field="workdir",
        hint=f"a work directory whose {stage} is a folder (remove the file), or another --workdir",
    )


def init_workdir(workdir: str | Path, case_path: str | Path) -> Case:
    """Validate the case and copy it into W (the first stage does this), with the user's meshes it
    names by a relative path (geometry.cylinder_mesh / floor_mesh): W's case.toml finds them beside it."""
    case = load_case(case_path)  # bad input stops here, before W exists
    w = lock.prepare_workdir(workdir)
    target = w / CASE_NAME
    for mesh in (case.geometry.cylinder_mesh, case.geometry.floor_mesh):
        if mesh is not None and not Path(mesh.given).is_absolute():
            data = Path(mesh.path).read_bytes()
            dest = w / mesh.given
            if not dest.is_file() or dest.read_bytes() != data:
                atomic_write_bytes(dest, data)
    text = Path(case_path).read_text()
    if not target.exists() or target.read_text() != text:
        atomic_write_text(target, text)
    return load_case(target)


def workdir_case(workdir: str | Path, case_path: str | Path | None = None) -> Case:
    """The case of W; a W with no case takes the command's CASE (and keeps a copy)."""
    target = Path(lock.check_workdir(workdir)) / CASE_NAME
    if target.is_file():
        return load_case(target)
    if case_path is None:
        raise InputError(
            f"no {CASE_NAME} in the work directory; allowed: run the previous stage first, or pass the case as CASE",
            file=str(workdir),
            field="case",
        )
    return init_workdir(workdir, case_path)


def require(path: Path, produced_by: str, *, results_option: bool = False) -> Path:
    """``path``, which stage ``produced_by`` writes; InputError saying how to get it. Only a
    caller whose command has ``--results`` (``results_option``) suggests it."""
    if not path.is_file():
        other = " (or pass --results)" if results_option else ""
        what = "is not a file" if path.exists() else "missing"
        raise InputError(f"{what}; allowed: run `rkbcal {produced_by}` first{other}", file=str(path))
    return path


def read_csv(path: Path, required: Sequence[str] = ()) -> pd.DataFrame:
    import warnings

    import pandas as pd

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", pd.errors.ParserWarning)
            # index_col=False: a row with more fields than the header is an error, not an index
            frame = pd.read_csv(path, index_col=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, ValueError, OSError) as exc:  # UnicodeDecodeError too
        why = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise InputError(f"not a readable CSV: {why}", file=str(path)) from None
    if any(issubclass(w.category, pd.errors.ParserWarning) for w in caught):
        raise InputError(
            f"rows have more fields than the header's {len(frame.columns)} columns; allowed: one "
            f"field per header column",
            file=str(path),
        )
    for col in required:
        if col not in frame.columns:
            raise InputError(
                f"missing column; allowed columns include: {', '.join(required)}", file=str(path), field=col
            )
    return frame


ROLLING_COLUMN = "rolling_convention"
ROLLING_FACTORS = ("D", "G")  # the coefficients whose meaning depends on the convention


# columns a --results file may carry besides the factors (by symbol or name) and their
# <S>_coded columns: what the paper's tables (tests/data/paper, tests/data/stages) and the
# stages' own runs.csv hold; anything else is refused, since a misspelt factor would
# otherwise be silently taken at the case default
RESULT_EXTRA_COLUMNS = tuple(
    dict.fromkeys(
        (
            "repose_angle",
            "seed",
            "point",
            "repeat",
            "attempt",
            "rolling_convention",
            "relative_error_percent",
            *RUN_COLUMNS,
        )
    )
)
MAX_POINT = 10**9
# the numeric columns of the above that rkbcal does not use (the stages' own runs.csv carries them, the
# paper's tables carry relative_error_percent; <S>_coded columns are recomputed from the natural values):
# each cell is empty or a finite number, so that a damaged file is not taken for a good one
UNUSED_NUMBERS = (
    "repeat",
    "attempt",
    "relative_error_percent",
    "repose_angle_left",
    "repose_angle_right",
    "repose_angle_std",
    "repose_angle_band",
    "repose_angle_whole",
    "fit_r2",
    "bean_count",
    "beans_lost",
    "sim_time",
    "wall_time",
    "peak_memory_mb",
)


def result_columns(case: Case) -> list[str]:
    """Every column a --results file may have, in the order the message lists them: the factors, the
    responses of the case's experiment, the stages' own columns."""
    from .. import experiments
    from ..stats.designs import coded_column

    out = [f.symbol for f in case.factors] + [f.name for f in case.factors]
    out += [coded_column(f.symbol) for f in case.factors]
    out += [r.name for r in experiments.of(case).responses if r.name not in out]
    return out + [c for c in (*RESULT_EXTRA_COLUMNS, *run_columns(case)) if c not in out]


def read_results(
    path: str | Path,
    case: Case,
    symbols: Sequence[str] | None = None,
    convention: str | None = None,
    response: str = "repose_angle",
    also: Sequence[str] = (),
) -> pd.DataFrame:
    """External results (EDEM runs, the paper's tables): one column per factor named by
    its name or symbol (natural units), the ``response`` (`repose_angle` in degrees, or another of the
    case's experiment's responses by name), optional seed/point. Every response column is checked against
    the interval its experiment allows (``Response.allowed``).
    Factors not given are taken at the case default. Returns columns by symbol.

    Every cell is checked before anything is analysed: factor values against the case's
    physical ranges (``case.factor_value_problem``: B in Pa, so the paper's MPa is refused),
    seed and point whole numbers, no unknown column (see :func:`result_columns`).

    A file that gives rolling friction (D or G) must say what those numbers mean, by a
    `rolling_convention` column or by `convention` (--results-convention): "edem" or
    "liggghts" (rkbcal.rolling). It must be the case's, so that no fit mixes the two."""
    import pandas as pd

    from .. import experiments
    from ..case import factor_value_problem

    path = Path(path)
    if not path.is_file():
        raise InputError(
            "is a directory, not a results file" if path.is_dir() else "results file not found", file=str(path)
        )
    raw = read_csv(path, required=(response,))
    check_columns_once(csv_header(path) or [str(c) for c in raw.columns], str(path))
    allowed = result_columns(case)
    unknown = [str(c) for c in raw.columns if str(c) not in allowed]
    if unknown:
        raise InputError(
            f"unknown column {unknown[0]!r}; allowed: {', '.join(allowed)}", file=str(path), field=unknown[0]
        )
    if raw.empty:
        raise InputError("no data rows below the header; allowed: one row per run", file=str(path))
    _check_convention(raw, path, case, convention)
    _check_measurand(raw, path, case)
    for col in raw.columns:
        if str(col) in UNUSED_NUMBERS or str(col).endswith("_coded"):
            _number_or_empty_column(raw, col, path)
    out = pd.DataFrame(index=raw.index)
    given = []
    for f in case.factors:
        if f.symbol in raw.columns and f.name in raw.columns:
            raise InputError(
                f"factor {f.symbol} is given twice, as {f.symbol} and as {f.name}; allowed: one column",
                file=str(path),
                field=f.name,
            )
        col = f.symbol if f.symbol in raw.columns else f.name if f.name in raw.columns else None
        if col is None:
            if symbols and f.symbol in symbols:
                raise InputError(f"missing column for factor {f.symbol} ({f.name})", file=str(path), field=f.symbol)
            out[f.symbol] = f.default
            continue
        values = _numeric_column(raw, col, path)
        for i, v in values.items():
            problem = factor_value_problem(f.kind, v)
            if problem:
                raise InputError(f"row {int(i) + 2}: {problem}", file=str(path), field=col)
        out[f.symbol] = values
        given.append(f.symbol)
    for col in dict.fromkeys(("repose_angle", response, *also)):  # ``also``: other responses, kept when given
        if col in raw.columns:
            out[col] = _numeric_column(raw, col, path)
    # every response column given, in the open interval its experiment allows (Response.allowed): those
    # read above in every row; one not analysed where it holds a number (it may be empty, as a stage's
    # runs.csv is for a run without that reading, but not damaged)
    ranges = {r.name: (r.allowed, r.unit) for r in experiments.of(case).responses}
    ranges.setdefault("repose_angle", ((0.0, 90.0), "deg"))  # the angle column is always read
    for col, ((lo, hi), unit) in ranges.items():
        if col in out.columns:
            values = out[col]
        elif col in raw.columns:
            _number_or_empty_column(raw, col, path)
            values = pd.to_numeric(raw[col], errors="coerce").astype(float)
        else:
            continue
        bad = values.index[(values <= lo) | (values >= hi)]
        if len(bad):
            i = int(bad[0])
            raise InputError(
                f"row {i + 2}: value {shown(values.loc[i])} out of range; allowed: ({lo:g}, {hi:g}) {unit}",
                file=str(path),
                field=col,
            )
    out["seed"] = _integer_column(raw, "seed", path, 0, None, seed=True) if "seed" in raw.columns else 0
    if "point" in raw.columns:
        out["point"] = _integer_column(raw, "point", path, 0, MAX_POINT)
    else:  # group identical factor settings into points
        keys = out[[f.symbol for f in case.factors]].round(12).astype(str).agg("|".join, axis=1)
        out["point"] = pd.factorize(keys)[0] + 1
    out["status"] = jobs.VALID
    out["job_id"] = "external"
    out[ROLLING_COLUMN] = case.rolling_convention  # what D and G mean now (a file's own was checked to be it)
    out.attrs["given"] = given
    return out


def _check_measurand(raw: pd.DataFrame, path: Path, case: Case) -> None:
    """A file that says which angle it holds (a stage's runs.csv does) must hold the case's: a band-fit
    angle is about 4 deg above the whole-boundary one on the rkb piles. A file that does not say (the
    paper's tables, an EDEM export) is taken as the case's measurand."""
    if "measurand" not in raw.columns:
        return
    values = {str(v).strip() for v in raw["measurand"] if isinstance(v, str) and v.strip()}
    other = sorted(values - {case.lab.measurand})
    if other:
        raise InputError(
            f"value {other[0]!r} is not the case's measurand; allowed: {case.lab.measurand!r} (lab.measurand), "
            f"or analyse these runs with a case of lab.measurand = {other[0]!r}",
            file=str(path),
            field="measurand",
        )


def _check_convention(raw: pd.DataFrame, path: Path, case: Case, stated: str | None) -> str:
    from ..rolling import CONVENTIONS

    allowed = ", ".join(CONVENTIONS)
    if stated is not None and stated not in CONVENTIONS:
        raise InputError(f"value {stated!r} is not allowed; allowed: {allowed}", field="--results-convention")
    in_file = None
    if ROLLING_COLUMN in raw.columns:
        values = [str(v).strip() for v in raw[ROLLING_COLUMN] if isinstance(v, str) and v.strip()]
        if len(values) < len(raw):
            raise InputError(f"empty cells; allowed: {allowed} in every row", file=str(path), field=ROLLING_COLUMN)
        bad = sorted(set(values) - set(CONVENTIONS))
        if bad:
            raise InputError(
                f"value {bad[0]!r} is not allowed; allowed: {allowed}", file=str(path), field=ROLLING_COLUMN
            )
        if len(set(values)) > 1:
            raise InputError(
                f"rows mix the {' and '.join(sorted(set(values)))} rolling-friction conventions; "
                f"allowed: one convention per file",
                file=str(path),
                field=ROLLING_COLUMN,
            )
        in_file = values[0]
    if stated is not None and in_file is not None and stated != in_file:
        raise InputError(
            f"the file says {in_file!r} but --results-convention says {stated!r}", file=str(path), field=ROLLING_COLUMN
        )
    conv = stated or in_file
    rolling_cols = [
        f.symbol
        for f in case.factors
        if f.symbol in ROLLING_FACTORS and (f.symbol in raw.columns or f.name in raw.columns)
    ]
    if conv is None:
        if rolling_cols:
            raise InputError(
                f"the file gives rolling friction ({', '.join(rolling_cols)}) but not what it means; "
                f"allowed: a {ROLLING_COLUMN} column or --results-convention ({allowed})",
                file=str(path),
                field=ROLLING_COLUMN,
            )
        return case.rolling_convention
    if conv != case.rolling_convention and rolling_cols:
        raise InputError(
            f"results in the {conv!r} rolling-friction convention would mix with the case's "
            f"{case.rolling_convention!r}; allowed: a case with contact.rolling_convention = {conv!r}",
            file=str(path),
            field=ROLLING_COLUMN,
        )
    return conv


def _numeric_column(raw: pd.DataFrame, col: str, path: Path) -> pd.Series:
    """A column of finite numbers; InputError naming the first bad cell (row = line of the file)."""
    import numpy as np
    import pandas as pd

    values = pd.to_numeric(raw[col], errors="coerce").astype(float)
    bad = values.index[~np.isfinite(values.to_numpy())]
    if len(bad):
        i = int(bad[0])
        cell = raw.loc[i, col]
        if isinstance(cell, float) and math.isnan(cell) or (isinstance(cell, str) and not cell.strip()):
            what = "empty cell"
        elif math.isinf(values.loc[i]):
            what = f"value {shown(cell)} is not finite"
        else:
            what = f"value {shown(cell)} is not a number"
        raise InputError(f"row {i + 2}: {what}; allowed: a finite number in every row", file=str(path), field=col)
    return values


def _number_or_empty_column(raw: pd.DataFrame, col: str, path: Path) -> None:
    """A column rkbcal does not use: every cell empty or a finite number; InputError naming the first other."""
    import pandas as pd

    values = pd.to_numeric(raw[col], errors="coerce").astype(float)
    for i, cell in raw[col].items():
        if pd.isna(cell) or (isinstance(cell, str) and not cell.strip()):
            continue
        if not math.isfinite(values.loc[i]):
            what = "is not finite" if math.isinf(values.loc[i]) else "is not a number"
            raise InputError(
                f"row {int(i) + 2}: value {shown(cell)} {what}; allowed: a finite number or an empty cell",
                file=str(path),
                field=str(col),
            )


def _integer_column(
    raw: pd.DataFrame, col: str, path: Path, lo: int, hi: int | None, *, seed: bool = False
) -> pd.Series:
    """A column of whole numbers in [lo, hi] (a seed: limits.check_seed); InputError naming the cell."""
    import pandas as pd

    values = pd.to_numeric(raw[col], errors="coerce")
    out = []
    for i, v in values.items():
        cell = raw.loc[i, col]
        where = f"row {int(i) + 2}: "
        if pd.isna(v) or (isinstance(cell, str) and not cell.strip()):
            what = "empty cell" if pd.isna(cell) or not str(cell).strip() else f"value {shown(cell)} is not an integer"
            raise InputError(f"{where}{what}; allowed: a whole number in every row", file=str(path), field=col)
        v = float(v)
        if not v.is_integer():
            raise InputError(
                f"{where}value {shown(cell)} is not an integer; allowed: a whole number", file=str(path), field=col
            )
        try:
            out.append(check_seed(int(v), field=col) if seed else check_int(int(v), lo, hi, field=col))
        except InputError as exc:
            raise InputError(f"{where}{str(exc).split(': ', 1)[1]}", file=str(path), field=col) from None
    return pd.Series(out, index=raw.index, dtype="int64")


def read_ok(runs: pd.DataFrame, response: str = "repose_angle") -> pd.Series:
    """Per run: it finished ok and read ``response`` (a number in its column; no column, no reading)."""
    import pandas as pd

    col = runs[response] if response in runs.columns else pd.Series(math.nan, index=runs.index)
    return (runs["status"] == jobs.VALID) & pd.to_numeric(col, errors="coerce").notna()


def valid_runs(runs: pd.DataFrame, where: str, response: str = "repose_angle") -> pd.DataFrame:
    """The runs that finished ok and read ``response``; InputError naming the failures if none did."""
    ok = runs[read_ok(runs, response)]
    if ok.empty and (runs["status"] == jobs.VALID).any():
        raise InputError(
            f"no run read {response} (runs before its estimator existed have no value); allowed: runs that read "
            f"it, or another --response",
            file=where,
            field="--response",
        )
    if ok.empty:
        failed = runs[runs["status"] != jobs.VALID]
        detail = "; ".join(f"{r.job_id}: {r.status} {r.message}" for r in failed.head(3).itertuples())
        more = f"; {len(failed) - 3} more" if len(failed) > 3 else ""
        log = Path(where).parent / lock.LOG_NAME
        tails = f"; log tails in {log}" if log.is_file() else ""
        raise InputError(f"all {len(runs)} runs failed ({detail}{more}{tails})", file=where)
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


def stage_response(case: Case, response: str | None, stage: str) -> tuple[Response, str]:
    """The response a stage fits (None: the experiment's first) and the stage's folder: ``stage`` for the
    first response, ``<stage>-<response>`` for another, so that each response's analysis of the same runs
    stands beside the other's."""
    from .. import experiments

    resp = experiments.of(case).response(response, file=case.path)
    first = resp.name == experiments.of(case).first_response.name
    return resp, stage if first else f"{stage}-{resp.name}"


def check_target(target: object, field: str = "--target", response: Response | None = None) -> float:
    """A target given on the command line or by a caller: a finite number, not a bool, in the range of
    ``response`` (None: the repose angle, (0, 90) deg): inside its ``allowed`` interval and above 0 (the
    relative error divides by the target)."""
    value = math.nan  # not a number: out of every range
    if not isinstance(target, bool) and isinstance(target, (int, float)) and math.isfinite(target):
        value = float(target)
    if response is None or response.unit == "deg":
        if not 0 < value < 90:
            raise InputError(f"value {target!r} is out of range; allowed: an angle in (0, 90) deg", field=field)
        return value
    lo, hi = max(0.0, response.allowed[0]), response.allowed[1]
    if not lo < value < hi:
        raise InputError(
            f"value {target!r} is out of range; allowed: a {response.name} in ({lo:g}, {hi:g}) {response.unit}",
            field=field,
        )
    return value


def lab_value(case: Case, response: Response, hint: str = "") -> float:
    """The lab's mean of ``response``, a stage's default target; NaN (no lab reading of it) is one line naming
    the [lab] fields to give (``hint``: what else would do, e.g. ``" or --target"``)."""
    value = float(case.lab.mean(response.name))
    if math.isnan(value):
        readings, mean = case.lab.fields(response.name)
        fields = f"{readings} (readings, {response.unit}) or {mean}" if mean else f"a [lab] field for {response.name}"
        raise InputError(
            f"missing measured {response.name.replace('_', ' ')}; allowed: {fields}{hint}",
            file=case.path,
            field=readings,
        )
    return value


def measured_angle(case: Case) -> float:
    if math.isnan(case.lab.repose_angle_mean):
        raise InputError(
            "missing measured repose angle; allowed: lab.repose_angle_mean or lab.repose_angles",
            file=case.path,
            field="lab",
        )
    return case.lab.repose_angle_mean


def clean_workdir(workdir: str | Path) -> dict:
    """What a killed driver left in W (call with W locked; lock.hold calls it for the first holder).

    * scratch dirs ``jobs/.<id>.<host>.<pid>.tmp`` of other processes: their orphan run is killed
      (the ``engine.pid`` record; a SLURM job is cancelled), then the dir is removed -- unless its
      engine finished (``engine.json``): jobs.run_job adopts it instead of running again;
    * old job dirs renamed aside by a swap that was killed half-way (``jobs/.<id>.old.<pid>``):
      put back when no job dir took their place, otherwise deleted;
    * temp files of interrupted atomic writes (``.<name>.*.tmp``) in W and its stage folders.

    Returns counts by what was done."""
    import os
    import socket

    from . import backends

    done = {"killed": 0, "cancelled": 0, "removed": 0, "kept": 0, "temp_files": 0, "restored": 0}
    w = Path(workdir)
    mine = f".{socket.gethostname()}.{os.getpid()}.tmp"
    root = w / "jobs"
    if root.is_dir():
        for p in sorted(root.glob(".*.tmp")):
            if not p.is_dir():
                continue
            if p.name.endswith(mine):
                continue  # a run of this very process
            how = backends.cleanup_scratch(p)
            if how in done:
                done[how] += 1
            if (p / engine.ENGINE_RECORD).is_file():
                done["kept"] += 1
                continue
            shutil.rmtree(p, ignore_errors=True)
            done["removed"] += 1
        for p in sorted(root.glob(".*.old.*")):
            job_id, _, pid = p.name[1:].rpartition(".old.")
            if not (p.is_dir() and job_id and pid.isdigit()) or pid == str(os.getpid()):
                continue
            final = root / job_id
            if final.exists():  # the swap finished its second rename: the aside is the replaced job
                shutil.rmtree(p, ignore_errors=True)
                done["removed"] += 1
            else:  # killed between the two renames: the old job is whole, put it back
                os.replace(p, final)
                done["restored"] += 1
    for folder in [w, *(d for d in w.iterdir() if d.is_dir() and d.name != "jobs")] if w.is_dir() else []:
        for f in folder.glob(".*.tmp"):
            if f.is_file():
                try:
                    f.unlink()
                    done["temp_files"] += 1
                except OSError:
                    pass
    return done
