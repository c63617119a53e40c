"""`rkbcal full-run` (rkbcal.pipeline): the chain lab -> screen -> ascent -> ccd -> optimize -> validate.

* A synthetic backend (``FakeEngine``, a :class:`rkbcal.testing.SyntheticBackend`, also used by
  tests/test_report.py) injected through the runner (``Runner(w, backend=fake)``) or the CLI
  (``main(obj={"backend": fake})``): each run writes a LIGGGHTS log and a final dump of a cone at a known
  response, which the real job code and estimator measure, so the chain, its rules, resume and the record
  are tested without LIGGGHTS (about a second per run: the estimator).
* ``@pytest.mark.liggghts``: the smoke full run on the real engine, then its report.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from rkbcal import pipeline, testing
from rkbcal.cli import main
from rkbcal.errors import InputError
from rkbcal.run.runner import Runner

ROOT = Path(__file__).resolve().parent.parent
RKB = ROOT / "cases" / "rkb.toml"
SMOKE = ROOT / "cases" / "smoke.toml"
LAB = ROOT / "cases" / "lab-example"


def linear_response(point: dict, seed: int) -> float:
    """C and D matter (both significant in the screening), every factor adds a little noise."""
    c, d = point["static_friction_pp"], point["rolling_friction_pp"]
    noise = 0.15 * math.sin(
        3.1 * seed + 11.0 * c + 17.0 * d + 5.0 * point["restitution_pp"] + 2.0 * point["poisson_bean"]
    )
    return 10.0 + 40.0 * c + 60.0 * d + noise


def c_only_response(point: dict, seed: int) -> float:
    """Only C matters: the screening finds one significant factor and the rule adds the next by |t|."""
    c = point["static_friction_pp"]
    noise = 0.6 * math.sin(
        3.1 * seed
        + 11.0 * c
        + 23.0 * point["rolling_friction_pp"]
        + 7.0 * point["restitution_pw"]
        + 5.0 * point["poisson_bean"]
    )
    return 12.0 + 30.0 * c + 20.0 * point["rolling_friction_pp"] + noise


# the engine version the fake's logs print; engine.version_of keeps "LIGGGHTS (Version X, ...)"'s X up to the
# first ")" or ",", so the old fake's "3.8.0 (fake)" cannot come back from a log
FAKE_VERSION = "3.8.0-fake"


class FakeEngine(testing.SyntheticBackend):
    """A synthetic response, with the wall time and version the report's cost table reads (the MPI ranks
    are the runner's, ``Runner(w, backend=fake, ranks=k)``, as for LIGGGHTS)."""

    version = FAKE_VERSION

    def __init__(self, response=linear_response, wall: float = 36.0):
        super().__init__(response)
        self.wall_time = wall


def fake_runner(w, fake: FakeEngine, **kw) -> Runner:
    """The runner of a library call on the fake backend (a stage without one would run LIGGGHTS)."""
    return Runner(w, backend=fake, **kw)


FAST = {"optimize_seeds": 2, "optimize_iterations": 200}


@pytest.fixture
def fake_engine():
    return FakeEngine()


def test_presets_and_overrides():
    assert pipeline.make_settings("paper") == pipeline.Settings()
    p = pipeline.make_settings("paper")
    assert (p.repeats, p.ascent_steps, p.ccd_center_points, p.validate_repeats) == (None, 8, 5, None)
    s = pipeline.make_settings("smoke")
    assert (s.repeats, s.ascent_steps, s.ccd_center_points, s.validate_repeats) == (1, 3, 2, 2)
    o = pipeline.make_settings("smoke", {"ascent_steps": 5, "ccd_center_points": None}, repeats=2)
    assert (o.repeats, o.ascent_steps, o.ccd_center_points) == (2, 5, 2)
    with pytest.raises(InputError, match="unknown preset"):
        pipeline.make_settings("huge")
    with pytest.raises(InputError, match="unknown stage option"):
        pipeline.make_settings("paper", {"stepz": 3})


