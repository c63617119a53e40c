"""Stage ``validate``: DEM runs at the optimum against the lab angle (paper 3.3.2, Eq. 3, Figure 13).

Reads ``W/optimize/summary.csv`` (the ``recommended`` row by default, or the
``gwo`` / ``fpa`` rows, or all three) or, with ``point="calibrate"``, the point
``rkbcal calibrate`` chose (``W/calibrate/summary.csv``), or a point given as factor values
(``at``, ``rkbcal validate --set C=0.1338 --set D=0.0308``: a published set through this deck),
runs each point ``repeats`` times
(seeds first_seed..first_seed+n-1, default from 0, other factors at the case defaults) through
:meth:`rkbcal.run.runner.Runner.run_points`, and compares the simulated angles with the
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
  the one-sample test's);
* the mean with its 95 % CI, the signed relative error with its CI, an
  equivalence test (TOST) within +-``margin_percent`` of the target --
  one-sample against the target (the verdict) and Welch two-sample against the
  lab readings (beside it) -- the t-tests' power to detect that margin at the
  measured noise (:func:`rkbcal.stages.noise.noise_level`), and the runs the
  TOST would need for power 0.8 (:func:`equivalence_statistics`,
  docs/stages-calib.md). A t-test that finds no difference proves nothing.

Outputs (``W/validate/``): ``runs.csv`` (one row per simulation, with the
``label`` of its point), ``summary.csv`` (one row per point), ``pile.png``
(Figure 13: the representative pile of each point -- the valid run whose angle
is nearest the mean of its repeats -- beside its silhouette and flank fits)
and ``validate.json``.

A summary computed from another model.json or another measured angle than
the current ones is refused (rerun ``optimize``).

``response`` (``--response bulk_density``): that response is tested instead, the same way, at the
optimum of ``W/optimize-<response>/summary.csv`` (or calibrate's point, or ``at``) against the lab's
mean of it (or ``target``, in its unit), into ``W/validate-<response>/``, the columns and keys named
after the angle named after it (docs/stages-calib.md); the angle is then one of the other responses.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike
from scipy import stats

from ..case import Case
from ..errors import InputError
from ..experiments import Response, rcm
from ..run import jobs
from ..run.runner import Runner, runner_for
from ..run.workdir import (
    check_target,
    lab_value,
    measured_angle,
    read_csv,
    read_ok,
    require,
    stage_dir,
    stage_response,
    valid_runs,
)
from ..util import atomic_write_csv, atomic_write_json
from . import failed_runs, stage_case
from .optimize import MODEL_PATH, model_digest

__all__ = [
    "STAGE",
    "POINTS",
    "validation_statistics",
    "verdict",
    "ValidateOutput",
    "validate",
    "equivalence_statistics",
    "tost_one_sample",
    "tost_welch",
    "power_tost_one_sample",
    "tost_sample_size",
    "power_ttest_one_sample",
    "power_welch",
]

STAGE = "validate"
POINTS = ("recommended", "gwo", "fpa", "all", "calibrate")
STAT_COLUMNS = (
    "n_valid",
    "mean_repose_angle",
    "sd_repose_angle",
    "measured_mean",
    "relative_error",
    "relative_error_percent",
    "n_lab",
    "lab_sd",
    "welch_t",
    "welch_df",
    "welch_p",
    "welch_verdict",
    "onesample_t",
    "onesample_df",
    "onesample_p",
    "onesample_verdict",
    "alpha",
    "verdict",
)
EQUIV_COLUMNS = (
    "target_repose_angle",
    "mean_ci_low",
    "mean_ci_high",
    "relative_error_signed_percent",
    "relative_error_ci_low_percent",
    "relative_error_ci_high_percent",
    "margin_percent",
    "margin_deg",
    "tost_p_lower",
    "tost_p_upper",
    "tost_p",
    "tost_ci_low",
    "tost_ci_high",
    "tost_welch_p_lower",
    "tost_welch_p_upper",
    "tost_welch_p",
    "tost_welch_df",
    "lab_ci_half_width",
    "power_sd",
    "power_sd_source",
    "onesample_power_margin",
    "welch_power_margin",
    "tost_power",
    "tost_n_needed",
    "tost_verdict",
    "tost_note",
)


# --------------------------------------------------------------------------- equivalence and power
DEFAULT_MARGIN_PERCENT = 1.0
POWER_GOAL = 0.8
MAX_SAMPLE_SIZE = 1_000_000  # the search for the TOST sample size stops here


def tost_one_sample(sim: ArrayLike, target: float, margin: float, alpha: float = 0.05) -> dict:
    """TOST of H0: |mu - target| >= margin against H1: |mu - target| < margin, one sample.

    p_lower: one-sided t-test of mu <= target - margin; p_upper: of mu >= target + margin;
    p = max of the two. Equivalent at alpha iff p < alpha, i.e. the (1 - 2 alpha) CI of the
    mean lies inside target +- margin."""
    x = np.asarray(sim, dtype=float)
    n = x.size
    nan = {"p_lower": math.nan, "p_upper": math.nan, "p": math.nan, "ci": (math.nan, math.nan)}
    if n < 2:
        return nan
    se = float(x.std(ddof=1)) / math.sqrt(n)
    if not se > 0:
        return nan
    m, df = float(x.mean()), n - 1
    p_lo = float(stats.t.sf((m - (target - margin)) / se, df))
    p_hi = float(stats.t.cdf((m - (target + margin)) / se, df))
    half = float(stats.t.ppf(1 - alpha, df)) * se
    return {"p_lower": p_lo, "p_upper": p_hi, "p": max(p_lo, p_hi), "ci": (m - half, m + half)}


def _welch(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(standard error of the difference of means, Welch-Satterthwaite dof)."""
    va, vb = x.var(ddof=1) / x.size, y.var(ddof=1) / y.size
    se = math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va * va / (x.size - 1) + vb * vb / (y.size - 1)) if va + vb > 0 else math.nan
    return se, df


