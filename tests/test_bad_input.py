"""Bad input, class by class: each is one line ``rkbcal: error: ...`` on stderr, exit code 2,
no traceback, no half-written file, and nothing simulated.

1. Paths: a work directory that is a file, lies under a file or in an unwritable place; W's
   case.toml, jobs/ and lock file of the wrong kind; ``report --out`` / ``lab --out`` into a
   bad place (``lock.check_workdir`` / ``lock.prepare_workdir``, ``util.ensure_dir``).
2. ``--results`` CSVs (``workdir.read_results``): seed/point cells, non-finite and absurd
   factor values, unknown columns, the case's physical ranges (B in MPa), a constant response.
3. Unbounded numbers (``rkbcal.limits``): seeds, ``angle --views``, ``optimize --population``
   / ``--iterations`` / ``--optimizer-seeds``, ``--repeats``: bounded where the option is declared and
   in the library function.
4. Late checks: ``full-run --factors`` before any simulation; ``run.timeout`` >= 1 s as
   ``--timeout``.
5. Messages: click's usage errors on one line; hints that fit the command; plain numbers;
   a bad case creates no W; ``angle --floor nan``.
6. Found by ``bench/fuzz_inputs.py`` (one test per class): case fields each in range that together
   describe no run (``case._check_timing``); ``--set`` values blamed on the case file; unused
   numeric ``--results`` columns and a stage's own runs.csv fed back; a column twice, a row too
   long or a NUL byte in lab and boundary CSVs; a dump snapshot cut mid-line, a cut .gz; options
   without an upper bound (--jobs, --timeout, --step, --spread, --tolerance-deg, --fixed-moment); a
   factor twice in --factors; a FIFO as CASE (hung), a name too long for the system (traceback),
   a report of a W whose jobs is a file.
"""

from __future__ import annotations

import math
import os
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from rkbcal import limits, pile
from rkbcal.case import load_case
from rkbcal.cli import main
from rkbcal.errors import InputError
from rkbcal.run import backends, deck, jobs, lock
from rkbcal.run.workdir import RUN_COLUMNS, read_results, result_columns

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "cases" / "smoke.toml"
RKB = ROOT / "cases" / "rkb.toml"
PAPER = ROOT / "tests" / "data" / "paper"
STAGES = ROOT / "tests" / "data" / "stages"
TABLE3 = STAGES / "table3_corrected_pa.csv"
TABLE3_MPA = PAPER / "table3.csv"
TABLE6 = PAPER / "table6.csv"
LAB_EXAMPLE = ROOT / "cases" / "lab-example"


def cli(*args, backend=None):
    """The CLI (with `backend` in place of the local one, if given)."""
    with warnings.catch_warnings():
        warnings.simplefilter("default")  # a warning printed on stderr is a second line
        return CliRunner().invoke(
            main, [str(a) for a in args], obj={"backend": backend} if backend is not None else None
        )


def assert_one_line(res, *words):
    """Exit code 2, no traceback, exactly one stderr line `rkbcal: error: ...` naming the words."""
    assert res.exit_code == 2, (res.exit_code, res.output, res.stderr)
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    assert "Traceback" not in res.output + res.stderr
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("rkbcal: error: "), res.stderr
    assert "np.float64" not in lines[0] and "np.int64" not in lines[0], lines[0]
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def no_tmp(*folders):
    return [p for f in folders if Path(f).exists() for p in Path(f).rglob("*.tmp")]


class Untouchable(backends.Backend):
    """A backend that fails the test if anything is simulated (or an engine is looked up for a run).
    Falsy while untouched: ``assert not no_engine``."""

    name = "untouchable"

    def __init__(self):
        self.calls: list[str] = []

    def find_engine(self, binary=None):
        self.calls.append("find_engine")
        raise AssertionError("an engine was looked up for a simulation")

    def run(self, job_dir, deck, **kw):
        self.calls.append(str(job_dir))
        raise AssertionError("a simulation was started")

    def __len__(self):
        return len(self.calls)

    def cli(self, *args):
        """The CLI with this backend in place of the local one."""
        return cli(*args, backend=self)


@pytest.fixture
def no_engine():
    return Untouchable()


def results_file(tmp_path, name, fn, base=TABLE3):
    frame = fn(pd.read_csv(base))
    p = tmp_path / name
    frame.to_csv(p, index=False)
    return p


# --------------------------------------------------------------------------- 1 paths

UNWRITABLE = [p for p in ("/proc/x", "/sys/x") if Path(p).parent.is_dir()]


@pytest.mark.parametrize("where", ["file", "under-file", *UNWRITABLE])
def test_workdir_that_cannot_be_one(tmp_path, no_engine, where):
    (tmp_path / "afile").write_text("x")
    w = {"file": tmp_path / "afile", "under-file": tmp_path / "afile" / "w"}.get(where, where)
    for args in (["screen", RKB, "--workdir", w, "--results", TABLE3], ["run", SMOKE, "--workdir", w]):
        line = assert_one_line(no_engine.cli(*args), "workdir" if where != "file" or args[0] == "run" else "--workdir")
        assert "allowed:" in line or "is a file" in line
    assert not no_engine
    assert (tmp_path / "afile").read_text() == "x"