def test_factor_rule():
    eff = pd.DataFrame({"symbol": list("ABCDE"), "t": [0.5, -3.0, 9.0, 1.0, -0.2]})
    assert pipeline.choose_factors(eff, ["C", "B"])[0] == ["C", "B"]
    chosen, why = pipeline.choose_factors(eff, ["C"])
    assert chosen == ["C", "B"] and "largest |t|" in why and "B |t| 3" in why
    chosen, why = pipeline.choose_factors(eff, [])
    assert chosen == ["C", "B"] and "none" in why
    assert pipeline.choose_factors(eff, ["A", "D", "E"])[0] == ["A", "D", "E"]


def test_fake_full_run_end_to_end_and_resume(fake_engine, tmp_path):
    w = tmp_path / "w"
    lines = []
    out = pipeline.full_run(
        w,
        SMOKE,
        runner=fake_runner(w, fake_engine, jobs=2),
        lab=LAB,
        preset="smoke",
        stage_options=FAST,
        echo=lines.append,
    )
    assert [s.stage for s in out.stages] == ["lab", "screen", "ascent", "ccd", "optimize", "validate"]
    assert all(s.status == "done" for s in out.stages), out.stages
    assert out.decisions["screen_significant"][:2] == ["C", "D"]
    assert out.decisions["ascent_factors"] == ["C", "D"]
    assert out.decisions["optimize_region"] == "factorial"
    # screen 13 + ascent 3 (its start is the screening centre: shared) + ccd 4+4+2 + validate 2
    by = {s.stage: s for s in out.stages}
    assert by["screen"].simulations == 13 and by["screen"].new_jobs == 13
    assert by["ascent"].simulations == 3 and by["ascent"].new_jobs == 2
    assert by["ccd"].simulations == 10
    assert by["validate"].simulations == 2 and by["validate"].new_jobs == 2
    assert out.simulations == fake_engine.started == 13 + 2 + by["ccd"].new_jobs + 2
    for f in (
        "lab/summary.csv",
        "screen/effects.csv",
        "ascent/region.csv",
        "ccd/model.json",
        "optimize/summary.csv",
        "validate/summary.csv",
        "pipeline/full_run.json",
    ):
        assert (w / f).is_file(), f
    rec = json.loads((w / "pipeline" / "full_run.json").read_text())
    assert rec["status"] == "done" and rec["preset"] == "smoke" and rec["settings"]["ascent_steps"] == 3
    assert rec["distinct_jobs"] == out.simulations
    text = "\n".join(lines)
    assert "ascent factors: C, D" in text and "recommended" in text and "full-run: done" in text

    # resume: nothing is simulated again, the same answer comes out
    started = fake_engine.started
    again = pipeline.full_run(
        w, SMOKE, runner=fake_runner(w, fake_engine, jobs=2), lab=LAB, preset="smoke", stage_options=FAST
    )
    assert fake_engine.started == started
    assert again.new_jobs == 0
    assert again.decisions["recommended"] == pytest.approx(out.decisions["recommended"])


def test_one_significant_factor_is_topped_up_by_t(tmp_path):
    w = tmp_path / "w"
    fake = FakeEngine(response=c_only_response)
    out = pipeline.full_run(w, SMOKE, runner=fake_runner(w, fake, jobs=2), preset="smoke", stage_options=FAST)
    sig = out.decisions["screen_significant"]
    chosen = out.decisions["ascent_factors"]
    assert len(chosen) >= 2 and chosen[: len(sig)] == sig[: len(chosen)]
    if len(sig) < 2:
        assert "largest |t|" in out.decisions["ascent_factors_why"]
        eff = pd.read_csv(tmp_path / "w" / "screen" / "effects.csv").set_index("symbol")
        others = eff.drop(index=sig)
        assert chosen[len(sig)] == others["t"].abs().idxmax()
    assert out.stages[-1].status == "done"


