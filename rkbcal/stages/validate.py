"""Stage ``validate``: DEM runs at the optimum against the lab angle (paper 3.3.2, Eq. 3, Figure 13).

Reads ``W/optimize/summary.csv`` (the ``recommended`` row by default, or the
``gwo`` / ``fpa`` rows, or all three), runs each point ``repeats`` times
(seeds 0..n-1, other factors at the case defaults) through
:func:`rkbcal.workdir.run_points`, and compares the simulated angles with the
lab:

* mean and sample SD of the valid runs;
* relative error of the mean, Eq. 3: ``|mean_sim - RPA_measured| / RPA_measured``
  (``relative_error`` as a fraction, ``relative_error_percent``);
* Welch's two-sample t-test of the runs against the lab readings
  (``scipy.stats.ttest_ind(sim, lab, equal_var=False)``), when the case has
  at least two readings and there are at least two valid runs;
* a one-sample t-test of the runs against the measured mean
  (``scipy.stats.ttest_1samp(sim, measured)``), with at least two valid runs;
* a plain verdict at the case's ``run.alpha`` (Welch's if it was run, else
  the one-sample test's).

Outputs (``W/validate/``): ``runs.csv`` (one row per simulation, with the
``label`` of its point), ``summary.csv`` (one row per point), ``pile.png``
(Figure 13: the representative pile of each point -- the valid run whose angle
is nearest the mean of its repeats -- beside its silhouette and flank fits)
and ``validate.json``.

A summary computed from another model.json or another measured angle than
the current ones is refused (rerun ``optimize``).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import pandas as pd
from scipy import stats

from .. import jobs
from ..errors import InputError
from ..util import atomic_write_csv, atomic_write_json
from ..workdir import measured_angle, read_csv, require, run_points, stage_dir, valid_runs
from . import failed_runs, stage_case
from .optimize import MODEL_PATH, model_digest

__all__ = ["STAGE", "POINTS", "validation_statistics", "verdict", "ValidateOutcome", "validate_stage"]

STAGE = "validate"
POINTS = ("recommended", "gwo", "fpa", "all")
STAT_COLUMNS = ("n_valid", "mean_repose_angle", "sd_repose_angle", "measured_mean", "relative_error",
                "relative_error_percent", "n_lab", "lab_sd", "welch_t", "welch_df", "welch_p", "welch_verdict",
                "onesample_t", "onesample_df", "onesample_p", "onesample_verdict", "alpha", "verdict")


def verdict(p: float, alpha: float) -> str:
    if p is None or not math.isfinite(p):
        return "undetermined (the test statistic is not finite: zero variance?)"
    if p >= alpha:
        return f"no significant difference at alpha={alpha:g} (p={p:.3g})"
    return f"significant difference at alpha={alpha:g} (p={p:.3g})"


def validation_statistics(sim: Sequence[float], lab: Sequence[float], measured_mean: float,
                          alpha: float = 0.05) -> dict:
    """Mean, SD, Eq. 3 relative error and the two t-tests of simulated angles against the lab.

    ``sim``: the valid simulated angles; ``lab``: the lab readings (may be
    empty); ``measured_mean``: the measured angle (the case's mean).
    Tests that cannot be run give NaN and say why in their verdict.
    """
    sim = np.asarray([float(v) for v in sim], dtype=float)
    lab = np.asarray([float(v) for v in lab], dtype=float)
    n, n_lab = int(sim.size), int(lab.size)
    out: dict = {c: math.nan for c in STAT_COLUMNS}
    out.update({"n_valid": n, "measured_mean": float(measured_mean), "n_lab": n_lab, "alpha": float(alpha),
                "lab_sd": float(lab.std(ddof=1)) if n_lab > 1 else math.nan})
    if n == 0:
        out.update({"welch_verdict": "not run: no valid runs", "onesample_verdict": "not run: no valid runs",
                    "verdict": "no valid runs"})
        return out
    mean = float(sim.mean())
    re = abs(mean - measured_mean) / measured_mean
    out.update({"mean_repose_angle": mean, "sd_repose_angle": float(sim.std(ddof=1)) if n > 1 else math.nan,
                "relative_error": re, "relative_error_percent": 100.0 * re})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # zero variance: scipy returns nan/inf, we say so
        if n >= 2:
            one = stats.ttest_1samp(sim, measured_mean)
            out.update({"onesample_t": float(one.statistic), "onesample_df": float(n - 1),
                        "onesample_p": float(one.pvalue)})
            out["onesample_verdict"] = verdict(out["onesample_p"], alpha)
        else:
            out["onesample_verdict"] = "not run: a t-test needs at least 2 valid runs (got 1)"
        if n >= 2 and n_lab >= 2:
            w = stats.ttest_ind(sim, lab, equal_var=False)
            df = getattr(w, "df", None)
            if df is None:  # older scipy: Welch-Satterthwaite by hand
                va, vb = sim.var(ddof=1) / n, lab.var(ddof=1) / n_lab
                df = (va + vb) ** 2 / (va * va / (n - 1) + vb * vb / (n_lab - 1))
            out.update({"welch_t": float(w.statistic), "welch_df": float(df), "welch_p": float(w.pvalue)})
            out["welch_verdict"] = verdict(out["welch_p"], alpha)
        elif n_lab < 2:
            out["welch_verdict"] = f"not run: the case has {n_lab} lab reading(s) (lab.repose_angles); needs 2"
        else:
            out["welch_verdict"] = "not run: a t-test needs at least 2 valid runs (got 1)"
    if math.isfinite(out["welch_t"]) or out["welch_verdict"].startswith("undetermined"):
        out["verdict"] = f"Welch vs lab readings: {out['welch_verdict']}"
    elif n >= 2:
        out["verdict"] = f"one-sample vs measured mean: {out['onesample_verdict']}"
    else:
        out["verdict"] = "not tested: only 1 valid run (t-tests need at least 2)"
    return out


@dataclass(frozen=True, eq=False)
class ValidateOutcome:
    runs: pd.DataFrame
    summary: pd.DataFrame
    measured: float
    render_backend: str | None
    notes: list[str]
    paths: dict[str, Path] = field(default_factory=dict)


def _optimum_rows(workdir: Path, point: str, case, measured: float) -> tuple[pd.DataFrame, list[str]]:
    path = require(workdir / "optimize" / "summary.csv", "optimize")
    table = read_csv(path, required=("algorithm",))
    symbols = [f.symbol for f in case.factors if f.symbol in table.columns]
    if not symbols:
        raise InputError(f"no factor column; allowed: columns named by the case's symbols "
                         f"({', '.join(f.symbol for f in case.factors)})", file=str(path))
    model = workdir.joinpath(*MODEL_PATH)
    if "model_sha256" in table.columns and model.is_file():
        recorded = {str(v) for v in table["model_sha256"].dropna()}
        if recorded and model_digest(model) not in recorded:
            raise InputError(f"stale: computed from another {model}; allowed: rerun `rkbcal optimize`",
                             file=str(path))
    if "measured_repose_angle" in table.columns:
        used = pd.to_numeric(table["measured_repose_angle"], errors="coerce").dropna()
        if len(used) and not np.allclose(used.to_numpy(dtype=float), measured, rtol=0, atol=1e-9):
            raise InputError(f"stale: optimised for a measured angle of {float(used.iloc[0]):g} deg but the case "
                             f"says {measured:g} deg; allowed: rerun `rkbcal optimize`", file=str(path))
    wanted = ["recommended", "gwo", "fpa"] if point == "all" else [point]
    have = list(table["algorithm"].astype(str))
    missing = [w for w in wanted if w not in have]
    if point != "all" and missing:
        raise InputError(f"no row with algorithm = {point!r}; allowed: {', '.join(have)}", file=str(path),
                         field="algorithm")
    notes = [f"{path.name} has no {m!r} row; skipped" for m in missing]
    rows = []
    for i, label in enumerate([w for w in wanted if w in have]):
        r = table[table["algorithm"].astype(str) == label].iloc[0]
        values = {s: float(r[s]) for s in symbols}
        bad = [s for s, v in values.items() if not math.isfinite(v)]
        if bad:
            raise InputError(f"row {label!r}: no value", file=str(path), field=bad[0])
        case.point(values)  # physical check: InputError names the factor
        pred = float(r["predicted_repose_angle"]) if "predicted_repose_angle" in table.columns else math.nan
        rows.append({"point": i + 1, "label": label, **values, "predicted_repose_angle": pred})
    return pd.DataFrame(rows), notes


def validate_stage(workdir: str | Path, case_path: str | Path | None = None, *, point: str = "recommended",
                   repeats: int | None = None, jobs_n: int = 1, alpha: float | None = None,
                   timeout: float | None = None, render: bool = True,
                   progress: Callable[[int, int, dict], None] | None = None) -> ValidateOutcome:
    """Run the validate stage on W (see the module docstring)."""
    from .. import render as render_mod

    if point not in POINTS:
        raise InputError(f"unknown point {point!r}; allowed: {', '.join(POINTS)}", field="--point")
    if repeats is not None and repeats < 1:
        raise InputError(f"value {repeats} is out of range; allowed: >= 1", field="--repeats")
    w = Path(workdir)
    case, notes = stage_case(w, case_path)
    measured = measured_angle(case)
    alpha = float(case.run.alpha if alpha is None else alpha)
    if not 0.0 < alpha < 1.0:
        raise InputError(f"value {alpha:g} is out of range; allowed: (0, 1)", field="--alpha")
    design, more = _optimum_rows(w, point, case, measured)
    notes += more
    symbols = [c for c in design.columns if c not in ("point", "label", "predicted_repose_angle")]
    n_rep = int(repeats or case.run.repeats)
    if n_rep < 2:
        notes.append(f"{n_rep} repeat per point: the t-tests need at least 2 valid runs")

    runs = run_points(case, design[["point", *symbols]], w, repeats=n_rep, jobs_n=jobs_n, timeout=timeout,
                      progress=progress)
    labels = dict(zip(design["point"], design["label"]))
    runs.insert(0, "label", runs["point"].map(labels))
    out = stage_dir(w, STAGE)
    paths = {"runs": out / "runs.csv", "summary": out / "summary.csv", "report": out / "validate.json"}
    atomic_write_csv(paths["runs"], runs)  # the record of what ran, even if nothing came out valid
    for f in failed_runs(runs):
        notes.append(f"{labels[f['point']]} seed {f['seed']}: {f['status']} {f['message']} (job {f['job_id']})")
    valid_runs(runs, str(paths["runs"]))  # all failed: InputError naming the first failures

    lab = case.lab.repose_angles
    rows, panels = [], []
    for _, d in design.iterrows():
        mine = runs[runs["point"] == d["point"]]
        ok = mine[(mine["status"] == jobs.VALID) & mine["repose_angle"].notna()]
        st = validation_statistics(ok["repose_angle"].to_numpy(dtype=float), lab, measured, alpha)
        rep = None
        if len(ok):
            rep = ok.iloc[int(np.argmin(np.abs(ok["repose_angle"].to_numpy(dtype=float) - st["mean_repose_angle"])))]
        rows.append({"label": d["label"], **{s: d[s] for s in symbols},
                     "predicted_repose_angle": d["predicted_repose_angle"], "n_runs": int(len(mine)),
                     "n_failed": int(len(mine) - len(ok)), **st,
                     "representative_job_id": rep["job_id"] if rep is not None else None,
                     "representative_seed": int(rep["seed"]) if rep is not None else None,
                     "representative_repose_angle": float(rep["repose_angle"]) if rep is not None else math.nan})
        if rep is not None:
            dump = jobs.job_dir(w, rep["job_id"]) / jobs.FINAL_DUMP
            shown = ", ".join(f"{s}={d[s]:.4g}" for s in symbols)
            sd = f" ± {st['sd_repose_angle']:.2f}" if math.isfinite(st["sd_repose_angle"]) else ""
            panels.append(render_mod.PilePanel(
                dump, f"{d['label']} ({shown}): seed {int(rep['seed'])} {float(rep['repose_angle']):.1f}°; "
                      f"mean of {st['n_valid']} {st['mean_repose_angle']:.1f}{sd}° vs lab {measured:g}°",
                measured))
    summary = pd.DataFrame(rows)
    for col in ("representative_seed",):
        summary[col] = summary[col].astype("Int64")

    backend = None
    if render and panels:
        missing = [p.dump for p in panels if not p.dump.is_file()]
        if missing:
            notes.append(f"no final dump at {missing[0]}; pile.png not drawn")
        else:
            res = render_mod.pile_figure(panels, out / "pile.png")
            paths["pile"], backend = res.path, res.backend
            notes += list(res.notes)
    atomic_write_json(paths["report"], {
        "stage": STAGE, "point": point, "repeats": n_rep, "alpha": alpha, "measured_repose_angle": measured,
        "lab_readings": list(lab), "render_backend": backend,
        "representative_run": "the valid run whose angle is nearest the mean of its point's repeats",
        "notes": notes})
    atomic_write_csv(paths["summary"], summary)
    return ValidateOutcome(runs, summary, measured, backend, notes, paths)
