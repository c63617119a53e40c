"""Bad input of the responses, found by ``bench/fuzz_inputs.py`` (groups measure, response, labbulk; the
2026-12-22 fuzz entry of docs/benchmarks.md): each is one line ``rkbcal: error: ...`` on stderr naming the
file and the field, exit code 2, no traceback, no Python warning, nothing left behind.

1. ``rkbcal measure`` on a fill dump: the bulk density's refusals name the dump.
2. ``measure`` in a job directory: params.json's tube_diameter and bean_density, bean.clump's spheres, each
   checked where it is read, naming the file and the field.
3. An empty, blank, NaN, inf or 1e300 bean.clump: one line (no IndexError, no numpy warnings); the clump's
   own functions refuse such spheres too.
4. ``screen`` / ``ccd --response NAME --results TABLE``: the table is checked for NAME before anything is
   written; an unknown NAME is refused before anything is written.
5. Every response column of a --results table in the open interval its experiment declares
   (``Response.allowed``): a bulk density of 1e308 is refused.
6. ``rkbcal lab``: a bulk_density.csv volume that makes an infinite (or absurd) reading.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from rkbcal import experiments
from rkbcal.case import load_case
from rkbcal.cli import main
from rkbcal.clump import clump_grid, clump_union
from rkbcal.errors import InputError
from rkbcal.run.geometry import clump_text
from rkbcal.run.workdir import read_results

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "cases" / "smoke.toml"
RKB = ROOT / "cases" / "rkb.toml"
FILL = ROOT / "tests" / "data" / "fill" / "smoke-seed0-fill.dump"
TABLE3 = ROOT / "tests" / "data" / "stages" / "table3_corrected_pa.csv"
TABLE6 = ROOT / "tests" / "data" / "paper" / "table6.csv"


def cli(*args):
    with warnings.catch_warnings():
        warnings.simplefilter("default")  # a warning printed on stderr is a second line
        return CliRunner().invoke(main, [str(a) for a in args])


def one_line(res, *words) -> str:
    """Exit code 2, no traceback, exactly one stderr line `rkbcal: error: ...` naming the words."""
    assert res.exit_code == 2, (res.exit_code, res.output, res.stderr)
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    assert "Traceback" not in res.output + res.stderr
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("rkbcal: error: "), res.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


# --------------------------------------------------------------------------- 1 a fill dump names itself
def _dump(atoms_text: str, n: int) -> str:
    return (
        f"ITEM: TIMESTEP\n50000\nITEM: NUMBER OF ATOMS\n{n}\nITEM: BOX BOUNDS ff ff ff\n-0.2 0.2\n-0.2 0.2\n"
        f"-0.001 0.3\nITEM: ATOMS id type mol x y z vx vy vz radius\n{atoms_text}"
    )


def _shifted_fill(dx: float) -> str:
    head, _, body = FILL.read_text().partition("ITEM: ATOMS id type mol x y z vx vy vz radius")
    rows = []
    for line in body.strip().splitlines():
        t = line.split()
        t[3] = repr(float(t[3]) + dx)
        rows.append(" ".join(t))
    return head + "ITEM: ATOMS id type mol x y z vx vy vz radius\n" + "\n".join(rows) + "\n"


@pytest.mark.parametrize(
    "label,text,extra,words",
    [
        ("zero-atoms", _dump("", 0), (), ("no sphere centre inside the tube", "among 0 spheres")),
        ("zero-radius", _dump("1 1 1 0 0 0.01 0 0 0 0\n", 1), (), ("radius <= 0",)),
        ("outside-tube", _shifted_fill(0.5), (), ("no sphere centre inside the tube",)),
        ("floor-above", FILL.read_text(), ("--floor", "1"), ("below the floor",)),
    ],
    ids=["zero-atoms", "zero-radius", "outside-tube", "floor-above"],
)
def test_measure_fill_errors_name_the_dump(tmp_path, label, text, extra, words):
    dump = tmp_path / "fill.dump"
    dump.write_text(text)
    one_line(cli("measure", dump, SMOKE, *extra), f"{dump}: atoms: ", *words)


# --------------------------------------------------------------------------- 2, 3 a job directory
GOOD_PARAMS = {"tube_diameter": 0.05, "bean_density": 1271.0, "bean_count": 100}


@pytest.fixture
def job(tmp_path):
    """W/jobs/j with post/fill.dump, params.json and bean.clump of the smoke case (as a run writes them)."""
    j = tmp_path / "W" / "jobs" / "j"
    (j / "post").mkdir(parents=True)
    (j / "post" / "fill.dump").write_text(FILL.read_text())
    (j / "params.json").write_text(json.dumps(GOOD_PARAMS))
    (j / "bean.clump").write_text(clump_text(load_case(SMOKE)))
    return j


def test_a_good_job_directory_measures(job):
    res = cli("measure", job / "post" / "fill.dump")
    assert res.exit_code == 0, res.output
    assert "bulk_density: 693.34 kg/m^3" in res.output


def _params(**kv) -> str:
    return json.dumps({**GOOD_PARAMS, **kv})


BAD_JOB_FILES = [  # (label, file, content, words)
    ("tube-negative", "params.json", _params(tube_diameter=-0.05), ("tube_diameter", "-0.05", "(0, 10] m")),
    ("tube-zero", "params.json", _params(tube_diameter=0), ("tube_diameter", "value 0 m")),
    ("tube-nan", "params.json", '{"tube_diameter": NaN, "bean_density": 1271.0}', ("tube_diameter", "nan")),
    ("tube-huge", "params.json", _params(tube_diameter=1e308), ("tube_diameter", "1e+308", "(0, 10] m")),
    ("tube-tiny", "params.json", _params(tube_diameter=1e-9), ("tube_diameter", "smaller than the bean")),
    ("tube-text", "params.json", _params(tube_diameter="abc"), ("tube_diameter", '"abc" is not a number')),
    ("tube-bool", "params.json", _params(tube_diameter=True), ("tube_diameter", "true is not a number")),
    ("density-zero", "params.json", _params(bean_density=0), ("bean_density", "value 0 kg/m3", "[1, 100000]")),
    ("density-negative", "params.json", _params(bean_density=-1271), ("bean_density", "-1271")),
    ("params-not-json", "params.json", "{tube_diameter: 0.05", ("not JSON",)),
    ("params-a-list", "params.json", "[0.05, 1271]", ("a JSON array, not an object",)),
    ("clump-zero-radius", "bean.clump", "0 0 0 0\n", ("r: line 1: value 0 m", "[1e-05, 1] m")),
    ("clump-negative-radius", "bean.clump", "0 0 0 -0.002825\n", ("r: line 1: value -0.002825 m",)),
    ("clump-empty", "bean.clump", "", ("spheres: 0 spheres", "allowed: 1..200")),
    ("clump-blank-lines", "bean.clump", "\n\n\n", ("spheres: 0 spheres",)),
    ("clump-nan", "bean.clump", "nan 0 0 0.002825\n", ("x: line 1: value nan m",)),
    ("clump-inf", "bean.clump", "0 0 0 inf\n", ("r: line 1: value inf m",)),
    ("clump-huge", "bean.clump", "0 0 0 1e300\n", ("r: line 1: value 1e+300 m",)),
    ("clump-three-values", "bean.clump", "0 0 0\n", ("spheres: line 1: 3 values",)),
    ("clump-ragged", "bean.clump", "0 0 0 0.002\n0 0 0\n", ("spheres: line 2: 3 values",)),
    ("clump-garbage", "bean.clump", "hello world now ok\n", ("x: line 1: value 'hello' is not a number",)),
]


@pytest.mark.parametrize("label,name,content,words", BAD_JOB_FILES, ids=[b[0] for b in BAD_JOB_FILES])
@pytest.mark.parametrize("dump", ["fill.dump", "final.dump"])
def test_job_directory_values_are_checked_where_read(job, label, name, content, words, dump):
    """Each refusal names the file (params.json or bean.clump) and its field; the same whether the fill or
    the job's final dump is measured (the final dump's job gives its fill's bulk density too)."""
    if dump == "final.dump":
        (job / "post" / "final.dump").write_text(FILL.read_text())
    (job / name).write_text(content)
    one_line(cli("measure", job / "post" / dump), f"{job / name}: ", *words)


