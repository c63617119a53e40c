"""``--response NAME`` for `rkbcal noise` and `rkbcal validate` (issue 26): the headline of the noise printout
and the response validate tests, each in its own unit, from the same runs.

The synthetic backend (rkbcal.testing) prescribes a bulk density with known per-seed offsets (their sd is
known), which the real estimator reads back from the stand-in fill 0.7 % low, the same for every seed (so the
sd is recovered to about 1 %); validate's bulk density is the linear model of the optimize stage plus a known
model error, so its relative error against the lab's mean is known."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from scipy import stats

from rkbcal import testing
from rkbcal.case import load_case
from rkbcal.cli import main
from rkbcal.stages import noise as nz
from rkbcal.stages import optimize as opt
from rkbcal.stats import rsm
from rkbcal.stats.designs import Factor, central_composite

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "cases" / "smoke.toml"
UNKNOWN = "'density' is not a response of the rcm experiment; allowed: repose_angle, bulk_density"

OFFSETS = [0.0, 12.0, -12.0, 24.0, -24.0, 6.0, -6.0, 0.0]  # kg/m^3 per seed: sd 14.70
TRUE_SD = float(np.std(OFFSETS, ddof=1))
BULK = {"Intercept": 1000.0, "C": -500.0, "D": 400.0}  # kg/m^3, natural units: the optimize stage's model
LAB_BULK = [760.0, 770.0, 765.0]  # the lab's bulk densities: mean 765 kg/m^3
TARGET = 765.0
MODEL_ERROR = 15.0  # kg/m^3 the simulated bulk density lies above the model's prediction
READ = 0.015  # the stand-in fill reads 0.7 % low: a mean to 1.5 %


def bulk(c: float, d: float) -> float:
    return BULK["Intercept"] + BULK["C"] * c + BULK["D"] * d


class NoisyBulk(testing.SyntheticBackend):
    """The angle 22 deg + 0.3 per seed mod 3; the bulk density the model's + MODEL_ERROR + the seed's offset."""

    def respond(self, point, seed, params):
        c, d = point["static_friction_pp"], point["rolling_friction_pp"]
        return testing.Outcome(
            "ok",
            22.0 + 0.3 * (seed % 3),
            responses={"bulk_density": bulk(c, d) + MODEL_ERROR + OFFSETS[seed % len(OFFSETS)]},
            wall_time=0.01,
            cpu_time=0.01,
        )


class AngleOnly(testing.SyntheticBackend):
    """No fill written: the runs read no bulk density."""

    def respond(self, point, seed, params):
        return testing.Outcome("ok", 22.0 + 0.3 * seed)


def bulk_case(tmp_path: Path) -> Path:
    p = tmp_path / "bulk.toml"
    p.write_text(SMOKE.read_text().replace("[lab]\n", f"[lab]\nbulk_densities = {LAB_BULK}\n", 1))
    return p


def invoke(*args, backend=None):
    obj = {"backend": backend} if backend is not None else None
    return CliRunner().invoke(main, [str(a) for a in args], obj=obj)


def one_error_line(res) -> str:
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("rkbcal: error: "), res.stderr
    assert "Traceback" not in res.output
    return lines[0]


# --------------------------------------------------------------------------- noise


@pytest.fixture(scope="module")
def noised(tmp_path_factory):
    """noise --response bulk_density (8 seeds), then the same command without --response (all cached)."""
    root = tmp_path_factory.mktemp("noise")
    case = bulk_case(root)
    w = root / "w"
    backend = NoisyBulk()
    args = ("noise", case, "--repeats", 8, "--workdir", w, "--jobs", 1)
    head = invoke(*args, "--response", "bulk_density", backend=backend)
    assert head.exit_code == 0, head.output
    head_report = json.loads((w / "noise" / "noise.json").read_text())
    started = backend.started
    default = invoke(*args, backend=backend)
    assert default.exit_code == 0, default.output
    assert backend.started == started == 8  # the default ran nothing: the same jobs whatever the response
    default_report = json.loads((w / "noise" / "noise.json").read_text())
    return w, case, head, head_report, default, default_report


def test_noise_recovers_the_bulk_densitys_sd(noised):
    w, _, _, rep, *_ = noised
    h = rep["responses"]["bulk_density"]
    runs = pd.read_csv(w / "noise" / "runs.csv")
    assert list(runs["seed"]) == list(range(8))
    values = runs["bulk_density"].to_numpy(dtype=float)
    want = bulk(0.1338, 0.0308) + MODEL_ERROR + np.array(OFFSETS)  # smoke.toml's C and D defaults
    assert values == pytest.approx(want, rel=READ)
    assert h["values"] == pytest.approx(list(values)) and h["seeds"] == list(range(8))
    assert h["n"] == 8 and h["unit"] == "kg/m^3"
    assert h["sd"] == pytest.approx(np.std(values, ddof=1))
    assert h["sd_ci"] == pytest.approx(list(nz.sd_ci(h["sd"], 8)))
    # the prescribed per-seed sd: inside the chi-square CI, and read to a few percent (a near-constant bias)
    assert h["sd_ci"][0] < TRUE_SD < h["sd_ci"][1]
    assert h["sd"] == pytest.approx(TRUE_SD, rel=0.03)
    half = stats.t.ppf(0.975, 7) * h["sd"] / math.sqrt(8)
    assert h["mean_ci"] == pytest.approx([np.mean(values) - half, np.mean(values) + half])
    # the examples of --target-se in its unit: 2, 1, 0.5, 0.2 % of the mean, to 2 figures
    ex = h["repeats_for_target_se"]  # noise.json's keys are sorted: order them by the SE
    assert len(ex) == 4
    for se, f in zip(sorted(ex, key=float, reverse=True), (0.02, 0.01, 0.005, 0.002)):
        assert float(se) == pytest.approx(f * h["mean"], rel=0.05)
        assert ex[se] == math.ceil((h["sd"] / float(se)) ** 2)


def test_noise_json_stays_one_file(noised):
    """The top level is the angle's, as before (other code reads it); the headline is named beside it."""
    w, case, _, rep, _, default = noised
    assert rep["headline_response"] == "bulk_density" and "headline_response" not in default
    assert set(rep) == set(default) | {"headline_response"}
    angles = pd.read_csv(w / "noise" / "runs.csv")["repose_angle"].to_numpy(dtype=float)
    assert rep["sd"] == pytest.approx(np.std(angles, ddof=1)) and rep["angles"] == pytest.approx(list(angles))
    for key in ("sd", "sd_ci", "n", "mean", "angles", "repeats_for_target_se"):
        assert rep[key] == default[key], key
    assert rep["repeats_for_target_se"].keys() == {"0.5", "0.3", "0.22", "0.1"}
    # the stages read both: the angle's sd at the top, the bulk density's under responses
    c = load_case(case)
    assert nz.noise_level(c, w).sd == pytest.approx(rep["sd"])
    lv = nz.noise_level(c, w, response="bulk_density")
    assert lv.sd == pytest.approx(rep["responses"]["bulk_density"]["sd"]) and lv.unit == "kg/m^3"
    n, line = nz.choose_repeats(c, w, 5.0, response="bulk_density")
    assert n == math.ceil((lv.sd / 5.0) ** 2)
    assert f"sd {lv.sd:.3g} kg/m^3" in line and "(responses.bulk_density)" in line and " deg" not in line
    assert nz.choose_repeats(c, w, 0.3, response="repose_angle") == nz.choose_repeats(c, w, 0.3)


