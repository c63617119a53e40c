"""Job ids of the committed real-LIGGGHTS records: every job under docs/data gets, from its W's case.toml,
the id it was run under, so each stage replays from the records with no new run. The deck's fill dump
(a snapshot before the lift, for the bulk density) came after these runs; it is left out of the identity
(run.deck.identity_text) because a snapshot does not change the trajectory: the smoke run's final dump and
KE series came out byte-identical with and without it (docs/experiments.md)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rkbcal.case import load_case
from rkbcal.experiments import rcm
from rkbcal.run import deck, jobs

ROOT = Path(__file__).resolve().parents[1]
RECORDS = sorted(p.parent for p in (ROOT / "docs" / "data").rglob("case.toml") if (p.parent / "jobs").is_dir())


def test_records_are_there():
    assert len(RECORDS) >= 12
    assert sum(len(list((w / "jobs").iterdir())) for w in RECORDS) >= 383


@pytest.mark.parametrize("w", RECORDS, ids=[str(w.relative_to(ROOT / "docs" / "data")) for w in RECORDS])
def test_committed_jobs_keep_their_ids(w):
    case = load_case(w / "case.toml")
    params = [json.loads(p.read_text()) for p in sorted((w / "jobs").glob("*/params.json"))]
    assert params
    differ = [
        p["job_id"]
        for p in params
        if jobs.job_spec(case, p["point"], p["seed"], p.get("mpi_ranks")).job_id != p["job_id"]
    ]
    assert differ == []


def test_the_fill_dump_is_written_but_not_hashed(smoke_case):
    spec = jobs.job_spec(smoke_case, smoke_case.defaults(), 0)
    text = spec.files[rcm.DECK_NAME]
    line = f"write_dump      all custom {deck.FILL_DUMP} id type mol x y z vx vy vz radius\n"
    assert text.count(line) == 1
    # just before the lift: after the settling loop, before the tube moves
    assert text.index("label           settle_done") < text.index(line) < text.index("fix             lift all")
    assert deck.identity_text(text) == text.replace(line, "")
    # any other change to the deck still changes the id
    other = jobs.job_spec(smoke_case.with_overrides({"process.lift_speed": 0.04}), smoke_case.defaults(), 0)
    assert other.job_id != spec.job_id
    assert spec.params["experiment"] == "rcm"
