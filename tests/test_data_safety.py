"""Data safety of the job directories: a replaced job is never lost half-way, an unreadable
result.json costs an analysis and not a simulation, failed and timed-out records are final only
for the limit and the engine they had, and a wrong $RKBCAL_LIGGGHTS is an error."""

import json
import os
import shutil
import time
from pathlib import Path

import pytest

from rkbcal.errors import InputError
from rkbcal.experiments import rcm
from rkbcal.run import backends, engine, jobs

KEEP = ("result.json", "engine.json", "log.liggghts", "post/final.dump", "post/final.vtk")


def snapshot(d: Path) -> dict:
    """Every file of a job dir with its bytes."""
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def copy_job(smoke_run, workdir: Path, smoke_case) -> tuple[Path, Path]:
    """A private copy of the shared smoke job in `workdir` (never touch the shared one)."""
    src_w, r = smoke_run
    src = jobs.job_dir(src_w, r["job_id"])
    assert jobs.job_spec(smoke_case, smoke_case.defaults(), 0).job_id == r["job_id"]
    dst = jobs.job_dir(workdir, r["job_id"])
    shutil.copytree(src, dst)
    return src, dst


def leftovers(workdir: Path) -> list[str]:
    """Hidden siblings in W/jobs: scratch dirs and old dirs renamed aside."""
    root = workdir / "jobs"
    return sorted(p.name for p in root.iterdir() if p.name.startswith(".")) if root.is_dir() else []


class Replay(backends.Backend):
    """A backend that 'runs' by copying a finished smoke job's outputs: no engine needed."""

    name = "local"

    def __init__(self, src: Path):
        self.src = src
        self.runs = 0

    def run(self, job_dir, deck, *, ranks, timeout, binary=None, stop=None):
        self.runs += 1
        for name in ("log.liggghts", "stdout.txt", "ke.dat", "post/final.dump", "post/final.vtk"):
            if (self.src / name).is_file():
                shutil.copy2(self.src / name, Path(job_dir) / name)
        return engine.EngineRun.from_dict(json.loads((self.src / engine.ENGINE_RECORD).read_text()))


def break_second_rename(monkeypatch, job_id: str):
    """os.replace fails (disk full) when the new job dir is renamed onto the final name."""
    real = os.replace

    def replace(src, dst, *a, **kw):
        if Path(dst).name == job_id and Path(src).name.endswith(".tmp"):
            raise OSError(28, "No space left on device")
        return real(src, dst, *a, **kw)

    monkeypatch.setattr(jobs.os, "replace", replace)


# --------------------------------------------------------------------------- 1. atomic replacement


def test_failed_swap_puts_the_old_job_back(tmp_path, monkeypatch):
    job_id = "0123456789abcdef"
    final = tmp_path / "jobs" / job_id
    (final / "post").mkdir(parents=True)
    for name in KEEP:
        (final / name).write_text(f"old {name}\n")
    scratch = tmp_path / "jobs" / f".{job_id}.host.1.tmp"
    (scratch / "post").mkdir(parents=True)
    for name in KEEP:
        (scratch / name).write_text(f"new {name}\n")
    old, new = snapshot(final), snapshot(scratch)

    break_second_rename(monkeypatch, job_id)
    with pytest.raises(InputError) as err:
        jobs._swap_into_place(scratch, final, job_id)
    msg = str(err.value)
    assert "\n" not in msg and job_id in msg and "No space left" in msg
    assert snapshot(final) == old  # the old job, whole, where it was
    assert snapshot(scratch) == new  # the new run kept for a later adoption
    assert not list(final.parent.glob(f".{job_id}.old.*"))

    # the first rename failing too leaves everything as it was
    monkeypatch.setattr(jobs.os, "replace", lambda src, dst: (_ for _ in ()).throw(PermissionError(13, "denied")))
    with pytest.raises(InputError, match="denied"):
        jobs._swap_into_place(scratch, final, job_id)
    assert snapshot(final) == old and snapshot(scratch) == new

    monkeypatch.undo()
    jobs._swap_into_place(scratch, final, job_id)
    assert snapshot(final) == new and not scratch.exists()
    assert leftovers(tmp_path) == []


