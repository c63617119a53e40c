"""Case loading and validation: typed values, SI units, one clear line per bad input."""

import math
import subprocess
import sys
from pathlib import Path

import pytest

from rkbcal.case import load_case, parse_override
from rkbcal.errors import InputError

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "cases" / "smoke.toml"


def test_rkb_case_matches_paper_tables():
    case = load_case(ROOT / "cases" / "rkb.toml")
    # Table 1: seven spheres of 2.825 mm, converted to metres
    assert len(case.bean.spheres) == 7
    assert all(math.isclose(s[3], 2.825e-3) for s in case.bean.spheres)
    assert math.isclose(case.bean.spheres[0][0], -5.12608e-3)
    # clump spans about 15.9 mm (paper L), volume ~ mass / density of the LIGGGHTS template
    assert 15.5e-3 < case.bean.length < 16.5e-3
    assert case.bean.volume_estimate == pytest.approx(5.119e-4 / 1271, rel=0.02)
    # Table 2 levels
    levels = {f.symbol: (f.low, f.high) for f in case.factors}
    assert levels == {
        "A": (0.2, 0.4),
        "B": (13e6, 17e6),
        "C": (0.1, 0.7),
        "D": (0.02, 0.22),
        "E": (0.13, 0.37),
        "F": (0.22, 0.59),
        "G": (0.02, 0.16),
        "H": (0.19, 0.55),
    }
    assert case.wall.youngs_modulus == pytest.approx(2 * 82e6 * 1.33)
    assert case.process.lift_speed == 0.014 and case.process.ke_threshold == 1e-6
    # the paper gives its lab mean only (section 3.2.1: 22.1 deg, the whole-boundary fit), no readings
    assert case.lab.repose_angle_mean == 22.1 and case.lab.repose_angles == ()
    assert case.lab.measurand == "whole" and case.lab.readings_source == "published-mean"
    # the geometry chosen by measurement (docs/instrument.md): 500 beans, 60 x 220 mm
    assert case.process.bean_count == 500 and case.geometry.cylinder_diameter == 0.060


def test_rayleigh_time_matches_hand_calculation():
    case = load_case(SMOKE)
    # T_R = pi r sqrt(rho/G) / (0.1631 nu + 0.8766), G = E / (2 (1 + nu)), E = 15 MPa, nu = 0.3
    g = 15e6 / 2.6
    expected = math.pi * 2.825e-3 * math.sqrt(1271 / g) / (0.1631 * 0.3 + 0.8766)
    assert case.rayleigh_time(case.defaults()) == pytest.approx(expected, rel=1e-12)
    assert expected == pytest.approx(1.42e-4, rel=0.01)  # liggghts-notes.md
    assert case.timestep(case.defaults()) == pytest.approx(0.14 * expected)


def test_overrides_by_name_symbol_and_path():
    case = load_case(
        SMOKE,
        dict(
            [
                parse_override("C=0.3"),
                parse_override("rolling_friction_pp=0.05"),
                parse_override("process.lift_speed=0.02"),
            ]
        ),
    )
    assert case.factor("C").default == 0.3
    assert case.factor("D").default == 0.05
    assert case.process.lift_speed == 0.02


def _write(tmp_path, old, new, count=1):
    text = SMOKE.read_text()
    assert old in text, old
    p = tmp_path / "bad.toml"
    p.write_text(text.replace(old, new, count))
    return p


BAD = [
    ("missing field", "lift_speed = 0.05", "", "process.lift_speed", "missing required field"),
    ("unknown field", "lift_speed = 0.05", "lift_speed = 0.05\nlift_sped = 1", "process.lift_sped", "unknown field"),
    ("wrong type", "bean_count = 100", 'bean_count = "many"', "process.bean_count", "wrong type"),
    ("friction < 0", "default = 0.1338", "default = -0.1", "factors.static_friction_pp.default", "[0, inf]"),
    ("restitution 0", "default = 0.25", "default = 0.0", "factors.restitution_pp.default", "(0, 1]"),
    ("restitution > 1", "high = 0.55", "high = 1.2", "factors.restitution_pw.high", "(0, 1]"),
    ("poisson 0.5", "default = 0.3\n", "default = 0.5\n", "factors.poisson_bean.default", "(0, 0.5)"),
    ("young floor", "low = 13e6", "low = 4e6", "factors.youngs_modulus_bean.low", "[5e+06, inf] Pa"),
    (
        "cylinder < bean",
        "cylinder_diameter = 0.050",
        "cylinder_diameter = 0.012",
        "geometry.cylinder_diameter",
        "smaller than the bean",
    ),
    ("bean count 0", "bean_count = 100", "bean_count = 0", "process.bean_count", "[1, 1e+06]"),
    ("low >= high", "low = 0.1\nhigh = 0.7", "low = 0.7\nhigh = 0.1", "factors.static_friction_pp", "below high"),
    ("bad rolling model", 'rolling_model = "epsd2"', 'rolling_model = "magic"', "contact.rolling_model", "epsd2, cdt"),
    (
        "bad rolling convention",
        'rolling_convention = "liggghts"',
        'rolling_convention = "rocky"',
        "contact.rolling_convention",
        "edem, liggghts",
    ),
    (
        "bad rolling lever",
        'rolling_lever = "centre_of_mass"',
        'rolling_lever = "tip"',
        "contact.rolling_lever",
        "centre_of_mass, sphere",
    ),
    ("too many beans", "bean_count = 100", "bean_count = 5000", "process.bean_count", "fits"),
]


