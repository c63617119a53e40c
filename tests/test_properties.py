"""Property-based bad input (hypothesis): whatever a user feeds the commands that do not start
the engine (``check``, ``angle``, ``lab``, ``screen`` / ``ccd --results``), rkbcal answers
with exit code 0 or 2, never a traceback; on 2 exactly one stderr line ``rkbcal: error: ...``
and no half-written file (no ``*.tmp`` left in the output folders); no Python warning.

Inputs: cases/smoke.toml with fields mutated (numbers, strings, types, missing or unknown
keys), ``--set NAME=VALUE`` texts, ``--results`` CSVs mutated from the paper's tables, lab
files of every kind (rkbcal.lab.KINDS) mutated from cases/lab-example, and LIGGGHTS dumps
(pile.read_dump) mutated from a small pile. Everything runs in-process (CliRunner).

The examples are fixed (``derandomize``) so that the fast suite is reproducible; set
``HYPOTHESIS_PROFILE=explore`` for a random search with more examples.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

try:  # Python 3.11+
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

hypothesis = pytest.importorskip("hypothesis")
import tomli_w
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.configuration import set_hypothesis_home_dir

set_hypothesis_home_dir(Path(tempfile.gettempdir()) / "rkbcal-hypothesis")  # its caches stay out of the tree

from rkbcal import lab
from rkbcal.case import SCHEMA, SYMBOL_TO_NAME, load_case
from rkbcal.cli import main
from rkbcal.errors import InputError
from rkbcal.run import jobs

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "cases" / "smoke.toml"
RKB = ROOT / "cases" / "rkb.toml"
TABLE3 = ROOT / "tests" / "data" / "stages" / "table3_corrected_pa.csv"
TABLE6 = ROOT / "tests" / "data" / "paper" / "table6.csv"
LAB_EXAMPLE = ROOT / "cases" / "lab-example"

settings.register_profile(
    "rkbcal",
    max_examples=40,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.register_profile(
    "explore",
    max_examples=int(os.environ.get("HYPOTHESIS_EXAMPLES", 400)),
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "rkbcal"))

# warnings that Python shows on stderr by default (DeprecationWarning & co. are hidden)
HIDDEN = (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning)


# --------------------------------------------------------------------------- the property


def invoke(args):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = CliRunner().invoke(main, [str(a) for a in args])
    shown = [w for w in caught if not issubclass(w.category, HIDDEN)]
    return res, shown


def check_clean(args, *out_dirs):
    """Run the command; assert the bad-input property; return the result."""
    res, shown = invoke(args)
    text = res.output + res.stderr
    assert res.exit_code in (0, 2), (args, res.exit_code, text[-2000:], repr(res.exception))
    assert res.exception is None or isinstance(res.exception, SystemExit), (args, repr(res.exception))
    assert "Traceback" not in text, text[-2000:]
    assert not shown, [f"{w.category.__name__}: {w.message} ({w.filename}:{w.lineno})" for w in shown]
    assert "np.float64" not in text and "np.int64" not in text, text[-500:]
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    if res.exit_code == 2:
        assert len(lines) == 1 and lines[0].startswith("rkbcal: error: "), (args, res.stderr)
        tmps = [p for d in out_dirs if Path(d).exists() for p in Path(d).rglob("*.tmp")]
        assert not tmps, tmps
    else:
        assert all(line.startswith("rkbcal: warning: ") for line in lines), res.stderr
    return res


def scratch() -> Path:
    return Path(tempfile.mkdtemp(prefix="rkbcal-prop-"))


@pytest.fixture(autouse=True)
def _tidy():
    made_before = set(Path(tempfile.gettempdir()).glob("rkbcal-prop-*"))
    yield
    for p in set(Path(tempfile.gettempdir()).glob("rkbcal-prop-*")) - made_before:
        shutil.rmtree(p, ignore_errors=True)


# --------------------------------------------------------------------------- values

finite = st.floats(allow_nan=False, allow_infinity=False)
numbers = st.one_of(
    finite,
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, -1.0, 1e-300, 1e300, 1e308, -1e308, 0.5, 1.0, 90.0, 1e6, 5e6, 1e12, 2.0**63]),
    st.integers(-(10**20), 10**20),
    st.integers(-3, 3),
)
texts = st.text(alphabet=st.characters(codec="utf-8", exclude_categories=["Cs"]), max_size=12)
scalars = st.one_of(numbers, texts, st.booleans())
values = st.one_of(
    scalars,
    st.lists(scalars, max_size=4),
    st.lists(st.lists(numbers, max_size=5), max_size=3),
    st.dictionaries(st.sampled_from(["a", "default", "low"]), numbers, max_size=2),
)


def toml_value(v) -> str:
    """One value as a one-line TOML literal, for `--set KEY=VALUE` (tomli_w writes documents)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(str(k))} = {toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(type(v))


SMOKE_RAW = tomllib.loads(SMOKE.read_text())


def leaf_paths(node, prefix=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from leaf_paths(v, prefix + (k,))
    elif isinstance(node, list) and node:
        yield prefix
        for i, v in enumerate(node):
            yield from leaf_paths(v, prefix + (i,))
    else:
        yield prefix


PATHS = [p for p in leaf_paths(SMOKE_RAW) if p]
SECTIONS = [(s,) for s in SMOKE_RAW]


def mutated(raw: dict, edits) -> dict:
    import copy

    out = copy.deepcopy(raw)
    for kind, path, value in edits:
        parent = out
        try:
            for key in path[:-1]:
                parent = parent[key]
            last = path[-1]
            if kind == "set":
                parent[last] = value
            elif kind == "scale":  # a plausible number of another size: reaches the deeper checks
                old = parent[last]
                if isinstance(old, (int, float)) and not isinstance(old, bool):
                    parent[last] = type(old)(old * value) if isinstance(old, float) else int(round(old * value))
            elif kind == "drop":
                del parent[last]
            elif kind == "add" and isinstance(parent, dict):
                parent[f"{last}_extra"] = value
        except (KeyError, IndexError, TypeError):
            continue  # an earlier edit changed the shape: skip
    return out


NUMERIC_PATHS = [
    p
    for p in PATHS
    if isinstance(p[-1], int)
    or p[-1] in ("default", "low", "high")
    or not isinstance(SMOKE_RAW.get(p[0], {}).get(p[1], "") if len(p) == 2 else "", str)
]
factors_of_ten = st.sampled_from([1e-6, 1e-3, 0.1, 0.5, 0.9, 1.1, 2.0, 10.0, 1e3, 1e6])
edits = st.lists(
    st.one_of(
        st.tuples(st.sampled_from(["set", "set", "drop", "add"]), st.sampled_from(PATHS + SECTIONS), values),
        st.tuples(st.just("scale"), st.sampled_from(NUMERIC_PATHS), factors_of_ten),
    ),
    min_size=1,
    max_size=3,
)


# --------------------------------------------------------------------------- case fields


@given(edits)
def test_case_fields(changes):
    d = scratch()
    case = d / "case.toml"
    case.write_text(tomli_w.dumps(mutated(SMOKE_RAW, changes)))
    res = check_clean(["check", case], d)
    if res.exit_code == 0:
        # what `check` accepts must also give a job (deck, meshes, clump) without a crash
        c = load_case(case)
        try:
            jobs.job_spec(c, c.defaults(), 0)
        except InputError:
            pass


OVERRIDE_KEYS = sorted(
    set(SYMBOL_TO_NAME) | set(SYMBOL_TO_NAME.values()) | {f"{s}.{f}" for s, fields in SCHEMA.items() for f in fields}
)
override_text = st.one_of(
    texts,
    st.builds(toml_value, values),
    st.sampled_from(["", "=", "[", "[[[[[[", '"', "'", "1e400", "0x10", "{a=1}", "nan", "-inf", "1_000", "true"]),
)


@given(
    st.lists(st.tuples(st.one_of(st.sampled_from(OVERRIDE_KEYS), texts), override_text), min_size=1, max_size=2),
    st.booleans(),
)
def test_set_values(sets, with_equals):
    args = ["check", SMOKE]
    for key, value in sets:
        args += ["--set", f"{key}={value}" if with_equals else f"{key}{value}"]
    check_clean(args)


# --------------------------------------------------------------------------- --results CSVs

cells = st.one_of(numbers.map(lambda v: v if not isinstance(v, float) else float(v)), texts, st.none())
column_names = st.one_of(
    st.sampled_from(
        [
            "A",
            "C",
            "seed",
            "point",
            "repose_angle",
            "rolling_convention",
            "static_friction_pp",
            "C_coded",
            "status",
            "Unnamed: 0",
            "",
        ]
    ),
    texts,
)


@st.composite
def results_csv(draw):
    base = draw(st.sampled_from([("screen", TABLE3), ("ccd", TABLE6)]))
    frame = pd.read_csv(base[1]).astype(object)
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["cell", "cell", "cell", "column", "drop", "rename", "rows"]))
        if op == "cell" and len(frame) and len(frame.columns):
            i = draw(st.integers(0, len(frame) - 1))
            col = draw(st.sampled_from(list(frame.columns)))
            frame.loc[i, col] = draw(cells)
        elif op == "column":
            frame[draw(column_names)] = draw(cells)
        elif op == "drop" and len(frame.columns) > 1:
            frame = frame.drop(columns=[draw(st.sampled_from(list(frame.columns)))])
        elif op == "rename" and len(frame.columns):
            col = draw(st.sampled_from(list(frame.columns)))
            frame = frame.rename(columns={col: draw(column_names)})
        elif op == "rows":
            n = draw(st.integers(0, len(frame)))
            frame = frame.iloc[:n]
        frame = frame.astype(object)
    return base[0], frame