def test_job_directory_from_before_params_held_the_tube(job):
    """A params.json without the tube (a job from before) is no error: not measured, as before."""
    (job / "post" / "final.dump").write_text(FILL.read_text())
    (job / "params.json").write_text(json.dumps({"bean_count": 100}))
    res = cli("measure", job / "post" / "final.dump")
    assert res.exit_code == 0 and "bulk_density: not measured" in res.output, res.output


def test_a_final_dump_without_its_fill_reads_no_job_file(job):
    """The job's params.json and bean.clump are read only for its fill: without one, damage to them does not
    stop the angle."""
    (job / "post" / "final.dump").write_text(FILL.read_text())
    (job / "post" / "fill.dump").unlink()
    (job / "bean.clump").write_text("")
    res = cli("measure", job / "post" / "final.dump")
    assert res.exit_code == 0 and "bulk_density: not measured" in res.output, res.output


@pytest.mark.parametrize(
    "spheres",
    [(), ((0.0, 0.0, 0.0),), ((math.nan, 0.0, 0.0, 0.002825),), ((0.0, 0.0, 0.0, math.inf),), ((0, 0, 0, 1e300),)],
    ids=["empty", "three-values", "nan", "inf", "huge"],
)
def test_clump_functions_refuse_bad_spheres_without_warnings(spheres):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(InputError, match="spheres"):
            clump_union(spheres)
        with pytest.raises(InputError, match="spheres"):
            clump_grid(spheres)