def test_noise_printout_heads_with_the_response_in_its_unit(noised):
    _, _, head, rep, default, _ = noised
    h = rep["responses"]["bulk_density"]
    lines = head.stdout.splitlines()
    assert lines[0].startswith("noise: case smoke, bulk_density (bulk density of the settled fill), 8 valid of 8 runs")
    assert lines[1].startswith("bulk_density: ") and lines[1].endswith(" kg/m^3")
    assert lines[2].startswith(f"mean {h['mean']:.5g} kg/m^3, 95 % CI ")
    assert lines[3].startswith(f"per-run sd {h['sd']:.3g} kg/m^3, 95 % CI {h['sd_ci'][0]:.3g}..{h['sd_ci'][1]:.3g}")
    assert not any(" deg" in ln for ln in lines[:4])
    # the angle follows in one line, in its own unit
    assert lines[4].startswith("angle of repose (") and f"per-run sd {rep['sd']:.3g} deg" in lines[4]
    assert "repeats per point for a target SE of bulk_density: SE " in head.stdout
    assert f"SE {next(iter(h['repeats_for_target_se']))} kg/m^3" in head.stdout
    # without --response: the angle's printout, with the bulk density's line among the others
    d = default.stdout.splitlines()
    assert d[0] == f"noise: case smoke, 8 valid of 8 runs (seeds 0..7) at {lines[0].split(' at ', 1)[1]}"
    assert d[1].startswith("angles (") and d[2].startswith(f"mean {rep['mean']:.4g} deg")
    assert any(ln.startswith("bulk density of the settled fill: mean ") for ln in d)
    assert "repeats per point for --target-se: SE 0.5 deg: " in default.stdout


