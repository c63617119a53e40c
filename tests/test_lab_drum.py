"""`rkbcal lab` and a case's [lab]: the rotating drum's photographs (drum*.csv -> [lab] dynamic_angles).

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
DRUM_SMOKE = ROOT / "cases" / "drum-smoke.toml"

# four photographs, a blank line between the 2nd and 3rd: 30.5, 31.0, 29.0, 31.5 deg
DRUM = "angle_deg,note\n30.5,first\n31.0,\n\n29.0,refilled\n31.5,last\n"
ANGLES = [30.5, 31.0, 29.0, 31.5]


def write(folder: Path, name: str, text: str) -> Path:
    p = folder / name
    p.write_text(text)
    return p


def raw_of(path: Path) -> dict:
    return {k: (dict(v) if isinstance(v, dict) else v) for k, v in load_case(path).raw.items()}


def with_lab(base: Path = SMOKE, **fields) -> dict:
    raw = raw_of(base)
    raw["lab"] = {**raw.get("lab", {}), **fields}
    return raw


# --------------------------------------------------------------------------- the summary and the fragment
def test_known_angles_give_known_mean_sd_ci_and_fragment(tmp_path):
    """Angles 30.5, 31.0, 29.0, 31.5 deg: mean 122 / 4 = 30.5; deviations 0, 0.5, -1.5, 1.0, squares sum
    0 + 0.25 + 2.25 + 1 = 3.5, sd sqrt(3.5 / 3) = 1.080123; 95 % half-width t(0.975, 3) sd / sqrt(4) =
    3.182446 * 1.080123 / 2 = 1.718717."""
    write(tmp_path, "drum.csv", DRUM)
    out = lab.analyse_lab([tmp_path], tmp_path / "out")
    rd = out.readings[out.readings["quantity"] == "dynamic_angle"]
    assert rd["value"].tolist() == ANGLES  # as read, no formula
    assert rd["line"].tolist() == [2, 3, 5, 6]  # file lines, the blank line 4 counted
    assert set(rd["unit"]) == {"deg"} and set(rd["pair"]) == {"bean"}
    row = out.summary[out.summary["quantity"] == "dynamic_angle"].iloc[0]
    assert (row["n"], row["unit"]) == (4, "deg")
    assert row["mean"] == pytest.approx(30.5, abs=1e-12)
    assert row["sd"] == pytest.approx(1.080123, abs=1e-6)
    assert row["ci95_low"] == pytest.approx(30.5 - 1.718717, abs=2e-6)
    assert row["ci95_high"] == pytest.approx(30.5 + 1.718717, abs=2e-6)
    assert (row["min"], row["max"]) == (29.0, 31.5)
    lines = out.fragment.splitlines()
    i = lines.index("dynamic_angles = [30.5, 31.0, 29.0, 31.5]")
    assert "4 photograph(s) of the lab's drum in steady rotation" in lines[i - 2]
    assert "middle of the free surface" in lines[i - 1]
    assert tomllib.loads(out.fragment)["lab"]["dynamic_angles"] == ANGLES
    # only the drum: no other [lab] reading, no factor table
    assert set(tomllib.loads(out.fragment)) == {"lab"}
    assert set(tomllib.loads(out.fragment)["lab"]) == {"dynamic_angles"}


def test_files_are_pooled_and_suffixed(tmp_path):
    write(tmp_path, "drum_run1.csv", "photo,angle_deg\n1,30.5\n2,31\n")
    write(tmp_path, "drum_run2.csv", "angle_deg,photo\n29,1\n")  # column order does not matter
    out = lab.analyse_lab([tmp_path], tmp_path / "out")
    assert out.readings["value"].tolist() == [30.5, 31.0, 29.0]
    assert out.summary.set_index("quantity").loc["dynamic_angle", "n"] == 3


def test_fragment_keeps_a_reading_near_the_bounds(tmp_path):
    """89.999 and 0.004 deg are in (0, 90): written as read, not rounded to 90.00 or 0.00 (which the case
    would refuse)."""
    write(tmp_path, "drum.csv", "angle_deg\n89.999\n0.004\n")
    out = lab.analyse_lab([tmp_path], tmp_path / "out")
    frag = tomllib.loads(out.fragment)["lab"]
    assert frag["dynamic_angles"] == [89.999, 0.004]
    raw = raw_of(SMOKE)
    raw["lab"] = {**raw.get("lab", {}), **frag}
    assert load_case_dict(raw, "merged").lab.readings("dynamic_angle") == (89.999, 0.004)


# --------------------------------------------------------------------------- bad cells
BAD = [
    ("angle_deg\n30\n0\n", "line 3 (data row 2)", "value 0 out of range"),
    ("angle_deg\n30\n90\n", "line 3 (data row 2)", "value 90 out of range"),
    ("angle_deg\n-30\n", "line 2 (data row 1)", "value -30 out of range"),
    ("angle_deg\n30\n\n120\n", "line 4 (data row 2)", "value 120 out of range"),
    # beyond any reading (lab.MAX_READING): refused by the reader before the angle's own check
    ("angle_deg\n1e300\n", "line 2 (data row 1)", "value 1e300 is out of range; allowed: a reading within"),
    ("angle_deg\nnan\n", "line 2 (data row 1)", "non-finite"),
    ("angle_deg\n30\ninf\n", "line 3 (data row 2)", "non-finite"),
    ("angle_deg\nsteep\n", "line 2 (data row 1)", "non-numeric value 'steep'"),
    ("angle_deg,note\n,blurred\n", "line 2 (data row 1)", "empty cell"),
]


@pytest.mark.parametrize("text,where,words", BAD, ids=[b[2] for b in BAD])
def test_bad_cell_is_one_line_and_exit_2_nothing_written(tmp_path, text, where, words):
    p = write(tmp_path, "drum.csv", text)
    with pytest.raises(InputError) as exc:
        lab.analyse_lab([p], tmp_path / "out")
    msg = str(exc.value)
    assert msg.startswith(f"{p}: angle_deg: {where}: "), msg
    assert words in msg and "\n" not in msg
    if words.endswith(" out of range"):
        assert msg.endswith("allowed: a dynamic angle in (0, 90) deg"), msg
    assert not (tmp_path / "out").exists()
    res = CliRunner().invoke(main, ["lab", str(tmp_path), "--out", str(tmp_path / "out")])
    assert res.exit_code == 2
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert lines == [f"rkbcal: error: {msg}"], res.stderr
    assert not (tmp_path / "out").exists()


def test_missing_angle_column(tmp_path):
    p = write(tmp_path, "drum.csv", "angle,note\n30,x\n")
    with pytest.raises(InputError, match=r"drum.csv: angle_deg: missing column; allowed: angle_deg") as exc:
        lab.analyse_lab([p], tmp_path / "out")
    assert "\n" not in str(exc.value) and not (tmp_path / "out").exists()


def test_the_name_is_recognised_and_listed():
    kind, pair = lab.classify("lab/drum_day2.csv")
    assert (kind.name, pair) == ("drum", None)
    with pytest.raises(InputError, match=r"drums.csv: file name not recognised; allowed: .*\bdrum\b"):
        lab.classify("drums.csv")


# --------------------------------------------------------------------------- the case's [lab]
def test_case_reads_dynamic_angles():
    case = load_case_dict(with_lab(dynamic_angles=ANGLES), "smoke.toml")
    assert case.lab.dynamic_angles == (30.5, 31.0, 29.0, 31.5)
    assert case.lab.readings("dynamic_angle") == (30.5, 31.0, 29.0, 31.5)
    assert case.lab.mean("dynamic_angle") == pytest.approx(30.5, abs=1e-12)  # 122 / 4
    assert Lab.fields("dynamic_angle") == ("lab.dynamic_angles", "lab.dynamic_angle_mean")
    # a stated mean wins over the readings' mean
    stated = load_case_dict(with_lab(dynamic_angles=[30.5, 31.0], dynamic_angle_mean=32.0), "smoke.toml")
    assert stated.lab.mean("dynamic_angle") == 32.0 and len(stated.lab.readings("dynamic_angle")) == 2
    # neither: no readings, NaN; the other responses are untouched
    plain = load_case(SMOKE)
    assert plain.lab.readings("dynamic_angle") == () and math.isnan(plain.lab.mean("dynamic_angle"))
    assert case.lab.repose_angles == plain.lab.repose_angles
    assert case.lab.readings("mass_flow_rate") == ()


def test_the_drum_case_reads_them():
    case = load_case_dict(with_lab(DRUM_SMOKE, dynamic_angles=ANGLES), str(DRUM_SMOKE))
    assert case.experiment == "drum"
    assert case.lab.readings("dynamic_angle") == tuple(ANGLES)
    assert case.lab.mean("dynamic_angle") == pytest.approx(30.5, abs=1e-12)


def test_published_mean_rule():
    raw = with_lab(readings_source="published-mean", repose_angle_mean=22.1, dynamic_angle_mean=30.5)
    raw["lab"].pop("repose_angles", None)
    case = load_case_dict(raw, "smoke.toml")
    assert case.lab.mean("dynamic_angle") == 30.5 and case.lab.readings("dynamic_angle") == ()
    raw["lab"]["dynamic_angles"] = [30.5, 31.0]
    with pytest.raises(InputError) as exc:
        load_case_dict(raw, "smoke.toml")
    msg = str(exc.value)
    assert "lab.dynamic_angles: 2 readings given with readings_source 'published-mean'" in msg, msg
    assert "only lab.dynamic_angle_mean" in msg and "\n" not in msg


@pytest.mark.parametrize(
    "fields, where, words",
    [
        ({"dynamic_angles": [30.0, 0.0]}, r"lab.dynamic_angles\[1\]", r"value 0 deg is out of range"),
        ({"dynamic_angles": [-30.0]}, r"lab.dynamic_angles\[0\]", r"allowed: \(0, 90\) deg"),
        ({"dynamic_angles": [30.0, 31.0, 90.0]}, r"lab.dynamic_angles\[2\]", r"allowed: \(0, 90\) deg"),
        ({"dynamic_angles": [30.0, 120]}, r"lab.dynamic_angles\[1\]", r"allowed: \(0, 90\) deg"),
        ({"dynamic_angles": [30.0, math.nan]}, r"lab.dynamic_angles\[1\]", "not finite"),
        ({"dynamic_angles": [30.0, math.inf]}, r"lab.dynamic_angles\[1\]", "not finite"),
        ({"dynamic_angles": [30.0, "steep"]}, r"lab.dynamic_angles\[1\]", "allowed: a number"),
        ({"dynamic_angles": 30.0}, "lab.dynamic_angles", "wrong type"),
        ({"dynamic_angle_mean": 90.0}, "lab.dynamic_angle_mean", r"allowed: \(0, 90\) deg"),
        ({"dynamic_angle_mean": -1.0}, "lab.dynamic_angle_mean", r"allowed: \(0, 90\) deg"),
    ],
)
def test_case_refuses_bad_angles_in_one_line(fields, where, words):
    with pytest.raises(InputError, match=rf"smoke.toml: {where}: .*{words}") as exc:
        load_case_dict(with_lab(**fields), "smoke.toml")
    assert "\n" not in str(exc.value)


def test_the_angles_are_not_part_of_a_job_or_the_noise_digest():
    """The lab readings are targets, not inputs of a run: adding them keeps every job id and the digest."""
    plain = load_case(SMOKE)
    dyn = load_case_dict(with_lab(dynamic_angles=[30.5, 31.0], dynamic_angle_mean=30.7), str(SMOKE))
    point = plain.defaults()
    assert jobs.job_spec(dyn, point, 0).job_id == jobs.job_spec(plain, point, 0).job_id
    assert case_digest(dyn) == case_digest(plain)


def test_the_interval_is_the_drum_response_s():
    """case.DYNAMIC_ANGLE_ALLOWED, which the lab and the case use, is the drum experiment's Response.allowed."""
    from rkbcal import experiments
    from rkbcal.case import DYNAMIC_ANGLE_ALLOWED

    assert experiments.get("drum").response("dynamic_angle").allowed == DYNAMIC_ANGLE_ALLOWED == (0.0, 90.0)


