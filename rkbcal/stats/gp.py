"""Gaussian-process surrogate and the statistics on it that ``calibrate`` needs (issue 7).

* :func:`make_kernel`, :class:`Surrogate`: ``Constant * Matern(5/2, ARD) + White`` fitted
  on the unit box, predicting the *latent* (seed-free) repose angle; the reasons for the
  kernel are in :mod:`rkbcal.stages.calibrate`.
* :func:`log_prob_within` (P = Pr(|f - T| < delta), normal or Student's t) and
  :func:`target_ei` (expected improvement of the target error).
* :class:`Box`: the factor box and its map to [0, 1]^k, log scale for a factor over a decade.
* :func:`maximise`: the deterministic candidate-then-local search the acquisitions use.
* :func:`solution_set`: the grid points of the box consistent with the target within the noise.

Pure functions of their arguments: no file is read or written here.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from types import MappingProxyType
from typing import Any

import numpy as np
import pandas as pd
from scipy.special import log_ndtr, ndtr

from ..errors import InputError
from .designs import coded_column

__all__ = [
    "GP_RESTARTS",
    "LENGTH_SCALE_MIN",
    "LOG_RATIO",
    "SCALES",
    "SIG_DIGITS",
    "SET_LEVEL",
    "SET_GRID",
    "make_kernel",
    "Surrogate",
    "log_prob_within",
    "target_ei",
    "round_to_box",
    "Box",
    "norm_ppf",
    "maximise",
    "near",
    "set_quantile",
    "set_grid",
    "solution_set",
    "set_area",
]

GP_RESTARTS = 4
LENGTH_SCALE_MIN = 0.2  # unit-box length scales below this are taken for seed scatter (see make_kernel)
LOG_RATIO = 4.0  # a positive factor with high/low >= 4 is searched on a log scale
SCALES = ("auto", "linear")
SIG_DIGITS = 5  # proposals rounded to 5 significant digits
SET_LEVEL = 0.975  # the solution set: two-sided 95 % on the latent RPA at each point
SET_GRID = MappingProxyType({1: 401, 2: 101})  # grid points per axis of the unit box; k > 2: a Sobol sample of 2^13


# --------------------------------------------------------------------------- the surrogate


def make_kernel(k: int, noise_var: float | None = None):
    """``Constant * Matern(5/2, ARD) + White`` on [0, 1]^k inputs and a standardised response.

    Length scales are kept >= ``LENGTH_SCALE_MIN`` (a fifth of the box; for C on its log
    scale a factor 1.5 in friction): with a few noisy runs, maximum likelihood otherwise
    likes to explain the seed scatter as narrow bumps around the runs (seen on the real
    smoke case, whose angle is mostly scatter), which makes the posterior over-confident
    between them.  On the benchmark emulator the floor also made P better calibrated.

    ``noise_var``: the measured per-run variance in the standardised units of the response
    ((sd / scale)^2).  The WhiteKernel is then *fixed* at it (not fitted); without it the
    level is fitted by maximum likelihood within (1e-6, 1)."""
    from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

    matern = Matern(length_scale=np.full(k, 0.3), length_scale_bounds=(LENGTH_SCALE_MIN, 30.0), nu=2.5)
    white = (
        WhiteKernel(noise_level=1e-2, noise_level_bounds=(1e-6, 1.0))
        if noise_var is None
        else WhiteKernel(noise_level=max(float(noise_var), 1e-12), noise_level_bounds="fixed")
    )
    return ConstantKernel(1.0, (1e-2, 1e2)) * matern + white


class Surrogate:
    """A fitted GP over unit-cube inputs; predictions of the *latent* RPA (the seed scatter removed)."""

    def __init__(
        self,
        U: np.ndarray,
        y: np.ndarray,
        *,
        seed: int = 0,
        kernel=None,
        mean: float | None = None,
        scale: float | None = None,
        noise_sd: float | None = None,
    ):
        """``noise_sd`` (deg): a measured per-run sd; the WhiteKernel is fixed at its variance in
        the standardised units of this fit, (noise_sd / scale)^2.  None: the level is fitted."""
        from sklearn.gaussian_process import GaussianProcessRegressor

        self.U = np.asarray(U, dtype=float)
        self.y = np.asarray(y, dtype=float)
        self.mean = float(np.mean(self.y)) if mean is None else float(mean)
        sd = float(np.std(self.y))
        self.scale = (sd if sd > 1e-9 else 1.0) if scale is None else float(scale)
        z = (self.y - self.mean) / self.scale
        fixed = kernel is not None
        self.noise_fixed = noise_sd is not None
        noise_var = None if noise_sd is None else (float(noise_sd) / self.scale) ** 2
        gp = GaussianProcessRegressor(
            kernel=kernel if fixed else make_kernel(self.U.shape[1], noise_var),
            alpha=1e-10,
            normalize_y=False,
            optimizer=None if fixed else "fmin_l_bfgs_b",
            n_restarts_optimizer=0 if fixed else GP_RESTARTS,
            random_state=int(seed),
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # hyperparameters at a bound: ConvergenceWarning, not an error
            gp.fit(self.U, z)
        self.gp = gp
        self.kernel = gp.kernel_
        self.seed = int(seed)

    @property
    def noise_var_std(self) -> float:
        """WhiteKernel level in standardised units."""
        return float(self.kernel.k2.noise_level)

    @property
    def noise_sd(self) -> float:
        """Seed scatter of one run, degrees (the fitted WhiteKernel)."""
        return math.sqrt(self.noise_var_std) * self.scale

    @property
    def length_scales(self) -> np.ndarray:
        return np.atleast_1d(np.asarray(self.kernel.k1.k2.length_scale, dtype=float))

    def predict(self, U) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and sd of the latent RPA (degrees) at unit-cube points (n, k)."""
        U = np.atleast_2d(np.asarray(U, dtype=float))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "predicted variances smaller than 0": clipped below
            mu, sd = self.gp.predict(U, return_std=True)
        var = np.maximum(sd**2 - self.noise_var_std, 1e-18)
        return self.mean + self.scale * mu, self.scale * np.sqrt(var)

    def fantasize(self, U_new, y_new) -> Surrogate:
        """The same kernel refitted with pseudo-observations (kriging believer)."""
        out = Surrogate(
            np.vstack([self.U, np.atleast_2d(U_new)]),
            np.concatenate([self.y, np.atleast_1d(y_new)]),
            seed=self.seed,
            kernel=self.kernel,
            mean=self.mean,
            scale=self.scale,
        )
        out.noise_fixed = self.noise_fixed
        return out


