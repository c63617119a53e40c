"""Stages `optimize` and `validate` (paper 3.3.2, Table 7, Eq. 3, Figures 12-13)."""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from scipy import stats

from rkbcal import render
from rkbcal.cli import main
from rkbcal.errors import InputError
from rkbcal.stages import optimize as opt
from rkbcal.stages import validate as val
from rkbcal.stats import rsm
from rkbcal.stats import surface as rs
from rkbcal.stats.designs import Factor, central_composite

ROOT = Path(__file__).resolve().parent.parent
TABLE6 = ROOT / "tests" / "data" / "paper" / "table6.csv"
RKB = ROOT / "cases" / "rkb.toml"
SMOKE = ROOT / "cases" / "smoke.toml"
CD = [Factor("C", "static_friction_pp", 0.1, 0.16), Factor("D", "rolling_friction_pp", 0.02, 0.04)]
TARGET = 22.1
LAB = [21.6, 22.5, 21.8, 22.6, 21.7, 22.4]  # the lab readings of RKB_BAND
# cases/rkb.toml with the band measurand and six lab readings (the earlier [lab] of cases/rkb.toml), so that
# these tests reach the Welch tests, and read SyntheticBackend's lattice cones by the band fit (within EST)
RKB_BAND = RKB.read_text().split("\n[lab]\n")[0] + (
    f'\n[lab]\nmeasurand = "band"\nreadings_source = "measured"\nrepose_angle_mean = 22.1\nrepose_angles = {LAB}\n'
)
EST = 0.2  # deg: the estimator reads SyntheticBackend's lattice cones 0.04-0.12 deg low


def eq4(c, d):
    """The paper's Eq. 4, coded units."""
    return 21.88 + 1.36 * c + 0.5015 * d - 0.1125 * c * d + 0.1396 * c**2 + 0.5569 * d**2


def table6_model() -> rsm.QuadraticModel:
    return rsm.fit_quadratic(pd.read_csv(TABLE6), CD)


def make_workdir(
    tmp_path: Path, case: Path = RKB, model: rsm.QuadraticModel | None = None, case_text: str | None = None
) -> Path:
    w = tmp_path / "W"
    (w / "ccd").mkdir(parents=True)
    (w / "ccd" / "model.json").write_text(json.dumps((model or table6_model()).to_dict()))
    default = RKB_BAND if case == RKB else case.read_text()
    (w / "case.toml").write_text(case_text if case_text is not None else default)
    return w


def invoke(*args, backend=None):
    """The CLI; with ``backend``, runs of --backend local go to it (cli.common.injected_backend)."""
    obj = {"backend": backend} if backend is not None else None
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False, obj=obj)


def one_error_line(result) -> str:
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("rkbcal: error: ")
    assert "Traceback" not in result.output
    return lines[0]


@pytest.fixture(scope="module")
def optimized(tmp_path_factory):
    """optimize on the Table 6 model (the paper's Eq. 4) with the measured 22.1 deg."""
    w = make_workdir(tmp_path_factory.mktemp("opt"))
    return w, opt.optimize(w)


# --------------------------------------------------------------------------- the objective and its level set


def test_table6_fit_is_the_papers_eq4():
    m = table6_model()
    c = m.coefficients
    assert c["Intercept"] == pytest.approx(21.88, abs=0.01)
    assert c["C"] == pytest.approx(1.36, abs=0.01) and c["D"] == pytest.approx(0.5015, abs=0.001)
    assert c["C:D"] == pytest.approx(-0.1125, abs=1e-4) and c["C^2"] == pytest.approx(0.1396, abs=0.001)
    assert c["D^2"] == pytest.approx(0.5569, abs=0.005)  # Table 6's rounding of the axial levels


def test_surface_and_objective_agree_with_the_model():
    m = table6_model()
    s = rs.Surface.from_model(m)
    rng = np.random.default_rng(1)
    Xc = rng.uniform(-1.5, 1.5, (200, 2))
    np.testing.assert_allclose(s.coded(Xc), m.predict_coded(Xc), rtol=0, atol=1e-12)
    X = s.to_natural(Xc)
    np.testing.assert_allclose(s.natural(X), m.predict(X), rtol=0, atol=1e-12)
    np.testing.assert_allclose(s.coded(Xc), eq4(Xc[:, 0], Xc[:, 1]), atol=0.02)  # Eq. 4 as printed
    re = rs.relative_error_objective(s, TARGET)(X)
    np.testing.assert_allclose(re, np.abs(m.predict(X) - TARGET) / TARGET, atol=1e-15)
    # exact roots along an axis
    for x in Xc[:20]:
        for i in (0, 1):
            for r in s.axis_roots(x, i, TARGET):
                y = x.copy()
                y[i] = r
                assert s.coded(y)[0] == pytest.approx(TARGET, abs=1e-10)