@pytest.mark.parametrize(
    "entry,make,words",
    [
        ("case.toml", "dir", ("case.toml", "is a directory, not a file")),
        ("jobs", "file", ("jobs", "is a file, not a directory")),
        (".rkbcal.lock", "dir", (".rkbcal.lock", "is a directory")),
    ],
)
def test_workdir_entries_of_the_wrong_kind(tmp_path, no_engine, entry, make, words):
    w = tmp_path / "w"
    w.mkdir()
    (w / entry).mkdir() if make == "dir" else (w / entry).write_text("x")
    assert_one_line(no_engine.cli("screen", SMOKE, "--workdir", w, "--quiet"), *words)  # would simulate
    assert_one_line(no_engine.cli("ccd", RKB, "--workdir", w, "--results", TABLE6), *words)
    assert_one_line(no_engine.cli("run", SMOKE, "--workdir", w), *words)
    assert not no_engine
    with pytest.raises(InputError, match=words[1]):
        lock.check_workdir(w)


def test_stage_folder_that_is_a_file(tmp_path):
    w = tmp_path / "w"
    w.mkdir()
    (w / "screen").write_text("x")
    assert_one_line(cli("screen", RKB, "--workdir", w, "--results", TABLE3), "screen", "is a file")


def test_prepare_workdir_is_the_one_place(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(InputError, match="is a file, not a directory"):
        lock.prepare_workdir(tmp_path / "f" / "w")
    with pytest.raises(InputError, match="workdir"):
        with lock.hold(tmp_path / "f"):
            pass
    assert lock.prepare_workdir(tmp_path / "new" / "w").is_dir()


def test_report_out_into_a_bad_place(tmp_path):
    w = tmp_path / "w"
    assert cli("screen", RKB, "--workdir", w, "--results", TABLE3).exit_code == 0
    (tmp_path / "afile").write_text("x")
    assert_one_line(cli("report", "--workdir", w, "--out", tmp_path / "afile" / "r"), "afile", "is a file")
    assert_one_line(cli("report", "--workdir", w, "--out", tmp_path / "afile" / "r.html"), "is a file")
    if UNWRITABLE:
        assert_one_line(cli("report", "--workdir", w, "--out", f"{UNWRITABLE[0]}/r.html"), "allowed:")
    assert_one_line(cli("report", "--workdir", tmp_path / "afile"), "--workdir")
    # an existing folder is a folder, whatever its name
    (tmp_path / "out.html").mkdir()
    res = cli("report", "--workdir", w, "--out", tmp_path / "out.html")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "out.html" / "report.html").is_file()
    assert not no_tmp(tmp_path)


def test_lab_out_into_a_bad_place(tmp_path):
    (tmp_path / "afile").write_text("x")
    assert_one_line(cli("lab", LAB_EXAMPLE, "--out", tmp_path / "afile" / "o"), "--out", "is a file")
    assert_one_line(cli("lab", LAB_EXAMPLE, "--out", tmp_path / "afile"), "--out")
    assert not no_tmp(tmp_path)


def test_case_path_that_is_a_directory(tmp_path):
    assert_one_line(cli("check", tmp_path), "is a directory")


# --------------------------------------------------------------------------- 2 --results


def _set_first(col, value):
    def fn(t):
        t = t.copy()
        t[col] = t[col].astype(object)
        t.loc[0, col] = value
        return t

    return fn


BAD_RESULTS = [
    ("seed text", lambda t: t.assign(seed=["a"] + [0] * (len(t) - 1)), ("seed", "row 2", "'a'", "not an integer")),
    ("seed empty", lambda t: t.assign(seed=[None] + [0] * (len(t) - 1)), ("seed", "row 2", "empty cell")),
    ("seed 1.5", lambda t: t.assign(seed=[1.5] + [0] * (len(t) - 1)), ("seed", "1.5", "not an integer")),
    ("seed negative", lambda t: t.assign(seed=-1), ("seed", "-1", "0..100000")),
    ("seed huge", lambda t: t.assign(seed=10**12), ("seed", "0..100000")),
    ("point text", _set_first("point", "x"), ("point", "row 2", "'x'")),
    ("point empty", _set_first("point", None), ("point", "empty cell")),
    ("point 2.5", _set_first("point", 2.5), ("point", "2.5")),
    ("inf", _set_first("C", math.inf), ("C", "row 2", "inf", "not finite")),
    ("-inf", _set_first("D", -math.inf), ("D", "not finite")),
    ("1e308", _set_first("C", 1e308), ("C", "1e+308", "allowed: [0, 10]")),
    ("text in a factor", _set_first("E", "high"), ("E", "'high'", "not a number")),
    ("empty factor cell", _set_first("F", None), ("F", "empty cell")),
    (
        "unknown column",
        lambda t: t.assign(static_frictoin_pp=0.3),
        ("static_frictoin_pp", "unknown column", "allowed: A, B", "repose_angle", "seed"),
    ),
    ("saved index", lambda t: t.reset_index(), ("'index'", "unknown column")),
    ("negative Poisson", lambda t: t.assign(A=-t["A"]), ("A", "row 2", "(0, 0.5)")),
    ("Poisson 0.5", _set_first("A", 0.5), ("A", "(0, 0.5)")),
    ("negative friction", _set_first("C", -0.1), ("C", "[0, inf]")),
    ("restitution 1.5", _set_first("E", 1.5), ("E", "(0, 1]")),
    ("soft bean", _set_first("B", 4e6), ("B", "5e+06")),
    ("too stiff", _set_first("B", 1e300), ("B", "1e+12")),
    ("angle 95", _set_first("repose_angle", 95.0), ("repose_angle", "value 95 ", "(0, 90)")),
    ("angle empty", _set_first("repose_angle", None), ("repose_angle", "empty cell")),
    ("symbol and name", lambda t: t.assign(static_friction_pp=t["C"]), ("given twice",)),
    ("header only", lambda t: t.iloc[:0], ("no data rows",)),
]


