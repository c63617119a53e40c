"""The cost per run that `rkbcal check` prints: scaled from the reference runs, or measured."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from rkbcal.case import load_case
from rkbcal.cli import main
from rkbcal.run import cost

ROOT = Path(__file__).resolve().parent.parent


def test_scaling_is_by_spheres_and_steps():
    ref = cost.scaled_cost(cost.REFERENCE_SPHERES, cost.REFERENCE_TIMESTEP)
    assert ref.cpu_s == pytest.approx(cost.REFERENCE_CPU_S)
    # twice the spheres and half the time step: four times the work
    c = cost.scaled_cost(2 * cost.REFERENCE_SPHERES, cost.REFERENCE_TIMESTEP / 2)
    assert c.cpu_s == pytest.approx(4 * cost.REFERENCE_CPU_S)
    assert (c.low_s, c.high_s) == pytest.approx(tuple(4 * x for x in cost.REFERENCE_SPREAD_CPU_S))
    assert c.source == "scaled"


def test_measured_cost_is_the_median_of_finished_runs():
    c = cost.measured_cost([100.0, 300.0, 200.0, None])
    assert (c.cpu_s, c.low_s, c.high_s, c.n_runs, c.source) == (200.0, 100.0, 300.0, 3, "measured")
    assert cost.measured_cost([]) is None


def test_rkb_is_the_reference_itself():
    case = load_case(ROOT / "cases" / "rkb.toml")
    c = cost.case_cost(case)
    # rkb.toml is the reference case: at its default point the scaling is close to 1
    assert c.cpu_s == pytest.approx(cost.REFERENCE_CPU_S, rel=0.1)


def _job(w: Path, name: str, case: str, bean_count: int, cpu: float, status: str = "ok") -> None:
    d = w / "jobs" / name
    d.mkdir(parents=True)
    (d / "params.json").write_text(json.dumps({"case": case, "job_id": name}))
    (d / "result.json").write_text(
        json.dumps({"job_id": name, "status": status, "bean_count": bean_count, "cpu_time": cpu})
    )


def test_check_reads_the_cases_own_runs(tmp_path):
    w = tmp_path / "w"
    _job(w, "a" * 16, "smoke", 100, 20.0)
    _job(w, "b" * 16, "smoke", 100, 30.0)
    _job(w, "c" * 16, "smoke", 100, 40.0)
    _job(w, "d" * 16, "smoke", 100, 999.0, status="failed")  # not a finished run
    _job(w, "e" * 16, "other", 100, 999.0)  # another case
    _job(w, "f" * 16, "smoke", 250, 999.0)  # another fill
    smoke = tmp_path / "smoke.toml"
    shutil.copy(ROOT / "cases" / "smoke.toml", smoke)
    out = CliRunner().invoke(main, ["check", str(smoke), "--workdir", str(w)])
    assert out.exit_code == 0, out.output
    line = next(s for s in out.output.splitlines() if s.startswith("cost:"))
    assert line.startswith("cost: 30 CPU-s per run (median of 3 finished runs of this case; range 20-40)")
    out = CliRunner().invoke(main, ["check", str(smoke)])
    line = next(s for s in out.output.splitlines() if s.startswith("cost:"))
    assert "scaled by spheres x time steps" in line and "no run of this case measured yet" in line


def test_the_reference_is_what_the_committed_records_hold():
    runs = {}
    for f in (ROOT / "docs" / "data").glob("**/jobs/*/result.json"):
        r = json.loads(f.read_text())
        p = json.loads((f.parent / "params.json").read_text())
        if r.get("status") == "ok" and r.get("cpu_time") and p.get("case") == "rkb" and r.get("bean_count") == 500:
            runs[r["job_id"]] = float(r["cpu_time"])
    assert len(runs) >= cost.REFERENCE_RUNS  # later parts add runs; the reference is a snapshot
    import statistics

    assert statistics.median(runs.values()) == pytest.approx(cost.REFERENCE_CPU_S, rel=0.1)


def test_check_workdir_that_is_not_a_folder_is_one_line(tmp_path):
    """Bad input: --workdir naming a file gets one error line, exit 2; a W not made yet is read as empty
    and left unmade (check writes nothing)."""
    f = tmp_path / "afile"
    f.write_text("x")
    out = CliRunner().invoke(main, ["check", str(ROOT / "cases" / "smoke.toml"), "--workdir", str(f)])
    assert out.exit_code == 2
    lines = [s for s in out.output.splitlines() if s.strip()]
    assert len(lines) == 1 and "--workdir" in lines[0] and str(f) in lines[0] and "is a file" in lines[0]
    w = tmp_path / "not-yet"
    out = CliRunner().invoke(main, ["check", str(ROOT / "cases" / "smoke.toml"), "--workdir", str(w)])
    assert out.exit_code == 0, out.output
    assert "no run of this case measured yet" in out.output and not w.exists()
