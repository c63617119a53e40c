"""DEM runs to a confirmed 1 % match: the paper's chain, `rkbcal calibrate`, CMA-ES, GrainLearning, ACCES (emulator).

    python bench/bench_calibrate.py [--seeds 5] [--noise 0.62] [--jobs 1]
        [--methods chain,calibrate,calibrate_fitted,cmaes,grainlearning,acces]
    python bench/bench_calibrate.py --check          # the emulator against the paper's tables

GrainLearning and ACCES need ``pip install --no-deps grainlearning`` and the bench extra
(coexist); see docs/calibrate.md for why GrainLearning is not in the extra.

No LIGGGHTS: ``jobs.run_job`` is replaced (in this script only) by a fake engine
that writes real job directories with the emulator's angle, so the real stage
code runs unchanged (screen/ascent/ccd/optimize/validate and calibrate, with
their job hashing, reuse and CSVs).

The emulator (``emulator_rpa``), cases/rkb.toml, target 22.1 deg
-----------------------------------------------------------------
* **C-D trend over the whole Plackett-Burman box** (C 0.1-0.7, D 0.02-0.22):
  ``G = b0 + b1 lc + b2 ld + b3 lc ld`` in log-coded units
  (``lc = 2 ln(C/0.1)/ln 7 - 1``, ``ld = 2 ln(D/0.02)/ln 11 - 1``, so the box is
  [-1, 1]^2), least squares on all 34 published DEM results: Table 3 (corrected,
  with the other six factors' linear effects taken out), Table 5 and Table 6.
  A first-order model of Table 3 alone (the issue's suggestion) misses the
  strong C x D interaction and the saturation of Table 5 (residuals up to 5 deg
  on the ascent path); a quadratic in linear units fits as well as the log
  model but is not monotone in D.  The log model is monotone in C and D, and
  its rms residual is 1.45 deg (Table 3: 2.1, Table 5: 1.0, Table 6: 0.8).
* **Eq. 4 near the CCD region**: ``RPA_CD = G + w(r) [Eq4 - G](p(x))`` with r
  the distance from the CCD centre (0.13, 0.03) in CCD-coded units, p(x) the
  projection onto the disc r <= 1.5 (the design's axial circle is r = 1.414)
  and ``w = 1`` for r <= 1.5, ``exp(-(r - 1.5)^2 / (2 * 3^2))`` beyond.  Inside
  the disc the emulator *is* Eq. 4 (the paper's fit); outside it the correction
  is the disc edge's (at most ~1.5 deg), fading slowly, so no extrapolated
  quadratic leaks into the box, and the result is monotone in C and D outside
  the disc (a faster fade, width 1, made a dip in D at C = 0.1).  (Eq. 4 itself
  falls slightly with D near D = 0.02 -- the paper's data do that, 22.12 at
  D = 0.016 -- which is the only non-monotonic part.)  The 1 % band around
  22.1 deg covers 0.2 % of the C-D box: a curve from (0.134, 0.02) to
  (0.1, 0.043).
* **The other six factors**: linear, the coefficients of the first-order fit
  to Table 3 (coded PB units, A +1.42, B -0.97, E -0.71, F -0.13, G -0.34,
  H +0.59), zero at the case defaults (their PB centres).
* **Seed scatter**: Gaussian, sd ``--noise``, drawn from the job id and the benchmark
  seed, so every job has its own draw and a rerun the same one.  Default 0.62 deg: the
  per-run sd measured on cases/rkb.toml (8 seeds, 95 % CI 0.41-1.27, docs/instrument.md).
  Issue 12 also asks for 1.2 deg (an earlier 80 x 130 mm tube).  The paper's Table 6
  centre runs have sd 0.29.

Protocol (per benchmark seed; the same emulator and noise model for all)
-----------------------------------------------------------------------
* **chain**: the real stage functions on a fresh W: ``screen`` (PB 12 + 1
  centre, 3 repeats), ``ascent`` (``--steps 8 --step 0.2`` from the PB centre
  toward the target, 3 repeats; it stops after 7 points at the physical limit
  C >= 0; step 0.25 gives a CCD region whose axial runs have C < 0, the default
  0.5 a 3-point path; the paper's C, D -- see the note printed if the screening
  flags more), ``ccd`` (5 centre runs, 3 repeats),
  ``optimize`` at the defaults of the `rkbcal optimize` command (read from it: 5 seeds,
  1000 iterations, population 30), ``validate`` (3 repeats).  Runs =
  distinct simulations.  Confirmed when validate's mean is within 1 %.
* **calibrate** (noise measured): on a fresh W, first the real ``noise`` stage
  (``rkbcal noise --repeats 8`` at the box centre on the log scale, C 0.2646, D 0.0663 --
  not at the case defaults, which are the paper's answer and would hand calibrate 8 runs
  on the target), then ``calibrate(factors="C,D", budget=--budget)``, seed = benchmark
  seed, which reads W/noise/noise.json.  Runs = every distinct job in W (the 8 noise
  runs included).  Confirmed when it says ``converged``.
* **calibrate_fitted**: the same without the noise stage (the GP fits its noise).
* **cmaes**: pycma on the same two factors in the unit box (bounded,
  x0 = box centre, sigma0 = 0.3, popsize default, seed = benchmark seed + 1),
  objective |RPA - 22.1| / 22.1 on single noisy runs.  A run with RE <= 1 % is
  confirmed by 2 more runs at that point (mean of 3, like validate); the search
  stops at the first confirmed point, else at ``--cma-budget`` runs.
* **grainlearning**: :func:`run_grainlearning` (its tutorial's settings); **acces**:
  :func:`run_acces` (coexist.Access.learn defaults).  Both end with one point, which is
  confirmed as validate does: 3 more runs, mean within 1 % (counted).
* For every method the emulator's noise-free RE at the final point is also
  reported ("true RE"): what the confirmation is trying to tell.
* Headline: only confirmed calibrations count.  "runs per confirmed" = all the runs a
  method spent over the seeds / the number it confirmed (an unconfirmed attempt is
  spent for nothing); the ratio to the chain is printed only when both confirmed some.
  For calibrate the share of the true 1 % band (noise-free, on its grid) that its
  reported 95 % solution set covers is printed too.
"""

