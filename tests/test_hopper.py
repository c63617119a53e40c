"""The hopper experiment (rkbcal.experiments.hopper): its case fields, its deck, its stand-in through the
synthetic backend, and one real LIGGGHTS run of cases/hopper-smoke.toml."""

from __future__ import annotations

import json
import math
import re
import warnings
from pathlib import Path

import jinja2
import numpy as np
import pytest
from click.testing import CliRunner

from rkbcal import discharge, experiments, testing
from rkbcal.case import load_case
from rkbcal.cli import main
from rkbcal.experiments import hopper
from rkbcal.run import deck, jobs
from rkbcal.run.runner import Runner, Task

ROOT = Path(__file__).resolve().parent.parent
CASE = ROOT / "cases" / "hopper-smoke.toml"


def cli(*args, backend=None):
    with warnings.catch_warnings():
        warnings.simplefilter("default")
        return CliRunner().invoke(
            main, [str(a) for a in args], obj={"backend": backend} if backend is not None else None
        )


def case_with(tmp_path, replace: dict[str, str | None], extra: str = "") -> Path:
    """cases/hopper-smoke.toml with [experiment] lines replaced (None: dropped) and ``extra`` added to it."""
    text = CASE.read_text()
    for key, line in replace.items():
        text, n = re.subn(rf"^{key} = .*$", line or "", text, count=1, flags=re.M)
        assert n == 1, key
    if extra:
        text = text.replace('kind = "hopper"\n', f'kind = "hopper"\n{extra}\n', 1)
    path = tmp_path / "case.toml"
    path.write_text(text)
    return path


def test_registered_and_the_smoke_case_parses():
    assert "hopper" in experiments.kinds()
    case = load_case(CASE)
    assert case.experiment == "hopper" and isinstance(experiments.of(case), hopper.Hopper)
    opts = case.experiment_options
    assert opts["diameter"] == 0.070 and opts["orifice_diameter"] == 0.045 and opts["wall_segments"] == 48
    names = [r.name for r in experiments.of(case).responses]
    assert names == ["mass_flow_rate", "discharge_time"]
    assert experiments.of(case).first_response.allowed == (0.0, 100.0)
    assert {"blocked", "no_steady_window", "not_settled", "short_insertion"} <= set(experiments.of(case).statuses)


def test_deck_renders_strictly_and_opens_the_gate_after_settling():
    case = load_case(CASE)
    run_input = hopper.Hopper().write_input(case, case.defaults(), 0)
    text = run_input.files[hopper.DECK_NAME]
    assert set(run_input.files) == {"in.hopper", "hopper_wall.stl", "hopper_floor.stl", "bean.clump"}
    assert "{{" not in text and "{%" not in text
    lines = text.splitlines()

    def at(prefix: str) -> int:
        found = [i for i, line in enumerate(lines) if re.match(prefix, line)]
        assert len(found) == 1, (prefix, found)
        return found[0]

    # the gate is a plane at the hopper's floor level, removed once, after the settle loop has ended
    z_f = hopper.catch_depth(case)
    gate = at(r"fix +gate all wall/gran .* primitive type 2 zplane ")
    assert float(lines[gate].split()[-1]) == pytest.approx(z_f)
    settle_done, unfix, fill_done = at(r"label +settle_done"), at(r"unfix +gate"), at(r"label +fill_done")
    assert fill_done < at(r"label +settle_loop") < settle_done < unfix < at(r"fix +dis all ave/time")
    assert "ke/multisphere" in text and "v_ketot<" in text  # the settling check: KE below a threshold ...
    assert re.search(r'if +"\$\{nquiet\} >= \d+" then "variable settled equal 1" "jump SELF settle_done"', text)
    # the discharge record counts the spheres below the orifice plane, from t0
    assert re.search(r"region +below block INF INF INF INF INF \S+ units box", text)
    assert "variable        tdis equal (step-v_gate_step)*" in text
    assert lines[-2].startswith('print           "RKBCAL stop_reason')  # the end marker, then the final dump
    # the required settings of liggghts-notes.md
    for needed in ("atom_modify     map array", "newton          off", "communicate     single vel yes"):
        assert needed in text
    assert "orientation random region fillzone" in text
    primes = [int(w) for w in re.findall(r"(?:multisphere|discrete|region seed) (\d+)", text)]
    assert len(primes) == 3 and all(p > 10000 for p in primes)
    # StrictUndefined: a value left out is an error, never an empty string
    template = (deck.TEMPLATE_DIR / hopper.TEMPLATE).read_text()
    with pytest.raises(jinja2.UndefinedError):
        deck.render_template_text(template, {"case_name": "x"})
    # the meshes: one ring of 48 wall facets x 2, an annulus of 48 x 2 with the orifice hole
    assert run_input.files["hopper_wall.stl"].count("facet normal") == 96
    floor = run_input.files["hopper_floor.stl"]
    xyz = np.array([[float(v) for v in line.split()[1:]] for line in floor.splitlines() if "vertex" in line])
    rho = np.hypot(xyz[:, 0], xyz[:, 1])
    assert np.allclose(xyz[:, 2], z_f) and rho.min() * math.cos(math.pi / 48) == pytest.approx(0.0225)