def log_prob_within(mu, sd, target: float, delta: float, df: float | None = None) -> np.ndarray:
    """log Pr(|f - target| < delta) for f ~ mu + sd * Z, accurate far in the tails.

    Z is standard normal, or Student's t with ``df`` degrees of freedom when the
    scatter behind ``sd`` is itself estimated from ``df`` degrees of freedom
    (as a t-test would)."""
    mu, sd = np.asarray(mu, dtype=float), np.maximum(np.asarray(sd, dtype=float), 1e-300)
    a = (target - delta - mu) / sd
    b = (target + delta - mu) / sd
    # F(b) - F(a) = F(-a) - F(-b): use the side whose tails are not both ~1
    lo, hi = np.where(a > 0, -b, a), np.where(a > 0, -a, b)
    if df is None:
        lhi, llo = log_ndtr(hi), log_ndtr(lo)
    else:
        from scipy.stats import t as student

        lhi, llo = student.logcdf(hi, df), student.logcdf(lo, df)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = lhi + np.log1p(-np.exp(np.minimum(llo - lhi, 0.0)))
    return np.where(np.isfinite(out), out, -np.inf)


def target_ei(mu, sd, target: float, eps: float) -> np.ndarray:
    """Expected improvement of the target error: E[(eps - |f - target|)+] for f ~ N(mu, sd^2)."""
    mu, sd = np.asarray(mu, dtype=float), np.asarray(sd, dtype=float)
    eps = max(float(eps), 0.0)
    a, b = target - eps, target + eps
    safe = np.maximum(sd, 1e-300)
    za, zt, zb = (a - mu) / safe, (target - mu) / safe, (b - mu) / safe
    pa, pt, pb = ndtr(za), ndtr(zt), ndtr(zb)
    da, dt, db = (np.exp(-0.5 * np.clip(z, -100.0, 100.0) ** 2) / math.sqrt(2 * math.pi) for z in (za, zt, zb))
    lower = (mu - a) * (pt - pa) + sd * (da - dt)  # E[(y - a) 1{a < y < T}]
    upper = (b - mu) * (pb - pt) - sd * (dt - db)  # E[(b - y) 1{T < y < b}]
    ei = np.maximum(lower + upper, 0.0)
    return np.where(sd < 1e-12, np.maximum(eps - np.abs(mu - target), 0.0), ei)


