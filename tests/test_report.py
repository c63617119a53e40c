"""`rkbcal report`: one self-contained HTML file of a work directory (issue 5).

Fast: W built from the paper's tables through ``--results`` (no engine), and a whole synthetic chain (the
fake backend of tests/test_full_run.py).  The rendering is checked with a headless Chromium screenshot
(scripts/install-chromium.sh installs it; ``make system-deps`` runs that script).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from test_full_run import FAKE_VERSION, FAST, LAB, SMOKE, FakeEngine, fake_runner

from rkbcal import pipeline, report
from rkbcal.cli import main
from rkbcal.stages.ascent import ascent
from rkbcal.stages.ccd import ccd
from rkbcal.stages.optimize import optimize
from rkbcal.stages.screen import screen

ROOT = Path(__file__).resolve().parent.parent
RKB = ROOT / "cases" / "rkb.toml"
PAPER = ROOT / "tests" / "data" / "paper"
TABLE3 = ROOT / "tests" / "data" / "stages" / "table3_corrected_pa.csv"
TABLE5 = PAPER / "table5.csv"
TABLE6 = PAPER / "table6.csv"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def one_error_line(res, *words):
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("rkbcal: error: "), res.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])


@pytest.fixture(scope="module")
def paper_w(tmp_path_factory):
    """screen/ascent/ccd from Tables 3, 5, 6, then optimize: the paper's chain without the engine."""
    w = tmp_path_factory.mktemp("paper") / "W"
    screen(w, RKB, results=TABLE3)
    ascent(w, results=TABLE5)
    ccd(w, results=TABLE6)
    optimize(w, seeds=2, iterations=300)
    return w


@pytest.fixture(scope="module")
def fake_w(tmp_path_factory):
    """A whole synthetic full run (lab included) on the smoke case, 2 MPI ranks per run."""
    fake = FakeEngine(wall=90.0)
    w = tmp_path_factory.mktemp("fake") / "W"
    pipeline.full_run(
        w, SMOKE, runner=fake_runner(w, fake, jobs=2, ranks=2), lab=LAB, preset="smoke", stage_options=FAST
    )
    return w, fake


def test_paper_report_tables_and_key_figures(paper_w, tmp_path):
    res = cli("report", "--workdir", paper_w, "--out", tmp_path / "out")
    assert res.exit_code == 0, res.output + res.stderr
    path = tmp_path / "out" / "report.html"
    assert path.is_file() and f"report: {path}" in res.stdout
    html = path.read_text()
    # Table 4: C and D significant; Table 5 region; Eq. 4; Table 7's recommended point
    assert "significant factors: C, D" in html
    assert "region C 0.1..0.16, D 0.02..0.04" in html
    model = json.loads((paper_w / "ccd" / "model.json").read_text())
    r2 = model["statistics"]["r2"]
    assert f"R² {r2:.4f}" in html and r2 == pytest.approx(0.966, abs=0.001)
    assert "RPA = 21.88 + 1.363 C + 0.5015 D − 0.1125 C·D + 0.1396 C² + 0.55" in html
    rec = pd.read_csv(paper_w / "optimize" / "summary.csv").set_index("algorithm").loc["recommended"]
    assert f"recommended point C = {rec['C']:.4g}, D = {rec['D']:.4g}" in html
    assert "closest to the region centre in coded units" in html
    # the paper's chain has no simulation and no validation
    assert "Validation</th><td>not run" in html
    assert "0 distinct simulation(s), 0.000 CPU-hours" in html
    assert "LIGGGHTS</th><td>unknown (no simulation result in W)" in html
    # every Table 3 row with its RPA
    t3 = pd.read_csv(TABLE3)
    for v in t3["repose_angle"]:
        assert f"<td>{report.num(v)}</td>" in html
    # figures embedded, nothing fetched from elsewhere
    assert html.count('src="data:image/png;base64,') == 4  # pareto, ccd surface, convergence, optimize surface
    assert not re.search(r'(src|href)="(https?:|file:|//)', html)
    assert "<script" not in html