# --------------------------------------------------------------------------- the example and the round trip
def test_example_drum_file_is_read_and_loads_back(tmp_path):
    """cases/lab-example/drum.csv (ILLUSTRATIVE): 29.8, 30.6, 30.1, 31.2, 30.4, 30.9, 29.5, 30.2, 30.7 deg,
    sum 273.4, mean 30.3778; the fragment's readings load into the drum case with the same mean."""
    out = lab.analyse_lab([ROOT / "cases" / "lab-example" / "drum.csv"], tmp_path / "out")
    frag = tomllib.loads(out.files["fragment"].read_text())["lab"]
    assert frag["dynamic_angles"] == [29.8, 30.6, 30.1, 31.2, 30.4, 30.9, 29.5, 30.2, 30.7]
    case = load_case_dict(with_lab(DRUM_SMOKE, **frag), "merged")
    assert case.lab.mean("dynamic_angle") == pytest.approx(273.4 / 9, abs=1e-9)
    assert out.summary.set_index("quantity").loc["dynamic_angle", "mean"] == pytest.approx(273.4 / 9, abs=1e-9)


def test_a_published_mean_of_the_dynamic_angle_alone_is_enough(tmp_path):
    """readings_source 'published-mean' asks for a mean, of any response: a drum case need not state an angle of
    repose; with no mean at all it is still refused in one line."""
    import re

    from rkbcal.case import load_case
    from rkbcal.errors import InputError

    text = (ROOT / "cases" / "drum-smoke.toml").read_text()
    text = re.sub(
        r"^\[run\]", '[lab]\nreadings_source = "published-mean"\ndynamic_angle_mean = 36.5\n\n[run]', text, flags=re.M
    )
    p = tmp_path / "case.toml"
    p.write_text(text)
    case = load_case(p)
    assert case.lab.mean("dynamic_angle") == 36.5 and case.lab.readings("dynamic_angle") == ()
    p.write_text(text.replace("dynamic_angle_mean = 36.5\n", ""))
    with pytest.raises(InputError, match="without a mean; allowed: lab.repose_angle_mean .* lab.dynamic_angle_mean"):
        load_case(p)
