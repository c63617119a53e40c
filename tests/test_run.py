"""The RCM primitive on the real engine: case + point + seed -> deck -> LIGGGHTS -> repose angle."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from rkbcal.errors import InputError
from rkbcal.experiments import rcm
from rkbcal.run import deck as deck_mod
from rkbcal.run import engine, jobs

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "cases" / "smoke.toml"
RESULT_KEYS = {
    "status",
    "repose_angle",
    "repose_angle_left",
    "repose_angle_right",
    "repose_angle_std",
    "fit_r2",
    "bean_count",
    "beans_lost",
    "sim_time",
    "wall_time",
    "peak_memory_mb",
    "liggghts_version",
    "job_id",
    "seed",
    "point",
    "stop_reason",
    "ke_final",
    "cylinder_gap",
}

pytestmark = pytest.mark.liggghts


def test_smoke_run_is_a_valid_pile(smoke_run, smoke_case):
    workdir, r = smoke_run
    assert r["status"] == "ok", r.get("message")
    assert r["beans_inserted"] == smoke_case.process.bean_count
    assert r["bean_count"] == smoke_case.process.bean_count and r["beans_lost"] == 0
    assert r["cylinder_gap"] > 0  # the tube cleared the pile
    assert r["stop_reason"] == "settled" and r["ke_final"] < smoke_case.process.ke_threshold
    assert 10.0 < r["repose_angle"] < 50.0
    assert r["sim_time"] < smoke_case.process.max_time
    assert r["liggghts_version"].startswith("LIGGGHTS-PUBLIC")
    assert 10 < r["peak_memory_mb"] < 1000 and r["wall_time"] > 0
    # one rank: the total is that rank, not the singleton orted Open MPI starts beside it
    assert r["peak_memory_total_mb"] == r["peak_memory_mb"]
    assert r["rayleigh_fraction"] == pytest.approx(smoke_case.numerics.timestep_fraction, abs=0.01)


def test_job_directory_is_complete(smoke_run):
    workdir, r = smoke_run
    d = jobs.job_dir(workdir, r["job_id"])
    for name in (
        "params.json",
        "in.rcm",
        "cylinder.stl",
        "bean.clump",
        "log.liggghts",
        "ke.dat",
        "result.json",
        "post/final.dump",
        "post/final.vtk",
    ):
        assert (d / name).is_file(), name
    stored = jobs.load_result(d)  # the flat view: the angle lives under responses
    assert RESULT_KEYS <= set(stored)
    assert all(stored[k] is not None for k in RESULT_KEYS)
    params = json.loads((d / "params.json").read_text())
    assert params["job_id"] == r["job_id"] and params["seed"] == 0
    # the KE series ends below the threshold
    rows = [line.split() for line in (d / "ke.dat").read_text().splitlines() if not line.startswith("#")]
    assert len(rows) > 50
    assert float(rows[-1][2]) + float(rows[-1][3]) < 1e-6
    # no scratch directory left behind
    assert not list((workdir / "jobs").glob(".*.tmp"))


def test_finished_job_is_never_run_again(smoke_run, smoke_case):
    workdir, r = smoke_run
    # a second call must not start LIGGGHTS: with no engine at all it still answers
    again = jobs.run_job(smoke_case, smoke_case.defaults(), 0, workdir, binary="/nonexistent/liggghts")
    assert again["cached"] is True and again["repose_angle"] == r["repose_angle"]
    assert again["job_id"] == r["job_id"]


def test_job_id_depends_on_what_determines_the_result(smoke_case):
    base = jobs.job_spec(smoke_case, smoke_case.defaults(), 0).job_id
    assert jobs.job_spec(smoke_case, smoke_case.defaults(), 0).job_id == base
    assert jobs.job_spec(smoke_case, smoke_case.defaults(), 1).job_id != base
    assert jobs.job_spec(smoke_case, {"C": 0.2}, 0).job_id != base
    assert jobs.job_spec(smoke_case, smoke_case.defaults(), 0, ranks=2).job_id != base
    other = smoke_case.with_overrides({"geometry.wall_segments": 36})
    assert jobs.job_spec(other, other.defaults(), 0).job_id != base


def test_cli_run_prints_the_result(smoke_run):
    workdir, r = smoke_run
    out = subprocess.run(
        [sys.executable, "-m", "rkbcal.cli", "run", str(SMOKE), "--workdir", str(workdir)],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    assert f"repose angle: {r['repose_angle']:.2f} deg, " in out.stdout
    assert "cost: none now: a finished run's record, reused (it cost " in out.stdout


def test_angle_command_on_the_final_dump(smoke_run):
    workdir, r = smoke_run
    dump = jobs.job_dir(workdir, r["job_id"]) / "post" / "final.dump"
    out = subprocess.run(
        [sys.executable, "-m", "rkbcal.cli", "angle", str(dump), "--json"], capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["mean"] == pytest.approx(r["repose_angle"])


def test_liggghts_error_is_a_failed_status_with_log_tail(tmp_path, smoke_case, monkeypatch):
    real = deck_mod.render_deck
    monkeypatch.setattr(deck_mod, "render_deck", lambda p: "bogus_command_rkbcal 1\n" + real(p))
    r = jobs.run_job(smoke_case, smoke_case.defaults(), 0, tmp_path)
    assert r["status"] == "failed"
    assert "bogus_command_rkbcal" in r["message"] and "ERROR" in r["log_tail"]
    stored = json.loads((jobs.job_dir(tmp_path, r["job_id"]) / "result.json").read_text())
    assert stored["status"] == "failed"


def test_cli_reports_a_failed_run_in_one_line(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from rkbcal.cli import main

    real = deck_mod.render_deck
    monkeypatch.setattr(deck_mod, "render_deck", lambda p: "bogus_command_rkbcal 1\n" + real(p))
    res = CliRunner().invoke(main, ["run", str(SMOKE), "--workdir", str(tmp_path)])
    assert res.exit_code == 2
    err = [line for line in res.output.splitlines() if line.startswith("rkbcal: error")]
    assert len(err) == 1 and "failed" in err[0] and "result.json" in err[0]


def test_timeout_is_a_recorded_status_and_leaves_nothing_running(tmp_path, smoke_case):
    r = jobs.run_job(smoke_case, smoke_case.defaults(), 5, tmp_path, timeout=2.0)
    assert r["status"] == "timeout" and r["wall_time"] < 15
    out = subprocess.run(["pgrep", "-f", str(tmp_path)], capture_output=True, text=True)
    assert out.stdout.strip() == ""
    # retried on request only
    assert jobs.run_job(smoke_case, smoke_case.defaults(), 5, tmp_path)["cached"] is True


def test_missing_engine_is_bad_input(tmp_path, smoke_case, monkeypatch):
    monkeypatch.setenv(engine.ENV_BINARY, "/nonexistent/liggghts")
    monkeypatch.setattr(engine, "DEFAULT_BINARY", "/nonexistent/liggghts")
    monkeypatch.setattr(engine.shutil, "which", lambda name: None)
    with pytest.raises(InputError, match="LIGGGHTS engine not found"):
        jobs.run_job(smoke_case, smoke_case.defaults(), 0, tmp_path)
    assert not (tmp_path / "jobs").exists() or not any((tmp_path / "jobs").iterdir())


def test_missing_engine_cli_exit_2(tmp_path):
    env = {**os.environ, "RKBCAL_LIGGGHTS": "/nonexistent/liggghts", "PATH": "/nonexistent"}
    code = (
        "import rkbcal.run.engine as e; e.DEFAULT_BINARY='/nonexistent/liggghts'; from rkbcal.cli import main; main()"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, "run", str(SMOKE), "--workdir", str(tmp_path)],
        capture_output=True,
        text=True,
        env=env,
    )
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and "engine not found" in out.stderr and "Traceback" not in out.stderr


def test_beans_enter_at_random_orientations(smoke_run):
    """Aligned insertion (no `orientation random`) left S = 0.39 in this final pile on this
    build; 100 beans at random give S ~ 1/sqrt(100) = 0.1, and P(S > 0.25) = exp(-6.25)."""
    from rkbcal import pile

    workdir, r = smoke_run
    s, n = pile.alignment(pile.read_dump(jobs.job_dir(workdir, r["job_id"]) / rcm.FINAL_DUMP).atoms)
    assert n >= 80
    assert s < 0.25


def test_result_records_cpu_time_and_rolling_conversion(smoke_run, smoke_case):
    workdir, r = smoke_run
    assert 0 < r["cpu_time"] <= 1.1 * r["wall_time"] + 1
    params = json.loads((jobs.job_dir(workdir, r["job_id"]) / "params.json").read_text())
    k = smoke_case.rolling_scale
    assert params["rolling_convention"] == smoke_case.rolling_convention
    assert params["rolling_friction_engine"]["pp"] == pytest.approx(params["point"]["rolling_friction_pp"] * k.pp)
    assert params["rolling_friction_engine"]["pw"] == pytest.approx(params["point"]["rolling_friction_pw"] * k.pw)