def test_region_is_the_factorial_box_by_default_and_axial_on_request():
    lm_alpha = math.sqrt(2)
    m = table6_model()
    f = opt.make_region(m, "factorial", lm_alpha)
    np.testing.assert_allclose(f.low, [0.1, 0.02])
    np.testing.assert_allclose(f.high, [0.16, 0.04])
    a = opt.make_region(m, "axial", lm_alpha)
    np.testing.assert_allclose(a.low, [0.13 - 0.03 * lm_alpha, 0.03 - 0.01 * lm_alpha])
    with pytest.raises(InputError, match="unknown region"):
        opt.make_region(m, "sphere", lm_alpha)


def test_solution_curve_of_eq4_predicts_the_target_everywhere():
    m = table6_model()
    region = opt.make_region(m, "factorial", math.sqrt(2))
    sols = rs.surface_solution_set(m, region, TARGET)
    assert len(sols) > 100 and sols["branch"].nunique() == 1
    pred = m.predict(sols[["C", "D"]].to_numpy())  # independent of the stage's own column
    assert np.all(np.abs(pred - TARGET) <= 0.01)
    assert np.max(np.abs(pred - TARGET)) < 1e-9
    assert np.all((sols["C"] >= 0.1 - 1e-12) & (sols["C"] <= 0.16 + 1e-12))
    assert np.all((sols["D"] >= 0.02 - 1e-12) & (sols["D"] <= 0.04 + 1e-12))
    # the curve crosses the whole D range; at D = 0.02 it is the paper's GWO answer (C 0.1333)
    assert sols["D"].min() == pytest.approx(0.02, abs=1e-12) and sols["D"].max() == pytest.approx(0.04, abs=1e-12)
    at_low = sols.loc[sols["D"].idxmin(), "C"]
    assert at_low == pytest.approx(0.1333, abs=2e-4)
    # ordered along the branch: consecutive points are close
    step = np.hypot(np.diff(sols["C_coded"]), np.diff(sols["D_coded"]))
    assert step.max() < 0.05


def test_one_and_three_factor_solution_sets():
    # k = 1: y = 20 + 2x + x^2 (coded); y = 21 at x = -1 + sqrt(2) only, inside [-1, 1]
    f1 = [Factor("C", "static_friction_pp", 0.1, 0.3)]
    x = np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
    m1 = rsm.fit_quadratic(pd.DataFrame({"C_coded": x, "repose_angle": 20 + 2 * x + x**2}), f1)
    s1 = rs.surface_solution_set(m1, opt.make_region(m1, "factorial", 1.0), 21.0)
    assert len(s1) == 1 and s1["C_coded"].iloc[0] == pytest.approx(math.sqrt(2) - 1, abs=1e-10)
    # k = 3: a CCD of a known quadratic, level set sampled
    f3 = [
        Factor("C", "static_friction_pp", 0.1, 0.3),
        Factor("D", "rolling_friction_pp", 0.02, 0.06),
        Factor("F", "static_friction_pw", 0.2, 0.6),
    ]
    d = central_composite(f3, center_points=3)
    xc = d[["C_coded", "D_coded", "F_coded"]].to_numpy()
    d["repose_angle"] = 25 + 2 * xc[:, 0] + xc[:, 1] - 0.5 * xc[:, 2] + 0.3 * xc[:, 0] * xc[:, 1] + 0.4 * xc[:, 2] ** 2
    m3 = rsm.fit_quadratic(d, f3)
    s3 = rs.surface_solution_set(m3, opt.make_region(m3, "factorial", 1.68), 26.0)
    assert len(s3) > 100
    pred = m3.predict(s3[["C", "D", "F"]].to_numpy())
    assert np.max(np.abs(pred - 26.0)) < 1e-9
    assert np.all(np.abs(s3[["C_coded", "D_coded", "F_coded"]].to_numpy()) <= 1 + 1e-12)


# --------------------------------------------------------------------------- the stage on Eq. 4


def test_both_algorithms_reach_re_below_1e6_on_eq4(optimized):
    w, out = optimized
    s = pd.read_csv(w / "optimize" / "summary.csv")
    assert list(s["algorithm"]) == ["gwo", "fpa", "recommended"]
    for col in ("algorithm", "C", "D", "predicted_repose_angle", "relative_error", "iterations_to_1e-6", "rule"):
        assert col in s.columns
    algo = s[s["algorithm"] != "recommended"].set_index("algorithm")
    assert (algo["relative_error"] < 1e-6).all()
    assert algo["iterations_to_1e-6"].notna().all() and (algo["iterations_to_1e-6"] <= 1000).all()
    assert (algo["seeds_reaching_1e-6"] >= 1).all()
    # in coded units (the default) every seed of both algorithms gets there
    assert (algo["seeds_reaching_1e-6"] == 5).all()
    # the spread over seeds is reported and is large: the optimum is not identifiable
    assert algo.loc["gwo", "D_max"] - algo.loc["gwo", "D_min"] > 0.005
    m = table6_model()
    np.testing.assert_allclose(m.predict(algo[["C", "D"]].to_numpy()), algo["predicted_repose_angle"], atol=1e-12)


