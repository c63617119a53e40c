"""Screening ANOVA (paper Table 4) and quadratic RSM (paper Eq. 4) against the paper's data.

Fixtures in tests/data/paper/ (natural units, columns by symbol, ``repose_angle``):

* ``table3.csv`` -- Table 3 exactly as printed.
* ``table3_corrected.csv`` -- Table 3 with two corrections, the data Table 4
  was computed from:
    - run 9, A: 0.4 -> 0.2.  As printed, A is at 0.4 in 7 of the 12 factorial
      runs, so it is not a Plackett-Burman column; flipping run 9 is the only
      single change that makes A balanced and orthogonal to B..H.
    - run 7, RPA: 48.3 -> 48.5.  With A fixed, the published SS of all eight
      factors differ from ours by exactly 0.2 x (run 7's +-1 row) / 12 in the
      coefficients, i.e. Table 4 used 48.5.
  With both, every SS, F and p of Table 4 reproduces to the printed digits.
* ``table5.csv`` -- steepest ascent (Table 5).
* ``table6.csv`` -- CCD (Table 6): coded columns as printed (alpha = 1.414)
  and natural values as printed (3 decimals: 0.088 for 0.13 - 1.414*0.03).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rkbcal.errors import InputError
from rkbcal.plots import pareto_chart, surface_contour
from rkbcal.stats.designs import PAPER_FACTORS, Factor, central_composite, coded_to_natural
from rkbcal.stats.rsm import (
    QuadraticModel,
    eval_polynomial,
    fit_quadratic,
    main_effects_anova,
    min_points_quadratic,
    significant,
)

DATA = Path(__file__).parent / "data" / "paper"
SYMBOLS = list("ABCDEFGH")
CCD_REGION = [Factor("C", "static_friction_pp", 0.1, 0.16), Factor("D", "rolling_friction_pp", 0.02, 0.04)]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

# Table 4 as published: SS (= MS, 1 df), F, p.
TABLE4 = {
    "A": (24.28, 1.48, 0.3110),
    "B": (11.35, 0.6910, 0.4668),
    "C": (921.03, 56.07, 0.0049),
    "D": (221.28, 13.47, 0.0350),
    "E": (6.06, 0.3692, 0.5864),
    "F": (0.1951, 0.0119, 0.9201),
    "G": (1.42, 0.0865, 0.7878),
    "H": (4.24, 0.2579, 0.6465),
}


@pytest.fixture(scope="module")
def table3():
    return pd.read_csv(DATA / "table3_corrected.csv")


@pytest.fixture(scope="module")
def screening(table3):
    return main_effects_anova(table3, SYMBOLS)


@pytest.fixture(scope="module")
def table6():
    return pd.read_csv(DATA / "table6.csv")


@pytest.fixture(scope="module")
def ccd_model(table6):
    # Coded fit on Table 6's printed coded columns (alpha = 1.414), coding
    # region C 0.1-0.16, D 0.02-0.04 (factorial +-1 = these low/high).
    return fit_quadratic(table6, CCD_REGION)


# ----------------------------------------------------------------- screening (Table 4)


def test_table4_reproduced(screening):
    a = screening.anova
    for s, (ss, f, p) in TABLE4.items():
        assert a.loc[s, "sum_sq"] == pytest.approx(ss, rel=0.01, abs=0.05), s
        assert a.loc[s, "F"] == pytest.approx(f, rel=0.01), s
        assert a.loc[s, "p"] == pytest.approx(p, abs=5e-4), s
    assert a.loc["C", "F"] == pytest.approx(56.07, abs=0.01)
    assert a.loc["C", "p"] == pytest.approx(0.0049, abs=1e-4)
    assert a.loc["D", "p"] == pytest.approx(0.0350, abs=1e-4)
    # Model: MS 148.73 on 8 df, F 9.06, p 0.0484
    assert a.loc["Model", "df"] == 8
    assert a.loc["Model", "mean_sq"] == pytest.approx(148.73, abs=0.01)
    assert a.loc["Model", "F"] == pytest.approx(9.06, abs=0.01)
    assert a.loc["Model", "p"] == pytest.approx(0.0484, abs=1e-4)
    # The 3 residual df: 13 runs - intercept - 8 factors - 1 curvature (the centre run), as Design-Expert.
    assert screening.curvature and screening.df_resid == 3
    assert a.loc["Curvature", "df"] == 1
    assert a.loc["Cor Total", "df"] == 12


def test_significance_and_pareto_order(screening):
    assert significant(screening, 0.05) == ["C", "D"]
    assert screening.pareto_order == list("CDABEHGF")  # paper: C > D > A > B > E > H > G > F
    eff = screening.effects
    assert eff.loc["C", "rank"] == 1 and eff.loc["D", "rank"] == 2
    assert eff.loc["C", "effect"] == pytest.approx(2 * eff.loc["C", "coefficient"])
    assert eff["t"].abs().to_numpy() ** 2 == pytest.approx(eff["F"].to_numpy())
    # Not as the paper says ("all positive"): B, E, F and G have negative effects in Table 3.
    assert (eff.loc[list("BEFG"), "effect"] < 0).all()
    assert (eff.loc[list("ACDH"), "effect"] > 0).all()


def test_coding_sources_agree(table3, screening):
    """min/max coding, explicit factor specs and _coded columns give the same result."""
    with_specs = main_effects_anova(table3, SYMBOLS, factors=[PAPER_FACTORS[s] for s in SYMBOLS])
    pd.testing.assert_frame_equal(with_specs.anova, screening.anova)
    coded = table3.copy()
    for s in SYMBOLS:
        coded[f"{s}_coded"] = np.round(PAPER_FACTORS[s].to_coded(table3[s]))
    pd.testing.assert_frame_equal(main_effects_anova(coded, SYMBOLS).anova, screening.anova)


def test_without_curvature_and_with_repeats(table3, screening):
    plain = main_effects_anova(table3, SYMBOLS, curvature=False)
    assert plain.df_resid == 4 and "Curvature" not in plain.anova.index
    assert plain.effects["coefficient"].to_numpy() == pytest.approx(screening.effects["coefficient"].to_numpy())
    # Repeats: every run simulated twice -> pure error from the replicated points.
    rep = pd.concat([table3, table3.assign(repose_angle=table3["repose_angle"] + 0.5)], ignore_index=True)
    r = main_effects_anova(rep, SYMBOLS)
    assert r.n_runs == 26
    assert r.anova.loc["Pure Error", "df"] == 13
    assert r.anova.loc["Pure Error", "sum_sq"] == pytest.approx(13 * 0.125)
    assert r.anova.loc["Lack of Fit", "df"] == r.df_resid - 13
    assert r.effects["coefficient"].to_numpy() == pytest.approx(screening.effects["coefficient"].to_numpy())


def test_printed_table3_does_not_reproduce_table4():
    """Documents the discrepancy: as printed, D is not significant at 0.05."""
    r = main_effects_anova(pd.read_csv(DATA / "table3.csv"), SYMBOLS)
    assert r.anova.loc["C", "sum_sq"] == pytest.approx(919.54, abs=0.05)  # partial SS, A not orthogonal
    assert r.anova.loc["D", "p"] == pytest.approx(0.0551, abs=5e-4)
    assert significant(r) == ["C"]


def test_screening_too_few_runs():
    d = pd.DataFrame({"A_coded": [-1, 1, -1], "B_coded": [-1, -1, 1], "repose_angle": [1.0, 2.0, 3.0]})
    with pytest.raises(InputError, match="at least 4 runs"):
        main_effects_anova(d, ["A", "B"])


# ----------------------------------------------------------------- quadratic (Eq. 4)


def test_eq4_reproduced_in_coded_units(ccd_model):
    eq4 = {"Intercept": 21.88, "C": 1.36, "D": 0.5015, "C:D": -0.1125, "C^2": 0.1396, "D^2": 0.5569}
    got = ccd_model.coefficients
    assert list(got) == list(eq4)
    for term, value in eq4.items():
        assert got[term] == pytest.approx(value, abs=0.01), term
    # Our D^2 is 0.5547 with the printed data (paper 0.5569); everything else agrees to the printed digits.
    assert got["D^2"] == pytest.approx(0.5547, abs=1e-4)


def test_fit_statistics_and_lack_of_fit(ccd_model):
    st = ccd_model.statistics
    assert (st.n_obs, st.n_points, st.n_params, st.df_resid) == (13, 9, 6, 7)
    assert st.df_pure_error == 4 and st.df_lack_of_fit == 3  # 5 centre runs -> 4 df pure error
    a = ccd_model.anova
    assert a.loc["Pure Error", "sum_sq"] == pytest.approx(np.var([22.1, 21.6, 21.58, 21.89, 22.24]) * 5)
    assert a.loc["Lack of Fit", "sum_sq"] + a.loc["Pure Error", "sum_sq"] == pytest.approx(a.loc["Residual", "sum_sq"])
    assert st.r2 == pytest.approx(0.9663, abs=1e-4)
    assert st.adj_r2 == pytest.approx(0.9422, abs=1e-4)
    assert st.pred_r2 == pytest.approx(0.8575, abs=1e-4)
    assert st.lack_of_fit_p == pytest.approx(0.408, abs=1e-3)  # not significant: the model fits
    assert st.model_p < 1e-4
    assert st.adeq_precision > 4
    # Partial SS per term equal t^2 * MSE; the terms' p match the coefficient table.
    assert a.loc[list(ccd_model.terms[1:]), "p"].to_numpy() == pytest.approx(
        ccd_model.coef_coded["p"].iloc[1:].to_numpy()
    )
    assert set(ccd_model.anova_frame().columns) == {"sum_sq", "df", "mean_sq", "F", "p"}


def test_press_matches_explicit_leave_one_out(table6, ccd_model):
    press = 0.0
    for i in range(len(table6)):
        m = fit_quadratic(table6.drop(index=i), CCD_REGION)
        row = table6.iloc[[i]]
        press += float((row["repose_angle"].iloc[0] - m.predict_coded(row)[0]) ** 2)
    assert ccd_model.statistics.press == pytest.approx(press)


def test_natural_coefficients_are_exact(table6, ccd_model):
    design = ccd_model.observations  # natural values from the coded design (0.0876, not the printed 0.088)
    nat = {s: design[s].to_numpy() for s in "CD"}
    by_natural = eval_polynomial(ccd_model.coefficients_natural, nat)
    by_coded = eval_polynomial(ccd_model.coefficients, {s: design[f"{s}_coded"].to_numpy() for s in "CD"})
    assert by_natural == pytest.approx(by_coded, abs=1e-9, rel=0)
    assert ccd_model.predict(design) == pytest.approx(by_coded, abs=1e-9, rel=0)
    # An OLS refit on natural values gives the same coefficients and standard errors.
    import statsmodels.api as sm

    X = pd.DataFrame(
        {
            "Intercept": 1.0,
            "C": nat["C"],
            "D": nat["D"],
            "C:D": nat["C"] * nat["D"],
            "C^2": nat["C"] ** 2,
            "D^2": nat["D"] ** 2,
        }
    )
    refit = sm.OLS(table6["repose_angle"].to_numpy(), X).fit()
    assert refit.params.to_numpy() == pytest.approx(ccd_model.coef_natural["estimate"].to_numpy(), rel=1e-7)
    assert refit.bse.to_numpy() == pytest.approx(ccd_model.coef_natural["se"].to_numpy(), rel=1e-7)


def test_coding_from_printed_natural_values_differs_slightly(table6, ccd_model):
    """Coding the rounded natural values (0.088 -> -1.4 instead of -1.414) moves D^2 by ~0.008."""
    m = fit_quadratic(table6[["C", "D", "repose_angle"]], CCD_REGION)
    assert m.coefficients["D^2"] == pytest.approx(0.5628, abs=1e-4)
    assert m.coefficients["C"] == pytest.approx(ccd_model.coefficients["C"], abs=0.01)


def test_canonical_analysis(ccd_model):
    can = ccd_model.canonical
    assert can.nature == "minimum"  # both eigenvalues positive: a bowl
    assert list(can.eigenvalues) == sorted(can.eigenvalues, reverse=True)
    assert can.eigenvalues == pytest.approx([0.5622, 0.1321], abs=1e-4)
    assert can.stationary_coded["C"] == pytest.approx(-5.278, abs=1e-3)
    assert can.stationary_coded["D"] == pytest.approx(-0.987, abs=1e-3)
    # far outside the design (a negative friction coefficient): inside the region RPA rises with C
    assert can.stationary_natural["C"] == pytest.approx(0.13 - 5.278 * 0.03, abs=1e-4)
    assert can.distance_coded > 1.5
    x = np.array([[can.stationary_coded["C"], can.stationary_coded["D"]]])
    assert ccd_model.predict_coded(x)[0] == pytest.approx(can.predicted)
    # gradient is zero there
    h = 1e-6
    grad = (ccd_model.predict_coded(x + [h, 0]) - ccd_model.predict_coded(x - [h, 0])) / (2 * h)
    assert grad[0] == pytest.approx(0.0, abs=1e-6)


def test_json_round_trip(ccd_model):
    d = json.loads(json.dumps(ccd_model.to_dict(), allow_nan=False))
    assert d["coefficients"]["coded"]["C:D"] == pytest.approx(-0.1125)
    assert set(d["coefficients"]["natural"]) == {"Intercept", "C", "D", "C:D", "C^2", "D^2"}
    assert d["factors"][0] == {
        "symbol": "C",
        "name": "static_friction_pp",
        "low": 0.1,
        "high": 0.16,
        "unit": "",
        "centre": pytest.approx(0.13),
        "half_range": pytest.approx(0.03),
    }
    m = QuadraticModel.from_dict(d)
    pts = np.array([[0.1, 0.02], [0.13, 0.03], [0.172, 0.044]])
    assert m.predict(pts) == pytest.approx(ccd_model.predict(pts), rel=1e-12)
    pd.testing.assert_frame_equal(m.anova_frame(), ccd_model.anova_frame())
    pd.testing.assert_frame_equal(m.coef_natural, ccd_model.coef_natural)
    assert m.statistics == ccd_model.statistics
    assert m.canonical.nature == "minimum"


def test_three_factor_ccd_recovers_known_surface():
    fs = [PAPER_FACTORS[s] for s in "CDA"]
    d = central_composite(fs, center_points=4)
    true = {
        "Intercept": 30.0,
        "C": 5.0,
        "D": 2.0,
        "A": -0.5,
        "C:D": 0.3,
        "C:A": 0.0,
        "D:A": 0.1,
        "C^2": -1.0,
        "D^2": 0.4,
        "A^2": 0.2,
    }
    d["repose_angle"] = eval_polynomial(true, {s: d[f"{s}_coded"] for s in "CDA"})
    d.loc[d["kind"] == "center", "repose_angle"] += [0.1, -0.1, 0.05, -0.05]  # some pure error
    m = fit_quadratic(d.drop(columns=[f"{s}_coded" for s in "CDA"]), fs)  # natural columns only
    assert list(m.coefficients) == list(true)
    for term in true:
        assert m.coefficients[term] == pytest.approx(true[term], abs=1e-9)
    assert m.canonical.nature == "saddle"
    nat = coded_to_natural(d[[f"{s}_coded" for s in "CDA"]], fs)
    assert m.predict(nat) == pytest.approx(m.predict_coded(d), abs=1e-9)


def test_no_replicates_gives_nan_lack_of_fit(table6):
    m = fit_quadratic(table6.iloc[:9], CCD_REGION)  # one centre run only
    assert m.statistics.df_pure_error == 0
    assert math.isnan(m.statistics.lack_of_fit_F) and math.isnan(m.statistics.lack_of_fit_p)
    json.dumps(m.to_dict(), allow_nan=False)  # NaN serialised as null


def test_too_few_design_points_raise(table6):
    assert min_points_quadratic(2) == 6
    # 2^2 factorial + 5 centre runs: 13 runs but only 5 distinct points
    few = table6[table6["point"].isin([1, 2, 3, 4, 9, 10, 11, 12, 13])]
    with pytest.raises(InputError, match=r"at least 6 distinct design points; got 5"):
        fit_quadratic(few, CCD_REGION)
    # 6 distinct points but D at two levels only: D^2 is not estimable
    flat = pd.DataFrame(
        {"C_coded": [-1, 0, 1, -1, 0, 1], "D_coded": [-1, -1, -1, 1, 1, 1], "repose_angle": [20, 21, 22, 21, 22, 23.5]}
    )
    with pytest.raises(InputError, match="cannot estimate"):
        fit_quadratic(flat, CCD_REGION)


# ----------------------------------------------------------------- plots


def test_pareto_chart_writes_png(screening, tmp_path):
    out = pareto_chart(screening, 0.05, tmp_path / "fig" / "pareto.png")
    data = Path(out).read_bytes()
    assert data.startswith(PNG_MAGIC) and len(data) > 1000
    assert not [p for p in (tmp_path / "fig").iterdir() if p.name.endswith(".tmp")]


def test_surface_contour_writes_png(ccd_model, tmp_path):
    sols = pd.DataFrame({"C": [0.125], "D": [0.031], "label": ["GWO"]})
    out = surface_contour(ccd_model, 22.1, tmp_path / "surface.png", solutions=sols)
    assert Path(out).read_bytes().startswith(PNG_MAGIC)


def test_surface_contour_three_factors_slices_at_centre(tmp_path):
    fs = [PAPER_FACTORS[s] for s in "CDA"]
    d = central_composite(fs, center_points=3)
    d["repose_angle"] = 25 + 5 * d["C_coded"] + 2 * d["D_coded"] + d["C_coded"] ** 2 + 0.01 * d.index
    m = fit_quadratic(d, fs)
    out = surface_contour(m, 28.0, tmp_path / "s3.png", points=d, axes=["C", "D"])
    assert Path(out).read_bytes().startswith(PNG_MAGIC)


def test_screening_r2_excludes_curvature(screening):
    a = screening.anova
    base = a.loc["Model", "sum_sq"] + a.loc["Residual", "sum_sq"]
    assert screening.r2 == pytest.approx(a.loc["Model", "sum_sq"] / base)
    assert screening.r2 == pytest.approx(0.9602, abs=1e-4)