def tost_welch(sim: ArrayLike, lab: ArrayLike, margin: float) -> dict:
    """Two-sample TOST (Welch, unequal variances) of H0: |mu_sim - mu_lab| >= margin."""
    x, y = np.asarray(sim, dtype=float), np.asarray(lab, dtype=float)
    out = {"p_lower": math.nan, "p_upper": math.nan, "p": math.nan, "df": math.nan}
    if x.size < 2 or y.size < 2:
        return out
    se, df = _welch(x, y)
    if not se > 0:
        return out
    d = float(x.mean() - y.mean())
    p_lo = float(stats.t.sf((d + margin) / se, df))
    p_hi = float(stats.t.cdf((d - margin) / se, df))
    return {"p_lower": p_lo, "p_upper": p_hi, "p": max(p_lo, p_hi), "df": float(df)}


def power_tost_one_sample(n: int, sd: float, margin: float, alpha: float = 0.05, diff: float = 0.0) -> float:
    """Exact power of the one-sample TOST (Owen 1965): n runs of sd ``sd``, true mean ``diff`` from
    the target, equivalence margin +-``margin``. Integrates over s^2 ~ sd^2 chi2(n-1)/(n-1):

        P = int_0^umax [Phi((margin - diff)/e - tc r) - Phi((-margin - diff)/e + tc r)] f(u) du,

    e = sd/sqrt(n), r = sqrt(u/(n-1)), tc = t(1-alpha, n-1), umax where the bracket closes."""
    from scipy import integrate

    if n < 2 or not sd > 0:
        return math.nan
    df = n - 1
    e = sd / math.sqrt(n)
    tc = float(stats.t.ppf(1 - alpha, df))
    a, b = (margin - diff) / e, (-margin - diff) / e
    umax = df * (margin / (e * tc)) ** 2  # s < margin sqrt(n) / tc: otherwise no mean can pass both tests

    def f(u):
        r = tc * math.sqrt(u / df)
        return max(0.0, stats.norm.cdf(a - r) - stats.norm.cdf(b + r)) * stats.chi2.pdf(u, df)

    # the chi-square mass sits near u = df: split there so quad sees it
    pts = [p for p in (df * 0.5, float(df), df * 1.5) if p < umax]
    val, _ = integrate.quad(f, 0.0, umax, points=pts or None, limit=200)
    return float(min(1.0, max(0.0, val)))


def tost_sample_size(
    sd: float, margin: float, alpha: float = 0.05, power: float = POWER_GOAL, diff: float = 0.0
) -> int | None:
    """Smallest n whose one-sample TOST power (:func:`power_tost_one_sample`) is >= ``power``
    when the true mean is ``diff`` from the target; None if |diff| >= margin (never) or above
    MAX_SAMPLE_SIZE."""
    if not (sd > 0 and margin > 0) or abs(diff) >= margin:
        return None
    z = stats.norm.ppf(1 - alpha) + stats.norm.ppf(1 - (1 - power) / (2 if diff == 0 else 1))
    guess = max(2, int((z * sd / (margin - abs(diff))) ** 2 * 0.8))  # the normal approximation, from below
    lo, hi = 2, max(3, guess)
    while power_tost_one_sample(hi, sd, margin, alpha, diff) < power:
        lo, hi = hi, hi * 2
        if hi > MAX_SAMPLE_SIZE:
            return None
    while lo < hi:  # power grows with n: bisect for the first n that reaches it
        mid = (lo + hi) // 2
        if power_tost_one_sample(mid, sd, margin, alpha, diff) >= power:
            hi = mid
        else:
            lo = mid + 1
    return int(hi)


def power_ttest_one_sample(n: int, sd: float, diff: float, alpha: float = 0.05) -> float:
    """Power of the two-sided one-sample t-test to detect a true difference ``diff`` (noncentral t)."""
    if n < 2 or not sd > 0:
        return math.nan
    df, nc = n - 1, diff / (sd / math.sqrt(n))
    tc = float(stats.t.ppf(1 - alpha / 2, df))
    return float(stats.nct.sf(tc, df, nc) + stats.nct.cdf(-tc, df, nc))


