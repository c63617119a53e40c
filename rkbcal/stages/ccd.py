"""Stage 3, central composite design and the quadratic response surface (paper Table 6, Eq. 4).

Region and factors from ``W/ascent/region.csv`` (another response's: ``W/ascent-<NAME>/region.csv`` when its
own ascent made one; low/high = coded -1/+1); the
other factors at the case default.  Rotatable CCD (alpha = (2^k)^(1/4)) with
``center_points`` centre runs; every repeat is one observation of the OLS fit.

Writes ``W/ccd/``: ``design.csv``, ``runs.csv``, ``model.json``
(:meth:`QuadraticModel.to_dict` -- coding, coefficients in coded and natural
units keyed by term, ANOVA, statistics, canonical analysis -- plus the measured
RPA, region, alpha and the held factors), ``anova.csv``, ``coefficients.csv``
and ``surface.png``.

With ``results`` (e.g. Table 6) nothing is simulated; without an ascent region
in W the region is read off the results' factorial runs (the rows where every
varying factor is off its centre).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

import numpy as np
import pandas as pd

from .. import plots
from ..errors import InputError
from ..run.runner import Runner, runner_for
from ..run.workdir import measured_angle, read_csv, read_results, stage_dir, stage_response, valid_runs
from ..stats import designs, rsm
from ..util import atomic_write_csv, atomic_write_json, clean_json, shown
from . import (
    check_varying,
    code_frame,
    external_runs,
    failed_runs,
    parse_factors,
    physical_check,
    poor_angle_note,
    stage_case,
    tidy_natural,
)

STAGE = "ccd"
DEFAULT_CENTER_POINTS = 5
SNAP = 0.02  # coded tolerance to 0, +-1, +-alpha for published (rounded) tables


@dataclass
class CcdOutput:
    case_name: str
    workdir: Path
    symbols: list[str]
    region: pd.DataFrame
    alpha: float
    center_points: int
    measured: float
    design: pd.DataFrame
    runs: pd.DataFrame
    model: rsm.QuadraticModel
    held: dict[str, float]
    n_runs: int
    n_valid: int
    failed: list[dict]
    external: bool
    files: dict[str, Path]
    notes: list[str] = field(default_factory=list)
    measurand: str = "band"  # which angle RPA is (case.MEASURANDS)
    response: str = "repose_angle"
    unit: str = "deg"

    @property
    def statistics(self) -> rsm.FitStatistics:
        return self.model.statistics

    @property
    def canonical(self) -> rsm.Canonical:
        return self.model.canonical


def read_region(path: Path, case) -> list[designs.Factor]:
    frame = read_csv(path, required=("symbol", "low", "high"))
    if frame.empty:
        raise InputError("no factor rows; allowed: one row per factor (symbol, low, high)", file=str(path))
    out = []
    for i, row in frame.iterrows():
        sym = str(row["symbol"])
        try:
            f = case.factor(sym)
        except InputError:
            raise InputError(
                f"row {i + 2}: unknown factor {sym!r}; allowed: A..H", file=str(path), field="symbol"
            ) from None
        try:
            low, high = float(row["low"]), float(row["high"])
        except (TypeError, ValueError):
            raise InputError(
                f"row {i + 2}: low/high {shown(row['low'])}/{shown(row['high'])} are not numbers",
                file=str(path),
                field=sym,
            ) from None
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise InputError(f"row {i + 2}: low {low:g} must be below high {high:g}", file=str(path), field=sym)
        out.append(designs.Factor(f.symbol, f.name, low, high))
    syms = [f.symbol for f in out]
    if len(set(syms)) != len(syms):
        raise InputError(f"duplicate factor rows {syms}", file=str(path), field="symbol")
    return out


def region_from_results(ext: pd.DataFrame, symbols: list[str], case, where: str) -> list[designs.Factor]:
    """Coding of a CCD read off its results: low/high = the factorial levels."""
    values = ext[symbols].to_numpy(dtype=float)
    centre = np.array([np.median(values[:, j]) for j in range(len(symbols))])
    off = np.abs(values - centre) > 1e-12 * np.maximum(1.0, np.abs(centre))
    fact = values[off.all(axis=1)]
    if len(fact) < 2:
        raise InputError(
            "cannot read the CCD region off the results (no factorial runs, i.e. rows with every "
            "factor off its centre); allowed: run `rkbcal ascent` first for W/ascent/region.csv",
            file=where,
        )
    out = []
    for j, s in enumerate(symbols):
        low, high = float(fact[:, j].min()), float(fact[:, j].max())
        if not high > low:
            raise InputError(f"factor {s} has one factorial level; cannot code it", file=where, field=s)
        out.append(designs.Factor(s, case.factor(s).name, low, high))
    return out


def ccd(
    workdir: str | Path,
    case: str | Path | None = None,
    *,
    runner: Runner | None = None,
    results: str | Path | None = None,
    results_convention: str | None = None,
    repeats: int | None = None,
    center_points: int = DEFAULT_CENTER_POINTS,
    factors: str | list[str] | None = None,
    alpha: float | None = None,
    response: str | None = None,
) -> CcdOutput:
    """Run (or read) the rotatable CCD over the ascent's region and fit the quadratic model.

    ``case``: a case file for a W without one (None: W's case); ``runner``: the run context
    (None: :class:`rkbcal.run.runner.Runner` with the library's defaults).

    ``alpha`` is the significance level for marking model terms (default: the case's).
    ``response``: the response fitted (None: the experiment's first, into W/ccd; another into
    W/ccd-<response>: over the region of its own ascent, W/ascent-<response>/region.csv, when there is one,
    else over the first response's, from the same runs).
    """
    w = Path(workdir)
    case, notes = stage_case(w, case)
    resp, folder = stage_response(case, response, STAGE)
    first = folder == STAGE
    measured = measured_angle(case) if first else case.lab.mean(resp.name)  # NaN: no lab reading, no target line
    sig_level = float(case.run.alpha if alpha is None else alpha)
    out_dir = stage_dir(w, folder)
    all_symbols = [f.symbol for f in case.factors]
    region_path = w / "ascent" / "region.csv"
    own_region = w / f"ascent-{resp.name}" / "region.csv"
    if not first and own_region.is_file():
        region_path = own_region
        notes.append(f"region of {resp.name}'s own ascent, {own_region}")
    forced = parse_factors(case, factors)
    runs_path = out_dir / "runs.csv"

    ext = None
    if region_path.is_file():
        fs = read_region(region_path, case)
        if forced is not None and set(forced) != {f.symbol for f in fs}:
            raise InputError(
                f"--factors {','.join(forced)} differ from the region's {','.join(f.symbol for f in fs)}",
                file=str(region_path),
                field="--factors",
            )
    elif results is not None:
        ext = read_results(results, case, symbols=forced, convention=results_convention, response=resp.name)
        symbols = forced or [s for s in ext.attrs.get("given", []) if ext[s].nunique() > 1]
        if not symbols:
            raise InputError("no factor varies in the results", file=str(results))
        fs = region_from_results(ext, symbols, case, str(results))
        notes.append(
            "region read off the results' factorial runs: " + ", ".join(f"{f.symbol} {f.low:g}..{f.high:g}" for f in fs)
        )
    else:
        raise InputError("missing; allowed: run `rkbcal ascent` first (or pass --results)", file=str(region_path))
    symbols = [f.symbol for f in fs]
    k = len(fs)
    if k < 2:
        raise InputError(
            f"a central composite design needs at least 2 factors; the region has {k} ({symbols}); "
            f"allowed: force more with `rkbcal ascent --factors`",
            file=str(region_path),
        )
    if center_points < 1:
        raise InputError(
            f"value {center_points} is out of range; allowed: >= 1 centre point (pure error)", field="--center-points"
        )
    a = designs.rotatable_alpha(k)
    held = {s: cast(float, case.factor(s).default) for s in all_symbols if s not in symbols}  # case factors: set

    if results is None:
        design = designs.central_composite(fs, center_points=center_points, alpha="rotatable")
        for s in all_symbols:
            if s not in design.columns:
                design[s] = held[s]
        design = tidy_natural(
            design[["point", "kind", *all_symbols, *[designs.coded_column(s) for s in symbols]]], all_symbols
        )
        physical_check(case, design, symbols, str(region_path))
        runs = runner_for(w, runner).run_points(case, design, stage=STAGE, repeats=repeats)
        notes.extend(filter(None, [poor_angle_note(runs)]))
        atomic_write_csv(runs_path, runs)
        coded = design[["point", *[designs.coded_column(s) for s in symbols]]]
        analysed = valid_runs(runs, str(runs_path), resp.name).merge(coded, on="point", how="left")
        external = False
    else:
        if ext is None:
            ext = read_results(results, case, symbols=symbols, convention=results_convention, response=resp.name)
        runs = external_runs(ext, all_symbols, resp.name)
        runs, snapped = code_frame(runs, fs, levels=(0.0, -1.0, 1.0, -a, a), tol=SNAP)
        if snapped:
            notes.append(
                f"{snapped} coded value(s) within {SNAP} of 0, +-1 or +-{a:.4g} set to it "
                f"(rounded natural values in {results})"
            )
        coded_cols = [designs.coded_column(s) for s in symbols]
        design = runs.drop_duplicates("point").sort_values("point")[["point", *all_symbols, *coded_cols]]
        design = design.reset_index(drop=True)
        design.insert(1, "kind", [_kind(r, a) for r in design[coded_cols].to_numpy()])
        external_rows = runs.drop(columns=coded_cols)  # written with the analysis: a refused file leaves W as it was
        analysed = valid_runs(runs, str(results), resp.name)
        check_varying(analysed, results, resp.name)
        external = True

    try:
        model = rsm.fit_quadratic(analysed, fs, response=resp.name)
    except InputError as exc:
        raise InputError(
            f"too few valid runs to fit ({len(analysed)} of {len(runs)}): {exc}", file=str(results or runs_path)
        ) from None
    failed = failed_runs(runs, resp.name)
    if not math.isfinite(model.statistics.lack_of_fit_p):
        notes.append("lack of fit not testable (needs replicated points and spare degrees of freedom)")

    files = {
        "design": out_dir / "design.csv",
        "runs": runs_path,
        "model": out_dir / "model.json",
        "anova": out_dir / "anova.csv",
        "coefficients": out_dir / "coefficients.csv",
        "surface": out_dir / "surface.png",
    }
    if external:
        atomic_write_csv(runs_path, external_rows)
    atomic_write_csv(files["design"], design)
    anova = model.anova.reset_index()
    anova["significant"] = anova["p"] < sig_level
    atomic_write_csv(files["anova"], anova)
    cc, cn = model.coef_coded, model.coef_natural
    coef = pd.DataFrame(
        {
            "term": list(model.terms),
            "coded": cc["estimate"].to_numpy(),
            "coded_se": cc["se"].to_numpy(),
            "coded_p": cc["p"].to_numpy(),
            "natural": cn["estimate"].to_numpy(),
            "natural_se": cn["se"].to_numpy(),
        }
    )
    atomic_write_csv(files["coefficients"], coef)
    data = model.to_dict()
    data.update(
        clean_json(
            {
                "stage": STAGE,
                "case": case.name,
                "response": resp.name,
                "unit": resp.unit,
                f"measured_{resp.name}": measured,
                "alpha": a,
                "rotatable": True,
                "center_points": int((design["kind"] == "center").sum()),
                "held": held,
                "region": [
                    {
                        "symbol": f.symbol,
                        "name": f.name,
                        "low": f.low,
                        "high": f.high,
                        "centre": f.centre,
                        "half_range": f.half_range,
                    }
                    for f in fs
                ],
                "significance_level": sig_level,
                "n_runs": len(runs),
                "n_valid": len(analysed),
                "failed": failed,
                "external_results": str(results) if results is not None else None,
            }
        )
    )
    atomic_write_json(files["model"], data)
    target = measured if math.isfinite(measured) else None
    plots.surface_contour(model, target, files["surface"], points=design[[*symbols]])
    return CcdOutput(
        response=resp.name,
        unit=resp.unit,
        case_name=case.name,
        measurand=case.lab.measurand,
        workdir=w,
        symbols=symbols,
        region=pd.DataFrame(data["region"]),
        alpha=a,
        center_points=int((design["kind"] == "center").sum()),
        measured=measured,
        design=design,
        runs=runs,
        model=model,
        held=held,
        n_runs=len(runs),
        n_valid=len(analysed),
        failed=failed,
        external=external,
        files=files,
        notes=notes,
    )


def _kind(coded_row, a: float) -> str:
    x = np.abs(np.asarray(coded_row, dtype=float))
    if np.all(x < 1e-9):
        return "center"
    if np.all(np.abs(x - 1) < 1e-9):
        return "factorial"
    if np.sum(x > 1e-9) == 1:
        return "axial"
    return "other"
