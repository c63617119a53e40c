"""`rkbcal lab` and a case's [lab]: the hopper's timed discharges (discharge*.csv -> [lab] mass_flow_rates).

Every expected value is worked by hand in the test that uses it."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import tomllib
from click.testing import CliRunner

from rkbcal import lab
from rkbcal.case import Lab, load_case, load_case_dict
from rkbcal.cli import main
from rkbcal.errors import InputError
from rkbcal.run import jobs
from rkbcal.stages.noise import case_digest

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "cases" / "smoke.toml"

# 600 g in 12 s, 510 g in 10 s, 392 g in 8 s, 1040 g in 20 s (a blank line between the 2nd and 3rd):
# 0.050, 0.051, 0.049, 0.052 kg/s
DISCHARGE = "mass_g,time_s,note\n600,12,first\n510,10,\n\n392,8,refilled\n1040,20,long\n"
RATES = [0.050, 0.051, 0.049, 0.052]


def write(folder: Path, name: str, text: str) -> Path:
    p = folder / name
    p.write_text(text)
    return p


def smoke_raw() -> dict:
    return {k: (dict(v) if isinstance(v, dict) else v) for k, v in load_case(SMOKE).raw.items()}


def with_lab(**fields) -> dict:
    raw = smoke_raw()
    raw["lab"] = {**raw.get("lab", {}), **fields}
    return raw


# --------------------------------------------------------------------------- the formula and the summary
def test_mass_flow_rate_formula():
    # g over s to kg/s: 1502.4 g in 12.31 s = 1.5024 / 12.31 = 0.122047 kg/s
    assert lab.mass_flow_rate(1502.4, 12.31) == pytest.approx(0.1220471, abs=1e-7)
    assert lab.mass_flow_rate(600.0, 12.0) == pytest.approx(0.05, abs=1e-15)


def test_known_discharges_give_known_rates_mean_and_ci(tmp_path):
    """Rates 0.050, 0.051, 0.049, 0.052 kg/s: mean 0.2020 / 4 = 0.0505; deviations -/+0.0005, -/+0.0015,
    squares sum 2 (0.25 + 2.25) e-6 = 5e-6, sd sqrt(5e-6 / 3) = 1.290994e-3; 95 % half-width
    t(0.975, 3) sd / sqrt(4) = 3.182446 * 1.290994e-3 / 2 = 4.108519e-3 / 2 = 2.054260e-3."""
    write(tmp_path, "discharge.csv", DISCHARGE)
    out = lab.analyse_lab([tmp_path], tmp_path / "out")
    rd = out.readings[out.readings["quantity"] == "mass_flow_rate"]
    assert rd["value"].tolist() == pytest.approx(RATES, abs=1e-15)
    assert rd["line"].tolist() == [2, 3, 5, 6]  # file lines, the blank line 4 counted
    assert set(rd["unit"]) == {"kg/s"} and set(rd["pair"]) == {"bean"}
    row = out.summary[out.summary["quantity"] == "mass_flow_rate"].iloc[0]
    assert (row["n"], row["unit"]) == (4, "kg/s")
    assert row["mean"] == pytest.approx(0.0505, abs=1e-12)
    assert row["sd"] == pytest.approx(1.290994e-3, abs=1e-9)
    assert row["ci95_low"] == pytest.approx(0.0505 - 2.054260e-3, abs=2e-9)
    assert row["ci95_high"] == pytest.approx(0.0505 + 2.054260e-3, abs=2e-9)
    assert (row["min"], row["max"]) == pytest.approx((0.049, 0.052))
    lines = out.fragment.splitlines()
    i = lines.index("mass_flow_rates = [0.05, 0.051, 0.049, 0.052]")
    assert "steady-flow method" in lines[i - 2] and "between two marks" in lines[i - 1]
    assert tomllib.loads(out.fragment)["lab"]["mass_flow_rates"] == RATES


def test_files_are_pooled_and_suffixed(tmp_path):
    write(tmp_path, "discharge_day1.csv", "mass_g,time_s\n600,12\n")
    write(tmp_path, "discharge_day2.csv", "time_s,mass_g\n10,510\n")  # column order does not matter
    out = lab.analyse_lab([tmp_path], tmp_path / "out")
    assert out.readings["value"].tolist() == pytest.approx([0.050, 0.051])
    assert out.summary.set_index("quantity").loc["mass_flow_rate", "n"] == 2


# --------------------------------------------------------------------------- bad cells
BAD = [
    ("mass_g,time_s\n600,12\n510,0\n", "time_s", "line 3 (data row 2)", "allowed: > 0"),
    ("mass_g,time_s\n-5,12\n", "mass_g", "line 2 (data row 1)", "allowed: > 0"),
    ("mass_g,time_s\n600,12\n\n600,-1\n", "time_s", "line 4 (data row 2)", "allowed: > 0"),
    ("mass_g,time_s\n600,nan\n", "time_s", "line 2 (data row 1)", "non-finite"),
    ("mass_g,time_s\ninf,12\n", "mass_g", "line 2 (data row 1)", "non-finite"),
    ("mass_g,time_s\nheavy,12\n", "mass_g", "line 2 (data row 1)", "non-numeric value 'heavy'"),
    ("mass_g,time_s\n600,\n", "time_s", "line 2 (data row 1)", "empty cell"),
    # 1e6 g in 5 s is 200 kg/s: outside (0, 100) kg/s, named at the time
    ("mass_g,time_s\n600,12\n1000000,5\n", "time_s", "line 3 (data row 2)", "mass flow rate of 200 kg/s"),
    # a subnormal time: an infinite rate, refused rather than summarised
    ("mass_g,time_s\n600,5e-324\n", "time_s", "line 2 (data row 1)", "mass flow rate of inf kg/s"),
]


@pytest.mark.parametrize("text,column,where,words", BAD, ids=[f"{b[1]}:{b[3]}" for b in BAD])
def test_bad_cell_is_one_line_and_exit_2_nothing_written(tmp_path, text, column, where, words):
    p = write(tmp_path, "discharge.csv", text)
    with pytest.raises(InputError) as exc:
        lab.analyse_lab([p], tmp_path / "out")
    msg = str(exc.value)
    assert msg.startswith(f"{p}: {column}: {where}: "), msg
    assert words in msg and "\n" not in msg
    if "mass flow rate of" in words:
        assert "allowed: a mass flow rate in (0, 100) kg/s" in msg
    assert not (tmp_path / "out").exists()
    res = CliRunner().invoke(main, ["lab", str(tmp_path), "--out", str(tmp_path / "out")])
    assert res.exit_code == 2
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert lines == [f"rkbcal: error: {msg}"], res.stderr
    assert not (tmp_path / "out").exists()


def test_missing_time_column(tmp_path):
    p = write(tmp_path, "discharge.csv", "mass_g,seconds\n600,12\n")
    with pytest.raises(InputError, match=r"discharge.csv: time_s: missing column; allowed: time_s") as exc:
        lab.analyse_lab([p], tmp_path / "out")
    assert "\n" not in str(exc.value) and not (tmp_path / "out").exists()


# --------------------------------------------------------------------------- the case's [lab]
def test_case_reads_mass_flow_rates():
    case = load_case_dict(with_lab(mass_flow_rates=[0.050, 0.051, 0.049, 0.052]), "smoke.toml")
    assert case.lab.mass_flow_rates == (0.050, 0.051, 0.049, 0.052)
    assert case.lab.readings("mass_flow_rate") == (0.050, 0.051, 0.049, 0.052)
    assert case.lab.mean("mass_flow_rate") == pytest.approx(0.0505, abs=1e-12)
    assert Lab.fields("mass_flow_rate") == ("lab.mass_flow_rates", "lab.mass_flow_rate_mean")
    # a stated mean wins over the readings' mean
    stated = load_case_dict(with_lab(mass_flow_rates=[0.050, 0.051], mass_flow_rate_mean=0.06), "smoke.toml")
    assert stated.lab.mean("mass_flow_rate") == 0.06 and len(stated.lab.readings("mass_flow_rate")) == 2
    # neither: no readings, NaN; the other responses are untouched
    plain = load_case(SMOKE)
    assert plain.lab.readings("mass_flow_rate") == () and math.isnan(plain.lab.mean("mass_flow_rate"))
    assert case.lab.repose_angles == plain.lab.repose_angles


def test_published_mean_rule():
    raw = with_lab(readings_source="published-mean", repose_angle_mean=22.1, mass_flow_rate_mean=0.0505)
    raw["lab"].pop("repose_angles", None)
    case = load_case_dict(raw, "smoke.toml")
    assert case.lab.mean("mass_flow_rate") == 0.0505 and case.lab.readings("mass_flow_rate") == ()
    raw["lab"]["mass_flow_rates"] = [0.05, 0.051]
    with pytest.raises(InputError) as exc:
        load_case_dict(raw, "smoke.toml")
    msg = str(exc.value)
    assert "lab.mass_flow_rates: 2 readings given with readings_source 'published-mean'" in msg, msg
    assert "only lab.mass_flow_rate_mean" in msg and "\n" not in msg


@pytest.mark.parametrize(
    "fields, where, words",
    [
        ({"mass_flow_rates": [0.05, 0.0]}, r"lab.mass_flow_rates\[1\]", r"value 0 kg/s is out of range"),
        ({"mass_flow_rates": [-0.05]}, r"lab.mass_flow_rates\[0\]", r"allowed: \(0, 100\) kg/s"),
        ({"mass_flow_rates": [0.05, 0.05, 100.0]}, r"lab.mass_flow_rates\[2\]", r"allowed: \(0, 100\) kg/s"),
        ({"mass_flow_rates": [0.05, math.nan]}, r"lab.mass_flow_rates\[1\]", "not finite"),
        ({"mass_flow_rates": [0.05, "fast"]}, r"lab.mass_flow_rates\[1\]", "allowed: a number"),
        ({"mass_flow_rates": 0.05}, "lab.mass_flow_rates", "wrong type"),
        ({"mass_flow_rate_mean": 250.0}, "lab.mass_flow_rate_mean", r"allowed: \(0, 100\) kg/s"),
        ({"mass_flow_rate_mean": -1.0}, "lab.mass_flow_rate_mean", r"allowed: \(0, 100\) kg/s"),
    ],
)
def test_case_refuses_bad_rates_in_one_line(fields, where, words):
    with pytest.raises(InputError, match=rf"smoke.toml: {where}: .*{words}") as exc:
        load_case_dict(with_lab(**fields), "smoke.toml")
    assert "\n" not in str(exc.value)


def test_the_rates_are_not_part_of_a_job_or_the_noise_digest():
    """The lab is not part of a job's identity, nor of case_digest (the physics of the pile): adding
    readings keeps every job id and the digest (the readings are targets, not inputs of a run)."""
    plain = load_case(SMOKE)
    rated = load_case_dict(with_lab(mass_flow_rates=[0.05, 0.051], mass_flow_rate_mean=0.0505), str(SMOKE))
    point = plain.defaults()
    assert jobs.job_spec(rated, point, 0).job_id == jobs.job_spec(plain, point, 0).job_id
    assert case_digest(rated) == case_digest(plain)


def test_the_interval_is_the_hopper_response_s():
    """case.MASS_FLOW_RATE_ALLOWED, hard-coded, is the hopper experiment's Response.allowed (when it exists)."""
    from rkbcal import experiments
    from rkbcal.case import MASS_FLOW_RATE_ALLOWED

    try:
        hopper = experiments.get("hopper")
    except InputError:
        pytest.skip("no hopper experiment yet")
    assert hopper.response("mass_flow_rate").allowed == MASS_FLOW_RATE_ALLOWED == (0.0, 100.0)


