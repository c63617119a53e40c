"""Response-surface statistics (paper section 3.3): screening ANOVA and quadratic fit.

* :func:`main_effects_anova` -- first-order model of a two-level screening
  design (Plackett-Burman, paper Table 4 / Figure 11).
* :func:`fit_quadratic` -- full second-order model of a CCD (paper Eq. 4) with
  ANOVA, lack of fit, PRESS and canonical analysis.

Both work in coded units (see :mod:`rkbcal.stats.designs`).  Sums of squares per
term are *partial* (Type III: each term adjusted for every other term in the
model), as Design-Expert reports them; for an orthogonal design they equal
the sequential ones.  Everything is computed with statsmodels OLS; functions
take DataFrames and return dataclasses and DataFrames, no I/O.

Where coded values come from
----------------------------
For each symbol ``S``: a ``S_coded`` column if the frame has one (it holds the
design's exact intent, e.g. alpha = 1.414 where a table prints rounded
natural values); otherwise the natural ``S`` column coded with the given
factor spec.  :func:`main_effects_anova` can also code a natural column from
its own min/max, since a two-level design's extremes are its low/high levels.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
import statsmodels.api as sm
from scipy import stats

from ..errors import InputError
from ..util import clean_json
from .designs import Factor, as_factors, coded_column

__all__ = [
    "ScreeningResult",
    "main_effects_anova",
    "significant",
    "QuadraticModel",
    "Canonical",
    "FitStatistics",
    "fit_quadratic",
    "quadratic_terms",
    "eval_polynomial",
    "min_points_quadratic",
]

ANOVA_COLUMNS = ("sum_sq", "df", "mean_sq", "F", "p")
_LEVEL_TOL = 1e-9


# --------------------------------------------------------------------------- helpers


def _response(df: pd.DataFrame, response: str) -> np.ndarray:
    if response not in df.columns:
        raise InputError(f"missing response column {response!r}; have {list(df.columns)}", field=response)
    y = pd.to_numeric(df[response], errors="coerce").to_numpy(dtype=float)
    bad = np.flatnonzero(~np.isfinite(y))
    if bad.size:
        raise InputError(f"non-numeric or missing response in row(s) {[int(i) + 1 for i in bad[:10]]}", field=response)
    return y


class ConstantResponse(InputError):
    """Every observation of the response is the same: there is no variation to fit (the
    sums of squares would be rounding noise, some of them negative)."""


def check_varying(df: pd.DataFrame, response: str = "repose_angle") -> None:
    """ConstantResponse when every value of the response is the same (external results:
    a file like that is bad input; the fits themselves accept it, with zero sums of squares)."""
    y = _response(df, response)
    spread = float(np.max(y) - np.min(y)) if len(y) else 0.0
    if len(y) > 1 and spread <= 1e-9 * max(1.0, float(np.max(np.abs(y)))):
        raise ConstantResponse(
            f"all {len(y)} values are {float(y[0]):g}: a constant response has no effects to "
            f"fit; allowed: results whose {response} varies",
            field=response,
        )


def _coded_from_frame(
    df: pd.DataFrame, symbols: Sequence[str], factors: Mapping[str, Factor] | None, from_range: bool
) -> np.ndarray:
    cols = []
    for s in symbols:
        if coded_column(s) in df.columns:
            cols.append(df[coded_column(s)].to_numpy(dtype=float))
        elif s in df.columns and factors is not None and s in factors:
            cols.append(factors[s].to_coded(df[s].to_numpy(dtype=float)))
        elif s in df.columns and from_range:
            v = df[s].to_numpy(dtype=float)
            lo, hi = float(np.min(v)), float(np.max(v))
            if not hi > lo:
                raise InputError(f"factor column has a single level {lo}; cannot code it", field=s)
            cols.append((v - (lo + hi) / 2) / ((hi - lo) / 2))
        else:
            raise InputError(
                f"no column {coded_column(s)!r} or {s!r} (with a factor spec) for factor {s}; have {list(df.columns)}",
                field=s,
            )
    x = np.column_stack(cols)
    if not np.all(np.isfinite(x)):
        raise InputError("non-numeric or missing factor values")
    return x


def _factor_map(factors) -> dict[str, Factor] | None:
    if factors is None:
        return None
    return {f.symbol: f for f in as_factors(factors)}


def _groups(x: np.ndarray, decimals: int = 6) -> np.ndarray:
    """Index of the distinct design point each row belongs to (replicates share one)."""
    key = np.round(x, decimals) + 0.0  # + 0.0 folds -0.0 into 0.0
    _, inverse = np.unique(key, axis=0, return_inverse=True)
    return inverse.ravel()


def _pure_error(y: np.ndarray, groups: np.ndarray) -> tuple[float, int]:
    ss, n_groups = 0.0, 0
    for g in np.unique(groups):
        yg = y[groups == g]
        ss += float(np.sum((yg - yg.mean()) ** 2))
        n_groups += 1
    return ss, len(y) - n_groups


def _f_row(ss: float, df: int, mse: float, df_resid: int) -> dict[str, float]:
    ss = max(float(ss), 0.0)  # a sum of squares; a difference of two may come out -1e-30
    ms = ss / df if df > 0 else math.nan
    if df > 0 and df_resid > 0 and mse > 0:
        f = ms / mse
        p = float(stats.f.sf(f, df, df_resid))
    else:
        f = p = math.nan
    return {"sum_sq": ss, "df": df, "mean_sq": ms, "F": f, "p": p}


def _plain_row(ss: float, df: int) -> dict[str, float]:
    ss = max(float(ss), 0.0)  # as in _f_row
    return {"sum_sq": ss, "df": df, "mean_sq": ss / df if df > 0 else math.nan, "F": math.nan, "p": math.nan}


def _lof_rows(sse: float, df_resid: int, ss_pe: float, df_pe: int) -> dict[str, dict[str, float]]:
    """Split the residual into lack of fit and pure error.

    Without replicates (df_pe = 0) all of the residual is lack of fit but it
    cannot be tested: F and p are NaN.  Likewise when df_lof = 0.
    """
    df_lof = df_resid - df_pe
    if df_pe > 0 and df_lof > 0:
        lof = _f_row(sse - ss_pe, df_lof, ss_pe / df_pe, df_pe)
    else:
        lof = _plain_row(sse - ss_pe, df_lof)
    return {"Lack of Fit": lof, "Pure Error": _plain_row(ss_pe, df_pe)}


def _anova_frame(rows: Mapping[str, Mapping[str, float]]) -> pd.DataFrame:
    out = pd.DataFrame.from_dict(rows, orient="index")[list(ANOVA_COLUMNS)]
    out["df"] = out["df"].astype(int)
    out.index.name = "source"
    return out


# --------------------------------------------------------------------------- screening


@dataclass(frozen=True, eq=False)
class ScreeningResult:
    """First-order (main-effects) analysis of a two-level screening design.

    ``effects`` (index: symbol, in input order) has ``coefficient`` (coded,
    per unit), ``effect`` (= 2 x coefficient: mean change from low to high),
    ``se``, ``t`` (standardised effect, for the Pareto chart), ``sum_sq``,
    ``df``, ``mean_sq``, ``F`` (= t^2), ``p`` and ``rank`` (1 = largest |t|).

    ``anova`` (index: source) has rows ``Model``, each symbol, ``Curvature``
    (only when centre runs are present and were separated), ``Residual``,
    ``Lack of Fit`` / ``Pure Error`` (only with replicated points) and
    ``Cor Total``; columns ``sum_sq, df, mean_sq, F, p``.

    ``r2``/``adj_r2`` are of the first-order model, on the total sum of
    squares less the curvature SS when curvature was separated.
    """

    response: str
    symbols: tuple[str, ...]
    intercept: float
    effects: pd.DataFrame
    anova: pd.DataFrame
    df_resid: int
    mse: float
    n_runs: int
    n_center: int
    curvature: bool
    r2: float
    adj_r2: float

    @property
    def pareto_order(self) -> list[str]:
        """Symbols by decreasing |standardised effect|."""
        return list(self.effects.sort_values("rank").index)

    def anova_frame(self) -> pd.DataFrame:
        return self.anova.copy()


def main_effects_anova(
    df: pd.DataFrame,
    symbols: Sequence[str],
    response: str = "repose_angle",
    *,
    factors=None,
    curvature: bool = True,
    snap: float = 0.05,
) -> ScreeningResult:
    """Main-effects ANOVA of a screening design (Design-Expert style, paper Table 4).

    ``df`` holds one row per run (repeats of a design point are separate rows).
    Coded values come from ``<S>_coded`` columns, else natural ``S`` columns
    coded with ``factors`` (specs), else coded from each column's own min/max.

    ``snap``: coded values within ``snap`` of -1, 0 or +1 are set to that
    level.  Screening runs are at those levels by construction; published
    tables round natural values (paper Table 3 prints F's centre 0.405 as 0.4,
    i.e. coded -0.027), which would otherwise leak into every estimate.
    Use ``snap=0`` to disable.

    ``curvature``: when there are centre runs, fit an extra centre-indicator
    term and report it as a ``Curvature`` row (1 df) outside the residual, as
    Design-Expert does; this is what gives Table 4 its 3 residual df.
    """
    symbols = tuple(symbols)
    if not symbols:
        raise InputError("need at least one factor symbol")
    y = _response(df, response)
    x = _coded_from_frame(df, symbols, _factor_map(factors), from_range=True)
    if snap > 0:
        for level in (-1.0, 0.0, 1.0):
            x[np.abs(x - level) <= snap] = level
    n, k = x.shape
    centre = np.all(np.abs(x) <= _LEVEL_TOL, axis=1)
    n_center = int(centre.sum())
    use_curv = bool(curvature and 0 < n_center < n and n - (k + 2) >= 1)
    n_params = k + 1 + int(use_curv)
    if n - n_params < 1:
        raise InputError(
            f"main-effects model of {k} factors needs at least {k + 2} runs "
            f"(to leave one residual degree of freedom); got {n}"
        )
    groups = _groups(x)
    n_points = len(np.unique(groups))
    if n_points < k + 1:
        raise InputError(
            f"main-effects model of {k} factors needs at least {k + 1} distinct design points; got {n_points}"
        )

    names = ["Intercept", *symbols] + (["Curvature"] if use_curv else [])
    cols = [np.ones(n), *x.T] + ([centre.astype(float)] if use_curv else [])
    design = pd.DataFrame(np.column_stack(cols), columns=names)
    if np.linalg.matrix_rank(design.to_numpy()) < design.shape[1]:
        raise InputError(f"screening design cannot separate the effects of {list(symbols)} (rank-deficient)")
    fit = sm.OLS(y, design).fit()
    sse, df_resid, mse = float(fit.ssr), int(round(fit.df_resid)), float(fit.mse_resid)
    sst = float(np.sum((y - y.mean()) ** 2))

    rows: dict[str, dict[str, float]] = {}
    # Model SS: what the k factor columns explain beyond intercept (+ curvature).
    reduced = sm.OLS(y, design[["Intercept"] + (["Curvature"] if use_curv else [])]).fit()
    rows["Model"] = _f_row(float(reduced.ssr) - sse, k, mse, df_resid)
    eff = {}
    for s in symbols:
        t = float(fit.tvalues[s])
        ss = t * t * mse  # partial SS = b^2 / (X'X)^-1_jj
        row = _f_row(ss, 1, mse, df_resid)
        rows[s] = row
        b = float(fit.params[s])
        eff[s] = {"coefficient": b, "effect": 2 * b, "se": float(fit.bse[s]), "t": t, **row}
    if use_curv:
        t = float(fit.tvalues["Curvature"])
        rows["Curvature"] = _f_row(t * t * mse, 1, mse, df_resid)
    rows["Residual"] = _plain_row(sse, df_resid)
    ss_pe, df_pe = _pure_error(y, groups)
    if df_pe > 0:
        rows.update(_lof_rows(sse, df_resid, ss_pe, df_pe))
    rows["Cor Total"] = _plain_row(sst, n - 1)

    effects = pd.DataFrame.from_dict(eff, orient="index")
    effects["df"] = effects["df"].astype(int)
    order = np.argsort(-np.abs(effects["t"].to_numpy()), kind="stable")
    ranks = np.empty(k, dtype=int)
    ranks[order] = np.arange(1, k + 1)
    effects["rank"] = ranks
    effects.index.name = "symbol"

    # R^2 on the total adjusted for curvature (Design-Expert): curvature is
    # neither explained by the first-order model nor residual noise.
    base = sst - (rows["Curvature"]["sum_sq"] if use_curv else 0.0)
    df_base = n - 1 - int(use_curv)
    r2 = rows["Model"]["sum_sq"] / base if base > 0 else math.nan
    adj = 1 - mse / (base / df_base) if base > 0 else math.nan
    return ScreeningResult(
        response=response,
        symbols=symbols,
        intercept=float(fit.params["Intercept"]),
        effects=effects,
        anova=_anova_frame(rows),
        df_resid=df_resid,
        mse=mse,
        n_runs=n,
        n_center=n_center,
        curvature=use_curv,
        r2=r2,
        adj_r2=adj,
    )


def significant(result: ScreeningResult, alpha: float = 0.05) -> list[str]:
    """Symbols with p < alpha, most significant first."""
    eff = result.effects.sort_values("rank")
    return [s for s, p in eff["p"].items() if p < alpha]


# --------------------------------------------------------------------------- quadratic model


def quadratic_terms(symbols: Sequence[str]) -> list[str]:
    """Term names of the full second-order model: Intercept, A, B, A:B, A^2, B^2."""
    symbols = list(symbols)
    inter = [f"{a}:{b}" for i, a in enumerate(symbols) for b in symbols[i + 1 :]]
    return ["Intercept", *symbols, *inter, *[f"{s}^2" for s in symbols]]


def min_points_quadratic(k: int) -> int:
    """Parameters of a full quadratic in k factors, (k+1)(k+2)/2: the minimum distinct points."""
    return (k + 1) * (k + 2) // 2


_TERM = re.compile(r"^(?:Intercept|(\w+?)\^2|(\w+):(\w+)|(\w+))$")


def _term_columns(values: Mapping[str, np.ndarray], terms: Sequence[str], n: int) -> np.ndarray:
    cols = []
    for term in terms:
        m = _TERM.match(term)
        if m is None:
            raise InputError(f"unknown model term {term!r}")
        sq, a, b, lin = m.groups()
        if term == "Intercept":
            cols.append(np.ones(n))
        elif sq is not None:
            cols.append(values[sq] ** 2)
        elif a is not None:
            cols.append(values[a] * values[b])
        else:
            cols.append(values[lin])
    return np.column_stack(cols)


def eval_polynomial(coefficients: Mapping[str, float], values) -> np.ndarray:
    """Evaluate a polynomial given as {term: coefficient} at points.

    ``values`` is a DataFrame or a mapping symbol -> array; the units must
    match the coefficients' (coded or natural).
    """
    terms = list(coefficients)
    vals = {str(k): np.atleast_1d(np.asarray(v, dtype=float)) for k, v in values.items()}
    n = len(next(iter(vals.values())))
    X = _term_columns(vals, terms, n)
    return X @ np.array([coefficients[t] for t in terms], dtype=float)


def _b_matrix(beta: Mapping[str, float], symbols: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """First-order vector b and symmetric second-order matrix B: y = b0 + b'x + x'Bx."""
    k = len(symbols)
    b = np.array([beta[s] for s in symbols])
    B = np.zeros((k, k))
    for i, si in enumerate(symbols):
        B[i, i] = beta[f"{si}^2"]
        for j in range(i + 1, k):
            B[i, j] = B[j, i] = beta[f"{si}:{symbols[j]}"] / 2.0
    return b, B


def _coded_to_natural_beta(beta: np.ndarray, terms: Sequence[str], factors: Sequence[Factor]) -> np.ndarray:
    """Exact algebraic re-expression of the coded polynomial in natural units.

    With x = S X + t (S = diag(1/half_range), t = -centre/half_range):
    b0 + b'x + x'Bx = (b0 + b't + t'Bt) + (S b + 2 S B t)'X + X'(S B S)X.
    """
    symbols = [f.symbol for f in factors]
    coef = dict(zip(terms, beta))
    b, B = _b_matrix(coef, symbols)
    s = np.array([1.0 / f.half_range for f in factors])
    t = np.array([-f.centre / f.half_range for f in factors])
    b0 = coef["Intercept"] + b @ t + t @ B @ t
    lin = s * b + 2 * s * (B @ t)
    quad = (s[:, None] * B) * s[None, :]
    out = {"Intercept": b0}
    for i, si in enumerate(symbols):
        out[si] = lin[i]
        out[f"{si}^2"] = quad[i, i]
        for j in range(i + 1, len(symbols)):
            out[f"{si}:{symbols[j]}"] = 2 * quad[i, j]
    return np.array([out[term] for term in terms])


def _conversion_matrix(terms: Sequence[str], factors: Sequence[Factor]) -> np.ndarray:
    """M with beta_natural = M beta_coded (the map is linear in the coefficients)."""
    p = len(terms)
    return np.column_stack([_coded_to_natural_beta(np.eye(p)[:, j], terms, factors) for j in range(p)])


def _coef_table(est: np.ndarray, cov: np.ndarray, terms: Sequence[str], df_resid: int) -> pd.DataFrame:
    se = np.sqrt(np.clip(np.diag(cov), 0, None))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(se > 0, est / se, np.nan)
    p = 2 * stats.t.sf(np.abs(t), df_resid) if df_resid > 0 else np.full(len(terms), np.nan)
    out = pd.DataFrame({"estimate": est, "se": se, "t": t, "p": p}, index=list(terms))
    out.index.name = "term"
    return out


@dataclass(frozen=True)
class FitStatistics:
    """Summary statistics of a quadratic fit (Design-Expert "fit statistics")."""

    n_obs: int
    n_points: int  # distinct design points
    n_params: int
    df_resid: int
    std_dev: float  # root mean squared error
    mean: float
    cv_percent: float
    r2: float
    adj_r2: float
    pred_r2: float  # 1 - PRESS / SS_total
    press: float
    adeq_precision: float  # (max yhat - min yhat) / sqrt(p * MSE / n); > 4 is adequate
    model_F: float
    model_p: float
    lack_of_fit_F: float
    lack_of_fit_p: float
    df_lack_of_fit: int
    df_pure_error: int


@dataclass(frozen=True)
class Canonical:
    """Canonical analysis in coded units, as R's ``rsm`` summary.

    ``stationary_coded``/``stationary_natural``: symbol -> value (NaN for a
    ridge, i.e. singular B); ``eigenvalues`` in decreasing order and
    ``eigenvectors`` (rows: symbols, columns: ``v1``.. matching eigenvalues);
    ``nature``: ``"minimum"``, ``"maximum"``, ``"saddle"`` or ``"ridge"``.
    """

    stationary_coded: dict[str, float]
    stationary_natural: dict[str, float]
    predicted: float
    distance_coded: float  # from the design centre, coded units
    eigenvalues: np.ndarray
    eigenvectors: pd.DataFrame
    nature: str


@dataclass(frozen=True, eq=False)
class QuadraticModel:
    """Full second-order response surface fitted in coded units.

    ``coef_coded`` / ``coef_natural``: DataFrames indexed by term (``Intercept``,
    ``C``, ``D``, ``C:D``, ``C^2``, ``D^2``) with ``estimate, se, t, p``.
    The natural table is the exact re-expression of the coded polynomial (and
    of its covariance), identical to an OLS refit on natural values.
    ``anova``: partial (Type III) SS per term, ``Model``, ``Residual``,
    ``Lack of Fit``, ``Pure Error``, ``Cor Total``.
    ``observations``: the fitted data (natural, ``_coded``, response,
    ``fitted``, ``residual``, ``leverage``).
    """

    factors: tuple[Factor, ...]
    response: str
    terms: tuple[str, ...]
    coef_coded: pd.DataFrame
    coef_natural: pd.DataFrame
    cov_coded: np.ndarray
    anova: pd.DataFrame
    statistics: FitStatistics
    canonical: Canonical
    observations: pd.DataFrame
    results: Any = field(default=None, repr=False)  # statsmodels results; not serialised

    @property
    def symbols(self) -> list[str]:
        return [f.symbol for f in self.factors]

    @property
    def coefficients(self) -> dict[str, float]:
        """Coded-unit coefficients keyed by term."""
        return {k: float(v) for k, v in self.coef_coded["estimate"].items()}

    @property
    def coefficients_natural(self) -> dict[str, float]:
        return {k: float(v) for k, v in self.coef_natural["estimate"].items()}

    def _points(self, values, suffix: str) -> dict[str, np.ndarray]:
        if isinstance(values, pd.DataFrame):
            out = {}
            for s in self.symbols:
                col = s + suffix if s + suffix in values.columns else s
                if col not in values.columns:
                    raise InputError(f"missing column {s + suffix!r}; have {list(values.columns)}", field=s)
                out[s] = values[col].to_numpy(dtype=float)
            return out
        if isinstance(values, Mapping):
            return {s: np.atleast_1d(np.asarray(values[s], dtype=float)) for s in self.symbols}
        arr = np.atleast_2d(np.asarray(values, dtype=float))
        if arr.shape[1] != len(self.factors):
            raise InputError(f"expected {len(self.factors)} columns ({self.symbols}), got shape {arr.shape}")
        return {s: arr[:, j] for j, s in enumerate(self.symbols)}

    def predict_coded(self, coded) -> np.ndarray:
        """Predict at coded points: DataFrame (``S_coded`` or ``S`` columns), mapping or (n, k) array."""
        vals = self._points(coded, "_coded")
        return eval_polynomial(self.coefficients, vals)

    def predict(self, natural) -> np.ndarray:
        """Predict at natural points: DataFrame (``S`` columns), mapping or (n, k) array in factor order."""
        vals = self._points(natural, "")
        coded = {f.symbol: f.to_coded(vals[f.symbol]) for f in self.factors}
        return eval_polynomial(self.coefficients, coded)

    def anova_frame(self) -> pd.DataFrame:
        return self.anova.copy()

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (NaN -> None); :meth:`from_dict` restores the model."""
        return clean_json(
            {
                "kind": "quadratic_rsm",
                "response": self.response,
                "factors": [
                    {
                        "symbol": f.symbol,
                        "name": f.name,
                        "low": f.low,
                        "high": f.high,
                        "unit": f.unit,
                        "centre": f.centre,
                        "half_range": f.half_range,
                    }
                    for f in self.factors
                ],
                "terms": list(self.terms),
                "coefficients": {"coded": self.coefficients, "natural": self.coefficients_natural},
                "coefficient_tables": {
                    "coded": self.coef_coded.to_dict(orient="index"),
                    "natural": self.coef_natural.to_dict(orient="index"),
                },
                "cov_coded": self.cov_coded.tolist(),
                "anova": self.anova.reset_index().to_dict(orient="records"),
                "statistics": self.statistics.__dict__,
                "canonical": {
                    "stationary_coded": self.canonical.stationary_coded,
                    "stationary_natural": self.canonical.stationary_natural,
                    "predicted": self.canonical.predicted,
                    "distance_coded": self.canonical.distance_coded,
                    "eigenvalues": self.canonical.eigenvalues.tolist(),
                    "eigenvectors": self.canonical.eigenvectors.to_dict(orient="index"),
                    "nature": self.canonical.nature,
                },
                "observations": self.observations.to_dict(orient="list"),
            }
        )

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> QuadraticModel:
        d = _unclean(d)
        factors = tuple(Factor(f["symbol"], f["name"], f["low"], f["high"], f.get("unit", "")) for f in d["factors"])
        terms = tuple(d["terms"])

        def table(key):
            t = pd.DataFrame.from_dict(d["coefficient_tables"][key], orient="index").loc[list(terms)]
            t.index.name = "term"
            return t[["estimate", "se", "t", "p"]].astype(float)

        anova = pd.DataFrame(d["anova"]).set_index("source")[list(ANOVA_COLUMNS)]
        anova["df"] = anova["df"].astype(int)
        can = d["canonical"]
        vec = pd.DataFrame.from_dict(can["eigenvectors"], orient="index").astype(float)
        vec.index.name = "symbol"
        canonical = Canonical(
            stationary_coded={k: float(v) for k, v in can["stationary_coded"].items()},
            stationary_natural={k: float(v) for k, v in can["stationary_natural"].items()},
            predicted=float(can["predicted"]),
            distance_coded=float(can["distance_coded"]),
            eigenvalues=np.array(can["eigenvalues"], dtype=float),
            eigenvectors=vec,
            nature=can["nature"],
        )
        return cls(
            factors=factors,
            response=d["response"],
            terms=terms,
            coef_coded=table("coded"),
            coef_natural=table("natural"),
            cov_coded=np.array(d["cov_coded"], dtype=float),
            anova=anova,
            statistics=FitStatistics(**d["statistics"]),
            canonical=canonical,
            observations=pd.DataFrame(d["observations"]),
        )


