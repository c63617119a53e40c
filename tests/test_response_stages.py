"""``--response NAME`` for ascent, optimize and study (issue 26): the stages after the screen analyse any
response of the runs, each into its own folder, against the lab's mean of it.

The synthetic backend (rkbcal.testing) prescribes a bulk density linear in C and D, with the sign of D opposite
to the angle's, so the bulk density's steepest descent is known (C up, D down, where the angle's goes C down);
the optimize tests fit their surface to exactly linear CCD data, so the recommended point -- the point of the
level line nearest the region centre in coded units -- is known in closed form."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from rkbcal import experiments, testing
from rkbcal.case import load_case
from rkbcal.cli import main
from rkbcal.errors import InputError
from rkbcal.run.runner import Runner
from rkbcal.run.workdir import check_target
from rkbcal.stages import optimize as opt
from rkbcal.stages import study as st
from rkbcal.stages.ascent import ascent
from rkbcal.stages.screen import screen
from rkbcal.stats import rsm
from rkbcal.stats.designs import Factor, central_composite

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "cases" / "smoke.toml"
UNKNOWN = r"'density' is not a response of the rcm experiment; allowed: repose_angle, bulk_density"

# the prescribed responses, natural units: the angle (deg) and the bulk density (kg/m^3)
ANGLE = {"Intercept": 18.0, "C": 30.0, "D": 20.0}
BULK = {"Intercept": 1000.0, "C": -500.0, "D": 400.0}
LAB_BULK = [760.0, 770.0, 765.0]  # the lab's bulk densities: mean 765 kg/m^3
TARGET = 765.0


def bulk(c: float, d: float) -> float:
    return BULK["Intercept"] + BULK["C"] * c + BULK["D"] * d


class TwoResponses(testing.SyntheticBackend):
    def respond(self, point, seed, params):
        c, d = point["static_friction_pp"], point["rolling_friction_pp"]
        return testing.Outcome(
            "ok",
            ANGLE["Intercept"] + ANGLE["C"] * c + ANGLE["D"] * d,
            responses={"bulk_density": bulk(c, d)},
            wall_time=0.01,
            cpu_time=0.01,
        )


def bulk_case_text() -> str:
    return SMOKE.read_text().replace("[lab]\n", f"[lab]\nbulk_densities = {LAB_BULK}\n", 1)


def invoke(*args, backend=None):
    obj = {"backend": backend} if backend is not None else None
    return CliRunner().invoke(main, [str(a) for a in args], obj=obj)


def one_error_line(res) -> str:
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("rkbcal: error: "), res.output
    return lines[0]


# --------------------------------------------------------------------------- ascent


@pytest.fixture(scope="module")
def walked(tmp_path_factory):
    """screen (the angle), screen --response bulk_density (no run), ascent --response bulk_density (4 steps)."""
    root = tmp_path_factory.mktemp("walk")
    case = root / "bulk.toml"
    case.write_text(bulk_case_text())
    w = root / "w"
    backend = TwoResponses()
    runner = Runner(w, backend=backend)
    screen(w, case, runner=runner, repeats=1)
    screened = screen(w, runner=runner, repeats=1, response="bulk_density")
    before = backend.started
    walk = ascent(w, runner=runner, repeats=1, steps=4, response="bulk_density")
    return w, screened, walk, backend, backend.started - before


def test_ascent_walks_the_bulk_densitys_own_model_toward_its_lab_mean(walked):
    w, screened, walk, _, new_runs = walked
    case = load_case(w / "case.toml")
    c0, d0 = case.factor("C"), case.factor("D")
    centre = bulk(0.5 * (c0.low + c0.high), 0.5 * (d0.low + d0.high))  # 848 kg/m^3 at C 0.4, D 0.12
    assert centre > TARGET and walk.sign == -1  # the first-order model predicts above 765: descent
    assert walk.response == "bulk_density" and walk.unit == "kg/m^3" and walk.measured == pytest.approx(TARGET)
    assert walk.symbols == ["C", "D"] and walk.base == "C"  # |b_C| = 500 x 0.3 = 150 > |b_D| = 400 x 0.1 = 40
    path = walk.path
    # the steps follow W/screen-bulk_density's coefficients (not W/screen's, whose C is positive): C moves
    # +0.5 coded per step (the base factor, descent of a negative coefficient), D -0.5 b_D / |b_C|
    eff = pd.read_csv(w / "screen-bulk_density" / "effects.csv").set_index("symbol")["coefficient"]
    assert eff["C"] < 0 < eff["D"]
    assert pd.read_csv(w / "screen" / "effects.csv").set_index("symbol")["coefficient"]["C"] > 0
    steps = np.diff(path[["C_coded", "D_coded"]].to_numpy(), axis=0)
    assert steps[:, 0] == pytest.approx([0.5] * 3, abs=1e-12)
    assert steps[:, 1] == pytest.approx([-0.5 * eff["D"] / abs(eff["C"])] * 3, abs=1e-12)
    # ... which is the prescribed slope ratio, to the stand-in fill's 3 % reading of the density
    assert steps[0, 1] == pytest.approx(-0.5 * 40.0 / 150.0, rel=0.1)
    assert list(path["C"]) == pytest.approx([0.4, 0.55, 0.7, 0.85])
    # the path's response: the stand-in's bulk density, within 3 % of the prescribed one
    want = np.array([bulk(c, d) for c, d in zip(path["C"], path["D"])])
    assert np.all(np.abs(path["bulk_density"].to_numpy() / want - 1) < 0.03)
    # the prescribed 848, 768, 687, 607: step 1 is within 0.4 % of 765, the others 7 % or more off
    assert walk.best_point == 2 and walk.best_angle == pytest.approx(path.loc[1, "bulk_density"])
    assert walk.best_relative_error == pytest.approx(abs(path.loc[1, "bulk_density"] - TARGET) / TARGET)
    region = walk.region.set_index("symbol")
    assert (region.loc["C", "low"], region.loc["C", "high"]) == pytest.approx((0.4, 0.7))
    assert (region.loc["D", "low"], region.loc["D", "high"]) == pytest.approx((path["D"].iloc[2], 0.12))
    assert new_runs == 3  # the start is the screen's centre run; the runs hold both responses
    assert not (w / "ascent" / "region.csv").exists()  # the angle's ascent is not touched


def test_ascent_files_of_another_response(walked):
    w, *_ = walked
    d = w / "ascent-bulk_density"
    path = pd.read_csv(d / "path.csv")
    assert {"bulk_density", "bulk_density_sd", "n", "relative_error", "best"} <= set(path.columns)
    assert "repose_angle" not in path.columns
    s = json.loads((d / "summary.json").read_text())
    assert s["response"] == "bulk_density" and s["unit"] == "kg/m^3"
    assert s["measured_bulk_density"] == pytest.approx(TARGET) and "measured_repose_angle" not in s
    assert s["best_bulk_density"] == pytest.approx(path.loc[path["best"], "bulk_density"].iloc[0])
    assert list(pd.read_csv(d / "region.csv")["symbol"]) == ["C", "D"]


def test_cli_ascent_prints_the_response_and_its_unit(walked):
    w, _, walk, backend, _ = walked
    started = backend.started
    res = invoke(
        "ascent", "--workdir", w, "--repeats", 1, "--steps", 4, "--response", "bulk_density", "--quiet", backend=backend
    )
    assert res.exit_code == 0, res.output
    assert backend.started == started  # every run cached
    out = res.stdout
    assert "steepest descent of the first-order model of bulk_density" in out
    header = next(line for line in out.splitlines() if line.lstrip().startswith("point"))
    assert header.split()[-3:] == ["bulk_density", "RE", "%"] and "RPA" not in header
    assert f"best: point 2, bulk_density {walk.best_angle:.4g} kg/m^3 vs measured 765 " in out
    assert "files: " in out and "ascent-bulk_density/" in out


def test_ascent_of_a_response_the_lab_did_not_measure_is_one_line(tmp_path):
    """cases/smoke.toml has no lab bulk density: no target, said before anything is read or run."""
    with pytest.raises(InputError, match=r"lab\.bulk_densities: missing measured bulk density; allowed: "):
        ascent(tmp_path / "w", SMOKE, response="bulk_density")
    line = one_error_line(invoke("ascent", SMOKE, "--workdir", tmp_path / "w2", "--response", "bulk_density"))
    assert "lab.bulk_densities" in line and "lab.bulk_density_mean" in line and "kg/m^3" in line
    assert not (tmp_path / "w2").exists()  # refused before W is made


def test_ascent_of_another_response_needs_its_screen(tmp_path):
    w = tmp_path / "w"
    (w).mkdir()
    (w / "case.toml").write_text(bulk_case_text())
    line = one_error_line(invoke("ascent", "--workdir", w, "--response", "bulk_density"))
    assert "screen-bulk_density/effects.csv: missing" in line
    assert "run `rkbcal screen --response bulk_density` first" in line


def test_ascent_of_external_bulk_densities(tmp_path):
    """--results with a bulk_density column: the steps are the file's points, nothing is simulated, and the
    best step is the one nearest the lab's 765 kg/m^3."""
    csv = tmp_path / "path.csv"
    cs, ds = [0.4, 0.55, 0.7, 0.85], [0.12, 0.11, 0.10, 0.09]
    pd.DataFrame({"C": cs, "D": ds, "bulk_density": [bulk(c, d) for c, d in zip(cs, ds)]}).to_csv(csv, index=False)
    case = tmp_path / "bulk.toml"
    case.write_text(bulk_case_text())
    w = tmp_path / "w"
    out = ascent(w, case, results=csv, results_convention="liggghts", factors="C,D", response="bulk_density")
    assert list(out.path["bulk_density"]) == pytest.approx([848.0, 769.0, 690.0, 611.0])
    assert out.best_point == 2 and out.best_relative_error == pytest.approx(4.0 / 765.0)
    assert list(out.region["low"]) == pytest.approx([0.4, 0.10]) and list(out.region["high"]) == pytest.approx(
        [0.7, 0.12]
    )
    assert not (w / "jobs").exists() or not any((w / "jobs").iterdir())
    assert (w / "ascent-bulk_density" / "path.csv").is_file() and not (w / "ascent").exists()


