"""The stand-in engine the statistics tests run on: a Backend whose runs go through jobs.run_job,
jobs.analyse and the status logic exactly as LIGGGHTS runs do. Its piles have a known angle."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from rkbcal import pile, synthetic, testing
from rkbcal.case import load_case
from rkbcal.cli import main
from rkbcal.run import jobs
from rkbcal.run.runner import Runner, Task

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "cases" / "smoke.toml"
EST = 0.2  # deg: the estimator reads lattice cones 0.04-0.12 deg low


@pytest.fixture(scope="module")
def case():
    return load_case(SMOKE)


@pytest.mark.parametrize("angle", [15.0, 25.0, 40.0])
def test_lattice_cone_reads_its_generating_angle(angle):
    # the generating cone's slope is the known answer; the estimator's envelope of sphere tops sits
    # a little inside the cone, so it reads low, never high
    for seed in (0, 1):
        atoms = synthetic.lattice_cone(angle, 100, seed)
        assert len(atoms) == 700 and atoms["mol"].nunique() == 100
        # the innermost sphere's top is the cone's height at its distance from the axis
        rho = np.hypot(atoms["x"], atoms["y"])
        height = math.tan(math.radians(angle)) * (rho.max() + synthetic.R_SPHERE - rho.min())
        assert atoms["z"].max() + synthetic.R_SPHERE == pytest.approx(height, rel=1e-12)
        a = pile.repose_angle(atoms)
        assert angle - EST < a.mean < angle + 0.01, (angle, seed, a.mean)
        assert a.quality == "good"


def test_lattice_cone_refuses_an_impossible_angle():
    with pytest.raises(ValueError, match="0 < angle < 90"):
        synthetic.lattice_cone(90.0, 100, 0)


def test_dump_text_round_trips_through_the_dump_reader(tmp_path):
    atoms = synthetic.lattice_cone(30.0, 100, 3)
    (tmp_path / "d.dump").write_text(synthetic.dump_text(atoms, timestep=7))
    back = pile.read_dump(tmp_path / "d.dump")
    assert back.timestep == 7 and len(back.atoms) == 700
    assert back.atoms["x"].to_numpy() == pytest.approx(atoms["x"].to_numpy(), abs=0)


def test_a_run_is_a_real_job_directory_analysed_like_liggghts(tmp_path, case):
    fake = testing.SyntheticBackend(lambda point, seed: 10.0 + 100.0 * point["static_friction_pp"])
    runner = Runner(tmp_path, backend=fake, jobs=1)
    [r] = runner.run([Task(case, case.defaults(), 0)], stage="test")
    expect = 10.0 + 100.0 * case.defaults()["static_friction_pp"]
    assert r["status"] == "ok" and expect - EST < r["repose_angle"] < expect
    d = jobs.job_dir(tmp_path, r["job_id"])
    for name in ("in.rcm", "params.json", "engine.json", "result.json", "log.liggghts", "post/final.dump"):
        assert (d / name).is_file(), name
    rec = json.loads((d / "result.json").read_text())
    # these come from analyse reading the log and the dump, not from the fake
    assert rec["liggghts_version"] == "LIGGGHTS-PUBLIC 3.8.0"
    assert rec["beans_inserted"] == rec["bean_count"] == case.process.bean_count and rec["beans_lost"] == 0
    assert rec["stop_reason"] == "settled" and rec["ke_final"] == 5e-7 and rec["rayleigh_fraction"] == 0.14
    assert rec["estimator_version"] == pile.ESTIMATOR_VERSION and rec["responses"]["repose_angle"]["quality"] == "good"
    assert rec["engine_binary"] == str(Path(testing.__file__).resolve()) and rec["backend"] == "synthetic"
    assert fake.started == 1
    # a finished job is never run again
    [again] = runner.run([Task(case, case.defaults(), 0)], stage="test")
    assert again["cached"] and again["repose_angle"] == r["repose_angle"] and fake.started == 1


@pytest.mark.parametrize(
    "status, message",
    [
        ("failed", "LIGGGHTS failed: ERROR: synthetic failure"),
        ("timeout", "wall-clock timeout"),
        ("not_settled", "kinetic energy 0.002 J not below"),
        ("lost_beans", "25 of 100 beans left the simulation box"),
        ("short_insertion", "only 50 of 100 beans inserted"),
        ("bad_dump", "truncated snapshot"),
    ],
)
def test_each_way_a_run_goes_wrong_gets_its_status_from_analyse(tmp_path, case, status, message):
    class Wrong(testing.SyntheticBackend):
        def respond(self, point, seed, params):
            return testing.Outcome(status, 25.0)

    fake = Wrong()
    [r] = Runner(tmp_path, backend=fake, jobs=1, retries=0).run([Task(case, case.defaults(), 0)], stage="test")
    assert r["status"] == status and message in r["message"], r["message"]
    if status in ("failed", "timeout"):
        assert r["repose_angle"] is None and r["log_tail"]


def test_a_failed_run_is_retried_once_with_seed_plus_1000(tmp_path, case):
    fake = testing.SyntheticBackend(lambda point, seed: 30.0, fail=lambda point, seed: seed == 0)
    [r] = Runner(tmp_path, backend=fake, jobs=1).run([Task(case, case.defaults(), 0)], stage="test")
    assert fake.started == 2 and r["status"] == "ok" and r["seed"] == 1000
    assert 30.0 - EST < r["repose_angle"] < 30.0


def test_a_record_from_another_estimator_is_measured_again_from_its_dump(tmp_path, case):
    fake = testing.SyntheticBackend(lambda point, seed: 28.0)
    runner = Runner(tmp_path, backend=fake, jobs=1)
    [r] = runner.run([Task(case, case.defaults(), 0)], stage="test")
    path = jobs.job_dir(tmp_path, r["job_id"]) / "result.json"
    rec = json.loads(path.read_text())
    path.write_text(json.dumps({**rec, "estimator_version": "old", "repose_angle": 99.0}))
    [again] = runner.run([Task(case, case.defaults(), 0)], stage="test")
    assert fake.started == 1 and again.get("reanalysed")
    assert again["repose_angle"] == pytest.approx(r["repose_angle"], abs=1e-12)
    assert json.loads(path.read_text())["previous_estimate"]["repose_angle"] == 99.0


def test_an_unreadable_record_is_rebuilt_from_the_run_not_rerun(tmp_path, case):
    fake = testing.SyntheticBackend(lambda point, seed: 28.0)
    runner = Runner(tmp_path, backend=fake, jobs=1)
    [r] = runner.run([Task(case, case.defaults(), 0)], stage="test")
    (jobs.job_dir(tmp_path, r["job_id"]) / "result.json").write_text("{torn")
    [again] = runner.run([Task(case, case.defaults(), 0)], stage="test")
    assert fake.started == 1 and again["status"] == "ok"
    assert again["repose_angle"] == pytest.approx(r["repose_angle"], abs=1e-12)


def test_the_cli_takes_a_backend_from_its_context_object(tmp_path):
    fake = testing.SyntheticBackend(lambda point, seed: 33.0)
    res = CliRunner().invoke(main, ["run", str(SMOKE), "--workdir", str(tmp_path), "--json"], obj={"backend": fake})
    assert res.exit_code == 0, res.output
    rec = json.loads(res.stdout)
    assert rec["status"] == "ok" and 33.0 - EST < rec["repose_angle"] < 33.0 and fake.started == 1


def test_a_large_case_keeps_its_bean_count_on_a_smaller_pile(tmp_path):
    # 500 beans would cost 2.5x the estimator time of the 200-bean lattice that stands in for them
    rkb = load_case(ROOT / "cases" / "rkb.toml")
    fake = testing.SyntheticBackend(lambda point, seed: 26.0)
    [r] = Runner(tmp_path, backend=fake, jobs=1).run([Task(rkb, rkb.defaults(), 0)], stage="test")
    assert r["status"] == "ok" and r["bean_count"] == r["beans_inserted"] == 500 and r["beans_lost"] == 0
    # the lattice cone's flanks by the band fit (rkb.toml targets the whole-boundary fit, which takes in the
    # lattice's flat top: lower, as docs/estimator.md derives)
    assert 26.0 - EST < r["repose_angle_band"] < 26.0 and r["repose_angle"] == r["repose_angle_whole"] < 26.0
    atoms = pile.read_dump(jobs.job_dir(tmp_path, r["job_id"]) / "post" / "final.dump").atoms
    assert len(atoms) == 7 * 200