def test_noise_of_a_response_no_run_read_is_one_line(tmp_path):
    w = tmp_path / "w"
    args = ("noise", SMOKE, "--repeats", 3, "--workdir", w, "--jobs", 1, "--quiet", "--response", "bulk_density")
    line = one_error_line(invoke(*args, backend=AngleOnly()))
    assert "0 of 3 valid runs read bulk_density; allowed: at least 2 for an sd" in line and "--response" in line
    assert not (w / "noise" / "noise.json").exists()


@pytest.mark.parametrize("command", ["noise", "validate"])
def test_an_unknown_response_is_one_line(command, tmp_path):
    w = tmp_path / "w"
    backend = NoisyBulk()
    args = [command, SMOKE, "--workdir", w, "--response", "density", *(["--repeats", 2] if command == "noise" else [])]
    line = one_error_line(invoke(*args, backend=backend))
    assert "--response" in line and UNKNOWN in line
    assert backend.started == 0 and not w.exists()  # refused before W is made


# --------------------------------------------------------------------------- validate

# the CCD region: coded y = 740 - 50 xC + 16 xD, 674..806 kg/m^3 over the box (tests/test_response_stages.py)
REGION = [Factor("C", "static_friction_pp", 0.5, 0.7), Factor("D", "rolling_friction_pp", 0.06, 0.14)]


def linear_model() -> rsm.QuadraticModel:
    d = central_composite(REGION, center_points=2)
    d["bulk_density"] = [bulk(c, dd) for c, dd in zip(d["C"], d["D"])]
    d.loc[d.index[d["kind"] == "center"], "bulk_density"] += [-0.5, 0.5]
    return rsm.fit_quadratic(d, REGION, response="bulk_density")


def optimized_workdir(root: Path) -> Path:
    """W with the bulk density's CCD model and its optimum at the lab's 765 kg/m^3 (W/optimize-bulk_density)."""
    w = root / "W"
    (w / "ccd-bulk_density").mkdir(parents=True)
    (w / "ccd-bulk_density" / "model.json").write_text(json.dumps(linear_model().to_dict()))
    (w / "case.toml").write_text(bulk_case(root).read_text())
    opt.optimize(w, seeds=1, iterations=100, plots=False, response="bulk_density")
    return w


