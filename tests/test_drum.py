"""The rotating drum (rkbcal.experiments.drum): its case fields, its deck and mesh, its stand-in through the
synthetic backend, and one real LIGGGHTS run of cases/drum-smoke.toml."""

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

from rkbcal import dynamic_angle, experiments, testing
from rkbcal.case import load_case
from rkbcal.cli import main
from rkbcal.experiments import drum
from rkbcal.run import deck, engine, jobs
from rkbcal.run.runner import Runner, Task

ROOT = Path(__file__).resolve().parent.parent
CASE = ROOT / "cases" / "drum-smoke.toml"


def cli(*args, backend=None):
    with warnings.catch_warnings():
        warnings.simplefilter("default")
        return CliRunner().invoke(
            main, [str(a) for a in args], obj={"backend": backend} if backend is not None else None
        )


def case_with(tmp_path, replace: dict[str, str | None], extra: str = "") -> Path:
    """cases/drum-smoke.toml with lines replaced (None: dropped) and ``extra`` added to [experiment]."""
    text = CASE.read_text()
    for key, line in replace.items():
        text, n = re.subn(rf"^{key} = .*$", line or "", text, count=1, flags=re.M)
        assert n == 1, key
    if extra:
        text = text.replace('kind = "drum"\n', f'kind = "drum"\n{extra}\n', 1)
    path = tmp_path / "case.toml"
    path.write_text(text)
    return path


def test_registered_and_the_smoke_case_parses():
    assert "drum" in experiments.kinds()
    case = load_case(CASE)
    assert case.experiment == "drum" and isinstance(experiments.of(case), drum.Drum)
    opts = case.experiment_options
    assert opts["diameter"] == 0.080 and opts["length"] == 0.032 and opts["wall_segments"] == 72
    exp = experiments.of(case)
    assert [r.name for r in exp.responses] == ["dynamic_angle"] and exp.first_response.allowed == (0.0, 90.0)
    assert {"not_settled", "short_insertion", "no_surface", "not_steady", "bad_dump"} <= set(exp.statuses)


def test_froude_number_and_fill_count_are_the_formulas():
    # omega = 2 pi 20 / 60 rad/s; omega^2 R / g with R 0.04 m
    assert drum.froude_number(0.080, 20.0) == pytest.approx((2 * math.pi / 3) ** 2 * 0.04 / 9.81, rel=1e-12)
    case = load_case(CASE)
    # 35 % of pi 0.04^2 0.032 m^3 at packing 0.55, over one bean's 402.9 mm^3: 77.0 beans
    want = 0.35 * math.pi * 0.04**2 * 0.032 * 0.55 / case.bean.volume_estimate
    assert drum.fill_bean_count(case) == round(want) == 77 == case.process.bean_count


def test_deck_renders_strictly_and_turns_the_drum_after_settling():
    case = load_case(CASE)
    run_input = drum.Drum().write_input(case, case.defaults(), 0)
    text = run_input.files[drum.DECK_NAME]
    assert set(run_input.files) == {"in.drum", "drum.stl", "bean.clump"}
    assert "{{" not in text and "{%" not in text
    lines = text.splitlines()

    def at(prefix: str) -> int:
        found = [i for i, line in enumerate(lines) if re.match(prefix, line)]
        assert len(found) == 1, (prefix, found)
        return found[0]

    # the drum turns about +y through the origin, with the period of 20 rpm (3 s), only once settled
    spin = at(r"fix +spin all move/mesh mesh drum rotate origin 0.0 0.0 0.0 axis 0.0 1.0 0.0 period ")
    assert float(lines[spin].split()[-1]) == pytest.approx(3.0)
    assert at(r"label +fill_done") < at(r"label +settle_done") < spin < at(r"dump +frames ")
    # half a revolution of spin-up and half measured, in steps of the case's time step
    dt = case.timestep(case.point(case.defaults()))
    runs = [int(line.split()[1]) for line in lines[spin:] if re.match(r"run +\d+$", line)]
    assert runs == [round(1.5 / dt), round(1.5 / dt)]
    # the frames: the mid-section slab only, every 0.05 s
    frames = lines[at(r"dump +frames ")].split()
    assert frames[4] == str(round(0.05 / dt)) and frames[5] == drum.FRAMES_FILE
    assert "dump_modify     frames region midslab" in text
    slab = lines[at(r"region +midslab block")].split()
    assert float(slab[5]) == pytest.approx(-0.008) and float(slab[6]) == pytest.approx(0.008)
    assert lines[-2].startswith('print           "RKBCAL drum_done')  # the end marker, then the final dump
    for needed in ("atom_modify     map array", "newton          off", "communicate     single vel yes"):
        assert needed in text
    assert "orientation random region fillzone" in text
    primes = [int(w) for w in re.findall(r"(?:multisphere|discrete|region seed) (\d+)", text)]
    assert len(primes) == 3 and all(p > 10000 for p in primes)
    template = (deck.TEMPLATE_DIR / drum.TEMPLATE).read_text()
    with pytest.raises(jinja2.UndefinedError):
        deck.render_template_text(template, {"case_name": "x"})


