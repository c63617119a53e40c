"""The measurand is a case field (issue 25): which angle the lab measured, and the stages target.

The committed real-LIGGGHTS records of the paper's set (C 0.1338, D 0.0308; docs/calibration-rkb.md part 4)
read 26.89 deg by rkbcal's band fit and 22.32 deg by the paper's whole-boundary fit (the figures of issue 25,
recomputed there from the records by hand): the paper's own set reproduces its 22.1 deg only when measured the
paper's way. These tests read those records through the stages with no engine.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import pandas as pd
import pytest

from rkbcal.case import load_case_dict
from rkbcal.errors import InputError
from rkbcal.run import backends, jobs
from rkbcal.run.runner import Runner
from rkbcal.run.workdir import read_results
from rkbcal.stages.validate import validate, validation_statistics

ROOT = Path(__file__).resolve().parent.parent
PAPER_SET = ROOT / "docs" / "data" / "calibration-rkb" / "work-paper-rkb"
RKB = ROOT / "cases" / "rkb.toml"


class NoEngine(backends.Backend):
    """Fails the test if a simulation is started: every run must come from the records."""

    name = "no-engine"

    def find_engine(self, binary=None):
        raise AssertionError("an engine was looked up")

    def run(self, job_dir, deck, **kw):
        raise AssertionError("a simulation was started")


def paper_set_w(tmp_path: Path, case_text: str) -> Path:
    """A W holding the 8 committed runs at the paper's set, with ``case_text`` as its case."""
    w = tmp_path / "w"
    shutil.copytree(PAPER_SET / "jobs", w / "jobs")
    (w / "case.toml").write_text(case_text)
    return w


def validate_paper_set(w: Path):
    return validate(w, runner=Runner(w, backend=NoEngine()), at=[("C", 0.1338), ("D", 0.0308)], repeats=8, render=False)


def test_paper_set_by_the_papers_measurand(tmp_path):
    out = validate_paper_set(paper_set_w(tmp_path, RKB.read_text()))
    row = out.summary.iloc[0]
    assert row["measurand"] == "whole" and int(row["n_valid"]) == 8
    assert row["mean_repose_angle"] == pytest.approx(22.32, abs=0.01)  # the paper's 22.1, +1.0 %
    assert out.runs["repose_angle_band"].mean() == pytest.approx(26.89, abs=0.01)  # the earlier doc's figure
    assert (out.runs["repose_angle"] == out.runs["repose_angle_whole"]).all()
    assert set(out.runs["measurand"]) == {"whole"}
    # the paper gives a mean only: no Welch test against invented readings; the verdict is the one-sample test
    assert row["welch_verdict"].startswith("not run: the lab gives a published mean")
    assert math.isnan(row["welch_p"]) and row["verdict"].startswith("one-sample vs measured mean")


def test_band_measurand_reads_the_same_records_as_before(tmp_path):
    band = RKB.read_text().replace('measurand = "whole"', 'measurand = "band"')
    out = validate_paper_set(paper_set_w(tmp_path, band))
    assert out.summary.iloc[0]["mean_repose_angle"] == pytest.approx(26.89, abs=0.01)
    assert (out.runs["repose_angle"] == out.runs["repose_angle_band"]).all()


def test_whole_reading_of_one_record():
    """as_measured takes the whole-boundary fit from pile.whole* and its flank sd from the per-view table."""
    rec = jobs.load_result(next(p for p in sorted((PAPER_SET / "jobs").iterdir())))
    assert rec is not None
    whole = jobs.as_measured(rec, "whole")
    flanks = rec["pile"]["flanks"]
    values = [v for side in ("left_whole", "right_whole") for v in flanks[side] if v is not None]
    assert len(values) == 360  # 180 views x 2 flanks
    assert whole["repose_angle"] == rec["pile"]["whole"] and whole["repose_angle_left"] == rec["pile"]["whole_left"]
    assert whole["repose_angle_std"] == pytest.approx(pd.Series(values).std(), rel=1e-9)
    assert whole["repose_angle"] < rec["repose_angle"] - 2  # 4-5 deg below the band fit on these piles
    band = jobs.as_measured(rec, "band")
    assert band["repose_angle"] == rec["repose_angle"] and band["repose_angle_whole"] == whole["repose_angle"]
    failed = jobs.as_measured({"status": "failed", "repose_angle": None, "pile": None}, "whole")
    assert failed["repose_angle"] is None and failed["repose_angle_whole"] is None


def test_results_of_another_measurand_are_refused(tmp_path):
    from rkbcal.case import load_case

    case = load_case(RKB)
    f = tmp_path / "runs.csv"
    pd.DataFrame(
        {"C": [0.2], "D": [0.05], "repose_angle": [25.0], "measurand": ["band"], "rolling_convention": ["edem"]}
    ).to_csv(f, index=False)
    with pytest.raises(InputError, match="not the case's measurand") as exc:
        read_results(f, case)
    assert exc.value.field == "measurand" and str(f) in str(exc.value)
    pd.DataFrame(
        {"C": [0.2], "D": [0.05], "repose_angle": [25.0], "measurand": ["whole"], "rolling_convention": ["edem"]}
    ).to_csv(f, index=False)
    assert read_results(f, case)["repose_angle"].tolist() == [25.0]


def test_illustrative_readings_are_labelled_and_never_the_verdict():
    sim, lab = [22.0, 22.5, 21.8, 22.4], [21.6, 22.5, 21.8, 22.6, 21.7, 22.4]
    measured = validation_statistics(sim, lab, 22.1, 0.05, "measured")
    assert measured["verdict"].startswith("Welch vs lab readings")
    shown = validation_statistics(sim, lab, 22.1, 0.05, "illustrative")
    assert shown["welch_p"] == pytest.approx(measured["welch_p"])  # the same test, labelled
    assert shown["welch_verdict"].startswith("against ILLUSTRATIVE lab readings")
    assert shown["verdict"].startswith("one-sample vs measured mean")


@pytest.mark.parametrize(
    "lab, field, words",
    [
        ({"measurand": "photo"}, "lab.measurand", "'band'"),
        ({"measurand": 3}, "lab.measurand", "str"),
        ({"readings_source": "guessed"}, "lab.readings_source", "'illustrative'"),
        (
            {"readings_source": "published-mean", "repose_angles": [22.0, 22.2]},
            "lab.repose_angles",
            "published-mean",
        ),
        ({"readings_source": "published-mean"}, "lab.repose_angle_mean", "without a mean"),
    ],
)
def test_bad_lab_fields_are_one_line(lab, field, words):
    try:  # Python 3.11+
        import tomllib
    except ModuleNotFoundError:  # pragma: no cover
        import tomli as tomllib

    raw = tomllib.loads(RKB.read_text())
    raw["lab"] = lab
    with pytest.raises(InputError) as exc:
        load_case_dict(raw, "case.toml")
    msg = str(exc.value)
    assert exc.value.field == field and words in msg and "\n" not in msg and "case.toml" in msg
