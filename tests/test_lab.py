"""`rkbcal lab`: the lab formulas (hand-computed), file reading, bad readings, the example data, the CLI."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

try:  # Python 3.11+
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

from rkbcal import lab
from rkbcal.case import load_case, load_case_dict
from rkbcal.cli import main
from rkbcal.errors import InputError

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "cases" / "lab-example"
SMOKE = ROOT / "cases" / "smoke.toml"
PNG = b"\x89PNG\r\n\x1a\n"


def write(folder: Path, name: str, text: str) -> Path:
    p = folder / name
    p.write_text(text)
    return p


def cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


# --------------------------------------------------------------------------- formulas, by hand
def test_restitution_eq1():
    # sqrt(0.045 / 0.5) = sqrt(0.09) = 0.3
    assert lab.restitution(0.5, 0.045) == pytest.approx(0.3, abs=1e-12)
    assert lab.restitution(0.5, 0.5) == 1.0
    assert lab.restitution(0.5, 0.0) == 0.0


def test_static_friction_tan():
    assert lab.static_friction(45.0) == pytest.approx(1.0, abs=1e-12)
    assert lab.static_friction(30.0) == pytest.approx(1.0 / math.sqrt(3.0), abs=1e-12)  # 0.57735


def test_rolling_friction_eq2():
    # theta = 30 deg, d_i = 100, d_h = 50: 100 * 0.5 / (100 * 0.8660254 + 50) = 50 / 136.60254 = 0.3660254
    assert lab.rolling_friction(100.0, 50.0, 30.0) == pytest.approx(0.3660254, abs=1e-7)
    # d_h = 0: the bean stopped at the shaft, R = tan(theta)
    assert lab.rolling_friction(80.0, 0.0, 10.0) == pytest.approx(math.tan(math.radians(10.0)), abs=1e-12)


def test_density_units():
    assert lab.particle_density(127.1, 100.0) == pytest.approx(1271.0)  # g / ml -> kg/m3


def test_describe_ci_by_hand():
    d = lab.describe([1.0, 2.0, 3.0])
    # mean 2, sd 1, t(0.975, 2) = 4.302653, half-width 4.302653 / sqrt(3) = 2.484138
    assert d["mean"] == 2.0 and d["sd"] == pytest.approx(1.0) and d["n"] == 3
    assert d["ci95_low"] == pytest.approx(2.0 - 2.484138, abs=1e-6)
    assert d["ci95_high"] == pytest.approx(2.0 + 2.484138, abs=1e-6)
    one = lab.describe([5.0])
    assert one["n"] == 1 and math.isnan(one["sd"]) and math.isnan(one["ci95_low"])


def test_suggest_levels_rule():
    # mean -/+ 2 sd
    assert lab.suggest_levels("static_friction", 0.4, 0.05) == (0.3, 0.5)
    # clipped: restitution at most 1, friction at least 0
    assert lab.suggest_levels("restitution", 0.9, 0.1) == (0.7, 1.0)
    assert lab.suggest_levels("rolling_friction", 0.05, 0.04) == (0.0, 0.13)
    assert lab.suggest_levels("restitution", 0.02, 0.02)[0] == lab.RESTITUTION_FLOOR
    # one reading (sd NaN) or no spread: -/+ 10 % of the mean
    assert lab.suggest_levels("static_friction", 0.5, math.nan) == (0.45, 0.55)
    assert lab.suggest_levels("static_friction", 0.5, 0.0) == (0.45, 0.55)
    assert lab.suggest_levels("static_friction", 0.4, 0.05, spread=1.0) == (0.35, 0.45)


# --------------------------------------------------------------------------- one folder, hand-computed
@pytest.fixture()
def small(tmp_path):
    d = tmp_path / "lab"
    d.mkdir()
    write(d, "restitution_bean.csv", "H_m,h_m\n0.5,0.045\n0.5,0.02\n")  # 0.3, 0.2
    write(d, "restitution_acrylic.csv", "test,H,h,note\n1,500,80,a\n\n2,500,125,b\n")  # mm: 0.4, 0.5
    write(d, "slip_bean.csv", "alpha_deg\n45\n30\n")  # 1, 0.57735
    write(d, "slip_acrylic.csv", "alpha\n20\n")
    write(d, "rolling_bean.csv", "d_i,d_h,theta_deg\n100,50,30\n80,0,10\n")
    write(d, "rolling_acrylic_day2.csv", "d_i_mm,d_h_mm,theta_deg\n50,47.2,10\n")
    write(d, "density.csv", "mass_g,volume_ml\n127.1,100\n100,80\n")  # 1271, 1250
    write(d, "tkw.csv", "mass_g\n460\n470\n")
    write(d, "dimensions.csv", "L_mm,W_mm,T_mm\n16,8,6\n15,7,5\n17,9,6\n")
    # two photographs; left slope +0.4 and right slope -0.5 (y up): atan(0.4) = 21.80141, atan(0.5) = 26.56505
    write(d, "repose_1.csv", "side,x,y\nleft,-100,0\nleft,-50,20\nleft,0,40\nright,0,40\nright,40,20\nright,80,0\n")
    write(d, "repose_2.csv", "side,x,y\nleft,-100,0\nleft,0,40\nright,0,50\nright,100,0\n")
    (d / "README.md").write_text("not a CSV: ignored\n")
    return d


def test_small_folder_summary(small, tmp_path):
    out = lab.analyse_lab([small], tmp_path / "out")
    s = out.summary.set_index(["quantity", "pair"])
    assert s.loc[("restitution", "bean-bean"), "mean"] == pytest.approx(0.25)
    assert s.loc[("restitution", "bean-acrylic"), "mean"] == pytest.approx(0.45)
    assert s.loc[("restitution", "bean-acrylic"), "n"] == 2  # the blank line is not a reading
    assert s.loc[("static_friction", "bean-bean"), "mean"] == pytest.approx((1 + 1 / math.sqrt(3)) / 2)
    assert s.loc[("static_friction", "bean-acrylic"), "mean"] == pytest.approx(math.tan(math.radians(20)))
    assert s.loc[("rolling_friction", "bean-bean"), "mean"] == pytest.approx(
        (0.3660254 + math.tan(math.radians(10))) / 2, abs=1e-7
    )
    assert s.loc[("rolling_friction", "bean-acrylic"), "mean"] == pytest.approx(
        50 * math.sin(math.radians(10)) / (50 * math.cos(math.radians(10)) + 47.2)
    )
    assert s.loc[("density", "bean"), "mean"] == pytest.approx(1260.5)
    assert s.loc[("density", "bean"), "sd"] == pytest.approx(math.sqrt(2 * 10.5**2))
    assert s.loc[("thousand_kernel_weight", "bean"), "mean"] == pytest.approx(465.0)
    assert s.loc[("length", "bean"), "mean"] == pytest.approx(16.0)
    assert s.loc[("width", "bean"), "sd"] == pytest.approx(1.0)
    assert s.loc[("thickness", "bean"), "mean"] == pytest.approx(17 / 3)
    rpa = s.loc[("repose_angle", "bean")]
    assert rpa["n"] == 4  # 2 photographs x 2 flanks
    assert rpa["mean"] == pytest.approx((21.80141 + 26.56505) / 2, abs=1e-4)
    assert out.repose["left"].tolist() == pytest.approx([21.80141, 21.80141], abs=1e-4)
    assert out.repose["right"].tolist() == pytest.approx([26.56505, 26.56505], abs=1e-4)
    for name in ("summary", "readings", "fragment", "repose", "dimensions"):
        assert out.files[name].is_file()
    assert out.files["dimensions"].read_bytes()[:8] == PNG
    table = pd.read_csv(out.files["summary"])
    assert list(table.columns)[:8] == ["quantity", "pair", "mean", "sd", "n", "ci95_low", "ci95_high", "unit"]
    readings = pd.read_csv(out.files["readings"])
    row = readings[(readings["quantity"] == "restitution") & (readings["pair"] == "bean-acrylic")]
    assert row["line"].tolist() == [2, 4]  # file lines: the blank line 3 counted
    assert any("single reading" in n for n in out.notes)  # slip_acrylic has one reading


def test_fragment_is_toml_and_pastes_into_a_case(small, tmp_path):
    out = lab.analyse_lab([small], tmp_path / "out")
    frag = tomllib.loads(out.files["fragment"].read_text())
    assert frag["lab"]["repose_angles"] == pytest.approx([21.80, 26.57, 21.80, 26.57])
    assert frag["lab"]["repose_angle_mean"] == pytest.approx(24.183, abs=1e-3)
    e = frag["factors"]["restitution_pp"]
    # mean 0.25, sd 0.0707107: 0.25 -/+ 0.1414214
    assert (e["symbol"], e["default"], e["low"], e["high"]) == ("E", 0.25, 0.1086, 0.3914)
    assert set(frag["factors"]) == {
        "static_friction_pp",
        "rolling_friction_pp",
        "restitution_pp",
        "static_friction_pw",
        "rolling_friction_pw",
        "restitution_pw",
    }
    case = load_case(SMOKE)
    raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in case.raw.items()}
    raw["lab"] = frag["lab"]
    raw["factors"] = {**raw["factors"], **frag["factors"]}
    merged = load_case_dict(raw, "merged")
    assert merged.factor("E").low == 0.1086
    assert merged.lab.repose_angle_mean == pytest.approx(24.183, abs=1e-3)


def test_list_of_files_and_partial_inputs(small, tmp_path):
    out = lab.analyse_lab([small / "slip_bean.csv", small / "tkw.csv"], tmp_path / "out")
    assert set(out.summary["quantity"]) == {"static_friction", "thousand_kernel_weight"}
    assert "dimensions" not in out.files and "repose" not in out.files
    frag = tomllib.loads(out.fragment)
    assert "lab" not in frag and set(frag["factors"]) == {"static_friction_pp"}
    assert any("no repose" in n for n in out.notes)


# --------------------------------------------------------------------------- bad readings
BAD = [
    ("restitution_bean.csv", "H_m,h_m\n0.5,0.02\n0.5,-0.01\n", "line 3 (data row 2)", "h_m", "h >= 0"),
    ("restitution_bean.csv", "H_m,h_m\n0.5,0.6\n", "line 2 (data row 1)", "h_m", "h <= drop height"),
    ("restitution_acrylic.csv", "H,h\n-0.5,0.1\n", "line 2 (data row 1)", "H", "H > 0"),
    ("slip_bean.csv", "alpha_deg\n20\n\n90\n", "line 4 (data row 2)", "alpha_deg", "(0, 90)"),
    ("slip_acrylic.csv", "alpha_deg\n0\n", "line 2 (data row 1)", "alpha_deg", "(0, 90)"),
    ("slip_acrylic.csv", "alpha_deg\n-5\n", "line 2 (data row 1)", "alpha_deg", "(0, 90)"),
    ("rolling_bean.csv", "d_i,d_h,theta_deg\n100,50,95\n", "line 2 (data row 1)", "theta_deg", "(0, 90)"),
    ("rolling_bean.csv", "d_i,d_h,theta_deg\n100,-3,10\n", "line 2 (data row 1)", "d_h", "d_h >= 0"),
    ("rolling_acrylic.csv", "d_i,d_h,theta_deg\n0,3,10\n", "line 2 (data row 1)", "d_i", "d_i > 0"),
    ("density.csv", "mass_g,volume_ml\n100,80\n100,abc\n", "line 3 (data row 2)", "volume_ml", "'abc'"),
    ("density.csv", "mass_g,volume_ml\n100,\n", "line 2 (data row 1)", "volume_ml", "empty cell"),
    ("tkw.csv", "mass_g\n460\nnan\n", "line 3 (data row 2)", "mass_g", "non-finite"),
    ("dimensions.csv", "L_mm,W_mm,T_mm\n16,8,6\n16,8,x6\n", "line 3 (data row 2)", "T_mm", "'x6'"),
    ("dimensions.csv", "L_mm,W_mm,T_mm\n16,-8,6\n", "line 2 (data row 1)", "W_mm", "> 0"),
]


@pytest.mark.parametrize("name,text,where,column,words", BAD, ids=[f"{b[0]}:{b[4]}" for b in BAD])
def test_bad_reading_names_file_row_column(tmp_path, name, text, where, column, words):
    p = write(tmp_path, name, text)
    with pytest.raises(InputError) as exc:
        lab.analyse_lab([p], tmp_path / "out")
    msg = str(exc.value)
    assert msg.startswith(f"{p}: {column}: {where}: "), msg
    assert words in msg and "\n" not in msg
    assert not (tmp_path / "out").exists()  # nothing written on bad input


def test_bad_files(tmp_path):
    with pytest.raises(InputError, match="missing column; allowed: H_m,h_m or"):
        lab.analyse_lab([write(tmp_path, "restitution_bean.csv", "H_m,rebound\n0.5,0.1\n")], tmp_path / "o")
    with pytest.raises(InputError, match="no data rows"):
        lab.analyse_lab([write(tmp_path, "tkw.csv", "mass_g\n\n")], tmp_path / "o")
    with pytest.raises(InputError, match="empty file"):
        lab.analyse_lab([write(tmp_path, "tkw_2.csv", "")], tmp_path / "o")
    with pytest.raises(InputError, match="file name not recognised; allowed: restitution_bean"):
        lab.analyse_lab([write(tmp_path, "restitutoin_bean.csv", "H,h\n1,0.1\n")], tmp_path / "o")
    with pytest.raises(InputError, match="no such file or directory"):
        lab.analyse_lab([tmp_path / "missing.csv"], tmp_path / "o")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="no .csv files"):
        lab.analyse_lab([empty], tmp_path / "o")
    # the traced-boundary files go through pile.boundary_angle, which names the line and column too
    with pytest.raises(InputError, match=r"repose_1.csv: x: line 3: non-numeric value 'q'"):
        lab.analyse_lab(
            [write(tmp_path, "repose_1.csv", "side,x,y\nleft,-1,0\nleft,q,1\nright,0,1\nright,1,0\n")], tmp_path / "o"
        )


# --------------------------------------------------------------------------- the example data
def test_example_folder_is_plausible(tmp_path):
    out = lab.analyse_lab([EXAMPLE], tmp_path / "out")
    s = out.summary.set_index(["quantity", "pair"])["mean"]
    assert s[("length", "bean")] == pytest.approx(15.90, abs=0.01)
    assert s[("width", "bean")] == pytest.approx(7.79, abs=0.01)
    assert s[("thickness", "bean")] == pytest.approx(5.65, abs=0.01)
    assert s[("density", "bean")] == pytest.approx(1271, abs=5)
    # the example traces are drawn to the paper's 22.1 deg by its own method, a line through each whole
    # side; the band rule (the dump extractor's, the target rkbcal uses) reads the same photos within 0.3 deg
    whole = out.repose["whole"].mean()
    assert whole == pytest.approx(22.1, abs=0.05)
    assert s[("repose_angle", "bean")] == pytest.approx(whole, abs=0.3)
    assert 0.19 <= s[("restitution", "bean-acrylic")] <= 0.55
    assert 0.13 <= s[("restitution", "bean-bean")] <= 0.37
    assert 0.22 <= s[("static_friction", "bean-acrylic")] <= 0.59
    assert 0.02 <= s[("rolling_friction", "bean-acrylic")] <= 0.16
    n = out.summary.set_index(["quantity", "pair"])["n"]
    assert n[("repose_angle", "bean")] == 6 and n[("length", "bean")] == 500
    assert out.notes == []
    frag = tomllib.loads(out.fragment)
    assert len(frag["lab"]["repose_angles"]) == 6


# --------------------------------------------------------------------------- CLI
def test_cli_lab(small, tmp_path):
    res = cli("lab", small, "--out", tmp_path / "o")
    assert res.exit_code == 0, res.output
    assert "restitution" in res.output and "case-fragment.toml" in res.output
    assert (tmp_path / "o" / "summary.csv").is_file()


def test_cli_lab_bad_reading_exit_2_one_line(tmp_path):
    p = write(tmp_path, "slip_bean.csv", "alpha_deg\n20\n120\n")
    res = cli("lab", p, "--out", tmp_path / "o")
    assert res.exit_code == 2
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("rkbcal: error: "), res.stderr
    assert f"{p}: alpha_deg: line 3 (data row 2)" in lines[0]


def test_cli_registered_in_main():
    import click

    from rkbcal.cli import main

    ctx = click.Context(main)
    assert {"lab", "study"} <= set(main.list_commands(ctx))
    assert main.get_command(ctx, "lab").name == "lab" and main.get_command(ctx, "study").name == "study"


# --------------------------------------------------------------------------- the lab's set-up
def test_example_setup_reaches_a_case_that_states_it(tmp_path):
    """setup.csv (60 x 220 mm, 250 g) -> [lab] -> a case whose tube and fill are the lab's."""
    out = lab.analyse_lab([EXAMPLE], tmp_path / "out")
    assert out.setup is not None and out.setup.fill_mass == pytest.approx(0.25)
    frag = tomllib.loads(out.fragment)["lab"]
    assert (frag["tube_diameter"], frag["tube_height"], frag["fill_mass"]) == (0.06, 0.22, 0.25)
    raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in load_case(SMOKE).raw.items()}
    for sec, key in (("geometry", "cylinder_diameter"), ("geometry", "cylinder_height"), ("process", "bean_count")):
        raw[sec].pop(key)
    raw["lab"] = frag
    case = load_case_dict(raw, "merged")
    assert case.lab.setup_stated
    assert (case.geometry.cylinder_diameter, case.geometry.cylinder_height) == (0.06, 0.22)
    # LIGGGHTS's Monte Carlo mass of the Table 1 clump is 5.119e-4 kg: 0.25 kg is 488 beans
    assert case.process.bean_count == round(0.25 / 5.119e-4)


@pytest.mark.parametrize(
    "text, words",
    [
        ("tube_diameter_mm,tube_height_mm\n60,220\n", ["bean_count or fill_mass_g"]),
        ("tube_diameter_mm,tube_height_mm,bean_count\n60,220,250.5\n", ["whole number", "bean_count"]),
        ("tube_diameter_mm,tube_height_mm,bean_count\n60,220,250\n70,220,250\n", ["exactly 1"]),
        ("tube_diameter_mm,tube_height_mm,bean_count\n-60,220,250\n", ["tube_diameter_mm", "> 0"]),
    ],
)
def test_bad_setup_file(tmp_path, text, words):
    f = write(tmp_path, "setup.csv", text)
    with pytest.raises(InputError) as e:
        lab.analyse_lab([f], tmp_path / "out")
    msg = str(e.value)
    assert "setup.csv" in msg and all(w in msg for w in words), msg