def test_report_of_a_ccd_only_workdir(tmp_path):
    """`rkbcal ccd cases/rkb.toml --workdir W --results table6.csv`, optimize, report."""
    w = tmp_path / "W"
    assert cli("ccd", RKB, "--workdir", w, "--results", TABLE6).exit_code == 0
    assert cli("optimize", "--workdir", w, "--optimizer-seeds", 2, "--iterations", 200).exit_code == 0
    res = cli("report", "--workdir", w)
    assert res.exit_code == 0, res.output + res.stderr
    assert (
        "sections: case done, lab not run, screen not run, ascent not run, ccd done, optimize done, "
        "calibrate not run, validate not run, study not run" in res.stdout
    )
    html = (w / "report" / "report.html").read_text()
    # the six stages that did not run are folded into one line, not given a heading each
    folded = html.split('<details class="notrun-stages"><summary>Not run (6): ', 1)[1].split("</summary>")[0]
    assert folded.split(", ")[0].startswith("Lab") and "Screening" in folded and "Validation" in folded
    assert html.count("No output of these stages") == 1 and '<h2 id="screen">' not in html
    assert '<a href="#screen">' not in html and '<a href="#ccd">' in html
    # headers read as words, not CSV column names
    heads = re.findall(r"<thead><tr>(.*?)</tr></thead>", html)
    assert heads and not [h for h in heads if "_" in h] and "sum of squares</th>" in "".join(heads)
    assert "Screening</th><td>not run" in html


def test_fake_full_run_report(fake_w):
    w, fake = fake_w
    out = report.write_report(w)
    assert all(out.sections[k] == "done" for k in ("case", "lab", "screen", "ascent", "ccd", "optimize", "validate"))
    assert out.sections["study"] == "not run"
    html = out.path.read_text()
    c = report.cost(w)
    assert c["distinct_jobs"] == fake.started == pipeline.count_jobs(w)
    # CPU-hours: wall 90 s x 2 ranks per job
    assert c["cpu_hours"] == pytest.approx(fake.started * 90 * 2 / 3600)
    assert f"{c['cpu_hours']:.3f} CPU-hours" in html
    per = {r["stage"]: r for r in c["per_stage"]}
    assert per["screen"]["distinct_jobs"] == 13
    assert per["ascent"]["simulations"] == 3 and per["ascent"]["not_in_earlier_stage"] == 2
    assert sum(r["not_in_earlier_stage"] for r in c["per_stage"]) == c["distinct_jobs"]
    assert FAKE_VERSION in html and c["liggghts_versions"] == [FAKE_VERSION]
    val = pd.read_csv(w / "validate" / "summary.csv").iloc[0]
    assert report.validation_text(val) in html and "Welch p" in html
    lab = pd.read_csv(w / "lab" / "summary.csv")
    # the example photos read 21.92 deg by the band rule (22.1 by the paper's whole-side line, test_lab.py)
    assert "lab repose angle 21.92° (n 6)" in html and "thousand_kernel_weight" in html
    assert len(lab) > 5
    # one target, named with its measurand and source; the lab's other figure is said not to be it (issue 25 item 6)
    keys = dict(out.key_figures)
    assert keys["Target"] == (
        "22.1 deg, band fit, 15-85 % of the apex height (lab.measurand 'band'); "
        "from 6 ILLUSTRATIVE readings (invented, not measured)"
    )
    assert keys["Lab"].startswith("lab repose angle 21.92° (n 6): not the target; the stages target the case's 22.1°")
    # the validation headline leads with the RE and its CI, then the equivalence verdict; the t-tests after
    assert re.match(r"RE [+-]\d+\.\d\d % \(95 % CI [+-]\d+\.\d\d … [+-]\d+\.\d\d %\); TOST ±1 %: ", keys["Validation"])
    assert keys["Validation"].index("TOST") < keys["Validation"].index("Welch p")
    assert "ILLUSTRATIVE readings, not measured" in html and "<th>measurand</th><td>band fit" in html
    # the full run's record: rule and decisions
    assert "significant in the screening: C, D" in html and "Stages of the last full run" in html
    assert "preset</th><td>smoke" in html
    # the fake backend writes a final dump per run: the validation's pile is drawn and embedded
    assert (w / "validate" / "pile.png").is_file() and "pile.png not drawn" not in html
    assert "Simulated pile at the optimum" in html


CAL_RECORDS = ROOT / "docs" / "data" / "calibration-rkb"


def records_w(tmp_path: Path, folder: str, stages: tuple[str, ...]) -> Path:
    """A W with the named stages of committed real-run records (docs/calibration-rkb.md) and their jobs only."""
    src, w = CAL_RECORDS / folder, tmp_path / folder
    (w / "jobs").mkdir(parents=True)
    shutil.copy(src / "case.toml", w / "case.toml")
    for stage in stages:
        shutil.copytree(src / stage, w / stage)
        for job in pd.read_csv(src / stage / "runs.csv")["job_id"]:
            if not (w / "jobs" / job).exists():
                shutil.copytree(src / "jobs" / job, w / "jobs" / job)
    return w


