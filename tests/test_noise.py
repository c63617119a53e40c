"""Noise model (`rkbcal noise`, run.noise_sd, --target-se) and the equivalence statistics of
`validate` (TOST, power, sample size), checked against textbook numbers and statsmodels."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from statsmodels.stats.power import TTestIndPower, TTestPower
from statsmodels.stats.weightstats import DescrStatsW, ttost_ind

from rkbcal import synthetic, testing
from rkbcal.case import load_case
from rkbcal.errors import InputError
from rkbcal.limits import MAX_REPEATS
from rkbcal.run import jobs
from rkbcal.stages import noise as nz
from rkbcal.stages import validate as val

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "cases" / "smoke.toml"
RKB = ROOT / "cases" / "rkb.toml"


from conftest import copy_jobs  # the session's finished smoke runs into a W
from test_stages_calib import invoke, one_error_line  # the CLI helpers of the calib stages' tests

from rkbcal.experiments import rcm


def case_with(tmp_path: Path, text_from: Path = SMOKE, **run_fields) -> Path:
    text = text_from.read_text()
    extra = "".join(f"{k} = {v}\n" for k, v in run_fields.items())
    text = text.replace("[run]\n", "[run]\n" + extra, 1)
    p = tmp_path / "case.toml"
    p.write_text(text)
    return p


# --------------------------------------------------------------------------- confidence intervals
def test_sd_ci_is_the_chi_square_interval_of_the_tables():
    # n = 8: chi2(0.025, 7) = 1.690, chi2(0.975, 7) = 16.013 (any chi-square table)
    lo, hi = nz.sd_ci(1.2, 8)
    assert lo == pytest.approx(1.2 * math.sqrt(7 / 16.013), rel=1e-4)
    assert hi == pytest.approx(1.2 * math.sqrt(7 / 1.690), rel=1e-3)
    assert all(math.isnan(v) for v in nz.sd_ci(1.0, 1))


def test_mean_ci_is_student_t():
    x = [21.96, 21.97, 22.95, 23.61, 21.27, 23.09, 19.92, 22.42]  # the issue's 8 seeds
    m, lo, hi = nz.mean_ci(x)
    half = 2.365 * np.std(x, ddof=1) / math.sqrt(8)  # t(0.975, 7) = 2.365
    assert m == pytest.approx(np.mean(x))
    assert (hi - m) == pytest.approx(half, rel=1e-3) and (m - lo) == pytest.approx(half, rel=1e-3)


def test_noise_statistics_of_the_issues_seeds():
    x = [21.96, 21.97, 22.95, 23.61, 21.27, 23.09, 19.92, 22.42]
    st = nz.noise_statistics(x, flank_se=[0.6] * 8)
    assert round(st["sd"], 1) == 1.2  # the issue: "sd 1.2"
    assert st["sd_ci"][0] < st["sd"] < st["sd_ci"][1]
    assert st["estimator"]["variance_share"] == pytest.approx(0.36 / st["sd"] ** 2)
    with pytest.raises(InputError, match="at least 2 valid runs"):
        nz.noise_statistics([22.0])


def test_flank_spread_is_the_standard_error_of_the_flank_mean():
    pile = {"flanks": [{"angle": a} for a in (20.0, 22.0, 24.0, 26.0)]}
    fs = nz.flank_spread(pile)
    assert fs["n_flanks"] == 4
    assert fs["flank_sd"] == pytest.approx(math.sqrt(20 / 3))  # deviations -3,-1,1,3
    assert fs["flank_se"] == pytest.approx(math.sqrt(20 / 3) / 2)
    assert math.isnan(nz.flank_spread(None)["flank_se"]) and nz.flank_spread({"flanks": []})["n_flanks"] == 0
    # result.json's per-view table (pile.PileAngle.to_dict): the same four flanks, one sparse flank left out
    table = {"flanks": {"view": [0.0, 90.0, 45.0], "left": [20.0, 24.0, None], "right": [22.0, 26.0, None]}}
    assert nz.flank_spread(table) == fs


# --------------------------------------------------------------------------- the repeats rule
def test_repeats_rule():
    assert nz.repeats_for(1.2, 0.3) == 16  # (1.2 / 0.3)^2 = 16 exactly, not 17
    assert nz.repeats_for(1.2, 0.221) == 30  # 29.48 -> 30
    assert nz.repeats_for(0.2, 0.5) == 1
    assert nz.repeats_for(0.2, 0.5, floor=2) == 2
    with pytest.raises(InputError, match="at most 1000 repeats"):
        nz.repeats_for(1.2, 0.01)
    assert nz.repeats_for(1.2, 1.2 / math.sqrt(MAX_REPEATS)) == MAX_REPEATS
    with pytest.raises(InputError):
        nz.repeats_for(1.2, 0.0)


# --------------------------------------------------------------------------- case field and noise sources
def test_case_field_noise_sd(tmp_path):
    assert load_case(SMOKE).run.noise_sd is None
    assert load_case(case_with(tmp_path, noise_sd=1.2)).run.noise_sd == 1.2
    for bad in ("0.0", "-1", "90", '"big"', "nan"):
        with pytest.raises(InputError) as e:
            load_case(case_with(tmp_path, noise_sd=bad))
        assert "run.noise_sd" in str(e.value) and "allowed" in str(e.value)


def test_noise_level_prefers_the_measured_noise_of_the_same_case(tmp_path):
    case = load_case(case_with(tmp_path, noise_sd=0.9))
    w = tmp_path / "W"
    lv = nz.noise_level(case, w)
    assert (lv.sd, lv.n, lv.source) == (0.9, 0, "case run.noise_sd") and all(math.isnan(v) for v in lv.ci)
    (w / "noise").mkdir(parents=True)
    (w / "noise" / "noise.json").write_text(
        json.dumps({"case_digest": nz.case_digest(case), "sd": 1.2, "n": 8, "sd_ci": [0.79, 2.44]})
    )
    lv = nz.noise_level(case, w)
    assert (lv.sd, lv.n, lv.ci) == (1.2, 8, (0.79, 2.44)) and lv.source.endswith("noise/noise.json")
    # another point of the same case: same digest; another tube: not this case's noise
    assert nz.case_digest(case.with_overrides({"C": 0.3})) == nz.case_digest(case)
    other = case.with_overrides({"geometry.cylinder_diameter": case.geometry.cylinder_diameter * 1.1})
    assert nz.noise_level(other, w).source == "case run.noise_sd"
    assert nz.noise_level(load_case(SMOKE).with_overrides({"process.lift_speed": 0.02}), w) is None


def test_target_se_without_noise_is_one_line(tmp_path):
    line = one_error_line(invoke("screen", SMOKE, "--workdir", tmp_path / "W", "--target-se", "0.3"))
    assert "--target-se" in line and "rkbcal noise" in line and "run.noise_sd" in line
    both = one_error_line(
        invoke(
            "screen",
            case_with(tmp_path, noise_sd=1.0),
            "--workdir",
            tmp_path / "W2",
            "--target-se",
            "0.3",
            "--repeats",
            "2",
        )
    )
    assert "both given" in both


def test_choose_repeats_says_what_and_from_where(tmp_path):
    case = load_case(case_with(tmp_path, noise_sd=1.2))
    n, line = nz.choose_repeats(case, tmp_path / "W", 0.3, stage="ccd")
    assert n == 16 and line.startswith("ccd: repeats 16 per point") and "case run.noise_sd" in line
    w = tmp_path / "W"
    (w / "noise").mkdir(parents=True)
    (w / "noise" / "noise.json").write_text(
        json.dumps({"case_digest": nz.case_digest(case), "sd": 1.2, "n": 8, "sd_ci": list(nz.sd_ci(1.2, 8))})
    )
    n, line = nz.choose_repeats(case, w, 0.3)
    assert n == 16 and "from 8 runs" in line and "upper 95 % bound 2.44 deg it would be 67" in line


# --------------------------------------------------------------------------- TOST and power vs statsmodels
def test_tost_matches_statsmodels():
    rng = np.random.default_rng(1)
    x, lab = rng.normal(22.1, 0.3, 12), rng.normal(22.0, 0.5, 6)
    one = val.tost_one_sample(x, 22.1, 0.221)
    p, lower, upper = DescrStatsW(x).ttost_mean(22.1 - 0.221, 22.1 + 0.221)
    assert one["p"] == pytest.approx(p) and one["p_lower"] == pytest.approx(lower[1])
    assert one["p_upper"] == pytest.approx(upper[1])
    two = val.tost_welch(x, lab, 0.221)
    p2, lo2, up2 = ttost_ind(x, lab, -0.221, 0.221, usevar="unequal")
    assert two["p"] == pytest.approx(p2) and two["p_lower"] == pytest.approx(lo2[1])
    assert two["p_upper"] == pytest.approx(up2[1]) and two["df"] == pytest.approx(lo2[2])


def test_t_test_power_matches_statsmodels():
    for n, sd, d in ((10, 1.2, 0.221), (30, 0.5, 0.221), (5, 0.3, 0.5)):
        assert val.power_ttest_one_sample(n, sd, d) == pytest.approx(TTestPower().power(d / sd, n, 0.05), rel=1e-6)
    # Welch with equal sds and sizes has the pooled test's dof 2n - 2
    for n, sd, d in ((10, 1.2, 0.5), (6, 0.4, 0.221)):
        assert val.power_welch(n, sd, n, sd, d) == pytest.approx(TTestIndPower().power(d / sd, n, 0.05), rel=1e-6)


def test_tost_power_exact_vs_statsmodels():
    # large n: the exact power equals the sum of the two one-sided powers minus 1
    one_sided = TTestPower().power(0.221 / 1.2, 300, 0.05, alternative="larger")
    assert val.power_tost_one_sample(300, 1.2, 0.221) == pytest.approx(2 * one_sided - 1, abs=1e-4)
    # moderate n (where that approximation is poor): statsmodels' TOST decisions on seeded samples
    rng = np.random.default_rng(7)
    for n, sd, margin, diff in ((15, 0.3, 0.221, 0.0), (8, 0.3, 0.3, 0.05)):
        reps = 3000
        hits = sum(DescrStatsW(rng.normal(diff, sd, n)).ttost_mean(-margin, margin)[0] < 0.05 for _ in range(reps))
        exact = val.power_tost_one_sample(n, sd, margin, diff=diff)
        assert abs(hits / reps - exact) < 4 * math.sqrt(exact * (1 - exact) / reps), (n, hits / reps, exact)


def test_tost_sample_size():
    n = val.tost_sample_size(1.2, 0.221)  # the issue's sd and 1 % of 22.1 deg
    z = stats.norm.ppf(0.95) + stats.norm.ppf(0.9)
    approx = (z * 1.2 / 0.221) ** 2  # normal approximation: 252.5
    assert approx < n <= approx + 4
    sm = TTestPower()  # at that n the exact and the two-one-sided approximation agree
    assert 2 * sm.power(0.221 / 1.2, n, 0.05, alternative="larger") - 1 >= 0.8 - 2e-3
    assert 2 * sm.power(0.221 / 1.2, n - 1, 0.05, alternative="larger") - 1 < 0.8 + 2e-3
    assert val.tost_sample_size(1.2, 0.221, diff=0.3) is None  # true difference beyond the margin


def test_equivalence_verdicts():
    rng = np.random.default_rng(3)
    tight = 22.1 + rng.normal(0, 0.1, 20)
    st = val.equivalence_statistics(tight, [], 22.1)
    assert st["tost_verdict"] == "equivalent within ±1 %" and st["tost_p"] < 0.05
    assert st["mean_ci_low"] < np.mean(tight) < st["mean_ci_high"]
    assert st["relative_error_ci_low_percent"] == pytest.approx(100 * (st["mean_ci_low"] - 22.1) / 22.1)
    noisy = [21.96, 21.97, 22.95, 23.61, 21.27, 23.09, 19.92, 22.42]
    st = val.equivalence_statistics(
        noisy, [21.6, 22.5, 21.8, 22.6, 21.7, 22.4], 22.1, noise_sd=1.2, noise_source="W/noise/noise.json"
    )
    assert st["tost_verdict"] == "not shown" and "too few runs to decide" in st["tost_note"]
    assert st["tost_n_needed"] == val.tost_sample_size(1.2, 0.221) and "254 runs" in st["tost_note"]
    assert st["onesample_power_margin"] == pytest.approx(TTestPower().power(0.221 / 1.2, 8, 0.05))
    assert math.isfinite(st["tost_welch_p"]) and st["power_sd"] == 1.2
    wider = val.equivalence_statistics(noisy, [], 22.1, margin_percent=5)
    assert wider["margin_deg"] == pytest.approx(1.105)


# --------------------------------------------------------------------------- the stages with a synthetic engine
FLANK_DELTA = 1.0  # deg: FlankEngine's flanks are this much gentler (x < 0) and steeper (x > 0)
# deg: the estimator reads FlankEngine's unequal-flank piles 0.19-0.38 deg below the response (more than
# the 0.04-0.12 of a symmetric lattice cone: the mean over views of an unequal-flank cone is not the mean
# of its slopes, synthetic.true_flank_angles)
FLANK_EST = 0.5


def unequal_cone(angle: float, n_beans: int, seed: int, delta: float = FLANK_DELTA):
    """synthetic.lattice_cone re-shaped to a cone with one apex whose flank is ``angle - delta``
    for x < 0 (the 0 deg view's left) and ``angle + delta`` for x > 0 (its right); the gentle side
    reaches the floor at the lattice's edge, the steep side's toe is a floor layer."""
    atoms = synthetic.lattice_cone(angle, n_beans, seed)
    r = synthetic.R_SPHERE
    x, y = atoms["x"].to_numpy(), atoms["y"].to_numpy()
    rho = np.hypot(x, y)
    tan = np.where(x < 0, math.tan(math.radians(angle - delta)), math.tan(math.radians(angle + delta)))
    top = math.tan(math.radians(angle - delta)) * (rho.max() + r)
    atoms["z"] = np.maximum(top - tan * rho - r, r)
    return atoms


class FlankEngine(testing.SyntheticBackend):
    """Angles 22 + known offsets per seed, each pile's flanks FLANK_DELTA gentler on its left half and
    steeper on its right (the backend's run, then its final dump replaced by :func:`unequal_cone`), so
    the per-view flank angles spread by about FLANK_DELTA: flank sd ~1 deg over the 180 views x 2
    sides. Every run reports 10 s of CPU time."""

    OFFSETS = [0.0, 1.0, -1.0, 2.0, -2.0, 0.5, -0.5, 0.0]

    def respond(self, point, seed, params):
        return testing.Outcome("ok", 22.0 + self.OFFSETS[seed % len(self.OFFSETS)], wall_time=0.5, cpu_time=10.0)

    def run(self, job_dir, deck, **kwargs):
        er = super().run(job_dir, deck, **kwargs)
        params = json.loads((Path(job_dir) / jobs.PARAMS_NAME).read_text())
        seed = int(params["seed"])
        atoms = unequal_cone(22.0 + self.OFFSETS[seed % len(self.OFFSETS)], max(100, int(params["bean_count"])), seed)
        (Path(job_dir) / rcm.FINAL_DUMP).write_text(synthetic.dump_text(atoms, timestep=125000))
        return er


def test_noise_command_with_a_synthetic_engine(tmp_path):
    fake = FlankEngine()
    w = tmp_path / "W"
    res = invoke("noise", SMOKE, "--repeats", 8, "--workdir", w, "--jobs", 1, "--set", "C=0.2", backend=fake)
    assert res.exit_code == 0, res.output
    assert fake.started == 8
    rep = json.loads((w / "noise" / "noise.json").read_text())
    runs = pd.read_csv(w / "noise" / "runs.csv")
    assert list(runs["seed"]) == list(range(8)) and (runs["status"] == "ok").all()
    # the measured angles: the responses as the estimator reads the unequal-flank piles
    x = runs["repose_angle"].to_numpy(dtype=float)
    assert x == pytest.approx(22.0 + np.array(FlankEngine.OFFSETS), abs=FLANK_EST)
    assert rep["n"] == 8 and rep["point"]["C"] == 0.2
    assert rep["angles"] == pytest.approx(list(x))
    assert rep["sd"] == pytest.approx(np.std(x, ddof=1))
    assert rep["sd_ci"] == pytest.approx(list(nz.sd_ci(np.std(x, ddof=1), 8)))
    # per run: the sd of the 360 flank fits of result.json over their square root; then the rms over runs
    se = []
    for job_id in runs["job_id"]:
        result = jobs.load_result(jobs.job_dir(w, job_id))
        table = result["pile"]["flanks"]
        flanks = np.array([v for v in table["left"] + table["right"] if v is not None], dtype=float)
        assert len(flanks) > 300
        se.append(np.std(flanks, ddof=1) / math.sqrt(len(flanks)))
        # the unequal flanks are seen: the 0 deg view's left flank gentler than its right (by 2 delta
        # on the cone, 1.09-2.39 deg read)
        assert result["repose_angle_right"] - result["repose_angle_left"] > FLANK_DELTA
    assert rep["estimator"]["runs_with_flanks"] == 8
    assert rep["estimator"]["rms_flank_se"] == pytest.approx(math.sqrt(np.mean(np.square(se))))
    # half the flanks at -delta, half at +delta: flank sd ~delta (0.9-1.02 read), se ~delta / sqrt(360)
    assert rep["estimator"]["rms_flank_se"] == pytest.approx(FLANK_DELTA / math.sqrt(360), rel=0.15)
    assert rep["cost"]["cpu_time_s"]["mean"] == 10.0 and rep["cost"]["wall_time_s"]["mean"] == 0.5
    assert (w / "noise" / "noise.png").stat().st_size > 1000
    assert "per-run sd" in res.output and "95 % CI" in res.output and "cost per run" in res.output
    # the stages read it: W holds the same case, at another point
    shutil.copy(SMOKE, w / "case.toml")
    case = load_case(w / "case.toml")
    lv = nz.noise_level(case, w)
    assert lv.n == 8 and lv.sd == pytest.approx(rep["sd"])
    n, line = nz.choose_repeats(case, w, 0.5)
    assert n == math.ceil((rep["sd"] / 0.5) ** 2) and "noise.json" in line


def test_noise_needs_two_seeds(tmp_path):
    res = invoke("noise", SMOKE, "--repeats", 1, "--workdir", tmp_path / "W")
    assert res.exit_code == 2 and "--repeats" in res.stderr


# --------------------------------------------------------------------------- real engine
@pytest.mark.liggghts
def test_noise_on_liggghts_smoke(tmp_path, smoke_seeds):
    """noise on real runs: the session's smoke runs at the defaults, seeds 0-2, are the runs it asks for."""
    w = tmp_path / "W"
    copy_jobs(smoke_seeds, w)
    res = invoke("noise", SMOKE, "--repeats", 3, "--workdir", w, "--jobs", 2)
    assert res.exit_code == 0, res.output + res.stderr
    print(res.output)
    rep = json.loads((w / "noise" / "noise.json").read_text())
    assert rep["n"] == 3 and rep["n_failed"] == 0 and len(set(rep["angles"])) == 3  # the seeds differ
    assert 5 < rep["mean"] < 60 and rep["sd"] > 0
    lo, hi = rep["sd_ci"]
    assert lo == pytest.approx(rep["sd"] * math.sqrt(2 / stats.chi2.ppf(0.975, 2)))
    assert hi == pytest.approx(rep["sd"] * math.sqrt(2 / stats.chi2.ppf(0.025, 2)))
    assert rep["estimator"]["runs_with_flanks"] == 3 and rep["estimator"]["rms_flank_se"] > 0
    assert rep["cost"]["cpu_time_s"]["mean"] > 0 and rep["cost"]["wall_time_s"]["mean"] > 0
    assert (w / "noise" / "noise.png").is_file()
    runs = pd.read_csv(w / "noise" / "runs.csv")
    assert list(runs["seed"]) == [0, 1, 2]
    # finished jobs are reused: a second call runs nothing
    again = invoke("noise", SMOKE, "--repeats", 3, "--workdir", w, "--jobs", 2)
    assert again.exit_code == 0 and again.stderr.count("(cached)") == 3
    assert nz.noise_level(load_case(SMOKE), w).n == 3