def test_swap_killed_between_its_renames_is_repaired_by_the_next_holder(tmp_path):
    """kill -9 after the old dir went aside and before the new one arrived: the job dir is missing,
    the old one is whole under its aside name. The next rkbcal in W (clean_workdir) puts it back;
    an aside whose job dir did arrive is the replaced job and is deleted."""
    from rkbcal.run import workdir

    root = tmp_path / "jobs"
    killed, finished = "0123456789abcdef", "fedcba9876543210"
    for job_id, pid in ((killed, 999999), (finished, 999998)):
        aside = root / jobs.ASIDE.format(job_id=job_id, pid=pid)
        (aside / "post").mkdir(parents=True)
        for name in KEEP:
            (aside / name).write_text(f"old {name}\n")
    old = snapshot(root / jobs.ASIDE.format(job_id=killed, pid=999999))
    (root / finished / "post").mkdir(parents=True)
    (root / finished / "result.json").write_text("{}\n")

    counts = workdir.clean_workdir(tmp_path)
    assert counts["restored"] == 1 and counts["removed"] == 1
    assert snapshot(root / killed) == old  # the old job, whole, at its own name
    assert (
        snapshot(root / finished)
        == {
            "result.json": b"{}\n",
        }
        and leftovers(tmp_path) == []
    )


@pytest.mark.liggghts
def test_retried_job_whose_swap_fails_keeps_the_old_dump(smoke_run, smoke_case, tmp_path, monkeypatch):
    """Through run_job: a failed record retried by adopting a finished scratch dir; the rename
    into place fails. The old job dir stays whole (dump and VTK), the error is one line."""
    w = tmp_path / "w"
    src, final = copy_job(smoke_run, w, smoke_case)
    job_id = final.name
    rec = json.loads((final / jobs.RESULT_NAME).read_text())
    (final / jobs.RESULT_NAME).write_text(json.dumps({**rec, "status": "failed", "message": "synthetic"}))
    scratch = final.parent / f".{job_id}.otherhost.999999.tmp"
    shutil.copytree(src, scratch)
    (scratch / jobs.RESULT_NAME).unlink()
    old = snapshot(final)

    break_second_rename(monkeypatch, job_id)
    with pytest.raises(InputError, match=job_id):
        jobs.run_job(smoke_case, smoke_case.defaults(), 0, w, retry_failed=True, binary="/nonexistent/liggghts")
    assert snapshot(final) == old
    assert jobs.load_result(final)["status"] == "failed"
    assert leftovers(w) == [scratch.name]  # no dir aside; the finished run kept, adoptable

    monkeypatch.undo()
    r = jobs.run_job(smoke_case, smoke_case.defaults(), 0, w, retry_failed=True, binary="/nonexistent/liggghts")
    assert r["adopted"] is True and r["status"] == "ok"
    assert (final / rcm.FINAL_DUMP).read_bytes() == (src / rcm.FINAL_DUMP).read_bytes()
    assert jobs.load_result(final)["status"] == "ok" and leftovers(w) == []


# --------------------------------------------------------------------------- 2. unreadable result.json