def test_calibrate_section_of_a_real_converged_run(tmp_path):
    """Part 5 of docs/calibration-rkb.md: 16 own runs, converged at C 0.08497, D 0.026985, then 32 validation runs."""
    w = records_w(tmp_path, "work-cal-wide-rkb", ("calibrate", "validate"))
    out = report.write_report(w)
    assert out.sections["calibrate"] == "done" and out.sections["validate"] == "done"
    assert out.sections["ccd"] == "not run" and out.sections["optimize"] == "not run"
    keys = dict(out.key_figures)
    assert keys["Direct calibration"].startswith("converged: C = 0.08497, D = 0.02698, predicted 22.15°")
    assert "(P 0.966); 16 runs" in keys["Direct calibration"]
    html = out.path.read_text()
    assert "C 0.05556..0.09673, D 0.02..0.1" in html  # the 95 % solution set the doc quotes
    assert "16 of a budget of 60 (10 new, 0 failed), 74 reused" in html
    assert "C 0.03..0.14 (log), D 0.02..0.1 (log)" in html and "mean 22.07°, sd 1.7, n 13" in html
    assert html.count(">confirm<") == 3  # iteration 8's action in the trace, then its two runs
    # cost: calibrate's own 16 runs and the validation's 32 fresh seeds, no job shared; nothing else in W
    per = {r["stage"]: r for r in report.cost(w)["per_stage"]}
    assert set(per) == {"calibrate", "validate"}
    assert per["calibrate"]["distinct_jobs"] == 16 and per["validate"]["not_in_earlier_stage"] == 32
    assert report.cost(w)["distinct_jobs"] == 48
    # the doc's part 5d, led by the RE with its CI and the equivalence verdict
    assert keys["Validation"].startswith("RE +0.55 % (95 % CI -1.46 … +2.56 %); TOST ±1 %: not shown (p 0.326)")
    assert "mean 22.22° ± 1.23 (n 32)" in keys["Validation"]


def test_calibrate_section_out_of_reach_and_unreadable(tmp_path):
    """Parts 1-3: calibrate stopped out of reach at the paper's box corner C 0.1, D 0.02."""
    w = records_w(tmp_path, "work-cal-rkb", ("calibrate",))
    out = report.write_report(w)
    assert out.sections["calibrate"] == "done" and out.sections["validate"] == "not run"
    assert dict(out.key_figures)["Direct calibration"].startswith("not_converged: C = 0.1, D = 0.02")
    assert "out of reach" in out.path.read_text()
    summary = pd.read_csv(w / "calibrate" / "summary.csv").drop(columns=["probability"])
    summary.to_csv(w / "calibrate" / "summary.csv", index=False)
    out = report.write_report(w)
    assert out.sections["calibrate"].startswith("unreadable: KeyError")


def test_missing_case_is_one_line(tmp_path):
    one_error_line(cli("report", "--workdir", tmp_path / "nowhere"), "no case.toml")
    (tmp_path / "w").mkdir()
    one_error_line(cli("report", "--workdir", tmp_path / "w"), "no case.toml", str(tmp_path / "w"))
    assert not (tmp_path / "w" / "report").exists()


def test_bad_case_in_workdir_is_one_line(tmp_path):
    w = tmp_path / "w"
    w.mkdir()
    (w / "case.toml").write_text("[case]\nname = 3\n")
    one_error_line(cli("report", "--workdir", w))


def test_unreadable_stage_is_shown_not_fatal(paper_w, tmp_path):
    w = tmp_path / "W"
    shutil.copytree(paper_w, w)
    (w / "ascent" / "summary.json").write_text("{ torn")
    (w / "ccd" / "coefficients.csv").write_text("")
    out = report.write_report(w, tmp_path / "r.html")
    assert out.path == tmp_path / "r.html"
    assert out.sections["ascent"].startswith("unreadable: ") and "not valid JSON" in out.sections["ascent"]
    assert out.sections["ccd"].startswith("unreadable: ")
    assert out.sections["screen"] == "done" and out.sections["optimize"] == "done"
    html = out.path.read_text()
    assert "could not be read" in html


