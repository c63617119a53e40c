"""Responses, plural (issue 26): every run yields named responses, and a stage analyses any of them.

The synthetic backend (rkbcal.testing) writes, through the raising cylinder's stand-in, a lattice pile at a
prescribed angle and a fill of the case's beans at a prescribed bulk density; the real estimators read both.
The prescribed responses are linear in C and D with known coefficients, so the screen of each response must
find its own effects, from the same runs (no run is made twice)."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from rkbcal import testing
from rkbcal.cli import main
from rkbcal.errors import InputError
from rkbcal.run.runner import Runner
from rkbcal.stages.screen import screen
from rkbcal.stages.validate import validate

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "cases" / "smoke.toml"

# the prescribed responses: angle in deg and bulk density in kg/m3, each linear in C and D (natural units)
ANGLE = {"Intercept": 18.0, "C": 30.0, "D": 20.0}
BULK = {"Intercept": 800.0, "C": -300.0, "D": 0.0}


class TwoResponses(testing.SyntheticBackend):
    def respond(self, point, seed, params):
        c, d = point["static_friction_pp"], point["rolling_friction_pp"]
        return testing.Outcome(
            "ok",
            ANGLE["Intercept"] + ANGLE["C"] * c + ANGLE["D"] * d,
            responses={"bulk_density": BULK["Intercept"] + BULK["C"] * c + BULK["D"] * d},
            wall_time=0.01,
            cpu_time=0.01,
        )


@pytest.fixture(scope="module")
def screened(tmp_path_factory):
    w = tmp_path_factory.mktemp("responses") / "w"
    backend = TwoResponses()
    angle = screen(w, SMOKE, runner=Runner(w, backend=backend), repeats=1)
    started = backend.started
    bulk = screen(w, runner=Runner(w, backend=backend), repeats=1, response="bulk_density")
    return w, angle, bulk, started, backend.started


def test_a_run_holds_both_responses(screened):
    w, angle, *_ = screened
    job = angle.runs["job_id"].iloc[0]
    rec = json.loads((w / "jobs" / job / "result.json").read_text())
    assert set(rec["responses"]) == {"repose_angle", "bulk_density"}
    bd = rec["responses"]["bulk_density"]
    assert bd["unit"] == "kg/m^3" and bd["estimator_version"] == rec["estimator_versions"]["bulk_density"]
    assert set(rec["responses"]["repose_angle"]["readings"]) == {"band", "whole"}
    runs = pd.read_csv(w / "screen" / "runs.csv")
    assert {"repose_angle", "bulk_density", "bulk_density_quality"} <= set(runs.columns)
    # the stand-in fill reads its prescribed density to within 3 % (beans at the wall are cut)
    c, d = runs["C"], runs["D"]
    want = BULK["Intercept"] + BULK["C"] * c + BULK["D"] * d
    assert ((runs["bulk_density"] / want - 1).abs() < 0.03).all()


def test_each_response_screened_from_the_same_runs(screened):
    w, angle, bulk, started, after = screened
    assert after == started  # the second screen ran nothing
    assert (w / "screen" / "summary.json").is_file() and (w / "screen-bulk_density" / "summary.json").is_file()
    s = json.loads((w / "screen-bulk_density" / "summary.json").read_text())
    assert s["response"] == "bulk_density" and s["unit"] == "kg/m^3"
    assert json.loads((w / "screen" / "summary.json").read_text())["response"] == "repose_angle"
    # effects in coded units: coefficient = slope x half-range; C dominates the bulk density, D does not
    eff = bulk.effects.set_index("symbol")["coefficient"]
    half = {f.symbol: 0.5 * (f.high - f.low) for f in load_factors()}
    # (the stand-in fill reads within 3 % of its prescribed density, not equally at both levels: 10 %)
    assert eff["C"] == pytest.approx(BULK["C"] * half["C"], rel=0.1)
    assert abs(eff["D"]) < 0.05 * abs(eff["C"])
    assert "C" in bulk.significant and "D" not in bulk.significant
    a_eff = angle.effects.set_index("symbol")["coefficient"]
    assert a_eff["D"] == pytest.approx(ANGLE["D"] * half["D"], rel=0.1)


def load_factors():
    from rkbcal.case import load_case

    return load_case(SMOKE).factors


def test_an_unknown_response_is_one_line(screened, tmp_path):
    w, *_ = screened
    with pytest.raises(
        InputError,
        match=r"'density' is not a response of the rcm experiment; allowed: "
        r"repose_angle, bulk_density",
    ):
        screen(w, runner=Runner(w, backend=TwoResponses()), repeats=1, response="density")
    res = CliRunner().invoke(main, ["screen", "--workdir", str(w), "--repeats", "1", "--response", "density"])
    assert res.exit_code == 2 and res.output.count("\n") == 1 and "--response" in res.output


def test_measure_prints_every_response_the_dump_allows(screened):
    """`rkbcal measure` on a job's final dump: the angle, and the bulk density of its fill beside it, both as
    the run recorded them; on a fill dump outside a job directory: the bulk density with its CASE, else one line."""
    w, angle, *_ = screened
    job = w / "jobs" / angle.runs["job_id"].iloc[0]
    rec = json.loads((job / "result.json").read_text())
    res = CliRunner().invoke(main, ["measure", str(job / "post" / "final.dump"), "--json"])
    assert res.exit_code == 0, res.output
    got = json.loads(res.output)
    assert got["repose_angle"]["mean"] == pytest.approx(rec["responses"]["repose_angle"]["value"], abs=1e-9)
    assert got["bulk_density"]["value"] == pytest.approx(rec["responses"]["bulk_density"]["value"], rel=1e-9)
    fill = ROOT / "tests" / "data" / "fill" / "smoke-seed0-fill.dump"
    res = CliRunner().invoke(main, ["measure", str(fill), str(SMOKE)])
    assert res.exit_code == 0 and "bulk_density: 693.34 kg/m^3" in res.output and "repose_angle" not in res.output
    res = CliRunner().invoke(main, ["measure", str(fill)])
    assert res.exit_code == 2 and "allowed: rkbcal measure DUMP CASE" in res.output


def test_results_csv_of_another_response(screened, tmp_path):
    """--results analyses any response column: the screen's own runs.csv, fed back with --response
    bulk_density into a new W, gives the same effects with no run."""
    w, _, bulk, *_ = screened
    runs = pd.read_csv(w / "screen" / "runs.csv")
    csv = tmp_path / "bulk.csv"
    runs[["point", "seed", *"ABCDEFGH", "bulk_density", "rolling_convention"]].to_csv(csv, index=False)
    out = screen(tmp_path / "w2", SMOKE, results=csv, response="bulk_density")
    got = out.effects.set_index("symbol")["coefficient"]
    want = bulk.effects.set_index("symbol")["coefficient"]
    assert got.to_dict() == pytest.approx(want.to_dict(), rel=1e-9)
    assert not (tmp_path / "w2" / "jobs").exists() or not any((tmp_path / "w2" / "jobs").iterdir())
    runs[["point", "seed", *"ABCDEFGH", "rolling_convention"]].to_csv(csv, index=False)
    with pytest.raises(InputError, match=r"bulk_density: missing column"):
        screen(tmp_path / "w3", SMOKE, results=csv, response="bulk_density")


def test_validate_tests_every_response(tmp_path):
    """validate tests each response: the bulk density at a point against the lab's mean of it (its RE with a CI
    and the TOST at the same margin), beside the angle's own statistics."""
    case = tmp_path / "bulk.toml"
    case.write_text(SMOKE.read_text().replace("[lab]\n", "[lab]\nbulk_densities = [760.0, 770.0, 765.0]\n", 1))
    w = tmp_path / "w"
    out = validate(w, case, runner=Runner(w, backend=TwoResponses()), at={"C": 0.1, "D": 0.03}, repeats=4, render=False)
    rows = pd.read_csv(out.files["responses"])
    assert list(rows["response"]) == ["bulk_density"] and rows["n_valid"].iloc[0] == 4
    r = rows.iloc[0]
    want = BULK["Intercept"] + BULK["C"] * 0.1 + BULK["D"] * 0.03  # 770: the stand-in reads it within 3 %
    assert r["target"] == pytest.approx(765.0) and abs(r["mean"] / want - 1) < 0.03
    assert r["relative_error_signed_percent"] == pytest.approx(100 * (r["mean"] - 765.0) / 765.0)
    assert (
        r["relative_error_ci_low_percent"] <= r["relative_error_signed_percent"] <= r["relative_error_ci_high_percent"]
    )
    assert r["tost_verdict"] in ("equivalent within ±1 %", "not shown")
    report = json.loads(out.files["report"].read_text())
    assert report["responses"][0]["response"] == "bulk_density"