# --------------------------------------------------------------------------- optimize

# the CCD region of the optimize tests: coded y = 740 - 50 xC + 16 xD, 674..806 kg/m^3 over the box
REGION = [Factor("C", "static_friction_pp", 0.5, 0.7), Factor("D", "rolling_friction_pp", 0.06, 0.14)]


def linear_model(response: str = "bulk_density") -> rsm.QuadraticModel:
    """The quadratic fitted to a rotatable CCD of the exactly linear bulk density; the two centre runs are
    740 -/+ 0.5 (pure error for the statistics; their mean, all the fit sees of them, is exact)."""
    d = central_composite(REGION, center_points=2)
    d[response] = [bulk(c, dd) for c, dd in zip(d["C"], d["D"])]
    centre = d.index[d["kind"] == "center"]
    d.loc[centre, response] += [-0.5, 0.5]
    return rsm.fit_quadratic(d, REGION, response=response)


def closest_on_level(target: float) -> dict[str, float]:
    """The point of y = target nearest the region centre in coded units: (target - 740) b / |b|^2."""
    b = np.array([-50.0, 16.0])
    x = (target - 740.0) * b / (b @ b)
    return {"C": 0.6 + 0.1 * x[0], "D": 0.10 + 0.04 * x[1]}


def model_workdir(tmp_path: Path, case_text: str | None = None, model: rsm.QuadraticModel | None = None) -> Path:
    w = tmp_path / "W"
    (w / "ccd-bulk_density").mkdir(parents=True)
    (w / "ccd-bulk_density" / "model.json").write_text(json.dumps((model or linear_model()).to_dict()))
    (w / "case.toml").write_text(case_text if case_text is not None else bulk_case_text())
    return w