def test_forced_factors(fake_engine, tmp_path):
    w = tmp_path / "w"
    out = pipeline.full_run(
        w, SMOKE, runner=fake_runner(w, fake_engine, jobs=2), preset="smoke", stage_options={**FAST, "factors": "C,E"}
    )
    assert out.decisions["ascent_factors"] == "C,E"
    region = pd.read_csv(tmp_path / "w" / "ascent" / "region.csv")
    assert list(region["symbol"]) == ["C", "E"]


def test_different_case_in_workdir_is_refused(fake_engine, tmp_path):
    w = tmp_path / "w"
    w.mkdir()
    (w / "case.toml").write_text(RKB.read_text())
    with pytest.raises(InputError, match="different case.toml"):
        pipeline.full_run(w, SMOKE, runner=fake_runner(w, fake_engine), preset="smoke")
    assert fake_engine.started == 0


def test_stage_failure_is_recorded_and_cli_exits_2(tmp_path):
    """A stage's InputError stops the chain with one line; the record and a partial report say where."""
    # flat at 45 deg, far above the lab's 22.1: a stage finds no way to the target. The estimator's
    # seed-dependent 0.04-0.12 deg gives the ascent a direction, so it is optimize that fails now (the
    # model predicts 44.85..44.91 deg), where the old exactly flat fake stopped the ascent
    fake = FakeEngine(response=lambda point, seed: 45.0)
    res = CliRunner().invoke(
        main,
        ["full-run", str(SMOKE), "--workdir", str(tmp_path / "w"), "--preset", "smoke", "--quiet"],
        obj={"backend": fake},
    )
    assert res.exit_code == 2, res.output
    err = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and err[0].startswith("rkbcal: error: "), res.stderr
    rec = json.loads((tmp_path / "w" / "pipeline" / "full_run.json").read_text())
    assert rec["status"] == "failed"
    failed = [s for s in rec["stages"] if s["status"] == "failed"]
    assert len(failed) == 1 and failed[0]["stage"] in ("ascent", "ccd", "optimize")
    assert "report (partial)" in res.stdout
    assert (tmp_path / "w" / "report" / "report.html").is_file()


def test_cli_full_run_prints_the_chain_and_the_report(fake_engine, tmp_path):
    w = tmp_path / "w"
    res = CliRunner().invoke(
        main,
        [
            "full-run",
            str(SMOKE),
            "--workdir",
            str(w),
            "--preset",
            "smoke",
            "--jobs",
            "2",
            "--validate-repeats",
            "3",
            "--steps",
            "3",
            "--center-points",
            "3",
            "--retries",
            "0",
            "--backend",
            "local",
        ],
        obj={"backend": fake_engine},
    )
    assert res.exit_code == 0, res.output + res.stderr
    # the stage commands' run options (backend, retries) reach the chain's runs; --backend local takes the
    # backend injected through click's obj, which names itself in the log
    start = (w / "pipeline" / "stage.log").read_text().splitlines()[0]
    assert "backend synthetic jobs 2" in start and "retries 0" in start, start
    assert fake_engine.started == pipeline.count_jobs(w) > 0
    out = res.stdout
    for stage in ("screen", "ascent", "ccd", "optimize", "validate"):
        assert f"== {stage}" in out
    assert "lab" in out and "report: " in out
    progress = [ln for ln in res.stderr.splitlines() if ln.startswith("[")]
    assert any(" screen ok " in ln for ln in progress) and any(" validate ok " in ln for ln in progress)
    assert len(pd.read_csv(w / "validate" / "runs.csv")) == 3
    assert len(pd.read_csv(w / "ascent" / "path.csv")) == 3
    assert (pd.read_csv(w / "ccd" / "design.csv")["kind"] == "center").sum() == 3
    assert (w / "report" / "report.html").is_file()


def test_bad_case_is_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(SMOKE.read_text().replace("bean_count = 100", "bean_count = -3"))
    res = CliRunner().invoke(main, ["full-run", str(bad), "--workdir", str(tmp_path / "w")])
    assert res.exit_code == 2
    assert len([ln for ln in res.stderr.splitlines() if ln.strip()]) == 1
    assert not (tmp_path / "w" / "case.toml").exists()


