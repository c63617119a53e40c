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
  (:func:`rkbcal.stats.gp.make_kernel`).  Matern 5/2 is twice differentiable -- smooth enough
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
     incumbent's ``|mu - T|`` (closed form, :func:`~rkbcal.stats.gp.target_ei`) -- the expected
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
   any stage), so every run is its own job directory and repeats differ
   (:class:`_Batches` keeps the seeds, point numbers, failures and the progress
   count).  Runs go through :meth:`rkbcal.run.runner.Runner.run` (job directories,
   the W lock, the backend, stop handling), see :func:`_run`.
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

Several targets
---------------
One repose angle fixes a band in (C, D), not a point. Every run yields all of its
experiment's responses, so a second lab value (the fill's bulk density) costs no
extra run: ``targets={"repose_angle": 22.1, "bulk_density": 780}`` (``--target 22.1
--target bulk_density=780``). By default the targets are the lab's means of every
response the case's [lab] measured.

* **One GP per response** on the same runs (the first target, in the experiment's order,
  is the *primary*: the trace, solutions.csv and surface.png show it), each with its own
  noise level (``noise_sds`` / ``--noise-sd NAME=SD``, else noise.json's ``responses``,
  else fitted) and its own band, tol * T_r.
* **P is the product** of the per-response P: the GPs are independent, and the stage
  takes each run's seed scatter to be independent across its responses (a shared seed
  effect would make the product conservative where both move together).
* **Search**: the expected improvement of the worst standardised error,
  max_r |f_r - T_r| / delta_r, over the incumbent's, by Monte Carlo over 256 fixed
  normal draws (seeded); refine, repeat and confirm as for one target, with the joint
  P, and a confirmation agrees when every response's mean lies in its own predictive
  interval.
* **Out of reach** when any one response is out of reach by the one-target rule.
  Two responses whose sets do not cross in the box are reported (an empty joint set)
  but do not stop the search early.
* **First design**: 2k + 1 points per target, so that every GP learns its trend across
  the box; the joint set is only as small as each GP is sure of its response there.
* **The joint set**: the grid points in every response's 95 % set (joint_set.csv), with
  its fraction of the box and its area in natural units beside each response's own set
  (solution_set-<name>.csv): how far the second response pins what the first leaves
  free. sets.png draws every set and the intersection.

Outputs (``W/calibrate/``)
--------------------------
``runs.csv``       the stage's own runs (workdir layout + iteration, kind)
``reused.csv``     the runs of other stages (and results=) used as data
``trace.csv``      one row per surrogate fit: runs used, incumbent, predicted
                   and simulated RPA, RE, P, noise sd, the action taken
``solution_set.csv`` the grid points consistent with the target within the noise,
                   |mu - T| <= tol*T + q*s (:func:`~rkbcal.stats.gp.solution_set`), with its ranges in
                   summary.csv
``solutions.csv``  the level set mu(x) = T of the posterior mean in the box (the
                   identifiability view of ``optimize``): for k = 2 the traced
                   curve, with the posterior sd and P along it
``summary.csv``    one row: status, best point, predicted and simulated RPA, RE,
                   runs used / reused, noise estimates, settings (written last)
``surface.png``    posterior mean with the target contour and the points run,
                   and the map of P
``calibrate.json`` settings, kernel, notes (several targets: each target and the joint set)
``joint_set.csv``, ``solution_set-<name>.csv``, ``sets.png``  several targets only (above)
``settings.json``  written before the first run: the batch size (and the other
                   settings) that a rerun without ``batch`` replays
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import pandas as pd

from ..case import Case
from ..errors import InputError
from ..limits import MAX_BUDGET, check_int, check_seed
from ..run import jobs as _jobs
from ..run.runner import Runner, runner_for
from ..run.workdir import (
    check_target,
    lab_value,
    measured_angle,
    read_csv,
    read_results,
    relative_error,
    run_columns,
    stage_dir,
)
from ..stats.designs import Factor, coded_column
from ..stats.gp import (
    Box,
    Surrogate,
    log_prob_within,
    maximise,
    norm_ppf,
    set_area,
    set_grid,
    set_quantile,
    solution_set,
    target_ei,
)
from ..util import atomic_write_csv, atomic_write_json, clean_json
from . import parse_factors, stage_case

if TYPE_CHECKING:
    from .noise import NoiseLevel

__all__ = [
    "STAGE",
    "DEFAULT_BUDGET",
    "DEFAULT_TOLERANCE",
    "CONFIDENCE",
    "DEFAULT_FACTORS",
    "CalibrateOutput",
    "calibrate",
]

STAGE = "calibrate"
DEFAULT_BUDGET = 40
DEFAULT_TOLERANCE = 0.01
CONFIDENCE = 0.95  # posterior probability the incumbent meets the tolerance, to stop
DEFAULT_FACTORS = ("C", "D")  # the paper's significant factors (Table 4)
REPEAT_MARGIN = 0.05  # refine: repeat a simulated point when its P is within this of the best new point
AGREE_LEVEL = 0.975  # confirmation: within the two-sided 95 % posterior predictive interval
N_CANDIDATES = 1024  # Sobol candidates per factor (capped)
STATUSES = ("converged", "not_converged")
MAX_DEFAULT_BATCH = 8  # the batch when only --jobs is given, at most
SETTINGS_NAME = "settings.json"  # written first: the batch size a resume replays
KINDS = ("design", "search", "refine", "repeat", "confirm")
MIN_REPEAT_DF = 3  # degrees of freedom of exact repeats (pure error) needed before a confirmation
REACH_RUNS = 8  # out of reach: runs near the incumbent before an empty solution set stops the search
REACH_RADIUS = 0.05  # "near": within this distance of the incumbent in the unit box
JOINT_EI_DRAWS = 256  # Monte Carlo draws of the joint EI (several targets)

StepCallback = Callable[[dict], None]


# --------------------------------------------------------------------------- the surrogate


# --------------------------------------------------------------------------- observations


@dataclass
class _Obs:
    x: np.ndarray  # natural, calibrated factors
    y: float | None  # the primary target's response (the first), None when the run failed or lacks it
    seed: int
    job_id: str
    source: str  # stage name, "external" or "calibrate"
    status: str
    row: dict = field(default_factory=dict)  # the runs.csv row (own runs: the full record)
    ys: dict[str, float] = field(default_factory=dict)  # every target's response the run read, by name

    @property
    def key(self) -> tuple:
        return _key(self.x)


def _key(x) -> tuple:
    return tuple(round(float(v), 12) for v in np.atleast_1d(x))