@pytest.fixture(scope="module")
def optimized(tmp_path_factory):
    w = model_workdir(tmp_path_factory.mktemp("opt"))
    return w, opt.optimize(w, seeds=2, iterations=200, plots=False, response="bulk_density")


def test_optimize_recommends_the_closest_point_of_the_bulk_densitys_level_line(optimized):
    w, out = optimized
    assert out.response == "bulk_density" and out.unit == "kg/m^3" and out.target == pytest.approx(TARGET)
    want = closest_on_level(TARGET)  # C 0.554644, D 0.105806
    assert out.recommended == pytest.approx(want, abs=1e-7)
    assert bulk(want["C"], want["D"]) == pytest.approx(TARGET, abs=1e-9)
    # the level line 500 C - 400 D = 235 crosses the box from D = 0.06 to 0.14: one branch
    assert out.n_branches == 1
    lo, hi = out.span["D"]
    assert lo == pytest.approx(0.06, abs=1e-9) and hi == pytest.approx(0.14, abs=1e-9)
    assert out.span["C"] == pytest.approx(((235 + 400 * 0.06) / 500, (235 + 400 * 0.14) / 500), abs=1e-9)
    # every optimiser's best point lies on the same line
    s = out.summary.set_index("algorithm")
    for name in ("gwo", "fpa"):
        assert bulk(s.loc[name, "C"], s.loc[name, "D"]) == pytest.approx(TARGET, rel=1e-4)
    assert "files" in {f.name for f in dataclasses.fields(out)} and not hasattr(out, "paths")