@pytest.mark.parametrize("label,fn,words", BAD_RESULTS, ids=[b[0] for b in BAD_RESULTS])
def test_bad_results_file(tmp_path, label, fn, words):
    f = results_file(tmp_path, "bad.csv", fn)
    w = tmp_path / "w"
    assert_one_line(cli("screen", RKB, "--workdir", w, "--results", f), str(f), *words)
    assert not (w / "screen" / "runs.csv").exists() and not no_tmp(tmp_path)
    case = load_case(RKB)
    with pytest.raises(InputError):
        read_results(f, case)


def test_duplicated_column(tmp_path):
    text = TABLE3.read_text().splitlines()
    head = text[0].split(",")
    f = tmp_path / "dup.csv"
    f.write_text("\n".join([",".join(head + ["C"])] + [line + ",0.3" for line in text[1:]]) + "\n")
    assert_one_line(cli("screen", RKB, "--workdir", tmp_path / "w", "--results", f), "'C' appears twice")


def test_rows_longer_than_the_header(tmp_path):
    """pandas would take each row's first field as an index and shift the others under the header."""
    f = tmp_path / "shifted.csv"
    f.write_text("C,D,repose_angle,rolling_convention\n" + "".join(f"{i},0.1,0.02,20.9,edem\n" for i in range(9)))
    assert_one_line(cli("ccd", RKB, "--workdir", tmp_path / "w", "--results", f), "more fields than")
    b = tmp_path / "trace.csv"
    b.write_text("side,x,y\n" + "".join(f"L,left,{i},{i}\n" for i in range(5)))
    assert_one_line(cli("angle", "--boundary", b), "more fields than")


def test_paper_table3_in_mpa_is_refused_naming_b():
    case = load_case(RKB)
    with pytest.raises(InputError) as exc:
        read_results(TABLE3_MPA, case)
    msg = str(exc.value)
    assert msg.startswith(f"{TABLE3_MPA}: B: row 2: ") and "looks like MPa" in msg and "5e+06" in msg
    assert "1.7e+07 Pa" in msg


@pytest.mark.parametrize(
    "path",
    [STAGES / "table3_corrected_pa.csv", STAGES / "table3_pa.csv", PAPER / "table5.csv", PAPER / "table6.csv"],
    ids=lambda p: p.name,
)
def test_the_papers_tables_still_load(path):
    case = load_case(RKB)
    out = read_results(path, case)
    assert len(out) > 0 and set(out.attrs["given"]) <= set("ABCDEFGH")


def test_a_stages_runs_csv_loads_back(tmp_path):
    w = tmp_path / "w"
    assert cli("screen", RKB, "--workdir", w, "--results", TABLE3).exit_code == 0
    runs = pd.read_csv(w / "screen" / "runs.csv")
    assert set(runs.columns) <= set(result_columns(load_case(RKB)))
    runs["attempt"] = 0
    f = tmp_path / "runs.csv"
    runs.to_csv(f, index=False)
    out = read_results(f, load_case(RKB), convention="edem")
    assert len(out) == len(runs)
    assert {"attempt", "repeat", *RUN_COLUMNS} <= set(result_columns(load_case(RKB)))


@pytest.mark.parametrize("stage", ["screen", "ccd"])
def test_constant_response_is_refused(tmp_path, stage):
    if stage == "screen":
        f = results_file(tmp_path, "flat.csv", lambda t: t.assign(repose_angle=25.0))
        res = cli("screen", RKB, "--workdir", tmp_path / "w", "--results", f)
    else:
        f = results_file(tmp_path, "flat.csv", lambda t: t.assign(repose_angle=22.0), base=TABLE6)
        res = cli("ccd", RKB, "--workdir", tmp_path / "w", "--results", f)
    line = assert_one_line(res, str(f), "constant response", "repose_angle")
    said = line.replace(str(f), "<file>")  # the message, not the path: pytest's first tmp root is .../pytest-0/
    assert "-0" not in said and "sum" not in said
    assert not (tmp_path / "w" / stage / "effects.csv").exists()
    assert not (tmp_path / "w" / stage / "model.json").exists()


# --------------------------------------------------------------------------- 3 bounds


def test_seed_bound_in_one_place():
    assert deck.seed_primes(limits.MAX_SEED)  # the largest allowed seed is quick
    for bad in (limits.MAX_SEED + 1, 10**11, -1):
        with pytest.raises(InputError, match=r"0\.\.100000"):
            deck.seed_primes(bad)
    with pytest.raises(InputError, match="--seed"):
        limits.check_seed(2**40, field="--seed")


def test_seed_options_are_bounded(tmp_path, no_engine):
    assert_one_line(
        no_engine.cli("run", SMOKE, "--workdir", tmp_path / "w", "--seed", 10**11), "--seed", "0<=x<=100000"
    )
    assert_one_line(
        no_engine.cli("calibrate", SMOKE, "--workdir", tmp_path / "w", "--design-seed", 2**40),
        "--design-seed",
        "100000",
    )
    assert not no_engine and not (tmp_path / "w").exists()