def test_clump_union_of_spheres_the_grid_misses():
    """Two specks a metre apart: no grid point inside, an InputError rather than a NaN and a warning."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(InputError, match="no point of the"):
            clump_union(((0.0, 0.0, 0.0, 1e-5), (1.0, 0.0, 0.0, 1e-5)))


# --------------------------------------------------------------------------- 4 --response before W
def _bulk_table(tmp_path, name="bulk.csv", *, drop_angle=False, rename_angle=False, cell=None):
    """TABLE3 with a bulk_density column (linear in C, with a little scatter), or the angle's renamed."""
    t = pd.read_csv(TABLE3)
    if rename_angle:
        t = t.rename(columns={"repose_angle": "bulk_density"})
        t["bulk_density"] = 20.0 * t["bulk_density"]
    else:
        t["bulk_density"] = 800.0 - 300.0 * t["C"] + (7 * t["point"]) % 5
    if drop_angle:
        t = t.drop(columns="repose_angle")
    if cell is not None:
        t["bulk_density"] = t["bulk_density"].astype(object)
        t.loc[3, "bulk_density"] = cell
    p = tmp_path / name
    t.to_csv(p, index=False)
    return p


@pytest.mark.parametrize("how", ["rename_angle", "drop_angle"])
def test_screen_a_table_of_the_chosen_response_only(tmp_path, how):
    """A table with bulk_density and no repose_angle column is the chosen response's table."""
    table = _bulk_table(tmp_path, **{how: True})
    w = tmp_path / "W"
    res = cli("screen", RKB, "--workdir", w, "--results", table, "--response", "bulk_density", "--quiet")
    assert res.exit_code == 0, (res.output, res.stderr)
    assert (w / "screen-bulk_density" / "effects.csv").is_file()


@pytest.mark.parametrize("stage,table", [("screen", TABLE3), ("ccd", TABLE6)])
def test_a_table_without_the_response_writes_nothing(tmp_path, stage, table):
    w = tmp_path / "W"
    res = cli(stage, RKB, "--workdir", w, "--results", table, "--response", "bulk_density", "--quiet")
    one_line(res, f"{table}: bulk_density: missing column")
    assert not w.exists()


@pytest.mark.parametrize("cell", ["", "abc", "inf", "1e308", "-716"])
def test_a_bad_cell_of_the_response_writes_nothing(tmp_path, cell):
    table = _bulk_table(tmp_path, cell=cell)
    w = tmp_path / "W"
    res = cli("screen", RKB, "--workdir", w, "--results", table, "--response", "bulk_density", "--quiet")
    one_line(res, f"{table}: bulk_density: row 5: ")
    assert not w.exists()


