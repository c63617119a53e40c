"""The proof of the experiment seam (issue 26): a toy experiment defined here, in the test, runs through
the runner, a stage and the report, and no module of rkbcal knows its name. It is installed the way a
user's plug-in is: a distribution on the path whose entry point in the group ``rkbcal.experiments`` names
the class (here a dist-info folder in a temporary site directory, pointing at this test module).

The toy is the paper's restitution drop test (Eq. 1, e = sqrt(h / H)): a bean dropped from a height H
rebounds to h. Its one response, ``rebound_ratio`` = h / H = e^2, is what its stand-in "measures"; the
synthetic backend (rkbcal.testing) asks the experiment for that stand-in, as it asks the raising cylinder for
its pile. The stand-in's rebound is e_pp^2 + 0.1 C exactly, so the screen must find the effects of E and C
and nothing else."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import tomllib

from rkbcal import experiments, report, testing
from rkbcal.case import load_case_dict
from rkbcal.errors import InputError
from rkbcal.experiments import Experiment, Response, RunInput
from rkbcal.run import engine, jobs
from rkbcal.run.runner import Runner
from rkbcal.stages.screen import screen

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "cases" / "smoke.toml"
OUT = "drop.txt"


class Drop(Experiment):
    kind = "toy_drop"
    title = "toy drop test"
    deck_name = "in.drop"
    end_marker = "drop_done"
    responses = (Response("rebound_ratio", "-", "rebound height over drop height", "toy-1"),)
    statuses = {"no_rebound": "the bean did not leave the plate again"}

    def parse_options(self, options, path):
        height = options.get("drop_height", 0.5)
        if set(options) - {"drop_height"} or not isinstance(height, float) or not 0 < height <= 2:
            raise InputError("allowed: drop_height in (0, 2] m", file=path, field="experiment.drop_height")
        return {"drop_height": height}

    def write_input(self, case, point, seed):
        from rkbcal.run.deck import render_template_text

        text = (
            "# toy drop\n{% for k, v in point %}variable {{ k }} equal {{ v }}\n{% endfor %}variable H equal {{ h }}\n"
        )
        values = {"point": [(k, repr(float(v))) for k, v in sorted(point.items())], "h": repr(self.height(case))}
        deck = render_template_text(text + "variable seed equal {{ seed }}\n", {**values, "seed": int(seed)})
        return RunInput({self.deck_name: deck}, {"drop_height": self.height(case)})

    @staticmethod
    def height(case) -> float:
        return float(case.experiment_options["drop_height"])

    def read_results(self, path, case, info, record):
        h = float((path / OUT).read_text())
        if h <= 0:
            record["status"], record["message"] = "no_rebound", "rebound height 0"
        record["responses"] = {
            "rebound_ratio": {
                "value": h / case.experiment_options["drop_height"],
                "unit": "-",
                "quality": "good",
                "estimator_version": "toy-1",
            }
        }
        record["rebound_ratio"] = h / case.experiment_options["drop_height"]

    def check_outputs(self, path):
        float((path / OUT).read_text())

    def stand_in(self, job_dir, outcome, params, *, version, pile_beans):
        lines = [f"LIGGGHTS (Version {version}, toy)"]
        if outcome.status != "failed":
            lines.append("RKBCAL drop_done 1")
        (job_dir / engine.LOG_NAME).write_text("\n".join(lines) + "\n")
        (job_dir / OUT).write_text(repr(float(outcome.value) * float(params["drop_height"])))


def rebound(point, seed):
    return point["restitution_pp"] ** 2 + 0.1 * point["static_friction_pp"]


@pytest.fixture
def toy(tmp_path, monkeypatch):
    """The toy installed as a plug-in, and a smoke case that names it."""
    site = tmp_path / "site"
    info = site / "rkbcal_toy_drop-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: rkbcal-toy-drop\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[{experiments.ENTRY_POINT_GROUP}]\ntoy_drop = {__name__}:Drop\n")
    monkeypatch.syspath_prepend(str(site))
    text = SMOKE.read_text().replace("[case]", '[experiment]\nkind = "toy_drop"\ndrop_height = 0.4\n\n[case]', 1)
    path = tmp_path / "toy.toml"
    path.write_text(text)
    return path


def test_plugins_are_found_and_named(toy):
    assert experiments.kinds() == ("rcm", "hopper", "drum", "toy_drop")
    assert isinstance(experiments.get("toy_drop"), Drop)


def test_the_toy_case_parses_through_its_experiment(toy):
    raw = tomllib.loads(toy.read_text())
    case = load_case_dict(raw, str(toy))
    assert case.experiment == "toy_drop" and case.experiment_options == {"drop_height": 0.4}
    raw["experiment"]["drop_height"] = 7.0
    with pytest.raises(InputError, match=r"experiment.drop_height: allowed: drop_height in \(0, 2\] m"):
        load_case_dict(raw, str(toy))
    raw["experiment"]["kind"] = "tumbler"
    with pytest.raises(InputError, match=r"experiment.kind: value 'tumbler' is not a known experiment; allowed: .*rcm"):
        load_case_dict(raw, str(toy))


def test_a_toy_experiment_runs_through_the_runner_a_stage_and_the_report(toy, tmp_path):
    w = tmp_path / "w"
    backend = testing.SyntheticBackend(rebound)
    out = screen(w, toy, runner=Runner(w, backend=backend), repeats=1)
    assert backend.started == len(out.runs) == 13 and out.failed == []
    # every run's record is the toy's: its deck, its response, its estimator's version
    job = out.runs["job_id"].iloc[0]
    d = jobs.job_dir(w, job)
    assert (d / "in.drop").read_text().startswith("# toy drop") and not (d / "in.rcm").exists()
    rec = json.loads((d / "result.json").read_text())
    assert rec["experiment"] == "toy_drop" and rec["estimator_versions"] == {"rebound_ratio": "toy-1"}
    assert set(rec["responses"]) == {"rebound_ratio"}
    # the screen fits the toy's first response: E and C have effects, the others none
    assert out.response == "rebound_ratio" and set(out.significant) == {"E", "C"}
    eff = out.effects.set_index("symbol")["coefficient"]
    case = load_case_dict(tomllib.loads(toy.read_text()), str(toy))
    half = {f.symbol: 0.5 * (f.high - f.low) for f in case.factors}
    assert eff["C"] == pytest.approx(0.1 * half["C"], rel=1e-6)
    # a second screen finds every run finished: the job ids are the toy's deck's hash
    again = screen(w, runner=Runner(w, backend=backend), repeats=1)
    assert backend.started == 13 and list(again.runs["job_id"]) == list(out.runs["job_id"])
    # the report renders the W, its cost from the toy's records
    rep = report.write_report(w)
    assert rep.sections["screen"] == "done" and rep.path.is_file()
    html = rep.path.read_text()
    assert "rebound_ratio" in html
    assert report.cost(w)["distinct_jobs"] == 13