from __future__ import annotations

import argparse
import hashlib
import math
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from rkbcal import testing
from rkbcal.case import load_case

CASE = ROOT / "cases" / "rkb.toml"
PAPER = ROOT / "tests" / "data" / "paper"
TARGET = 22.1
TOL = 0.01
CHAIN_STEP = 0.2  # coded ascent step (see the docstring)
NOISE_SEEDS = 8  # `rkbcal noise --repeats 8`, as docs/instrument.md measured cases/rkb.toml
NOISE_POINT = {"C": 0.26458, "D": 0.066332}  # the box centre on the log scale (not the paper's answer)
MEASURED_SD = (
    1.39  # per-run sd of cases/rkb.toml, 12 seeds, 95 % CI 0.99-2.37 (docs/noise.md); 0.62 with 8 seeds before
)
LABELS = {
    "chain": "chain (screen -> ascent -> ccd -> optimize -> validate)",
    "calibrate": "calibrate, noise measured (`rkbcal noise`, 8 runs, counted)",
    "calibrate_fitted": "calibrate, noise fitted (no `rkbcal noise`)",
    "cmaes": "CMA-ES (pycma)",
    "grainlearning": "GrainLearning (tutorial settings)",
    "acces": "ACCES (coexist defaults)",
}

# --------------------------------------------------------------------------- the emulator

# first-order fit to Table 3 (corrected), coded PB units: the six factors other than C, D
OTHER_EFFECTS = {"A": 1.4217, "B": -0.9717, "E": -0.7108, "F": -0.1325, "G": -0.3442, "H": 0.5942}
PB = {
    "A": (0.2, 0.4),
    "B": (13e6, 17e6),
    "C": (0.1, 0.7),
    "D": (0.02, 0.22),
    "E": (0.13, 0.37),
    "F": (0.22, 0.59),
    "G": (0.02, 0.16),
    "H": (0.19, 0.55),
}
NAMES = {
    "A": "poisson_bean",
    "B": "youngs_modulus_bean",
    "C": "static_friction_pp",
    "D": "rolling_friction_pp",
    "E": "restitution_pp",
    "F": "static_friction_pw",
    "G": "rolling_friction_pw",
    "H": "restitution_pw",
}
EQ4 = (21.88, 1.36, 0.5015, -0.1125, 0.1396, 0.5569)
CCD_CENTRE, CCD_HALF = (0.13, 0.03), (0.03, 0.01)
BLEND_R, BLEND_L = 1.5, 3.0
_G_COEF: np.ndarray | None = None