@pytest.mark.parametrize("results", [True, False])
def test_an_unknown_response_writes_nothing(tmp_path, results):
    w = tmp_path / "W"
    extra = ("--results", TABLE3) if results else ()
    res = cli("screen", RKB, "--workdir", w, *extra, "--response", "fuzz", "--quiet")
    one_line(res, "--response: value 'fuzz' is not a response", "allowed: repose_angle, bulk_density")
    assert not w.exists()


def test_an_unknown_response_with_the_cases_workdir_writes_nothing_more(tmp_path):
    """With W's own case.toml (no CASE), W stays as it was: no lock, no stage folder."""
    w = tmp_path / "W"
    w.mkdir()
    (w / "case.toml").write_text(RKB.read_text())
    res = cli("screen", "--workdir", w, "--response", "fuzz", "--quiet")
    one_line(res, "--response: value 'fuzz'")
    assert sorted(p.name for p in w.iterdir()) == ["case.toml"]


# --------------------------------------------------------------------------- 5 each response's interval
def test_responses_declare_their_intervals():
    assert experiments.Response("x", "-", "x", "v").allowed == (-math.inf, math.inf)
    rcm = experiments.get("rcm")
    assert rcm.response("repose_angle").allowed == (0.0, 90.0)
    assert rcm.response("bulk_density").allowed == (0.0, 20000.0)


def test_a_huge_bulk_density_is_refused_without_warnings(tmp_path):
    table = _bulk_table(tmp_path, cell="1e308")
    case = load_case(RKB)
    with pytest.raises(InputError) as exc:
        read_results(table, case, response="bulk_density")
    assert str(exc.value) == f"{table}: bulk_density: row 5: value 1e+308 out of range; allowed: (0, 20000) kg/m^3"
    w = tmp_path / "W"
    one_line(
        cli("screen", RKB, "--workdir", w, "--results", table, "--response", "bulk_density", "--quiet"),
        "allowed: (0, 20000) kg/m^3",
    )
    assert not w.exists()


def test_the_angles_message_is_unchanged(tmp_path):
    t = pd.read_csv(TABLE3)
    t.loc[1, "repose_angle"] = 95.0
    p = tmp_path / "a.csv"
    t.to_csv(p, index=False)
    with pytest.raises(InputError) as exc:
        read_results(p, load_case(RKB))
    assert str(exc.value) == f"{p}: repose_angle: row 3: value 95 out of range; allowed: (0, 90) deg"


def test_a_response_column_not_analysed_is_checked_where_it_holds_a_number(tmp_path):
    """The angle analysed, the bulk_density column beside it: an empty cell is taken (a run without a fill
    reading), an out-of-range number is refused."""
    case = load_case(RKB)
    assert len(read_results(_bulk_table(tmp_path, "empty.csv", cell=""), case)) == len(pd.read_csv(TABLE3))
    with pytest.raises(InputError, match=r"bulk_density: row 5: value 1e\+308 out of range"):
        read_results(_bulk_table(tmp_path, "huge.csv", cell="1e308"), case)


# --------------------------------------------------------------------------- 6 rkbcal lab
@pytest.mark.parametrize(
    "rows,words",
    [
        ("784.2,1000\n784.0,1e-320\n788.9,1000\n", ("line 3 (data row 2)", "is a bulk density of inf kg/m^3")),
        ("784.2,1000\n784.2,0.01\n", ("line 3 (data row 2)", "7.842e+07 kg/m^3", "(0, 20000) kg/m^3")),
    ],
    ids=["subnormal-volume", "absurd-reading"],
)
def test_lab_bulk_density_reading_in_range(tmp_path, rows, words):
    lab = tmp_path / "lab"
    lab.mkdir()
    (lab / "bulk_density.csv").write_text("mass_g,volume_ml\n" + rows)
    out = tmp_path / "out"
    one_line(cli("lab", lab, "--out", out), f"{lab / 'bulk_density.csv'}: volume_ml: ", *words)
    assert not out.exists()