def test_makefile_full_run_target():
    def dry(*args):
        p = subprocess.run(["make", "-n", "full-run", *args], cwd=ROOT, capture_output=True, text=True)
        assert p.returncode == 0, p.stderr
        return [ln for ln in p.stdout.splitlines() if "full-run" in ln and "rkbcal" in ln][-1]

    line = dry()
    assert "cases/smoke.toml" in line and "--preset smoke" in line and "--workdir work/smoke" in line
    line = dry("CASE=cases/rkb.toml", "LAB=cases/lab-example", "JOBS=2")
    assert "cases/rkb.toml" in line and "--preset paper" in line and "--lab cases/lab-example" in line
    assert "--jobs 2" in line and "--workdir work/rkb" in line
    line = dry("REPEATS=2", "STEPS=5", "CENTER_POINTS=3", "VALIDATE_REPEATS=4")
    assert re.search(r"--repeats 2 .*--steps 5 .*--center-points 3 .*--validate-repeats 4", line), line


# --------------------------------------------------------------------------- real engine


@pytest.mark.liggghts
def test_smoke_full_run_on_liggghts(smoke_full_run):
    """make full-run's chain on cases/smoke.toml with LIGGGHTS (~27 runs, a few minutes on 2 cores), then the
    report names every stage's key figure."""
    from rkbcal import report

    w, p, elapsed = smoke_full_run
    rk = str(Path(sys.executable).with_name("rkbcal"))
    print(p.stdout)
    assert p.returncode == 0, p.stderr[-3000:]
    rec = json.loads((w / "pipeline" / "full_run.json").read_text())
    assert rec["status"] == "done"
    n = pipeline.count_jobs(w)
    assert 20 <= n <= 30, n
    html = (w / "report" / "report.html").read_text()
    # key figures, each as the stage wrote it
    screen = json.loads((w / "screen" / "summary.json").read_text())
    assert f"significant factors: {', '.join(screen['significant']) or 'none'}" in html
    region = pd.read_csv(w / "ascent" / "region.csv")
    assert "region " + report.region_text(region) in html
    model = json.loads((w / "ccd" / "model.json").read_text())
    assert f"R² {model['statistics']['r2']:.4f}" in html
    opt = pd.read_csv(w / "optimize" / "summary.csv").set_index("algorithm")
    rec_point = {s: opt.loc["recommended", s] for s in region["symbol"]}
    assert "recommended point " + report.point_text(rec_point) in html
    val = pd.read_csv(w / "validate" / "summary.csv").iloc[0]
    assert report.validation_text(val) in html
    # one target with its measurand and its source, and the validation headline led by the RE and its CI
    assert "<th>Target</th><td>22.1 deg, band fit, 15-85 % of the apex height (lab.measurand &#39;band&#39;)" in html
    assert "<th>Validation</th><td>RE " in html and "(95 % CI " in html
    assert f"mean {report.num(val['mean_repose_angle'])}°" in html and "Welch p " in html
    c = report.cost(w)
    assert c["distinct_jobs"] == n and c["cpu_hours"] > 0
    assert f"{c['cpu_hours']:.3f} CPU-hours" in html
    assert "LIGGGHTS" in html and c["liggghts_versions"] and c["liggghts_versions"][0] in html
    assert html.count("data:image/png;base64,") >= 6  # pareto, ccd surface, convergence, surface, pile, lab
    print(f"smoke full run: {n} simulations, {elapsed:.0f} s wall, {c['cpu_hours']:.3f} CPU-hours")

    # resume: a second full run simulates nothing and is quick
    t1 = time.time()
    p = subprocess.run(
        [rk, "full-run", str(SMOKE), "--workdir", str(w), "--preset", "smoke", "--jobs", "2", "--lab", str(LAB)],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    progress = [ln for ln in p.stderr.splitlines() if ln.startswith("[")]
    assert progress and all("(cached)" in ln for ln in progress)  # a retried run's message follows the mark
    assert pipeline.count_jobs(w) == n
    assert time.time() - t1 < 120