# --------------------------------------------------------------------------- the round trip
def test_fragment_loads_back_into_a_case_with_the_same_readings(tmp_path):
    # 1502.4 g / 12.31 s = 0.1220471, 1498.0 / 12.18 = 0.1229885, 1510.7 / 12.45 = 0.1213414 kg/s
    write(tmp_path, "discharge.csv", "mass_g,time_s\n1502.4,12.31\n1498.0,12.18\n1510.7,12.45\n")
    out = lab.analyse_lab([tmp_path], tmp_path / "out")
    frag = tomllib.loads(out.files["fragment"].read_text())["lab"]
    assert frag["mass_flow_rates"] == [0.122047, 0.122989, 0.121341]  # 6 significant digits
    raw = smoke_raw()
    raw["lab"] = {**raw.get("lab", {}), **frag}
    case = load_case_dict(raw, "merged")
    assert case.lab.readings("mass_flow_rate") == (0.122047, 0.122989, 0.121341)
    assert list(case.lab.readings("mass_flow_rate")) == pytest.approx(
        out.readings["value"].tolist(), rel=5e-6
    )  # the rounding of the fragment only
    mean = out.summary.set_index("quantity").loc["mass_flow_rate", "mean"]
    assert case.lab.mean("mass_flow_rate") == pytest.approx(mean, rel=5e-6)
    assert case.lab.mean("mass_flow_rate") == pytest.approx((0.1220471 + 0.1229885 + 0.1213414) / 3, abs=1e-6)