def test_optimize_files_of_another_response(optimized):
    w, out = optimized
    d = w / "optimize-bulk_density"
    assert out.files["summary"] == d / "summary.csv" and not (w / "optimize").exists()
    s = pd.read_csv(d / "summary.csv").set_index("algorithm")
    assert {"predicted_bulk_density", "measured_bulk_density", "target_bulk_density"} <= set(s.columns)
    assert not any("repose_angle" in c for c in s.columns)
    assert s.loc["recommended", "predicted_bulk_density"] == pytest.approx(TARGET, abs=1e-6)
    assert s.loc["recommended", "target_bulk_density"] == TARGET and s.loc["recommended", "target_source"] == "lab"
    sols = pd.read_csv(d / "solutions.csv")
    assert "predicted_bulk_density" in sols.columns and "predicted_repose_angle" not in sols.columns
    assert np.all(np.abs(np.array([bulk(c, dd) for c, dd in zip(sols["C"], sols["D"])]) - TARGET) < 1e-6)
    report = json.loads((d / "optimize.json").read_text())
    assert report["response"] == "bulk_density" and report["unit"] == "kg/m^3"
    assert report["target_bulk_density"] == TARGET and report["recommended"]["predicted_bulk_density"] == (
        pytest.approx(TARGET, abs=1e-6)
    )
    assert report["model"].endswith("ccd-bulk_density/model.json")


