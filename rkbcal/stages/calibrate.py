"""Stage ``calibrate``: direct sequential calibration on DEM runs with a Gaussian-process surrogate (issue 7).

The paper's chain spends ~100 DEM runs (Plackett-Burman 13 x 3, ascent 8 x 3, CCD
13 x 3, validation 3) to find *one* point whose repose angle matches the lab.
This stage looks for that point directly: a surrogate of RPA(x) over the factor
box is refitted after every batch of runs, and the next runs go where they are
most likely to produce a point that meets the tolerance.

Surrogate: why a Gaussian process with a noise term
----------------------------------------------------
* **Few, expensive, noisy observations.** A GP is the standard model for
  tens of runs of a deterministic-but-seed-scattered simulator: it interpolates
  smoothly, it says how sure it is (the posterior sd, which the acquisition and
  the stopping rule need), and it needs no basis chosen in advance (a quadratic
  RSM is only right locally, the CCD region; the PB box is not quadratic).
  The alternatives are worse fits for 10-40 noisy runs: tree models (TPE,
  random forests, as in Optuna-based tools) give no smooth posterior to stop
  on and need more evaluations; sequential Monte Carlo (GrainLearning) runs
  ensembles of tens of points per iteration; CMA-ES (ACCES) needs hundreds.
* **Kernel** ``Constant * Matern(nu=5/2, one length scale per factor) + White``
  (:func:`make_kernel`).  Matern 5/2 is twice differentiable -- smooth enough
  for a repose angle that varies smoothly with friction, less over-smooth than
  the squared exponential (which would make the posterior over-confident between
  runs); one length scale per factor because C and D act on very different
  scales (automatic relevance).  ``WhiteKernel`` is the seed scatter: repeats
  with different seeds differ by ~0.3 deg (paper Table 6, five centre runs), and
  without a noise term the GP would chase that scatter.  With a measured noise
  (issue 12: ``noise_sd=`` / ``--noise-sd``, else W/noise/noise.json of this case from
  ``rkbcal noise``, else the case's run.noise_sd) its level is *fixed* at the measured
  variance in the standardised units, (sd / scale)^2, and P, the confirmation interval
  and the solution set use Student's t with the measurement's n - 1 df; without one it
  is fitted by maximum likelihood with the other hyperparameters (and the output says
  so).  Either way it is reported in degrees (``noise_sd``), next to the pooled sd of
  exact repeats (``noise_sd_repeats``).
* Inputs are the factor box mapped to [0, 1]^k -- on a log scale for a
  positive factor with high/low >= 4 (C 0.1-0.7, D 0.02-0.22: friction acts
  roughly logarithmically, the RPA saturates, Table 5; ``scale="linear"`` turns
  it off); the response is standardised
  by the data's mean and sd.  scikit-learn's ``GaussianProcessRegressor``
  (L-BFGS-B on the log marginal likelihood, restarts seeded by ``seed``).

Design and decisions (a pure function of the case, the seed and the finished runs)
----------------------------------------------------------------------------------
1. **Reuse.** Every valid run already in W (``W/*/runs.csv`` of the other
   stages: screen, ascent, ccd, validate, ...) whose non-calibrated factors are
   at the case defaults is an observation; each is checked against its job
   directory (result.json, and the job id recomputed from the current case, so a
   run of an edited case is never mixed in).  ``results=`` adds external
   observations (EDEM runs, the paper's tables) the same way.
2. **First design.** A scrambled Latin hypercube (``scipy.stats.qmc``, seeded)
   of ``initial`` points (default ``2k + 1``), less the distinct reused points
   inside the box.
3. **Sequential batches** of ``batch`` runs (default ``jobs``), chosen one at a
   time with the *kriging believer* rule (each chosen point is added to the GP
   as if it had returned its posterior mean, which collapses the acquisition
   there, and the next one is chosen).  With T the measured angle and
   delta = tolerance * T, f the latent (seed-free) RPA:

   * the **incumbent** is the simulated point with the largest posterior
     probability ``P = Pr(|f - T| < delta)`` -- computed with Student's t on
     the degrees of freedom of the exact repeats (>= 1), since the seed scatter
     behind the posterior sd is itself an estimate (as in a t-test);
   * **search** (the incumbent's posterior mean is outside T +- delta): expected
     improvement of the target error, ``EI = E[(e* - |f(x) - T|)+]`` with e* the
     incumbent's ``|mu - T|`` (closed form, :func:`target_ei`) -- the expected
     improvement on |RPA - RPA_measured|, which trades "close to the target" and
     "uncertain" as EI does for a minimum;
   * **refine** (the incumbent's mean is inside the band but P < 95 %): the
     point with the largest P; an already simulated point is preferred (a
     *repeat*, with a new seed) when its P is within ``REPEAT_MARGIN`` of the
     best new point.  Repeats are thus only made where the posterior says the
     answer is, which is where they pay;
   * **repeat** (P >= 95 % but fewer than ``MIN_REPEAT_DF`` = 3 degrees of
     freedom of exact repeats): repeats at the incumbent, because until the
     scatter is measured the fitted noise level -- and so P -- can be too small
     by chance (on the benchmark emulator this was the cause of every false
     "converged" before the rule);
   * **confirm** (P >= 95 % at the incumbent): ``batch`` fresh runs at the
     incumbent.  They *agree* when their mean lies in the 95 % posterior
     predictive interval made before they ran, and the posterior *with* them still
     gives P >= 95 %; then the stage stops with status ``converged``.  A
     disagreeing confirmation is just more data: the search goes on.

   Candidates: a seeded Sobol set over the box plus every simulated point,
   then two rounds of local sampling around the best ones (no gradient code,
   deterministic).  Proposals are rounded to 5 significant digits so a repeat is
   byte-for-byte the same deck.
4. **Seeds**: a run at a point takes the smallest seed not yet used there (by
   any stage), so every run is its own job directory and repeats differ.  Runs
   go through :func:`rkbcal.run.workdir.run_points` (job directories, the W lock,
   the backend, stop handling), see :func:`_run`.
5. **Budget**: the stage's own runs (design, search, refine, confirmation,
   failed runs too) never exceed ``budget``; when it is spent the status is
   ``not_converged`` and the best point so far is reported (not an error).
6. **Out of reach**: the stage also stops, ``not_converged``, when the 95 % solution
   set is empty (the posterior excludes T +- delta everywhere in the box) and at
   least ``REACH_RUNS`` = 8 runs lie near the posterior mean's closest approach to
   T (within ``REACH_RADIUS`` of the unit box) whose own 95 % t-interval lies outside
   T +- delta, so that the verdict rests on runs at the edge where the answer would
   be; the reason gives their mean and 95 % CI.
   Widen the box or check the target.

Because the next batch depends only on the observations so far, a rerun after
an interruption replays the same decisions and finds every finished run in its
job directory; with the same ``batch`` it needs no new simulation until the
point where it was stopped.

Outputs (``W/calibrate/``)
--------------------------
``runs.csv``       the stage's own runs (workdir layout + iteration, kind)
``reused.csv``     the runs of other stages (and results=) used as data
``trace.csv``      one row per surrogate fit: runs used, incumbent, predicted
                   and simulated RPA, RE, P, noise sd, the action taken
``solution_set.csv`` the grid points consistent with the target within the noise,
                   |mu - T| <= tol*T + q*s (:func:`solution_set`), with its ranges in
                   summary.csv
``solutions.csv``  the level set mu(x) = T of the posterior mean in the box (the
                   identifiability view of ``optimize``): for k = 2 the traced
                   curve, with the posterior sd and P along it
``summary.csv``    one row: status, best point, predicted and simulated RPA, RE,
                   runs used / reused, noise estimates, settings (written last)
``surface.png``    posterior mean with the target contour and the points run,
                   and the map of P
``calibrate.json`` settings, kernel, notes
``settings.json``  written before the first run: the batch size (and the other
                   settings) that a rerun without ``batch`` replays
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import pandas as pd
from scipy.special import log_ndtr, ndtr

from ..run import jobs as _jobs
from ..run.runner import Runner, runner_for
from ..case import Case
from ..stats.designs import coded_column
from ..errors import InputError
from ..util import atomic_write_csv, atomic_write_json
from ..limits import MAX_BUDGET, check_int, check_seed
from ..run.workdir import RUN_COLUMNS, measured_angle, read_csv, read_results, relative_error, stage_dir
from . import parse_factors, stage_case

__all__ = ["STAGE", "DEFAULT_BUDGET", "DEFAULT_TOLERANCE", "CONFIDENCE", "DEFAULT_FACTORS", "CalibrateOutput",
           "calibrate", "make_kernel", "Surrogate", "target_ei", "log_prob_within"]

STAGE = "calibrate"
DEFAULT_BUDGET = 40
DEFAULT_TOLERANCE = 0.01
CONFIDENCE = 0.95  # posterior probability the incumbent meets the tolerance, to stop
DEFAULT_FACTORS = ("C", "D")  # the paper's significant factors (Table 4)
REPEAT_MARGIN = 0.05  # refine: repeat a simulated point when its P is within this of the best new point
AGREE_LEVEL = 0.975  # confirmation: within the two-sided 95 % posterior predictive interval
SIG_DIGITS = 5  # proposals rounded to 5 significant digits
N_CANDIDATES = 1024  # Sobol candidates per factor (capped)
GP_RESTARTS = 4
LENGTH_SCALE_MIN = 0.2  # unit-box length scales below this are taken for seed scatter (see make_kernel)
LOG_RATIO = 4.0  # a positive factor with high/low >= 4 is searched on a log scale
SCALES = ("auto", "linear")
STATUSES = ("converged", "not_converged")
MAX_DEFAULT_BATCH = 8  # the batch when only --jobs is given, at most
SETTINGS_NAME = "settings.json"  # written first: the batch size a resume replays
KINDS = ("design", "search", "refine", "repeat", "confirm")
MIN_REPEAT_DF = 3  # degrees of freedom of exact repeats (pure error) needed before a confirmation
REACH_RUNS = 8  # out of reach: runs near the incumbent before an empty solution set stops the search
REACH_RADIUS = 0.05  # "near": within this distance of the incumbent in the unit box

StepCallback = Callable[[dict], None]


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
    white = (WhiteKernel(noise_level=1e-2, noise_level_bounds=(1e-6, 1.0)) if noise_var is None
             else WhiteKernel(noise_level=max(float(noise_var), 1e-12), noise_level_bounds="fixed"))
    return ConstantKernel(1.0, (1e-2, 1e2)) * matern + white


class Surrogate:
    """A fitted GP over unit-cube inputs; predictions of the *latent* RPA (the seed scatter removed)."""

    def __init__(self, U: np.ndarray, y: np.ndarray, *, seed: int = 0, kernel=None, mean: float | None = None,
                 scale: float | None = None, noise_sd: float | None = None):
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
        gp = GaussianProcessRegressor(kernel=kernel if fixed else make_kernel(self.U.shape[1], noise_var), alpha=1e-10,
                                      normalize_y=False, optimizer=None if fixed else "fmin_l_bfgs_b",
                                      n_restarts_optimizer=0 if fixed else GP_RESTARTS, random_state=int(seed))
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
        var = np.maximum(sd ** 2 - self.noise_var_std, 1e-18)
        return self.mean + self.scale * mu, self.scale * np.sqrt(var)

    def fantasize(self, U_new, y_new) -> "Surrogate":
        """The same kernel refitted with pseudo-observations (kriging believer)."""
        out = Surrogate(np.vstack([self.U, np.atleast_2d(U_new)]), np.concatenate([self.y, np.atleast_1d(y_new)]),
                        seed=self.seed, kernel=self.kernel, mean=self.mean, scale=self.scale)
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


# --------------------------------------------------------------------------- observations


@dataclass
class _Obs:
    x: np.ndarray  # natural, calibrated factors
    y: float | None  # repose angle, None when the run failed
    seed: int
    job_id: str
    source: str  # stage name, "external" or "calibrate"
    status: str
    row: dict = field(default_factory=dict)  # the runs.csv row (own runs: the full record)

    @property
    def key(self) -> tuple:
        return _key(self.x)


def _key(x) -> tuple:
    return tuple(round(float(v), 12) for v in np.atleast_1d(x))


def _round(values, lo, hi) -> np.ndarray:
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
        return _round(self.natural(np.clip(u, 0.0, 1.0)), self.lo, self.hi)

    def inside(self, x) -> bool:
        u = self.unit(x)
        return bool(np.all(u >= -1e-9) and np.all(u <= 1 + 1e-9))


def _held_match(case: Case, values: Mapping[str, float], symbols: Sequence[str]) -> bool:
    for f in case.factors:
        if f.symbol in symbols:
            continue
        v = values.get(f.symbol, f.default)
        if not math.isclose(float(v), f.default, rel_tol=1e-9, abs_tol=1e-12):
            return False
    return True


def _stage_runs(w: Path, case: Case, symbols: Sequence[str], notes: list[str],
                ranks: int | None = None) -> tuple[list[_Obs], list[_Obs]]:
    """(valid observations, every run with this stage's MPI layout) of the other stages' runs.csv
    whose held factors are the case defaults."""
    own_ranks = int(ranks or case.run.mpi_ranks)
    valid: list[_Obs] = []
    every: list[_Obs] = []
    seen: set[str] = set()
    skipped = 0
    for path in sorted(w.glob("*/runs.csv")):
        stage = path.parent.name
        if stage == STAGE:
            continue
        try:
            frame = read_csv(path, required=("seed", "job_id"))
        except InputError as exc:
            notes.append(f"{path} not read ({exc})")
            continue
        for rec in frame.to_dict("records"):
            job_id = str(rec.get("job_id"))
            if job_id in seen or job_id in ("external", "nan", "None", ""):
                continue
            values = {f.symbol: float(rec[f.symbol]) if f.symbol in rec and pd.notna(rec[f.symbol]) else f.default
                      for f in case.factors}
            if not _held_match(case, values, symbols):
                continue
            result = _jobs.load_result(_jobs.job_dir(w, job_id))
            if result is None:
                continue
            try:
                seed = int(rec["seed"])
                spec = _jobs.job_spec(case, {s: values[s] for s in symbols}, seed, ranks=result.get("mpi_ranks"))
            except (InputError, ValueError, TypeError):
                skipped += 1
                continue
            if spec.job_id != job_id:  # a run of another version of the case
                skipped += 1
                continue
            seen.add(job_id)
            angle = result.get("repose_angle")
            ok = result.get("status") == _jobs.VALID and isinstance(angle, (int, float)) and math.isfinite(angle)
            o = _Obs(np.array([values[s] for s in symbols]), float(angle) if ok else None, seed, job_id, stage,
                     str(result.get("status")), {**rec, "source": stage})
            if int(result.get("mpi_ranks") or case.run.mpi_ranks) == own_ranks:
                every.append(o)  # its seed is taken at this point (the job this stage would make exists)
            if ok:
                valid.append(o)
    if skipped:
        notes.append(f"{skipped} run(s) of other stages left out: their job ids do not match the current case")
    return valid, every


def _external(results: str | Path, case: Case, symbols: Sequence[str],
              results_convention: str | None = None) -> list[_Obs]:
    ext = read_results(results, case, symbols=symbols, convention=results_convention)
    out = []
    for rec in ext.to_dict("records"):
        values = {f.symbol: float(rec[f.symbol]) for f in case.factors}
        if _held_match(case, values, symbols):
            out.append(_Obs(np.array([values[s] for s in symbols]), float(rec["repose_angle"]), int(rec["seed"]),
                            "external", "external", _jobs.VALID, {**rec, "source": "external"}))
    if not out:
        raise InputError("no row with the other factors at the case defaults; allowed: rows varying only "
                         f"{', '.join(symbols)}", file=str(results))
    return out


# --------------------------------------------------------------------------- the stage


@dataclass
class CalibrateOutput:
    case_name: str
    workdir: Path
    symbols: list[str]
    box: pd.DataFrame  # symbol, name, low, high
    held: dict[str, float]
    target: float
    tolerance: float
    budget: int
    status: str  # converged | not_converged
    reason: str
    best: dict[str, float]  # natural, by symbol
    predicted: float  # posterior mean at the best point, deg
    predicted_sd: float  # posterior sd of the latent RPA there
    probability: float  # Pr(|RPA - target| / target < tolerance) there
    simulated: float  # mean of the runs at the best point
    simulated_sd: float
    n_at_best: int
    relative_error: float  # of the simulated mean
    relative_error_predicted: float
    runs_used: int  # the stage's own runs (the budget counts these)
    runs_new: int  # of which simulated by this call (not found in their job directory)
    runs_reused: int  # observations taken from other stages / results=
    noise_sd: float  # fitted seed scatter, deg
    noise_sd_repeats: float  # pooled sd of exact repeats, deg
    noise_df: int
    runs: pd.DataFrame
    reused: pd.DataFrame
    trace: pd.DataFrame
    solutions: pd.DataFrame
    summary: pd.DataFrame
    failed: list[dict]
    files: dict[str, Path]
    notes: list[str] = field(default_factory=list)
    solution_set: pd.DataFrame = field(default_factory=pd.DataFrame)  # grid points consistent with the target
    solution_set_stats: dict = field(default_factory=dict)  # per-factor ranges, fraction of the box, ...
    target_source: str = "lab"  # "lab" (the case's measured angle) or "--target"
    noise_source: str = "fitted"  # "fitted", or where the noise level came from
    noise: Any = None  # the NoiseLevel the GP used, None when fitted

    @property
    def converged(self) -> bool:
        return self.status == "converged"


def _choose_symbols(w: Path, case: Case, factors, notes: list[str]) -> list[str]:
    forced = parse_factors(case, factors)
    if forced is not None:
        return forced
    sig_path = w / "screen" / "significant.csv"
    if sig_path.is_file():
        sig = read_csv(sig_path, required=("symbol",))
        chosen = [str(s) for s in sig["symbol"]]
        known = {f.symbol for f in case.factors}
        unknown = [s for s in chosen if s not in known]
        if unknown:
            raise InputError(f"unknown factor(s) {', '.join(unknown)}; allowed: "
                             f"{', '.join(sorted(known))}", file=str(sig_path), field="symbol")
        if not chosen:
            raise InputError("no factor was significant in the screening; allowed: --factors C,D to choose the "
                             "factors", file=str(sig_path))
        notes.append(f"factors {','.join(chosen)} from {sig_path}")
        return [f.symbol for f in case.factors if f.symbol in chosen]
    have = {f.symbol for f in case.factors}
    if not set(DEFAULT_FACTORS) <= have:
        raise InputError("no W/screen/significant.csv and the case lacks the default factors C, D; allowed: "
                         "--factors", field="--factors")
    notes.append("no W/screen/significant.csv: calibrating C,D (the paper's significant factors, Table 4); "
                 "--factors chooses others")
    return list(DEFAULT_FACTORS)


def _batch_size(out_dir: Path, batch: int | None, jobs: int, notes: list[str]) -> int:
    """``batch``, else the batch of the calibration already in W (a resume must replay its
    decisions even where --jobs defaults to the machine's cores), else ``jobs``."""
    if batch is not None:
        return int(batch)
    path = out_dir / SETTINGS_NAME
    if path.is_file():
        import json

        try:
            prev = int(json.loads(path.read_text())["batch"])
        except (ValueError, KeyError, TypeError, OSError):
            prev = 0
        if prev >= 1:
            if prev != jobs:
                notes.append(f"batch {prev} as the calibration already in W (so its decisions replay); "
                             f"--batch {jobs} to change")
            return prev
    if jobs > MAX_DEFAULT_BATCH:  # e.g. --backend slurm submits everything pending (--jobs 256)
        notes.append(f"batch {MAX_DEFAULT_BATCH}, not --jobs {jobs}: a sequential design gains little from larger "
                     f"rounds; --batch to change")
        return MAX_DEFAULT_BATCH
    return int(jobs)


def calibrate(workdir: str | Path, case: str | Path | None = None, *, runner: Runner | None = None,
              factors: str | Sequence[str] | None = None, budget: int = DEFAULT_BUDGET,
              tolerance: float = DEFAULT_TOLERANCE, batch: int | None = None, initial: int | None = None,
              seed: int = 0, results: str | Path | None = None, results_convention: str | None = None,
              scale: str = "auto", on_step: StepCallback | None = None, plots: bool = True,
              target: float | None = None, noise_sd: Any = None) -> CalibrateOutput:
    """Calibrate the factors on DEM runs with a GP surrogate (see the module docstring).

    ``case`` (a case file) is copied into W when W has no case (a W holding a different
    case is refused); ``runner``: the run context (None: :class:`rkbcal.run.runner.Runner`
    with the library's defaults); ``budget`` caps the stage's own runs; ``tolerance`` is the
    relative error to reach (0.01 = 1 %); ``batch`` runs are chosen per round
    (default: the runner's concurrent runs) and run as many at a time as the runner runs;
    ``initial`` is the size of the first design (default 2k + 1, less the reused points in
    the box). The runner's progress gets ``(done, budget, result, "")`` after every run,
    ``on_step(row)`` after every surrogate fit with the trace row.  Not converging within
    the budget is a status, not an error.

    ``target`` (deg): the angle to match; default the case's measured (lab) angle.
    ``noise_sd``: the per-run sd of the angle (deg, a number, as ``--noise-sd``) or a
    :class:`rkbcal.stages.noise.NoiseLevel`; default :func:`rkbcal.stages.noise.noise_level`
    (W/noise/noise.json of this case, else the case's run.noise_sd).  With a noise level the
    GP's WhiteKernel is fixed at it; without one it is fitted (and the output says so).
    """
    w = Path(workdir)
    case_path = case
    if case_path is None and not (w / "case.toml").is_file():
        raise InputError("no case.toml in the work directory; allowed: `rkbcal calibrate CASE --workdir W`",
                         file=str(w), field="case")
    budget = check_int(budget, 1, MAX_BUDGET, field="--budget")
    runner = runner_for(w, runner)
    ranks = runner.ranks
    if batch is not None:
        batch = check_int(batch, 1, MAX_BUDGET, field="--batch")
    if initial is not None:
        initial = check_int(initial, 0, MAX_BUDGET, field="--initial")
    seed = check_seed(seed, field="--seed")  # also the GP's random_state, which must fit in 32 bits
    if not (isinstance(tolerance, (int, float)) and 0 < tolerance < 1):
        raise InputError(f"value {tolerance!r} is out of range; allowed: a relative error in (0, 1), e.g. 0.01",
                         field="--tolerance")
    if target is not None and not (isinstance(target, (int, float)) and not isinstance(target, bool)
                                   and math.isfinite(target) and 0 < target < 90):
        raise InputError(f"value {target!r} is out of range; allowed: a repose angle in (0, 90) deg",
                         field="--target")
    case, notes = stage_case(w, case_path)
    lab_angle = measured_angle(case) if target is None else None
    target_source = "lab" if target is None else "--target"
    target = float(lab_angle if target is None else target)
    level = _noise_setting(case, w, noise_sd)
    noise_df_t: float | None | str = "repeats"  # Student's t df in P: the exact repeats' (noise fitted)
    if level is not None:
        noise_df_t = float(level.n - 1) if level.n >= 2 else None
        notes.append(f"noise: {level.describe()}; the GP's white-noise level is fixed at it"
                     + (f" and P uses Student's t with {level.n - 1} df" if level.n >= 2 else
                        " (taken as known: P uses the normal distribution)"))
    else:
        notes.append("noise: fitted by the GP, not measured; `rkbcal noise CASE --workdir W --seeds 8` measures "
                     "it (or give --noise-sd, or run.noise_sd in the case)")
    symbols = _choose_symbols(w, case, factors, notes)
    k = len(symbols)
    fs = [case.factor(s) for s in symbols]
    lo = np.array([f.low for f in fs], dtype=float)
    hi = np.array([f.high for f in fs], dtype=float)
    bad = [f.symbol for f in fs if not f.high > f.low]
    if bad:
        raise InputError(f"factor {bad[0]} has low >= high; allowed: a box with low < high", file=case.path,
                         field=bad[0])
    for corner in (lo, hi):  # the box must be physical (negative friction, ...)
        case.point(dict(zip(symbols, corner)))
    box = Box(lo, hi, scale)
    unit = box.unit
    held = {f.symbol: f.default for f in case.factors if f.symbol not in symbols}
    delta = float(tolerance) * target
    out_dir = stage_dir(w, STAGE)
    jobs = runner.workers(case)
    q = _batch_size(out_dir, batch, jobs, notes)
    atomic_write_json(out_dir / SETTINGS_NAME, {"batch": q, "seed": int(seed), "factors": symbols, "scale": scale,
                                                "initial": initial, "budget": int(budget),
                                                "tolerance": float(tolerance), "target": target,
                                                "noise_sd": level.sd if level is not None else None})

    # ------------------------------------------------------------------ data already in W
    reused, seen_runs = _stage_runs(w, case, symbols, notes, ranks)
    if results is not None:
        reused += _external(results, case, symbols, results_convention)
    used_seeds: dict[tuple, set[int]] = {}
    for o in seen_runs:
        used_seeds.setdefault(o.key, set()).add(o.seed)

    in_box = [o for o in reused if box.inside(o.x)]
    n_reused_points = len({o.key for o in in_box})
    n_init = (2 * k + 1) if initial is None else int(initial)
    n_design = max(0, n_init - n_reused_points)
    if len({o.key for o in reused}) + n_design < 2:
        n_design = 2 - len({o.key for o in reused})
    if n_design > budget:
        notes.append(f"first design cut from {n_design} to the budget of {budget} runs")
        n_design = budget
    if reused:
        srcs = sorted({o.source for o in reused})
        notes.append(f"{len(reused)} run(s) at {len({o.key for o in reused})} point(s) reused from "
                     f"{', '.join(srcs)} ({n_reused_points} point(s) in the box)")

    # ------------------------------------------------------------------ the loop
    from scipy.stats import qmc

    rng_cand = np.random.default_rng([int(seed), 7])
    m = int(math.ceil(math.log2(min(N_CANDIDATES * k, 8192))))
    cands = qmc.Sobol(d=k, scramble=True, seed=np.random.default_rng([int(seed), 1])).random_base2(m)
    own: list[_Obs] = []
    trace_rows: list[dict] = []
    new_count = 0
    point_numbers: dict[tuple, int] = {}
    failures: dict[tuple, int] = {}
    reported = 0

    def run_batch(xs: list[np.ndarray], kinds: list[str], iteration: int) -> list[_Obs]:
        tasks = []
        for x, kind in zip(xs, kinds):
            key = _key(x)
            used = used_seeds.setdefault(key, set())
            s = 0
            while s in used:  # the smallest seed not run at this point yet: every run is a new job
                s += 1
            used.add(s)
            if key not in point_numbers:
                point_numbers[key] = len(point_numbers) + 1
            tasks.append((x, s, kind))
        frame = _run(runner, case, tasks, symbols, on_result=on_result)
        out = []
        for i, (x, s, kind) in enumerate(tasks):
            r = frame.iloc[i]
            if int(r["seed"]) != s and not ("attempt" in r.index and pd.notna(r["attempt"]) and r["attempt"] > 0):
                raise RuntimeError(f"run_points ran seed {int(r['seed'])} where seed {s} was asked for: its "
                                   f"seed-per-occurrence rule changed; rkbcal.stages.calibrate._run needs updating")
            key = _key(x)
            n_here = sum(1 for o in own if o.key == key)
            row = {"iteration": iteration, "kind": kind, "point": point_numbers[key], "repeat": n_here,
                   "seed": int(r["seed"])}
            full = case.point(dict(zip(symbols, x)))
            row.update({f.symbol: full[f.name] for f in case.factors})
            for col in RUN_COLUMNS[3:]:
                v = r.get(col)
                row[col] = None if v is None or (isinstance(v, float) and math.isnan(v)) else v
            if "attempt" in r.index and pd.notna(r["attempt"]):
                row["attempt"] = int(r["attempt"])
            used_seeds[key].add(int(r["seed"]))
            angle = row.get("repose_angle")
            ok = row.get("status") == _jobs.VALID and isinstance(angle, (int, float)) and math.isfinite(angle)
            if not ok:
                failures[key] = failures.get(key, 0) + 1
            o = _Obs(np.array(x, dtype=float), float(angle) if ok else None, int(r["seed"]), str(row.get("job_id")),
                     STAGE, str(row.get("status")), row)
            own.append(o)
            out.append(o)
        return out

    def on_result(result: dict) -> None:
        nonlocal new_count, reported
        reported += 1
        if not result.get("cached"):
            new_count += 1
        if runner.progress:
            runner.progress(reported, budget, result, "")

    iteration = 0
    if n_design:
        lhs = qmc.LatinHypercube(d=k, scramble=True, seed=np.random.default_rng([int(seed), 0])).random(n_design)
        xs = [box.proposal(u) for u in lhs]
        run_batch(xs, ["design"] * len(xs), iteration)

    status, reason = "not_converged", ""
    confirming: dict | None = None
    sur: Surrogate | None = None
    state: dict = {}
    while True:
        iteration += 1
        data = [o for o in reused + own if o.y is not None]
        if len({o.key for o in data}) < 2:
            if len(own) >= budget:
                reason = f"budget of {budget} runs spent before the surrogate could be fitted (too many failed runs)"
                break
            # too little valid data to fit (failed runs): one more design point
            extra = qmc.LatinHypercube(d=k, scramble=True,
                                       seed=np.random.default_rng([int(seed), 100 + iteration])).random(1)
            run_batch([box.proposal(extra[0])], ["design"], iteration)
            continue
        X = np.array([o.x for o in data])
        yv = np.array([o.y for o in data])
        sur = Surrogate(unit(X), yv, seed=seed, noise_sd=level.sd if level is not None else None)
        state = _assess(sur, data, box, target, delta, failures, df=noise_df_t)
        row = _trace_row(iteration, own, state, sur, symbols, target)
        if confirming is not None:
            agree, msg = _agreement(confirming, own, state, box, sur, target, delta)
            row["confirmation"] = msg
            confirming_key = confirming["key"]
            confirming = None
            if agree:
                status, reason = "converged", msg
                state = _assess(sur, data, box, target, delta, failures, force_key=confirming_key, df=noise_df_t)
                row.update(_trace_row(iteration, own, state, sur, symbols, target))
                row["confirmation"] = msg
                row["action"] = "stop"
                trace_rows.append(row)
                if on_step:
                    on_step(dict(row))
                break
            notes.append(f"iteration {iteration}: {msg}; search continues")
        reach = _out_of_reach(sur, state, data, symbols, fs, box, target, delta, seed) if sur is not None else None
        if reach:
            row["action"] = "stop"
            reason = reach
            trace_rows.append(row)
            if on_step:
                on_step(dict(row))
            break
        remaining = budget - len(own)
        if remaining <= 0:
            row["action"] = "stop"
            reason = f"budget of {budget} runs spent; best P = {state['probability']:.3f}"
            nsd_now, ndf_now = _pure_error(data)
            if state["probability"] >= CONFIDENCE and ndf_now < MIN_REPEAT_DF and level is None:
                reason += (f" but the seed scatter is not measured yet ({ndf_now} df of repeats, needs "
                           f"{MIN_REPEAT_DF}) and no confirmation ran")
            elif state["probability"] >= CONFIDENCE:
                reason += " but no confirmation ran"
            else:
                reason += f" (needs {CONFIDENCE:g})"
            trace_rows.append(row)
            if on_step:
                on_step(dict(row))
            break
        n = min(q, remaining)
        nsd_now, ndf_now = _pure_error(data)
        if state["probability"] >= CONFIDENCE and ndf_now < MIN_REPEAT_DF and level is None:
            # the seed scatter is not measured yet: the GP's noise level (and so P) may be too small
            # by chance; repeats at the incumbent measure it (not needed when the noise was measured)
            xs, kinds = [state["x"]] * n, ["repeat"] * n
        elif state["probability"] >= CONFIDENCE:
            xs, kinds = [state["x"]] * n, ["confirm"] * n
            if level is not None:
                noise = level.sd  # the measured per-run sd
            else:
                noise = max(sur.noise_sd, nsd_now) if math.isfinite(nsd_now) else sur.noise_sd
            confirming = {"key": _key(state["x"]), "x": state["x"], "mu": state["mu"], "sd": state["sd"],
                          "noise": noise, "start": len(own), "n": n, "df": state["df"]}
        else:
            xs, kinds = _propose(sur, state, data, n, cands, rng_cand, box, target, delta, failures)
        row["action"] = kinds[0] if len(set(kinds)) == 1 else "+".join(kinds)
        row["proposed"] = "; ".join(", ".join(f"{s}={v:.6g}" for s, v in zip(symbols, x)) for x in xs)
        trace_rows.append(row)
        if on_step:
            on_step(dict(row))
        run_batch(xs, kinds, iteration)

    # ------------------------------------------------------------------ outputs
    data = [o for o in reused + own if o.y is not None]
    if sur is None:  # the budget ended before 2 points had a valid run
        if not data:
            raise InputError(f"every run failed ({len(own)} run(s)); allowed: fix the failing runs (see "
                             f"W/jobs/*/result.json and W/calibrate/stage.log)", file=str(out_dir))
        o = min(data, key=lambda o: abs(o.y - target))
        state = {"x": o.x, "mu": math.nan, "sd": math.nan, "probability": 0.0, "df": 1.0,
                 "n": sum(1 for d in data if d.key == o.key)}
        notes.append("no surrogate (fewer than 2 points with a valid run): the best point is the run closest to "
                     "the target")
    noise_sd = sur.noise_sd if sur is not None else math.nan
    kernel = str(sur.kernel) if sur is not None else "not fitted"
    best_x = state["x"]
    at_best = [o.y for o in data if o.key == _key(best_x)]
    sim_mean = float(np.mean(at_best)) if at_best else math.nan
    sim_sd = float(np.std(at_best, ddof=1)) if len(at_best) > 1 else math.nan
    nsd, ndf = _pure_error(data)
    inconsistent = _noise_consistency(level, nsd, ndf)
    if inconsistent:
        notes.append(inconsistent)
    if status != "converged" and not reason:
        reason = f"budget of {budget} runs spent"
    if status != "converged" and math.isfinite(noise_sd) and noise_sd > 0:
        need = int(math.ceil((1.96 * noise_sd / delta) ** 2))
        if need > budget:
            notes.append(f"with a seed scatter of {noise_sd:.2g} deg, P >= {CONFIDENCE:g} within +-{delta:.3g} "
                         f"deg needs about {need} runs at or near one point (sd / sqrt(n) <= tolerance / 1.96): "
                         f"more than the budget; a larger case (more beans) has less scatter")
    if status != "converged" and state["probability"] < 0.5:
        u = unit(best_x)
        if np.any(u <= 1e-9) or np.any(u >= 1 - 1e-9):
            notes.append("the best point is on the edge of the factor box: the target may lie outside it "
                         "(widen the factors' low/high in the case)")

    runs_frame = _runs_frame(case, own, symbols)
    reused_frame = _reused_frame(case, reused)
    trace = pd.DataFrame(trace_rows)
    solutions = (_solutions(sur, symbols, fs, box, target, delta, best_x, state["df"]) if sur is not None
                 else _solutions_frame_empty(symbols))
    if sur is not None:
        set_frame, set_stats = solution_set(sur.predict, symbols, fs, box, target, delta, state["df"], seed=seed)
    else:
        set_frame, set_stats = pd.DataFrame(columns=[*symbols, *[coded_column(s) for s in symbols],
                                                     "predicted_repose_angle", "posterior_sd", "probability",
                                                     "relative_error", "in_band"]), {}
    if set_stats and set_stats["set_points"] == 0:
        notes.append(f"the solution set is empty: the posterior mean spans {set_stats['mean_min']:.4g}.."
                     f"{set_stats['mean_max']:.4g} deg in the box and excludes {target:.4g} +- {delta:.3g} deg "
                     f"everywhere (widen the factors' low/high, or check the target)")
    noise_source = level.source if level is not None else "fitted"
    failed = [{"point": int(o.row["point"]), "seed": o.seed, "status": o.status, "job_id": o.job_id,
               "message": str(o.row.get("message") or "")} for o in own if o.y is None]
    best = {s: float(v) for s, v in zip(symbols, best_x)}
    summary = pd.DataFrame([{
        "status": status, "reason": reason, **best,
        **{coded_column(s): float((v - f.centre) / f.half_range) for (s, v), f in zip(best.items(), fs)},
        "predicted_repose_angle": state["mu"], "predicted_sd": state["sd"], "probability": state["probability"],
        "simulated_repose_angle": sim_mean, "simulated_sd": sim_sd, "n_at_best": len(at_best),
        "relative_error": relative_error(sim_mean, target) if at_best else math.nan,
        "relative_error_predicted": relative_error(state["mu"], target),
        "measured_repose_angle": target, "tolerance": float(tolerance), "confidence": CONFIDENCE,
        "runs_used": len(own), "runs_new": new_count, "runs_failed": len(failed), "runs_reused": len(reused),
        "budget": int(budget), "noise_sd": noise_sd, "noise_sd_repeats": nsd, "noise_df": ndf,
        "noise_source": noise_source, "noise_sd_measured": level.sd if level is not None else math.nan,
        "noise_sd_ci_low": level.ci[0] if level is not None else math.nan,
        "noise_sd_ci_high": level.ci[1] if level is not None else math.nan,
        "noise_n": level.n if level is not None else 0, "target_source": target_source,
        **{key: set_stats.get(key, math.nan) for key in
           ("set_points", "set_fraction", *[f"{s}_set_{e}" for s in symbols for e in ("min", "max")],
            "band_points", "band_fraction", *[f"{s}_band_{e}" for s in symbols for e in ("min", "max")],
            "mean_min", "mean_max")},
        "factors": ",".join(symbols),
        "scale": ",".join(f"{s}:{'log' if g else 'linear'}" for s, g in zip(symbols, box.log)),
        "batch": q, "initial_points": n_design, "seed": int(seed),
        "iterations": iteration, "kernel": kernel,
    }])
    files = {"runs": out_dir / "runs.csv", "reused": out_dir / "reused.csv", "trace": out_dir / "trace.csv",
             "solutions": out_dir / "solutions.csv", "solution_set": out_dir / "solution_set.csv",
             "report": out_dir / "calibrate.json", "summary": out_dir / "summary.csv"}
    atomic_write_csv(files["runs"], runs_frame)
    atomic_write_csv(files["reused"], reused_frame)
    atomic_write_csv(files["trace"], trace)
    atomic_write_csv(files["solutions"], solutions)
    atomic_write_csv(files["solution_set"], set_frame)
    if plots and sur is not None:
        files["surface"] = surface_plot(sur, symbols, fs, box, target, delta, best_x, reused, own,
                                        status, out_dir / "surface.png", df=state["df"])
    from ..stats.rsm import _clean

    atomic_write_json(files["report"], _clean({
        "stage": STAGE, "case": case.name, "status": status, "reason": reason, "factors": symbols,
        "box": {s: [float(a), float(b)] for s, a, b in zip(symbols, lo, hi)}, "held": held,
        "scale": {s: "log" if g else "linear" for s, g in zip(symbols, box.log)},
        "measured_repose_angle": target, "tolerance": tolerance, "confidence": CONFIDENCE, "budget": budget,
        "batch": q, "jobs": jobs, "initial": n_design, "seed": seed, "kernel": kernel,
        "length_scales_unit_box": sur.length_scales.tolist() if sur is not None else None, "noise_sd": noise_sd,
        "noise_sd_repeats": nsd, "noise_df": ndf, "best": best, "repeat_margin": REPEAT_MARGIN,
        "target": target, "target_source": target_source,
        "noise": {"source": noise_source, "sd": level.sd if level is not None else None,
                  "sd_ci": list(level.ci) if level is not None else None, "n": level.n if level is not None else 0,
                  "white_kernel": "fixed at (sd / scale)^2" if level is not None else "fitted (1e-6..1)"},
        "solution_set": {"definition": "grid points x with |mu(x) - T| <= tol*T + q * s(x) (mu, s: posterior mean "
                                       "and sd of the seed-free RPA; q: 97.5 % quantile, normal or Student's t with "
                                       "the noise's df): a pointwise 95 % confidence set for {x : |f(x) - T| <= "
                                       "tol*T}; in_band: |mu - T| <= tol*T",
                         **set_stats},
        "rules": {"incumbent": "simulated point with the largest P(|f - T| < tol*T)",
                  "search": "expected improvement of |f - T| while the incumbent's mean is off the band",
                  "refine": "largest P; a simulated point (repeat) within the margin of the best new point",
                  "confirm": f"P >= {CONFIDENCE}: runs at the incumbent; agree = mean within the 95 % predictive "
                             f"interval and P still >= {CONFIDENCE}",
                  "batch": "kriging believer"},
        "external_results": str(results) if results is not None else None, "notes": notes}))
    atomic_write_csv(files["summary"], summary)  # last
    box_frame = pd.DataFrame({"symbol": symbols, "name": [f.name for f in fs], "low": lo, "high": hi,
                              "scale": ["log" if g else "linear" for g in box.log]})
    return CalibrateOutput(
        case_name=case.name, workdir=w, symbols=symbols, box=box_frame, held=held, target=target,
        tolerance=float(tolerance), budget=int(budget), status=status, reason=reason, best=best,
        predicted=float(state["mu"]), predicted_sd=float(state["sd"]), probability=float(state["probability"]),
        simulated=sim_mean, simulated_sd=sim_sd, n_at_best=len(at_best),
        relative_error=relative_error(sim_mean, target) if at_best else math.nan,
        relative_error_predicted=relative_error(state["mu"], target), runs_used=len(own), runs_new=new_count,
        runs_reused=len(reused), noise_sd=noise_sd, noise_sd_repeats=nsd, noise_df=ndf, runs=runs_frame,
        reused=reused_frame, trace=trace, solutions=solutions, summary=summary, failed=failed, files=files,
        notes=notes, solution_set=set_frame, solution_set_stats=set_stats, target_source=target_source,
        noise_source=noise_source, noise=level)


def _run(runner: Runner, case: Case, tasks: Sequence[tuple[np.ndarray, int, str]], symbols: Sequence[str], *,
         on_result: Callable[[dict], None]) -> pd.DataFrame:
    """Run (point, seed, kind) tasks with exactly their seeds, one row per task in order (the seed
    and RUN_COLUMNS[3:]). No retries: a failed run is re-planned by the stage, with the next seed."""
    from ..run.runner import Task

    runs = [Task(case, dict(zip(symbols, (float(v) for v in x))), int(s)) for x, s, _ in tasks]
    results = runner.run(runs, stage=STAGE, retries=0, progress=lambda done, total, r, label: on_result(r))
    rows = []
    for (_, s, _), r in zip(tasks, results):
        rows.append({"seed": int(s), **{col: r.get(col) for col in RUN_COLUMNS[3:]}})
    return pd.DataFrame(rows, columns=["seed", *RUN_COLUMNS[3:]])


# --------------------------------------------------------------------------- decisions


def _assess(sur: Surrogate, data: list[_Obs], box: Box, target: float, delta: float, failures: Mapping[tuple, int],
            force_key: tuple | None = None, df: float | None | str = "repeats") -> dict:
    """The incumbent: the simulated point with the largest P (ties: smaller |mu - T|, earlier).

    ``df``: the degrees of freedom of Student's t in P: "repeats" (those of the exact repeats,
    >= 1: the noise is fitted), a number (n - 1 of a noise measurement) or None (a noise level
    taken as known: normal)."""
    if isinstance(df, str):
        df = _t_df(data)
    pts, seen = [], set()
    for o in data:
        if o.key in seen:
            continue
        seen.add(o.key)
        if box.inside(o.x) and failures.get(o.key, 0) < 2:
            pts.append(o.x)
    if not pts:  # nothing simulated in the box: the reused points outside it
        pts = [o.x for o in data]
    P = np.array(pts)
    mu, sd = sur.predict(box.unit(P))
    lp = log_prob_within(mu, sd, target, delta, df)
    order = sorted(range(len(P)), key=lambda i: (-lp[i], abs(mu[i] - target), i))
    i = order[0]
    if force_key is not None:
        i = next((j for j in range(len(P)) if _key(P[j]) == force_key), i)
    return {"x": P[i], "mu": float(mu[i]), "sd": float(sd[i]), "log_p": float(lp[i]),
            "probability": float(math.exp(lp[i])) if np.isfinite(lp[i]) else 0.0,
            "n": sum(1 for o in data if o.key == _key(P[i])), "df": df,
            "observed": P, "observed_mu": mu, "observed_lp": lp}


def _out_of_reach(sur: Surrogate, state: dict, data: list[_Obs], symbols, fs, box: Box, target: float,
                  delta: float, seed: int) -> str | None:
    """The reason to stop when the box cannot meet the tolerance, else None.

    Out of reach means: the 95 % solution set is empty (the posterior excludes T +- delta at every
    grid point, :func:`solution_set`) *and* at least ``REACH_RUNS`` runs lie near the grid point
    where the posterior mean comes closest to T *and* their own 95 % t-interval (their mean and
    sd, no model) lies outside T +- delta. The verdict then rests on runs where the answer would
    be, not only on the GP, whose mean at an edge leans towards its neighbours.  (Not the
    incumbent: when every P is ~0 the largest P can sit at a lone run whose sd is wide.)  Without
    the rule a target beyond the box spends the whole budget at its edge."""
    _, stats = solution_set(sur.predict, symbols, fs, box, target, delta, state["df"], seed=seed)
    if stats["set_points"]:
        return None
    U = _set_grid(len(symbols), seed)
    mu, _sd = sur.predict(U)
    U0 = U[int(np.argmin(np.abs(np.asarray(mu) - target)))]
    near = [o.y for o in data if np.linalg.norm(box.unit(o.x) - U0) <= REACH_RADIUS]
    if len(near) < REACH_RUNS:
        return None
    ys = np.asarray(near, dtype=float)
    from scipy.stats import t as student

    half = float(student.ppf(0.975, len(ys) - 1)) * float(ys.std(ddof=1)) / math.sqrt(len(ys))
    lo, hi = ys.mean() - half, ys.mean() + half
    if hi >= target - delta and lo <= target + delta:  # the runs themselves do not exclude the band
        return None
    where = ", ".join(f"{s}={v:.5g}" for s, v in zip(symbols, box.natural(U0)))
    return (f"out of reach: the 95 % solution set is empty (the posterior mean spans {stats['mean_min']:.4g}.."
            f"{stats['mean_max']:.4g} deg in the box, target {target:.4g} +- {delta:.3g}); the {len(ys)} runs "
            f"near its closest approach ({where}) read {ys.mean():.4g} deg (95 % CI {ys.mean() - half:.4g}.."
            f"{ys.mean() + half:.4g})")


def _agreement(conf: dict, own: list[_Obs], state: dict, box: Box, sur: Surrogate, target: float,
               delta: float) -> tuple[bool, str]:
    runs = own[conf["start"]:conf["start"] + conf["n"]]
    ys = [o.y for o in runs if o.y is not None]
    if not ys:
        return False, "every confirmation run failed"
    m = len(ys)
    ybar = float(np.mean(ys))
    from scipy.stats import t as student

    quant = float(student.ppf(AGREE_LEVEL, conf["df"])) if conf["df"] is not None else float(_norm_ppf(AGREE_LEVEL))
    half = quant * math.sqrt(conf["sd"] ** 2 + conf["noise"] ** 2 / m)
    mu_new, sd_new = sur.predict(box.unit(conf["x"])[None, :])
    p_new = float(np.exp(log_prob_within(mu_new, sd_new, target, delta, state["df"]))[0])
    shown = f"{ybar:.4g}" if m == 1 else f"mean of {m} {ybar:.4g}"
    if abs(ybar - conf["mu"]) > half:
        return False, (f"confirmation {shown} deg outside the predicted {conf['mu']:.4g} +- {half:.3g} deg")
    if p_new < CONFIDENCE:
        return False, (f"confirmation {shown} deg agreed with {conf['mu']:.4g} +- {half:.3g} deg, but P fell to "
                       f"{p_new:.3f} with it")
    return True, f"confirmation {shown} deg within {conf['mu']:.4g} +- {half:.3g} deg; P = {p_new:.3f}"


def _norm_ppf(q: float) -> float:
    from scipy.stats import norm

    return float(norm.ppf(q))


def _maximise(fun: Callable[[np.ndarray], np.ndarray], cands: np.ndarray, extra: np.ndarray, rng,
              exclude: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Best unit-cube point of ``fun`` (vectorised): candidates + ``extra``, then local sampling."""
    k = cands.shape[1]
    pool = np.vstack([cands, extra]) if len(extra) else cands
    vals = fun(pool)
    if exclude is not None and len(exclude):
        vals = np.where(_near(pool, exclude), -np.inf, vals)
    top = pool[np.argsort(-vals, kind="stable")[:5]]
    best_u, best_v = pool[int(np.argmax(vals))], float(np.max(vals))
    for scale in (0.03, 0.006):
        local = np.clip(np.repeat(top, 64, axis=0) + rng.normal(0.0, scale, (len(top) * 64, k)), 0.0, 1.0)
        lv = fun(local)
        if exclude is not None and len(exclude):
            lv = np.where(_near(local, exclude), -np.inf, lv)
        j = int(np.argmax(lv))
        if lv[j] > best_v:
            best_u, best_v = local[j], float(lv[j])
        both = np.vstack([top, local])
        bv = np.concatenate([fun(top), lv])
        top = both[np.argsort(-bv, kind="stable")[:5]]
    return best_u, best_v


def _near(U: np.ndarray, points: np.ndarray, radius: float = 0.01) -> np.ndarray:
    d = np.linalg.norm(U[:, None, :] - points[None, :, :], axis=2)
    return d.min(axis=1) < radius


def _propose(sur: Surrogate, state: dict, data: list[_Obs], n: int, cands: np.ndarray, rng, box: Box,
             target: float, delta: float, failures: Mapping[tuple, int]) -> tuple[list[np.ndarray], list[str]]:
    """``n`` points by the search / refine rule, kriging believer between them."""
    refine = abs(state["mu"] - target) <= delta
    observed = box.unit(state["observed"])
    bad = np.array([box.unit(o.x) for o in data if failures.get(o.key, 0) >= 2]).reshape(-1, cands.shape[1])
    xs, kinds = [], []
    cur = sur
    eps = abs(state["mu"] - target)
    for _ in range(n):
        if refine:
            def acq(U, s=cur):
                m, sd = s.predict(U)
                return log_prob_within(m, sd, target, delta, state["df"])

            u_new, v_new = _maximise(acq, cands, np.empty((0, cands.shape[1])), rng, exclude=bad)
            v_obs = acq(observed)
            j = int(np.argmax(v_obs))
            p_new = math.exp(v_new) if np.isfinite(v_new) else 0.0
            p_obs = math.exp(v_obs[j]) if np.isfinite(v_obs[j]) else 0.0
            kind = "refine"
            if p_obs >= p_new - REPEAT_MARGIN:  # a repeat: the simulated point itself, not a rounded copy
                x = np.array(state["observed"][j], dtype=float)
            else:
                x = box.proposal(u_new)
        else:
            def acq(U, s=cur):
                m, sd = s.predict(U)
                return target_ei(m, sd, target, eps)

            u, v = _maximise(acq, cands, np.empty((0, cands.shape[1])), rng, exclude=bad)
            if not v > 1e-12:  # EI flat: the most uncertain point
                def unc(U, s=cur):
                    return s.predict(U)[1]

                u, _ = _maximise(unc, cands, np.empty((0, cands.shape[1])), rng, exclude=bad)
            kind = "search"
            x = box.proposal(u)
        xs.append(x)
        kinds.append(kind)
        if len(xs) < n:
            mu_x, _ = cur.predict(box.unit(x)[None, :])
            cur = cur.fantasize(box.unit(x)[None, :], mu_x)
    return xs, kinds


def _trace_row(iteration: int, own: list[_Obs], state: dict, sur: Surrogate, symbols, target: float) -> dict:
    return {"iteration": iteration, "runs_used": len(own), "runs_valid": sum(o.y is not None for o in own),
            **{s: float(v) for s, v in zip(symbols, state["x"])},
            "predicted_repose_angle": state["mu"], "predicted_sd": state["sd"],
            "relative_error_predicted": abs(state["mu"] - target) / target, "probability": state["probability"],
            "n_at_best": state["n"], "noise_sd": sur.noise_sd, "action": "", "proposed": "", "confirmation": ""}


def _pure_error(data: list[_Obs]) -> tuple[float, int]:
    groups: dict[tuple, list[float]] = {}
    for o in data:
        groups.setdefault(o.key, []).append(o.y)
    ss, df = 0.0, 0
    for ys in groups.values():
        if len(ys) > 1:
            a = np.asarray(ys)
            ss += float(((a - a.mean()) ** 2).sum())
            df += len(ys) - 1
    return (math.sqrt(ss / df) if df else math.nan), df


def _t_df(data: list[_Obs]) -> float:
    """Degrees of freedom of the seed scatter (exact repeats), at least 1: P uses Student's t with them."""
    return float(max(_pure_error(data)[1], 1))


def _runs_frame(case: Case, own: list[_Obs], symbols) -> pd.DataFrame:
    cols = ["iteration", "kind", "point", "repeat", "seed", *[f.symbol for f in case.factors], *RUN_COLUMNS[3:]]
    return pd.DataFrame([o.row for o in own], columns=cols)


def _reused_frame(case: Case, reused: list[_Obs]) -> pd.DataFrame:
    cols = ["source", "point", "repeat", "seed", *[f.symbol for f in case.factors], "status", "repose_angle",
            "job_id"]
    rows = []
    for o in reused:
        r = {c: o.row.get(c) for c in cols}
        r["source"], r["repose_angle"], r["job_id"], r["seed"], r["status"] = o.source, o.y, o.job_id, o.seed, o.status
        for f in case.factors:
            if r.get(f.symbol) is None or (isinstance(r[f.symbol], float) and math.isnan(r[f.symbol])):
                r[f.symbol] = f.default
        rows.append(r)
    return pd.DataFrame(rows, columns=cols)


# --------------------------------------------------------------------------- the solution set


def _solution_columns(symbols) -> list[str]:
    return ["branch", "order", *symbols, *[coded_column(s) for s in symbols], "predicted_repose_angle",
            "posterior_sd", "probability", "relative_error", "distance_to_best_coded"]


def _solutions_frame_empty(symbols) -> pd.DataFrame:
    return pd.DataFrame(columns=_solution_columns(symbols))


def _solutions(sur: Surrogate, symbols, fs, box: Box, target: float, delta: float,
               best_x: np.ndarray, df: float | None = None) -> pd.DataFrame:
    """Points of the box where the posterior mean equals the target (the identifiability view)."""
    k = len(symbols)
    branches: list[np.ndarray] = []
    if k == 1:
        g = np.linspace(0.0, 1.0, 2001)[:, None]
        m = sur.predict(g)[0] - target
        idx = np.flatnonzero(np.sign(m[:-1]) != np.sign(m[1:]))
        roots = [g[i, 0] + (g[i + 1, 0] - g[i, 0]) * m[i] / (m[i] - m[i + 1]) for i in idx]
        if roots:
            branches.append(np.array(roots)[:, None])
    elif k == 2:
        import contourpy

        n = 201
        gx = gy = np.linspace(0.0, 1.0, n)
        GX, GY = np.meshgrid(gx, gy)
        Z = sur.predict(np.column_stack([GX.ravel(), GY.ravel()]))[0].reshape(GX.shape)
        lines = contourpy.contour_generator(gx, gy, Z, line_type=contourpy.LineType.Separate).lines(target)
        branches = [np.asarray(line, dtype=float) for line in lines if len(line)]
        branches.sort(key=len, reverse=True)
    else:  # grid over the first k-1 factors, roots along the last one
        n = max(3, int(round(1500 ** (1.0 / (k - 1)))))
        axes = [np.linspace(0.0, 1.0, n) for _ in range(k - 1)]
        combos = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, k - 1)
        t = np.linspace(0.0, 1.0, 41)
        pts = []
        for c in combos:
            U = np.column_stack([np.repeat(c[None, :], len(t), axis=0), t])
            m = sur.predict(U)[0] - target
            for i in np.flatnonzero(np.sign(m[:-1]) != np.sign(m[1:])):
                ti = t[i] + (t[i + 1] - t[i]) * m[i] / (m[i] - m[i + 1])
                pts.append(np.concatenate([c, [ti]]))
        if pts:
            branches.append(np.array(pts))
    cols = _solution_columns(symbols)
    rows = [(b, o, u) for b, pts in enumerate(branches) for o, u in enumerate(pts)]
    if not rows:
        return pd.DataFrame(columns=cols)
    U = np.array([u for _, _, u in rows])
    X = box.natural(U)
    mu, sd = sur.predict(U)
    frame = pd.DataFrame({"branch": [b for b, _, _ in rows], "order": [o for _, o, _ in rows]})
    centre = np.array([f.centre for f in fs])
    half = np.array([f.half_range for f in fs])
    for j, s in enumerate(symbols):
        frame[s] = X[:, j]
    for j, s in enumerate(symbols):
        frame[coded_column(s)] = (X[:, j] - centre[j]) / half[j]
    frame["predicted_repose_angle"] = mu
    frame["posterior_sd"] = sd
    frame["probability"] = np.exp(log_prob_within(mu, sd, target, delta, df))
    frame["relative_error"] = np.abs(mu - target) / target
    frame["distance_to_best_coded"] = np.linalg.norm((X - best_x) / half, axis=1)
    return frame[cols]


SET_LEVEL = 0.975  # the solution set: two-sided 95 % on the latent RPA at each point
SET_GRID = {1: 401, 2: 101}  # grid points per axis of the unit box; k > 2: a Sobol sample of 2^13


def set_quantile(df: float | None) -> float:
    """The z (normal) or t quantile of the solution set's 95 % bound."""
    if df is None:
        return _norm_ppf(SET_LEVEL)
    from scipy.stats import t as student

    return float(student.ppf(SET_LEVEL, df))


def _set_grid(k: int, seed: int) -> np.ndarray:
    if k in SET_GRID:
        g = np.linspace(0.0, 1.0, SET_GRID[k])
        return np.stack(np.meshgrid(*([g] * k), indexing="ij"), axis=-1).reshape(-1, k)
    from scipy.stats import qmc

    return qmc.Sobol(d=k, scramble=True, seed=np.random.default_rng([int(seed), 3])).random_base2(13)


def solution_set(predict: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], symbols, fs, box: Box,
                 target: float, delta: float, df: float | None, *, seed: int = 0) -> tuple[pd.DataFrame, dict]:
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
    natural and coded, mu, s, P, in_band) and its summary: for each factor its min and max over
    the set and over the band, the fraction of the box (on the search scale) and the range of mu
    over the box."""
    k = len(symbols)
    U = _set_grid(k, seed)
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
    frame["predicted_repose_angle"] = mu[inside]
    frame["posterior_sd"] = sd[inside]
    frame["probability"] = np.exp(log_prob_within(mu[inside], sd[inside], target, delta, df))
    frame["relative_error"] = gap[inside] / target
    frame["in_band"] = band[inside]
    Xb = box.natural(U[band])
    stats: dict[str, Any] = {"set_points": int(inside.sum()), "grid_points": int(len(U)),
                             "set_fraction": float(inside.mean()), "band_points": int(band.sum()),
                             "band_fraction": float(band.mean()), "set_quantile": q,
                             "mean_min": float(mu.min()), "mean_max": float(mu.max())}
    for j, s in enumerate(symbols):
        stats[f"{s}_set_min"] = float(X[:, j].min()) if len(X) else math.nan
        stats[f"{s}_set_max"] = float(X[:, j].max()) if len(X) else math.nan
        stats[f"{s}_band_min"] = float(Xb[:, j].min()) if len(Xb) else math.nan
        stats[f"{s}_band_max"] = float(Xb[:, j].max()) if len(Xb) else math.nan
    return frame, stats


def _noise_setting(case: Case, w: Path, noise_sd: Any):
    """The noise level the GP uses: ``noise_sd`` (a number: --noise-sd; or a NoiseLevel), else the
    measured one of this case (W/noise/noise.json, else run.noise_sd), else None (fitted)."""
    from .noise import NoiseLevel, noise_level

    if noise_sd is None:
        return noise_level(case, w)
    if isinstance(noise_sd, NoiseLevel):
        return noise_sd
    if isinstance(noise_sd, bool) or not isinstance(noise_sd, (int, float)) or not (
            math.isfinite(noise_sd) and 0 < noise_sd < 90):
        raise InputError(f"value {noise_sd!r} is out of range; allowed: a per-run sd in (0, 90) deg",
                         field="--noise-sd")
    return NoiseLevel(float(noise_sd), (math.nan, math.nan), 0, "--noise-sd")


def _noise_consistency(level, nsd: float, ndf: int) -> str | None:
    """A note when the exact repeats' scatter contradicts the noise level the GP was given (F test,
    or chi-square for a level taken as known): the noise may not be the same everywhere."""
    if level is None or ndf < MIN_REPEAT_DF or not math.isfinite(nsd):
        return None
    from scipy import stats

    ratio = (nsd / level.sd) ** 2
    if level.n >= 2:
        cdf = float(stats.f.cdf(ratio, ndf, level.n - 1))
    else:
        cdf = float(stats.chi2.cdf(ratio * ndf, ndf))
    p = 2 * min(cdf, 1 - cdf)
    if p < 0.05:
        return (f"the exact repeats scatter by {nsd:.3g} deg ({ndf} df) against the {level.sd:.3g} deg the GP was "
                f"given (p = {p:.3f}): the noise may differ across the box; measure it near the best point "
                f"(`rkbcal noise CASE --set ...`)")
    return None


# --------------------------------------------------------------------------- figure


def surface_plot(sur: Surrogate, symbols, fs, box: Box, target: float, delta: float, best_x,
                 reused: list[_Obs], own: list[_Obs], status: str, path: Path, df: float | None = None) -> Path:
    """Posterior mean with the target contour (+- tolerance) and the runs; beside it the map of P."""
    from matplotlib.ticker import FuncFormatter

    from ..plots import _save, plt

    k = len(symbols)
    lo, hi = box.lo, box.hi
    ub = box.unit(best_x)
    if k == 1:
        g = np.linspace(0.0, 1.0, 400)[:, None]
        mu, sd = sur.predict(g)
        x = box.natural(g)[:, 0]
        fig, ax = plt.subplots(figsize=(6.8, 4.6))
        ax.fill_between(x, mu - 2 * sd, mu + 2 * sd, color="#9ecae1", alpha=0.6, label="posterior mean +- 2 sd")
        ax.plot(x, mu, color="#08519c", label="posterior mean")
        ax.axhspan(target - delta, target + delta, color="red", alpha=0.15)
        ax.axhline(target, color="red", label=f"target {target:g} deg +- {delta:.3g}")
        for obs, style in ((reused, dict(marker="s", c="lightgrey", label="reused runs")),
                           (own, dict(marker="o", c="white", label="calibrate runs"))):
            ok = [o for o in obs if o.y is not None]
            if ok:
                ax.scatter([o.x[0] for o in ok], [o.y for o in ok], edgecolors="black", s=28, zorder=3, **style)
        ax.scatter([best_x[0]], [sur.predict(ub[None, :])[0][0]], marker="*", s=220, c="orange",
                   edgecolors="black", zorder=4, label="best point")
        ax.set_xlabel(f"{fs[0].symbol}: {fs[0].name}")
        if box.log[0]:
            ax.set_xscale("log")
        ax.set_ylabel("repose angle, deg")
        ax.set_title(f"GP surrogate ({status})")
        ax.legend(fontsize=8)
        return _save(fig, path)
    n = 121
    gx = np.linspace(0.0, 1.0, n)
    GX, GY = np.meshgrid(gx, gx)
    U = np.tile(ub, (n * n, 1))
    U[:, 0], U[:, 1] = GX.ravel(), GY.ravel()
    mu, sd = sur.predict(U)
    MU = mu.reshape(GX.shape)
    PP = np.exp(log_prob_within(mu, sd, target, delta, df)).reshape(GX.shape)
    NAT = box.natural(U)
    XN = NAT[:, 0].reshape(GX.shape)
    YN = NAT[:, 1].reshape(GX.shape)
    fig, axes = plt.subplots(1, 2, figsize=(13.5, 5.4), layout="constrained")
    ax = axes[0]
    filled = ax.contourf(XN, YN, MU, levels=20, cmap="viridis")
    lines = ax.contour(XN, YN, MU, levels=10, colors="white", linewidths=0.5, alpha=0.7)
    ax.clabel(lines, fontsize=7, fmt="%.1f")
    fig.colorbar(filled, ax=ax, label="posterior mean repose angle, deg")
    if MU.min() <= target <= MU.max():
        ax.contour(XN, YN, MU, levels=[target], colors="red", linewidths=2.2)
        ax.plot([], [], color="red", linewidth=2.2, label=f"target {target:g} deg")
    for lvl in (target - delta, target + delta):
        if MU.min() <= lvl <= MU.max():
            ax.contour(XN, YN, MU, levels=[lvl], colors="red", linewidths=0.8, linestyles="--")
    ax.plot([], [], color="red", linewidth=0.8, linestyle="--", label=f"+- {delta / target:.1%}")
    G = (np.abs(mu - target) - delta - set_quantile(df) * sd).reshape(GX.shape)
    if G.min() <= 0 <= G.max():
        ax.contour(XN, YN, G, levels=[0.0], colors="orange", linewidths=1.6)
        ax.plot([], [], color="orange", linewidth=1.6, label="95 % solution set")
    axes[1].contourf(XN, YN, PP, levels=np.linspace(0, 1, 11), cmap="magma")
    fig.colorbar(axes[1].collections[0], ax=axes[1], label="P(|RPA - target| < tolerance)")
    for a in axes:
        _points(a, reused, own, best_x)
        a.set_xlabel(f"{fs[0].symbol}: {fs[0].name}" + (" (log scale)" if box.log[0] else ""))
        a.set_ylabel(f"{fs[1].symbol}: {fs[1].name}" + (" (log scale)" if box.log[1] else ""))
        for is_log, axis, setter in ((box.log[0], a.xaxis, a.set_xscale), (box.log[1], a.yaxis, a.set_yscale)):
            if is_log:
                setter("log")
                axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
                axis.set_minor_formatter(FuncFormatter(lambda v, _: f"{v:g}" if f"{v:.0e}"[0] in "235" else ""))
        a.set_xlim(lo[0], hi[0])
        a.set_ylim(lo[1], hi[1])
    others = ", ".join(f"{s}={v:.4g}" for s, v in zip(symbols[2:], best_x[2:]))
    axes[0].set_title(f"GP surrogate, {len(own)} runs ({status})" + (f"; {others}" if others else ""))
    axes[1].set_title("posterior probability of meeting the tolerance")
    axes[0].legend(loc="best", fontsize=7, framealpha=0.8)
    return _save(fig, path)


def _points(ax, reused: list[_Obs], own: list[_Obs], best_x) -> None:
    def counts(obs):
        c: dict[tuple, int] = {}
        for o in obs:
            c[o.key] = c.get(o.key, 0) + 1
        return c

    rc = counts([o for o in reused if o.y is not None])
    if rc:
        pts = np.array([k for k in rc])
        ax.scatter(pts[:, 0], pts[:, 1], marker="s", c="lightgrey", edgecolors="black", s=[20 + 8 * v for v in
                   rc.values()], zorder=3, label="reused runs")
    styles = {"design": ("o", "white"), "search": ("o", "#fdae6b"), "refine": ("D", "#74c476"),
              "repeat": ("D", "#238b45"), "confirm": ("P", "#e31a1c")}
    for kind, (marker, colour) in styles.items():
        c = counts([o for o in own if o.row.get("kind") == kind])
        if c:
            pts = np.array([k for k in c])
            ax.scatter(pts[:, 0], pts[:, 1], marker=marker, c=colour, edgecolors="black",
                       s=[24 + 10 * v for v in c.values()], zorder=4, label=f"{kind} runs")
    ax.scatter([best_x[0]], [best_x[1]], marker="*", s=260, c="orange", edgecolors="black", zorder=5,
               label="best point")