@pytest.fixture(scope="module")
def validated(tmp_path_factory):
    w = optimized_workdir(tmp_path_factory.mktemp("validate"))
    backend = NoisyBulk()
    res = invoke(
        "validate", "--workdir", w, "--repeats", 8, "--no-render", "--jobs", 1, "--response", "bulk_density",
        backend=backend,
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    return w, res, backend


def test_validate_tests_the_bulk_density_against_the_lab_mean(validated):
    w, res, backend = validated
    assert backend.started == 8
    d = w / "validate-bulk_density"
    assert not (w / "validate" / "summary.csv").exists()  # (W/validate holds the command's stage.log)
    rec = pd.read_csv(w / "optimize-bulk_density" / "summary.csv").set_index("algorithm").loc["recommended"]
    runs = pd.read_csv(d / "runs.csv")
    assert (runs["C"] == rec["C"]).all() and (runs["D"] == rec["D"]).all() and list(runs["seed"]) == list(range(8))
    x = runs["bulk_density"].to_numpy(dtype=float)
    s = pd.read_csv(d / "summary.csv").iloc[0]
    assert s["response"] == "bulk_density" and s["unit"] == "kg/m^3"
    assert not any("repose_angle" in c for c in s.index) and "margin_deg" not in s.index
    assert s["predicted_bulk_density"] == pytest.approx(TARGET, abs=1e-6)  # the optimum of the model
    assert s["target_bulk_density"] == TARGET == s["measured_mean"]
    # the runs: the model's 765 + the model error + the seed offsets (mean 0), read 0.7 % low
    assert s["mean_bulk_density"] == pytest.approx(np.mean(x)) and np.mean(x) == pytest.approx(
        TARGET + MODEL_ERROR, rel=READ
    )
    assert s["sd_bulk_density"] == pytest.approx(np.std(x, ddof=1))
    # the relative error against the lab's mean, with its CI, and the tests, recomputed with scipy
    half = stats.t.ppf(0.975, 7) * np.std(x, ddof=1) / math.sqrt(8)
    assert s["relative_error_signed_percent"] == pytest.approx(100 * (np.mean(x) - TARGET) / TARGET)
    assert s["relative_error_ci_low_percent"] == pytest.approx(100 * (np.mean(x) - half - TARGET) / TARGET)
    assert s["relative_error_ci_high_percent"] == pytest.approx(100 * (np.mean(x) + half - TARGET) / TARGET)
    assert s["relative_error"] == pytest.approx(abs(np.mean(x) - TARGET) / TARGET)
    assert 0.5 < s["relative_error_signed_percent"] < 2.0  # the 15 kg/m^3 model error: +1.96 %, read -0.7 %
    one = stats.ttest_1samp(x, TARGET)
    assert s["onesample_t"] == pytest.approx(one.statistic) and s["onesample_p"] == pytest.approx(one.pvalue)
    welch = stats.ttest_ind(x, LAB_BULK, equal_var=False)
    assert s["welch_t"] == pytest.approx(welch.statistic) and s["welch_p"] == pytest.approx(welch.pvalue)
    assert s["n_lab"] == 3 and s["margin"] == pytest.approx(0.01 * TARGET)
    lower = stats.ttest_1samp(x, TARGET * 0.99, alternative="greater").pvalue
    upper = stats.ttest_1samp(x, TARGET * 1.01, alternative="less").pvalue
    assert s["tost_p"] == pytest.approx(max(lower, upper)) and s["tost_verdict"] == "not shown"
    report = json.loads((d / "validate.json").read_text())
    assert report["response"] == "bulk_density" and report["unit"] == "kg/m^3"
    assert report["target_bulk_density"] == TARGET and report["lab_readings"] == LAB_BULK
    # the angle is one of the other responses now, against the lab's angle
    others = pd.read_csv(d / "responses.csv")
    assert list(others["response"]) == ["repose_angle"] and others["unit"].iloc[0] == "deg"
    assert others["target"].iloc[0] == load_case(w / "case.toml").lab.repose_angle_mean


def test_validate_printout_is_in_the_responses_unit(validated):
    w, res, _ = validated
    s = pd.read_csv(w / "validate-bulk_density" / "summary.csv").iloc[0]
    lines = res.stdout.splitlines()
    assert lines[0].startswith("validate: bulk_density, measured (") and lines[0].endswith(
        "765 kg/m^3; 8 simulation(s)"
    )
    assert lines[1].startswith(f"recommended (C={s['C']:.5g}, D={s['D']:.5g}): RSM 765 kg/m^3; simulated mean ")
    assert f"relative error {s['relative_error_signed_percent']:+.2f} %" in lines[2]
    assert "one-sample t-test vs 765 kg/m^3" in res.stdout and "TOST ±1 % (±7.65 kg/m^3) vs 765 kg/m^3" in res.stdout
    head = [ln for ln in lines if not ln.startswith(("recommended: repose_angle", "note:", "files:"))]
    assert not any(" deg" in ln or "°" in ln for ln in head), head
    assert any(ln.startswith("recommended: repose_angle mean ") and " deg " in ln for ln in lines)
    assert "validate-bulk_density/" in lines[-1]


def test_validate_of_another_response_says_what_is_missing(tmp_path):
    # no W/optimize-bulk_density: the folder and the command that makes it
    w = tmp_path / "W"
    w.mkdir()
    (w / "case.toml").write_text(bulk_case(tmp_path).read_text())
    line = one_error_line(invoke("validate", "--workdir", w, "--response", "bulk_density"))
    assert "optimize-bulk_density/summary.csv: missing; allowed: run `rkbcal optimize --response bulk_density`" in line
    # no lab bulk density: the [lab] field, before W is made
    w2 = tmp_path / "W2"
    line = one_error_line(invoke("validate", SMOKE, "--workdir", w2, "--set", "C=0.1", "--response", "bulk_density"))
    assert "lab.bulk_densities: missing measured bulk density" in line and "or --target" in line
    assert not w2.exists()
    # a --target outside the response's range
    line = one_error_line(
        invoke("validate", SMOKE, "--workdir", w2, "--set", "C=0.1", "--response", "bulk_density", "--target", 3e4)
    )
    assert "--target: value 30000.0 is out of range; allowed: a bulk_density in (0, 20000) kg/m^3" in line
    assert not w2.exists()
    # the angle's range is the angle's, as before
    line = one_error_line(invoke("validate", SMOKE, "--workdir", w2, "--set", "C=0.1", "--target", 765))
    assert "allowed: an angle in (0, 90) deg" in line


def test_validate_refuses_an_optimum_of_another_target(validated):
    w, *_ = validated
    line = one_error_line(invoke("validate", "--workdir", w, "--response", "bulk_density", "--target", 780))
    assert "stale: optimised for a target of 765 kg/m^3 but this validation's target is 780 kg/m^3" in line
    assert "`rkbcal validate --response bulk_density --target 765`" in line


def test_validate_target_se_of_the_bulk_density(noised, tmp_path):
    """--target-se with --response: the repeats from the bulk density's measured sd, in kg/m^3."""
    w, case, _, rep, *_ = noised
    sd = rep["responses"]["bulk_density"]["sd"]
    backend = NoisyBulk()
    args = ["validate", case, "--workdir", w, "--set", "C=0.1", "--no-render", "--jobs", 1]
    args += ["--response", "bulk_density"]
    res = invoke(*args, "--target-se", 12, backend=backend)
    assert res.exit_code == 0, res.output
    n = max(2, math.ceil((sd / 12) ** 2))
    assert f"validate: repeats {n} per point = ceil((sd {sd:.3g} / target SE 12)^2), floor 2" in res.stdout
    assert f"noise from sd {sd:.3g} kg/m^3" in res.stdout and "(responses.bulk_density)" in res.stdout
    assert backend.started == n and len(pd.read_csv(w / "validate-bulk_density" / "runs.csv")) == n
    # with no noise measured: one line naming the response, before W is made (the case's run.noise_sd is
    # the angle's, not the bulk density's)
    stated = tmp_path / "stated.toml"
    stated.write_text(Path(case).read_text().replace("[run]\n", "[run]\nnoise_sd = 1.0\n", 1))
    line = one_error_line(invoke(args[0], stated, "--workdir", tmp_path / "W", *args[4:], "--target-se", 12))
    assert "value 12 kg/m^3 needs the per-run sd of bulk_density, and none is known" in line
    assert not (tmp_path / "W").exists()
    # the default on the same W: the angle, into W/validate, in deg
    res = invoke(*args[:-2], "--repeats", 2, backend=backend)
    assert res.exit_code == 0, res.output
    assert res.stdout.startswith("validate: measured (") and " deg, " in res.stdout.splitlines()[0]
    assert (w / "validate" / "summary.csv").is_file()
    assert "mean_repose_angle" in pd.read_csv(w / "validate" / "summary.csv").columns


def test_validate_at_calibrates_point_for_the_bulk_density(tmp_path):
    """--point calibrate: the point calibrate chose, its prediction and target of the bulk density when it
    had one (a calibration against both responses), checked as the angle's are."""
    w = tmp_path / "W"
    (w / "calibrate").mkdir(parents=True)
    (w / "case.toml").write_text(bulk_case(tmp_path).read_text())
    row = {"status": "converged", "factors": "C,D", "C": 0.55, "D": 0.1, "predicted_repose_angle": 22.0}
    row.update({"measured_repose_angle": 22.1, "predicted_bulk_density": 771.0, "measured_bulk_density": 765.0})
    pd.DataFrame([row]).to_csv(w / "calibrate" / "summary.csv", index=False)
    backend = NoisyBulk()
    args = ["validate", "--workdir", w, "--point", "calibrate", "--response", "bulk_density", "--no-render"]
    res = invoke(*args, "--repeats", 2, "--jobs", 1, backend=backend)
    assert res.exit_code == 0, res.output
    s = pd.read_csv(w / "validate-bulk_density" / "summary.csv").iloc[0]
    assert s["label"] == "calibrate" and s["predicted_bulk_density"] == 771.0 and s["target_bulk_density"] == TARGET
    assert "calibrate (C=0.55, D=0.1): RSM 771 kg/m^3" in res.stdout
    line = one_error_line(invoke(*args, "--target", 700, backend=backend))
    assert "stale: calibrated for a target of 765 kg/m^3 but this validation's target is 700 kg/m^3" in line
    assert backend.started == 2


def test_screen_target_se_of_the_bulk_density(noised):
    """--target-se with --response on a stage of the chain: the same rule as validate's (cli.common.stage_repeats)."""
    w, case, _, rep, *_ = noised
    sd = rep["responses"]["bulk_density"]["sd"]
    backend = NoisyBulk()
    args = ("screen", case, "--workdir", w, "--response", "bulk_density", "--target-se", 20, "--jobs", 1)
    res = invoke(*args, backend=backend)
    assert res.exit_code == 0, res.output
    n = max(1, math.ceil((sd / 20) ** 2))
    assert f"screen: repeats {n} per point = ceil((sd {sd:.3g} / target SE 20)^2)" in res.stdout
    assert f"noise from sd {sd:.3g} kg/m^3" in res.stdout
    assert len(pd.read_csv(w / "screen-bulk_density" / "runs.csv")) == 13 * n