def test_study_figures_when_present(paper_w, tmp_path):
    w = tmp_path / "W"
    shutil.copytree(paper_w, w)
    (w / "study").mkdir()
    pd.DataFrame(
        [
            {"item": "lift_speed", "value": 0.014, "unit": "m/s", "repose_angle": 22.0, "rule": "r", "detail": "d"},
            {"item": "measurement_moment", "value": 3.0, "unit": "s", "repose_angle": 22.0, "rule": "r", "detail": "d"},
        ]
    ).to_csv(w / "study" / "recommendation.csv", index=False)
    shutil.copy(w / "screen" / "pareto.png", w / "study" / "lift_speed.png")
    out = report.write_report(w)
    assert out.sections["study"] == "done"
    html = out.path.read_text()
    assert "study: lift_speed 0.014 m/s, measurement_moment 3 s" in html
    assert "Lift speed (Figure 8)" in html
    # an empty study folder is "not run"
    shutil.rmtree(w / "study")
    (w / "study").mkdir()
    assert report.write_report(w).sections["study"] == "not run"


def test_template_is_strict_and_escapes(paper_w):
    ctx = report.build_context(paper_w)
    ctx.pop("cost_table")
    import jinja2

    with pytest.raises(jinja2.UndefinedError):
        report.render_html(ctx)
    ctx = report.build_context(paper_w)
    ctx["case"].intro = "<script>alert(1)</script> & co"
    html = report.render_html(ctx)
    assert "<script>alert" not in html and "&lt;script&gt;alert(1)&lt;/script&gt; &amp; co" in html


def test_report_write_is_atomic(paper_w, tmp_path, monkeypatch):
    target = tmp_path / "r" / "report.html"
    target.parent.mkdir()
    target.write_text("old")

    def boom(ctx):
        raise RuntimeError("render failed")

    monkeypatch.setattr(report, "render_html", boom)
    with pytest.raises(RuntimeError):
        report.write_report(paper_w, target)
    assert target.read_text() == "old"
    assert [p.name for p in target.parent.iterdir()] == ["report.html"]


def test_cost_helpers():
    assert report.cpu_hours(
        [{"wall_time": 3600, "mpi_ranks": 2}, {"wall_time": 1800}, {"wall_time": None}, {"wall_time": "x"}]
    ) == pytest.approx(2.5)
    assert report.num(float("nan")) == "–" and report.num(None) == "–" and report.num(3.0) == "3"
    assert report.num(15e6) == "1.5e+07" and report.num(0.13412950784) == "0.1341"
    assert report.report_path("W") == Path("W/report/report.html")
    assert report.report_path("W", "x.html") == Path("x.html")
    assert report.report_path("W", "out") == Path("out/report.html")


# --------------------------------------------------------------------------- the page renders


def screenshot(html: Path, png: Path, tmp: Path, height: int = 3000) -> subprocess.CompletedProcess:
    args = [
        CHROMIUM,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--hide-scrollbars",
        f"--user-data-dir={tmp / 'profile'}",
        f"--screenshot={png}",
        f"--window-size=1200,{height}",
        html.resolve().as_uri(),
    ]
    return subprocess.run(args, capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)


@pytest.mark.skipif(
    CHROMIUM is None and not os.environ.get("CI"), reason="chromium not installed (bash scripts/install-chromium.sh)"
)
def test_report_renders_in_chromium(fake_w, tmp_path):
    from PIL import Image

    w, _ = fake_w
    out = report.write_report(w, tmp_path / "report.html")
    png = tmp_path / "report.png"
    p = screenshot(out.path, png, tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    assert png.is_file() and png.stat().st_size > 50_000, png.stat().st_size
    img = np.asarray(Image.open(png).convert("RGB"))
    assert img.shape[:2] == (3000, 1200)
    colours = np.unique(img.reshape(-1, 3)[::97], axis=0)
    assert len(colours) > 50  # text, tables and figures, not a blank page
    # the page's accent colour (headings, #8e1b1b) is drawn: the CSS applied
    assert np.any(np.all(np.abs(img.astype(int) - [0x8E, 0x1B, 0x1B]) < 12, axis=-1))
    # something is drawn in every 500-px band of the page (no empty half: the figures loaded)
    for y in range(0, 3000, 500):
        band = img[y : y + 500]
        assert (band.std(axis=(0, 1)) > 5).any(), y
    print(f"screenshot: {png} ({png.stat().st_size} bytes, {len(colours)} colours in the sample)")


def test_register_adds_both_commands():
    import click

    from rkbcal.cli import full_run, report

    group = click.Group("g")
    report.register(group)
    full_run.register(group)
    assert {"report", "full-run"} <= set(group.commands)
    res = CliRunner().invoke(group, ["report", "--help"])
    assert res.exit_code == 0 and "--out" in res.output