@pytest.mark.parametrize("label,old,new,field,allowed", BAD, ids=[b[0] for b in BAD])
def test_bad_case_one_line_exit_2(tmp_path, label, old, new, field, allowed):
    p = _write(tmp_path, old, new)
    with pytest.raises(InputError) as info:
        load_case(p)
    msg = str(info.value)
    assert str(p) in msg and field in msg and allowed in msg
    # the CLI prints it as one line, exit code 2, no traceback
    out = subprocess.run([sys.executable, "-m", "rkbcal.cli", "check", str(p)], capture_output=True, text=True)
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "Traceback" not in out.stderr
    assert field in out.stderr


def test_not_toml_and_missing_file(tmp_path):
    p = tmp_path / "x.toml"
    p.write_text("this is = = not toml")
    with pytest.raises(InputError, match="not valid TOML"):
        load_case(p)
    with pytest.raises(InputError, match="case file not found"):
        load_case(tmp_path / "nope.toml")


LAB_SETUP = "[lab]\ntube_diameter = 0.05\ntube_height = 0.08\nbean_count = 100\n"


def _with_lab(tmp_path, drop=(), lab=LAB_SETUP):
    text = SMOKE.read_text().split("[lab]")[0]
    for line in drop:
        assert line in text, line
        text = text.replace(line, "")
    p = tmp_path / "lab.toml"
    p.write_text(text + lab)
    return p


def test_lab_setup_defines_the_tube_and_fill(tmp_path):
    case = load_case(
        _with_lab(tmp_path, drop=("cylinder_diameter = 0.050", "cylinder_height = 0.080", "bean_count = 100"))
    )
    assert case.lab.setup_stated
    assert (case.geometry.cylinder_diameter, case.geometry.cylinder_height, case.process.bean_count) == (
        0.05,
        0.08,
        100,
    )
    # stated in both places alike is fine too
    assert load_case(_with_lab(tmp_path)).lab.setup_stated
    assert not load_case(SMOKE).lab.setup_stated


@pytest.mark.parametrize(
    "lab, field, words",
    [
        (
            "[lab]\ntube_diameter = 0.06\ntube_height = 0.08\nbean_count = 100\n",
            "geometry.cylinder_diameter",
            "differs from lab.tube_diameter",
        ),
        (
            "[lab]\ntube_diameter = 0.05\ntube_height = 0.08\nbean_count = 90\n",
            "process.bean_count",
            "differs from lab.bean_count",
        ),
        ("[lab]\nbean_count = 100\nfill_mass = 0.05\n", "lab.fill_mass", "not both"),
        ("[lab]\ntube_diameter = -0.05\n", "lab.tube_diameter", "out of range"),
    ],
)
def test_lab_setup_conflicts_are_one_line(tmp_path, lab, field, words):
    r = subprocess.run(
        [sys.executable, "-m", "rkbcal.cli", "check", str(_with_lab(tmp_path, lab=lab))], capture_output=True, text=True
    )
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and words in lines[0], lines


def test_check_says_when_the_setup_is_a_default(tmp_path):
    r = subprocess.run([sys.executable, "-m", "rkbcal.cli", "check", str(SMOKE)], capture_output=True, text=True)
    assert r.returncode == 0 and "tube and fill not stated" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "not stated" not in r.stdout  # said once
    assert "passed through" in r.stdout  # the smoke case keeps LIGGGHTS's meaning
    assert "from 6 ILLUSTRATIVE readings" in r.stdout and "band fit" in r.stdout
    r = subprocess.run(
        [sys.executable, "-m", "rkbcal.cli", "check", str(SMOKE.parent / "rkb.toml")], capture_output=True, text=True
    )
    assert r.returncode == 0 and "D x 3.604, G x 1.802" in r.stdout  # EDEM's coefficients, converted
    # 500 beans of 402.9 mm3 at packing 0.55 in a 60 mm tube: 0.2015 L / (0.55 * 2.827e-3 m2) = 130 mm
    assert "fill: 500 beans, about 130 mm high (2.2 tube diameters" in r.stdout
    assert "target: 22.1 deg, whole-boundary fit, the paper's" in r.stdout and "a published mean" in r.stdout
    r = subprocess.run(
        [sys.executable, "-m", "rkbcal.cli", "check", str(_with_lab(tmp_path))], capture_output=True, text=True
    )
    assert r.returncode == 0 and r.stderr == "" and "the lab's set-up" in r.stdout