def _lc(C):
    return 2.0 * np.log(np.asarray(C, dtype=float) / 0.1) / math.log(7.0) - 1.0


def _ld(D):
    return 2.0 * np.log(np.asarray(D, dtype=float) / 0.02) / math.log(11.0) - 1.0


def _g_basis(C, D):
    lc, ld = np.broadcast_arrays(_lc(C), _ld(D))
    return np.stack([np.ones_like(lc), lc, ld, lc * ld], axis=-1)


def _fit_trend() -> np.ndarray:
    """The log-coded C-D trend, fitted to Tables 3 (less the other factors' effects), 5 and 6."""
    t3 = pd.read_csv(PAPER / "table3_corrected.csv")
    t5 = pd.read_csv(PAPER / "table5.csv")
    t6 = pd.read_csv(PAPER / "table6.csv")
    lo_b, hi_b = 13.0, 17.0  # Table 3 prints B in MPa
    y3 = t3["repose_angle"].to_numpy(dtype=float).copy()
    for s, b in OTHER_EFFECTS.items():
        lo, hi = (lo_b, hi_b) if s == "B" else PB[s]
        y3 -= b * (t3[s].to_numpy(dtype=float) - (lo + hi) / 2) / ((hi - lo) / 2)
    C = np.concatenate([t3["C"], t5["C"], t6["C"]]).astype(float)
    D = np.concatenate([t3["D"], t5["D"], t6["D"]]).astype(float)
    y = np.concatenate([y3, t5["repose_angle"], t6["repose_angle"]]).astype(float)
    coef, *_ = np.linalg.lstsq(_g_basis(C, D), y, rcond=None)
    return coef


def trend(C, D) -> np.ndarray:
    global _G_COEF
    if _G_COEF is None:
        _G_COEF = _fit_trend()
    return _g_basis(C, D) @ _G_COEF


def eq4(C, D) -> np.ndarray:
    c = (np.asarray(C, dtype=float) - CCD_CENTRE[0]) / CCD_HALF[0]
    d = (np.asarray(D, dtype=float) - CCD_CENTRE[1]) / CCD_HALF[1]
    b0, b1, b2, b12, b11, b22 = EQ4
    return b0 + b1 * c + b2 * d + b12 * c * d + b11 * c * c + b22 * d * d


def rpa_cd(C, D) -> np.ndarray:
    C, D = np.asarray(C, dtype=float), np.asarray(D, dtype=float)
    c = (C - CCD_CENTRE[0]) / CCD_HALF[0]
    d = (D - CCD_CENTRE[1]) / CCD_HALF[1]
    r = np.hypot(c, d)
    s = np.minimum(1.0, BLEND_R / np.maximum(r, 1e-12))
    Cp, Dp = CCD_CENTRE[0] + CCD_HALF[0] * c * s, CCD_CENTRE[1] + CCD_HALF[1] * d * s
    w = np.where(r <= BLEND_R, 1.0, np.exp(-0.5 * ((r - BLEND_R) / BLEND_L) ** 2))
    return trend(C, D) + w * (eq4(Cp, Dp) - trend(Cp, Dp))


def emulator_rpa(point: dict) -> float:
    """Noise-free repose angle (deg) at a full parameter set keyed by factor name (B in Pa)."""
    y = float(rpa_cd(point[NAMES["C"]], point[NAMES["D"]]))
    for s, b in OTHER_EFFECTS.items():
        lo, hi = PB[s]
        y += b * (float(point[NAMES[s]]) - (lo + hi) / 2) / ((hi - lo) / 2)
    return y