def test_calibrate_library_checks_the_seed(tmp_path, no_engine):
    from rkbcal.run.runner import Runner
    from rkbcal.stages.calibrate import calibrate

    with pytest.raises(InputError, match="--design-seed"):
        calibrate(tmp_path / "w", SMOKE, runner=Runner(tmp_path / "w", backend=no_engine), seed=2**40)
    assert not no_engine


def _pile_atoms(n=200, seed=0):
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(-0.05, 0.05, n), rng.uniform(-0.05, 0.05, n)
    z = np.maximum(0.003, 0.04 - 0.7 * np.hypot(x, y))
    return pd.DataFrame({"x": x, "y": y, "z": z, "radius": 2.825e-3})


def test_views_are_bounded():
    assert_one_line(cli("angle", "x.dump", "--views", 3601), "--views", "1<=x<=3600")
    assert_one_line(cli("angle", "x.dump", "--views", 0), "--views")
    for bad in (0, 10**9):
        with pytest.raises(InputError, match="n_views"):
            pile.repose_angle(_pile_atoms(), n_views=bad)


@pytest.fixture
def ccd_workdir(tmp_path):
    w = tmp_path / "w"
    assert cli("ccd", RKB, "--workdir", w, "--results", TABLE6).exit_code == 0
    return w


@pytest.mark.parametrize(
    "option,value,words",
    [
        ("--population", 10**9, ("--population", "4<=x<=1000")),
        ("--population", 3, ("--population",)),
        ("--iterations", 10**9, ("--iterations", "1<=x<=100000")),
        ("--optimizer-seeds", 10**9, ("--optimizer-seeds", "1<=x<=100")),
    ],
)
def test_optimize_sizes_are_bounded(ccd_workdir, option, value, words):
    assert_one_line(cli("optimize", "--workdir", ccd_workdir, option, value), *words)
    assert not (ccd_workdir / "optimize" / "summary.csv").exists()


def test_optimize_library_checks_its_sizes(ccd_workdir):
    from rkbcal.stages.optimize import optimize

    for kw, field in (
        ({"population": 10**9}, "--population"),
        ({"iterations": 10**9}, "--iterations"),
        ({"seeds": 10**6}, "--optimizer-seeds"),
        ({"population": 2}, "--population"),
    ):
        with pytest.raises(InputError, match=field):
            optimize(ccd_workdir, **kw)


def test_repeats_and_retries_are_bounded(tmp_path, no_engine):
    assert_one_line(
        no_engine.cli("screen", SMOKE, "--workdir", tmp_path / "w", "--repeats", 10**9), "--repeats", "1000"
    )
    assert_one_line(no_engine.cli("screen", SMOKE, "--workdir", tmp_path / "w", "--retries", 10**6), "--retries")
    from rkbcal.run.runner import Runner
    from rkbcal.stats.designs import as_factors, plackett_burman

    case = load_case(SMOKE)
    design = plackett_burman(as_factors(case.factors))
    with pytest.raises(InputError, match="--repeats"):
        Runner(tmp_path / "w2", backend=no_engine).run_points(case, design, repeats=10**9, stage="test")
    assert not no_engine


# --------------------------------------------------------------------------- 4 late checks


def test_full_run_refuses_unknown_factors_before_simulating(tmp_path, no_engine):
    w = tmp_path / "w"
    assert_one_line(
        no_engine.cli("full-run", SMOKE, "--workdir", w, "--factors", "Z", "--quiet"),
        "--factors",
        "'Z'",
        "allowed: A (poisson_bean)",
    )
    assert_one_line(
        no_engine.cli("full-run", SMOKE, "--workdir", w, "--factors", "C", "--quiet"), "--factors", "2 or more"
    )
    assert not no_engine and not w.exists()  # refused before the lock: no W at all
    from rkbcal.pipeline import full_run
    from rkbcal.run.runner import Runner

    with pytest.raises(InputError, match="--factors"):
        full_run(
            tmp_path / "w2", SMOKE, runner=Runner(tmp_path / "w2", backend=no_engine), stage_options={"factors": "C,Z"}
        )
    assert not no_engine and not (tmp_path / "w2").exists()


def test_stage_factor_lists_name_the_option(tmp_path, no_engine):
    assert_one_line(
        no_engine.cli("ccd", RKB, "--workdir", tmp_path / "w", "--results", TABLE6, "--factors", "C,Q"),
        "--factors",
        "'Q'",
    )
    assert_one_line(no_engine.cli("ascent", SMOKE, "--workdir", tmp_path / "w", "--factors", "Z"), "--factors")
    assert_one_line(
        no_engine.cli("study", SMOKE, "--workdir", tmp_path / "w", "--speeds", "0.01,fast"), "--speeds", "'fast'"
    )
    assert not (tmp_path / "w").exists() and not no_engine


def test_case_timeout_range_matches_the_option(tmp_path):
    text = SMOKE.read_text()
    for value in ("0.001", "0.5"):
        p = tmp_path / f"t{value}.toml"
        p.write_text(text.replace("timeout = 600.0", f"timeout = {value}"))
        assert_one_line(cli("check", p), "run.timeout", f"value {value} s", "[1, inf] s")
        assert_one_line(cli("check", SMOKE, "--set", f"run.timeout={value}"), "run.timeout")
        assert_one_line(cli("run", SMOKE, "--timeout", value, "--workdir", tmp_path / "w"), "--timeout", "1")
    assert cli("check", SMOKE, "--set", "run.timeout=1").exit_code == 0
    assert not (tmp_path / "w").exists()