@pytest.mark.parametrize(
    "replace, extra, words",
    [
        ({"orifice_diameter": "orifice_diameter = 0.08"}, "", ["experiment.orifice_diameter", "narrower"]),
        ({"diameter": "diameter = -0.07"}, "", ["experiment.diameter", "out of range"]),
        ({"diameter": None}, "", ["experiment.diameter", "missing required field"]),
        ({"height": 'height = "tall"'}, "", ["experiment.height", "wrong type"]),
        ({}, "cone_half_angle = 30.0", ["experiment.cone_half_angle", "not yet"]),
        ({}, "funnel = 1", ["experiment.funnel", "unknown field", "orifice_diameter"]),
        ({"max_discharge_time": "max_discharge_time = 0.0"}, "", ["experiment.max_discharge_time"]),
        ({}, "wall_segments = 2", ["experiment.wall_segments", "3..720"]),
    ],
)
def test_bad_experiment_fields_are_one_line(tmp_path, replace, extra, words):
    res = cli("check", case_with(tmp_path, replace, extra))
    assert res.exit_code == 2, (res.output, res.stderr)
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("rkbcal: error: ") and "Traceback" not in res.output
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_an_orifice_no_wider_than_a_bean_is_refused(tmp_path):
    case = load_case(case_with(tmp_path, {"orifice_diameter": "orifice_diameter = 0.012"}))
    with pytest.raises(Exception, match="experiment.orifice_diameter: value 0.012 m is not wider than one bean"):
        hopper.Hopper().write_input(case, case.defaults(), 0)


def run_synthetic(tmp_path, outcome):
    case = load_case(CASE)
    backend = testing.SyntheticBackend()
    backend.respond = lambda point, seed, params: outcome  # type: ignore[method-assign]
    [r] = Runner(tmp_path, backend=backend, jobs=1, retries=0).run([Task(case, case.defaults(), 0)], stage="test")
    rec = json.loads((jobs.job_dir(tmp_path, r["job_id"]) / jobs.RESULT_NAME).read_text())
    return rec


def test_a_synthetic_run_reads_the_prescribed_flow(tmp_path):
    rec = run_synthetic(tmp_path, testing.Outcome("ok", 0.25))
    assert rec["experiment"] == "hopper" and rec["status"] == "ok", rec.get("message")
    flow = rec["responses"]["mass_flow_rate"]
    assert flow["unit"] == "kg/s" and flow["estimator_version"] == discharge.ESTIMATOR_VERSION
    assert flow["value"] == pytest.approx(0.25, rel=0.02)
    # 200 beans of 0.512 g at 0.25 kg/s: 95 % out at 0.39 s
    total = 200 * hopper.bean_mass(load_case(CASE))
    assert rec["responses"]["discharge_time"]["value"] == pytest.approx(0.95 * total / 0.25, rel=0.03)
    assert rec["beans_inserted"] == 200 and rec["settled"] is True and rec["gate_time"] == 1.0


@pytest.mark.parametrize("status", ["not_settled", "short_insertion", "bad_dump", "failed"])
def test_a_synthetic_run_of_each_status(tmp_path, status):
    rec = run_synthetic(tmp_path, testing.Outcome(status, 0.25))
    assert rec["status"] == status, rec.get("message")


def test_blocked_is_a_status_not_a_crash(tmp_path):
    """testing.OUTCOMES has no "blocked" (rkbcal.testing is the raising cylinder's list), so the stand-in is
    written directly and the job analysed as jobs.analyse does."""
    from rkbcal.run import engine

    case = load_case(CASE)
    spec = jobs.job_spec(case, case.defaults(), 0)
    (tmp_path / jobs.PARAMS_NAME).write_text(json.dumps(spec.params))
    hopper.Hopper().stand_in(tmp_path, testing.Outcome("blocked", 0.25), spec.params, version="X", pile_beans=None)
    er = engine.EngineRun(
        returncode=0, timed_out=False, wall_time=1.0, peak_memory_mb=1.0, peak_memory_total_mb=1.0, argv=("x",)
    )
    rec = jobs.analyse(tmp_path, case, er)
    assert rec["status"] == "blocked" and rec["responses"]["mass_flow_rate"]["value"] is None, rec


