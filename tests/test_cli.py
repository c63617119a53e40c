"""The thin CLI: one line and exit code 2 on bad input, values printed on success."""

import math
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "cases" / "smoke.toml"


def rkbcal(*args):
    return subprocess.run([sys.executable, "-m", "rkbcal.cli", *map(str, args)], capture_output=True, text=True)


def test_angle_from_traced_boundary(tmp_path):
    rng = np.random.default_rng(1)
    rows = ["side,x,y"]
    for x in np.linspace(-100, -20, 25):  # left flank rises at 22 deg
        rows.append(f"left,{x:.4f},{math.tan(math.radians(22)) * (x + 100) + rng.normal(0, 0.05):.4f}")
    for x in np.linspace(20, 100, 25):  # right flank falls at 23 deg
        rows.append(f"right,{x:.4f},{-math.tan(math.radians(23)) * (x - 100) + rng.normal(0, 0.05):.4f}")
    csv = tmp_path / "trace.csv"
    csv.write_text("\n".join(rows) + "\n")
    out = rkbcal("angle", "--boundary", csv)
    assert out.returncode == 0, out.stderr
    values = dict(line.split(": ", 1) for line in out.stdout.splitlines())
    # the band rule and the paper's whole-side fit agree on a straight trace
    for prefix in ("", "whole_"):
        assert abs(float(values[prefix + "left"]) - 22) < 0.1 and abs(float(values[prefix + "right"]) - 23) < 0.1
        assert abs(float(values[prefix + "mean"] if prefix == "" else values["whole"]) - 22.5) < 0.1
    assert values["quality"] == "good"
    # the band: 15-85 % of the apex height (~36.6) above the toe keeps about 70 % of the 25 points per side
    assert 15 <= int(values["n_left"]) <= 20 and 15 <= int(values["n_right"]) <= 20


def test_truncated_dump_is_one_line_exit_2(tmp_path):
    dump = tmp_path / "final.dump"
    atoms = "\n".join(f"{i} 1 {i // 7 + 1} 0.0{i} 0.0 0.001 0 0 0 0.002825" for i in range(1, 40))
    dump.write_text(
        "ITEM: TIMESTEP\n100\nITEM: NUMBER OF ATOMS\n70\nITEM: BOX BOUNDS ff ff ff\n"
        "-0.1 0.1\n-0.1 0.1\n0 0.2\nITEM: ATOMS id type mol x y z vx vy vz radius\n" + atoms + "\n"
    )
    out = rkbcal("angle", dump)
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and str(dump) in out.stderr and "truncated" in out.stderr
    assert "Traceback" not in out.stderr


def test_check_prints_time_step_and_warns_above_0_2():
    out = rkbcal("check", SMOKE)
    assert out.returncode == 0 and "time step: 1.993e-05 s (0.14 of Rayleigh)" in out.stdout
    assert "beans: 100 x 7 spheres" in out.stdout
    out = rkbcal("check", SMOKE, "--set", "numerics.timestep_fraction=0.3")
    assert out.returncode == 0 and "warning" in out.stderr and "timestep_fraction" in out.stderr


def test_bad_override_exit_2():
    out = rkbcal("check", SMOKE, "--set", "Z=1")
    assert out.returncode == 2 and "unknown override 'Z'" in out.stderr


def test_angle_needs_exactly_one_input():
    out = rkbcal("angle")
    assert out.returncode == 2 and "either a DUMP" in out.stderr
