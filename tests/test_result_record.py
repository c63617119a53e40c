"""result.json holds every response of a run once, under ``responses`` (the issue: "one place, not a second
copy"): a new record has no top-level ``repose_angle``; readers see the flat view (jobs.flat_view, through
jobs.load_result and jobs.as_measured). The committed records (docs/data) hold the angle at the top level,
as every record before did: they read as written, to the same figures, and count as finished."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from rkbcal import pile, testing
from rkbcal.case import load_case
from rkbcal.cli import main
from rkbcal.run import backends, jobs
from rkbcal.run.records import restore_records
from rkbcal.run.runner import Runner, Task
from rkbcal.stages.validate import validate

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "cases" / "smoke.toml"
RKB = ROOT / "cases" / "rkb.toml"
PAPER_SET = ROOT / "docs" / "data" / "calibration-rkb" / "work-paper-rkb"
# the angle's fields the records held at the top level until they held it only in ``responses``
OLD_FIELDS = (*jobs.ANGLE_FIELDS, "repose_angle_radial", "fit_r2", "repose_angle_quality")


class NoEngine(backends.Backend):
    """Fails the test if a simulation is started: every run must come from the records."""

    name = "no-engine"

    def find_engine(self, binary=None):
        raise AssertionError("an engine was looked up")

    def run(self, job_dir, deck, **kw):
        raise AssertionError("a simulation was started")


def new_layout(old: dict) -> dict:
    """An old record as it is written now: the top-level angle fields dropped, the value in ``responses``."""
    rec = {k: v for k, v in old.items() if k not in OLD_FIELDS}
    found = old.get("responses") or {}
    angle = {
        "unit": "deg",
        "readings": {"band": old["repose_angle"], "whole": (old.get("pile") or {}).get("whole")},
        "estimator_version": old.get("estimator_version"),
        **(found.get("repose_angle") or {}),
        "value": old["repose_angle"],
        "quality": old.get("repose_angle_quality"),
    }
    rec["responses"] = {**found, "repose_angle": angle}
    return rec


def test_a_new_record_holds_the_angle_only_in_responses(tmp_path):
    case = load_case(SMOKE)
    fake = testing.SyntheticBackend(lambda point, seed: 28.0, fail=lambda point, seed: seed == 1)
    ok, failed = Runner(tmp_path, backend=fake, jobs=1, retries=0).run(
        [Task(case, case.defaults(), 0), Task(case, case.defaults(), 1)], stage="test"
    )
    rec = json.loads((jobs.job_dir(tmp_path, ok["job_id"]) / jobs.RESULT_NAME).read_text())
    assert not set(OLD_FIELDS) & set(rec)  # no second copy
    angle = rec["responses"]["repose_angle"]
    assert angle["value"] == rec["pile"]["mean"] == angle["readings"]["band"]
    assert 28.0 - 0.2 < angle["value"] < 28.0
    assert angle["quality"] == "good" and angle["estimator_version"] == pile.ESTIMATOR_VERSION
    assert angle["unit"] == "deg" and angle["readings"]["whole"] == rec["pile"]["whole"]
    # every reader's view: the stage's row, load_result, as_measured
    view = jobs.load_result(jobs.job_dir(tmp_path, ok["job_id"]))
    assert view is not None and view["repose_angle"] == ok["repose_angle"] == angle["value"]
    assert view["repose_angle_left"] == rec["pile"]["left"] == ok["repose_angle_left"]
    assert view["repose_angle_std"] == rec["pile"]["std"] and view["fit_r2"] == rec["pile"]["r2"]
    assert view["repose_angle_quality"] == ok["repose_angle_quality"] == "good"
    assert jobs.as_measured(rec, "whole")["repose_angle"] == rec["pile"]["whole"]
    # a failed run: no angle anywhere, none in the view
    bad = json.loads((jobs.job_dir(tmp_path, failed["job_id"]) / jobs.RESULT_NAME).read_text())
    assert bad["status"] == "failed" and "repose_angle" not in bad and bad["responses"] == {}
    assert (
        failed["repose_angle"] is None and jobs.load_result(jobs.job_dir(tmp_path, failed["job_id"]))["fit_r2"] is None
    )
    # finished: never run again; `rkbcal run` prints the same figure from it
    [again] = Runner(tmp_path, backend=fake, jobs=1).run([Task(case, case.defaults(), 0)], stage="test")
    assert again["cached"] and again["repose_angle"] == ok["repose_angle"] and fake.started == 2
    res = CliRunner().invoke(main, ["run", str(SMOKE), "--workdir", str(tmp_path), "--quiet"], obj={"backend": fake})
    assert res.exit_code == 0, res.output
    assert f"repose angle: {ok['repose_angle']:.2f} deg, " in res.output and "quality good" in res.output
    assert fake.started == 2


def test_an_old_record_reads_as_written(tmp_path):
    """A committed record (the top-level layout): load_result gives it as written, so every figure is the
    one read before; the same record in the new layout reads to the same view for either measurand."""
    src = sorted((PAPER_SET / "jobs").iterdir())[0]
    d = tmp_path / "jobs" / src.name
    shutil.copytree(src, d)
    old = json.loads((d / jobs.RESULT_NAME).read_text())
    assert "repose_angle" in old and "value" not in (old.get("responses") or {}).get("repose_angle", {})
    assert jobs.load_result(d) == old
    band = jobs.as_measured(jobs.load_result(d), "band")
    assert {k: band[k] for k in OLD_FIELDS} == {k: old[k] for k in OLD_FIELDS}
    assert band["repose_angle"] == old["pile"]["mean"] and band["repose_angle_whole"] == old["pile"]["whole"]
    keys = (*OLD_FIELDS, "repose_angle_band", "repose_angle_whole", "measurand")
    for measurand in ("band", "whole"):
        before = jobs.as_measured(old, measurand)
        (d / jobs.RESULT_NAME).write_text(json.dumps(new_layout(old)))
        now = jobs.as_measured(jobs.load_result(d), measurand)
        (d / jobs.RESULT_NAME).write_text(json.dumps(old))
        assert {k: now[k] for k in keys} == {k: before[k] for k in keys}


@pytest.mark.parametrize("layout", ["old", "new"])
def test_a_stage_replays_the_committed_records_in_either_layout(tmp_path, layout):
    """validate at the paper's set, from its 8 committed runs and no engine: 26.89 deg by the band fit
    (docs/calibration-rkb.md part 4), the records as committed or rewritten in the new layout."""
    saved = tmp_path / "saved"
    shutil.copytree(PAPER_SET / "jobs", saved / "jobs")
    if layout == "new":
        for f in (saved / "jobs").glob(f"*/{jobs.RESULT_NAME}"):
            f.write_text(json.dumps(new_layout(json.loads(f.read_text()))))
    w = tmp_path / "w"
    counts = restore_records(saved, w)
    # measured by an older estimator (2026-12-15) and kept without their dumps: stale, and used as they are
    assert counts["jobs"] == 8 and counts["stale"] == 8
    (w / "case.toml").write_text(RKB.read_text().replace('measurand = "whole"', 'measurand = "band"'))
    out = validate(w, runner=Runner(w, backend=NoEngine()), at=[("C", 0.1338), ("D", 0.0308)], repeats=8, render=False)
    row = out.summary.iloc[0]
    assert int(row["n_valid"]) == 8 and row["mean_repose_angle"] == pytest.approx(26.89, abs=0.01)
    assert (out.runs["repose_angle"] == out.runs["repose_angle_band"]).all()


@pytest.mark.liggghts
def test_a_real_smoke_run_records_both_responses_once(smoke_run):
    """The session's real LIGGGHTS smoke run: result.json holds the angle and the fill's bulk density under
    ``responses``, each with its value, quality and estimator version, and neither anywhere else."""
    w, result = smoke_run
    raw = json.loads((jobs.job_dir(w, result["job_id"]) / jobs.RESULT_NAME).read_text())
    assert raw["status"] == jobs.VALID
    for name, unit, lo, hi in (("repose_angle", "deg", 10.0, 45.0), ("bulk_density", "kg/m^3", 500.0, 900.0)):
        rec = raw["responses"][name]
        assert rec["unit"] == unit and lo < rec["value"] < hi
        assert rec["quality"] and rec["estimator_version"] == raw["estimator_versions"][name]
        assert name not in raw  # one place
    assert raw["responses"]["repose_angle"]["value"] == raw["pile"]["mean"]
