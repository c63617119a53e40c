"""Stage 2, steepest ascent: walk the significant factors toward the measured RPA (paper Table 5).

Direction: the screening coefficients in coded units (``W/screen/effects.csv``),
signed so that the first-order model moves from its prediction at the start
toward the measured RPA (``direction="auto"``; ``"up"``/``"down"`` force it).
The base factor (largest |coefficient|) moves ``step`` coded units per step,
factor j moves ``step * b_j / |b_base|``.  The path starts at the centre of
the screening region; the other factors stay at the case default.  A path that
would leave the physical range (negative friction, ...) stops there.

The step with the smallest relative error |RPA - RPA_m| / RPA_m is the best;
the previous and next steps bracket the CCD region.  Writes ``W/ascent/``:
``design.csv``, ``runs.csv``, ``path.csv`` (one row per step with its mean RPA and
relative error), ``region.csv`` (one row per factor: symbol, name, low, high,
centre, half_range, natural units) and ``summary.json``.

With ``results`` (e.g. Table 5: C, D, repose_angle) the steps are the file's
points in order and nothing is simulated.

``response``: another response of the experiment (e.g. ``bulk_density``) walks its own first-order model,
``W/screen-<response>/``, toward the lab's mean of it, and writes ``W/ascent-<response>/``; its ``path.csv``
has the response's columns (``<response>``, ``<response>_sd``) where the angle's has ``repose_angle``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError
from ..limits import MAX_ASCENT_STEP, check_float
from ..run.runner import Runner, runner_for
from ..run.workdir import (
    lab_value,
    read_csv,
    read_results,
    relative_error,
    require,
    stage_dir,
    stage_response,
    valid_runs,
)
from ..stats import designs
from ..util import atomic_write_csv, atomic_write_json, clean_json, shown
from . import external_runs, failed_runs, parse_factors, point_ok, poor_angle_note, stage_case, tidy_natural

STAGE = "ascent"
DEFAULT_STEP = 0.5
DEFAULT_STEPS = 8
REGION_COLUMNS = ("symbol", "name", "low", "high", "centre", "half_range")


@dataclass
class AscentOutput:
    case_name: str
    workdir: Path
    symbols: list[str]  # factors moved
    coefficients: dict[str, float]  # screening coefficients (coded) of the moved factors
    sign: int  # +1 ascent, -1 descent (of the first-order model), 0 for external steps
    base: str | None
    step: float | None
    measured: float
    design: pd.DataFrame
    path: pd.DataFrame
    runs: pd.DataFrame
    region: pd.DataFrame
    best_point: int
    best_angle: float
    best_relative_error: float
    n_runs: int
    n_valid: int
    failed: list[dict]
    external: bool
    files: dict[str, Path]
    notes: list[str] = field(default_factory=list)
    measurand: str = "band"  # which angle RPA is (case.MEASURANDS)
    response: str = "repose_angle"  # the response walked (best_angle is its mean at the best step)
    unit: str = "deg"


def _screen_factors(w: Path, case, factors, alpha, folder: str = "screen", produced_by: str = "screen"):
    """Moved factors and their screening coefficients (and the intercept) from W/<folder> (the screen of
    the response; ``produced_by``: the command that writes it)."""
    screen = w / folder
    eff_path = require(screen / "effects.csv", produced_by, results_option=True)
    eff = read_csv(eff_path, required=("symbol", "coefficient", "p"))
    cells = eff["coefficient"].copy()  # as written, for the message
    eff["coefficient"] = pd.to_numeric(eff["coefficient"], errors="coerce")
    eff["p"] = pd.to_numeric(eff["p"], errors="coerce")
    known = {f.symbol for f in case.factors}
    bad = eff[~eff["symbol"].isin(known) | eff["coefficient"].isna()]
    if len(bad):
        raise InputError(
            f"row {int(bad.index[0]) + 2}: bad symbol or coefficient "
            f"({shown(bad.iloc[0]['symbol'])}, {shown(cells.loc[bad.index[0]])}); allowed: factor symbols "
            f"A..H with numeric coefficients",
            file=str(eff_path),
            field="coefficient",
        )
    coef = dict(zip(eff["symbol"], eff["coefficient"].astype(float)))
    if factors is not None:
        missing = [s for s in factors if s not in coef]
        if missing:
            raise InputError(
                f"no screening coefficient for {', '.join(missing)}; allowed: {', '.join(coef)}",
                file=str(eff_path),
                field="--factors",
            )
        chosen = factors
    elif alpha is not None:
        ranked = eff.sort_values("p", kind="stable")
        chosen = [s for s, p in zip(ranked["symbol"], ranked["p"]) if p < alpha]
        if not chosen:
            raise InputError(
                f"no factor has p < {alpha:g} in the screening; allowed: a larger --alpha, or "
                f"--factors C,D to force the factors",
                file=str(eff_path),
            )
    else:
        sig_path = require(screen / "significant.csv", produced_by, results_option=True)
        sig = read_csv(sig_path, required=("symbol",))
        chosen = [str(s) for s in sig["symbol"]]
        unknown = [s for s in chosen if s not in coef]
        if unknown:
            raise InputError(f"factor(s) {', '.join(unknown)} not in {eff_path}", file=str(sig_path), field="symbol")
        if not chosen:
            raise InputError(
                "no factor was significant in the screening; allowed: --factors C,D to force "
                "the factors, or --alpha A to select by p < A",
                file=str(sig_path),
            )
    chosen = [f.symbol for f in case.factors if f.symbol in chosen]
    summary_path = require(screen / "summary.json", produced_by, results_option=True)
    try:
        intercept = float(json.loads(summary_path.read_text())["intercept"])
    except (json.JSONDecodeError, KeyError, TypeError, ValueError):
        raise InputError(
            f"not a screen summary with a numeric intercept; allowed: rerun `rkbcal {produced_by}`",
            file=str(summary_path),
            field="intercept",
        ) from None
    return chosen, coef, intercept


def ascent(
    workdir: str | Path,
    case: str | Path | None = None,
    *,
    runner: Runner | None = None,
    results: str | Path | None = None,
    results_convention: str | None = None,
    repeats: int | None = None,
    step: float = DEFAULT_STEP,
    steps: int = DEFAULT_STEPS,
    factors: str | list[str] | None = None,
    alpha: float | None = None,
    direction: str = "auto",
    response: str | None = None,
) -> AscentOutput:
    """Run (or read) the steepest-ascent path and write the bracketing CCD region.

    ``case``: a case file for a W without one (None: W's case); ``runner``: the run context
    (None: :class:`rkbcal.run.runner.Runner` with the library's defaults).

    ``steps``: points on the path, the start included (Table 5 has 8).
    ``step``: coded move of the base factor per step (> 0).
    ``factors``: force the moved factors (else W/screen/significant.csv, or
    with ``alpha`` those with screening p < alpha).
    ``response``: the response walked (None: the experiment's first, from W/screen into W/ascent; another
    from W/screen-<response> into W/ascent-<response>, toward the lab's mean of it).
    """
    w = Path(workdir)
    case, notes = stage_case(w, case)
    resp, folder = stage_response(case, response, STAGE)
    first = folder == STAGE
    screen_folder = "screen" if first else f"screen-{resp.name}"
    produced_by = "screen" if first else f"screen --response {resp.name}"
    measured = lab_value(case, resp)
    out_dir = stage_dir(w, folder)
    fs_all = designs.as_factors(case.factors)
    fmap = {f.symbol: f for f in fs_all}
    all_symbols = [f.symbol for f in fs_all]
    forced = parse_factors(case, factors)
    runs_path = out_dir / "runs.csv"
    if direction not in ("auto", "up", "down"):
        raise InputError(f"value {direction!r} is not allowed; allowed: auto, up, down", field="--direction")

    sign, base, coefs = 0, None, {}
    step = check_float(step, 0.0, MAX_ASCENT_STEP, lo_open=True, field="--step", what="a coded step")
    if results is None:
        if steps < 2:
            raise InputError(f"value {steps} is out of range; allowed: >= 2 points on the path", field="--steps")
        symbols, coef, intercept = _screen_factors(w, case, forced, alpha, screen_folder, produced_by)
        coefs = {s: coef[s] for s in symbols}
        if all(c == 0 for c in coefs.values()):
            raise InputError(
                f"screening coefficients of {', '.join(symbols)} are all zero: no direction",
                file=str(w / screen_folder / "effects.csv"),
            )
        held = {s: fmap[s].centre if s in symbols else case.factor(s).default for s in all_symbols}
        predicted = intercept + sum(c * float(fmap[s].to_coded(held[s])) for s, c in coef.items() if s in fmap)
        if direction == "auto":
            sign = 1 if measured >= predicted else -1
        else:
            sign = 1 if direction == "up" else -1
        base = max(symbols, key=lambda s: abs(coefs[s]))
        path = designs.ascent_path(
            {s: sign * coefs[s] for s in symbols},
            [fmap[s] for s in symbols],
            step=step,
            n_steps=steps - 1,
            base_symbol=base,
        )
        design = pd.DataFrame({"point": path["step"].to_numpy() + 1, "step": path["step"].to_numpy()})
        for s in all_symbols:
            design[s] = path[s].to_numpy() if s in symbols else held[s]
        for s in symbols:
            design[designs.coded_column(s)] = path[designs.coded_column(s)].to_numpy()
        design = tidy_natural(design, all_symbols)
        keep = [point_ok(case, {s: float(r[s]) for s in symbols}) for _, r in design.iterrows()]
        if not all(keep):
            first_bad = keep.index(False)
            row = design.iloc[first_bad]
            shown = ", ".join(f"{s}={row[s]:.6g}" for s in symbols)
            notes.append(
                f"path stopped after step {first_bad - 1}: step {first_bad} ({shown}) leaves the physical range"
            )
            design = design.iloc[:first_bad].reset_index(drop=True)
        if len(design) < 2:
            raise InputError(
                "the path leaves the physical range after its start; allowed: a smaller --step", field="--step"
            )
        runs = runner_for(w, runner).run_points(case, design, stage=STAGE, repeats=repeats)
        notes.extend(filter(None, [poor_angle_note(runs)]))
        atomic_write_csv(runs_path, runs)
        valid = valid_runs(runs, str(runs_path), resp.name)
        external = False
    else:
        ext = read_results(results, case, symbols=forced, convention=results_convention, response=resp.name)
        given = ext.attrs.get("given", [])
        if forced is not None:
            symbols = forced
        elif (w / screen_folder / "significant.csv").is_file():
            sig = read_csv(w / screen_folder / "significant.csv", required=("symbol",))
            symbols = [f.symbol for f in case.factors if f.symbol in set(sig["symbol"].astype(str))]
            missing = [s for s in symbols if s not in given]
            if missing:
                raise InputError(
                    f"missing column for significant factor(s) {', '.join(missing)}; allowed: "
                    f"the factors of W/{screen_folder}/significant.csv, or --factors",
                    file=str(results),
                )
        else:
            symbols = [s for s in given if ext[s].nunique() > 1]
        if not symbols:
            raise InputError(
                "no factor varies along the path; allowed: columns named by factor symbol or name", file=str(results)
            )
        runs = external_runs(ext, all_symbols, resp.name)
        design = runs.drop_duplicates("point").sort_values("point")[["point", *all_symbols]].reset_index(drop=True)
        design.insert(1, "step", np.arange(len(design)))
        for s in symbols:
            design[designs.coded_column(s)] = np.round(fmap[s].to_coded(design[s].to_numpy()), 12) + 0.0
        if len(design) < 2:
            raise InputError(f"a path needs at least 2 points; got {len(design)}", file=str(results))
        atomic_write_csv(runs_path, runs)
        valid = valid_runs(runs, str(results), resp.name)
        external = True

    # per-step means and relative errors
    y = resp.name  # the path's column of the response's mean per step
    g = pd.to_numeric(valid[y], errors="coerce").groupby(valid["point"], sort=True)
    path = design.copy()
    path[y] = path["point"].map(g.mean())
    path[f"{y}_sd"] = path["point"].map(g.std())
    path["n"] = path["point"].map(g.count()).fillna(0).astype(int)
    path["relative_error"] = [relative_error(a, measured) if not pd.isna(a) else math.nan for a in path[y]]
    if path["relative_error"].isna().all():
        raise InputError("no step has a valid run", file=str(runs_path))
    i_best = int(np.nanargmin(path["relative_error"].to_numpy()))
    path["best"] = False
    path.loc[i_best, "best"] = True
    no_runs = path.loc[path["n"] == 0, "point"].tolist()
    if no_runs:
        notes.append(f"step point(s) {no_runs} have no valid run; left out of the choice")

    lo_i, hi_i = max(i_best - 1, 0), min(i_best + 1, len(path) - 1)
    if i_best == 0:
        notes.append(
            "the best step is the first of the path: the region runs from it to the next step "
            "(the optimum may lie before the start; consider --direction or a different start)"
        )
    if i_best == len(path) - 1:
        notes.append(
            "the best step is the last of the path: the region runs from the previous step to it "
            "(the optimum may lie beyond; consider more --steps or a larger --step)"
        )
    rows = []
    for s in symbols:
        a, b = float(path.loc[lo_i, s]), float(path.loc[hi_i, s])
        low, high = min(a, b), max(a, b)
        if not high > low:
            raise InputError(
                f"factor {s} does not move between the bracketing steps; allowed: factors with a "
                f"non-zero coefficient (drop {s} with --factors)",
                field=s,
            )
        rows.append(
            {
                "symbol": s,
                "name": fmap[s].name,
                "low": low,
                "high": high,
                "centre": (low + high) / 2,
                "half_range": (high - low) / 2,
            }
        )
    region = pd.DataFrame(rows, columns=REGION_COLUMNS)

    files = {
        "design": out_dir / "design.csv",
        "runs": runs_path,
        "path": out_dir / "path.csv",
        "region": out_dir / "region.csv",
        "summary": out_dir / "summary.json",
    }
    atomic_write_csv(files["design"], design)
    atomic_write_csv(files["path"], path)
    atomic_write_csv(files["region"], region)
    failed = failed_runs(runs, resp.name)
    best = path.iloc[i_best]
    atomic_write_json(
        files["summary"],
        clean_json(
            {
                "stage": STAGE,
                "case": case.name,
                "symbols": symbols,
                "coefficients": coefs,
                "sign": sign,
                "base": base,
                "step": step if results is None else None,
                **({} if first else {"response": resp.name, "unit": resp.unit}),
                f"measured_{y}": measured,
                "best_point": int(best["point"]),
                "best_step": int(best["step"]),
                f"best_{y}": float(best[y]),
                "best_relative_error": float(best["relative_error"]),
                "bracket_points": [int(path.loc[lo_i, "point"]), int(path.loc[hi_i, "point"])],
                "n_runs": len(runs),
                "n_valid": len(valid),
                "failed": failed,
                "notes": notes,
                "external_results": str(results) if results is not None else None,
            }
        ),
    )
    return AscentOutput(
        response=resp.name,
        unit=resp.unit,
        case_name=case.name,
        measurand=case.lab.measurand,
        workdir=w,
        symbols=symbols,
        coefficients=coefs,
        sign=sign,
        base=base,
        step=step if results is None else None,
        measured=measured,
        design=design,
        path=path,
        runs=runs,
        region=region,
        best_point=int(best["point"]),
        best_angle=float(best[y]),
        best_relative_error=float(best["relative_error"]),
        n_runs=len(runs),
        n_valid=len(valid),
        failed=failed,
        external=external,
        files=files,
        notes=notes,
    )