class EmulatorEngine(testing.SyntheticEngine):
    """Replaces jobs.run_job: real job ids and directories, the emulator's angle plus seed noise."""

    wall_time = 0.0

    def __init__(self, bench_seed: int, noise: float):
        super().__init__()
        self.bench_seed = int(bench_seed)
        self.noise = float(noise)

    def respond(self, case, spec, seed, job_dir):
        full = spec.params["point"]
        h = int(hashlib.sha256(f"{self.bench_seed}:{spec.job_id}".encode()).hexdigest()[:15], 16)
        eps = float(np.random.default_rng(h).normal(0.0, self.noise))
        return {"repose_angle": emulator_rpa(full) + eps, "emulator_true": emulator_rpa(full)}


def true_re(values: dict) -> float:
    """Noise-free RE at C, D (others at the rkb defaults)."""
    case = load_case(CASE)
    return abs(emulator_rpa(case.point(values)) - TARGET) / TARGET


# --------------------------------------------------------------------------- the three methods


def run_chain(bench_seed: int, noise: float, jobs_n: int, keep: Path | None = None) -> dict:
    from rkbcal.run.runner import Runner
    from rkbcal.stages.ascent import ascent
    from rkbcal.stages.ccd import ccd
    from rkbcal.stages.optimize import optimize
    from rkbcal.stages.screen import screen
    from rkbcal.stages.validate import validate

    with (
        testing.installed(EmulatorEngine(bench_seed, noise)),
        tempfile.TemporaryDirectory(prefix="bench-cal-chain-") as tmp,
    ):
        w = keep or Path(tmp)
        runner = Runner(w, jobs=jobs_n)
        s = screen(w, CASE, runner=runner)
        note = ""
        if s.significant != ["C", "D"]:
            note = f"screen flagged {','.join(s.significant) or 'nothing'}; ascent forced to C,D"
        a = ascent(w, runner=runner, factors="C,D", step=CHAIN_STEP, steps=8)
        try:
            ccd(w, runner=runner)
            o = optimize(w, plots=False, **optimize_cli_defaults())
        except Exception as exc:  # noqa: BLE001 -- e.g. no solution in the CCD region: the chain fails
            ids = _job_ids(w)
            return {
                "runs": len(ids),
                "confirmed": False,
                "true_re": math.nan,
                "note": f"{note}; {exc}".strip("; "),
                "final": None,
            }
        v = validate(w, runner=runner, render=False)
        r = v.summary.iloc[0]
        ids = _job_ids(w)
        final = {s_: float(o.recommended[s_]) for s_ in o.recommended}
        return {
            "runs": len(ids),
            "confirmed": bool(r["relative_error"] <= TOL),
            "true_re": true_re(final),
            "sim_re": float(r["relative_error"]),
            "final": final,
            "note": note,
            "region": ", ".join(f"{x.symbol} {x.low:.4g}..{x.high:.4g}" for x in a.region.itertuples()),
        }


def optimize_cli_defaults() -> dict:
    """The defaults of `rkbcal optimize` (seeds, iterations, population, region, space), read from
    the click command itself so that the chain runs what a user gets."""
    from rkbcal.cli.optimize import optimize_cmd

    keep = ("seeds", "iterations", "population", "region", "space")
    return {p.name: p.default for p in optimize_cmd.params if p.name in keep}


def _job_ids(w: Path) -> set[str]:
    ids: set[str] = set()
    for p in w.glob("*/runs.csv"):
        ids |= set(pd.read_csv(p)["job_id"].astype(str))
    return ids