def test_history_is_per_algorithm_seed_and_iteration(optimized):
    w, out = optimized
    h = pd.read_csv(w / "optimize" / "history.csv")
    assert list(h.columns) == ["algorithm", "seed", "iteration", "best_relative_error"]
    assert len(h) == 2 * 5 * 1000
    for (_, _), g in h.groupby(["algorithm", "seed"]):
        assert list(g["iteration"]) == list(range(1, 1001))
        assert np.all(np.diff(g["best_relative_error"]) <= 0)
    s = out.summary.set_index("algorithm")
    for name in ("gwo", "fpa"):
        g = h[(h["algorithm"] == name) & (h["seed"] == s.loc[name, "seed"])]
        first = int(g.loc[g["best_relative_error"] < 1e-6, "iteration"].min())
        assert first == s.loc[name, "iterations_to_1e-6"]


def test_solutions_file_and_recommended_point(optimized):
    w, out = optimized
    sols = pd.read_csv(w / "optimize" / "solutions.csv")
    pred = table6_model().predict(sols[["C", "D"]].to_numpy())
    assert np.all(np.abs(pred - TARGET) <= 0.01)
    rec_rows = sols[sols["recommended"]]
    assert len(rec_rows) == 1
    rec = rec_rows.iloc[0]
    # the rule: nearest the centre in coded units, over the whole curve
    assert rec["distance_coded"] <= sols["distance_coded"].min() + 1e-12
    assert rec["distance_coded"] == pytest.approx(math.hypot(rec["C_coded"], rec["D_coded"]))
    s = pd.read_csv(w / "optimize" / "summary.csv").set_index("algorithm")
    assert s.loc["recommended", "C"] == pytest.approx(rec["C"]) and s.loc["recommended", "D"] == pytest.approx(rec["D"])
    assert "closest to the region centre in coded units" in s.loc["recommended", "rule"]
    # close to the paper's FPA answer (0.1338, 0.0308), which happens to lie near the centre
    assert rec["C"] == pytest.approx(0.1341, abs=5e-4) and rec["D"] == pytest.approx(0.0305, abs=5e-4)
    # the perpendicular from the centre meets the curve there: gradient parallel to the position
    g = rs.Surface.from_model(table6_model()).grad_coded([rec["C_coded"], rec["D_coded"]])
    cross = g[0] * rec["D_coded"] - g[1] * rec["C_coded"]
    assert abs(cross) < 1e-6


