"""Stage 1, screening: Plackett-Burman design + main-effects ANOVA (paper Tables 3-4, Fig. 11).

Writes ``W/screen/``: ``design.csv`` (coded and natural), ``runs.csv`` (one row per
simulation), ``effects.csv`` (per factor: coefficient, effect, SS, F, p, rank),
``anova.csv`` (the whole table, with Curvature / Lack of Fit rows), ``significant.csv``
(p < alpha, most significant first), ``summary.json`` (intercept and fit statistics,
read by ``ascent``) and ``pareto.png``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from .. import plots
from ..errors import InputError
from ..run.runner import Runner, runner_for
from ..run.workdir import read_results, stage_dir, stage_response, valid_runs
from ..stats import designs, rsm
from ..util import atomic_write_csv, atomic_write_json, clean_json
from . import check_varying as _check_varying
from . import code_frame, external_runs, failed_runs, poor_angle_note, stage_case, tidy_natural

STAGE = "screen"
EFFECT_COLUMNS = (
    "symbol",
    "name",
    "coefficient",
    "effect",
    "se",
    "t",
    "sum_sq",
    "df",
    "mean_sq",
    "F",
    "p",
    "rank",
    "significant",
)
SNAP = 0.05  # coded tolerance to the -1/0/+1 levels for published (rounded) tables


@dataclass
class ScreenOutput:
    case_name: str
    workdir: Path
    alpha: float
    symbols: list[str]  # factors analysed
    design: pd.DataFrame
    runs: pd.DataFrame
    result: rsm.ScreeningResult
    effects: pd.DataFrame
    significant: list[str]  # most significant first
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
    def pareto_order(self) -> list[str]:
        return self.result.pareto_order


def screen(
    workdir: str | Path,
    case: str | Path | None = None,
    *,
    runner: Runner | None = None,
    results: str | Path | None = None,
    results_convention: str | None = None,
    repeats: int | None = None,
    alpha: float | None = None,
    center_points: int = 1,
    response: str | None = None,
) -> ScreenOutput:
    """Screen the case's factors; ``case`` (a case file) is copied into W (None: use W's case).
    ``runner``: the run context (None: :class:`rkbcal.run.runner.Runner` with the library's defaults).

    With ``results`` (CSV: factor columns by name or symbol in natural units,
    ``repose_angle``, optional ``seed``/``point``) nothing is simulated and the
    factors given in the file that take more than one value are analysed.

    ``response``: the response screened (None: the experiment's first, into W/screen; another into
    W/screen-<response>, from the same runs).
    """
    w = Path(workdir)
    case_path = case
    if case_path is None and not (w / "case.toml").is_file():
        raise InputError(
            "no case.toml in the work directory; allowed: `rkbcal screen CASE --workdir W`", file=str(w), field="case"
        )
    case, notes = stage_case(w, case_path, first=True)
    alpha = float(case.run.alpha if alpha is None else alpha)
    if not 0 < alpha < 1:
        raise InputError(f"value {alpha:g} is out of range; allowed: (0, 1)", field="alpha")
    resp, folder = stage_response(case, response, STAGE)
    out_dir = stage_dir(w, folder)
    fs = designs.as_factors(case.factors)
    all_symbols = [f.symbol for f in fs]
    runs_path = out_dir / "runs.csv"

    if results is None:
        design = tidy_natural(designs.plackett_burman(fs, center_points=center_points), all_symbols)
        designs.check_orthogonal(design[design["kind"] == "factorial"], all_symbols)
        runs = runner_for(w, runner).run_points(case, design, stage=STAGE, repeats=repeats)
        notes.extend(filter(None, [poor_angle_note(runs)]))
        symbols = all_symbols
        coded = design[["point", *[designs.coded_column(s) for s in symbols]]]
        atomic_write_csv(runs_path, runs)
        analysed = valid_runs(runs, str(runs_path), resp.name).merge(coded, on="point", how="left")
        external = False
    else:
        ext = read_results(results, case, convention=results_convention, response=resp.name)
        symbols = [s for s in ext.attrs.get("given", []) if ext[s].nunique() > 1]
        if not symbols:
            raise InputError(
                "no factor column with more than one value; allowed: columns named by factor "
                "symbol or name (A..H) in natural units",
                file=str(results),
            )
        runs = external_runs(ext, all_symbols, resp.name)
        fsel = [f for f in fs if f.symbol in symbols]
        runs, snapped = code_frame(runs, fsel, levels=(-1.0, 0.0, 1.0), tol=SNAP)
        if snapped:
            notes.append(
                f"{snapped} coded value(s) within {SNAP} of a -1/0/+1 level set to it "
                f"(rounded natural values in {results})"
            )
        design = (
            runs.drop_duplicates("point")
            .sort_values("point")[["point", *all_symbols, *[designs.coded_column(s) for s in symbols]]]
            .reset_index(drop=True)
        )
        xs = design[[designs.coded_column(s) for s in symbols]].to_numpy()
        design.insert(
            1,
            "kind",
            [
                "center" if (abs(x) < 1e-9).all() else "factorial" if (abs(abs(x) - 1) < 1e-9).all() else "other"
                for x in xs
            ],
        )
        try:
            designs.check_orthogonal(design, symbols)
        except InputError as exc:
            notes.append(f"{results}: {exc} (effects are still least-squares estimates, but not independent)")
        coded_cols = [designs.coded_column(s) for s in symbols]
        external_rows = runs.drop(columns=coded_cols)  # written with the analysis: a refused file leaves W as it was
        analysed = valid_runs(runs, str(results), resp.name)
        _check_varying(analysed, results, resp.name)
        external = True

    try:
        result = rsm.main_effects_anova(
            analysed, symbols, response=resp.name, factors=[f for f in fs if f.symbol in symbols], snap=0.0
        )
    except InputError as exc:
        raise InputError(
            f"too few valid runs to fit ({len(analysed)} of {len(runs)}): {exc}", file=str(results or runs_path)
        ) from None
    sig = rsm.significant(result, alpha)
    names = {f.symbol: f.name for f in fs}
    eff = result.effects.reset_index()
    eff.insert(1, "name", eff["symbol"].map(names))
    eff["significant"] = eff["p"] < alpha
    eff = eff[list(EFFECT_COLUMNS)]
    sig_frame = eff[eff["significant"]].sort_values("rank")[
        ["symbol", "name", "coefficient", "effect", "t", "p", "rank"]
    ]

    files = {
        "design": out_dir / "design.csv",
        "runs": runs_path,
        "effects": out_dir / "effects.csv",
        "anova": out_dir / "anova.csv",
        "significant": out_dir / "significant.csv",
        "summary": out_dir / "summary.json",
        "pareto": out_dir / "pareto.png",
    }
    if external:
        atomic_write_csv(runs_path, external_rows)
    atomic_write_csv(files["design"], design)
    atomic_write_csv(files["effects"], eff)
    atomic_write_csv(files["anova"], result.anova.reset_index())
    atomic_write_csv(files["significant"], sig_frame)
    failed = failed_runs(runs, resp.name)
    atomic_write_json(
        files["summary"],
        clean_json(
            {
                "stage": STAGE,
                "case": case.name,
                "alpha": alpha,
                "symbols": symbols,
                "intercept": result.intercept,
                "significant": sig,
                "pareto_order": result.pareto_order,
                "r2": result.r2,
                "adj_r2": result.adj_r2,
                "df_resid": result.df_resid,
                "mse": result.mse,
                "curvature": result.curvature,
                "n_runs": len(runs),
                "n_valid": len(analysed),
                "n_center_runs": result.n_center,
                "failed": failed,
                "external_results": str(results) if results is not None else None,
                "response": resp.name,
                "unit": resp.unit,
                f"measured_{resp.name}": case.lab.mean(resp.name),
            }
        ),
    )
    plots.pareto_chart(result, alpha, files["pareto"], names=names)
    return ScreenOutput(
        response=resp.name,
        unit=resp.unit,
        case_name=case.name,
        measurand=case.lab.measurand,
        workdir=w,
        alpha=alpha,
        symbols=symbols,
        design=design,
        runs=runs,
        result=result,
        effects=eff,
        significant=sig,
        n_runs=len(runs),
        n_valid=len(analysed),
        failed=failed,
        external=external,
        files=files,
        notes=notes,
    )