def run_calibrate(
    bench_seed: int, noise: float, jobs_n: int, budget: int, keep: Path | None = None, measure_noise: bool = True, **kw
) -> dict:
    """calibrate on a fresh W.  ``measure_noise``: first `rkbcal noise` (the real stage, NOISE_SEEDS
    seeds at NOISE_POINT), so the GP's noise is the measured sd; those runs count."""
    from rkbcal.run.runner import Runner
    from rkbcal.stages.calibrate import calibrate
    from rkbcal.stages.noise import noise

    with (
        testing.installed(EmulatorEngine(bench_seed, noise)),
        tempfile.TemporaryDirectory(prefix="bench-cal-gp-") as tmp,
    ):
        w = keep or Path(tmp)
        measured = math.nan
        if measure_noise:
            nz = noise(w, CASE, runner=Runner(w, jobs=jobs_n), seeds=NOISE_SEEDS, sets=NOISE_POINT, plot=False)
            measured = nz.level.sd
        out = calibrate(
            w,
            CASE,
            runner=Runner(w, jobs=jobs_n),
            factors="C,D",
            budget=budget,
            seed=bench_seed,
            plots=keep is not None,
            **kw,
        )
        st = out.solution_set_stats
        return {
            "runs": len(_job_ids(w)),
            "confirmed": out.converged,
            "true_re": true_re(out.best),
            "sim_re": out.relative_error,
            "final": out.best,
            "noise_sd": out.noise_sd,
            "note": "",
            "n_at_best": out.n_at_best,
            "measured_sd": measured,
            "set": (st.get("C_set_min"), st.get("C_set_max"), st.get("D_set_min"), st.get("D_set_max")),
            "set_covers_truth": _set_covers_truth(out),
        }


def _set_covers_truth(out) -> float:
    """Share of the true 1 % band (emulator, noise-free, on calibrate's grid) inside the reported set."""
    from rkbcal.stats.gp import Box, set_grid

    box = Box(out.box["low"].to_numpy(), out.box["high"].to_numpy())
    U = set_grid(2, 0)
    X = box.natural(U)
    truth = np.abs(rpa_cd(X[:, 0], X[:, 1]) - TARGET) <= TOL * TARGET
    if not truth.any() or out.solution_set is None:
        return math.nan
    keys = {(round(float(a), 9), round(float(b), 9)) for a, b in zip(out.solution_set["C"], out.solution_set["D"])}
    hit = [(round(float(a), 9), round(float(b), 9)) in keys for a, b in X[truth]]
    return float(np.mean(hit))


def run_cmaes(bench_seed: int, noise: float, budget: int) -> dict:
    import cma

    case = load_case(CASE)
    lo = np.array([PB["C"][0], PB["D"][0]])
    hi = np.array([PB["C"][1], PB["D"][1]])
    rng = np.random.default_rng([bench_seed, 99])
    runs = 0

    def sim(u) -> float:
        nonlocal runs
        runs += 1
        x = lo + np.clip(u, 0, 1) * (hi - lo)
        return emulator_rpa(case.point({"C": x[0], "D": x[1]})) + float(rng.normal(0.0, noise))

    es = cma.CMAEvolutionStrategy(
        [0.5, 0.5], 0.3, {"bounds": [[0, 0], [1, 1]], "seed": bench_seed + 1, "verbose": -9, "maxfevals": 10 * budget}
    )
    final, confirmed = None, False
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        while runs < budget and not confirmed:
            X = es.ask()
            fit = []
            for u in X:
                if runs >= budget:
                    fit.append(1.0)
                    continue
                y = sim(u)
                re = abs(y - TARGET) / TARGET
                fit.append(re)
                if re <= TOL and not confirmed and runs + 2 <= budget:
                    ys = [y, sim(u), sim(u)]
                    if abs(float(np.mean(ys)) - TARGET) / TARGET <= TOL:
                        confirmed = True
                        final = lo + np.clip(u, 0, 1) * (hi - lo)
            es.tell(X, fit)
    if final is None:
        final = lo + np.clip(es.result.xbest if es.result.xbest is not None else [0.5, 0.5], 0, 1) * (hi - lo)
    values = {"C": float(final[0]), "D": float(final[1])}
    return {"runs": runs, "confirmed": confirmed, "true_re": true_re(values), "final": values, "note": ""}


def _confirm_mean_of_3(sim, final) -> tuple[bool, int]:
    """validate's rule for tools that end with a point: 3 fresh runs, mean within 1 %."""
    ys = [sim(final) for _ in range(3)]
    return abs(float(np.mean(ys)) - TARGET) / TARGET <= TOL, 3