def test_cli_optimize_target_in_the_responses_unit(tmp_path):
    """--target 780 is a bulk density (an angle's range would refuse it); the lines say kg/m^3, not deg."""
    w = model_workdir(tmp_path)
    res = invoke(
        "optimize", "--workdir", w, "--response", "bulk_density", "--target", 780, "--optimizer-seeds", 1,
        "--iterations", 50,
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    out = res.stdout
    assert out.startswith("optimize: target 780 kg/m^3 (--target), of bulk_density; factorial box")
    assert "solutions: " in out and "points with predicted bulk_density = 780 kg/m^3 in the region" in out
    assert " deg" not in out and "optimize-bulk_density/" in out
    rec = pd.read_csv(w / "optimize-bulk_density" / "summary.csv").set_index("algorithm").loc["recommended"]
    want = closest_on_level(780.0)
    assert (rec["C"], rec["D"]) == pytest.approx((want["C"], want["D"]), abs=1e-7)
    assert rec["target_source"] == "--target"
    res = invoke(
        "optimize", "--workdir", w, "--response", "bulk_density", "--json", "--optimizer-seeds", 1, "--iterations", 50
    )
    assert res.exit_code == 0, res.output
    got = json.loads(res.stdout)
    assert got["response"] == "bulk_density" and got["files"]["summary"].endswith("optimize-bulk_density/summary.csv")


def test_optimize_target_range_is_the_responses(tmp_path):
    bd = experiments.get("rcm").response("bulk_density")
    assert check_target(765, response=bd) == 765.0 and check_target(95.5, response=bd) == 95.5
    for bad in (0, -765.0, 20000.0, math.inf, math.nan, True, "765"):
        with pytest.raises(
            InputError, match=r"--target: value .* out of range; allowed: a bulk_density in \(0, 20000\) kg/m\^3"
        ):
            check_target(bad, response=bd)
    with pytest.raises(InputError, match=r"allowed: an angle in \(0, 90\) deg"):
        check_target(765)  # the angle's range, as before
    w = model_workdir(tmp_path)
    line = one_error_line(invoke("optimize", "--workdir", w, "--response", "bulk_density", "--target", -5))
    assert "--target: value -5.0 is out of range; allowed: a bulk_density in (0, 20000) kg/m^3" in line
    assert not (w / "optimize-bulk_density").exists()


def test_optimize_unreachable_bulk_density_says_its_unit(tmp_path):
    w = model_workdir(tmp_path)
    line = one_error_line(invoke("optimize", "--workdir", w, "--response", "bulk_density", "--target", 900))
    assert "no parameter combination in the factorial region predicts 900 kg/m^3" in line
    assert "(the model predicts 674..806 kg/m^3 over the box)" in line and "predicting 806 kg/m^3" in line
    assert " deg" not in line and "nothing written" in line


def test_optimize_of_a_response_without_a_lab_mean_or_its_model(tmp_path):
    w = model_workdir(tmp_path, SMOKE.read_text())  # no lab bulk density
    line = one_error_line(invoke("optimize", "--workdir", w, "--response", "bulk_density"))
    assert "lab.bulk_densities: missing measured bulk density" in line and "or --target" in line
    res = invoke("optimize", "--workdir", w, "--response", "bulk_density", "--target", 765, "--optimizer-seeds", 1)
    assert res.exit_code == 0, res.output
    # the angle's model is W/ccd's, which this W has not
    line = one_error_line(invoke("optimize", "--workdir", w))
    assert "ccd/model.json: missing; allowed: run `rkbcal ccd` first" in line
    # a bulk_density folder holding the angle's model is refused
    (w / "ccd-bulk_density" / "model.json").write_text(json.dumps(linear_model("repose_angle").to_dict()))
    line = one_error_line(invoke("optimize", "--workdir", w, "--response", "bulk_density", "--target", 765))
    assert "a model of repose_angle, not of bulk_density" in line
    w2 = tmp_path / "w2"
    (w2).mkdir()
    (w2 / "case.toml").write_text(bulk_case_text())
    line = one_error_line(invoke("optimize", "--workdir", w2, "--response", "bulk_density"))
    assert "ccd-bulk_density/model.json: missing; allowed: run `rkbcal ccd --response bulk_density` first" in line


# --------------------------------------------------------------------------- study, and unknown names


def test_study_refuses_the_bulk_density_in_one_line(tmp_path):
    """The bulk density is read from the fill before the lift: neither the lift speed nor the moment after it
    can change it, so the study refuses it (naming what it takes) before anything runs."""
    with pytest.raises(InputError, match=r"--response: value 'bulk_density' is not a response the study analyses"):
        st.study(tmp_path / "w", SMOKE, runner=Runner(tmp_path / "w", backend=TwoResponses()), response="bulk_density")
    w = tmp_path / "w"
    assert not (w / "jobs").exists() or not any((w / "jobs").iterdir())
    assert not (w / "study").exists()
    line = one_error_line(invoke("study", SMOKE, "--workdir", tmp_path / "w2", "--response", "bulk_density"))
    assert "before the lift" in line and line.endswith("allowed: repose_angle")
    assert not (tmp_path / "w2").exists()  # refused before W is made


@pytest.mark.parametrize("command", ["ascent", "optimize", "study"])
def test_an_unknown_response_is_the_experiments_one_line(command, tmp_path):
    w = tmp_path / "w"
    w.mkdir()
    (w / "case.toml").write_text(SMOKE.read_text())
    args = [command, *([SMOKE] if command == "study" else []), "--workdir", w, "--response", "density"]
    line = one_error_line(invoke(*args))
    assert "--response" in line and UNKNOWN.replace("\\", "") in line
    assert not (w / "jobs").exists()


def test_ccd_of_another_response_takes_its_own_ascents_region(walked):
    """`ccd --response bulk_density` after `ascent --response bulk_density`: the CCD is centred on the bulk
    density's own region (W/ascent-bulk_density/region.csv), not the angle's (there is none in this W)."""
    from rkbcal.stages.ccd import ccd

    w, _screened, walk, backend, _ = walked
    out = ccd(w, runner=Runner(w, backend=backend), repeats=1, response="bulk_density")
    region = walk.region.set_index("symbol")
    got = {r.symbol: (r.low, r.high) for r in out.region.itertuples()}
    assert got["C"] == pytest.approx((region.loc["C", "low"], region.loc["C", "high"]))
    assert got["D"] == pytest.approx((region.loc["D", "low"], region.loc["D", "high"]))
    assert any("ascent-bulk_density" in n for n in out.notes)
    assert (w / "ccd-bulk_density" / "model.json").is_file() and not (w / "ccd" / "model.json").exists()
