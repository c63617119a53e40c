"""The DOE stages screen -> ascent -> ccd (issue 3).

* Paper data through ``--results``: Table 3 (corrected, B in Pa: tests/data/stages/),
  Table 5 and Table 6 reproduce the paper's significance, CCD region and Eq. 4.
* A synthetic engine (``fake_engine``): a ``testing.SyntheticBackend`` injected through the
  runner (``Runner(w, backend=...)``) or the CLI (``main(obj={"backend": ...})``); it writes a
  LIGGGHTS log and a lattice-cone dump at a known response, which ``jobs.analyse`` measures with
  the real estimator, so the simulated branches, resume, failed runs and the CSV consistency
  are tested in about a second per run.
* ``@pytest.mark.liggghts``: the real smoke chain on cases/smoke.toml.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from conftest import copy_jobs  # the session's finished smoke runs into a W

from rkbcal import testing
from rkbcal.case import load_case
from rkbcal.cli import main
from rkbcal.errors import InputError
from rkbcal.run import jobs
from rkbcal.run.runner import Runner
from rkbcal.stages.ascent import ascent
from rkbcal.stages.ccd import ccd
from rkbcal.stages.screen import screen
from rkbcal.stats import designs
from rkbcal.stats.rsm import QuadraticModel, eval_polynomial

ROOT = Path(__file__).resolve().parent.parent
RKB = ROOT / "cases" / "rkb.toml"
SMOKE = ROOT / "cases" / "smoke.toml"
PAPER = ROOT / "tests" / "data" / "paper"
STAGES = ROOT / "tests" / "data" / "stages"
TABLE3 = STAGES / "table3_corrected_pa.csv"  # Table 3 with the two fixes of test_rsm.py, B in Pa
TABLE3_PRINTED = STAGES / "table3_pa.csv"
TABLE5 = PAPER / "table5.csv"
TABLE6 = PAPER / "table6.csv"
EQ4 = {"Intercept": 21.88, "C": 1.36, "D": 0.5015, "C:D": -0.1125, "C^2": 0.1396, "D^2": 0.5569}
PNG = b"\x89PNG\r\n\x1a\n"


def cli(*args, env=None, backend=None):
    """The CLI; with ``backend``, runs of --backend local go to it (cli.common.injected_backend)."""
    return CliRunner().invoke(main, [str(a) for a in args], env=env, obj={"backend": backend} if backend else None)


def assert_bad_input(res, *words):
    """Exit code 2 and one `rkbcal: error:` line naming the problem."""
    assert res.exit_code == 2, res.output
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("rkbcal: error: "), res.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])


# --------------------------------------------------------------------------- synthetic engine


def synthetic_angle(point: dict, seed: int) -> float:
    """A known response in natural units: linear in C and D, plus seed noise (a function of C only,
    so every other PB column is orthogonal to it and only C and D come out significant)."""
    c, d = point["static_friction_pp"], point["rolling_friction_pp"]
    return 10.0 + 40.0 * c + 60.0 * d + 0.2 * math.sin(7.0 * seed + 3.0 * c)


@pytest.fixture
def fake_engine():
    return testing.SyntheticBackend(synthetic_angle)


def fake_runner(fake, w: Path, **kw) -> Runner:
    """A runner whose runs go to the synthetic backend (a stage without runner= would start LIGGGHTS)."""
    return Runner(w, backend=fake, **kw)


class NoEngine(testing.SyntheticBackend):
    """A backend that has no engine: looking it up is bad input, and a run is a test failure."""

    def find_engine(self, binary=None):
        raise InputError("LIGGGHTS engine not found (test)")

    def run(self, *args, **kwargs):
        raise AssertionError("a run was started")


def assert_runs_consistent(w: Path, stage: str):
    runs = pd.read_csv(w / stage / "runs.csv")
    assert len(runs) > 0
    for r in runs.itertuples():
        result = jobs.load_result(jobs.job_dir(w, r.job_id))
        assert result is not None, r.job_id
        assert result["status"] == r.status
        if r.status == "ok":
            assert result["repose_angle"] == pytest.approx(r.repose_angle, abs=1e-12)
        assert result["seed"] == r.seed
    return runs


# --------------------------------------------------------------------------- paper data via --results


@pytest.fixture(scope="module")
def paper_chain(tmp_path_factory):
    w = tmp_path_factory.mktemp("paper")
    s = screen(w, RKB, results=TABLE3)
    a = ascent(w, results=TABLE5)
    c = ccd(w, results=TABLE6)
    return w, s, a, c


def test_screen_table3_significance(paper_chain):
    w, s, _, _ = paper_chain
    assert s.significant == ["C", "D"]
    assert s.pareto_order[:2] == ["C", "D"]
    assert s.pareto_order == list("CDABEHGF")  # paper Fig. 11
    eff = pd.read_csv(w / "screen" / "effects.csv").set_index("symbol")
    assert list(eff.columns[:1]) == ["name"]
    for col in ("effect", "coefficient", "sum_sq", "F", "p", "rank", "significant"):
        assert col in eff.columns
    assert eff.loc["C", "F"] == pytest.approx(56.07, abs=0.01)
    assert eff.loc["C", "sum_sq"] == pytest.approx(921.03, abs=0.05)
    assert eff.loc["D", "p"] == pytest.approx(0.0350, abs=1e-4)
    assert set(eff.index[eff["p"] < 0.05]) == {"C", "D"}
    sig = pd.read_csv(w / "screen" / "significant.csv")
    assert list(sig["symbol"]) == ["C", "D"]
    design = pd.read_csv(w / "screen" / "design.csv")
    assert {"A", "A_coded", "H", "H_coded"} <= set(design.columns) and len(design) == 13
    assert set(np.unique(design[[f"{x}_coded" for x in "ABCDEFGH"]].to_numpy())) == {-1.0, 0.0, 1.0}
    assert (w / "screen" / "pareto.png").read_bytes()[:8] == PNG
    assert (w / "case.toml").read_text() == RKB.read_text()


def test_screen_table3_as_printed(tmp_path):
    """As printed, A is unbalanced (not a PB column): said so, and D misses 0.05 (p 0.055)."""
    s = screen(tmp_path, RKB, results=TABLE3_PRINTED)
    assert s.significant == ["C"] and s.pareto_order[:2] == ["C", "D"]
    assert any("not orthogonal" in n for n in s.notes)


def test_ascent_table5_region(paper_chain):
    w, _, a, _ = paper_chain
    assert a.symbols == ["C", "D"]
    assert a.best_point == 2 and a.best_angle == pytest.approx(22.1)
    region = pd.read_csv(w / "ascent" / "region.csv").set_index("symbol")
    assert list(region.columns) == ["name", "low", "high", "centre", "half_range"]
    assert region.loc["C", ["low", "high"]].tolist() == pytest.approx([0.1, 0.16])
    assert region.loc["D", ["low", "high"]].tolist() == pytest.approx([0.02, 0.04])
    assert region.loc["C", "centre"] == pytest.approx(0.13) and region.loc["D", "half_range"] == pytest.approx(0.01)
    path = pd.read_csv(w / "ascent" / "path.csv")
    assert len(path) == 8 and path["best"].sum() == 1 and int(path.loc[path["best"], "point"].iloc[0]) == 2
    assert path["relative_error"].iloc[1] == pytest.approx(0.0)


def test_ccd_table6_reproduces_eq4(paper_chain):
    w, _, _, c = paper_chain
    model = json.loads((w / "ccd" / "model.json").read_text())
    for term, value in EQ4.items():
        assert model["coefficients"]["coded"][term] == pytest.approx(value, abs=0.01), term
    assert set(model["coefficients"]["natural"]) == set(EQ4)
    coding = {f["symbol"]: f for f in model["factors"]}
    assert coding["C"]["centre"] == pytest.approx(0.13) and coding["C"]["half_range"] == pytest.approx(0.03)
    assert coding["D"]["centre"] == pytest.approx(0.03) and coding["D"]["half_range"] == pytest.approx(0.01)
    assert model["measured_repose_angle"] == pytest.approx(22.1)
    assert model["alpha"] == pytest.approx(2**0.5)
    # natural-unit coefficients predict the same RPA at every design point
    design = pd.read_csv(w / "ccd" / "design.csv")
    coded = eval_polynomial(model["coefficients"]["coded"], {s: design[f"{s}_coded"] for s in "CD"})
    natural = eval_polynomial(
        model["coefficients"]["natural"],
        {s: coding[s]["centre"] + design[f"{s}_coded"] * coding[s]["half_range"] for s in "CD"},
    )
    assert natural == pytest.approx(coded, abs=1e-9)
    restored = QuadraticModel.from_dict(model)
    assert restored.predict(design[["C", "D"]]) == pytest.approx(c.model.predict(design[["C", "D"]]), abs=1e-9)
    anova = pd.read_csv(w / "ccd" / "anova.csv").set_index("source")
    assert {"Model", "C", "D", "C:D", "C^2", "D^2", "Residual", "Lack of Fit", "Pure Error", "Cor Total"} <= set(
        anova.index
    )
    assert anova.loc["Pure Error", "df"] == 4 and anova.loc["Lack of Fit", "df"] == 3
    st = model["statistics"]
    assert 0.9 < st["r2"] <= 1 and st["adj_r2"] < st["r2"] and st["pred_r2"] < st["adj_r2"]
    assert model["canonical"]["nature"] in ("minimum", "maximum", "saddle", "ridge")
    assert (w / "ccd" / "surface.png").read_bytes()[:8] == PNG


def test_ccd_results_on_fresh_workdir_reads_region_off_the_table(tmp_path):
    """`rkbcal ccd cases/rkb.toml --workdir W --results table6.csv` on an empty W."""
    res = cli("ccd", RKB, "--workdir", tmp_path, "--results", TABLE6)
    assert res.exit_code == 0, res.output
    model = json.loads((tmp_path / "ccd" / "model.json").read_text())
    assert {r["symbol"]: (r["low"], r["high"]) for r in model["region"]} == {
        "C": pytest.approx((0.1, 0.16)),
        "D": pytest.approx((0.02, 0.04)),
    }
    for term, value in EQ4.items():
        assert model["coefficients"]["coded"][term] == pytest.approx(value, abs=0.01), term
    assert "R2" in res.output and "canonical" in res.output


def test_results_by_factor_name(tmp_path):
    t6 = pd.read_csv(TABLE6).rename(columns={"C": "static_friction_pp", "D": "rolling_friction_pp"})
    f = tmp_path / "t6.csv"
    t6.drop(columns=["C_coded", "D_coded", "point"]).to_csv(f, index=False)
    out = ccd(tmp_path / "w", case=RKB, results=f)
    assert out.model.coefficients["C"] == pytest.approx(EQ4["C"], abs=0.01)
    assert out.model.statistics.df_pure_error == 4  # centre rows grouped into one point


def test_paper_chain_reproducible(paper_chain, tmp_path):
    w, *_ = paper_chain
    screen(tmp_path, RKB, results=TABLE3)
    ascent(tmp_path, results=TABLE5)
    ccd(tmp_path, results=TABLE6)
    for name in (
        "screen/design.csv",
        "screen/runs.csv",
        "screen/effects.csv",
        "screen/significant.csv",
        "screen/anova.csv",
        "ascent/path.csv",
        "ascent/region.csv",
        "ccd/design.csv",
        "ccd/anova.csv",
        "ccd/coefficients.csv",
    ):
        assert (w / name).read_text() == (tmp_path / name).read_text(), name
    a, b = (json.loads((d / "ccd" / "model.json").read_text()) for d in (w, tmp_path))
    a.pop("external_results"), b.pop("external_results")
    assert a == b


# --------------------------------------------------------------------------- designs as used by the stages


def test_pb_columns_orthogonal():
    case = load_case(RKB)
    d = designs.plackett_burman(designs.as_factors(case.factors), center_points=1)
    x = d[d["kind"] == "factorial"][[f"{s}_coded" for s in "ABCDEFGH"]].to_numpy()
    assert x.shape == (12, 8)
    assert np.allclose(x.T @ x, 12 * np.eye(8)) and np.allclose(x.sum(axis=0), 0)
    assert (d[d["kind"] == "center"][[f"{s}_coded" for s in "ABCDEFGH"]].to_numpy() == 0).all()
    assert d.loc[0, "B"] in (13e6, 17e6)  # the case's Pa, not the paper's MPa


def test_ccd_design_equals_table6(fake_engine, tmp_path):
    region = tmp_path / "ascent" / "region.csv"
    region.parent.mkdir(parents=True)
    region.write_text(
        "symbol,name,low,high,centre,half_range\nC,static_friction_pp,0.1,0.16,0.13,0.03\n"
        "D,rolling_friction_pp,0.02,0.04,0.03,0.01\n"
    )
    out = ccd(tmp_path, case=RKB, repeats=1, runner=fake_runner(fake_engine, tmp_path))
    t6 = pd.read_csv(TABLE6)
    design = pd.read_csv(tmp_path / "ccd" / "design.csv")
    assert len(design) == 13
    assert design[["C_coded", "D_coded"]].to_numpy() == pytest.approx(t6[["C_coded", "D_coded"]].to_numpy(), abs=5e-4)
    assert design[["C", "D"]].to_numpy() == pytest.approx(t6[["C", "D"]].to_numpy(), abs=5e-4)
    assert (design["A"] == 0.3).all() and (design["B"] == 15e6).all()  # the others at the case default
    assert out.alpha == pytest.approx(2**0.5)
    assert list(design["kind"]) == ["factorial"] * 4 + ["axial"] * 4 + ["center"] * 5
    # the 5 centre runs are replicates: each its own seed and job, not one cached simulation
    runs = pd.read_csv(tmp_path / "ccd" / "runs.csv")
    centre = runs[runs["point"] >= 9]
    assert list(centre["seed"]) == [0, 1, 2, 3, 4] and centre["job_id"].nunique() == 5
    assert (runs.loc[runs["point"] < 9, "seed"] == 0).all()
    assert out.model.statistics.df_pure_error == 4


# --------------------------------------------------------------------------- simulated chain (synthetic engine)


@pytest.fixture(scope="module")
def fake_chain(tmp_path_factory):
    """screen -> ascent -> ccd on the synthetic backend, once for the tests that only read it (42 runs);
    its backend is the last item (``started`` counts the runs it made)."""
    fake = testing.SyntheticBackend(synthetic_angle)
    w = tmp_path_factory.mktemp("chain") / "w"
    runner = fake_runner(fake, w, jobs=2)
    s = screen(w, SMOKE, runner=runner, repeats=2)
    a = ascent(w, steps=5, repeats=1, runner=runner)
    c = ccd(w, center_points=3, repeats=1, runner=runner)
    return w, s, a, c, fake


def test_fake_chain_end_to_end(fake_chain):
    w, s, a, c, fake = fake_chain
    assert s.significant[:2] == ["C", "D"] and s.n_runs == 26
    runs = assert_runs_consistent(w, "screen")
    assert list(runs.groupby("point")["seed"].apply(list).iloc[0]) == [0, 1]  # each repeat its own seed
    ascent_runs = assert_runs_consistent(w, "ascent")
    assert_runs_consistent(w, "ccd")
    # the ascent starts at the PB centre (held factors at defaults = centres): the same job, not a rerun
    centre_job = runs.loc[(runs["point"] == 13) & (runs["seed"] == 0), "job_id"].iloc[0]
    assert ascent_runs.loc[ascent_runs["point"] == 1, "job_id"].iloc[0] == centre_job
    assert pd.read_csv(w / "screen" / "design.csv").loc[12, "A"] == 0.3  # not 0.30000000000000004
    # synthetic response: centre ~33 > 22.1 measured -> descent; C moves 0.5 coded per step
    assert a.sign == -1 and a.base == "C"
    assert 0 < a.best_point <= len(a.path)
    region = pd.read_csv(w / "ascent" / "region.csv").set_index("symbol")
    assert list(region.index) == s.significant
    model = json.loads((w / "ccd" / "model.json").read_text())
    assert [r["symbol"] for r in model["region"]] == list(region.index)
    assert model["statistics"]["r2"] > 0.99  # the synthetic response is linear in C, D
    assert model["coefficients"]["natural"]["C"] == pytest.approx(40.0, rel=0.05)
    assert len(pd.read_csv(w / "ccd" / "runs.csv")) == 4 + 4 + 3  # k = 2, 3 centre points, 1 repeat


def test_ascent_direction_follows_coefficients(fake_chain):
    w, s, a, _, _ = fake_chain
    eff = pd.read_csv(w / "screen" / "effects.csv").set_index("symbol")
    path = pd.read_csv(w / "ascent" / "path.csv")
    sym = a.symbols
    coef = np.array([eff.loc[x, "coefficient"] for x in sym])
    steps = np.diff(path[[f"{x}_coded" for x in sym]].to_numpy(), axis=0)
    expected = a.sign * 0.5 * coef / np.max(np.abs(coef))
    assert steps == pytest.approx(np.tile(expected, (len(steps), 1)), abs=1e-12)
    # the path starts at the screening centre; held factors stay at the case default
    assert path.loc[0, [f"{x}_coded" for x in sym]].to_numpy() == pytest.approx(0.0)
    case = load_case(SMOKE)
    for f in case.factors:
        if f.symbol not in sym:
            assert (path[f.symbol] == f.default).all()


def test_ascent_forced_factors_and_up_direction(fake_engine, tmp_path):
    w = tmp_path / "w"
    runner = fake_runner(fake_engine, w)
    screen(w, SMOKE, repeats=1, runner=runner)
    a = ascent(w, factors="C", direction="up", steps=3, repeats=1, runner=runner)
    assert a.symbols == ["C"] and a.sign == 1
    assert list(pd.read_csv(w / "ascent" / "path.csv")["C"]) == pytest.approx([0.4, 0.55, 0.7])
    # best is the first step (angles rise away from 22.1): bracket with what exists, and say so
    assert a.best_point == 1 and any("first" in n for n in a.notes)
    assert a.region.loc[0, "low"] == pytest.approx(0.4) and a.region.loc[0, "high"] == pytest.approx(0.55)


def test_ascent_stops_at_physical_range(fake_engine, tmp_path):
    w = tmp_path / "w"
    runner = fake_runner(fake_engine, w)
    screen(w, SMOKE, repeats=1, runner=runner)
    a = ascent(w, factors="C,D", steps=8, step=0.5, repeats=1, runner=runner)  # C: 0.4, 0.25, 0.1, -0.05 ...
    assert len(a.path) == 3 and any("physical" in n for n in a.notes)
    assert (a.path["C"] > 0).all()


def test_resume_does_not_start_the_engine(fake_chain):
    w, s, a, c, fake = fake_chain
    before = {p: p.stat().st_mtime_ns for p in (w / "jobs").glob("*/result.json")}
    started = fake.started
    made = set().union(*(pd.read_csv(w / st / "runs.csv")["job_id"] for st in ("screen", "ascent", "ccd")))
    assert started == len(made)  # one run per job: the ascent's first point reused the PB centre's
    none = NoEngine(synthetic_angle)
    runner = fake_runner(none, w)
    s2 = screen(w, SMOKE, repeats=2, runner=runner)
    a2 = ascent(w, steps=5, repeats=1, runner=runner)
    c2 = ccd(w, center_points=3, repeats=1, runner=runner)
    assert fake.started == started and none.started == 0
    assert {p: p.stat().st_mtime_ns for p in (w / "jobs").glob("*/result.json")} == before
    assert s2.significant == s.significant and a2.best_point == a.best_point
    assert c2.model.coefficients == pytest.approx(c.model.coefficients)


def test_resume_with_real_run_job_needs_no_engine(fake_engine, tmp_path, monkeypatch):
    """The library's own local backend (no runner=) on a W whose jobs all have results: no engine
    lookup at all ($RKBCAL_LIGGGHTS names no file, so a lookup would be an InputError)."""
    w = tmp_path / "w"
    screen(w, SMOKE, repeats=1, runner=fake_runner(fake_engine, w))
    monkeypatch.setenv("RKBCAL_LIGGGHTS", str(tmp_path / "no-such-liggghts"))
    out = screen(w, SMOKE, repeats=1)
    assert out.n_valid == 13 and fake_engine.started == 13


def test_failed_runs_are_skipped_and_listed(fake_engine, tmp_path):
    fake_engine.fail = lambda point, seed: seed == 1 and point["static_friction_pp"] > 0.6
    # the library's default is the CLI's: one retry with seed + 1000, and here every retry passes
    retried = screen(tmp_path / "default", SMOKE, repeats=2, runner=fake_runner(fake_engine, tmp_path / "default"))
    assert retried.n_valid == 26 and not retried.failed
    assert sorted(pd.read_csv(tmp_path / "default" / "screen" / "runs.csv")["seed"])[-6:] == [1001] * 6
    out = screen(tmp_path, SMOKE, runner=fake_runner(fake_engine, tmp_path, retries=0), repeats=2)
    assert out.n_runs == 26 and out.n_valid == 20 and len(out.failed) == 6
    assert all(f["status"] == "failed" for f in out.failed)
    assert all("synthetic failure (rkbcal.testing)" in f["message"] for f in out.failed)
    runs = pd.read_csv(tmp_path / "screen" / "runs.csv")
    assert (runs["status"] == "failed").sum() == 6
    res = cli("screen", SMOKE, "--workdir", tmp_path, "--repeats", 2, "--quiet", "--retries", "0", backend=fake_engine)
    assert res.exit_code == 0 and res.output.count("failed: point") == 6
    # the CLI's default retries each failed run once with seed + 1000: here they all pass
    res = cli("screen", SMOKE, "--workdir", tmp_path, "--repeats", 2, "--quiet", backend=fake_engine)
    assert res.exit_code == 0 and res.output.count("failed: point") == 0
    assert "(26 valid, 0 failed)" in res.output


def test_all_failed_runs_exit_2(fake_engine, tmp_path):
    fake_engine.fail = lambda point, seed: True
    res = cli("screen", SMOKE, "--workdir", tmp_path, "--repeats", 1, "--quiet", backend=fake_engine)
    assert_bad_input(res, "all 13 runs failed")
    assert (tmp_path / "screen" / "runs.csv").is_file()  # the record of what failed is kept


def test_cli_progress_lines(fake_engine, tmp_path):
    res = cli("screen", SMOKE, "--workdir", tmp_path, "--repeats", 1, "--jobs", 2, backend=fake_engine)
    assert res.exit_code == 0, res.output
    lines = [x for x in res.stderr.splitlines() if x.startswith("[")]
    assert len(lines) == 13 and lines[-1].startswith("[13/13] ok ")
    assert "significant (p < 0.05)" in res.stdout


# --------------------------------------------------------------------------- bad input


def test_stage_before_its_predecessor(tmp_path):
    assert_bad_input(cli("screen", "--workdir", tmp_path), "case.toml", "rkbcal screen CASE")
    assert_bad_input(cli("ccd", "--workdir", tmp_path), "case.toml", "as CASE")
    assert_bad_input(cli("ascent", "--workdir", tmp_path), "case.toml", "as CASE")
    assert_bad_input(cli("ascent", "--workdir", tmp_path, RKB), "screen/effects.csv", "rkbcal screen")
    assert_bad_input(cli("ccd", "--workdir", tmp_path, RKB), "ascent/region.csv", "rkbcal ascent")


def test_malformed_upstream_csv(tmp_path):
    w = tmp_path / "w"
    screen(w, RKB, results=TABLE3)
    (w / "screen" / "effects.csv").write_text("symbol,coefficient,p\nC,abc,0.01\n")
    assert_bad_input(cli("ascent", "--workdir", w), "effects.csv", "coefficient")
    (w / "screen" / "effects.csv").write_text('just,garbage\n"unterminated\n')
    assert_bad_input(cli("ascent", "--workdir", w), "effects.csv")
    (w / "ascent").mkdir(exist_ok=True)
    (w / "ascent" / "region.csv").write_text("symbol,low\nC,0.1\n")
    assert_bad_input(cli("ccd", "--workdir", w), "region.csv", "high")
    (w / "ascent" / "region.csv").write_text("symbol,low,high\nC,0.2,0.1\nD,0.02,0.04\n")
    assert_bad_input(cli("ccd", "--workdir", w), "region.csv", "below")


def test_bad_results_file(tmp_path):
    f = tmp_path / "r.csv"
    f.write_text("C,D\n0.1,0.02\n")
    assert_bad_input(cli("screen", RKB, "--workdir", tmp_path / "w", "--results", f), "repose_angle")
    f.write_text("C,D,repose_angle,rolling_convention\n0.1,0.02,x,edem\n")
    assert_bad_input(cli("screen", RKB, "--workdir", tmp_path / "w", "--results", f), "not a number")
    assert_bad_input(cli("screen", RKB, "--workdir", tmp_path / "w", "--results", tmp_path / "none.csv"), "not found")


def test_results_must_state_their_rolling_convention_and_never_mix(tmp_path):
    """D and G mean different torques in EDEM and LIGGGHTS (docs/rolling-friction.md)."""
    t6 = pd.read_csv(TABLE6)
    bare = tmp_path / "bare.csv"
    t6.drop(columns=["rolling_convention"]).to_csv(bare, index=False)
    assert_bad_input(
        cli("ccd", RKB, "--workdir", tmp_path / "w1", "--results", bare),
        "rolling_convention",
        "--results-convention",
    )
    # the option states it for a file without the column
    assert (
        cli("ccd", RKB, "--workdir", tmp_path / "w2", "--results", bare, "--results-convention", "edem").exit_code == 0
    )
    # a file in the other convention than the case's is refused, by column or by option
    assert_bad_input(
        cli("ccd", RKB, "--workdir", tmp_path / "w3", "--results", bare, "--results-convention", "liggghts"),
        "would mix",
        "edem",
    )
    mixed = t6.copy()
    mixed.loc[0, "rolling_convention"] = "liggghts"
    f = tmp_path / "mixed.csv"
    mixed.to_csv(f, index=False)
    assert_bad_input(cli("ccd", RKB, "--workdir", tmp_path / "w4", "--results", f), "mix")
    assert_bad_input(
        cli("ccd", RKB, "--workdir", tmp_path / "w5", "--results", TABLE6, "--results-convention", "liggghts"),
        "says",
    )
    # no rolling column, nothing to mix
    g = tmp_path / "c_only.csv"
    t6[["C", "repose_angle"]].to_csv(g, index=False)
    assert "rolling" not in cli("ccd", RKB, "--workdir", tmp_path / "w6", "--results", g).output


def test_too_few_points_to_fit(tmp_path):
    f = tmp_path / "r.csv"
    pd.read_csv(TABLE6).head(4).to_csv(f, index=False)  # the 4 factorial runs only
    assert_bad_input(cli("ccd", RKB, "--workdir", tmp_path / "w", "--results", f), "too few")
    g = tmp_path / "s.csv"
    pd.read_csv(TABLE3).head(6).to_csv(g, index=False)
    assert_bad_input(cli("screen", RKB, "--workdir", tmp_path / "w2", "--results", g), "too few")


def test_nothing_significant(tmp_path):
    t = pd.read_csv(TABLE3)
    rng = np.random.default_rng(1)
    t["repose_angle"] = 30 + rng.normal(0, 1, len(t))
    f = tmp_path / "flat.csv"
    t.to_csv(f, index=False)
    res = cli("screen", RKB, "--workdir", tmp_path, "--results", f)
    assert res.exit_code == 0 and "significant (p < 0.05): none" in res.output
    assert_bad_input(cli("ascent", "--workdir", tmp_path), "no factor was significant", "--factors")


def test_different_case_refused(tmp_path):
    screen(tmp_path, RKB, results=TABLE3)
    assert_bad_input(cli("ascent", "--workdir", tmp_path, SMOKE), "different case.toml")


def test_ccd_needs_two_factors(tmp_path):
    screen(tmp_path, RKB, results=TABLE3)
    ascent(tmp_path, results=TABLE5, factors="C")
    assert_bad_input(cli("ccd", "--workdir", tmp_path), "at least 2 factors")


# --------------------------------------------------------------------------- real engine


@pytest.mark.liggghts
def test_smoke_chain_on_liggghts(tmp_path, smoke_full_run):
    """screen -> ascent -> ccd on cases/smoke.toml with LIGGGHTS, the stages one by one from the command
    line. The session's smoke full run (the same presets) made the real runs of the points they share, so
    only the points it did not run are simulated here."""
    w = tmp_path / "w"
    copy_jobs(smoke_full_run[0], w)
    rk = [str(Path(sys.executable).with_name("rkbcal"))]
    t0 = time.time()

    def run(*args):
        p = subprocess.run(rk + [str(a) for a in args], capture_output=True, text=True, cwd=ROOT)
        print(p.stdout)
        return p

    p = run("screen", SMOKE, "--workdir", w, "--repeats", 1, "--jobs", 2)
    assert p.returncode == 0, p.stderr
    # one progress line per attempt: a smoke pile too low to measure (bad_dump) is retried with a new seed
    progress = [x for x in p.stderr.splitlines() if x.startswith("[")]
    screen_runs = pd.read_csv(w / "screen" / "runs.csv")
    retried = int(screen_runs["attempt"].gt(0).sum()) if "attempt" in screen_runs else 0
    assert len(screen_runs) == 13 and len(progress) == 13 + retried
    # the full run's factors (a 100-bean pile is noisy: its screen may find one, and full-run tops it up),
    # so that ascent and ccd ask for the runs it made
    chosen = pd.read_csv(smoke_full_run[0] / "ascent" / "region.csv")["symbol"]
    force = ["--factors", ",".join(chosen)]
    p = run("ascent", "--workdir", w, "--repeats", 1, "--jobs", 2, "--steps", 3, *force)
    assert p.returncode == 0, p.stderr
    p = run("ccd", "--workdir", w, "--repeats", 1, "--jobs", 2, "--center-points", 2)
    assert p.returncode in (0, 2), p.stderr
    if p.returncode == 2:  # failed runs that leave too few points: still one clear line
        assert len(p.stderr.strip().splitlines()) == 1 and "rkbcal: error:" in p.stderr
        pytest.fail(f"ccd could not fit: {p.stderr}")
    for stage, names in {
        "screen": ("design.csv", "runs.csv", "effects.csv", "significant.csv", "pareto.png"),
        "ascent": ("path.csv", "region.csv", "runs.csv"),
        "ccd": ("design.csv", "runs.csv", "model.json", "anova.csv", "surface.png"),
    }.items():
        for n in names:
            assert (w / stage / n).is_file(), (stage, n)
        runs = assert_runs_consistent(w, stage)
        design = pd.read_csv(w / stage / "design.csv")
        assert set(runs["point"]) == set(design["point"])
    region = pd.read_csv(w / "ascent" / "region.csv")
    model = json.loads((w / "ccd" / "model.json").read_text())
    assert [r["symbol"] for r in model["region"]] == list(region["symbol"])
    n = sum(len(pd.read_csv(w / s / "runs.csv")) for s in ("screen", "ascent", "ccd"))
    print(f"smoke chain: {n} simulations, {time.time() - t0:.0f} s wall, R2 {model['statistics']['r2']:.3f}")
    # resume: nothing reruns
    t1 = time.time()
    p = run("screen", SMOKE, "--workdir", w, "--repeats", 1)
    assert p.returncode == 0
    progress = [x for x in p.stderr.splitlines() if x.startswith("[")]
    assert len(progress) == 13 + retried and all("(cached)" in x for x in progress)
    assert time.time() - t1 < 60