# --------------------------------------------------------------------------- 5 messages


@pytest.mark.parametrize(
    "args,words",
    [
        (["angle", "x.dump", "--views", "0"], ("angle:", "--views")),
        (["check"], ("check:", "Missing argument 'CASE'")),
        (["angle", "--bogus"], ("No such option '--bogus'",)),
        (["bogus"], ("No such command 'bogus'",)),
        (["--bogus"], ("No such option",)),
        (["optimize", "--region", "nope"], ("'nope' is not one of",)),
        (["check", str(SMOKE), "extra"], ("unexpected extra argument",)),
        (["run", str(SMOKE), "--timeout", "abc"], ("--timeout", "'abc'")),
        (["screen", "--alpha", "nan"], ("--alpha", "not a finite number")),
        (["ascent", "--step", "inf"], ("--step", "not a finite number")),
    ],
)
def test_usage_errors_are_one_line(args, words):
    line = assert_one_line(cli(*args), *words)
    assert "Usage:" not in line and "Try '" not in line


def test_usage_error_subprocess_exit_code():
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "rkbcal.cli", "angle", "--views", "0", "x"], capture_output=True, text=True
    )
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and out.stderr.startswith("rkbcal: error: ")


def test_hints_fit_the_command(tmp_path):
    line = assert_one_line(cli("optimize", "--workdir", tmp_path / "w", SMOKE), "run `rkbcal ccd` first")
    assert "--results" not in line
    line = assert_one_line(cli("validate", "--workdir", tmp_path / "w2", SMOKE), "run `rkbcal optimize` first")
    assert "--results" not in line
    # ascent has --results, so it may say so
    assert_one_line(cli("ascent", "--workdir", tmp_path / "w3", SMOKE), "rkbcal screen", "--results")


@pytest.mark.parametrize("command", ["run", "screen", "study", "calibrate", "full-run"])
def test_bad_case_creates_no_workdir(tmp_path, no_engine, command):
    bad = tmp_path / "bad.toml"
    bad.write_text(SMOKE.read_text().replace("bean_count = 100", "bean_count = -1"))
    w = tmp_path / "w"
    assert_one_line(no_engine.cli(command, bad, "--workdir", w), "process.bean_count")
    assert not w.exists()  # no W/.rkbcal.lock, no W/<stage>/stage.log
    assert not no_engine


def test_bad_override_creates_no_workdir(tmp_path, no_engine):
    w = tmp_path / "w"
    assert_one_line(no_engine.cli("run", SMOKE, "--workdir", w, "--set", "A=2"), "poisson_bean", "(0, 0.5)")
    assert_one_line(no_engine.cli("run", SMOKE, "--workdir", w, "--set", "nosuch.field=1"), "--set", "allowed:")
    assert not w.exists() and not no_engine


def test_bad_results_create_no_lock_or_log(tmp_path):
    f = results_file(tmp_path, "bad.csv", _set_first("C", "x"))
    w = tmp_path / "w"
    assert_one_line(cli("screen", RKB, "--workdir", w, "--results", f), "C")
    assert not w.exists()


def test_angle_floor_not_finite_is_one_line(tmp_path):
    dump = tmp_path / "pile.dump"
    atoms = _pile_atoms()
    lines = [
        "ITEM: TIMESTEP",
        "0",
        "ITEM: NUMBER OF ATOMS",
        str(len(atoms)),
        "ITEM: BOX BOUNDS ff ff ff",
        "-0.3 0.3",
        "-0.3 0.3",
        "0 0.3",
        "ITEM: ATOMS id x y z radius",
    ]
    lines += [f"{i + 1} {r.x} {r.y} {r.z} {r.radius}" for i, r in enumerate(atoms.itertuples())]
    dump.write_text("\n".join(lines) + "\n")
    for value in ("nan", "inf", "-inf", "1e300"):
        assert_one_line(cli("angle", dump, "--floor", value), "--floor")
    with pytest.raises(InputError, match="floor_z"):
        pile.repose_angle(atoms, floor_z=math.nan)


def test_numbers_print_plainly(tmp_path):
    f = results_file(tmp_path, "a.csv", _set_first("repose_angle", 95.0))
    line = assert_one_line(cli("screen", RKB, "--workdir", tmp_path / "w", "--results", f), "value 95 ")
    from rkbcal.util import shown

    assert shown(np.float64("nan")) == "empty" and shown(np.float64(2.5)) == "2.5" and shown(np.int64(3)) == "3"
    assert shown("x") == "'x'"
    from rkbcal.stats import rsm

    with pytest.raises(InputError) as exc:
        rsm.main_effects_anova(pd.DataFrame({"A": [1.0, 2.0, 3.0], "repose_angle": [1.0, np.nan, 3.0]}), ["A"])
    assert "np." not in str(exc.value) and "[2]" in str(exc.value)
    assert "np." not in line