def _finite(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def _values(record: Mapping[str, Any], names: Sequence[str], valid: bool) -> tuple[float | None, dict[str, float]]:
    """(the primary response, every named response that is a finite number) of a valid run's flat record."""
    if not valid:
        return None, {}
    ys = {n: v for n in names if (v := _finite(record.get(n))) is not None}
    return ys.get(names[0]), ys


def _held_match(case: Case, values: Mapping[str, float], symbols: Sequence[str]) -> bool:
    for f in case.factors:
        if f.symbol in symbols:
            continue
        default = cast(float, f.default)  # a case factor's default is always set
        v = values.get(f.symbol, default)
        if not math.isclose(float(v), default, rel_tol=1e-9, abs_tol=1e-12):
            return False
    return True


def _stage_runs(
    w: Path, case: Case, symbols: Sequence[str], names: Sequence[str], notes: list[str], ranks: int | None = None
) -> tuple[list[_Obs], list[_Obs]]:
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
            values = {
                f.symbol: float(rec[f.symbol])
                if f.symbol in rec and pd.notna(rec[f.symbol])
                else cast(float, f.default)
                for f in case.factors
            }
            if not _held_match(case, values, symbols):
                continue
            result = _jobs.load_result(_jobs.job_dir(w, job_id))
            if result is None:
                continue
            result = _jobs.as_measured(result, case.lab.measurand)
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
            y, ys = _values(result, names, result.get("status") == _jobs.VALID)
            ok = y is not None
            o = _Obs(
                np.array([values[s] for s in symbols]),
                y,
                seed,
                job_id,
                stage,
                str(result.get("status")),
                {**rec, "source": stage},
                ys,
            )
            if int(result.get("mpi_ranks") or case.run.mpi_ranks) == own_ranks:
                every.append(o)  # its seed is taken at this point (the job this stage would make exists)
            if ok:
                valid.append(o)
    if skipped:
        notes.append(f"{skipped} run(s) of other stages left out: their job ids do not match the current case")
    return valid, every


def _external(
    results: str | Path,
    case: Case,
    symbols: Sequence[str],
    names: Sequence[str],
    results_convention: str | None = None,
) -> list[_Obs]:
    ext = read_results(results, case, symbols=symbols, convention=results_convention, response=names[0], also=names[1:])
    out = []
    for rec in ext.to_dict("records"):
        values = {f.symbol: float(rec[f.symbol]) for f in case.factors}
        y, ys = _values(rec, names, True)
        if _held_match(case, values, symbols) and y is not None:
            out.append(
                _Obs(
                    np.array([values[s] for s in symbols]),
                    y,
                    int(rec["seed"]),
                    "external",
                    "external",
                    _jobs.VALID,
                    {**rec, "source": "external"},
                    ys,
                )
            )
    if not out:
        raise InputError(
            f"no row with the other factors at the case defaults; allowed: rows varying only {', '.join(symbols)}",
            file=str(results),
        )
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
    measurand: str = "band"  # which angle the target and the runs are (case.MEASURANDS)
    response: str = "repose_angle"  # the primary target's response (the one above)
    unit: str = "deg"
    # several targets: one dict per target (response, unit, value, source, delta, noise, at_best, simulated,
    # solution_set), the primary first; and the joint solution set's summary (set_fraction, set_area, ...)
    targets: list[dict] = field(default_factory=list)
    joint_set_stats: dict = field(default_factory=dict)

    @property
    def measurand_label(self) -> str:
        from ..case import MEASURANDS

        return MEASURANDS[self.measurand]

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
            raise InputError(
                f"unknown factor(s) {', '.join(unknown)}; allowed: {', '.join(sorted(known))}",
                file=str(sig_path),
                field="symbol",
            )
        if not chosen:
            raise InputError(
                "no factor was significant in the screening; allowed: --factors C,D to choose the factors",
                file=str(sig_path),
            )
        notes.append(f"factors {','.join(chosen)} from {sig_path}")
        return [f.symbol for f in case.factors if f.symbol in chosen]
    have = {f.symbol for f in case.factors}
    if not set(DEFAULT_FACTORS) <= have:
        raise InputError(
            "no W/screen/significant.csv and the case lacks the default factors C, D; allowed: --factors",
            field="--factors",
        )
    notes.append(
        "no W/screen/significant.csv: calibrating C,D (the paper's significant factors, Table 4); "
        "--factors chooses others"
    )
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
                notes.append(
                    f"batch {prev} as the calibration already in W (so its decisions replay); --batch {jobs} to change"
                )
            return prev
    if jobs > MAX_DEFAULT_BATCH:  # e.g. --backend slurm submits everything pending (--jobs 256)
        notes.append(
            f"batch {MAX_DEFAULT_BATCH}, not --jobs {jobs}: a sequential design gains little from larger "
            f"rounds; --batch to change"
        )
        return MAX_DEFAULT_BATCH
    return int(jobs)


def _check_settings(w: Path, case_path, *, budget, batch, initial, seed, tolerance, target) -> tuple:
    """The checked (budget, batch, initial, seed); InputError naming the option otherwise."""
    if case_path is None and not (w / "case.toml").is_file():
        raise InputError(
            "no case.toml in the work directory; allowed: `rkbcal calibrate CASE --workdir W`",
            file=str(w),
            field="case",
        )
    budget = check_int(budget, 1, MAX_BUDGET, field="--budget")
    if batch is not None:
        batch = check_int(batch, 1, MAX_BUDGET, field="--batch")
    if initial is not None:
        initial = check_int(initial, 0, MAX_BUDGET, field="--initial")
    seed = check_seed(seed, field="--design-seed")  # also the GP's random_state, which must fit in 32 bits
    if not (isinstance(tolerance, (int, float)) and 0 < tolerance < 1):
        raise InputError(
            f"value {tolerance!r} is out of range; allowed: a relative error in (0, 1), e.g. 0.01 "
            f"(`--tolerance-percent 1`)",
            field="tolerance",
        )
    if target is not None:
        check_target(target)
    return budget, batch, initial, seed


def _reused_data(
    w: Path,
    case: Case,
    symbols: Sequence[str],
    names: Sequence[str],
    notes: list[str],
    ranks: int | None,
    results: str | Path | None,
    results_convention: str | None,
) -> tuple[list[_Obs], dict[tuple, set[int]]]:
    """(the observations of other stages and ``results=``, the seeds already taken at each point)."""
    reused, seen_runs = _stage_runs(w, case, symbols, names, notes, ranks)
    if results is not None:
        reused += _external(results, case, symbols, names, results_convention)
    used_seeds: dict[tuple, set[int]] = {}
    for o in seen_runs:
        used_seeds.setdefault(o.key, set()).add(o.seed)
    return reused, used_seeds


def _design_size(
    reused: list[_Obs], box: Box, k: int, initial: int | None, budget: int, notes: list[str], targets: int = 1
) -> int:
    """Points of the first design: ``initial`` (default 2k + 1 per target) less the distinct reused points in
    the box, at least enough for 2 distinct points, at most the budget.

    Several targets: the joint set is only as small as every GP is sure across the box, and a search that
    finds the answer spends its runs near it; a first design of 2k + 1 points per response spreads enough
    runs over the box for each GP to learn its trend (on the test emulator 5 points left the second
    response's set at 74 % of the box, 10 at 17 %)."""
    in_box = [o for o in reused if box.inside(o.x)]
    n_reused_points = len({o.key for o in in_box})
    n_init = (2 * k + 1) * int(targets) if initial is None else int(initial)
    n_design = max(0, n_init - n_reused_points)
    if len({o.key for o in reused}) + n_design < 2:
        n_design = 2 - len({o.key for o in reused})
    if n_design > budget:
        notes.append(f"first design cut from {n_design} to the budget of {budget} runs")
        n_design = budget
    if reused:
        srcs = sorted({o.source for o in reused})
        notes.append(
            f"{len(reused)} run(s) at {len({o.key for o in reused})} point(s) reused from "
            f"{', '.join(srcs)} ({n_reused_points} point(s) in the box)"
        )
    return n_design


@dataclass(frozen=True)
class _Target:
    """One response to match: its lab value (or --target), the tolerance band and the noise level of its GP."""

    name: str  # the experiment's response
    unit: str
    value: float  # T
    source: str  # "lab" (the case's lab mean) or "--target"
    delta: float  # tolerance * T, in the response's unit
    level: NoiseLevel | None  # the per-run sd its GP is fixed at; None: fitted
    noise_df: float | str | None  # Student's t df in P: "repeats" (the exact repeats'), n - 1, None (normal)

    def describe(self) -> str:
        return f"{self.name} {self.value:.6g} {self.unit} ({self.source}) +- {self.delta:.3g}"


@dataclass(frozen=True)
class _Setup:
    """What one calibration is, fixed before its first run: the case, the target, the noise level,
    the factor box, the settings a resume replays (settings.json) and the data already in W."""

    w: Path
    case: Case
    notes: list[str]  # for the user: appended to until calibrate.json is written
    targets: tuple[_Target, ...]  # the responses to match, the primary first (module docstring, "Several targets")
    tolerance: float  # relative error to reach
    budget: int  # the stage's own runs, at most
    seed: int
    symbols: list[str]
    fs: list[Factor]
    box: Box
    held: dict[str, float]  # the other factors, at the case defaults
    out_dir: Path  # W/calibrate
    jobs: int  # runs at once
    batch: int  # runs per round
    reused: list[_Obs]  # the other stages' runs and results= used as data
    seeds_taken: dict[tuple, set[int]]  # by point: the seeds already run there (by any stage)
    n_design: int  # points of the first design
    results: str | Path | None  # results=, for calibrate.json

    # the primary target's, which the trace, the solution curve and surface.png show
    @property
    def primary(self) -> _Target:
        return self.targets[0]

    @property
    def target(self) -> float:
        return self.targets[0].value

    @property
    def target_source(self) -> str:
        return self.targets[0].source

    @property
    def delta(self) -> float:
        return self.targets[0].delta

    @property
    def level(self) -> NoiseLevel | None:
        return self.targets[0].level

    @property
    def noise_df(self) -> float | str | None:
        return self.targets[0].noise_df

    @property
    def names(self) -> list[str]:
        return [t.name for t in self.targets]

    @property
    def joint(self) -> bool:
        return len(self.targets) > 1


def _noise_notes(level: NoiseLevel | None, notes: list[str], name: str | None = None) -> float | str | None:
    """The df of Student's t in P for the noise level (see :func:`_assess`), with a note on where it came from
    (``name``: the response, for a calibration against several)."""
    head = f"noise of {name}" if name else "noise"
    if level is None:
        notes.append(
            f"{head}: fitted by the GP, not measured; `rkbcal noise CASE --workdir W --repeats 8` measures "
            "it (or give --noise-sd, or run.noise_sd in the case)"
        )
        return "repeats"  # the exact repeats' (noise fitted)
    notes.append(
        f"{head}: {level.describe()}; the GP's white-noise level is fixed at it"
        + (
            f" and P uses Student's t with {level.n - 1} df"
            if level.n >= 2
            else " (taken as known: P uses the normal distribution)"
        )
    )
    return float(level.n - 1) if level.n >= 2 else None


def _targets(
    case: Case,
    w: Path,
    tolerance: float,
    target: float | None,
    targets: Mapping[str, float] | None,
    responses: Sequence[str] | None,
    noise_sd: Any,
    noise_sds: Mapping[str, Any] | None,
    notes: list[str],
) -> tuple[_Target, ...]:
    """The responses to match, in the experiment's order: those given a value (``target``: the first
    response's; ``targets``: by name), those named in ``responses`` (at the lab's mean), else every response
    the lab measured (without any, the angle's missing-reading error). Each with its noise level:
    ``noise_sd`` (the first response's) or ``noise_sds`` by name, else the measured one (noise_level)."""
    from .. import experiments
    from .noise import noise_level

    exp = experiments.of(case)
    first = exp.first_response.name
    given: dict[str, float] = {}
    if target is not None:
        given[first] = float(target)
    for name, value in (targets or {}).items():
        exp.response(name, field="--target")
        given[name] = check_target(value, response=exp.response(name))
    named = list(given)
    for name in responses or ():
        if exp.response(name).name not in named:
            named.append(name)
    if not named:
        named = [r.name for r in exp.responses if math.isfinite(case.lab.mean(r.name))] or [first]
    sds = dict(noise_sds or {})
    if noise_sd is not None:
        sds[first] = noise_sd
    levels = {name: _noise_setting(case, w, sd, exp.response(name, field="--noise-sd")) for name, sd in sds.items()}
    unused = [name for name in levels if name not in named]
    if unused:
        raise InputError(
            f"value {unused[0]!r} is not a target of this calibration; allowed: a noise sd for one of "
            + ", ".join(named),
            field="--noise-sd",
        )
    out = []
    for r in exp.responses:  # the experiment's order: its first response is the primary when it is a target
        if r.name not in named:
            continue
        if r.name in given:
            value, source = given[r.name], "--target"
        elif r.name == first and not given and not responses:  # the one default target: the angle's message
            value, source = float(measured_angle(case)), "lab"
        else:
            value, source = lab_value(case, r, f" or --target {r.name}=VALUE"), "lab"
        if r.name in levels:
            level = levels[r.name]
        else:
            level = noise_level(case, w) if r.name == first else noise_level(case, w, response=r.name)
        df = _noise_notes(level, notes, r.name if len(named) > 1 else None)
        out.append(_Target(r.name, r.unit, value, source, float(tolerance) * value, level, df))
    if len(out) > 1:
        notes.append(
            "targets: " + "; ".join(t.describe() for t in out) + ": one GP per response, P the product of theirs"
        )
    return tuple(out)


def _factor_box(case: Case, symbols: Sequence[str], scale: str) -> tuple[list[Factor], Box]:
    """The calibrated factors and their box; InputError when the box is empty or not physical."""
    fs = [case.factor(s) for s in symbols]
    lo = np.array([f.low for f in fs], dtype=float)
    hi = np.array([f.high for f in fs], dtype=float)
    bad = [f.symbol for f in fs if not f.high > f.low]
    if bad:
        raise InputError(
            f"factor {bad[0]} has low >= high; allowed: a box with low < high", file=case.path, field=bad[0]
        )
    for corner in (lo, hi):  # the box must be physical (negative friction, ...)
        case.point(dict(zip(symbols, corner)))
    return fs, Box(lo, hi, scale)


def _setup(
    w: Path,
    case_path: str | Path | None,
    runner: Runner,
    *,
    factors: str | Sequence[str] | None,
    budget: int,
    tolerance: float,
    batch: int | None,
    initial: int | None,
    seed: int,
    results: str | Path | None,
    results_convention: str | None,
    scale: str,
    target: float | None,
    targets: Mapping[str, float] | None,
    responses: Sequence[str] | None,
    noise_sd: Any,
    noise_sds: Mapping[str, Any] | None,
) -> _Setup:
    """The case, targets, noise, factor box and batch of the calibration; settings.json is written
    here, before the first run, so that a resume replays the same batch."""
    case, notes = stage_case(w, case_path)
    chosen = _targets(case, w, tolerance, target, targets, responses, noise_sd, noise_sds, notes)
    names = [t.name for t in chosen]
    symbols = _choose_symbols(w, case, factors, notes)
    fs, box = _factor_box(case, symbols, scale)
    out_dir = stage_dir(w, STAGE)
    jobs = runner.workers(case)
    q = _batch_size(out_dir, batch, jobs, notes)
    atomic_write_json(
        out_dir / SETTINGS_NAME,
        {
            "batch": q,
            "seed": int(seed),
            "factors": symbols,
            "scale": scale,
            "initial": initial,
            "budget": int(budget),
            "tolerance": float(tolerance),
            "target": chosen[0].value,
            "noise_sd": chosen[0].level.sd if chosen[0].level is not None else None,
            **(
                {
                    "targets": {t.name: t.value for t in chosen},
                    "noise_sds": {t.name: t.level.sd if t.level is not None else None for t in chosen},
                }
                if len(chosen) > 1
                else {}
            ),
        },
    )
    reused, seeds_taken = _reused_data(w, case, symbols, names, notes, runner.ranks, results, results_convention)
    return _Setup(
        w=w,
        case=case,
        notes=notes,
        targets=chosen,
        tolerance=tolerance,
        budget=budget,
        seed=seed,
        symbols=symbols,
        fs=fs,
        box=box,
        held={f.symbol: cast(float, f.default) for f in case.factors if f.symbol not in symbols},
        out_dir=out_dir,
        jobs=jobs,
        batch=q,
        reused=reused,
        seeds_taken=seeds_taken,
        n_design=_design_size(reused, box, len(symbols), initial, budget, notes, len(chosen)),
        results=results,
    )


def calibrate(
    workdir: str | Path,
    case: str | Path | None = None,
    *,
    runner: Runner | None = None,
    factors: str | Sequence[str] | None = None,
    budget: int = DEFAULT_BUDGET,
    tolerance: float = DEFAULT_TOLERANCE,
    batch: int | None = None,
    initial: int | None = None,
    seed: int = 0,
    results: str | Path | None = None,
    results_convention: str | None = None,
    scale: str = "auto",
    on_step: StepCallback | None = None,
    plots: bool = True,
    target: float | None = None,
    noise_sd: Any = None,
    targets: Mapping[str, float] | None = None,
    responses: Sequence[str] | None = None,
    noise_sds: Mapping[str, Any] | None = None,
) -> CalibrateOutput:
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

    Several targets (module docstring, "Several targets"): ``targets`` gives values by response name
    (``{"repose_angle": 22.1, "bulk_density": 780}``), ``responses`` names responses matched at the lab's
    mean, ``noise_sds`` the per-run sds by name; without any of them (and no ``target``), every response the
    case's [lab] measured is a target.
    """
    w = Path(workdir)
    budget, batch, initial, seed = _check_settings(
        w, case, budget=budget, batch=batch, initial=initial, seed=seed, tolerance=tolerance, target=target
    )
    runner = runner_for(w, runner)
    setup = _setup(
        w,
        case,
        runner,
        factors=factors,
        budget=budget,
        tolerance=tolerance,
        batch=batch,
        initial=initial,
        seed=seed,
        results=results,
        results_convention=results_convention,
        scale=scale,
        target=target,
        targets=targets,
        responses=responses,
        noise_sd=noise_sd,
        noise_sds=noise_sds,
    )
    runs = _Batches(runner, setup)
    found = _search(setup, runs, on_step)
    return _outputs(setup, runs, found, plots)


# --------------------------------------------------------------------------- the runs


class _Batches:
    """The stage's own runs, batch after batch: the seed of each run, the point numbers, the failures
    per point, and the count of finished runs that the progress callback shows against the budget."""

    def __init__(self, runner: Runner, setup: _Setup):
        self.runner = runner
        self.case, self.symbols, self.budget, self.names = setup.case, setup.symbols, setup.budget, setup.names
        self.used_seeds = {key: set(seeds) for key, seeds in setup.seeds_taken.items()}
        self.own: list[_Obs] = []  # every run of this stage, in order (failed runs too)
        self.point_numbers: dict[tuple, int] = {}  # runs.csv "point": 1, 2, ... in order of first run
        self.failures: dict[tuple, int] = {}  # failed runs by point (two exclude it from the search)
        self.new_count = 0  # runs simulated by this call (not found in their job directory)
        self.reported = 0  # runs finished in this call, for the progress callback

    def run(self, xs: Sequence[np.ndarray], kinds: Sequence[str], iteration: int) -> None:
        """Run one batch (a point and its kind each) and record the runs in :attr:`own`."""
        tasks = [(x, self._next_seed(x), kind) for x, kind in zip(xs, kinds)]
        results = _run(self.runner, self.case, tasks, self.symbols, on_result=self._on_result)
        for (x, seed, kind), r in zip(tasks, results):
            self.own.append(self._record(x, seed, kind, r, iteration))

    def _next_seed(self, x: np.ndarray) -> int:
        """The smallest seed not run at this point yet (every run is a new job), now taken."""
        key = _key(x)
        used = self.used_seeds.setdefault(key, set())
        seed = 0
        while seed in used:
            seed += 1
        used.add(seed)
        if key not in self.point_numbers:
            self.point_numbers[key] = len(self.point_numbers) + 1
        return seed

    def _record(self, x: np.ndarray, seed: int, kind: str, r: dict, iteration: int) -> _Obs:
        """The observation of one finished run, with its runs.csv row; a failure is counted at its point."""
        key = _key(x)
        row = {
            "iteration": iteration,
            "kind": kind,
            "point": self.point_numbers[key],
            "repeat": sum(1 for o in self.own if o.key == key),
            "seed": seed,
        }
        full = self.case.point(dict(zip(self.symbols, x)))
        row.update({f.symbol: full[f.name] for f in self.case.factors})
        for col in run_columns(self.case)[3:]:
            v = r.get(col)
            row[col] = None if v is None or (isinstance(v, float) and math.isnan(v)) else v
        y, ys = _values(row, self.names, row.get("status") == _jobs.VALID)
        if y is None:
            self.failures[key] = self.failures.get(key, 0) + 1
        return _Obs(np.array(x, dtype=float), y, seed, str(row.get("job_id")), STAGE, str(row.get("status")), row, ys)

    def _on_result(self, result: dict) -> None:
        self.reported += 1
        if not result.get("cached"):
            self.new_count += 1
        if self.runner.progress:
            self.runner.progress(self.reported, self.budget, result, "")


def _run(
    runner: Runner,
    case: Case,
    tasks: Sequence[tuple[np.ndarray, int, str]],
    symbols: Sequence[str],
    *,
    on_result: Callable[[dict], None],
) -> list[dict]:
    """Run (point, seed, kind) tasks with exactly their seeds: one result dict per task, in order.
    No retries: a failed run is re-planned by the stage, with the next seed."""
    from ..run.runner import Task

    runs = [Task(case, dict(zip(symbols, (float(v) for v in x))), int(s)) for x, s, _ in tasks]
    return runner.run(runs, stage=STAGE, retries=0, progress=lambda done, total, r, label: on_result(r))


# --------------------------------------------------------------------------- the search


@dataclass(frozen=True)
class _Found:
    """How the search ended: the status and why, the last state and surrogate, the trace."""

    status: str  # converged | not_converged
    reason: str
    state: dict  # the incumbent (see _assess); {} when no surrogate was fitted
    joint: _Joint | None  # the last fit; None when fewer than 2 points had a valid run
    trace_rows: list[dict]
    iteration: int  # rounds of the loop: surrogate fits, and design points added after failed runs


def _search(s: _Setup, runs: _Batches, on_step: StepCallback | None) -> _Found:
    """The first design, then fit, assess and run batch after batch until converged, out of reach or
    out of budget (module docstring, items 2-6)."""
    from scipy.stats import qmc

    k = len(s.symbols)
    rng_cand = np.random.default_rng([int(s.seed), 7])
    m = int(math.ceil(math.log2(min(N_CANDIDATES * k, 8192))))
    cands = qmc.Sobol(d=k, scramble=True, seed=np.random.default_rng([int(s.seed), 1])).random_base2(m)
    trace_rows: list[dict] = []

    def traced(row: dict) -> None:
        trace_rows.append(row)
        if on_step:
            on_step(dict(row))

    iteration = 0
    if s.n_design:
        lhs = qmc.LatinHypercube(d=k, scramble=True, seed=np.random.default_rng([int(s.seed), 0])).random(s.n_design)
        xs = [s.box.proposal(u) for u in lhs]
        runs.run(xs, ["design"] * len(xs), iteration)
    confirming: dict | None = None
    while True:
        iteration += 1
        data = [o for o in s.reused + runs.own if o.y is not None]
        if len({o.key for o in data}) < 2:
            if len(runs.own) >= s.budget:
                reason = f"budget of {s.budget} runs spent before the surrogate could be fitted (too many failed runs)"
                return _Found("not_converged", reason, {}, None, trace_rows, iteration)
            # too little valid data to fit (failed runs): one more design point
            seed_extra = np.random.default_rng([int(s.seed), 100 + iteration])
            extra = qmc.LatinHypercube(d=k, scramble=True, seed=seed_extra).random(1)
            runs.run([s.box.proposal(extra[0])], ["design"], iteration)
            continue
        joint = _fit(s, data)
        state = _assess(joint, data, s.box, runs.failures)
        row = _trace_row(iteration, runs.own, state, joint, s)
        if confirming is not None:
            agree, msg = _agreement(confirming, runs.own, s.box, joint)
            row["confirmation"] = msg
            if agree:  # report the confirmed point, even if another has a larger P now
                state = _assess(joint, data, s.box, runs.failures, force_key=confirming["key"])
                row.update(_trace_row(iteration, runs.own, state, joint, s))
                row["confirmation"] = msg
                row["action"] = "stop"
                traced(row)
                return _Found("converged", msg, state, joint, trace_rows, iteration)
            confirming = None
            s.notes.append(f"iteration {iteration}: {msg}; search continues")
        reach = _out_of_reach(joint, data, s.symbols, s.fs, s.box, s.seed)
        remaining = s.budget - len(runs.own)
        if reach or remaining <= 0:
            row["action"] = "stop"
            traced(row)
            reason = reach or _budget_reason(s, state, data)
            return _Found("not_converged", reason, state, joint, trace_rows, iteration)
        xs, kinds, confirming = _next_runs(s, joint, state, data, min(s.batch, remaining), runs, cands, rng_cand)
        row["action"] = kinds[0] if len(set(kinds)) == 1 else "+".join(kinds)
        row["proposed"] = "; ".join(", ".join(f"{sym}={v:.6g}" for sym, v in zip(s.symbols, x)) for x in xs)
        traced(row)
        runs.run(xs, kinds, iteration)


def _next_runs(
    s: _Setup,
    joint: _Joint,
    state: dict,
    data: list[_Obs],
    n: int,
    runs: _Batches,
    cands: np.ndarray,
    rng: np.random.Generator,
) -> tuple[list[np.ndarray], list[str], dict | None]:
    """The next ``n`` runs (points, kinds) and, for a confirmation, what it must agree with.

    P >= 95 % with the seed scatter not measured yet: repeats at the incumbent; P >= 95 %: a
    confirmation there; else search / refine (:func:`_propose`)."""
    _, ndf = _pure_error(data)
    measured = all(t.level is not None for t in s.targets)
    if state["probability"] >= CONFIDENCE and ndf < MIN_REPEAT_DF and not measured:
        # the GP's noise level (and so P) may be too small by chance; repeats at the incumbent
        # measure the scatter (not needed when the noise was measured)
        return [state["x"]] * n, ["repeat"] * n, None
    if state["probability"] >= CONFIDENCE:
        parts = []
        for i, (t, sur, df) in enumerate(joint.fitted()):
            nsd, _ = _pure_error(data, None if i == 0 else t.name)
            if t.level is not None:
                noise = t.level.sd  # the measured per-run sd
            else:
                noise = max(sur.noise_sd, nsd) if math.isfinite(nsd) else sur.noise_sd
            at = (
                {"mu": state["mu"], "sd": state["sd"]}
                if i == 0
                else {k: state["parts"][t.name][k] for k in ("mu", "sd")}
            )
            parts.append({"name": t.name, "unit": t.unit, **at, "noise": noise, "df": df})
        confirming = {
            "key": _key(state["x"]),
            "x": state["x"],
            "start": len(runs.own),
            "n": n,
            "parts": parts,
        }
        return [state["x"]] * n, ["confirm"] * n, confirming
    xs, kinds = _propose(joint, state, data, n, cands, rng, s.box, runs.failures, s.seed)
    return xs, kinds, None


def _budget_reason(s: _Setup, state: dict, data: list[_Obs]) -> str:
    """Why the search stopped when the budget is spent, with what it lacked."""
    reason = f"budget of {s.budget} runs spent; best P = {state['probability']:.3f}"
    _, ndf = _pure_error(data)
    if state["probability"] >= CONFIDENCE and ndf < MIN_REPEAT_DF and any(t.level is None for t in s.targets):
        return reason + (
            f" but the seed scatter is not measured yet ({ndf} df of repeats, needs "
            f"{MIN_REPEAT_DF}) and no confirmation ran"
        )
    if state["probability"] >= CONFIDENCE:
        return reason + " but no confirmation ran"
    return reason + f" (needs {CONFIDENCE:g})"


# --------------------------------------------------------------------------- outputs


@dataclass(frozen=True)
class _Answer:
    """What the outputs report: the final status and reason, the best point and the runs there, the
    noise estimates, the failed runs and the solution set."""

    status: str
    reason: str
    state: dict  # the best point (see _assess; without a surrogate, the run closest to the target)
    sur: Surrogate | None  # the primary target's GP
    joint: _Joint | None
    iteration: int
    best: dict[str, float]  # natural, by symbol
    at_best: list[float]  # the valid runs at the best point, deg
    nsd: float  # pooled sd of exact repeats, deg
    ndf: int
    failed: list[dict]
    solutions: pd.DataFrame
    set_frame: pd.DataFrame
    set_stats: dict
    # several targets: each other response's own set (name -> (rows, summary)), and the joint set
    response_sets: dict[str, tuple[pd.DataFrame, dict]] = field(default_factory=dict)
    joint_frame: pd.DataFrame = field(default_factory=pd.DataFrame)
    joint_stats: dict = field(default_factory=dict)
    at_best_by: dict[str, list[float]] = field(default_factory=dict)  # the other responses' runs at the best point


def _answer(s: _Setup, runs: _Batches, found: _Found) -> _Answer:
    """The search's result with the closing notes (in this order: no surrogate, noise, solution set)."""
    data = [o for o in s.reused + runs.own if o.y is not None]
    sur = found.joint.sur if found.joint is not None else None
    state = found.state if sur is not None else _closest_run(data, runs.own, s.target, s.out_dir, s.notes)
    nsd, ndf = _pure_error(data)
    reason = _closing_notes(
        found.status, found.reason, state, sur, s.level, nsd, ndf, s.budget, s.delta, s.box, s.notes
    )
    solutions, set_frame, set_stats = _solution_outputs(
        sur, s.symbols, s.fs, s.box, s.target, s.delta, state, s.seed, s.notes, s.primary
    )
    response_sets, joint_frame, joint_stats = (
        _joint_sets(found.joint, s, set_stats) if s.joint and found.joint is not None else ({}, pd.DataFrame(), {})
    )
    failed = [
        {
            "point": int(o.row["point"]),
            "seed": o.seed,
            "status": o.status,
            "job_id": o.job_id,
            "message": str(o.row.get("message") or ""),
        }
        for o in runs.own
        if o.y is None
    ]
    key = _key(state["x"])
    return _Answer(
        status=found.status,
        reason=reason,
        state=state,
        sur=sur,
        joint=found.joint,
        iteration=found.iteration,
        best={sym: float(v) for sym, v in zip(s.symbols, state["x"])},
        at_best=[cast(float, o.y) for o in data if o.key == _key(state["x"])],  # data: valid runs, y set
        nsd=nsd,
        ndf=ndf,
        failed=failed,
        solutions=solutions,
        set_frame=set_frame,
        set_stats=set_stats,
        response_sets=response_sets,
        joint_frame=joint_frame,
        joint_stats=joint_stats,
        at_best_by={t.name: [o.ys[t.name] for o in data if o.key == key and t.name in o.ys] for t in s.targets[1:]},
    )


def _joint_sets(joint: _Joint, s: _Setup, primary_stats: dict) -> tuple[dict, pd.DataFrame, dict]:
    """Each other target's own 95 % solution set (as the primary's), and the joint set: the grid points in
    every target's set, the settings consistent with all the lab's values at once. Its summary holds the
    fraction of the box and the area (natural units) of each response's set and of the joint one."""
    own: dict[str, tuple[pd.DataFrame, dict]] = {}
    for t, sur, df in joint.fitted()[1:]:
        own[t.name] = solution_set(
            sur.predict, s.symbols, s.fs, s.box, t.value, t.delta, df, seed=s.seed, response=t.name
        )
        if own[t.name][1]["set_points"] == 0:
            st = own[t.name][1]
            s.notes.append(
                f"the solution set of {t.name} is empty: the posterior mean spans {st['mean_min']:.4g}.."
                f"{st['mean_max']:.4g} {t.unit} in the box and excludes {t.value:.4g} +- {t.delta:.3g}"
            )
    U = set_grid(len(s.symbols), s.seed)
    inside = np.ones(len(U), dtype=bool)
    cols: dict[str, np.ndarray] = {}
    lp = np.zeros(len(U))
    for t, sur, df in joint.fitted():
        mu, sd = (np.asarray(v, dtype=float) for v in sur.predict(U))
        inside &= np.abs(mu - t.value) <= t.delta + set_quantile(df) * sd
        cols[f"predicted_{t.name}"], cols[f"posterior_sd_{t.name}"] = mu, sd
        lp = lp + log_prob_within(mu, sd, t.value, t.delta, df)
    X = s.box.natural(U[inside])
    frame = pd.DataFrame({sym: X[:, j] for j, sym in enumerate(s.symbols)})
    for j, (sym, f) in enumerate(zip(s.symbols, s.fs)):
        frame[coded_column(sym)] = (X[:, j] - f.centre) / f.half_range
    for name, v in cols.items():
        frame[name] = v[inside]
    frame["probability"] = np.exp(lp[inside])
    stats: dict[str, Any] = {
        "set_points": int(inside.sum()),
        "grid_points": int(len(U)),
        "set_fraction": float(inside.mean()),
        "set_area": set_area(s.box, U, inside),
        "by_response": {
            name: {k: st.get(k) for k in ("set_points", "set_fraction", "set_area")}
            for name, st in [(s.primary.name, primary_stats), *[(n, v[1]) for n, v in own.items()]]
        },
    }
    for j, sym in enumerate(s.symbols):
        stats[f"{sym}_set_min"] = float(X[:, j].min()) if len(X) else math.nan
        stats[f"{sym}_set_max"] = float(X[:, j].max()) if len(X) else math.nan
    alone = primary_stats.get("set_area") or 0.0
    stats["area_against_primary"] = stats["set_area"] / alone if alone > 0 else math.nan
    if not stats["set_points"]:
        s.notes.append(
            "the joint solution set is empty: no setting in the box is consistent with every target at once "
            "(the responses' sets do not cross; check the targets, or widen the box)"
        )
    return own, frame, stats


def _outputs(s: _Setup, runs: _Batches, found: _Found, plots: bool) -> CalibrateOutput:
    """Write W/calibrate/ (summary.csv last: it is there only when the rest is) and build what
    :func:`calibrate` returns."""
    a = _answer(s, runs, found)
    summary = _summary_frame(s, runs, a)
    runs_frame, reused_frame = _runs_frame(s.case, runs.own, s.symbols), _reused_frame(s.case, s.reused)
    trace = pd.DataFrame(found.trace_rows)
    files = _write_outputs(
        s.out_dir,
        runs=runs_frame,
        reused=reused_frame,
        trace=trace,
        solutions=a.solutions,
        set_frame=a.set_frame,
        response_sets=a.response_sets,
        joint_frame=a.joint_frame if s.joint else None,
    )
    if plots and a.sur is not None:
        from ..plots import calibrate_surface_plot

        files["surface"] = calibrate_surface_plot(
            a.sur,
            s.symbols,
            s.fs,
            s.box,
            s.target,
            s.delta,
            a.state["x"],
            s.reused,
            runs.own,
            a.status,
            s.out_dir / "surface.png",
            df=a.state["df"],
            response=s.primary.name,
            unit=s.primary.unit,
        )
        if s.joint and a.joint is not None and len(s.symbols) == 2:
            from ..plots import calibrate_sets_plot

            files["sets"] = calibrate_sets_plot(
                [(t, sur, df) for t, sur, df in a.joint.fitted()],
                s.symbols,
                s.fs,
                s.box,
                a.state["x"],
                s.reused + runs.own,
                s.out_dir / "sets.png",
                seed=s.seed,
            )
    report = _report(s, a)
    atomic_write_json(files["report"], clean_json(report))
    atomic_write_csv(files["summary"], summary)  # last
    return _output(
        s,
        runs,
        a,
        files=files,
        runs_frame=runs_frame,
        reused_frame=reused_frame,
        trace=trace,
        summary=summary,
        targets=report.get("targets", []),
    )


def _closest_run(data: list[_Obs], own: list[_Obs], target: float, out_dir: Path, notes: list[str]) -> dict:
    """The state without a surrogate (fewer than 2 points with a valid run): the run closest to the target."""
    if not data:
        raise InputError(
            f"every run failed ({len(own)} run(s)); allowed: fix the failing runs (see "
            f"W/jobs/*/result.json and W/calibrate/stage.log)",
            file=str(out_dir),
        )
    o = min(data, key=lambda o: abs(cast(float, o.y) - target))  # data: valid runs, y set
    state = {
        "x": o.x,
        "mu": math.nan,
        "sd": math.nan,
        "probability": 0.0,
        "df": 1.0,
        "n": sum(1 for d in data if d.key == o.key),
    }
    notes.append("no surrogate (fewer than 2 points with a valid run): the best point is the run closest to the target")
    return state


def _closing_notes(
    status: str,
    reason: str,
    state: dict,
    sur: Surrogate | None,
    level,
    nsd: float,
    ndf: int,
    budget: int,
    delta: float,
    box: Box,
    notes: list[str],
) -> str:
    """The final reason; notes on the noise, the budget it would take and a best point on the box's edge."""
    noise_sd = sur.noise_sd if sur is not None else math.nan
    inconsistent = _noise_consistency(level, nsd, ndf)
    if inconsistent:
        notes.append(inconsistent)
    if status != "converged" and not reason:
        reason = f"budget of {budget} runs spent"
    if status != "converged" and math.isfinite(noise_sd) and noise_sd > 0:
        need = int(math.ceil((1.96 * noise_sd / delta) ** 2))
        if need > budget:
            notes.append(
                f"with a seed scatter of {noise_sd:.2g} deg, P >= {CONFIDENCE:g} within +-{delta:.3g} "
                f"deg needs about {need} runs at or near one point (sd / sqrt(n) <= tolerance / 1.96): "
                f"more than the budget; a larger case (more beans) has less scatter"
            )
    if status != "converged" and state["probability"] < 0.5:
        u = box.unit(state["x"])
        if np.any(u <= 1e-9) or np.any(u >= 1 - 1e-9):
            notes.append(
                "the best point is on the edge of the factor box: the target may lie outside it "
                "(widen the factors' low/high in the case)"
            )
    return reason


def _solution_outputs(
    sur: Surrogate | None,
    symbols,
    fs,
    box: Box,
    target: float,
    delta: float,
    state: dict,
    seed: int,
    notes: list[str],
    primary: _Target,
) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    """(solutions.csv, solution_set.csv, the solution set's summary) of the primary target; empty frames
    without a surrogate."""
    name = primary.name
    solutions = (
        _solutions(sur, symbols, fs, box, target, delta, state["x"], state["df"], name)
        if sur is not None
        else _solutions_frame_empty(symbols, name)
    )
    if sur is not None:
        set_frame, set_stats = solution_set(
            sur.predict, symbols, fs, box, target, delta, state["df"], seed=seed, response=name
        )
    else:
        set_frame, set_stats = (
            pd.DataFrame(
                columns=[
                    *symbols,
                    *[coded_column(s) for s in symbols],
                    f"predicted_{name}",
                    "posterior_sd",
                    "probability",
                    "relative_error",
                    "in_band",
                ]
            ),
            {},
        )
    if set_stats and set_stats["set_points"] == 0:
        notes.append(
            f"the solution set is empty: the posterior mean spans {set_stats['mean_min']:.4g}.."
            f"{set_stats['mean_max']:.4g} {primary.unit} in the box and excludes {target:.4g} +- {delta:.3g} "
            f"{primary.unit} "
            f"everywhere (widen the factors' low/high, or check the target)"
        )
    return solutions, set_frame, set_stats


def _at_best_stats(at_best: list[float]) -> tuple[float, float]:
    """(mean, sd) of the runs at the best point; NaN where there are too few."""
    sim_mean = float(np.mean(at_best)) if at_best else math.nan
    sim_sd = float(np.std(at_best, ddof=1)) if len(at_best) > 1 else math.nan
    return sim_mean, sim_sd


def _summary_frame(s: _Setup, runs: _Batches, a: _Answer) -> pd.DataFrame:
    """summary.csv: one row."""
    best, at_best, state, set_stats = a.best, a.at_best, a.state, a.set_stats
    symbols = list(best)
    sim_mean, sim_sd = _at_best_stats(at_best)
    name = s.primary.name
    return pd.DataFrame(
        [
            {
                "status": a.status,
                "reason": a.reason,
                **best,
                **{coded_column(sym): float((v - f.centre) / f.half_range) for (sym, v), f in zip(best.items(), s.fs)},
                f"predicted_{name}": state["mu"],
                "predicted_sd": state["sd"],
                "probability": state["probability"],
                f"simulated_{name}": sim_mean,
                "simulated_sd": sim_sd,
                "n_at_best": len(at_best),
                "relative_error": relative_error(sim_mean, s.target) if at_best else math.nan,
                "relative_error_predicted": relative_error(state["mu"], s.target),
                f"measured_{name}": s.target,
                "measurand": s.case.lab.measurand,
                "tolerance": float(s.tolerance),
                "confidence": CONFIDENCE,
                "runs_used": len(runs.own),
                "runs_new": runs.new_count,
                "runs_failed": len(a.failed),
                "runs_reused": len(s.reused),
                "budget": int(s.budget),
                "noise_sd": a.sur.noise_sd if a.sur is not None else math.nan,
                "noise_sd_repeats": a.nsd,
                "noise_df": a.ndf,
                "noise_source": s.level.source if s.level is not None else "fitted",
                "noise_sd_measured": s.level.sd if s.level is not None else math.nan,
                "noise_sd_ci_low": s.level.ci[0] if s.level is not None else math.nan,
                "noise_sd_ci_high": s.level.ci[1] if s.level is not None else math.nan,
                "noise_n": s.level.n if s.level is not None else 0,
                "target_source": s.target_source,
                **{
                    key: set_stats.get(key, math.nan)
                    for key in (
                        "set_points",
                        "set_fraction",
                        *[f"{sym}_set_{e}" for sym in symbols for e in ("min", "max")],
                        "band_points",
                        "band_fraction",
                        *[f"{sym}_band_{e}" for sym in symbols for e in ("min", "max")],
                        "mean_min",
                        "mean_max",
                    )
                },
                "factors": ",".join(symbols),
                "scale": ",".join(f"{sym}:{'log' if g else 'linear'}" for sym, g in zip(symbols, s.box.log)),
                "batch": s.batch,
                "initial_points": s.n_design,
                "seed": int(s.seed),
                "iterations": a.iteration,
                "kernel": str(a.sur.kernel) if a.sur is not None else "not fitted",
                **(_joint_columns(s, a) if s.joint else {}),
            }
        ]
    )


def _joint_columns(s: _Setup, a: _Answer) -> dict[str, Any]:
    """summary.csv's columns of a calibration against several targets: each other target's value, prediction,
    runs and own set at the best point, and the joint set (its fraction of the box, area and ranges)."""
    out: dict[str, Any] = {"targets": ",".join(s.names), "probability_primary": math.nan}
    parts = a.state.get("parts") or {}
    out["probability_primary"] = (parts.get(s.primary.name) or {}).get("probability", math.nan)
    for t in s.targets[1:]:
        part = parts.get(t.name) or {}
        runs = a.at_best_by.get(t.name, [])
        mean, sd = _at_best_stats(runs)
        st = a.response_sets.get(t.name, (None, {}))[1]
        out.update(
            {
                f"measured_{t.name}": t.value,
                f"target_source_{t.name}": t.source,
                f"predicted_{t.name}": part.get("mu", math.nan),
                f"predicted_sd_{t.name}": part.get("sd", math.nan),
                f"probability_{t.name}": part.get("probability", math.nan),
                f"simulated_{t.name}": mean,
                f"simulated_sd_{t.name}": sd,
                f"n_at_best_{t.name}": len(runs),
                f"relative_error_{t.name}": relative_error(mean, t.value) if runs else math.nan,
                f"noise_sd_measured_{t.name}": t.level.sd if t.level is not None else math.nan,
                f"set_points_{t.name}": st.get("set_points", math.nan),
                f"set_fraction_{t.name}": st.get("set_fraction", math.nan),
                f"set_area_{t.name}": st.get("set_area", math.nan),
            }
        )
    js = a.joint_stats
    out["set_area"] = a.set_stats.get("set_area", math.nan)
    for key in ("set_points", "set_fraction", "set_area", "area_against_primary"):
        out[f"joint_{key}"] = js.get(key, math.nan)
    for sym in s.symbols:
        for e in ("min", "max"):
            out[f"{sym}_joint_{e}"] = js.get(f"{sym}_set_{e}", math.nan)
    return out


def _write_outputs(
    out_dir: Path,
    *,
    runs: pd.DataFrame,
    reused: pd.DataFrame,
    trace: pd.DataFrame,
    solutions: pd.DataFrame,
    set_frame: pd.DataFrame,
    response_sets: Mapping[str, tuple[pd.DataFrame, dict]] | None = None,
    joint_frame: pd.DataFrame | None = None,
) -> dict[str, Path]:
    """Write the tables (the figure, calibrate.json and, last, summary.csv follow); the files by name."""
    files = {
        "runs": out_dir / "runs.csv",
        "reused": out_dir / "reused.csv",
        "trace": out_dir / "trace.csv",
        "solutions": out_dir / "solutions.csv",
        "solution_set": out_dir / "solution_set.csv",
        "report": out_dir / "calibrate.json",
        "summary": out_dir / "summary.csv",
    }
    atomic_write_csv(files["runs"], runs)
    atomic_write_csv(files["reused"], reused)
    atomic_write_csv(files["trace"], trace)
    atomic_write_csv(files["solutions"], solutions)
    atomic_write_csv(files["solution_set"], set_frame)
    for name, (frame, _stats) in (response_sets or {}).items():
        files[f"solution_set_{name}"] = out_dir / f"solution_set-{name}.csv"
        atomic_write_csv(files[f"solution_set_{name}"], frame)
    if joint_frame is not None and response_sets:
        files["joint_set"] = out_dir / "joint_set.csv"
        atomic_write_csv(files["joint_set"], joint_frame)
    return files


def _report(s: _Setup, a: _Answer) -> dict:
    """calibrate.json: settings, kernel, noise, the solution set's summary, the rules, notes."""
    return {
        "stage": STAGE,
        "case": s.case.name,
        "status": a.status,
        "reason": a.reason,
        "factors": s.symbols,
        "box": {sym: [float(lo), float(hi)] for sym, lo, hi in zip(s.symbols, s.box.lo, s.box.hi)},
        "held": s.held,
        "scale": {sym: "log" if g else "linear" for sym, g in zip(s.symbols, s.box.log)},
        "response": s.primary.name,
        "unit": s.primary.unit,
        f"measured_{s.primary.name}": s.target,
        "measurand": s.case.lab.measurand,
        "tolerance": s.tolerance,
        "confidence": CONFIDENCE,
        "budget": s.budget,
        "batch": s.batch,
        "jobs": s.jobs,
        "initial": s.n_design,
        "seed": s.seed,
        "kernel": str(a.sur.kernel) if a.sur is not None else "not fitted",
        "length_scales_unit_box": a.sur.length_scales.tolist() if a.sur is not None else None,
        "noise_sd": a.sur.noise_sd if a.sur is not None else math.nan,
        "noise_sd_repeats": a.nsd,
        "noise_df": a.ndf,
        "best": a.best,
        "repeat_margin": REPEAT_MARGIN,
        "target": s.target,
        "target_source": s.target_source,
        "noise": {
            "source": s.level.source if s.level is not None else "fitted",
            "sd": s.level.sd if s.level is not None else None,
            "sd_ci": list(s.level.ci) if s.level is not None else None,
            "n": s.level.n if s.level is not None else 0,
            "white_kernel": "fixed at (sd / scale)^2" if s.level is not None else "fitted (1e-6..1)",
        },
        "solution_set": {
            "definition": "grid points x with |mu(x) - T| <= tol*T + q * s(x) (mu, s: posterior mean "
            "and sd of the seed-free RPA; q: 97.5 % quantile, normal or Student's t with "
            "the noise's df): a pointwise 95 % confidence set for {x : |f(x) - T| <= "
            "tol*T}; in_band: |mu - T| <= tol*T",
            **a.set_stats,
        },
        "rules": {
            "incumbent": "simulated point with the largest P(|f - T| < tol*T)",
            "search": "expected improvement of |f - T| while the incumbent's mean is off the band",
            "refine": "largest P; a simulated point (repeat) within the margin of the best new point",
            "confirm": f"P >= {CONFIDENCE}: runs at the incumbent; agree = mean within the 95 % predictive "
            f"interval and P still >= {CONFIDENCE}",
            "batch": "kriging believer",
        },
        "external_results": str(s.results) if s.results is not None else None,
        **(_joint_report(s, a) if s.joint else {}),
        "notes": s.notes,
    }


def _joint_report(s: _Setup, a: _Answer) -> dict:
    """calibrate.json's part for several targets: each target with its noise, prediction and set, the joint set."""
    parts = a.state.get("parts") or {}
    targets = []
    for t in s.targets:
        st = a.set_stats if t is s.primary else a.response_sets.get(t.name, (None, {}))[1]
        targets.append(
            {
                "response": t.name,
                "unit": t.unit,
                "value": t.value,
                "source": t.source,
                "delta": t.delta,
                "noise": {
                    "source": t.level.source if t.level is not None else "fitted",
                    "sd": t.level.sd if t.level is not None else None,
                    "n": t.level.n if t.level is not None else 0,
                },
                "at_best": parts.get(t.name, {}),
                "simulated": dict(
                    zip(("mean", "sd"), _at_best_stats(a.at_best if t is s.primary else a.at_best_by.get(t.name, [])))
                )
                | {"n": len(a.at_best if t is s.primary else a.at_best_by.get(t.name, []))},
                "solution_set": dict(st),
            }
        )
    return {
        "targets": targets,
        "joint_set": {
            "definition": "grid points in every target's 95 % solution set (each |mu_r - T_r| <= tol*T_r + "
            "q_r * s_r); P at a point is the product of the targets' P (independent GPs)",
            **a.joint_stats,
        },
    }


def _output(
    s: _Setup,
    runs: _Batches,
    a: _Answer,
    *,
    files: dict[str, Path],
    runs_frame: pd.DataFrame,
    reused_frame: pd.DataFrame,
    trace: pd.DataFrame,
    summary: pd.DataFrame,
    targets: list[dict],
) -> CalibrateOutput:
    """What :func:`calibrate` returns (``targets``: calibrate.json's, several targets only)."""
    symbols, box, target, at_best = s.symbols, s.box, s.target, a.at_best
    sim_mean, sim_sd = _at_best_stats(at_best)
    box_frame = pd.DataFrame(
        {
            "symbol": symbols,
            "name": [f.name for f in s.fs],
            "low": box.lo,
            "high": box.hi,
            "scale": ["log" if g else "linear" for g in box.log],
        }
    )
    return CalibrateOutput(
        case_name=s.case.name,
        workdir=s.w,
        symbols=symbols,
        box=box_frame,
        held=s.held,
        target=target,
        tolerance=float(s.tolerance),
        budget=int(s.budget),
        status=a.status,
        reason=a.reason,
        best=a.best,
        predicted=float(a.state["mu"]),
        predicted_sd=float(a.state["sd"]),
        probability=float(a.state["probability"]),
        simulated=sim_mean,
        simulated_sd=sim_sd,
        n_at_best=len(at_best),
        relative_error=relative_error(sim_mean, target) if at_best else math.nan,
        relative_error_predicted=relative_error(a.state["mu"], target),
        runs_used=len(runs.own),
        runs_new=runs.new_count,
        runs_reused=len(s.reused),
        noise_sd=a.sur.noise_sd if a.sur is not None else math.nan,
        noise_sd_repeats=a.nsd,
        noise_df=a.ndf,
        runs=runs_frame,
        reused=reused_frame,
        trace=trace,
        solutions=a.solutions,
        summary=summary,
        failed=a.failed,
        files=files,
        notes=s.notes,
        solution_set=a.set_frame,
        solution_set_stats=a.set_stats,
        target_source=s.target_source,
        noise_source=s.level.source if s.level is not None else "fitted",
        noise=s.level,
        measurand=s.case.lab.measurand,
        response=s.primary.name,
        unit=s.primary.unit,
        targets=targets,
        joint_set_stats=a.joint_stats,
    )


# --------------------------------------------------------------------------- decisions


class _Joint:
    """The GP of every target's response (the primary's first), fitted on the same runs. P at a point is the
    product of the per-response P: the GPs are independent, and so is each run's seed scatter across its
    responses as far as the stage models it (docs/calibrate.md, "Several targets"). With one target every
    quantity is the single GP's, unchanged."""

    def __init__(self, targets: Sequence[_Target], surs: Sequence[Surrogate | None], dfs: Sequence[float | None]):
        self.targets, self.surs, self.dfs = tuple(targets), tuple(surs), tuple(dfs)

    @property
    def sur(self) -> Surrogate:
        return cast(Surrogate, self.surs[0])  # the primary's: always fitted

    def fitted(self) -> list[tuple[_Target, Surrogate, float | None]]:
        return [(t, sur, df) for t, sur, df in zip(self.targets, self.surs, self.dfs) if sur is not None]

    def log_p(self, U) -> np.ndarray:
        total: np.ndarray | None = None
        for t, sur, df in self.fitted():
            mu, sd = sur.predict(U)
            lp = log_prob_within(mu, sd, t.value, t.delta, df)
            total = lp if total is None else total + lp
        return cast(np.ndarray, total)

    def parts(self, u) -> dict[str, dict[str, float]]:
        """At one unit-box point: each fitted response's posterior mean, sd and P."""
        out = {}
        for t, sur, df in self.fitted():
            mu, sd = sur.predict(np.asarray(u, dtype=float)[None, :])
            lp = float(log_prob_within(mu, sd, t.value, t.delta, df)[0])
            out[t.name] = {
                "mu": float(mu[0]),
                "sd": float(sd[0]),
                "probability": math.exp(lp) if math.isfinite(lp) else 0.0,
            }
        return out

    def fantasize(self, u) -> _Joint:
        """Kriging believer: each GP told its own posterior mean at the unit-box point ``u``."""
        U = np.asarray(u, dtype=float)[None, :]
        return _Joint(
            self.targets,
            [sur.fantasize(U, sur.predict(U)[0]) if sur is not None else None for sur in self.surs],
            self.dfs,
        )

    def joint_ei(self, U, eps: float, z: np.ndarray) -> np.ndarray:
        """Expected improvement of the worst standardised error max_r |f_r - T_r| / delta_r over ``eps`` (the
        incumbent's), by Monte Carlo over the fixed standard-normal draws ``z`` (draws x responses): the
        target EI of one response, for several at once (no closed form for a maximum)."""
        worst = None
        for j, (t, sur, _df) in enumerate(self.fitted()):
            mu, sd = sur.predict(U)
            e = np.abs(np.asarray(mu)[:, None] + np.asarray(sd)[:, None] * z[None, :, j] - t.value) / t.delta
            worst = e if worst is None else np.maximum(worst, e)
        return np.maximum(eps - cast(np.ndarray, worst), 0.0).mean(axis=1)


def _fit(s: _Setup, data: list[_Obs]) -> _Joint:
    """One GP per target on the valid runs that read its response (a response read at fewer than 2 points
    is left out until it is), each at its noise level; the df of Student's t of each."""
    surs: list[Surrogate | None] = []
    dfs: list[float | None] = []
    for i, t in enumerate(s.targets):
        sub = data if i == 0 else [o for o in data if t.name in o.ys]
        if len({o.key for o in sub}) < 2:
            surs.append(None)
            dfs.append(None)
            continue
        X = np.array([o.x for o in sub])
        yv = np.array([o.y if i == 0 else o.ys[t.name] for o in sub])
        sd = t.level.sd if t.level is not None else None
        surs.append(Surrogate(s.box.unit(X), yv, seed=s.seed, noise_sd=sd))
        dfs.append(_t_df(sub, None if i == 0 else t.name) if isinstance(t.noise_df, str) else t.noise_df)
    return _Joint(s.targets, surs, dfs)


def _assess(
    joint: _Joint,
    data: list[_Obs],
    box: Box,
    failures: Mapping[tuple, int],
    force_key: tuple | None = None,
) -> dict:
    """The incumbent: the simulated point with the largest P (ties: smaller |mu - T| of the primary, earlier).

    P uses Student's t with each target's df: those of the exact repeats (>= 1) when its noise is fitted,
    n - 1 of a noise measurement, or the normal for a level taken as known (see :func:`_fit`)."""
    target = joint.targets[0].value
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
    mu, sd = joint.sur.predict(box.unit(P))
    lp = joint.log_p(box.unit(P))
    order = sorted(range(len(P)), key=lambda i: (-lp[i], abs(mu[i] - target), i))
    i = order[0]
    if force_key is not None:
        i = next((j for j in range(len(P)) if _key(P[j]) == force_key), i)
    return {
        "x": P[i],
        "mu": float(mu[i]),
        "sd": float(sd[i]),
        "log_p": float(lp[i]),
        "probability": float(math.exp(lp[i])) if np.isfinite(lp[i]) else 0.0,
        "n": sum(1 for o in data if o.key == _key(P[i])),
        "df": joint.dfs[0],
        "parts": joint.parts(box.unit(P[i])) if len(joint.targets) > 1 else {},
        "observed": P,
        "observed_mu": mu,
        "observed_lp": lp,
    }


def _out_of_reach(joint: _Joint, data: list[_Obs], symbols, fs, box: Box, seed: int) -> str | None:
    """The reason to stop when some target's response cannot meet its tolerance in the box
    (:func:`_out_of_reach_one`), else None."""
    for i, (t, sur, df) in enumerate(joint.fitted()):
        pairs = [(o.x, o.y if i == 0 else o.ys.get(t.name)) for o in data]
        pts = [(x, float(y)) for x, y in pairs if y is not None]
        reason = _out_of_reach_one(sur, df, pts, symbols, fs, box, t, seed)
        if reason:
            return reason if len(joint.targets) == 1 else f"{t.name}: {reason}"
    return None


def _out_of_reach_one(
    sur: Surrogate, df: float | None, pts: list[tuple[np.ndarray, float]], symbols, fs, box: Box, t: _Target, seed: int
) -> str | None:
    """The reason to stop when the box cannot meet the tolerance, else None.

    Out of reach means: the 95 % solution set is empty (the posterior excludes T +- delta at every
    grid point, :func:`rkbcal.stats.gp.solution_set`) *and* at least ``REACH_RUNS`` runs lie near the grid point
    where the posterior mean comes closest to T *and* their own 95 % t-interval (their mean and
    sd, no model) lies outside T +- delta. The verdict then rests on runs where the answer would
    be, not only on the GP, whose mean at an edge leans towards its neighbours.  (Not the
    incumbent: when every P is ~0 the largest P can sit at a lone run whose sd is wide.)  Without
    the rule a target beyond the box spends the whole budget at its edge."""
    target, delta, unit = t.value, t.delta, t.unit
    _, stats = solution_set(sur.predict, symbols, fs, box, target, delta, df, seed=seed, response=t.name)
    if stats["set_points"]:
        return None
    U = set_grid(len(symbols), seed)
    mu, _sd = sur.predict(U)
    U0 = U[int(np.argmin(np.abs(np.asarray(mu) - target)))]
    near = [y for x, y in pts if np.linalg.norm(box.unit(x) - U0) <= REACH_RADIUS]
    if len(near) < REACH_RUNS:
        return None
    ys = np.asarray(near, dtype=float)
    from scipy.stats import t as student

    half = float(student.ppf(0.975, len(ys) - 1)) * float(ys.std(ddof=1)) / math.sqrt(len(ys))
    lo, hi = ys.mean() - half, ys.mean() + half
    if hi >= target - delta and lo <= target + delta:  # the runs themselves do not exclude the band
        return None
    where = ", ".join(f"{s}={v:.5g}" for s, v in zip(symbols, box.natural(U0)))
    return (
        f"out of reach: the 95 % solution set is empty (the posterior mean spans {stats['mean_min']:.4g}.."
        f"{stats['mean_max']:.4g} {unit} in the box, target {target:.4g} +- {delta:.3g}); the {len(ys)} runs "
        f"near its closest approach ({where}) read {ys.mean():.4g} {unit} (95 % CI {ys.mean() - half:.4g}.."
        f"{ys.mean() + half:.4g})"
    )


def _agreement(conf: dict, own: list[_Obs], box: Box, joint: _Joint) -> tuple[bool, str]:
    """Whether the confirmation runs agree: for each target their mean within its 95 % posterior predictive
    interval made before they ran, and P (joint) still >= CONFIDENCE with them."""
    runs = own[conf["start"] : conf["start"] + conf["n"]]
    if not [o for o in runs if o.y is not None]:
        return False, "every confirmation run failed"
    from scipy.stats import t as student

    said = []
    for i, part in enumerate(conf["parts"]):
        ys = [o.y if i == 0 else o.ys.get(part["name"]) for o in runs]
        ys = [y for y in ys if y is not None]
        if not ys:
            return False, f"no confirmation run read {part['name']}"
        m = len(ys)
        ybar = float(np.mean(ys))
        df = part["df"]
        quant = float(student.ppf(AGREE_LEVEL, df)) if df is not None else float(norm_ppf(AGREE_LEVEL))
        half = quant * math.sqrt(part["sd"] ** 2 + part["noise"] ** 2 / m)
        shown = f"{ybar:.4g}" if m == 1 else f"mean of {m} {ybar:.4g}"
        unit = part["unit"] if len(conf["parts"]) == 1 else f"{part['unit']} ({part['name']})"
        if abs(ybar - part["mu"]) > half:
            return False, (f"confirmation {shown} {unit} outside the predicted {part['mu']:.4g} +- {half:.3g} {unit}")
        said.append((shown, unit, part["mu"], half))
    lp = float(joint.log_p(box.unit(conf["x"])[None, :])[0])
    p_new = math.exp(lp) if math.isfinite(lp) else 0.0
    if p_new < CONFIDENCE:
        shown, unit, mu, half = said[0]
        return False, (
            f"confirmation {shown} {unit} agreed with {mu:.4g} +- {half:.3g} {unit}, but P fell to {p_new:.3f} with it"
        )
    checks = "; ".join(
        f"{shown} {unit} within its predictive {mu:.4g} +- {half:.3g} {unit}" for shown, unit, mu, half in said
    )
    return True, (
        f"surrogate P = {p_new:.3f} >= {CONFIDENCE:g}; check run(s) {checks} (not an equivalence test: "
        f"validate with fresh seeds)"
    )


def _propose(
    joint: _Joint,
    state: dict,
    data: list[_Obs],
    n: int,
    cands: np.ndarray,
    rng,
    box: Box,
    failures: Mapping[tuple, int],
    seed: int = 0,
) -> tuple[list[np.ndarray], list[str]]:
    """``n`` points by the search / refine rule, kriging believer between them.

    Refine when the incumbent's posterior mean of every target is inside its band; search otherwise: the
    target EI of the one response, or for several the EI of their worst standardised error (:meth:`_Joint.joint_ei`,
    Monte Carlo over draws seeded by ``seed``)."""
    t0 = joint.targets[0]
    target, delta = t0.value, t0.delta
    several = len(joint.fitted()) > 1
    parts = state.get("parts") or {}
    if several:
        refine = all(abs(parts[t.name]["mu"] - t.value) <= t.delta for t, _, _ in joint.fitted())
        eps = max(abs(parts[t.name]["mu"] - t.value) / t.delta for t, _, _ in joint.fitted())
        z = np.random.default_rng([int(seed), 11]).standard_normal((JOINT_EI_DRAWS, len(joint.fitted())))
    else:
        refine = abs(state["mu"] - target) <= delta
        eps = abs(state["mu"] - target)
    observed = box.unit(state["observed"])
    bad = np.array([box.unit(o.x) for o in data if failures.get(o.key, 0) >= 2]).reshape(-1, cands.shape[1])
    xs, kinds = [], []
    cur = joint
    for _ in range(n):
        if refine:

            def acq(U, s=cur):
                return s.log_p(U)

            u_new, v_new = maximise(acq, cands, np.empty((0, cands.shape[1])), rng, exclude=bad)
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
            if several:

                def acq(U, s=cur):
                    return s.joint_ei(U, eps, z)

            else:

                def acq(U, s=cur):
                    m, sd = s.sur.predict(U)
                    return target_ei(m, sd, target, eps)

            u, v = maximise(acq, cands, np.empty((0, cands.shape[1])), rng, exclude=bad)
            if not v > 1e-12:  # EI flat: the most uncertain point (of the primary)

                def unc(U, s=cur):
                    return s.sur.predict(U)[1]

                u, _ = maximise(unc, cands, np.empty((0, cands.shape[1])), rng, exclude=bad)
            kind = "search"
            x = box.proposal(u)
        xs.append(x)
        kinds.append(kind)
        if len(xs) < n:
            cur = cur.fantasize(box.unit(x))
    return xs, kinds


def _trace_row(iteration: int, own: list[_Obs], state: dict, joint: _Joint, s: _Setup) -> dict:
    """One row of trace.csv: the primary's prediction at the incumbent, then (several targets) the others'."""
    target = s.target
    others = {}
    for t in s.targets[1:]:
        part = (state.get("parts") or {}).get(t.name) or {}
        others[f"predicted_{t.name}"] = part.get("mu", math.nan)
        others[f"predicted_sd_{t.name}"] = part.get("sd", math.nan)
        others[f"probability_{t.name}"] = part.get("probability", math.nan)
    return {
        "iteration": iteration,
        "runs_used": len(own),
        "runs_valid": sum(o.y is not None for o in own),
        **{sym: float(v) for sym, v in zip(s.symbols, state["x"])},
        f"predicted_{s.primary.name}": state["mu"],
        "predicted_sd": state["sd"],
        "relative_error_predicted": abs(state["mu"] - target) / target,
        "probability": state["probability"],
        "n_at_best": state["n"],
        "noise_sd": joint.sur.noise_sd,
        **others,
        "action": "",
        "proposed": "",
        "confirmation": "",
    }


def _pure_error(data: list[_Obs], name: str | None = None) -> tuple[float, int]:
    """(pooled sd, df) of the exact repeats of the primary response (``name``: of that response)."""
    groups: dict[tuple, list[float]] = {}
    for o in data:
        if name is None:
            groups.setdefault(o.key, []).append(cast(float, o.y))  # data: valid runs, y set
        elif name in o.ys:
            groups.setdefault(o.key, []).append(o.ys[name])
    ss, df = 0.0, 0
    for ys in groups.values():
        if len(ys) > 1:
            a = np.asarray(ys)
            ss += float(((a - a.mean()) ** 2).sum())
            df += len(ys) - 1
    return (math.sqrt(ss / df) if df else math.nan), df


def _t_df(data: list[_Obs], name: str | None = None) -> float:
    """Degrees of freedom of the seed scatter (exact repeats), at least 1: P uses Student's t with them."""
    return float(max(_pure_error(data, name)[1], 1))


def _runs_frame(case: Case, own: list[_Obs], symbols) -> pd.DataFrame:
    symbols = [f.symbol for f in case.factors]
    cols = ["iteration", "kind", "point", "repeat", "seed", *symbols, *run_columns(case)[3:]]
    return pd.DataFrame([o.row for o in own], columns=cols)


def _reused_frame(case: Case, reused: list[_Obs]) -> pd.DataFrame:
    cols = ["source", "point", "repeat", "seed", *[f.symbol for f in case.factors], "status", "repose_angle", "job_id"]
    rows = []
    for o in reused:
        r = {c: o.row.get(c) for c in cols}
        r["source"], r["repose_angle"], r["job_id"], r["seed"], r["status"] = o.source, o.y, o.job_id, o.seed, o.status
        for f in case.factors:
            v = r.get(f.symbol)
            if v is None or (isinstance(v, float) and math.isnan(v)):
                r[f.symbol] = f.default
        rows.append(r)
    return pd.DataFrame(rows, columns=cols)


# --------------------------------------------------------------------------- the solution set


def _solution_columns(symbols, name: str = "repose_angle") -> list[str]:
    return [
        "branch",
        "order",
        *symbols,
        *[coded_column(s) for s in symbols],
        f"predicted_{name}",
        "posterior_sd",
        "probability",
        "relative_error",
        "distance_to_best_coded",
    ]


def _solutions_frame_empty(symbols, name: str = "repose_angle") -> pd.DataFrame:
    return pd.DataFrame(columns=_solution_columns(symbols, name))


def _solutions(
    sur: Surrogate,
    symbols,
    fs,
    box: Box,
    target: float,
    delta: float,
    best_x: np.ndarray,
    df: float | None = None,
    name: str = "repose_angle",
) -> pd.DataFrame:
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
    cols = _solution_columns(symbols, name)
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
    frame[f"predicted_{name}"] = mu
    frame["posterior_sd"] = sd
    frame["probability"] = np.exp(log_prob_within(mu, sd, target, delta, df))
    frame["relative_error"] = np.abs(mu - target) / target
    frame["distance_to_best_coded"] = np.linalg.norm((X - best_x) / half, axis=1)
    return frame[cols]


def _noise_setting(case: Case, w: Path, noise_sd: Any, response: Any = None):
    """The noise level the GP uses: ``noise_sd`` (a number: --noise-sd; or a NoiseLevel), else the
    measured one of this case (W/noise/noise.json, else run.noise_sd), else None (fitted).
    ``response`` (an experiments.Response; None: the angle): whose sd it is, for the range check."""
    from .noise import NoiseLevel, noise_level

    if noise_sd is None:
        return noise_level(case, w)
    if isinstance(noise_sd, NoiseLevel):
        return noise_sd
    angle = response is None or response.name == "repose_angle"
    if (
        isinstance(noise_sd, bool)
        or not isinstance(noise_sd, (int, float))
        or not (math.isfinite(noise_sd) and 0 < noise_sd and (noise_sd < 90 or not angle))
    ):
        allowed = "a per-run sd in (0, 90) deg" if angle else f"a positive per-run sd in {response.unit}"
        raise InputError(f"value {noise_sd!r} is out of range; allowed: {allowed}", field="--noise-sd")
    return NoiseLevel(float(noise_sd), (math.nan, math.nan), 0, "--noise-sd", "deg" if angle else response.unit)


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
        return (
            f"the exact repeats scatter by {nsd:.3g} deg ({ndf} df) against the {level.sd:.3g} deg the GP was "
            f"given (p = {p:.3f}): the noise may differ across the box; measure it near the best point "
            f"(`rkbcal noise CASE --set ...`)"
        )
    return None