@pytest.mark.liggghts
def test_truncated_result_is_analysed_again_not_rerun(smoke_run, smoke_case, tmp_path):
    w = tmp_path / "w"
    _, final = copy_job(smoke_run, w, smoke_case)
    good = jobs.load_result(final)
    text = (final / jobs.RESULT_NAME).read_text()
    (final / jobs.RESULT_NAME).write_text(text[: len(text) // 2])
    dump = (final / rcm.FINAL_DUMP).read_bytes()

    t0 = time.monotonic()
    # no engine at all: a rerun would be an InputError
    r = jobs.run_job(smoke_case, smoke_case.defaults(), 0, w, binary="/nonexistent/liggghts")
    assert time.monotonic() - t0 < 10.0  # an analysis, not a ~20 s simulation
    assert r["reanalysed"] is True and r["cached"] is True and r["status"] == "ok"
    assert r["repose_angle"] == good["repose_angle"] and r["bean_count"] == good["bean_count"]
    assert r["wall_time"] == good["wall_time"]  # from engine.json: the original run's
    stored = jobs.load_result(final)
    assert stored is not None and stored["repose_angle"] == good["repose_angle"] and "reanalysed_at" in stored
    assert (final / rcm.FINAL_DUMP).read_bytes() == dump
    again = jobs.run_job(smoke_case, smoke_case.defaults(), 0, w, binary="/nonexistent/liggghts")
    assert again["cached"] is True and "reanalysed" not in again
    assert leftovers(w) == []


@pytest.mark.liggghts
def test_result_of_another_estimator_is_measured_again_from_its_dump(smoke_run, smoke_case, tmp_path):
    """A stage never mixes estimators: a record written by an older pile.py (another
    ESTIMATOR_VERSION, here with a planted angle of 45 deg) is measured again from its dump, with
    no engine; the old figures are kept beside. Without the dump the record is used as it is."""
    from rkbcal import pile

    w = tmp_path / "w"
    _, final = copy_job(smoke_run, w, smoke_case)
    good = jobs.load_result(final)
    assert good["estimator_version"] == pile.ESTIMATOR_VERSION
    old = {**good, "estimator_version": "old", "repose_angle": 45.0}
    (final / jobs.RESULT_NAME).write_text(json.dumps(old))

    r = jobs.run_job(smoke_case, smoke_case.defaults(), 0, w, binary="/nonexistent/liggghts")
    assert r["cached"] is True and r["reanalysed"] is True
    assert r["repose_angle"] == pytest.approx(good["repose_angle"], abs=1e-9)
    assert r["previous_estimate"]["repose_angle"] == 45.0 and r["previous_estimate"]["estimator_version"] == "old"
    assert jobs.load_result(final)["estimator_version"] == pile.ESTIMATOR_VERSION

    (final / jobs.RESULT_NAME).write_text(json.dumps(old))
    (final / rcm.FINAL_DUMP).unlink()  # records restored without their dumps
    r = jobs.run_job(smoke_case, smoke_case.defaults(), 0, w, binary="/nonexistent/liggghts")
    assert r["cached"] is True and r["repose_angle"] == 45.0 and "reanalysed" not in r
    assert leftovers(w) == []


@pytest.mark.liggghts
def test_unreadable_result_without_a_dump_is_rerun_with_a_warning(smoke_run, smoke_case, tmp_path):
    w = tmp_path / "w"
    src, final = copy_job(smoke_run, w, smoke_case)
    job_id = final.name
    (final / jobs.RESULT_NAME).write_text('{"status": "o')
    (final / rcm.FINAL_DUMP).unlink()
    replay = Replay(src)
    with pytest.warns(UserWarning, match=job_id):
        r = jobs.run_job(smoke_case, smoke_case.defaults(), 0, w, binary="/bin/true", backend=replay)
    assert replay.runs == 1 and r["cached"] is False and r["status"] == "ok"
    assert job_id in r["note"] and "running it again" in r["note"]
    assert jobs.load_result(final)["repose_angle"] == pytest.approx(smoke_run[1]["repose_angle"])
    assert (final / rcm.FINAL_DUMP).is_file() and leftovers(w) == []


# --------------------------------------------------------------------------- 3. failed and timeout records


@pytest.mark.liggghts
def test_timeout_is_recorded_as_killed_and_a_longer_limit_reruns_it(tmp_path, smoke_case):
    r = jobs.run_job(smoke_case, smoke_case.defaults(), 0, tmp_path, timeout=2.0)
    assert r["status"] == "timeout" and r["cached"] is False
    assert r["returncode"] != 0 and r["timed_out"] is True
    assert r["run_timeout"] == 2.0
    assert r["engine_binary"] == os.path.realpath(engine.find_liggghts())
    stored = jobs.load_result(jobs.job_dir(tmp_path, r["job_id"]))
    assert stored["returncode"] != 0 and stored["timed_out"] is True and stored["run_timeout"] == 2.0

    # the same limit, or none asked for: the record stands, and says how to retry
    for timeout in (2.0, None):
        again = jobs.run_job(smoke_case, smoke_case.defaults(), 0, tmp_path, timeout=timeout)
        assert again["cached"] is True and again["status"] == "timeout"
        assert "cached" in again["cached_note"] and "--retry-failed" in again["cached_note"]
        assert "--timeout" in again["cached_note"]

    longer = jobs.run_job(smoke_case, smoke_case.defaults(), 0, tmp_path, timeout=600.0)
    assert longer["cached"] is False and longer["status"] == "ok", longer.get("message")
    assert longer["returncode"] == 0 and longer["timed_out"] is False and longer["run_timeout"] == 600.0
    d = jobs.job_dir(tmp_path, r["job_id"])
    assert jobs.load_result(d)["status"] == "ok" and (d / rcm.FINAL_DUMP).is_file()
    assert leftovers(tmp_path) == []


@pytest.mark.liggghts
def test_failure_under_another_engine_is_retried(smoke_run, smoke_case, tmp_path):
    w = tmp_path / "w"
    src, final = copy_job(smoke_run, w, smoke_case)
    rec = json.loads((final / jobs.RESULT_NAME).read_text())
    here = jobs._engine_identity("/bin/true")

    def record(**fields):
        (final / jobs.RESULT_NAME).write_text(json.dumps({**rec, **fields}))

    replay = Replay(src)
    # failed under this very engine: cached, with how to retry
    record(status="failed", message="LIGGGHTS failed: x", **here)
    r = jobs.run_job(smoke_case, smoke_case.defaults(), 0, w, binary="/bin/true", backend=replay)
    assert r["cached"] is True and replay.runs == 0
    assert "cached" in r["cached_note"] and "--retry-failed" in r["cached_note"]
    # an ok result stands whatever engine it came from (its job id does not hold the engine)
    record(engine_binary="/opt/old/liggghts", engine_stamp="1:2")
    assert jobs.run_job(smoke_case, smoke_case.defaults(), 0, w, binary="/bin/true", backend=replay)["cached"]
    assert replay.runs == 0
    # failed under another binary, or the same path rewritten (an upgrade): run again
    for other in ({"engine_binary": "/opt/old/liggghts"}, {"engine_stamp": "1:2"}):
        record(status="failed", message="LIGGGHTS failed: x", **{**here, **other})
        r = jobs.run_job(smoke_case, smoke_case.defaults(), 0, w, binary="/bin/true", backend=replay)
        assert r["cached"] is False and r["status"] == "ok"
        assert r["engine_binary"] == here["engine_binary"]
    assert replay.runs == 2 and leftovers(w) == []


@pytest.mark.liggghts
def test_stage_runs_reuse_a_cached_failure_unless_retry_failed(smoke_run, smoke_case, tmp_path):
    """The stages' --retry-failed (Runner(retry_failed=True), as run_options builds it): a job
    whose record says failed is run again at its own seed; without it the record is reused."""
    import pandas as pd

    from rkbcal.run.runner import Runner

    w = tmp_path / "w"
    src, final = copy_job(smoke_run, w, smoke_case)
    rec = json.loads((final / jobs.RESULT_NAME).read_text())
    here = jobs._engine_identity(str(engine.find_liggghts()))
    (final / jobs.RESULT_NAME).write_text(
        json.dumps({**rec, "status": "failed", "message": "LIGGGHTS failed: x", **here})
    )
    defaults = smoke_case.defaults()
    design = pd.DataFrame([{"point": 1, **{f.symbol: defaults[f.name] for f in smoke_case.factors}}])
    replay = Replay(src)
    runs = Runner(w, backend=replay, retries=0).run_points(smoke_case, design, repeats=1, stage="test")
    assert replay.runs == 0 and list(runs["status"]) == ["failed"]
    runs = Runner(w, backend=replay, retries=0, retry_failed=True).run_points(
        smoke_case, design, repeats=1, stage="test"
    )
    assert replay.runs == 1 and list(runs["status"]) == ["ok"] and list(runs["seed"]) == [0]
    assert jobs.load_result(final)["status"] == "ok" and leftovers(w) == []


# --------------------------------------------------------------------------- 4. $RKBCAL_LIGGGHTS


def test_wrong_engine_setting_is_bad_input_not_a_fallback(tmp_path, monkeypatch):
    monkeypatch.setattr(engine, "DEFAULT_BINARY", "/bin/true")  # a fallback that would be found
    not_exec = tmp_path / "liggghts"
    not_exec.write_text("#!/bin/sh\n")
    not_exec.chmod(0o644)
    for value in (str(tmp_path / "no-such-liggghts"), str(not_exec), str(tmp_path)):
        monkeypatch.setenv(engine.ENV_BINARY, value)
        with pytest.raises(InputError) as err:
            engine.find_liggghts()
        msg = str(err.value)
        assert engine.ENV_BINARY in msg and repr(value) in msg and "\n" not in msg
        assert "engine not found" in msg
        assert engine.find_liggghts("/bin/true") == "/bin/true"  # an explicit path still wins
    not_exec.chmod(0o755)
    monkeypatch.setenv(engine.ENV_BINARY, str(not_exec))
    assert engine.find_liggghts() == str(not_exec)
    monkeypatch.setenv(engine.ENV_BINARY, "")  # set but empty: as unset
    assert engine.find_liggghts() == "/bin/true"


def test_wrong_engine_setting_cli_exit_2(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from rkbcal.cli import main

    bad = str(tmp_path / "no-such-liggghts")
    monkeypatch.setenv(engine.ENV_BINARY, bad)
    smoke = Path(__file__).resolve().parent.parent / "cases" / "smoke.toml"
    res = CliRunner().invoke(main, ["run", str(smoke), "--workdir", str(tmp_path / "w")])
    assert res.exit_code == 2, res.output
    err = [line for line in res.output.splitlines() if line.startswith("rkbcal: error")]
    assert len(err) == 1 and engine.ENV_BINARY in err[0] and bad in err[0]
    assert "Traceback" not in res.output