def power_welch(n1: int, sd1: float, n2: int, sd2: float, diff: float, alpha: float = 0.05) -> float:
    """Power of the two-sided Welch t-test to detect ``diff`` (noncentral t at the
    Welch-Satterthwaite dof of the true sds; with equal sds and sizes it is the pooled test's)."""
    if n1 < 2 or n2 < 2 or not (sd1 > 0 and sd2 > 0):
        return math.nan
    va, vb = sd1 * sd1 / n1, sd2 * sd2 / n2
    df = (va + vb) ** 2 / (va * va / (n1 - 1) + vb * vb / (n2 - 1))
    nc = diff / math.sqrt(va + vb)
    tc = float(stats.t.ppf(1 - alpha / 2, df))
    return float(stats.nct.sf(tc, df, nc) + stats.nct.cdf(-tc, df, nc))


def equivalence_statistics(
    sim: Sequence[float],
    lab: Sequence[float],
    target: float,
    *,
    margin_percent: float = DEFAULT_MARGIN_PERCENT,
    alpha: float = 0.05,
    noise_sd: float | None = None,
    noise_source: str = "",
    confidence: float = 0.95,
    unit: str = "deg",
) -> dict:
    """Mean with its CI, signed relative error with its CI, the TOSTs, the t-tests' power to detect
    a difference of ``margin_percent`` and the runs the TOST would need (docs/stages-calib.md).

    The verdict is the one-sample TOST against ``target`` (the calibration's target); the
    two-sample Welch TOST against the lab readings is reported beside it. ``noise_sd``: the
    per-run sd for the power and the sample size (the measured noise); None: the runs' own sd.
    ``unit``: the response's, in the notes (the keys say ``repose_angle`` and ``deg`` whatever it is)."""
    x = np.asarray(sim, dtype=float)
    labx = np.asarray(lab, dtype=float)
    n, n_lab = int(x.size), int(labx.size)
    margin = abs(target) * margin_percent / 100.0
    out: dict[str, Any] = {c: math.nan for c in EQUIV_COLUMNS}
    out.update(
        {
            "target_repose_angle": float(target),
            "margin_percent": float(margin_percent),
            "margin_deg": margin,
            "power_sd_source": "",
            "tost_verdict": "not shown",
            "tost_note": "",
        }
    )
    if n >= 2:
        m = float(x.mean())
        half = float(stats.t.ppf(0.5 + confidence / 2, n - 1) * x.std(ddof=1) / math.sqrt(n))
        out.update(
            {
                "mean_ci_low": m - half,
                "mean_ci_high": m + half,
                "relative_error_signed_percent": 100 * (m - target) / target,
                "relative_error_ci_low_percent": 100 * (m - half - target) / target,
                "relative_error_ci_high_percent": 100 * (m + half - target) / target,
            }
        )
    one = tost_one_sample(x, target, margin, alpha)
    out.update(
        {
            "tost_p_lower": one["p_lower"],
            "tost_p_upper": one["p_upper"],
            "tost_p": one["p"],
            "tost_ci_low": one["ci"][0],
            "tost_ci_high": one["ci"][1],
        }
    )
    two = tost_welch(x, labx, margin)
    out.update(
        {
            "tost_welch_p_lower": two["p_lower"],
            "tost_welch_p_upper": two["p_upper"],
            "tost_welch_p": two["p"],
            "tost_welch_df": two["df"],
        }
    )
    if noise_sd is not None and noise_sd > 0:
        sd, src = float(noise_sd), noise_source or "the measured noise"
    elif n >= 2 and x.std(ddof=1) > 0:
        sd, src = float(x.std(ddof=1)), f"the sd of these {n} runs (no noise measured: `rkbcal noise`)"
    else:
        sd, src = math.nan, "none"
    out["power_sd"], out["power_sd_source"] = sd, src
    if math.isfinite(sd):
        out["onesample_power_margin"] = power_ttest_one_sample(n, sd, margin, alpha)
        if n_lab >= 2:
            out["welch_power_margin"] = power_welch(n, sd, n_lab, float(labx.std(ddof=1)), margin, alpha)
        out["tost_power"] = power_tost_one_sample(n, sd, margin, alpha)
        need = tost_sample_size(sd, margin, alpha)
        out["tost_n_needed"] = float(need) if need is not None else math.nan
    out["tost_verdict"] = tost_verdict(out["tost_p"], alpha, margin_percent)
    if out["tost_verdict"] != "not shown":
        out["tost_note"] = (
            f"the {100 * (1 - 2 * alpha):g} % CI of the mean {out['tost_ci_low']:.3f}.."
            f"{out['tost_ci_high']:.3f} lies inside {target:g} ± {margin:.3g} {unit}"
        )
    else:
        need = out["tost_n_needed"]
        if n < 2:
            out["tost_note"] = "too few runs to decide: the TOST needs at least 2 valid runs"
        elif math.isfinite(out["tost_power"]) and out["tost_power"] < POWER_GOAL:
            runs = f"{int(need)}" if math.isfinite(need) else f"more than {MAX_SAMPLE_SIZE}"
            out["tost_note"] = (
                f"too few runs to decide: {n} runs have TOST power {out['tost_power']:.2f} at sd "
                f"{sd:.3g} {unit} ({src}); power {POWER_GOAL:g} needs {runs} runs (if the mean is "
                f"on target)"
            )
        else:
            out["tost_note"] = (
                f"the {100 * (1 - 2 * alpha):g} % CI of the mean {out['tost_ci_low']:.3f}.."
                f"{out['tost_ci_high']:.3f} reaches outside {target:g} ± {margin:.3g} {unit}"
            )
    if n_lab >= 2:
        lab_half = float(stats.t.ppf(0.5 + confidence / 2, n_lab - 1) * labx.std(ddof=1) / math.sqrt(n_lab))
        out["lab_ci_half_width"] = lab_half
    return out