def test_the_drum_mesh_is_a_closed_cylinder_along_y():
    case = load_case(CASE)
    stl = drum.Drum().write_input(case, case.defaults(), 0).files["drum.stl"]
    assert stl.count("facet normal") == 72 * 2 + 2 * 72  # one ring of long facets, two fans for the end walls
    xyz = np.array([[float(v) for v in line.split()[1:]] for line in stl.splitlines() if "vertex" in line])
    tri = xyz.reshape(-1, 3, 3)
    shell = tri[np.ptp(tri[:, :, 1], axis=1) > 0.01]  # facets spanning the length
    caps = tri[np.ptp(tri[:, :, 1], axis=1) < 1e-12]
    assert len(shell) == 144 and len(caps) == 144
    assert np.allclose(np.abs(caps[:, :, 1]), 0.016) and np.allclose(np.abs(shell[:, :, 1]), 0.016)
    # every shell facet's plane is at the inner radius 40 mm from the axis (vertices on the circumscribed circle)
    mid = shell.mean(axis=1)
    n = np.cross(shell[:, 1] - shell[:, 0], shell[:, 2] - shell[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    assert np.allclose(np.abs(np.einsum("ij,ij->i", mid, n)), 0.040, rtol=1e-9)
    assert np.allclose(n[:, 1], 0.0, atol=1e-12)  # the shell's normals are perpendicular to the axis
    # the end walls cover the shell's ends: they reach past its vertices
    assert np.hypot(caps[:, :, 0], caps[:, :, 2]).max() > np.hypot(shell[:, :, 0], shell[:, :, 2]).max()


@pytest.mark.parametrize(
    "replace, extra, words",
    [
        ({"diameter": None}, "", ["experiment.diameter", "missing required field"]),
        ({"fill_fraction": "fill_fraction = 0.7"}, "", ["experiment.fill_fraction", "(0, 0.6]"]),
        ({"rotation_speed_rpm": "rotation_speed_rpm = -5"}, "", ["experiment.rotation_speed_rpm", "out of range"]),
        ({"length": 'length = "long"'}, "", ["experiment.length", "wrong type"]),
        ({}, "baffles = 4", ["experiment.baffles", "unknown field", "rotation_speed_rpm"]),
        ({}, "wall_segments = 8", ["experiment.wall_segments", "12..720"]),
        ({"sample_interval": "sample_interval = 2.0"}, "", ["experiment.sample_interval", "at most 1.5 s"]),
        ({"bean_count": "bean_count = 200"}, "", ["process.bean_count", "allowed: 77", "fill_fraction"]),
        ({"length": "length = 0.012"}, "", ["experiment.length", "holds no bean"]),
    ],
)
def test_bad_drum_fields_are_one_line(tmp_path, replace, extra, words):
    res = cli("check", case_with(tmp_path, replace, extra))
    assert res.exit_code == 2, (res.output, res.stderr)
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("rkbcal: error: ") and "Traceback" not in res.output
    assert "is valid" not in res.stdout  # refused before anything is printed as valid
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_check_prints_the_drum_not_the_tube():
    res = cli("check", CASE)
    assert res.exit_code == 0, res.stderr
    assert "drum: 80 x 32 mm (inner diameter x length); fill: 77 beans, 0.35 of its volume" in res.output
    assert "Froude number 0.018" in res.output and "about 30 frames" in res.output
    assert "tube:" not in res.output and "lift:" not in res.output and "lab set-up" not in res.stderr


def run_synthetic(tmp_path, outcome):
    case = load_case(CASE)
    backend = testing.SyntheticBackend()
    backend.respond = lambda point, seed, params: outcome  # type: ignore[method-assign]
    [r] = Runner(tmp_path, backend=backend, jobs=1, retries=0).run([Task(case, case.defaults(), 0)], stage="test")
    return json.loads((jobs.job_dir(tmp_path, r["job_id"]) / jobs.RESULT_NAME).read_text())


def test_a_synthetic_run_reads_the_prescribed_angle(tmp_path):
    rec = run_synthetic(tmp_path, testing.Outcome("ok", 33.0))
    assert rec["experiment"] == "drum" and rec["status"] == "ok", rec.get("message")
    angle = rec["responses"]["dynamic_angle"]
    assert angle["unit"] == "deg" and angle["estimator_version"] == dynamic_angle.ESTIMATOR_VERSION
    # 12 beds of a 33 deg surface in the smoke drum: the estimator's smoke-size error is a degree or two
    assert angle["value"] == pytest.approx(33.0, abs=2.0) and angle["se"] > 0
    assert rec["frames"] == {"dumped": 12, "fitted": 12, "failed": 0}
    assert rec["beans_inserted"] == 77 and rec["settled"] is True and rec["lost_spheres"] == 0


@pytest.mark.parametrize("status", ["not_settled", "short_insertion", "bad_dump", "failed"])
def test_a_synthetic_run_of_each_status(tmp_path, status):
    rec = run_synthetic(tmp_path, testing.Outcome(status, 33.0))
    assert rec["status"] == status, rec.get("message")


def test_too_few_frames_is_no_surface(tmp_path):
    """testing.OUTCOMES is the raising cylinder's list, so the stand-in is written directly."""
    case = load_case(CASE)
    spec = jobs.job_spec(case, case.defaults(), 0)
    (tmp_path / jobs.PARAMS_NAME).write_text(json.dumps(spec.params))
    drum.Drum().stand_in(tmp_path, testing.Outcome("no_surface", 33.0), spec.params, version="X", pile_beans=None)
    er = engine.EngineRun(
        returncode=0, timed_out=False, wall_time=1.0, peak_memory_mb=1.0, peak_memory_total_mb=1.0, argv=("x",)
    )
    rec = jobs.analyse(tmp_path, case, er)
    assert rec["status"] == "no_surface" and rec["responses"]["dynamic_angle"]["value"] is None, rec


@pytest.mark.liggghts
def test_the_smoke_case_turns_on_the_real_engine(tmp_path):
    """One real run: every bean in, settled, none lost; 30 frames of the mid-section slab, each a bed in the
    lower part of the drum whose surface rises toward -x (the drum turns about +y); the dynamic angle is a
    plausible one for these beans (15-60 deg: the smoke run at seed 0 read its frames at 26-47 deg)."""
    res = cli("run", CASE, "--workdir", tmp_path, "--seed", "0", "--quiet", "--mpi", "1")
    assert res.exit_code == 0, (res.output, res.stderr)
    [d] = (tmp_path / "jobs").iterdir()
    rec = json.loads((d / jobs.RESULT_NAME).read_text())
    assert rec["status"] == "ok", rec["message"]
    assert rec["beans_inserted"] == 77 and rec["settled"] is True and rec["lost_spheres"] == 0
    frames = drum.read_frames(d / drum.FRAMES_FILE, timestep=json.loads((d / jobs.PARAMS_NAME).read_text())["timestep"])
    assert len(frames) == 30
    t = np.array([f[0] for f in frames])
    assert np.allclose(np.diff(t), 0.05, rtol=1e-3)  # a whole number of time steps
    for _, a in frames:
        x, y, z, r = a.T
        assert np.all(np.abs(y) <= 0.008 + 1e-9)  # the dump's region: sphere centres in the slab
        assert np.all(np.hypot(x, z) + r <= 0.040 * 1.01)  # inside the drum
        assert 0.25 * 77 * 7 < len(a) < 0.75 * 77 * 7  # about half the spheres are in the middle half
        # the bed rises toward -x: the left half's top is higher than the right half's
        assert (z + r)[x < 0].max() > (z + r)[x > 0].max()
    value = rec["responses"]["dynamic_angle"]["value"]
    assert value is not None and 15.0 < value < 60.0, rec["responses"]


def test_the_real_size_case_is_valid_and_rolls():
    """cases/drum-rkb.toml: its fill matches its fill fraction, it rolls (Froude below 0.02), and it is the
    drum of its committed records (docs/data/drum/rkb-150: the same fields but the case's name)."""
    case = load_case(ROOT / "cases" / "drum-rkb.toml")
    assert drum.fill_bean_count(case) == case.process.bean_count == 405
    opts = case.experiment_options
    assert drum.froude_number(opts["diameter"], opts["rotation_speed_rpm"]) < 0.02
    sized = load_case(ROOT / "docs" / "data" / "drum" / "rkb-150" / "case.toml")
    assert dict(sized.experiment_options) == dict(opts) and sized.factors == case.factors
    res = cli("check", ROOT / "cases" / "drum-rkb.toml")
    assert res.exit_code == 0, res.stderr
