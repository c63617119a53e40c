"""Stage `calibrate` (issue 7): GP-based sequential calibration on DEM runs.

A synthetic backend (``testing.SyntheticBackend``, injected through the runner or the
CLI's click context) writes a LIGGGHTS log and a final dump of a lattice cone at a known
response, which ``jobs.analyse`` measures with the real estimator, so the decisions,
resume, budget and reuse are tested without LIGGGHTS; ``@pytest.mark.liggghts`` runs a
small real calibration of cases/smoke.toml.
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import threading
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from rkbcal import testing
from rkbcal.case import load_case
from rkbcal.cli import main
from rkbcal.errors import InputError
from rkbcal.run import jobs
from rkbcal.run.runner import Runner
from rkbcal.stages import calibrate as cal
from rkbcal.stats import gp

ROOT = Path(__file__).resolve().parent.parent
RKB = ROOT / "cases" / "rkb.toml"
SMOKE = ROOT / "cases" / "smoke.toml"
TARGET = 22.1
PNG = b"\x89PNG\r\n\x1a\n"
EST = 0.2  # deg: the estimator reads SyntheticBackend's lattice cones 0.04-0.12 deg low


def quadratic(point: dict) -> float:
    """A noiseless quadratic in C, D (natural units) crossing 22.1 deg inside the smoke/rkb box."""
    c = (point["static_friction_pp"] - 0.1) / 0.6
    d = (point["rolling_friction_pp"] - 0.02) / 0.2
    return 18.0 + 12.0 * c + 6.0 * d + 4.0 * c * c - 2.0 * c * d


class FakeEngine(testing.SyntheticBackend):
    """The quadratic plus optional per-job noise, failures, and a Ctrl-C after `stop_after` runs."""

    def __init__(self, response=quadratic, noise: float = 0.0, fail=None, stop_after: int | None = None):
        super().__init__(lambda point, seed: response(point), fail)
        self.noise, self.stop_after = noise, stop_after
        self._admitted, self._gate = 0, threading.Lock()

    def before_run(self, params):
        # check and count at once: with --jobs 2 no more than `stop_after` runs may start
        with self._gate:
            if self.stop_after is not None and self._admitted >= self.stop_after:
                raise KeyboardInterrupt("interrupted by the test")
            self._admitted += 1

    def respond(self, point, seed, params):
        out = super().respond(point, seed, params)
        if self.noise and not isinstance(out, testing.Outcome):
            h = int(hashlib.sha256(params["job_id"].encode()).hexdigest()[:15], 16)
            out += float(np.random.default_rng(h).normal(0.0, self.noise))
        return out


def runner(w, fake: FakeEngine, **kw) -> Runner:
    """A runner whose runs go to `fake` (a stage without one would run LIGGGHTS)."""
    return Runner(w, backend=fake, **kw)


def cli(fake: FakeEngine | None, *args):
    """The CLI with its runs going to `fake` (None: the real engine)."""
    return CliRunner().invoke(main, [str(a) for a in args], obj={"backend": fake} if fake is not None else None)


def one_error_line(res) -> str:
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("rkbcal: error: "), res.stderr
    return lines[0]


# --------------------------------------------------------------------------- the acquisition pieces


def test_target_ei_matches_monte_carlo():
    rng = np.random.default_rng(0)
    for mu, sd, eps in ((22.5, 0.4, 0.6), (21.0, 1.0, 1.5), (22.1, 0.2, 0.1), (30.0, 2.0, 3.0)):
        f = rng.normal(mu, sd, 400_000)
        mc = np.mean(np.maximum(eps - np.abs(f - TARGET), 0.0))
        assert gp.target_ei(mu, sd, TARGET, eps) == pytest.approx(mc, abs=3e-3)
    assert gp.target_ei(22.3, 0.0, TARGET, 0.5) == pytest.approx(0.3)


def test_log_prob_within_tails_and_t():
    from scipy.stats import norm, t

    p = np.exp(gp.log_prob_within([22.1, 22.4, 30.0], [0.1, 0.2, 0.5], TARGET, 0.221))
    expect = [norm.cdf(2.21) - norm.cdf(-2.21), norm.cdf((22.321 - 22.4) / 0.2) - norm.cdf((21.879 - 22.4) / 0.2)]
    assert p[:2] == pytest.approx(expect, rel=1e-9)
    assert 0 < p[2] < 1e-30  # 16 sd away: tiny but not zero
    pt = np.exp(gp.log_prob_within(22.1, 0.1, TARGET, 0.221, df=3))
    assert pt == pytest.approx(t.cdf(2.21, 3) - t.cdf(-2.21, 3)) and pt < p[0]


def test_box_log_scale_round_trip():
    box = gp.Box([0.1, 0.02, 0.2], [0.7, 0.22, 0.4])
    assert box.log.tolist() == [True, True, False]  # a factor spanning >= 4x is searched on a log scale
    u = np.array([[0.0, 0.5, 1.0], [1.0, 0.0, 0.25]])
    assert box.unit(box.natural(u)) == pytest.approx(u)
    assert box.natural([0.5, 0.5, 0.5]) == pytest.approx([math.sqrt(0.07), math.sqrt(0.0044), 0.3])
    assert gp.Box([0.1], [0.7], "linear").log.tolist() == [False]


# --------------------------------------------------------------------------- the stage on a synthetic backend


def test_noiseless_quadratic_reaches_the_target_contour(tmp_path):
    f = FakeEngine()
    out = cal.calibrate(tmp_path, SMOKE, runner=runner(tmp_path, f), factors="C,D", seed=0)
    assert out.status == "converged" and out.converged
    assert out.runs_used < 20 and out.runs_used == f.started == out.runs_new
    case = load_case(SMOKE)
    true = quadratic(case.point(out.best))
    assert abs(true - TARGET) <= 0.01 * TARGET + EST  # the runs read the response EST low at most
    assert out.relative_error <= 0.01 and out.probability >= cal.CONFIDENCE
    # the identifiability view: a curve of solutions, each predicting the target
    sol = out.solutions
    assert len(sol) > 20 and set(sol["branch"]) >= {0}
    assert np.allclose(sol["predicted_repose_angle"], TARGET, atol=0.01)
    assert {"C", "D", "C_coded", "D_coded", "posterior_sd", "probability"} <= set(sol.columns)
    exact = np.array([quadratic(case.point({"C": c, "D": d})) for c, d in zip(sol["C"], sol["D"])])
    sure = sol["probability"].to_numpy() >= 0.95
    assert sure.any() and np.all(np.abs(exact[sure] - TARGET) <= 0.221 + EST)
    for name in ("runs.csv", "reused.csv", "trace.csv", "solutions.csv", "summary.csv", "calibrate.json"):
        assert (tmp_path / "calibrate" / name).is_file(), name
    assert (tmp_path / "calibrate" / "surface.png").read_bytes()[:8] == PNG
    summary = pd.read_csv(tmp_path / "calibrate" / "summary.csv")
    assert summary.loc[0, "status"] == "converged" and summary.loc[0, "runs_used"] == out.runs_used
    trace = pd.read_csv(tmp_path / "calibrate" / "trace.csv")
    assert list(trace["runs_used"]) == sorted(trace["runs_used"]) and trace["action"].iloc[-1] == "stop"
    assert {"runs_used", "relative_error_predicted", "probability"} <= set(trace.columns)
    runs = pd.read_csv(tmp_path / "calibrate" / "runs.csv")
    assert len(runs) == out.runs_used and set(runs["kind"]) <= set(cal.KINDS)
    assert "confirm" in set(runs["kind"])
    # every run is its own job: (point, seed) pairs distinct, and each has its job directory
    assert not runs.duplicated(["C", "D", "seed"]).any()
    for r in runs.itertuples():
        res = jobs.load_result(jobs.job_dir(tmp_path, r.job_id))
        assert res is not None and res["seed"] == r.seed and res["repose_angle"] == pytest.approx(r.repose_angle)


def test_deterministic_for_a_seed(tmp_path):
    wa, wb, wc = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    a = cal.calibrate(wa, RKB, runner=runner(wa, FakeEngine(noise=0.3)), factors="C,D", seed=3, budget=15)
    b = cal.calibrate(wb, RKB, runner=runner(wb, FakeEngine(noise=0.3)), factors="C,D", seed=3, budget=15)
    cols = ["iteration", "kind", "C", "D", "seed", "repose_angle", "job_id"]
    pd.testing.assert_frame_equal(a.runs[cols], b.runs[cols])
    assert a.best == b.best and a.status == b.status
    ta = (tmp_path / "a" / "calibrate" / "trace.csv").read_text()
    assert ta == (tmp_path / "b" / "calibrate" / "trace.csv").read_text()
    c = cal.calibrate(wc, RKB, runner=runner(wc, FakeEngine(noise=0.3)), factors="C,D", seed=4, budget=5)
    assert not a.runs[["C", "D"]].head(5).equals(c.runs[["C", "D"]].head(5))  # another seed, another design


def test_resume_after_interruption_reuses_every_run(tmp_path):
    ref = FakeEngine(noise=0.3)
    full = cal.calibrate(
        tmp_path / "ref", RKB, runner=runner(tmp_path / "ref", ref, jobs=2), factors="C,D", seed=1, budget=18
    )
    n = full.runs_used
    assert n > 8
    w = tmp_path / "w"
    first = FakeEngine(noise=0.3, stop_after=7)
    with pytest.raises(KeyboardInterrupt):
        cal.calibrate(w, RKB, runner=runner(w, first, jobs=2), factors="C,D", seed=1, budget=18)
    assert first.started == 7
    again = FakeEngine(noise=0.3)
    out = cal.calibrate(
        w, RKB, runner=runner(w, again, jobs=1), factors="C,D", seed=1, budget=18
    )  # --jobs changed: batch 2 kept
    assert any(n_.startswith("batch 2 as the calibration already in W") for n_ in out.notes)
    assert again.started == n - 7  # nothing that finished before the interruption is run again
    assert out.runs_used == n and out.runs_new == n - 7
    cols = ["kind", "C", "D", "seed", "repose_angle"]
    pd.testing.assert_frame_equal(out.runs[cols], full.runs[cols])  # the same decisions
    assert out.best == full.best and out.status == full.status
    # a third call simulates nothing
    third = FakeEngine(noise=0.3)
    again3 = cal.calibrate(w, RKB, runner=runner(w, third, jobs=2), factors="C,D", seed=1, budget=18)
    assert third.started == 0 and again3.runs_new == 0 and again3.best == full.best
    assert ref.started == n


def test_budget_too_small_is_a_status_not_an_error(tmp_path):
    res = cli(
        FakeEngine(noise=0.3), "calibrate", RKB, "--workdir", tmp_path, "--factors", "C,D", "--budget", "6", "--quiet"
    )
    assert res.exit_code == 0, res.output
    assert "status: not_converged" in res.output and "budget of 6 runs spent" in res.output
    s = pd.read_csv(tmp_path / "calibrate" / "summary.csv").iloc[0]
    assert s["status"] == "not_converged" and s["runs_used"] == 6 and s["budget"] == 6
    assert 0.1 <= s["C"] <= 0.7 and 0.02 <= s["D"] <= 0.22  # the best point so far
    assert math.isfinite(s["predicted_repose_angle"]) and math.isfinite(s["simulated_repose_angle"])
    assert s["reason"].startswith("budget of 6 runs spent")
    assert len(pd.read_csv(tmp_path / "calibrate" / "runs.csv")) == 6


def test_cli_converges_and_prints_the_trace(tmp_path):
    res = cli(FakeEngine(), "calibrate", SMOKE, "--workdir", tmp_path, "--budget", "30")
    assert res.exit_code == 0, res.output
    out = res.stdout
    assert "note: no W/screen/significant.csv: calibrating C,D" in out
    assert "status: converged" in out and "best: C=" in out and "solutions:" in out
    assert "iter" in out.splitlines()[0] and "confirm" in out
    assert "[1/30] ok" in res.stderr  # per-run progress on stderr


def test_reuses_runs_of_earlier_stages_and_their_factors(tmp_path):
    """After screen + ascent, calibrate takes C, D from significant.csv and reuses every matching run."""
    from rkbcal.stages.ascent import ascent
    from rkbcal.stages.screen import screen

    def plane(p):
        return 10.0 + 40.0 * p["static_friction_pp"] + 60.0 * p["rolling_friction_pp"]

    screen(tmp_path, SMOKE, runner=runner(tmp_path, FakeEngine(response=plane)))
    (tmp_path / "screen" / "significant.csv").write_text("symbol,name\nC,static_friction_pp\nD,rolling_friction_pp\n")
    a = ascent(tmp_path, runner=runner(tmp_path, FakeEngine(response=plane)), steps=4, step=0.5)
    f = FakeEngine(response=plane)
    out = cal.calibrate(tmp_path, None, runner=runner(tmp_path, f), budget=25)
    assert out.symbols == ["C", "D"]
    assert any("significant.csv" in n for n in out.notes)
    # the PB centre (other factors at their defaults) and every ascent step are data
    n_ascent = len(a.runs)
    assert out.runs_reused == n_ascent  # the ascent's start is the PB centre: one job, counted once
    assert set(out.reused["source"]) <= {"screen", "ascent"}
    assert f.started == out.runs_new == out.runs_used
    # reused points count toward the first design
    assert int(out.summary.loc[0, "initial_points"]) == max(0, 5 - len(a.design))


def test_failed_runs_are_recorded_and_replanned(tmp_path):
    f = FakeEngine(fail=lambda p, seed: p["static_friction_pp"] > 0.5)
    out = cal.calibrate(tmp_path, SMOKE, runner=runner(tmp_path, f), factors="C,D", budget=25)
    assert out.failed and all(f["status"] == "failed" for f in out.failed)
    runs = pd.read_csv(tmp_path / "calibrate" / "runs.csv")
    assert (runs["status"] == "failed").sum() == len(out.failed)
    assert out.status == "converged"


def test_bad_input_is_one_line(tmp_path):
    f = FakeEngine()
    line = one_error_line(cli(f, "calibrate", SMOKE, "--workdir", tmp_path, "--factors", "Z"))
    assert "unknown factor 'Z'" in line
    line = one_error_line(cli(f, "calibrate", "--workdir", tmp_path / "empty"))
    assert "no case.toml" in line
    assert cli(f, "calibrate", SMOKE, "--workdir", tmp_path / "w", "--budget", "3", "--quiet").exit_code == 0
    line = one_error_line(cli(f, "calibrate", RKB, "--workdir", tmp_path / "w"))
    assert "different case.toml" in line
    with pytest.raises(InputError, match="tolerance"):
        cal.calibrate(tmp_path / "t", SMOKE, runner=runner(tmp_path / "t", f), tolerance=1.5)
    with pytest.raises(InputError, match="budget"):
        cal.calibrate(tmp_path / "t", SMOKE, runner=runner(tmp_path / "t", f), budget=0)
    nothing = tmp_path / "nothing"
    (nothing / "screen").mkdir(parents=True)
    (nothing / "screen" / "significant.csv").write_text("symbol,name\n")
    line = one_error_line(cli(f, "calibrate", SMOKE, "--workdir", nothing))
    assert "no factor was significant" in line


def test_external_results_are_observations(tmp_path):
    f = FakeEngine(response=lambda p: 22.1 + 0.0 * p["static_friction_pp"])
    table6 = ROOT / "tests" / "data" / "paper" / "table6.csv"
    out = cal.calibrate(tmp_path, RKB, runner=runner(tmp_path, f), factors="C,D", results=table6, budget=12)
    assert out.runs_reused == 13 and set(out.reused["source"]) == {"external"}
    assert int(out.summary.loc[0, "initial_points"]) == 0  # 7 of its 9 distinct points lie in the box
    assert f.started == out.runs_used


# --------------------------------------------------------------------------- the real engine


@pytest.mark.liggghts
def test_smoke_calibrate_on_liggghts(tmp_path, smoke_full_run):
    """A small real calibration in a copy of the session's smoke full run: in the chain's factors (a
    100-bean screening may find fewer than two significant), with those of the chain's real runs that
    hold the other factors at the defaults as data, and at most 2
    runs of its own, through job directories; a status either way, and a rerun that simulates nothing.
    (The smoke pile is too small for a meaningful angle.)"""
    w = tmp_path / "w"
    shutil.copytree(smoke_full_run[0], w, ignore=shutil.ignore_patterns(".*"))
    chain = list(pd.read_csv(w / "ascent" / "region.csv")["symbol"])
    res = cli(
        None,
        "calibrate",
        SMOKE,
        "--workdir",
        w,
        "--factors",
        ",".join(chain),
        "--budget",
        "2",
        "--jobs",
        "2",
        "--quiet",
    )
    assert res.exit_code == 0, res.output
    s = pd.read_csv(w / "calibrate" / "summary.csv").iloc[0]
    assert s["status"] in cal.STATUSES and s["runs_used"] <= 2
    reused = pd.read_csv(w / "calibrate" / "reused.csv")
    # the chain's runs whose held factors are the case defaults (most hold them at the screening's centre)
    assert s["runs_reused"] == len(reused) >= 1 and set(reused["source"]) <= {"ascent", "ccd", "validate"}
    runs = pd.read_csv(w / "calibrate" / "runs.csv")
    assert len(runs) == s["runs_used"] and set(chain) <= set(runs.columns)
    for r in runs.itertuples():
        assert jobs.load_result(jobs.job_dir(w, r.job_id)) is not None
    again = cal.calibrate(w, None, runner=Runner(w, jobs=2), factors=",".join(chain), budget=2)
    assert again.runs_new == 0 and again.best == {k: float(s[k]) for k in again.symbols}
    assert list(again.symbols) == chain


@pytest.mark.parametrize("factors", ["C", "C,D,E"])
def test_one_and_three_factors(tmp_path, factors):
    """k = 1 (roots, a line plot) and k = 3 (sampled level set, a slice plot) work the same way."""
    f = FakeEngine(response=lambda p: quadratic(p) + 2.0 * (p["restitution_pp"] - 0.25))
    out = cal.calibrate(tmp_path, SMOKE, runner=runner(tmp_path, f), factors=factors, budget=25)
    k = len(factors.split(","))
    assert out.symbols == factors.split(",") and len(out.best) == k
    assert out.status == "converged" and out.relative_error <= 0.01
    assert len(out.solutions) and np.allclose(out.solutions["predicted_repose_angle"], TARGET, atol=0.05)
    assert (tmp_path / "calibrate" / "surface.png").read_bytes()[:8] == PNG


def test_budget_of_one_run_reports_that_run(tmp_path):
    res = cli(FakeEngine(), "calibrate", SMOKE, "--workdir", tmp_path, "--budget", "1", "--quiet")
    assert res.exit_code == 0, res.output
    s = pd.read_csv(tmp_path / "calibrate" / "summary.csv").iloc[0]
    assert s["status"] == "not_converged" and s["runs_used"] == 1 and s["n_at_best"] == 1
    assert "no surrogate" in res.stdout and "solutions: none" in res.stdout


# --------------------------------------------------------------------------- issue 12: noise, solution set, --target


def test_solution_set_of_a_known_quadratic():
    """mu = 20 + 3 (u0^2 + u1^2) on the unit box, sd 0.1, known noise: the set is the quarter annulus
    |3 r^2 - 2.1| <= 0.221 + 1.96 * 0.1, the band the one |3 r^2 - 2.1| <= 0.221."""
    from types import SimpleNamespace

    def predict(U):
        U = np.atleast_2d(U)
        return 20.0 + 3.0 * (U**2).sum(axis=1), np.full(len(U), 0.1)

    fs = [SimpleNamespace(centre=0.5, half_range=0.5)] * 2
    box = gp.Box([0.0, 0.0], [1.0, 1.0], "linear")
    frame, st = gp.solution_set(predict, ["C", "D"], fs, box, TARGET, 0.221, None)
    q = 1.959964
    r_lo, r_hi = math.sqrt((2.1 - 0.221 - q * 0.1) / 3), math.sqrt((2.1 + 0.221 + q * 0.1) / 3)
    step = 0.01  # the 101-point grid
    assert st["set_quantile"] == pytest.approx(q, abs=1e-5)
    for s in ("C", "D"):
        assert st[f"{s}_set_min"] == 0.0 and st[f"{s}_set_max"] == pytest.approx(r_hi, abs=step)
        assert st[f"{s}_band_max"] == pytest.approx(math.sqrt((2.1 + 0.221) / 3), abs=step)
    assert st["set_fraction"] == pytest.approx(math.pi / 4 * (r_hi**2 - r_lo**2), abs=0.01)
    r = np.hypot(frame["C"], frame["D"])
    assert r.min() >= r_lo - 1e-9 and r.max() <= r_hi + 1e-9
    assert set(frame.columns) >= {
        "C",
        "D",
        "C_coded",
        "predicted_repose_angle",
        "posterior_sd",
        "probability",
        "in_band",
    }
    rb = r[frame["in_band"]]
    assert rb.min() >= math.sqrt((2.1 - 0.221) / 3) - 1e-9 and rb.max() <= math.sqrt((2.1 + 0.221) / 3) + 1e-9
    # with Student's t (a noise measured from 4 runs) the set is wider
    _, st_t = gp.solution_set(predict, ["C", "D"], fs, box, TARGET, 0.221, 3.0)
    assert st_t["set_quantile"] == pytest.approx(3.182446, abs=1e-5) and st_t["set_points"] > st["set_points"]


def linear(point: dict) -> float:
    """Linear in C and D (natural units): its 22.1 deg contour is the line 12 c + 6 d = 4.1."""
    c = (point["static_friction_pp"] - 0.1) / 0.6
    d = (point["rolling_friction_pp"] - 0.02) / 0.2
    return 18.0 + 12.0 * c + 6.0 * d


def test_given_noise_sd_fixes_the_white_kernel_and_the_set_holds_the_true_contour(tmp_path):
    f = FakeEngine(response=linear, noise=0.3)
    out = cal.calibrate(
        tmp_path, SMOKE, runner=runner(tmp_path, f), factors="C,D", seed=0, budget=14, noise_sd=0.3, plots=False
    )
    assert out.noise_source == "--noise-sd" and out.noise is not None and out.noise.sd == 0.3
    assert out.noise_sd == pytest.approx(0.3, rel=1e-9)  # fixed, not fitted
    assert np.allclose(out.trace["noise_sd"], 0.3)
    assert "repeat" not in set(out.runs["kind"])  # the scatter is known: no repeats to measure it
    s = out.summary.iloc[0]
    assert s["noise_source"] == "--noise-sd" and s["noise_sd_measured"] == 0.3 and s["target_source"] == "lab"
    sset = pd.read_csv(tmp_path / "calibrate" / "solution_set.csv")
    assert len(sset) == s["set_points"] > 0
    # the true 1 % band on the same grid: its points lie in the reported 95 % set, up to 10 % (a 95 % set
    # covers about 95 % of them on average; one draw of the noise covered 93.8 %)
    box = gp.Box([0.1, 0.02], [0.7, 0.22])
    U = gp.set_grid(2, 0)
    X = box.natural(U)
    case = load_case(SMOKE)
    f = np.array([linear(case.point({"C": a, "D": b})) for a, b in X])
    truth = {(round(a, 9), round(b, 9)) for a, b in X[np.abs(f - TARGET) <= 0.221]}
    have = {(round(a, 9), round(b, 9)) for a, b in zip(sset["C"], sset["D"])}
    assert truth and len(truth & have) >= 0.90 * len(truth)
    for sym in ("C", "D"):
        assert s[f"{sym}_set_min"] <= s[f"{sym}_band_min"] <= s[f"{sym}_band_max"] <= s[f"{sym}_set_max"]
    assert any("noise: sd 0.3 deg from --noise-sd" in n for n in out.notes)


def test_measured_noise_is_read_from_w_noise(tmp_path):
    import json

    from rkbcal.stages.noise import case_digest, noise_path

    f = FakeEngine(noise=0.5)
    p = noise_path(tmp_path)
    p.parent.mkdir(parents=True)
    p.write_text(json.dumps({"case_digest": case_digest(load_case(SMOKE)), "sd": 0.5, "n": 8, "sd_ci": [0.33, 1.02]}))
    out = cal.calibrate(tmp_path, SMOKE, runner=runner(tmp_path, f), factors="C,D", seed=0, budget=8, plots=False)
    assert out.noise is not None and out.noise.n == 8 and out.noise_source.endswith("noise.json")
    assert out.noise_sd == pytest.approx(0.5, rel=1e-9)
    s = out.summary.iloc[0]
    assert s["noise_n"] == 8 and s["noise_sd_ci_high"] == 1.02
    # P uses Student's t with the measurement's 7 df
    assert out.solution_set_stats["set_quantile"] == pytest.approx(2.364624, abs=1e-5)


def test_fitted_noise_says_so_and_target_option(tmp_path):
    res = cli(FakeEngine(), "calibrate", SMOKE, "--workdir", tmp_path, "--budget", "20", "--target", "24", "--quiet")
    assert res.exit_code == 0, res.output
    out = res.stdout
    assert "target 24 deg (--target)" in out
    assert "noise: fitted by the GP" in out and "NOT measured" in out and "rkbcal noise" in out
    assert "solution set (95 %" in out
    s = pd.read_csv(tmp_path / "calibrate" / "summary.csv").iloc[0]
    assert s["measured_repose_angle"] == 24 and s["target_source"] == "--target" and s["noise_source"] == "fitted"
    assert s["status"] == "converged"
    case = load_case(SMOKE)
    assert abs(quadratic(case.point({"C": s["C"], "D": s["D"]})) - 24) <= 0.01 * 24 + EST  # runs read EST low


def test_unreachable_target_names_the_range(tmp_path):
    f = FakeEngine()
    res = cli(f, "calibrate", SMOKE, "--workdir", tmp_path, "--budget", "6", "--target", "60", "--quiet")
    assert res.exit_code == 0, res.output
    assert "solutions: none: the posterior mean does not reach 60 deg in the box (it spans" in res.stdout
    # with 6 runs the corner's posterior sd may still not exclude 60 deg: the set says what is not excluded
    assert "solution set: empty" in res.stdout or "solution set (95 %" in res.stdout
    with pytest.raises(InputError, match="--target"):
        cal.calibrate(tmp_path / "x", SMOKE, runner=runner(tmp_path / "x", f), target=float("nan"))
    with pytest.raises(InputError, match="--noise-sd"):
        cal.calibrate(tmp_path / "y", SMOKE, runner=runner(tmp_path / "y", f), noise_sd=-1.0)


def test_target_below_the_box_stops_out_of_reach_at_the_edge(tmp_path):
    # the quadratic's least value in the box is 18.0 deg, at its low corner (C 0.1, D 0.02); the target is
    # 3 deg below it (at 2 deg, 16.0, the posterior at the unexplored corner C 0.1, D 0.22 kept a sliver of
    # the solution set open for the whole budget once the runs read the response EST low)
    f = FakeEngine(noise=0.5)
    out = cal.calibrate(
        tmp_path,
        SMOKE,
        runner=runner(tmp_path, f),
        factors="C,D",
        seed=0,
        budget=60,
        target=15.0,
        noise_sd=0.5,
        plots=False,
    )
    assert out.status == "not_converged" and out.reason.startswith("out of reach"), out.reason
    assert out.runs_used < 60  # stopped by the rule, not by the budget
    assert out.best["C"] == pytest.approx(0.1, abs=0.03) and out.best["D"] == pytest.approx(0.02, abs=0.01)
    assert out.solution_set_stats["set_points"] == 0
    # the runs near the edge: at least 8, and their CI holds the true 18.0 there (up to the 5 % radius; the
    # runs read the response up to EST low)
    import re

    m = re.search(
        r"the (\d+) runs near its closest approach .* read ([\d.]+) deg "
        r"\(95 % CI ([\d.]+)\.\.([\d.]+)\)",
        out.reason,
    )
    assert m and int(m.group(1)) >= cal.REACH_RUNS
    assert float(m.group(3)) - 0.3 <= 18.0 <= float(m.group(4)) + 0.3 + EST
    assert out.trace.iloc[-1]["action"] == "stop"


def test_validate_at_calibrates_point_with_fresh_seeds(tmp_path):
    w = tmp_path / "w"
    res = cli(FakeEngine(noise=0.3), "calibrate", SMOKE, "--workdir", w, "--budget", "6", "--quiet")
    assert res.exit_code == 0, res.output
    best = pd.read_csv(w / "calibrate" / "summary.csv").iloc[0]
    fake = FakeEngine()  # noiseless: the runs read quadratic(best) through the estimator
    res = cli(fake, "validate", "--workdir", w, "--point", "calibrate", "--first-seed", 100, "--repeats", 8,
              "--no-render", "--quiet")  # fmt: skip
    assert res.exit_code == 0, res.output
    runs = pd.read_csv(w / "validate" / "runs.csv")
    cal_runs = pd.read_csv(w / "calibrate" / "runs.csv")
    assert runs["seed"].tolist() == list(range(100, 108)) and fake.started == 8
    assert not set(runs["job_id"]) & set(cal_runs["job_id"])  # fresh runs, none of calibrate's
    assert (runs["C"] == best["C"]).all() and (runs["D"] == best["D"]).all()
    s = pd.read_csv(w / "validate" / "summary.csv").iloc[0]
    truth = quadratic({"static_friction_pp": best["C"], "rolling_friction_pp": best["D"]})
    assert s["label"] == "calibrate" and truth - EST < s["mean_repose_angle"] < truth
    assert s["predicted_repose_angle"] == pytest.approx(best["predicted_repose_angle"])
    report = json.loads((w / "validate" / "validate.json").read_text())
    assert report["point"] == "calibrate" and report["first_seed"] == 100
    # a validation against another target than calibrate's is refused, in one line
    line = one_error_line(cli(fake, "validate", "--workdir", w, "--point", "calibrate", "--target", 25))
    assert "stale: calibrated for a target of 22.1 deg" in line and fake.started == 8


def test_validate_at_calibrate_needs_a_calibration(tmp_path):
    line = one_error_line(cli(FakeEngine(), "validate", SMOKE, "--workdir", tmp_path, "--point", "calibrate"))
    assert "calibrate" in line
