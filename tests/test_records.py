"""`rkbcal records save | restore`: a work directory's records without the dumps, committed and put
back, resume a stage without running its finished jobs again (real LIGGGHTS smoke record)."""

import json
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from rkbcal.cli import main
from rkbcal.errors import InputError
from rkbcal.experiments import rcm
from rkbcal.run import jobs
from rkbcal.run.records import restore_records, save_records

pytestmark = pytest.mark.liggghts
SMOKE = Path(__file__).resolve().parent.parent / "cases" / "smoke.toml"


def smoke_workdir(smoke_run, tmp_path, smoke_case):
    """A private W holding the shared smoke job, a stage file and a case.toml."""
    src_w, r = smoke_run
    w = tmp_path / "W"
    shutil.copytree(jobs.job_dir(src_w, r["job_id"]), jobs.job_dir(w, r["job_id"]))
    (w / "validate").mkdir()
    (w / "validate" / "runs.csv").write_text(f"seed,repose_angle\n0,{r['repose_angle']!r}\n")
    (w / "validate" / "plot.png").write_bytes(b"\x89PNG not a record")
    shutil.copy2(SMOKE, w / "case.toml")
    return w, r


def test_saved_records_resume_without_running(smoke_run, smoke_case, tmp_path):
    w, r = smoke_workdir(smoke_run, tmp_path, smoke_case)
    dest = tmp_path / "records"
    (dest / "stale").mkdir(parents=True)  # an older save: replaced whole
    counts = save_records(w, dest)
    assert counts == {"jobs": 1, "stage_files": 1}
    saved = sorted(str(p.relative_to(dest)) for p in dest.rglob("*") if p.is_file())
    assert saved == [
        "case.toml",
        f"jobs/{r['job_id']}/params.json",
        f"jobs/{r['job_id']}/result.json",
        "validate/runs.csv",
    ]  # no dump, no log, no plot, nothing of the old save
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp or aside left

    fresh = tmp_path / "fresh"
    counts = restore_records(dest, fresh)
    assert counts == {"jobs": 1, "kept": 0, "stage_files": 1, "stale": 0}
    out = jobs.run_job(smoke_case, smoke_case.defaults(), 0, fresh)  # would start LIGGGHTS if not cached
    assert out["cached"] is True and out["repose_angle"] == r["repose_angle"]
    assert not (jobs.job_dir(fresh, r["job_id"]) / rcm.FINAL_DUMP).exists()  # it did not run
    assert restore_records(dest, fresh) == {"jobs": 0, "kept": 1, "stage_files": 0, "stale": 0}


def test_restore_keeps_what_is_there_and_refuses_another_case(smoke_run, smoke_case, tmp_path):
    w, r = smoke_workdir(smoke_run, tmp_path, smoke_case)
    dest = tmp_path / "records"
    save_records(w, dest)
    other = tmp_path / "other"
    other.mkdir()
    (other / "case.toml").write_text(SMOKE.read_text() + "\n# edited\n")
    with pytest.raises(InputError, match="differs from the saved"):
        restore_records(dest, other)
    assert not (other / "jobs").exists()  # nothing half-restored

    mine = tmp_path / "mine"
    (mine / "validate").mkdir(parents=True)
    (mine / "validate" / "runs.csv").write_text("mine\n")
    restore_records(dest, mine)
    assert (mine / "validate" / "runs.csv").read_text() == "mine\n"


def test_stale_records_are_counted_and_the_cli_says_so(smoke_run, smoke_case, tmp_path):
    w, r = smoke_workdir(smoke_run, tmp_path, smoke_case)
    rec = jobs.job_dir(w, r["job_id"]) / "result.json"
    data = json.loads(rec.read_text())
    rec.write_text(json.dumps({**data, "estimator_version": "1999-01-01.old"}))
    runner = CliRunner()
    res = runner.invoke(main, ["records", "save", str(w), str(tmp_path / "rec")])
    assert res.exit_code == 0 and "saved 1 job records and 1 stage files" in res.output
    res = runner.invoke(main, ["records", "restore", str(tmp_path / "rec"), str(tmp_path / "new")])
    assert res.exit_code == 0, res.output
    assert "restored 1 job records" in res.output and "1 restored jobs were measured by another" in res.output
    res = runner.invoke(main, ["records", "restore", str(tmp_path / "nothing"), str(tmp_path / "new2")])
    assert res.exit_code == 2 and "no saved records here" in res.output
    assert not (tmp_path / "new2").exists() or not any((tmp_path / "new2").iterdir())
