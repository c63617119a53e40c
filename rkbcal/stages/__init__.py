"""The DOE stages of the calibration (paper section 2.3 / 3.3): screen -> ascent -> ccd.

Each stage is a function taking plain data (paths, numbers) and returning a
dataclass; it writes its CSVs under ``W/<stage>/`` atomically and never prints.
Simulations go through :meth:`rkbcal.run.runner.Runner.run_points` (job directories are
content-hashed, so a stage run twice on the same W only re-analyses).

Helpers shared by the stages live here.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from ..case import Case
from ..errors import InputError
from ..run.workdir import CASE_NAME, ROLLING_COLUMN, RUN_COLUMNS, init_workdir, read_ok, workdir_case
from ..stats.designs import Factor, coded_column

__all__ = [
    "stage_case",
    "parse_factors",
    "code_frame",
    "external_runs",
    "tidy_natural",
    "failed_runs",
    "physical_check",
    "check_varying",
    "poor_angle_note",
]


def stage_case(
    workdir: str | Path, case_path: str | Path | None = None, *, first: bool = False
) -> tuple[Case, list[str]]:
    """The case a stage works on, and notes for the user.

    The first stage (``first=True``) copies ``case_path`` into W (replacing a
    different one, with a note); later stages read W's copy and take
    ``case_path`` only when W has none.  A later stage given a case that
    differs from W's is refused: its results would not belong to W.
    """
    notes: list[str] = []
    target = Path(workdir) / CASE_NAME
    if first and case_path is not None:
        if target.is_file() and Path(case_path).is_file() and target.read_text() != Path(case_path).read_text():
            notes.append(f"{target} replaced by {case_path}; outputs of later stages in W predate it")
        return init_workdir(workdir, case_path), notes
    if (
        case_path is not None
        and target.is_file()
        and Path(case_path).is_file()
        and target.read_text() != Path(case_path).read_text()
    ):
        raise InputError(
            f"the work directory already holds a different {CASE_NAME}; allowed: the same case, or a fresh --workdir",
            file=str(case_path),
            field="case",
        )
    return workdir_case(workdir, case_path), notes


def parse_factors(case: Case, spec: str | Sequence[str] | None) -> list[str] | None:
    """``"C,D"`` or ``["static_friction_pp", "D"]`` -> symbols in case order (None if spec is None)."""
    if spec is None:
        return None
    items = [s.strip() for s in spec.split(",")] if isinstance(spec, str) else [str(s).strip() for s in spec]
    items = [s for s in items if s]
    if not items:
        raise InputError("empty factor list; allowed: symbols or names, e.g. C,D", field="--factors")
    wanted = set()
    for s in items:
        try:
            sym = case.factor(s).symbol
        except InputError:
            allowed = ", ".join(f"{f.symbol} ({f.name})" for f in case.factors)
            raise InputError(f"unknown factor {s!r}; allowed: {allowed}", field="--factors") from None
        if sym in wanted:
            raise InputError(f"factor {sym} is given twice ({s!r}); allowed: each factor once", field="--factors")
        wanted.add(sym)
    return [f.symbol for f in case.factors if f.symbol in wanted]


def code_frame(
    frame: pd.DataFrame, factors: Sequence[Factor], levels: Iterable[float] = (), tol: float = 0.0
) -> tuple[pd.DataFrame, int]:
    """Add ``<S>_coded`` columns coded with ``factors``; values within ``tol`` of a design
    level are set to it (published tables round natural values). Returns (frame, n snapped)."""
    out = frame.copy()
    levels = list(levels)
    snapped = 0
    for f in factors:
        coded = f.to_coded(out[f.symbol].to_numpy(dtype=float))
        if tol > 0:
            for level in levels:
                near = (np.abs(coded - level) <= tol) & (np.abs(coded - level) > 1e-9)
                snapped += int(near.sum())
                coded = np.where(np.abs(coded - level) <= tol, level, coded)
        out[coded_column(f.symbol)] = np.round(coded, 12) + 0.0  # no 0.9999999999999998 in the CSVs
    return out, snapped


def external_runs(ext: pd.DataFrame, symbols: Sequence[str], response: str = "repose_angle") -> pd.DataFrame:
    """Frame from workdir.read_results -> runs.csv layout (one row per observation), with ``response``."""
    out = pd.DataFrame({"point": ext["point"].astype(int)})
    out["repeat"] = out.groupby("point").cumcount()
    out["seed"] = ext["seed"].astype(int)
    for s in symbols:
        out[s] = ext[s].astype(float)
    for col in dict.fromkeys((*RUN_COLUMNS[3:], response)):
        out[col] = ext[col] if col in ext.columns else None
    out["message"] = ""
    if ROLLING_COLUMN in ext.columns:  # so that the runs.csv can be fed back as --results
        out[ROLLING_COLUMN] = ext[ROLLING_COLUMN]
    return out.sort_values(["point", "repeat"], kind="stable").reset_index(drop=True)


def tidy_natural(design: pd.DataFrame, symbols: Sequence[str], digits: int = 12) -> pd.DataFrame:
    """Round natural columns to ``digits`` significant digits: (0.2 + 0.4) / 2 is 0.3, not
    0.30000000000000004, so the same setting reached by two stages (the PB centre, the ascent
    start) renders the same deck and is one job."""
    out = design.copy()
    for s in symbols:
        out[s] = [float(f"{float(v):.{digits}g}") for v in out[s]]
    return out


def failed_runs(runs: pd.DataFrame, response: str = "repose_angle") -> list[dict]:
    """The runs that did not finish ok or did not read ``response``."""
    bad = runs[~read_ok(runs, response)]
    return [
        {
            "point": int(r.point),
            "seed": int(r.seed),
            "status": str(r.status),
            "job_id": str(r.job_id),
            "message": str(r.message or ""),
        }
        for r in bad.itertuples()
    ]


def physical_check(case: Case, design: pd.DataFrame, symbols: Sequence[str], where: str) -> None:
    """Refuse a design with a point outside the physical range (negative friction, ...)."""
    for row in design.itertuples(index=False):
        values = {s: float(getattr(row, s)) for s in symbols}
        try:
            case.point(values)
        except InputError as exc:
            shown = ", ".join(f"{s}={v:.6g}" for s, v in values.items())
            raise InputError(
                f"design point {int(row.point)} ({shown}) is not physical: {exc}; "
                f"allowed: a region inside the physical ranges",
                file=where,
            ) from None


def check_varying(runs: pd.DataFrame, where, response: str = "repose_angle") -> None:
    """Refuse external results whose response values are all the same: nothing to fit (the ANOVA
    would be rounding noise)."""
    from ..stats.rsm import ConstantResponse
    from ..stats.rsm import check_varying as varying

    try:
        varying(runs, response)
    except ConstantResponse as exc:
        raise InputError(f"{len(runs)} valid runs: {exc}", file=str(where)) from None


def poor_angle_note(runs: pd.DataFrame) -> str | None:
    """One line naming the runs whose repose angle is of poor quality (pile.quality: too few
    envelope points per flank, a low R² or a wide spread of the flank angles), or None."""
    if "repose_angle_quality" not in runs.columns:
        return None
    q = runs["repose_angle_quality"].astype("string").fillna("")
    poor = runs[q.str.startswith("poor")]
    if poor.empty:
        return None
    names = [
        f"point {int(r.point)} seed {int(r.seed)} (job {r.job_id}: {r.repose_angle_quality[6:]})"
        for r in poor.head(3).itertuples()
    ]
    more = f" and {len(poor) - 3} more" if len(poor) > 3 else ""
    return f"{len(poor)} of {len(runs)} runs have a poor-quality repose angle: {'; '.join(names)}{more}"


def point_ok(case: Case, values: Mapping[str, float]) -> bool:
    try:
        case.point(values)
    except InputError:
        return False
    return True