def run_grainlearning(bench_seed: int, noise: float) -> dict:
    """GrainLearning (iterative Bayesian filter, SMC + Gaussian-mixture resampling) at the settings
    of its tutorial (docs/source/tutorials.rst, "Linear regression with a Python model"):
    num_iter 10, num_samples 20, ess_target 0.3, max_num_components 1, the other options at their
    defaults (sigma_tol 1e-3, Halton initial sampling), random_state = benchmark seed.  The
    observation is the lab's six readings (cases/rkb.toml [lab] repose_angles, mean 22.1) as a
    series over the reading index -- one scalar fails in its error measure, which divides by the
    observation's range -- and each sample is one noisy run, compared with every reading.  Its answer,
    get_most_prob_params(), is confirmed as validate does (3 more runs, mean within 1 %)."""
    import contextlib
    import io

    from grainlearning import BayesianCalibration

    rng = np.random.default_rng([bench_seed, 77])
    runs = 0

    def sim(x) -> float:
        nonlocal runs
        runs += 1
        return float(rpa_cd(x[0], x[1])) + float(rng.normal(0.0, noise))

    readings = load_case(CASE).lab.repose_angles

    def callback(calib):
        calib.system.set_sim_data([np.full((1, len(readings)), sim(p)) for p in calib.system.param_data])

    calib = BayesianCalibration.from_dict(
        {
            "num_iter": 10,
            "callback": callback,
            "system": {
                "param_min": [PB["C"][0], PB["D"][0]],
                "param_max": [PB["C"][1], PB["D"][1]],
                "param_names": ["C", "D"],
                "num_samples": 20,
                "obs_data": [list(readings)],
                "ctrl_data": list(range(len(readings))),
            },
            "inference": {
                "Bayes_filter": {"ess_target": 0.3},
                "sampling": {"max_num_components": 1, "random_state": int(bench_seed)},
            },
            "save_fig": -1,
        }
    )
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")  # its error print divides by the range of one observation (0)
        calib.run()
    x = np.asarray(calib.get_most_prob_params(), dtype=float)
    final = {"C": float(x[0]), "D": float(x[1])}
    searched = runs
    confirmed, _ = _confirm_mean_of_3(sim, x)
    return {
        "runs": runs,
        "confirmed": confirmed,
        "true_re": true_re(final),
        "final": final,
        "note": f"{searched} search runs in {calib.curr_iter + 1} iterations",
    }


# The parameter block creates `parameters` with coexist.create_parameters in one statement, which
# ACCES replaces by loading the proposed values: the child process then does not import coexist
# (1.5 s of CPU per simulation, the bulk of its cost on an emulator).
ACCES_SCRIPT = """# ACCESS PARAMETERS START
parameters = __import__("coexist").create_parameters(
    variables=["C", "D"],
    minimums=[{c_lo!r}, {d_lo!r}],
    maximums=[{c_hi!r}, {d_hi!r}],
)
access_id = 0
# ACCESS PARAMETERS END
import sys
sys.path.insert(0, {bench!r})
from bench_calibrate import acces_error

error = acces_error(parameters.at["C", "value"], parameters.at["D", "value"], access_id, {seed!r}, {noise!r})
"""


def acces_error(C: float, D: float, access_id: int, bench_seed: int, noise: float) -> float:
    """One noisy emulator run for ACCES's subprocess: RE to the target (its error to minimise)."""
    eps = float(np.random.default_rng([bench_seed, 55, int(access_id)]).normal(0.0, noise))
    return abs(float(rpa_cd(C, D)) + eps - TARGET) / TARGET


def run_acces(bench_seed: int, noise: float) -> dict:
    """ACCES (coexist.Access, CMA-ES made for DEM) at its documented defaults: create_parameters
    with the box (start at its middle, sigma 40 % of the range), learn(num_solutions=8,
    target_sigma=0.1, random_seed=benchmark seed), the LocalScheduler (one Python process per
    simulation).  The error is the RE of one noisy run.  Its answer (AccessData.parameters
    "value") is confirmed as validate does (3 more runs, mean within 1 %)."""
    import contextlib
    import io
    import os

    import coexist

    with tempfile.TemporaryDirectory(prefix="bench-cal-acces-") as tmp:
        script = Path(tmp) / "emulator_run.py"
        script.write_text(
            ACCES_SCRIPT.format(
                c_lo=PB["C"][0],
                c_hi=PB["C"][1],
                d_lo=PB["D"][0],
                d_hi=PB["D"][1],
                bench=str(Path(__file__).resolve().parent),
                seed=int(bench_seed),
                noise=float(noise),
            )
        )
        cwd = os.getcwd()
        os.chdir(tmp)
        try:
            with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
                warnings.simplefilter("ignore")
                data = coexist.Access(str(script)).learn(random_seed=int(bench_seed), verbose=0)
        finally:
            os.chdir(cwd)
        x = data.parameters["value"].to_numpy(dtype=float)
        runs = int(len(data.results))
    rng = np.random.default_rng([bench_seed, 56])

    def sim(v) -> float:
        return float(rpa_cd(v[0], v[1])) + float(rng.normal(0.0, noise))

    confirmed, extra = _confirm_mean_of_3(sim, x)
    final = {"C": float(x[0]), "D": float(x[1])}
    return {
        "runs": runs + extra,
        "confirmed": confirmed,
        "true_re": true_re(final),
        "final": final,
        "note": f"{runs} search runs in {data.num_epochs} epochs",
    }