def test_figures_and_report_are_written(optimized):
    w, out = optimized
    for name in ("convergence.png", "surface.png"):
        data = (w / "optimize" / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    report = json.loads((w / "optimize" / "optimize.json").read_text())
    assert report["recommended"]["rule"] == opt.RULE
    assert report["region"]["kind"] == "factorial"
    lo, hi = report["solutions"]["span"]["D"]
    assert lo == pytest.approx(0.02) and hi == pytest.approx(0.04)
    assert not list((w / "optimize").glob(".*.tmp"))


def test_optimize_is_reproducible(optimized, tmp_path):
    w, out = optimized
    again = opt.optimize(make_workdir(tmp_path), seeds=5)
    cols = ["C", "D", "relative_error", "iterations_to_1e-6"]
    pd.testing.assert_frame_equal(again.summary[cols], out.summary[cols])


def test_axial_region_reaches_past_the_factorial_box(tmp_path):
    w = make_workdir(tmp_path)
    out = opt.optimize(w, region="axial", seeds=2, iterations=300)
    lo, _ = out.span["D"]
    assert lo < 0.02 - 1e-3  # the axial box goes down to 0.03 - 0.01 * sqrt(2)
    assert np.all(np.abs(out.solutions["predicted_repose_angle"] - TARGET) <= 0.01)


# --------------------------------------------------------------------------- bad input


def test_no_solution_in_region_is_one_line_and_writes_nothing(tmp_path):
    text = RKB_BAND.replace("repose_angle_mean = 22.1", "repose_angle_mean = 40.0")
    text = text.replace("repose_angles = [21.6, 22.5, 21.8, 22.6, 21.7, 22.4]", "repose_angles = []")
    w = make_workdir(tmp_path, case_text=text)
    line = one_error_line(invoke("optimize", "--workdir", w))
    assert "no parameter combination in the factorial region predicts 40 deg" in line
    assert "closest: C=0.16, D=0.04" in line and "RE " in line
    assert not (w / "optimize").exists()


def test_missing_model_is_one_line(tmp_path):
    w = make_workdir(tmp_path)
    (w / "ccd" / "model.json").unlink()
    line = one_error_line(invoke("optimize", "--workdir", w))
    assert "model.json" in line and "rkbcal ccd" in line


def test_broken_model_is_one_line(tmp_path):
    w = make_workdir(tmp_path)
    (w / "ccd" / "model.json").write_text('{"kind": "quadratic_rsm"}')
    line = one_error_line(invoke("optimize", "--workdir", w))
    assert "not a quadratic response-surface model" in line


def test_missing_measured_angle_is_one_line(tmp_path):
    text = RKB_BAND
    text = text.replace("repose_angle_mean = 22.1", "").replace(
        "repose_angles = [21.6, 22.5, 21.8, 22.6, 21.7, 22.4]", ""
    )
    w = make_workdir(tmp_path, case_text=text)
    line = one_error_line(invoke("optimize", "--workdir", w))
    assert "missing measured repose angle" in line


def test_validate_without_optimize_is_one_line(tmp_path):
    w = make_workdir(tmp_path)
    line = one_error_line(invoke("validate", "--workdir", w))
    assert "summary.csv" in line and "rkbcal optimize" in line


def test_validate_refuses_a_stale_summary(optimized, tmp_path):
    w, _ = optimized
    w2 = tmp_path / "W2"
    shutil.copytree(w, w2)
    (w2 / "case.toml").write_text(
        (w2 / "case.toml").read_text().replace("repose_angle_mean = 22.1", "repose_angle_mean = 22.5")
    )
    line = one_error_line(invoke("validate", "--workdir", w2))
    assert "stale" in line and "22.1" in line
    w3 = tmp_path / "W3"
    shutil.copytree(w, w3)
    model = json.loads((w3 / "ccd" / "model.json").read_text())
    model["coefficients"]["coded"]["Intercept"] += 0.0  # same numbers, new bytes
    (w3 / "ccd" / "model.json").write_text(json.dumps(model, indent=1))
    line = one_error_line(invoke("validate", "--workdir", w3))
    assert "stale" in line and "model.json" in line
    bad = invoke("validate", "--workdir", w, "--point", "nope")  # click's own usage error, also exit 2
    assert bad.exit_code == 2 and "'nope' is not one of" in bad.stderr


# --------------------------------------------------------------------------- validation statistics


def test_statistics_match_scipy_on_hand_made_data():
    sim = [21.4, 22.9, 22.2, 21.7, 23.0]
    lab = [21.6, 22.5, 21.8, 22.6, 21.7, 22.4]
    st = val.validation_statistics(sim, lab, 22.1, alpha=0.05)
    assert st["n_valid"] == 5 and st["n_lab"] == 6
    assert st["mean_repose_angle"] == pytest.approx(np.mean(sim))
    assert st["sd_repose_angle"] == pytest.approx(np.std(sim, ddof=1))
    assert st["relative_error"] == pytest.approx(abs(np.mean(sim) - 22.1) / 22.1)
    assert st["relative_error_percent"] == pytest.approx(100 * st["relative_error"])
    w = stats.ttest_ind(sim, lab, equal_var=False)
    assert st["welch_t"] == pytest.approx(w.statistic) and st["welch_p"] == pytest.approx(w.pvalue)
    va, vb = np.var(sim, ddof=1) / 5, np.var(lab, ddof=1) / 6
    assert st["welch_df"] == pytest.approx((va + vb) ** 2 / (va**2 / 4 + vb**2 / 5))
    one = stats.ttest_1samp(sim, 22.1)
    assert st["onesample_t"] == pytest.approx(one.statistic) and st["onesample_p"] == pytest.approx(one.pvalue)
    assert st["onesample_df"] == 4
    assert st["welch_verdict"] == f"no significant difference at alpha=0.05 (p={w.pvalue:.3g})"
    assert st["verdict"].startswith("Welch vs lab readings: no significant difference")


def test_statistics_flag_a_real_difference_and_the_paper_numbers():
    st = val.validation_statistics([24.0, 24.4, 23.8, 24.2], [21.6, 22.5, 21.8, 22.6, 21.7, 22.4], 22.1)
    assert st["welch_p"] < 0.001 and st["welch_verdict"].startswith("significant difference at alpha=0.05")
    # the paper's FPA check: simulated 21.9 against 22.1 is RE 0.90 %
    st = val.validation_statistics([21.9], [], 22.1)
    assert st["relative_error_percent"] == pytest.approx(0.905, abs=1e-3)


def test_statistics_with_too_few_runs_or_readings():
    one = val.validation_statistics([22.3], [21.6, 22.5], 22.1)
    assert one["n_valid"] == 1 and math.isnan(one["sd_repose_angle"])
    assert math.isnan(one["onesample_p"]) and math.isnan(one["welch_p"])
    assert "at least 2 valid runs" in one["onesample_verdict"] and "only 1 valid run" in one["verdict"]
    nolab = val.validation_statistics([22.3, 21.9, 22.0], [], 22.1)
    assert math.isnan(nolab["welch_p"]) and "0 lab reading(s)" in nolab["welch_verdict"]
    assert nolab["onesample_p"] == pytest.approx(stats.ttest_1samp([22.3, 21.9, 22.0], 22.1).pvalue)
    assert nolab["verdict"].startswith("one-sample vs measured mean")
    none = val.validation_statistics([], [21.6, 22.5], 22.1)
    assert none["verdict"] == "no valid runs" and math.isnan(none["mean_repose_angle"])
    flat = val.validation_statistics([22.0, 22.0, 22.0], [21.6, 22.5], 22.1)
    assert "undetermined" in flat["onesample_verdict"] or flat["onesample_p"] < 1e-6


# --------------------------------------------------------------------------- the pile picture


def cone_dump(path: Path, angle: float = 30.0, r: float = 0.0028) -> Path:
    """A lattice of spheres filling a cone of the given flank angle, as a LIGGGHTS text dump."""
    rng = np.random.default_rng(0)
    base = 0.07
    height = base * math.tan(math.radians(angle))
    g = np.arange(-base, base + 1e-9, 2 * r)
    zs = np.arange(r, height, 2 * r)
    X, Y, Z = np.meshgrid(g, g, zs, indexing="ij")
    x, y, z = X.ravel(), Y.ravel(), Z.ravel()
    keep = z + r <= height - np.hypot(x, y) * math.tan(math.radians(angle)) + r
    x, y, z = x[keep] + rng.normal(0, 2e-4, keep.sum()), y[keep], z[keep]
    n = len(x)
    lines = [
        "ITEM: TIMESTEP",
        "100",
        "ITEM: NUMBER OF ATOMS",
        str(n),
        "ITEM: BOX BOUNDS ff ff ff",
        "-0.2 0.2",
        "-0.2 0.2",
        "0 0.2",
        "ITEM: ATOMS id type mol x y z vx vy vz radius",
    ]
    lines += [f"{i + 1} 1 {i + 1} {x[i]:.6g} {y[i]:.6g} {z[i]:.6g} 0 0 0 {r}" for i in range(n)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_side_profile_reproduces_repose_angle(tmp_path):
    from rkbcal import pile

    dump = cone_dump(tmp_path / "cone.dump")
    atoms = pile.read_dump(dump).atoms
    prof = render.side_profile(atoms)
    official = pile.repose_angle(atoms)
    assert {f.side for f in prof.flanks} == {"left", "right"}
    for f in prof.flanks:
        ref = next(x for x in official.flanks if x.view == 0 and x.side == f.side)
        assert f.angle == pytest.approx(ref.angle)
        drawn = math.degrees(math.atan(abs((f.h[1] - f.h[0]) / (f.s[1] - f.s[0]))))
        assert drawn == pytest.approx(ref.angle, abs=1e-6)  # the drawn line is the fitted one
        assert 20 < f.angle < 40


def test_pile_figure_matplotlib_fallback(tmp_path):
    dump = cone_dump(tmp_path / "cone.dump")
    res = render.pile_figure([render.PilePanel(dump, "cone", 22.1)] * 2, tmp_path / "p.png", use_pyvista=False)
    assert res.backend == "matplotlib" and res.path.read_bytes()[:4] == b"\x89PNG"


def test_pile_figure_pyvista(tmp_path):
    pytest.importorskip("pyvista")
    dump = cone_dump(tmp_path / "cone.dump")
    res = render.pile_figure([render.PilePanel(dump, "cone", 22.1)], tmp_path / "p.png")
    assert res.backend == "pyvista", res.notes
    assert res.path.read_bytes()[:4] == b"\x89PNG" and not list(tmp_path.glob(".*.tmp"))


# --------------------------------------------------------------------------- end to end


def test_ccd_results_then_optimize_end_to_end(tmp_path):
    w = tmp_path / "W"
    r = invoke("ccd", "--workdir", w, RKB, "--results", TABLE6)
    assert r.exit_code == 0, r.output
    r = invoke("optimize", "--workdir", w)
    assert r.exit_code == 0, r.output
    assert "recommended: C=0.134" in r.output and "rule: closest to the region centre" in r.output
    s = pd.read_csv(w / "optimize" / "summary.csv").set_index("algorithm")
    assert (s.loc[["gwo", "fpa"], "relative_error"] < 1e-6).all()
    sols = pd.read_csv(w / "optimize" / "solutions.csv")
    m = rsm.QuadraticModel.from_dict(json.loads((w / "ccd" / "model.json").read_text()))
    assert np.all(np.abs(m.predict(sols[["C", "D"]].to_numpy()) - TARGET) <= 0.01)


@pytest.mark.liggghts
def test_validate_smoke_on_liggghts(tmp_path):
    """Optimize on the Table 6 model inside a smoke-case W, then 2 real runs at the recommended point."""
    w = make_workdir(tmp_path, case=SMOKE)
    r = invoke("optimize", "--workdir", w, "--optimizer-seeds", 2, "--iterations", 200)
    assert r.exit_code == 0, r.output
    r = invoke("validate", "--workdir", w, "--repeats", 2, "--jobs", 2, "--quiet")
    assert r.exit_code == 0, r.output
    runs = pd.read_csv(w / "validate" / "runs.csv")
    assert len(runs) == 2 and list(runs["seed"]) == [0, 1] and set(runs["label"]) == {"recommended"}
    rec = pd.read_csv(w / "optimize" / "summary.csv").set_index("algorithm").loc["recommended"]
    assert np.allclose(runs["C"], rec["C"]) and np.allclose(runs["D"], rec["D"])
    s = pd.read_csv(w / "validate" / "summary.csv")
    assert len(s) == 1
    row = s.iloc[0]
    ok = runs[runs["status"] == "ok"]["repose_angle"].to_numpy()
    assert row["n_valid"] == len(ok) >= 1
    assert row["mean_repose_angle"] == pytest.approx(ok.mean())
    assert row["relative_error"] == pytest.approx(abs(ok.mean() - 22.1) / 22.1)
    if len(ok) == 2:
        lab = [21.6, 22.5, 21.8, 22.6, 21.7, 22.4]
        assert row["welch_p"] == pytest.approx(stats.ttest_ind(ok, lab, equal_var=False).pvalue)
        assert row["onesample_p"] == pytest.approx(stats.ttest_1samp(ok, 22.1).pvalue)
    assert "verdict (paper's t-test): " in r.output and "equivalence: " in r.output
    assert row["tost_verdict"] in ("equivalent within ±1 %", "not shown")
    assert (w / "validate" / "pile.png").read_bytes()[:4] == b"\x89PNG"
    # a second validate is all cached: no engine needed, same numbers
    again = invoke("validate", "--workdir", w, "--repeats", 2, "--quiet", "--no-render")
    assert again.exit_code == 0
    assert pd.read_csv(w / "validate" / "summary.csv").iloc[0]["mean_repose_angle"] == pytest.approx(
        row["mean_repose_angle"]
    )


def test_natural_search_space_reproduces_table7_ordering(tmp_path):
    # in natural units GWO's steps are badly scaled (C ~ 0.1, D ~ 0.03) and it is slow,
    # as in the paper's Table 7 (FPA 36, GWO 840 iterations to RE < 1e-6)
    w = make_workdir(tmp_path)
    s = opt.optimize(w, space="natural", plots=False).summary.set_index("algorithm")
    assert (s["space"] == "natural").all()
    assert s.loc["fpa", "iterations_to_1e-6_median"] < s.loc["gwo", "iterations_to_1e-6_median"]
    assert s.loc["gwo", "iterations_to_1e-6_median"] > 500


def test_coded_search_space_reports_natural_units(tmp_path):
    w = make_workdir(tmp_path)
    out = opt.optimize(w, space="coded", seeds=3, iterations=400)
    s = out.summary.set_index("algorithm")
    assert (s["space"] == "coded").all()
    assert (s.loc[["gwo", "fpa"], "relative_error"] < 1e-6).all()
    assert np.all((s["C"] >= 0.1) & (s["C"] <= 0.16) & (s["D"] >= 0.02) & (s["D"] <= 0.04))
    np.testing.assert_allclose(table6_model().predict(s[["C", "D"]].to_numpy()), TARGET, atol=TARGET * 1e-6)
    with pytest.raises(InputError, match="unknown space"):
        opt.optimize(w, space="polar")


# ---------------------------------------------------------------- --target, unreachable targets, TOST (issue 12)
def test_optimize_target_option_replaces_the_lab_angle(tmp_path):
    w = make_workdir(tmp_path)
    res = invoke("optimize", "--workdir", w, "--target", "22.5", "--optimizer-seeds", 2, "--iterations", 100)
    assert res.exit_code == 0, res.output
    assert "target 22.5 deg (--target)" in res.output
    summary = pd.read_csv(w / "optimize" / "summary.csv")
    rec = summary[summary["algorithm"] == "recommended"].iloc[0]
    assert rec["target_repose_angle"] == 22.5 and rec["target_source"] == "--target"
    c, d = rs.Surface.from_model(table6_model()).to_coded([[rec["C"], rec["D"]]])[0]
    assert eq4(c, d) == pytest.approx(22.5, abs=0.02)  # Table 6's fit is Eq. 4 to its printed digits
    # validate against the lab angle now refuses the summary, and says how to match it
    line = one_error_line(invoke("validate", "--workdir", w, "--no-render"))
    assert "stale" in line and "--target 22.5" in line


def test_unreachable_target_names_the_range_and_the_stationary_value(tmp_path):
    w = make_workdir(tmp_path)
    line = one_error_line(invoke("optimize", "--workdir", w, "--target", "15"))
    # Eq. 4 is convex (B = [[0.1396, -0.05625], [-0.05625, 0.5569]] is positive definite):
    # its minimum is at x = -B^-1 b / 2
    B = np.array([[0.1396, -0.05625], [-0.05625, 0.5569]])
    xs = -0.5 * np.linalg.solve(B, [1.36, 0.5015])
    ys = eq4(*xs)
    lo = min(eq4(c, d) for c in np.linspace(-1, 1, 201) for d in np.linspace(-1, 1, 201))
    assert "no parameter combination in the factorial region predicts 15 deg" in line
    assert f"predicts {lo:.4g}.." in line
    assert "convex with its minimum" in line and "outside the box" in line
    assert abs(float(line.split("convex with its minimum ")[1].split(" deg")[0]) - ys) < 0.02
    assert "nothing written" in line and not (w / "optimize").exists()


def test_validate_reports_ci_tost_and_power_with_a_synthetic_engine(optimized, tmp_path):
    from rkbcal import testing

    w0, _ = optimized
    w = tmp_path / "W"
    shutil.copytree(w0, w)
    offsets = [0.0, 0.1, -0.1, 0.05, -0.05, 0.02, -0.02, 0.0]
    fake = testing.SyntheticBackend(lambda point, seed: 22.1 + offsets[seed % 8])
    res = invoke("validate", "--workdir", w, "--repeats", 8, "--no-render", "--jobs", 1, backend=fake)
    assert res.exit_code == 0, res.output
    assert fake.started == 8
    s = pd.read_csv(w / "validate" / "summary.csv").iloc[0]
    runs = pd.read_csv(w / "validate" / "runs.csv")
    assert list(runs["seed"]) == list(range(8)) and (runs["status"] == "ok").all()
    # the angles are what the estimator measured on the backend's piles: the responses, read a little low
    x = runs["repose_angle"].to_numpy(dtype=float)
    assert x == pytest.approx(22.1 + np.array(offsets), abs=EST)
    # the stage's statistics on those angles, recomputed with scipy
    half = stats.t.ppf(0.975, 7) * np.std(x, ddof=1) / math.sqrt(8)
    assert s["n_valid"] == 8 and s["mean_repose_angle"] == pytest.approx(np.mean(x))
    assert s["mean_ci_low"] == pytest.approx(np.mean(x) - half) and s["mean_ci_high"] == pytest.approx(
        np.mean(x) + half
    )
    assert s["relative_error"] == pytest.approx(abs(np.mean(x) - TARGET) / TARGET)
    one = stats.ttest_1samp(x, TARGET)
    assert s["onesample_t"] == pytest.approx(one.statistic) and s["onesample_p"] == pytest.approx(one.pvalue)
    welch = stats.ttest_ind(x, LAB, equal_var=False)
    assert s["welch_t"] == pytest.approx(welch.statistic) and s["welch_p"] == pytest.approx(welch.pvalue)
    margin = 0.01 * TARGET
    lower = stats.ttest_1samp(x, TARGET - margin, alternative="greater").pvalue
    upper = stats.ttest_1samp(x, TARGET + margin, alternative="less").pvalue
    assert s["tost_p_lower"] == pytest.approx(lower) and s["tost_p_upper"] == pytest.approx(upper)
    assert s["tost_p"] == pytest.approx(max(lower, upper)) and s["tost_p"] < 0.05
    wl = stats.ttest_ind(x, np.asarray(LAB) - margin, equal_var=False, alternative="greater").pvalue
    wu = stats.ttest_ind(x, np.asarray(LAB) + margin, equal_var=False, alternative="less").pvalue
    assert s["tost_welch_p"] == pytest.approx(max(wl, wu))
    assert s["tost_verdict"] == "equivalent within ±1 %"
    assert math.isfinite(s["tost_welch_p"]) and math.isfinite(s["welch_power_margin"])
    assert "equivalence: equivalent within ±1 %" in res.output and "95 % CI" in res.output
    info = json.loads((w / "validate" / "validate.json").read_text())
    assert info["margin_percent"] == 1.0 and info["equivalence"]["points"]["recommended"]["tost_verdict"]
    # 3 noisy runs at a stated run.noise_sd of 1.2 deg: too few to decide, and how many it needs
    text = re.sub(r"\nnoise_sd = [0-9.]+\n", "\n", (w / "case.toml").read_text())  # cases/rkb.toml's own 1.01
    (w / "case.toml").write_text(text.replace("[run]\n", "[run]\nnoise_sd = 1.2\n", 1))
    fake = testing.SyntheticBackend(lambda point, seed: 22.1 + [1.0, -1.3, 0.4][seed % 3])
    w2 = tmp_path / "W2"
    shutil.copytree(w, w2)
    shutil.rmtree(w2 / "jobs")
    res = invoke("validate", "--workdir", w2, "--repeats", 3, "--no-render", "--jobs", 1, backend=fake)
    assert res.exit_code == 0, res.output
    assert (
        "not shown: too few runs to decide" in res.output and f"{val.tost_sample_size(1.2, 0.221)} runs" in res.output
    )
    # --target-se picks the repeats from run.noise_sd and says so; --margin widens the TOST
    res = invoke(
        "validate", "--workdir", w2, "--target-se", "0.6", "--margin", "5", "--no-render", "--jobs", 1, backend=fake
    )
    assert res.exit_code == 0, res.output
    assert "validate: repeats 4 per point = ceil((sd 1.2 / target SE 0.6)^2), floor 2" in res.output
    assert "case run.noise_sd" in res.output and "TOST ±5 %" in res.output
    assert fake.started == 4  # the first 3 seeds' jobs were reused


def test_validate_a_given_set_at_fresh_seeds(tmp_path):
    """--set: a published set (the paper's C, D) through the deck, the other factors at the case defaults."""
    from rkbcal import testing

    w = tmp_path / "W"

    def response(point, seed):  # 20 deg + 10 per unit C + 50 per unit D, + a seed offset
        return 20.0 + 10.0 * point["static_friction_pp"] + 50.0 * point["rolling_friction_pp"] + 0.1 * (seed % 2)

    fake = testing.SyntheticBackend(response)
    args = ["--set", "C=0.1338", "--set", "rolling_friction_pp=0.0308", "--repeats", 4, "--first-seed", 10]
    res = invoke("validate", SMOKE, "--workdir", w, *args, "--no-render", "--jobs", 1, backend=fake)
    assert res.exit_code == 0, res.output
    assert fake.started == 4
    runs = pd.read_csv(w / "validate" / "runs.csv")
    assert runs["seed"].tolist() == [10, 11, 12, 13] and (runs["label"] == "set").all()
    assert (runs["C"] == 0.1338).all() and (runs["D"] == 0.0308).all()
    for job in runs["job_id"]:  # the others stay at the case defaults (smoke.toml: A 0.3, F 0.405)
        point = json.loads((w / "jobs" / job / "params.json").read_text())["point"]
        assert point["poisson_bean"] == 0.3 and point["static_friction_pw"] == 0.405
        assert point["static_friction_pp"] == 0.1338 and point["rolling_friction_pp"] == 0.0308
    truth = 20.0 + 1.338 + 1.54 + 0.05  # mean of the 4 seeds' responses
    s = pd.read_csv(w / "validate" / "summary.csv").iloc[0]
    assert s["label"] == "set" and truth - EST < s["mean_repose_angle"] < truth
    assert math.isnan(s["predicted_repose_angle"])
    assert json.loads((w / "validate" / "validate.json").read_text())["point"] == "set"
    assert "set (C=0.1338, D=0.0308): RSM - deg" in res.output


@pytest.mark.parametrize(
    "args, words",
    [
        (["--set", "Z=0.2"], ["unknown factor 'Z'", "static_friction_pp"]),
        (["--set", "C=-0.1"], ["static_friction_pp", "-0.1"]),
        (["--set", "C=abc"], ["'abc'", "not a finite number"]),
        (["--set", "C=0.2", "--set", "static_friction_pp=0.3"], ["given twice"]),
        (["--set", "C=0.2", "--set", "C=0.3"], ["given twice"]),
        (["--set", "C=0.2", "--point", "gwo"], ["--point gwo", "one of them"]),
    ],
)
def test_validate_set_refuses_bad_points_in_one_line(tmp_path, args, words):
    from rkbcal import testing

    fake = testing.SyntheticBackend(lambda point, seed: 22.0)
    line = one_error_line(invoke("validate", SMOKE, "--workdir", tmp_path / "W", *args, backend=fake))
    assert all(w in line for w in words), line
    assert "--set" in line or "static_friction_pp" in line
    assert fake.started == 0 and not (tmp_path / "W" / "validate").exists()
