"""`rkbcal calibrate` against several targets at once (issue 26, item 4).

The synthetic backend (``testing.SyntheticBackend``) reads two prescribed responses of known form: the
repose angle, rising with C and D, and the fill's bulk density, falling with C and rising with D, so their
level lines cross at one known point, the hidden truth. The lab values are what a run at the truth reads,
so the truth is consistent with both targets by construction, and the test asks what a user would: does
the joint set contain the truth, is it smaller than the angle's own set, and is the answer near the truth.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from rkbcal import testing
from rkbcal.cli import main
from rkbcal.run.runner import Runner, Task
from rkbcal.stages import calibrate as cal
from rkbcal.stats import gp

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "cases" / "smoke.toml"
TRUTH = {"C": 0.3, "D": 0.1}  # natural units, inside the smoke box (C 0.1..0.7, D 0.02..0.22)
ANGLE_SD, BULK_SD = 0.3, 3.0  # the prescribed per-run noise, deg and kg/m^3
PNG = b"\x89PNG\r\n\x1a\n"


def angle(c: float, d: float) -> float:
    u, v = (c - 0.1) / 0.6, (d - 0.02) / 0.2
    return 18.0 + 12.0 * u + 6.0 * v + 4.0 * u * u - 2.0 * u * v


def bulk(c: float, d: float) -> float:
    u, v = (c - 0.1) / 0.6, (d - 0.02) / 0.2
    return 700.0 - 200.0 * u + 100.0 * v


class TwoTargets(testing.SyntheticBackend):
    """Both responses, with per-job normal noise (seeded by the job id) when ``noise``."""

    def __init__(self, noise: bool = True):
        super().__init__()
        self.noise = noise

    def respond(self, point, seed, params):
        c, d = point["static_friction_pp"], point["rolling_friction_pp"]
        a, b = angle(c, d), bulk(c, d)
        if self.noise:
            h = int(hashlib.sha256(params["job_id"].encode()).hexdigest()[:15], 16)
            za, zb = np.random.default_rng(h).normal(0.0, 1.0, 2)
            a, b = a + ANGLE_SD * za, b + BULK_SD * zb
        return testing.Outcome("ok", a, responses={"bulk_density": b})


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """The 'lab' values: what a noiseless run at the truth reads (the estimators' small bias included)."""
    from rkbcal.case import load_case

    w = tmp_path_factory.mktemp("truth")
    (r,) = Runner(w, backend=TwoTargets(noise=False)).run([Task(load_case(SMOKE), TRUTH, 0)], stage="truth")
    return {"repose_angle": float(r["repose_angle"]), "bulk_density": float(r["bulk_density"])}


@pytest.fixture(scope="module")
def joint(tmp_path_factory, lab):
    w = tmp_path_factory.mktemp("joint") / "w"
    out = cal.calibrate(
        w,
        SMOKE,
        runner=Runner(w, backend=TwoTargets(), jobs=2),
        factors="C,D",
        budget=40,
        targets=lab,
        noise_sd=ANGLE_SD,
        noise_sds={"bulk_density": BULK_SD},
        tolerance=0.01,
    )
    return w, out


def test_the_joint_set_holds_the_truth_and_is_smaller_than_either_response_alone(joint, lab):
    w, out = joint
    js = out.joint_set_stats
    assert [t["response"] for t in out.targets] == ["repose_angle", "bulk_density"]
    assert [t["value"] for t in out.targets] == [lab["repose_angle"], lab["bulk_density"]]
    frame = pd.read_csv(w / "calibrate" / "joint_set.csv")
    assert len(frame) == js["set_points"] > 0
    box = gp.Box([0.1, 0.02], [0.7, 0.22])
    u_truth = box.unit([TRUTH["C"], TRUTH["D"]])
    u_set = box.unit(frame[["C", "D"]].to_numpy())
    assert np.linalg.norm(u_set - u_truth, axis=1).min() < 0.02  # a grid step of the 101 x 101 set grid is 0.01
    by = js["by_response"]
    assert js["set_fraction"] < 0.5 * by["repose_angle"]["set_fraction"]
    assert js["set_fraction"] < 0.5 * by["bulk_density"]["set_fraction"]
    assert js["set_area"] == pytest.approx(js["area_against_primary"] * by["repose_angle"]["set_area"], rel=1e-9)
    # one angle leaves a band across the D range; the two together pin D
    angle_set = pd.read_csv(w / "calibrate" / "solution_set.csv")
    assert angle_set["D"].max() - angle_set["D"].min() > 0.5 * (0.22 - 0.02)
    assert js["D_set_max"] - js["D_set_min"] < 0.5 * (angle_set["D"].max() - angle_set["D"].min())
    assert js["D_set_min"] <= TRUTH["D"] <= js["D_set_max"] and js["C_set_min"] <= TRUTH["C"] <= js["C_set_max"]


def test_the_best_point_meets_both_targets_near_the_truth(joint, lab):
    w, out = joint
    assert abs(out.best["C"] - TRUTH["C"]) < 0.05 and abs(out.best["D"] - TRUTH["D"]) < 0.04
    for t in out.targets:
        assert abs(t["at_best"]["mu"] - t["value"]) <= t["delta"] + 3 * t["at_best"]["sd"]
    summary = pd.read_csv(w / "calibrate" / "summary.csv").iloc[0]
    assert summary["targets"] == "repose_angle,bulk_density"
    assert summary["measured_bulk_density"] == pytest.approx(lab["bulk_density"])
    assert summary["probability"] == pytest.approx(
        summary["probability_primary"] * summary["probability_bulk_density"], rel=1e-6
    )
    report = json.loads((w / "calibrate" / "calibrate.json").read_text())
    assert report["joint_set"]["set_points"] == out.joint_set_stats["set_points"]
    assert (w / "calibrate" / "solution_set-bulk_density.csv").is_file()
    assert (w / "calibrate" / "sets.png").read_bytes()[:8] == PNG


def test_the_cli_prints_every_target_and_the_joint_set(joint, lab):
    w, out = joint
    res = CliRunner().invoke(
        main,
        [
            "calibrate",
            "--workdir",
            str(w),
            "--factors",
            "C,D",
            "--budget",
            "40",
            "--target",
            f"{lab['repose_angle']!r}",
            "--target",
            f"bulk_density={lab['bulk_density']!r}",
            "--noise-sd",
            str(ANGLE_SD),
            "--noise-sd",
            f"bulk_density={BULK_SD}",
            "--batch",
            "2",
        ],
        obj={"backend": TwoTargets()},
    )
    assert res.exit_code == 0, res.output
    assert "and bulk_density" in res.output and "joint set (in every target's 95 % set)" in res.output
    assert f"runs: {out.runs_used} of a budget of 40 (0 new" in res.output  # a replay: every run is in its job dir


@pytest.mark.parametrize(
    "args, says",
    [
        (["--target", "porosity=0.4"], "'porosity' is not a response of the rcm experiment; allowed: repose_angle"),
        (["--target", "bulk_density=-5"], "allowed: a bulk_density in (0, 20000) kg/m^3"),
        (["--target", "=5"], "no response name before '='"),
        (["--target", "22.1", "--target", "23"], "a bare VALUE is given twice"),
        (["--response", "bulk_density"], "missing measured bulk density; allowed: lab.bulk_densities"),
        (["--noise-sd", "bulk_density=0"], "allowed: a positive per-run sd in kg/m^3"),
    ],
)
def test_bad_targets_get_one_line_and_exit_code_2(tmp_path, args, says):
    res = CliRunner().invoke(main, ["calibrate", str(SMOKE), "--workdir", str(tmp_path / "w"), *args])
    assert res.exit_code == 2, res.output
    assert says in res.output
    assert not (tmp_path / "w" / "calibrate" / "summary.csv").exists()


def test_the_report_shows_each_target_its_set_and_the_joint_set(joint, lab):
    from rkbcal import report

    w, out = joint
    got = report.write_report(w)
    assert got.sections["calibrate"] == "done"
    html = got.path.read_text()
    js = out.joint_set_stats
    assert "joint solution set (in every target" in html
    assert f"{100 * js['set_fraction']:.3g} % of the box" in html
    assert "95 % solution set of bulk_density" in html and "bulk_density there" in html
    assert "Each target&#39;s 95 % solution set and their intersection (sets.png)" in html
    assert html.count("data:image/png;base64") >= 2  # surface.png and sets.png, embedded