# --------------------------------------------------------------------------- report


def _stats(values: list[float]) -> str:
    if not values:
        return "-"
    return f"{statistics.median(values):g} ({min(values):g}-{max(values):g})"


def check() -> None:
    t3 = pd.read_csv(PAPER / "table3_corrected.csv")
    t5 = pd.read_csv(PAPER / "table5.csv")
    t6 = pd.read_csv(PAPER / "table6.csv")
    print("trend coefficients (b0, lc, ld, lc*ld):", np.round(_fit_trend(), 4).tolist())
    print("\n| table | rows | rms(emulator - paper) deg | max abs |")
    print("|---|---:|---:|---:|")
    for name, t in (("Table 3", t3), ("Table 5", t5), ("Table 6", t6)):
        pred = []
        for _, r in t.iterrows():
            point = {
                NAMES[s]: (float(r[s]) * (1e6 if s == "B" else 1.0)) if s in t.columns else (sum(PB[s]) / 2)
                for s in NAMES
            }
            pred.append(emulator_rpa(point))
        d = np.array(pred) - t["repose_angle"].to_numpy(dtype=float)
        print(f"| {name} | {len(t)} | {np.sqrt(np.mean(d**2)):.2f} | {np.max(np.abs(d)):.2f} |")
    g = np.linspace(0, 1, 401)
    C, D = np.meshgrid(PB["C"][0] + g * 0.6, PB["D"][0] + g * 0.2)
    Z = rpa_cd(C, D)
    print(
        f"\nC-D box: RPA {Z.min():.2f}..{Z.max():.2f} deg; target band 22.1 +- 1 % covers "
        f"{100 * np.mean(np.abs(Z - TARGET) <= TOL * TARGET):.2f} % of the box"
    )


