"""Designs: Plackett-Burman, steepest-ascent path, rotatable CCD (paper Tables 3, 5, 6)."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from rkbcal.errors import InputError
from rkbcal.stats.designs import (
    PAPER_FACTORS,
    Factor,
    as_factor,
    ascent_path,
    central_composite,
    check_orthogonal,
    coded_to_natural,
    natural_to_coded,
    plackett_burman,
    rotatable_alpha,
)

DATA = Path(__file__).parent / "data" / "paper"
SCREEN = [PAPER_FACTORS[s] for s in "ABCDEFGH"]
# CCD region chosen after the steepest ascent (paper 3.3.1): C 0.1-0.16, D 0.02-0.04.
CCD_REGION = [Factor("C", "static_friction_pp", 0.1, 0.16), Factor("D", "rolling_friction_pp", 0.02, 0.04)]


# ----------------------------------------------------------------- factors and coding


def test_factor_coding_round_trip_all_input_kinds():
    f = PAPER_FACTORS["C"]
    assert f.centre == pytest.approx(0.4) and f.half_range == pytest.approx(0.3)
    assert f.to_coded([0.1, 0.4, 0.7]) == pytest.approx([-1, 0, 1])

    nat = pd.DataFrame({"C": [0.1, 0.25, 0.7], "D": [0.22, 0.12, 0.02]})
    coded = natural_to_coded(nat, [PAPER_FACTORS["C"], PAPER_FACTORS["D"]])
    assert list(coded.columns) == ["C_coded", "D_coded"]
    assert coded["C_coded"].tolist() == pytest.approx([-1, -0.5, 1])
    back = coded_to_natural(coded, [PAPER_FACTORS["C"], PAPER_FACTORS["D"]])
    pd.testing.assert_frame_equal(back, nat)

    cd = [PAPER_FACTORS["C"], PAPER_FACTORS["D"]]
    arr = np.array([[0.1, 0.22], [0.4, 0.12]])
    assert natural_to_coded(arr, cd) == pytest.approx(np.array([[-1, 1], [0, 0]]))
    assert coded_to_natural(natural_to_coded(arr, cd), cd) == pytest.approx(arr)
    assert natural_to_coded({"C": 0.7}, SCREEN) == {"C": pytest.approx(1.0)}


def test_as_factor_accepts_mappings_and_foreign_dataclasses():
    m = as_factor({"symbol": "C", "name": "static_friction_pp", "low": 0.1, "high": 0.7})
    assert m == Factor("C", "static_friction_pp", 0.1, 0.7)
    # e.g. rkbcal.case.Factor: any object with symbol/name/low/high (extra fields ignored)
    obj = SimpleNamespace(symbol="D", name="rolling_friction_pp", low=0.02, high=0.22, default=0.1)
    assert as_factor(obj).half_range == pytest.approx(0.1)
    with pytest.raises(InputError, match="low < high"):
        Factor("C", "x", 0.7, 0.1)


# ----------------------------------------------------------------- Plackett-Burman


def test_plackett_burman_8_factors_12_runs_plus_centre():
    d = plackett_burman(SCREEN, center_points=1)
    assert len(d) == 13
    assert list(d.columns) == ["point", "kind", *"ABCDEFGH", *[f"{s}_coded" for s in "ABCDEFGH"]]
    assert d["point"].tolist() == list(range(1, 14))
    assert d["kind"].tolist() == ["factorial"] * 12 + ["center"]
    coded = d[[f"{s}_coded" for s in "ABCDEFGH"]].to_numpy()
    assert set(np.unique(coded[:12])) == {-1.0, 1.0}
    assert coded[:12].T @ coded[:12] == pytest.approx(12 * np.eye(8))  # balanced and orthogonal
    assert np.all(coded[12] == 0)
    for f in SCREEN:  # +-1 are the Table 2 low/high levels, 0 the centre
        assert set(np.round(d[f.symbol][:12], 12)) == {f.low, f.high}
        assert d[f.symbol].iloc[12] == pytest.approx(f.centre)
    check_orthogonal(d)


def test_check_orthogonal_flags_printed_table3_column_A():
    """Printed Table 3 has 7 runs of A at 0.4 and 5 at 0.2: not a PB design.

    Flipping run 9's A to 0.2 (the only single change that restores balance
    and orthogonality) makes it one; see tests/test_rsm.py for the effect.
    """
    printed = pd.read_csv(DATA / "table3.csv")
    coded = natural_to_coded(printed, SCREEN).round(6)  # F's centre 0.4 -> -0.027; only factorial rows matter
    with pytest.raises(InputError, match=r"unbalanced columns \['A'\]"):
        check_orthogonal(coded.iloc[:12])
    corrected = pd.read_csv(DATA / "table3_corrected.csv")
    check_orthogonal(natural_to_coded(corrected, SCREEN).iloc[:12])


# ----------------------------------------------------------------- steepest ascent


def test_ascent_direction_reproduces_coefficient_ratios():
    coef = {"C": 8.7608, "D": 4.2942}  # Table 3 (corrected) first-order coded coefficients
    path = ascent_path(coef, SCREEN, step=0.25, n_steps=4)
    assert path["step"].tolist() == [0, 1, 2, 3, 4]  # row 0 = start (centre), then n_steps moves
    dc = np.diff(path["C_coded"])
    dd = np.diff(path["D_coded"])
    assert dc == pytest.approx([0.25] * 4)  # largest |coef| moves `step` coded units
    assert dd / dc == pytest.approx([coef["D"] / coef["C"]] * 4)
    # factors without a coefficient stay at the start (centre)
    for s in "ABEFGH":
        assert path[f"{s}_coded"].tolist() == [0.0] * 5
        assert path[s].tolist() == pytest.approx([PAPER_FACTORS[s].centre] * 5)
    assert path["C"].iloc[1] == pytest.approx(0.4 + 0.25 * 0.3)


def test_ascent_base_symbol_and_sign():
    path = ascent_path({"C": 2.0, "D": -1.0}, SCREEN, step=0.5, n_steps=2, base_symbol="D")
    # ascent: the base factor moves |step| per step in the direction of its coefficient's sign
    assert np.diff(path["D_coded"]) == pytest.approx([-0.5, -0.5])
    assert np.diff(path["C_coded"]) == pytest.approx([1.0, 1.0])
    down = ascent_path({"C": 2.0, "D": -1.0}, SCREEN, step=-0.5, n_steps=1)  # negative step: descent
    assert down[["C_coded", "D_coded"]].iloc[1].tolist() == pytest.approx([-0.5, 0.25])
    with pytest.raises(InputError, match="unknown factor"):
        ascent_path({"Z": 1.0}, SCREEN, step=0.1, n_steps=1)


def test_table5_first_steps_are_an_equal_coded_diagonal_from_the_low_corner():
    """Table 5 starts at the low corner and moves C and D by equal coded steps.

    Rows 1-3 (C 0.1, 0.13, 0.16; D 0.02, 0.03, 0.04) are 0.1 coded per step on
    both factors -- a diagonal, not the steepest-ascent direction (which would
    move D about half as far as C, ratio b_D/b_C = 0.49); later rows use
    larger steps (0.2 and 0.4 coded).
    """
    t5 = pd.read_csv(DATA / "table5.csv")
    cd = [PAPER_FACTORS["C"], PAPER_FACTORS["D"]]
    path = ascent_path({"C": 1.0, "D": 1.0}, cd, step=0.1, n_steps=2, start={"C": 0.1, "D": 0.02})
    assert path["C"].to_numpy() == pytest.approx(t5["C"][:3].to_numpy())
    assert path["D"].to_numpy() == pytest.approx(t5["D"][:3].to_numpy())
    coded = natural_to_coded(t5, cd)
    assert coded["C_coded"].to_numpy() == pytest.approx(coded["D_coded"].to_numpy())  # diagonal throughout


# ----------------------------------------------------------------- central composite


def test_ccd_matches_table6_order_and_values():
    d = central_composite(CCD_REGION, center_points=5)
    t6 = pd.read_csv(DATA / "table6.csv")
    a = math.sqrt(2)
    assert rotatable_alpha(2) == pytest.approx(a)
    assert d["kind"].tolist() == ["factorial"] * 4 + ["axial"] * 4 + ["center"] * 5
    expected = np.array([[-1, -1], [1, -1], [-1, 1], [1, 1], [-a, 0], [a, 0], [0, -a], [0, a]] + [[0, 0]] * 5)
    assert d[["C_coded", "D_coded"]].to_numpy() == pytest.approx(expected)
    # Table 6 prints alpha as 1.414 and natural values to 3 decimals (0.088 = 0.13 - 1.414*0.03 = 0.0876)
    assert d[["C_coded", "D_coded"]].to_numpy() == pytest.approx(t6[["C_coded", "D_coded"]].to_numpy(), abs=5e-4)
    assert d[["C", "D"]].to_numpy() == pytest.approx(t6[["C", "D"]].to_numpy(), abs=5e-4)
    # factorial +-1 are exactly the region's low/high
    assert d.loc[:3, "C"].to_numpy() == pytest.approx([0.1, 0.16, 0.1, 0.16])
    assert d.loc[:3, "D"].to_numpy() == pytest.approx([0.02, 0.02, 0.04, 0.04])


def test_ccd_three_factors_and_numeric_alpha():
    fs = [PAPER_FACTORS[s] for s in "ACD"]
    d = central_composite(fs, center_points=3)
    assert len(d) == 8 + 6 + 3
    fac = d[d["kind"] == "factorial"][["A_coded", "C_coded", "D_coded"]].to_numpy()
    # standard (Yates) order: first factor alternates fastest
    assert fac[:, 0].tolist() == [-1, 1] * 4
    assert fac[:, 2].tolist() == [-1] * 4 + [1] * 4
    ax = d[d["kind"] == "axial"][["A_coded", "C_coded", "D_coded"]].to_numpy()
    assert np.max(np.abs(ax)) == pytest.approx(8**0.25)
    d1 = central_composite(CCD_REGION, center_points=1, alpha=1.0)  # face-centred distance
    assert np.max(np.abs(d1[["C_coded", "D_coded"]].to_numpy())) == pytest.approx(1.0)
    with pytest.raises(InputError, match="alpha"):
        central_composite(CCD_REGION, alpha="bogus")