@settings(max_examples=30 if settings.default.derandomize else settings.default.max_examples)
@given(results_csv())
def test_results_files(stage_and_frame):
    stage, frame = stage_and_frame
    d = scratch()
    f = d / "results.csv"
    frame.to_csv(f, index=False)
    w = d / "w"
    args = (
        ["screen", RKB, "--workdir", w, "--results", f]
        if stage == "screen"
        else ["ccd", RKB, "--workdir", w, "--results", f]
    )
    res = check_clean(args, w)
    if res.exit_code == 2:  # a refused file writes none of the stage's results
        assert not list((w / stage).glob("*.csv")) if (w / stage).is_dir() else True


@st.composite
def results_text(draw):
    """The text of Table 6 with its structure broken: fields added or removed on a line, lines
    inserted, a byte-order mark, random bytes."""
    lines = TABLE6.read_text().splitlines()
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["field+", "field-", "line", "bytes"]))
        i = draw(st.integers(0, len(lines) - 1))
        if op == "field+":
            lines[i] += "," + draw(st.one_of(texts, numbers.map(str)))
        elif op == "field-":
            lines[i] = lines[i].rsplit(",", 1)[0]
        elif op == "line":
            lines.insert(i, draw(texts))
    data = ("\n".join(lines) + "\n").encode("utf-8", "surrogatepass")
    if draw(st.booleans()):
        data = b"\xef\xbb\xbf" + data
    return data + draw(st.binary(max_size=40))