def _load() -> str:
    try:
        return Path("/proc/loadavg").read_text().split()[:3].__str__()
    except OSError:
        return "?"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--methods", default="chain,calibrate,calibrate_fitted,cmaes,grainlearning,acces")
    ap.add_argument("--noise", type=float, default=MEASURED_SD, help="seed scatter of the emulator, deg")
    ap.add_argument("--jobs", type=int, default=1, help="calibrate's batch (and every stage's --jobs)")
    ap.add_argument("--budget", type=int, default=40, help="calibrate's budget")
    ap.add_argument("--cma-budget", type=int, default=400)
    ap.add_argument("--check", action="store_true", help="only compare the emulator with the paper's tables")
    ap.add_argument("--verbose", action="store_true", help="one line per seed and method")
    args = ap.parse_args()
    if args.check:
        check()
        return
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = [m for m in methods if m not in LABELS]
    if unknown:
        sys.exit(f"unknown method(s) {', '.join(unknown)}; allowed: {', '.join(LABELS)}")
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    res: dict[str, list[dict]] = {m: [] for m in methods}
    notes: set[str] = set()
    t0 = time.time()
    print(f"load average at start: {_load()}", flush=True)
    for s in seeds:
        for m in methods:
            t = time.time()
            if m == "chain":
                r = run_chain(s, args.noise, args.jobs)
            elif m == "calibrate":
                r = run_calibrate(s, args.noise, args.jobs, args.budget, measure_noise=True)
            elif m == "calibrate_fitted":
                r = run_calibrate(s, args.noise, args.jobs, args.budget, measure_noise=False)
            elif m == "cmaes":
                r = run_cmaes(s, args.noise, args.cma_budget)
            elif m == "grainlearning":
                r = run_grainlearning(s, args.noise)
            else:
                r = run_acces(s, args.noise)
            r["elapsed"] = time.time() - t
            res[m].append(r)
            if r.get("note") and m == "chain":
                notes.add(f"{m}: {r['note']}")
            if args.verbose:
                fin = ", ".join(f"{k}={v:.4g}" for k, v in (r.get("final") or {}).items())
                extra = ""
                if "set" in r and r["set"][0] is not None:
                    extra = (
                        f"; set C {r['set'][0]:.3g}..{r['set'][1]:.3g}, D {r['set'][2]:.3g}..{r['set'][3]:.3g}"
                        f", covers {100 * r['set_covers_truth']:.0f} % of the true band"
                    )
                if math.isfinite(r.get("measured_sd", math.nan)):
                    extra += f"; measured sd {r['measured_sd']:.2f}"
                if r.get("note") and m != "chain":
                    extra += f"; {r['note']}"
                print(
                    f"seed {s:>2} {m:<16} runs {r['runs']:>3} confirmed {str(r['confirmed']):<5} "
                    f"true RE {100 * r['true_re']:.2f} % final {fin} ({r['elapsed']:.1f} s){extra}",
                    flush=True,
                )
    print(
        f"\n### DEM runs to a confirmed RE <= 1 % (emulator, noise sd {args.noise:g} deg, {len(seeds)} seeds, "
        f"batch {args.jobs}, calibrate budget {args.budget})\n"
    )
    print(
        "| method | runs, median (range) | confirmed | true RE <= 1 % | confirmed and true RE <= 1 % "
        "| runs when confirmed, median (range) | runs per confirmed | true RE %, median (max) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    per_conf: dict[str, float] = {}
    for m in methods:
        rs = res[m]
        runs = [r["runs"] for r in rs]
        conf = [r for r in rs if r["confirmed"]]
        ok = [r for r in rs if r["true_re"] <= TOL]
        both = [r for r in conf if r["true_re"] <= TOL]
        tre = [100 * r["true_re"] for r in rs if math.isfinite(r["true_re"])]
        per_conf[m] = sum(runs) / len(conf) if conf else math.inf
        print(
            f"| {LABELS[m]} | {_stats(runs)} | {len(conf)}/{len(rs)} | {len(ok)}/{len(rs)} | {len(both)}/{len(rs)} | "
            f"{_stats([r['runs'] for r in conf])} | {per_conf[m]:.0f} | "
            f"{(f'{statistics.median(tre):.2f} ({max(tre):.2f})') if tre else '-'} |"
        )
    if "chain" in res:
        nc = sum(r["confirmed"] for r in res["chain"])
        for m in methods:
            if m == "chain":
                continue
            nm = sum(r["confirmed"] for r in res[m])
            if nc and nm:
                med = statistics.median([r["runs"] for r in res[m] if r["confirmed"]]) / statistics.median(
                    [r["runs"] for r in res["chain"] if r["confirmed"]]
                )
                print(
                    f"{m} / chain: median runs of confirmed calibrations {100 * med:.0f} %, runs per confirmed "
                    f"calibration {100 * per_conf[m] / per_conf['chain']:.0f} %"
                )
            else:
                print(
                    f"{m} / chain: not defined: {m} confirmed {nm} of {len(res[m])}, the chain {nc} of "
                    f"{len(res['chain'])}"
                )
    for m in ("calibrate", "calibrate_fitted"):
        if m in res and res[m]:
            cov = [r["set_covers_truth"] for r in res[m] if math.isfinite(r.get("set_covers_truth", math.nan))]
            if cov:
                print(
                    f"{m}: the reported 95 % solution set covers a median {100 * statistics.median(cov):.0f} % "
                    f"(min {100 * min(cov):.0f} %) of the true 1 % band"
                )
    for n in sorted(notes):
        print(f"note: {n}")
    print(f"elapsed {time.time() - t0:.0f} s; load average at end: {_load()}")


if __name__ == "__main__":
    main()