def test_nothing_half_written_on_bad_input(tmp_path):
    """A stage that fails after its inputs were read leaves its earlier files whole and no temp file."""
    w = tmp_path / "w"
    assert cli("screen", RKB, "--workdir", w, "--results", TABLE3).exit_code == 0
    before = {p: p.read_bytes() for p in (w / "screen").iterdir()}
    f = results_file(tmp_path, "flat.csv", lambda t: t.assign(repose_angle=25.0))
    assert_one_line(cli("screen", RKB, "--workdir", w, "--results", f), "constant")
    assert not no_tmp(w)
    for p, data in before.items():
        if p.name not in ("runs.csv", "stage.log"):
            assert p.read_bytes() == data, p
    assert os.listdir(w)


# --------------------------------------------------------------------------- found by tests/test_properties.py


def test_lab_readings_that_would_overflow(tmp_path):
    trace = tmp_path / "repose_1.csv"
    trace.write_text("side,x,y\nleft,1E200,4.43\nleft,-129.66,11.02\nleft,-120.46,14.0\nright,10,20\nright,20,10\n")
    assert_one_line(cli("lab", trace, "--out", tmp_path / "o1"), "line 2", "1E200", "out of range")
    dims = tmp_path / "dimensions.csv"
    dims.write_text("bean,L_mm,W_mm,T_mm\n1,1E20,7.55,5.54\n")  # the histogram could not bin it
    assert_one_line(cli("lab", dims, "--out", tmp_path / "o2"), "L_mm", "line 2 (data row 1)", "out of range")
    assert not (tmp_path / "o1").exists() and not (tmp_path / "o2").exists()


def test_dump_with_a_column_twice_or_absurd_coordinates(tmp_path):
    atoms = _pile_atoms()
    rows = [f"{i + 1} {r.x} {r.y} {r.z} {r.radius}" for i, r in enumerate(atoms.itertuples())]
    head = [
        "ITEM: TIMESTEP",
        "0",
        "ITEM: NUMBER OF ATOMS",
        str(len(atoms)),
        "ITEM: BOX BOUNDS ff ff ff",
        "-0.3 0.3",
        "-0.3 0.3",
        "0 0.3",
    ]
    twice = tmp_path / "twice.dump"
    twice.write_text("\n".join(head + ["ITEM: ATOMS id x x z radius"] + rows) + "\n")
    assert_one_line(cli("angle", twice), "'x' twice")
    big = tmp_path / "big.dump"
    big.write_text("\n".join(head + ["ITEM: ATOMS id x y z radius"] + ["1 1e300 0 0 0.003"] + rows[1:]) + "\n")
    assert_one_line(cli("angle", big), "line 10", "1e300", "|x| <= 10000 m")
    box = tmp_path / "box.dump"
    box.write_text("\n".join(head[:5] + ["-inf 0.3"] + head[6:] + ["ITEM: ATOMS id x y z radius"] + rows) + "\n")
    assert_one_line(cli("angle", box), "box bounds")


def test_case_values_a_run_could_not_use(tmp_path):
    text = SMOKE.read_text()
    for old, new, words in [
        ('name = "smoke"', 'name = ""', ("case.name", "empty")),
        ("2.825]", "0.001]", ("bean.spheres_mm[0].r", "0.01 mm")),
        ("cylinder_diameter = 0.050", "cylinder_diameter = 1e200", ("cylinder_diameter", "<= 10 m")),
        ("max_time = 8.0", "max_time = 1e300", ("process.max_time", "<= 86400 s")),
    ]:
        p = tmp_path / "c.toml"
        p.write_text(text.replace(old, new, 1))
        assert_one_line(cli("check", p), *words)
    # a time step too small for any run: refused by `check` (the case's levels of A and B), and
    # again when the deck of a point beyond them is made, before anything runs
    assert_one_line(
        cli("check", SMOKE, "--set", "numerics.timestep_fraction=1e-300"),
        "timestep_fraction",
        "1e+12 steps",
        "--set numerics.timestep_fraction",
    )
    case = load_case(SMOKE, {"numerics.timestep_fraction": 1e-6})
    with pytest.raises(InputError, match="time steps"):
        jobs.job_spec(case, {"youngs_modulus_bean": 1e12}, 0)


def test_set_into_a_section_that_is_not_a_table(tmp_path):
    text = SMOKE.read_text()
    p = tmp_path / "c.toml"
    p.write_text("run = 3\n" + text[: text.index("[run]")] + text[text.index("[lab]") :])
    assert_one_line(cli("check", p, "--set", "run.repeats=2"), "run", "expected a table")


# --------------------------------------------------------------------------- 6 found by bench/fuzz_inputs.py