def beverloo(case) -> float:
    """W = C rho_b sqrt(g) (D0 - k d)^2.5, C 0.58, k 1.5, d the bean's volume-equivalent sphere diameter and
    rho_b 700 kg/m^3 (the smoke fill's bulk density, docs/experiments.md: 693 kg/m^3)."""
    d = (6.0 * case.bean.volume_estimate / math.pi) ** (1.0 / 3.0)
    d0 = case.experiment_options["orifice_diameter"]
    return 0.58 * 700.0 * math.sqrt(9.81) * (d0 - 1.5 * d) ** 2.5


@pytest.mark.liggghts
def test_the_smoke_case_discharges_on_the_real_engine(tmp_path):
    """One real run: the discharged mass rises, and the flow rate is within a factor of 3 of Beverloo's law
    (an order-of-magnitude check: elongated beans, a shallow fill and a flat bottom with a heel; the smoke
    run at seed 0 read 0.138 kg/s against Beverloo's 0.219 kg/s)."""
    res = cli("run", CASE, "--workdir", tmp_path, "--seed", "0", "--quiet", "--mpi", "1")
    assert res.exit_code == 0, (res.output, res.stderr)
    [d] = (tmp_path / "jobs").iterdir()
    rec = json.loads((d / jobs.RESULT_NAME).read_text())
    assert rec["status"] == "ok", rec["message"]
    assert rec["beans_inserted"] == 200 and rec["settled"] is True and rec["arch_spheres"] == 0
    assert rec["catch_gap"] > 0.02  # the heap on the catching floor stayed well below the orifice
    t, spheres = hopper.read_discharge(d / hopper.DISCHARGE_FILE)
    assert t[0] >= 0 and np.all(np.diff(t) > 0) and np.all(np.diff(spheres) >= 0)
    assert spheres[0] < 0.05 * 1400 and spheres[-1] > 0.5 * 1400  # it rose from ~0 to most of the fill
    case = load_case(CASE)
    # the slope over 20-80 % of what left, read here without the estimator
    m = spheres * hopper.bean_mass(case) / 7
    lo, hi = np.searchsorted(m, 0.2 * m[-1]), np.searchsorted(m, 0.8 * m[-1])
    slope = float(np.polyfit(t[lo : hi + 1], m[lo : hi + 1], 1)[0])
    w = beverloo(case)
    assert w / 3 < slope < 3 * w, (slope, w)
    flow = rec["responses"]["mass_flow_rate"]["value"]
    assert flow is not None and w / 3 < flow < 3 * w, (flow, w)


def test_noise_of_a_hopper_case_heads_with_its_first_response(tmp_path):
    """`rkbcal noise` on a hopper case: the per-run sd of the mass flow rate (the experiment's first response)
    at noise.json's top level, in kg/s, no run called failed; the prescribed rates' sd recovered (the stand-in's
    flow is linear, so the estimator reads each rate to 2 %)."""
    from click.testing import CliRunner

    from rkbcal.cli import main

    rates = [0.20, 0.22, 0.25, 0.21, 0.24, 0.23]

    class Flows(testing.SyntheticBackend):
        def respond(self, point, seed, params):
            return testing.Outcome("ok", rates[seed])

    w = tmp_path / "w"
    res = CliRunner().invoke(
        main, ["noise", str(CASE), "--repeats", "6", "--workdir", str(w), "--jobs", "1"], obj={"backend": Flows()}
    )
    assert res.exit_code == 0, res.output
    rep = json.loads((w / "noise" / "noise.json").read_text())
    assert rep["n"] == 6 and rep["n_failed"] == 0 and rep["sd"] == pytest.approx(float(np.std(rates, ddof=1)), rel=0.1)
    assert "mass_flow_rate: 0.1999" in res.output and "per-run sd 0.0187 kg/s" in res.output
    assert "note: seed" not in res.output


def test_the_real_size_case_is_valid_and_is_its_records_hopper():
    """cases/hopper-rkb.toml: valid, an orifice several equivalent-sphere diameters wide, and the hopper of its
    committed records (docs/data/hopper/rkb-600: the same fields but the case's name)."""
    case = load_case(ROOT / "cases" / "hopper-rkb.toml")
    opts = case.experiment_options
    d_eq = (6.0 * case.bean.volume_estimate / math.pi) ** (1.0 / 3.0)
    assert opts["orifice_diameter"] / d_eq > 4.5 and case.process.bean_count == 600
    sized = load_case(ROOT / "docs" / "data" / "hopper" / "rkb-600" / "case.toml")
    assert dict(sized.experiment_options) == dict(opts) and sized.factors == case.factors
    assert sized.process.bean_count == case.process.bean_count and sized.rolling_scale == case.rolling_scale
    res = cli("check", ROOT / "cases" / "hopper-rkb.toml")
    assert res.exit_code == 0, res.stderr