@given(results_text())
def test_results_text(data):
    d = scratch()
    f = d / "results.csv"
    f.write_bytes(data)
    check_clean(["ccd", RKB, "--workdir", d / "w", "--results", f], d / "w")


# --------------------------------------------------------------------------- lab files

LAB_FILES = {k.name: next(p for p in sorted(LAB_EXAMPLE.glob("*.csv")) if k.pattern.match(p.stem)) for k in lab.KINDS}


@st.composite
def lab_file(draw):
    kind = draw(st.sampled_from(sorted(LAB_FILES)))
    src = LAB_FILES[kind]
    lines = src.read_text().splitlines()
    keep = draw(st.integers(1, 7))
    lines = lines[:keep] if kind != "repose" else lines[: max(keep, 8)]
    for _ in range(draw(st.integers(0, 3))):
        op = draw(st.sampled_from(["cell", "cell", "line", "blank", "header", "drop"]))
        i = draw(st.integers(0, len(lines) - 1))
        if op == "cell":
            parts = lines[i].split(",")
            j = draw(st.integers(0, len(parts) - 1))
            parts[j] = draw(st.one_of(texts, numbers.map(str), st.just("")))
            lines[i] = ",".join(parts)
        elif op == "line":
            lines.insert(i, draw(texts))
        elif op == "blank":
            lines.insert(i, "")
        elif op == "header":
            parts = lines[0].split(",")
            parts[draw(st.integers(0, len(parts) - 1))] = draw(column_names)
            lines[0] = ",".join(parts)
        elif op == "drop" and len(lines) > 1:
            del lines[i]
    name = draw(
        st.one_of(
            st.just(src.name),
            st.sampled_from(["notes.csv", "tkw_2.csv", "slip_bean.txt", "setup_b.csv", "repose_9.csv"]),
        )
    )
    return name, "\n".join(lines) + draw(st.sampled_from(["\n", "", "\n\n"]))