@pytest.mark.parametrize(
    "setting,words",
    [
        ("numerics.timestep_fraction=1e-308", ("numerics.timestep_fraction", "at most 1e+12 steps")),
        ("process.check_interval=1e-308", ("process.check_interval", "shorter than one time step")),
        ("numerics.ke_log_interval=1e-308", ("numerics.ke_log_interval", "shorter than one time step")),
        ("process.fill_max_time=1e-308", ("process.fill_max_time", "shorter than one time step")),
        ("numerics.dump_interval=1e-308", ("numerics.dump_interval", "shorter than one time step")),
        ("numerics.dump_interval=5e-5", ("numerics.dump_interval", "at most 100000 dumps")),
        # the bean's length, 16.0 mm: a lift below it lets no bean out (smoke: 8 s at 0.05 m/s)
        ("process.lift_speed=1e-308", ("process.lift_speed", "one bean length (16 mm)", "allowed: >= 0.002 m/s")),
        ("process.max_time=0.3", ("process.lift_speed", "process.max_time = 0.3 s", "15 mm")),
        ("process.measurement_moment=0.3", ("process.measurement_moment", "no bean has left it", ">= 0.321 s")),
        ("process.measurement_moment=1e-308", ("process.measurement_moment", "shorter than one time step")),
        ("geometry.floor_radius=1e-308", ("geometry.floor_radius", "tube radius plus a bean length")),
        ("bean.density=1e-308", ("bean.density", "[1, inf] kg/m3")),
        ("wall.density=1e-308", ("wall.density", "[1, inf] kg/m3")),
        ('case.name="two\nlines"', ("case.name", "one line")),
    ],
)
def test_case_fields_that_together_describe_no_run(setting, words):
    """Each value is in its own range; with the rest of the case no run can use it. `check` says so."""
    key = setting.split("=")[0]
    assert_one_line(cli("check", SMOKE, "--set", setting), *words, f"--set {key}")
    with pytest.raises(InputError, match=words[0]):
        load_case(SMOKE, dict([__import__("rkbcal.case", fromlist=["x"]).parse_override(setting)]))


def test_the_study_cases_still_pass_the_timing_checks():
    from rkbcal.stages import study as st

    case = load_case(SMOKE)
    assert st.moment_case(case, 1.0, 5.0).process.max_time == pytest.approx(5.1)
    assert st.speed_case(case, 0.004).process.lift_speed == 0.004
    load_case(RKB, {"process.measurement_moment": 12.0})  # the paper's fixed moment, before the full lift


def test_set_values_are_named_as_set():
    for text, words in [
        ("C=", ("factors.static_friction_pp.default", "value ''", "--set C")),
        ("C=0x10", ("value 16", "--set C")),
        ("run.repeats=2.5", ("run.repeats", "--set run.repeats")),
    ]:
        assert_one_line(cli("check", RKB, "--set", text), *words)
    # a value from the file is not blamed on --set
    line = assert_one_line(
        cli("check", RKB, "--set", "C=0.2", "--set", "geometry.cylinder_diameter=0.001"), "cylinder_diameter"
    )
    assert "--set C" not in line


def test_unused_numeric_results_columns_hold_numbers(tmp_path):
    for col, cell in [("C_coded", "abc"), ("D_coded", "inf"), ("relative_error_percent", "x")]:
        base = TABLE6 if col.endswith("_coded") else PAPER / "table5.csv"
        f = results_file(tmp_path, f"{col}.csv", _set_first(col, cell), base=base)
        line = assert_one_line(cli("ccd", RKB, "--workdir", tmp_path / "w", "--results", f), col, "row 2")
        assert "a finite number or an empty cell" in line
    f = results_file(tmp_path, "blank.csv", _set_first("C_coded", None), base=TABLE6)
    assert len(read_results(f, load_case(RKB))) == len(pd.read_csv(TABLE6))  # an empty cell there is fine


def test_a_stages_runs_csv_from_results_feeds_back(tmp_path):
    """The runs.csv a stage writes from --results says what D and G mean, so it loads as --results."""
    w = tmp_path / "w"
    assert cli("screen", RKB, "--workdir", w, "--results", TABLE3).exit_code == 0
    assert pd.read_csv(w / "screen" / "runs.csv")["rolling_convention"].eq("edem").all()
    res = cli("screen", RKB, "--workdir", tmp_path / "w2", "--results", w / "screen" / "runs.csv")
    assert res.exit_code == 0, res.output


def test_lab_and_boundary_csvs_with_a_column_twice_a_long_row_or_a_nul(tmp_path):
    tkw = tmp_path / "tkw.csv"
    tkw.write_text("test,mass_g,mass_g\n1,468.2,1\n2,463.9,2\n")
    assert_one_line(cli("lab", tkw, "--out", tmp_path / "o"), "tkw.csv", "'mass_g' appears twice")
    tkw.write_text("test,mass_g\n1,468.2\n2,463.9,7\n")
    assert_one_line(cli("lab", tkw, "--out", tmp_path / "o"), "tkw.csv", "line 3", "3 fields", "2 columns")
    tkw.write_bytes(b"test,mass_g\n1,468.2\n2\x00,463.9\n")
    assert_one_line(cli("lab", tkw, "--out", tmp_path / "o"), "tkw.csv", "NUL byte")
    b = tmp_path / "b.csv"
    b.write_text("side,x,y,side\nleft,1,1,left\nleft,2,2,left\nright,3,2,right\nright,4,1,right\n")
    assert_one_line(cli("angle", "--boundary", b), "b.csv", "'side' appears twice")
    assert not (tmp_path / "o").exists()


def _dump(rows, timestep):
    head = [
        "ITEM: TIMESTEP",
        str(timestep),
        "ITEM: NUMBER OF ATOMS",
        str(len(rows)),
        "ITEM: BOX BOUNDS ff ff ff",
        "-0.3 0.3",
        "-0.3 0.3",
        "0 0.3",
        "ITEM: ATOMS id x y z radius",
    ]
    return "\n".join(head + rows) + "\n"