# --------------------------------------------------------------------------- the factor box


def round_to_box(values, lo, hi) -> np.ndarray:
    x = np.array([float(f"{float(v):.{SIG_DIGITS}g}") for v in values])
    return np.minimum(np.maximum(x, lo), hi)


class Box:
    """The factor box and its map to the unit cube: linear, or logarithmic for a positive factor
    whose high/low is at least ``LOG_RATIO`` (a friction coefficient over a decade)."""

    def __init__(self, lo, hi, scale: str = "auto"):
        self.lo = np.asarray(lo, dtype=float)
        self.hi = np.asarray(hi, dtype=float)
        if scale not in SCALES:
            raise InputError(f"unknown scale {scale!r}; allowed: {', '.join(SCALES)}", field="--scale")
        self.log = (self.lo > 0) & (self.hi >= LOG_RATIO * self.lo) if scale == "auto" else np.zeros(len(lo), bool)
        self._llo = np.log(np.where(self.log, self.lo, 1.0))
        self._lhi = np.log(np.where(self.log, self.hi, np.e))

    def unit(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        lin = (x - self.lo) / (self.hi - self.lo)
        if not self.log.any():
            return lin
        lx = np.log(np.maximum(np.where(self.log, x, 1.0), 1e-3 * np.where(self.log, self.lo, 1.0)))
        return np.where(self.log, (lx - self._llo) / (self._lhi - self._llo), lin)

    def natural(self, u) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        lin = self.lo + u * (self.hi - self.lo)
        return np.where(self.log, np.exp(self._llo + u * (self._lhi - self._llo)), lin)

    def proposal(self, u) -> np.ndarray:
        """A unit-cube point as the natural setting that will be run (rounded, inside the box)."""
        return round_to_box(self.natural(np.clip(u, 0.0, 1.0)), self.lo, self.hi)

    def inside(self, x) -> bool:
        u = self.unit(x)
        return bool(np.all(u >= -1e-9) and np.all(u <= 1 + 1e-9))


# --------------------------------------------------------------------------- search


def norm_ppf(q: float) -> float:
    from scipy.stats import norm

    return float(norm.ppf(q))


def maximise(
    fun: Callable[[np.ndarray], np.ndarray],
    cands: np.ndarray,
    extra: np.ndarray,
    rng,
    exclude: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """Best unit-cube point of ``fun`` (vectorised): candidates + ``extra``, then local sampling."""
    k = cands.shape[1]
    pool = np.vstack([cands, extra]) if len(extra) else cands
    vals = fun(pool)
    if exclude is not None and len(exclude):
        vals = np.where(near(pool, exclude), -np.inf, vals)
    top = pool[np.argsort(-vals, kind="stable")[:5]]
    best_u, best_v = pool[int(np.argmax(vals))], float(np.max(vals))
    for scale in (0.03, 0.006):
        local = np.clip(np.repeat(top, 64, axis=0) + rng.normal(0.0, scale, (len(top) * 64, k)), 0.0, 1.0)
        lv = fun(local)
        if exclude is not None and len(exclude):
            lv = np.where(near(local, exclude), -np.inf, lv)
        j = int(np.argmax(lv))
        if lv[j] > best_v:
            best_u, best_v = local[j], float(lv[j])
        both = np.vstack([top, local])
        bv = np.concatenate([fun(top), lv])
        top = both[np.argsort(-bv, kind="stable")[:5]]
    return best_u, best_v


def near(U: np.ndarray, points: np.ndarray, radius: float = 0.01) -> np.ndarray:
    d = np.linalg.norm(U[:, None, :] - points[None, :, :], axis=2)
    return d.min(axis=1) < radius


# --------------------------------------------------------------------------- the solution set


def set_quantile(df: float | None) -> float:
    """The z (normal) or t quantile of the solution set's 95 % bound."""
    if df is None:
        return norm_ppf(SET_LEVEL)
    from scipy.stats import t as student

    return float(student.ppf(SET_LEVEL, df))


def set_grid(k: int, seed: int) -> np.ndarray:
    if k in SET_GRID:
        g = np.linspace(0.0, 1.0, SET_GRID[k])
        return np.stack(np.meshgrid(*([g] * k), indexing="ij"), axis=-1).reshape(-1, k)
    from scipy.stats import qmc

    return qmc.Sobol(d=k, scramble=True, seed=np.random.default_rng([int(seed), 3])).random_base2(13)


def solution_set(
    predict: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    symbols,
    fs,
    box: Box,
    target: float,
    delta: float,
    df: float | None,
    *,
    seed: int = 0,
    response: str = "repose_angle",
) -> tuple[pd.DataFrame, dict]:
    """The set of factor settings consistent with the target within the noise (docs/calibrate.md).

    A grid point x of the box is in the set when the posterior cannot exclude, at 95 %, that its
    seed-free angle f(x) meets the tolerance:

        |mu(x) - T| <= delta + q * s(x)

    with mu, s the posterior mean and sd of f (the seed scatter removed, so the measured noise
    enters through s), delta = tolerance * T and q the 97.5 % quantile of the normal or of
    Student's t with the noise's df.  Pointwise, a setting whose f meets the tolerance is missed
    with probability <= 2.5 %: it is a 95 % confidence set for {x : |f(x) - T| <= delta}.  The
    rows with ``in_band`` are the point estimate of that set, |mu - T| <= delta.

    ``predict(U)`` gives (mu, s) at unit-box points.  Returns the rows of the set (factor values
    natural and coded, mu as ``predicted_<response>``, s, P, in_band) and its summary: for each factor
    its min and max over the set and over the band, the fraction of the box (on the search scale), the
    area in natural units (:func:`set_area`) and the range of mu over the box."""
    k = len(symbols)
    U = set_grid(k, seed)
    mu, sd = predict(U)
    mu, sd = np.asarray(mu, dtype=float), np.asarray(sd, dtype=float)
    q = set_quantile(df)
    gap = np.abs(mu - target)
    inside = gap <= delta + q * sd
    band = gap <= delta
    X = box.natural(U[inside])
    centre = np.array([f.centre for f in fs])
    half = np.array([f.half_range for f in fs])
    frame = pd.DataFrame({s: X[:, j] for j, s in enumerate(symbols)})
    for j, s in enumerate(symbols):
        frame[coded_column(s)] = (X[:, j] - centre[j]) / half[j]
    frame[f"predicted_{response}"] = mu[inside]
    frame["posterior_sd"] = sd[inside]
    frame["probability"] = np.exp(log_prob_within(mu[inside], sd[inside], target, delta, df))
    frame["relative_error"] = gap[inside] / target
    frame["in_band"] = band[inside]
    Xb = box.natural(U[band])
    stats: dict[str, Any] = {
        "set_points": int(inside.sum()),
        "grid_points": int(len(U)),
        "set_fraction": float(inside.mean()),
        "set_area": set_area(box, U, inside),
        "band_points": int(band.sum()),
        "band_fraction": float(band.mean()),
        "set_quantile": q,
        "mean_min": float(mu.min()),
        "mean_max": float(mu.max()),
    }
    for j, s in enumerate(symbols):
        stats[f"{s}_set_min"] = float(X[:, j].min()) if len(X) else math.nan
        stats[f"{s}_set_max"] = float(X[:, j].max()) if len(X) else math.nan
        stats[f"{s}_band_min"] = float(Xb[:, j].min()) if len(Xb) else math.nan
        stats[f"{s}_band_max"] = float(Xb[:, j].max()) if len(Xb) else math.nan
    return frame, stats


def set_area(box: Box, U: np.ndarray, inside: np.ndarray) -> float:
    """The natural-unit measure (for k = 2 an area in the factors' units) of the grid points ``inside``, each
    standing for 1/len(U) of the unit box times the box's Jacobian there: hi - lo on a linear axis,
    x ln(hi / lo) on a log one."""
    inside = np.asarray(inside, dtype=bool)
    if not inside.any():
        return 0.0
    X = box.natural(U[inside])
    jac = np.ones(len(X))
    for j in range(U.shape[1]):
        lo, hi = float(box.lo[j]), float(box.hi[j])
        jac = jac * (X[:, j] * math.log(hi / lo) if box.log[j] else np.full(len(X), hi - lo))
    return float(jac.sum() / len(U))