@given(st.lists(lab_file(), min_size=1, max_size=3), st.one_of(st.none(), finite, st.just(math.nan)))
def test_lab_files(files, spread):
    d = scratch()
    folder = d / "in"
    folder.mkdir()
    for k, (name, text) in enumerate(files):
        (folder / f"{k}_{name}" if (folder / name).exists() else folder / name).write_text(text)
    out = d / "out"
    args = ["lab", *sorted(folder.iterdir()), "--out", out]
    if spread is not None:
        args += ["--spread", repr(spread)]
    check_clean(args, out)


# --------------------------------------------------------------------------- dumps


def pile_lines(n=80, seed=0):
    rng = np.random.default_rng(seed)
    r = 2.825e-3
    x, y = rng.uniform(-0.04, 0.04, n), rng.uniform(-0.04, 0.04, n)
    z = np.maximum(r, 0.03 - 0.6 * np.hypot(x, y)) + rng.uniform(0, 0.002, n)
    head = [
        "ITEM: TIMESTEP",
        "1000",
        "ITEM: NUMBER OF ATOMS",
        str(n),
        "ITEM: BOX BOUNDS ff ff ff",
        "-0.3 0.3",
        "-0.3 0.3",
        "-0.001 0.3",
        "ITEM: ATOMS id type mol x y z vx vy vz radius",
    ]
    rows = [f"{i + 1} 1 {i // 7 + 1} {x[i]:.6g} {y[i]:.6g} {z[i]:.6g} 0 0 0 {r}" for i in range(n)]
    return head + rows


PILE = pile_lines()


@st.composite
def dump_text(draw):
    lines = list(PILE)
    if draw(st.booleans()):
        lines = lines + list(PILE)  # two snapshots
    for _ in range(draw(st.integers(0, 3))):
        op = draw(st.sampled_from(["token", "token", "cut", "line", "header", "drop"]))
        i = draw(st.integers(0, len(lines) - 1))
        if op == "token":
            parts = lines[i].split(" ")
            parts[draw(st.integers(0, len(parts) - 1))] = draw(
                st.one_of(texts.map(lambda t: t.replace("\n", "")), numbers.map(str))
            )
            lines[i] = " ".join(parts)
        elif op == "cut":
            lines = lines[: i + 1]
        elif op == "line":
            lines.insert(
                i,
                draw(
                    st.sampled_from(
                        ["ITEM: TIMESTEP", "ITEM: ATOMS", "ITEM: NUMBER OF ATOMS", "", "ITEM: BOX BOUNDS", "1 2 3"]
                    )
                ),
            )
        elif op == "header" and len(lines) > 8:
            lines[8] = "ITEM: ATOMS " + " ".join(
                draw(
                    st.lists(
                        st.sampled_from(["id", "type", "mol", "x", "y", "z", "xs", "ys", "zs", "radius", "vx"]),
                        max_size=10,
                    )
                )
            )
        elif op == "drop" and len(lines) > 1:
            del lines[i]
    return "\n".join(lines) + "\n"


@given(dump_text(), st.one_of(st.none(), numbers), st.one_of(st.none(), st.integers(-5, 5000)), st.booleans())
def test_dump_files(text, floor, views, as_json):
    d = scratch()
    f = d / "pile.dump"
    f.write_text(text)
    args = ["angle", f]
    if floor is not None:
        args += ["--floor", repr(floor) if isinstance(floor, float) else str(floor)]
    if views is not None:
        args += ["--views", str(views)]
    if as_json:
        args.append("--json")
    res = check_clean(args)
    if res.exit_code == 0 and as_json:
        json.loads(res.stdout)