def test_dump_snapshot_cut_mid_line_or_a_cut_gzip(tmp_path):
    import gzip

    atoms = _pile_atoms()
    rows = [f"{i + 1} {r.x} {r.y} {r.z} {r.radius}" for i, r in enumerate(atoms.itertuples())]
    first = _dump(rows, 0)
    cut = tmp_path / "cut.dump"  # the first snapshot cut mid-row, the next one's TIMESTEP line glued to it
    cut.write_text(first[: len(first) // 2] + _dump(rows, 1000))
    assert_one_line(cli("angle", cut), "cut.dump", "a second 'ITEM: NUMBER OF ATOMS'")
    gz = tmp_path / "pile.dump.gz"
    data = gzip.compress(first.encode(), mtime=0)
    gz.write_bytes(data[: len(data) // 2])  # was "Aborted!" and exit code 1: gzip's EOFError is click's Ctrl-D
    assert_one_line(cli("angle", gz), "pile.dump.gz", "not a whole gzip file")
    gz.write_bytes(data)  # the whole .gz reads as the dump itself
    plain = tmp_path / "pile.dump"
    plain.write_text(first)
    a, b = cli("angle", gz), cli("angle", plain)
    assert (a.exit_code, a.stdout, a.stderr.replace(".gz", "")) == (b.exit_code, b.stdout, b.stderr)


def test_options_have_upper_bounds(tmp_path, no_engine):
    w = tmp_path / "w"
    for args, words in [
        (["screen", RKB, "--workdir", w, "--jobs", 10**20], ("--jobs", "10000")),
        (["run", SMOKE, "--workdir", w, "--timeout", "1e308"], ("--timeout", "10000000")),
        (["ascent", "--workdir", w, "--step", "1e308"], ("--step", "10")),
        (["full-run", SMOKE, "--workdir", w, "--step", "11"], ("--step",)),
        (["lab", LAB_EXAMPLE, "--out", tmp_path / "o", "--spread", "1e308"], ("--spread",)),
        (["study", SMOKE, "--workdir", w, "--tolerance-deg", "91"], ("--tolerance-deg", "90")),
        (["study", SMOKE, "--workdir", w, "--fixed-moment", "1e308"], ("--fixed-moment",)),
    ]:
        assert_one_line(no_engine.cli(*args), *words)
    assert not no_engine and not w.exists()
    # and the library functions behind them
    from rkbcal.lab import analyse_lab
    from rkbcal.run.runner import Runner
    from rkbcal.stages import study as st
    from rkbcal.stages.ascent import ascent

    case = load_case(SMOKE)
    with pytest.raises(InputError, match="--jobs"):
        Runner(w, jobs=10**20)
    with pytest.raises(InputError, match="--timeout"):
        Runner(w, timeout=1e308)
    with pytest.raises(InputError, match="--spread"):
        analyse_lab([LAB_EXAMPLE], tmp_path / "o", spread=1e308)
    with pytest.raises(InputError, match="--fixed-moment"):
        st.moment_case(case, 1.0, 1e308)
    with pytest.raises(InputError, match="--step"):
        ascent(w, case=RKB, results=PAPER / "table5.csv", step=1e308)
    assert not no_engine


def test_a_factor_twice_in_factors(tmp_path, no_engine):
    w = tmp_path / "w"
    assert_one_line(
        no_engine.cli("ascent", "--workdir", w, RKB, "--results", PAPER / "table5.csv", "--factors", "C,C"),
        "--factors",
        "factor C is given twice",
    )
    assert_one_line(
        no_engine.cli("calibrate", SMOKE, "--workdir", w, "--factors", "C,static_friction_pp"), "--factors", "twice"
    )
    assert not no_engine


def test_a_fifo_as_the_case_does_not_hang(tmp_path):
    import subprocess
    import sys

    fifo = tmp_path / "case.fifo"
    os.mkfifo(fifo)
    exe = Path(sys.executable).with_name("rkbcal")
    res = subprocess.run(
        [str(exe), "ccd", str(fifo), "--workdir", str(tmp_path / "w"), "--results", str(TABLE6)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 2 and "case.fifo" in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_a_name_too_long_for_the_system(tmp_path, no_engine):
    long_file = tmp_path / ("n" * 300 + ".toml")
    long_dir = tmp_path / ("w" * 300)
    for args in (
        ["check", long_file],
        ["angle", long_file],
        ["lab", long_file],
        ["screen", RKB, "--workdir", long_dir, "--results", TABLE3],
        ["report", "--workdir", long_dir],
    ):
        line = assert_one_line(no_engine.cli(*args), "File name too long", "allowed: a shorter path")
        assert "characters)" in line and len(line) < 400  # the path shortened in the message
    assert not no_engine


def test_report_of_a_workdir_whose_jobs_is_a_file(tmp_path):
    w = tmp_path / "w"
    assert cli("screen", RKB, "--workdir", w, "--results", TABLE3).exit_code == 0
    (w / "jobs").write_text("x")  # would have read as "no simulations, 0 CPU-hours"
    assert_one_line(cli("report", "--workdir", w), "jobs", "is a file, not a directory")


@pytest.mark.parametrize("value", [True, float("nan"), 0.0, 90.0, "22.1"])
def test_one_target_check_for_validate_optimize_and_calibrate(value):
    """The three stages that take a target angle refuse the same values with the same line (issue 26)."""
    from rkbcal.run.workdir import check_target

    with pytest.raises(InputError, match=r"--target: value .* is out of range; allowed: an angle in \(0, 90\) deg"):
        check_target(value)
    assert check_target(22.1) == 22.1 and check_target(22) == 22.0