def _unclean(obj):
    """Inverse of util.clean_json for numbers: None -> NaN."""
    if isinstance(obj, Mapping):
        return {k: _unclean(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_unclean(v) for v in obj]
    return math.nan if obj is None else obj


def stationary(b: np.ndarray, B: np.ndarray) -> tuple[str, np.ndarray, np.ndarray, np.ndarray]:
    """The canonical analysis of y = b0 + b'x + x'Bx (coded units), the one rule for every stage:
    (nature, stationary point, eigenvalues in decreasing order, their eigenvectors as columns).

    ``nature``: "minimum" (every eigenvalue positive), "maximum" (every one negative), "saddle", or "ridge"
    when an eigenvalue is zero within 1e-10 of the largest one's size: no unique stationary point (NaNs)."""
    lam, vec = np.linalg.eigh(B) if B.size else (np.empty(0), np.empty((0, 0)))
    order = np.argsort(-lam)  # decreasing, as rsm prints them
    lam, vec = lam[order], vec[:, order]
    scale = max(float(np.max(np.abs(lam))) if lam.size else 0.0, 1e-300)
    if not lam.size or np.any(np.abs(lam) <= 1e-10 * scale) or np.all(lam == 0):
        return "ridge", np.full(len(b), math.nan), lam, vec
    xs = -0.5 * np.linalg.solve(B, b)
    return ("minimum" if np.all(lam > 0) else "maximum" if np.all(lam < 0) else "saddle"), xs, lam, vec


def _canonical(beta: Mapping[str, float], factors: Sequence[Factor]) -> Canonical:
    symbols = [f.symbol for f in factors]
    b, B = _b_matrix(beta, symbols)
    nature, xs, lam, vec = stationary(b, B)
    pred = float(beta["Intercept"] + b @ xs + xs @ B @ xs)
    vectors = pd.DataFrame(vec, index=symbols, columns=[f"v{i + 1}" for i in range(len(symbols))])
    vectors.index.name = "symbol"
    return Canonical(
        stationary_coded={s: float(v) for s, v in zip(symbols, xs)},
        stationary_natural={f.symbol: float(f.to_natural(v)) for f, v in zip(factors, xs)},
        predicted=pred,
        distance_coded=float(np.linalg.norm(xs)),
        eigenvalues=lam,
        eigenvectors=vectors,
        nature=nature,
    )


def fit_quadratic(df: pd.DataFrame, factors, response: str = "repose_angle") -> QuadraticModel:
    """Fit the full second-order model in coded units (paper Eq. 4).

    ``factors``: specs (symbol, name, low, high) defining the coding; the
    model's symbols and their order follow them.  Coded values come from
    ``S_coded`` columns when present, else from natural ``S`` columns.
    One row per run; replicated design points (centre runs, repeats) give the
    pure error for the lack-of-fit test (NaN without replicates).

    Raises InputError when fewer distinct design points than model
    parameters, (k+1)(k+2)/2, are given, or when the design cannot separate
    the terms (e.g. a two-level factorial has no information on squares).
    """
    fs = as_factors(factors)
    symbols = [f.symbol for f in fs]
    fmap = {f.symbol: f for f in fs}
    y = _response(df, response)
    x = _coded_from_frame(df, symbols, fmap, from_range=False)
    n, k = x.shape
    terms = quadratic_terms(symbols)
    p = len(terms)
    groups = _groups(x)
    n_points = int(len(np.unique(groups)))
    if n_points < p:
        raise InputError(
            f"a full quadratic model in {k} factor(s) {symbols} has {p} coefficients and needs at least "
            f"{p} distinct design points; got {n_points} distinct point(s) in {n} run(s)"
        )
    X = pd.DataFrame(_term_columns({s: x[:, j] for j, s in enumerate(symbols)}, terms, n), columns=terms)
    rank = np.linalg.matrix_rank(X.to_numpy())
    if rank < p:
        raise InputError(
            f"design cannot estimate all {p} quadratic terms {terms} (design matrix rank {rank}); "
            "a second-order model needs at least three levels per factor, e.g. a central composite design"
        )
    fit = sm.OLS(y, X).fit()
    beta = fit.params.to_numpy()
    df_resid = int(round(fit.df_resid))
    sse = float(fit.ssr)
    mse = sse / df_resid if df_resid > 0 else math.nan
    cov = fit.cov_params().to_numpy() if df_resid > 0 else np.full((p, p), math.nan)
    sst = float(np.sum((y - y.mean()) ** 2))

    coef_coded = _coef_table(beta, cov, terms, df_resid)
    M = _conversion_matrix(terms, fs)
    coef_natural = _coef_table(M @ beta, M @ cov @ M.T, terms, df_resid)

    # ANOVA: Model, then partial (Type III) SS for each term = t^2 * MSE.
    rows: dict[str, dict[str, float]] = {"Model": _f_row(sst - sse, p - 1, mse, df_resid)}
    for term in terms[1:]:
        t = float(coef_coded.loc[term, "t"])
        rows[term] = _f_row(t * t * mse if df_resid > 0 else math.nan, 1, mse, df_resid)
    rows["Residual"] = _plain_row(sse, df_resid)
    ss_pe, df_pe = _pure_error(y, groups)
    rows.update(_lof_rows(sse, df_resid, ss_pe, df_pe))
    rows["Cor Total"] = _plain_row(sst, n - 1)
    anova = _anova_frame(rows)

    # PRESS from the hat matrix: leave-one-out residual = e_i / (1 - h_ii).
    q, _ = np.linalg.qr(X.to_numpy())
    h = np.sum(q * q, axis=1)
    resid = y - fit.fittedvalues.to_numpy()
    with np.errstate(divide="ignore", invalid="ignore"):
        press = float(np.sum((resid / (1 - h)) ** 2)) if np.all(h < 1 - 1e-12) else math.nan
    yhat = fit.fittedvalues.to_numpy()
    adeq = float(yhat.max() - yhat.min()) / math.sqrt(p * mse / n) if df_resid > 0 and mse > 0 else math.nan
    std = math.sqrt(mse) if df_resid > 0 else math.nan
    statistics = FitStatistics(
        n_obs=n,
        n_points=n_points,
        n_params=p,
        df_resid=df_resid,
        std_dev=std,
        mean=float(y.mean()),
        cv_percent=100 * std / float(y.mean()) if y.mean() != 0 else math.nan,
        r2=1 - sse / sst if sst > 0 else math.nan,
        adj_r2=1 - mse / (sst / (n - 1)) if sst > 0 and df_resid > 0 else math.nan,
        pred_r2=1 - press / sst if sst > 0 else math.nan,
        press=press,
        adeq_precision=adeq,
        model_F=float(rows["Model"]["F"]),
        model_p=float(rows["Model"]["p"]),
        lack_of_fit_F=float(rows["Lack of Fit"]["F"]),
        lack_of_fit_p=float(rows["Lack of Fit"]["p"]),
        df_lack_of_fit=int(rows["Lack of Fit"]["df"]),
        df_pure_error=int(df_pe),
    )

    obs = pd.DataFrame({f.symbol: f.to_natural(x[:, j]) for j, f in enumerate(fs)})
    for j, s in enumerate(symbols):
        obs[coded_column(s)] = x[:, j]
    obs[response] = y
    obs["fitted"] = yhat
    obs["residual"] = resid
    obs["leverage"] = h

    return QuadraticModel(
        factors=fs,
        response=response,
        terms=tuple(terms),
        coef_coded=coef_coded,
        coef_natural=coef_natural,
        cov_coded=cov,
        anova=anova,
        statistics=statistics,
        canonical=_canonical(dict(zip(terms, beta)), fs),
        observations=obs,
        results=fit,
    )