def verdict(p: float, alpha: float) -> str:
    if p is None or not math.isfinite(p):
        return "undetermined (the test statistic is not finite: zero variance?)"
    if p >= alpha:
        return f"no significant difference at alpha={alpha:g} (p={p:.3g})"
    return f"significant difference at alpha={alpha:g} (p={p:.3g})"


def validation_statistics(
    sim: Sequence[float],
    lab: Sequence[float],
    measured_mean: float,
    alpha: float = 0.05,
    readings_source: str = "measured",
    readings_field: str = "lab.repose_angles",
) -> dict:
    """Mean, SD, Eq. 3 relative error and the two t-tests of simulated angles against the lab.

    ``sim``: the valid simulated angles; ``lab``: the lab readings (may be
    empty); ``measured_mean``: the measured angle (the case's mean); ``readings_source``:
    case.READINGS_SOURCES: a Welch test against illustrative readings says so, and is never the verdict.
    Tests that cannot be run give NaN and say why in their verdict. Another response than the angle
    works the same (its values, readings and mean; ``readings_field``: the case field of its readings).
    """
    sim = np.asarray([float(v) for v in sim], dtype=float)
    lab = np.asarray([float(v) for v in lab], dtype=float)
    n, n_lab = int(sim.size), int(lab.size)
    out: dict = {c: math.nan for c in STAT_COLUMNS}
    out.update(
        {
            "n_valid": n,
            "measured_mean": float(measured_mean),
            "n_lab": n_lab,
            "alpha": float(alpha),
            "lab_sd": float(lab.std(ddof=1)) if n_lab > 1 else math.nan,
        }
    )
    if n == 0:
        out.update(
            {
                "welch_verdict": "not run: no valid runs",
                "onesample_verdict": "not run: no valid runs",
                "verdict": "no valid runs",
            }
        )
        return out
    mean = float(sim.mean())
    re = abs(mean - measured_mean) / measured_mean
    out.update(
        {
            "mean_repose_angle": mean,
            "sd_repose_angle": float(sim.std(ddof=1)) if n > 1 else math.nan,
            "relative_error": re,
            "relative_error_percent": 100.0 * re,
        }
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # zero variance: scipy returns nan/inf, we say so
        if n >= 2:
            one = stats.ttest_1samp(sim, measured_mean)
            out.update(
                {"onesample_t": float(one.statistic), "onesample_df": float(n - 1), "onesample_p": float(one.pvalue)}
            )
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
            if readings_source == "illustrative":
                out["welch_verdict"] = f"against ILLUSTRATIVE lab readings, not measured: {out['welch_verdict']}"
        elif readings_source == "published-mean":
            out["welch_verdict"] = "not run: the lab gives a published mean, no readings (lab.readings_source)"
        elif n_lab < 2:
            out["welch_verdict"] = f"not run: the case has {n_lab} lab reading(s) ({readings_field}); needs 2"
        else:
            out["welch_verdict"] = "not run: a t-test needs at least 2 valid runs (got 1)"
    welch_ran = math.isfinite(out["welch_t"]) or out["welch_verdict"].startswith("undetermined")
    if welch_ran and readings_source == "measured":
        out["verdict"] = f"Welch vs lab readings: {out['welch_verdict']}"
    elif n >= 2:
        out["verdict"] = f"one-sample vs measured mean: {out['onesample_verdict']}"
    else:
        out["verdict"] = "not tested: only 1 valid run (t-tests need at least 2)"
    return out


def response_validation(
    runs: pd.DataFrame,
    design: pd.DataFrame,
    case,
    margin_percent: float,
    alpha: float,
    headline: str | None = None,
) -> list:
    """Each response of the case's experiment but the headline (``headline``, None: the first, the angle,
    which has the rest of the stage), at each validated point: n, mean with its 95 % t CI (noise.mean_ci)
    and sd; against the lab's mean of it (case.lab.mean), when there is one, the relative error with its CI
    and the one-sample TOST at the same margin. A response no run read is left out."""
    from .. import experiments
    from .noise import mean_ci

    rows = []
    exp = experiments.of(case)
    skip = exp.first_response.name if headline is None else headline
    for r in exp.responses:
        if r.name == skip or r.name not in runs.columns:
            continue
        target = case.lab.mean(r.name)
        for _, d in design.iterrows():
            mine = runs[(runs["point"] == d["point"]) & (runs["status"] == jobs.VALID)]
            x = pd.to_numeric(mine[r.name], errors="coerce").dropna().to_numpy(dtype=float)
            if not len(x):
                continue
            n = len(x)
            m, lo, hi = mean_ci(x)
            sd = float(x.std(ddof=1)) if n > 1 else math.nan
            row = {"label": d["label"], "response": r.name, "unit": r.unit, "n_valid": n, "mean": m, "sd": sd}
            row.update({"mean_ci_low": lo, "mean_ci_high": hi, "target": target})
            if math.isfinite(target):
                tost = tost_one_sample(x, target, abs(target) * margin_percent / 100.0, alpha)
                row.update(
                    {
                        "relative_error_signed_percent": 100 * (m - target) / target,
                        "relative_error_ci_low_percent": 100 * (lo - target) / target,
                        "relative_error_ci_high_percent": 100 * (hi - target) / target,
                        "margin_percent": margin_percent,
                        "tost_p": tost["p"],
                        "tost_verdict": tost_verdict(tost["p"], alpha, margin_percent),
                    }
                )
            else:
                row["tost_verdict"] = f"not run: the case has no lab reading of {r.name}"
            rows.append(row)
    return rows


def tost_verdict(p: float, alpha: float, margin_percent: float) -> str:
    """The words of a TOST's verdict: shown only when its p is finite and below alpha."""
    return f"equivalent within ±{margin_percent:g} %" if math.isfinite(p) and p < alpha else "not shown"


@dataclass(frozen=True, eq=False)
class ValidateOutput:
    runs: pd.DataFrame
    summary: pd.DataFrame
    measured: float
    case: Case
    render_backend: str | None
    notes: list[str]
    files: dict[str, Path] = field(default_factory=dict)
    response: str = "repose_angle"  # the response tested (--response), whose columns are named after it
    unit: str = "deg"  # its unit


def _optimum_rows(
    workdir: Path, point: str, case, measured: float, resp: Response | None = None
) -> tuple[pd.DataFrame, list[str]]:
    """``measured``: the target the validation compares with (the lab angle or --target); ``resp``: another
    response than the angle (None), whose optimum W/optimize-<name> holds (from W/ccd-<name>'s model)."""
    y, unit, again = ("repose_angle", "deg", "") if resp is None else (resp.name, resp.unit, f" --response {resp.name}")
    folder = "optimize" if resp is None else f"optimize-{y}"
    path = require(workdir / folder / "summary.csv", f"optimize{again}")
    table = read_csv(path, required=("algorithm",))
    symbols = [f.symbol for f in case.factors if f.symbol in table.columns]
    if not symbols:
        raise InputError(
            f"no factor column; allowed: columns named by the case's symbols "
            f"({', '.join(f.symbol for f in case.factors)})",
            file=str(path),
        )
    model = workdir.joinpath(*MODEL_PATH) if resp is None else workdir / f"{MODEL_PATH[0]}-{y}" / MODEL_PATH[1]
    if "model_sha256" in table.columns and model.is_file():
        recorded = {str(v) for v in table["model_sha256"].dropna()}
        if recorded and model_digest(model) not in recorded:
            raise InputError(
                f"stale: computed from another {model}; allowed: rerun `rkbcal optimize{again}`", file=str(path)
            )
    target_col = f"target_{y}" if f"target_{y}" in table.columns else f"measured_{y}"
    rerun = f"rerun `rkbcal optimize{again}` (with the same --target)"
    _check_target(table, target_col, measured, path, "optimised", rerun, unit, again)
    wanted = ["recommended", "gwo", "fpa"] if point == "all" else [point]
    have = list(table["algorithm"].astype(str))
    missing = [w for w in wanted if w not in have]
    if point != "all" and missing:
        raise InputError(
            f"no row with algorithm = {point!r}; allowed: {', '.join(have)}", file=str(path), field="algorithm"
        )
    notes = [f"{path.name} has no {m!r} row; skipped" for m in missing]
    rows = []
    for i, label in enumerate([w for w in wanted if w in have]):
        r = table[table["algorithm"].astype(str) == label].iloc[0]
        rows.append(_design_row(case, r, symbols, i + 1, label, path, y))
    return pd.DataFrame(rows), notes


def _check_target(
    table: pd.DataFrame,
    column: str,
    measured: float,
    path: Path,
    what: str,
    rerun: str,
    unit: str = "deg",
    again: str = "",
) -> None:
    """Refuse a summary made for another target angle than this validation's (``what``: "optimised"...;
    ``unit``: the response's; ``again``: the options of this validation the suggested command repeats)."""
    if column not in table.columns:
        return
    used = pd.to_numeric(table[column], errors="coerce").dropna()
    if len(used) and not np.allclose(used.to_numpy(dtype=float), measured, rtol=0, atol=1e-9):
        raise InputError(
            f"stale: {what} for a target of {float(used.iloc[0]):g} {unit} but this validation's "
            f"target is {measured:g} {unit}; allowed: {rerun}, or "
            f"`rkbcal validate{again} --target {float(used.iloc[0]):g}`",
            file=str(path),
        )


def _design_row(
    case, r: pd.Series, symbols: Sequence[str], number: int, label: str, path: Path, y: str = "repose_angle"
) -> dict:
    """One point of the validation design from a summary row: its factors (finite, physical) and the
    value of ``y`` (the response) predicted there, in the design's ``predicted_repose_angle`` column
    whatever the response (validate names its outputs after it)."""
    values = {s: float(r[s]) for s in symbols}
    bad = [s for s, v in values.items() if not math.isfinite(v)]
    if bad:
        raise InputError(f"row {label!r}: no value", file=str(path), field=bad[0])
    case.point(values)  # physical check: InputError names the factor
    pred = float(r[f"predicted_{y}"]) if f"predicted_{y}" in r.index else math.nan
    return {"point": number, "label": label, **values, "predicted_repose_angle": pred}


def _calibrate_row(
    workdir: Path, case, measured: float, resp: Response | None = None
) -> tuple[pd.DataFrame, list[str]]:
    """The point ``rkbcal calibrate`` chose (its ``best``, whatever its status), as a one-row design;
    ``resp``: another response than the angle (None), checked against calibrate's target of it, if it had one."""
    y, unit, again = ("repose_angle", "deg", "") if resp is None else (resp.name, resp.unit, f" --response {resp.name}")
    path = require(workdir / "calibrate" / "summary.csv", "calibrate")
    table = read_csv(path, required=("status", "factors"))
    r = table.iloc[0]
    symbols = [s for s in str(r["factors"]).split(",") if s]
    known = {f.symbol for f in case.factors}
    bad = [s for s in symbols if s not in known or s not in table.columns]
    if not symbols or bad:
        raise InputError(
            f"factors {str(r['factors'])!r}; allowed: the case's symbols, each with its column",
            file=str(path),
            field="factors",
        )
    _check_target(
        table.iloc[:1], f"measured_{y}", measured, path, "calibrated", "rerun `rkbcal calibrate`", unit, again
    )
    notes = [] if str(r["status"]) == "converged" else [f"calibrate's status is {r['status']}: {r.get('reason', '')}"]
    return pd.DataFrame([_design_row(case, r, symbols, 1, "calibrate", path, y)]), notes


def given_point(case, at: Mapping[str, Any] | Sequence[tuple[str, Any]], point: str = "recommended") -> pd.DataFrame:
    """The one-row design of a point given as factor values (``--set C=0.1338``): the case's
    defaults with these factors, label ``set``, no predicted angle. InputError for an unknown or
    repeated factor (by name or symbol, in a mapping or a sequence of pairs), a value that is not a
    finite number or not physical, or a ``point`` besides."""
    if point != "recommended":
        raise InputError(f"--set gives the point, and so does --point {point}; allowed: one of them", field="--set")
    if not at:
        raise InputError("no factor given; allowed: --set NAME=VALUE with a factor's symbol or name", field="--set")
    values: dict[str, float] = {}
    known = ", ".join(f"{f.symbol} ({f.name})" for f in case.factors)
    for key, v in at.items() if isinstance(at, Mapping) else at:
        f = next((f for f in case.factors if key in (f.symbol, f.name)), None)
        if f is None:
            raise InputError(f"unknown factor {key!r}; allowed: {known}", field="--set")
        if f.symbol in values:
            raise InputError(f"factor {f.symbol} given twice; allowed: each factor once", field="--set")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(f"value {v!r} of {key} is not a finite number; allowed: a number", field="--set")
        values[f.symbol] = float(v)
    case.point(values)  # physical check: InputError names the factor
    symbols = [f.symbol for f in case.factors if f.symbol in values]
    row = {"point": 1, "label": "set", **{s: values[s] for s in symbols}, "predicted_repose_angle": math.nan}
    return pd.DataFrame([row])


def validate(
    workdir: str | Path,
    case: str | Path | None = None,
    *,
    runner: Runner | None = None,
    point: str = "recommended",
    repeats: int | None = None,
    alpha: float | None = None,
    render: bool = True,
    target: float | None = None,
    margin_percent: float = DEFAULT_MARGIN_PERCENT,
    first_seed: int = 0,
    at: Mapping[str, Any] | Sequence[tuple[str, Any]] | None = None,
    response: str | None = None,
) -> ValidateOutput:
    """Run the validate stage on W (see the module docstring).

    ``case``: a case file for a W without one (None: W's case); ``runner``: the run context
    (None: :class:`rkbcal.run.runner.Runner` with the library's defaults).

    ``target``: the angle to validate against instead of the lab's (deg, as ``optimize --target``);
    ``margin_percent``: the TOST's equivalence margin, percent of the target; ``first_seed``: the
    runs' seeds start here (fresh seeds at a point that calibrate, say, already ran from seed 0);
    ``at``: factor values (symbol or name -> value, or such pairs) to validate instead of a stage's point, the other
    factors at the case defaults (``point`` must then be left at its default).

    ``response``: the response tested (None: the experiment's first, the angle, into W/validate). Another
    is tested the same way at the optimum of its own surface (W/optimize-<response>, or --point calibrate,
    or ``at``) against the lab's mean of it (or ``target``, in its unit) and its lab readings, into
    W/validate-<response>, the columns and keys named after the angle named after it; the angle is then
    one of the other responses (responses.csv)."""
    from .. import render as render_mod
    from .noise import noise_level

    if point not in POINTS:
        raise InputError(f"unknown point {point!r}; allowed: {', '.join(POINTS)}", field="--point")
    if repeats is not None and repeats < 1:
        raise InputError(f"value {repeats} is out of range; allowed: >= 1", field="--repeats")
    w = Path(workdir)
    case, notes = stage_case(w, case)
    resp, folder = stage_response(case, response, STAGE)
    first = folder == STAGE
    other = None if first else resp  # another response than the angle
    y, unit = ("repose_angle", "deg") if first else (resp.name, resp.unit)
    measured = validation_target(case, other, target)
    if not (isinstance(margin_percent, (int, float)) and math.isfinite(margin_percent) and 0 < margin_percent < 100):
        raise InputError(
            f"value {margin_percent!r} is out of range; allowed: a margin in (0, 100) percent", field="--margin"
        )
    alpha = float(case.run.alpha if alpha is None else alpha)
    if not 0.0 < alpha < 1.0:
        raise InputError(f"value {alpha:g} is out of range; allowed: (0, 1)", field="--alpha")
    more: list[str] = []
    if at is not None:
        design = given_point(case, at, point)
        point = "set"
    elif point == "calibrate":
        design, more = _calibrate_row(w, case, measured, other)
    else:
        design, more = _optimum_rows(w, point, case, measured, other)
    notes += more
    symbols = [c for c in design.columns if c not in ("point", "label", "predicted_repose_angle")]
    n_rep = int(repeats or case.run.repeats)
    if n_rep < 2:
        notes.append(f"{n_rep} repeat per point: the t-tests need at least 2 valid runs")

    runs = runner_for(w, runner).run_points(
        case, design[["point", *symbols]], stage=STAGE, repeats=n_rep, first_seed=first_seed
    )
    labels = dict(zip(design["point"], design["label"]))
    runs.insert(0, "label", runs["point"].map(labels))
    out = stage_dir(w, folder)
    paths = {"runs": out / "runs.csv", "summary": out / "summary.csv", "report": out / "validate.json"}
    atomic_write_csv(paths["runs"], runs)  # the record of what ran, even if nothing came out valid
    for f in failed_runs(runs):
        notes.append(f"{labels[f['point']]} seed {f['seed']}: {f['status']} {f['message']} (job {f['job_id']})")
    valid_runs(runs, str(paths["runs"]), y)  # all failed: InputError naming the first failures

    lab = case.lab.readings(y) if target is None else ()  # --target: no lab readings to compare
    if lab and case.lab.readings_source == "illustrative":
        notes.append(
            f"the case's {len(lab)} lab readings are ILLUSTRATIVE, not measured (lab.readings_source): the Welch "
            f"tests against them are labelled so and are not the verdict"
        )
    level = noise_level(case, w) if first else noise_level(case, w, response=y)
    readings_field = case.lab.fields(y)[0]
    rows, panels = [], []
    for _, d in design.iterrows():
        mine = runs[runs["point"] == d["point"]]
        ok = mine[read_ok(mine)] if first else mine[read_ok(mine, y)]
        angles = ok[y].to_numpy(dtype=float)  # the values of the response (the angles by default)
        st = validation_statistics(angles, lab, measured, alpha, case.lab.readings_source, readings_field)
        st.update(
            equivalence_statistics(
                angles,
                lab,
                measured,
                margin_percent=margin_percent,
                alpha=alpha,
                noise_sd=level.sd if level else None,
                noise_source=(
                    f"{level.source} ({level.n} runs, 95 % CI {level.ci[0]:.3g}..{level.ci[1]:.3g} {level.unit})"
                    if level and level.n
                    else level.source
                    if level
                    else ""
                ),
                unit=unit,
            )
        )
        rep = None
        if len(ok):
            rep = ok.iloc[int(np.argmin(np.abs(ok[y].to_numpy(dtype=float) - st["mean_repose_angle"])))]
        row = {
            "label": d["label"],
            "measurand": case.lab.measurand,
            **{s: d[s] for s in symbols},
            "predicted_repose_angle": d["predicted_repose_angle"],
            "n_runs": int(len(mine)),
            "n_failed": int(len(mine) - len(ok)),
            **st,
            "representative_job_id": rep["job_id"] if rep is not None else None,
            "representative_seed": int(rep["seed"]) if rep is not None else None,
            "representative_repose_angle": float(rep[y]) if rep is not None else math.nan,
        }
        rows.append(row if first else _named_after(row, resp))
        if rep is not None:
            dump = jobs.job_dir(w, rep["job_id"]) / rcm.FINAL_DUMP
            shown = ", ".join(f"{s}={d[s]:.4g}" for s in symbols)
            if first:
                sd = f" ± {st['sd_repose_angle']:.2f}" if math.isfinite(st["sd_repose_angle"]) else ""
                title = (
                    f"{d['label']} ({shown}): seed {int(rep['seed'])} {float(rep['repose_angle']):.1f}°; "
                    f"mean of {st['n_valid']} {st['mean_repose_angle']:.1f}{sd}° vs lab {measured:g}°"
                )
            else:  # the pile of the run nearest the response's mean; no lab angle to draw on it
                sd = f" ± {st['sd_repose_angle']:.3g}" if math.isfinite(st["sd_repose_angle"]) else ""
                title = (
                    f"{d['label']} ({shown}): seed {int(rep['seed'])} {y} {float(rep[y]):.4g} {unit}; "
                    f"mean of {st['n_valid']} {st['mean_repose_angle']:.4g}{sd} {unit} vs lab {measured:g} {unit}"
                )
            panels.append(render_mod.PilePanel(dump, title, measured if first else None))
    others = response_validation(runs, design, case, margin_percent, alpha, None if first else y)
    if others:
        paths["responses"] = out / "responses.csv"
        atomic_write_csv(paths["responses"], pd.DataFrame(others))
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
    atomic_write_json(
        paths["report"],
        {
            "stage": STAGE,
            "point": point,
            "repeats": n_rep,
            "first_seed": int(first_seed),
            "alpha": alpha,
            **({} if first else {"response": y, "unit": unit}),
            f"measured_{y}": measured,
            f"target_{y}": measured,
            "target_source": "--target" if target is not None else "lab",
            "margin_percent": margin_percent,
            "noise": (
                {
                    "sd": level.sd,
                    "sd_ci": list(level.ci),
                    "n": level.n,
                    "source": level.source,
                    **({} if first else {"unit": level.unit}),
                }
                if level
                else None
            ),
            "equivalence": {
                "test": "one-sample TOST of the simulated mean against the target, margin +- margin_percent of it "
                "(the verdict); Welch two-sample TOST against the lab readings beside it",
                "power": "of the t-tests to detect a difference of the margin, and of the TOST (true mean on "
                "target), at the measured noise sd (else the runs' own sd)",
                "points": {
                    r["label"]: {
                        k: r[k]
                        for k in (
                            "tost_p",
                            "tost_welch_p",
                            "tost_verdict",
                            "tost_note",
                            "tost_n_needed",
                            "mean_ci_low",
                            "mean_ci_high",
                        )
                    }
                    for r in rows
                },
            },
            "measurand": case.lab.measurand,
            "measurand_label": case.lab.measurand_label,
            "lab_readings": list(lab),
            "lab_readings_source": case.lab.readings_source if target is None else "--target",
            "render_backend": backend,
            "representative_run": f"the valid run whose {'angle' if first else y} is nearest the mean of its point's "
            "repeats",
            "responses": others,
            "notes": notes,
        },
    )
    atomic_write_csv(paths["summary"], summary)
    return ValidateOutput(runs, summary, measured, case, backend, notes, paths, y, unit)


def validation_target(case: Case, resp: Response | None, target: object = None) -> float:
    """The value a validation tests against: ``target`` (--target) if given, else the lab's mean.

    ``resp`` None: the angle (check_target's (0, 90) deg, else lab.repose_angle_mean); another response:
    ``target`` a finite number inside the response's ``allowed`` interval and above 0 (the relative error
    divides by it), else the lab's mean of it, which missing is one line naming its [lab] field."""
    if resp is None:
        return check_target(target) if target is not None else measured_angle(case)
    if target is None:
        return lab_value(case, resp, " or --target")
    return check_target(target, response=resp)


# the summary's columns named after the angle, for another response (its name in their place)
_ANGLE_COLUMNS = (
    "predicted_repose_angle",
    "mean_repose_angle",
    "sd_repose_angle",
    "target_repose_angle",
    "representative_repose_angle",
)


def _named_after(row: dict, resp: Response) -> dict:
    """A summary row of another response than the angle: the columns named after the angle named after it,
    ``margin_deg`` as ``margin`` (in its unit), and its ``response`` and ``unit`` after the label."""
    out: dict[str, Any] = {}
    for k, v in row.items():
        out[k.replace("repose_angle", resp.name) if k in _ANGLE_COLUMNS else "margin" if k == "margin_deg" else k] = v
        if k == "label":
            out.update({"response": resp.name, "unit": resp.unit})
    return out
