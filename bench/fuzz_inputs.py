#!/usr/bin/env python3
"""Systematic fuzzing of bad input across every rkbcal command (issue 14).

Not a test. Run from the repository root:

    .venv/bin/python bench/fuzz_inputs.py [--quick] [--jobs 2] [--only GROUP,...] [--json OUT.json]

Kinds of bad input are generated, not hand-picked, from seeds in the repository:

* case:     every table and key of cases/smoke.toml and cases/rkb.toml (plus the optional
            keys the README lists) set to a string, a bool, a list, a table, "", nan, inf,
            -inf, a negative, 0, 1e308, 1e-308, a huge integer (int fields), left out; an
            unknown key in every table; whole-file damage. Run as ``rkbcal check CASE``.
* set:      ``check cases/rkb.toml --set KEY=VALUE``: every factor symbol and one field per
            section with the same values, plus malformed syntax.
* results:  ``--results`` CSVs (tests/data/stages/table3_corrected_pa.csv for screen,
            tests/data/paper/table5.csv for ascent, table6.csv for ccd, a stage's runs.csv for
            screen): each column dropped, renamed, one cell empty / non-numeric / inf; a
            column twice; header only; empty; binary; ';' delimiter; BOM; CRLF.
* lab:      every file of cases/lab-example, the same CSV damage plus a negative and a huge
            cell per column; ``rkbcal lab DIR``.
* boundary: cases/lab-example/repose_1.csv through ``rkbcal angle --boundary``.
* dump:     a synthetic settled pile (no recorded small dump is kept under tests/data or
            docs/data, so one is generated, seeded), truncated at several byte offsets, one
            atom, zero atoms, NaN / inf coordinates, wrong headers, binary; ``rkbcal angle``.
* option:   every numeric option of every command, read from ``--help`` (INTEGER / FLOAT
            RANGE, V1,V2,..., LIMIT, SIZE): -1, 0, 1e308, a huge integer, nan, inf, text.
* path:     every path argument: nonexistent, a directory for a file and a file for a
            directory, a FIFO, /dev/null, an unreadable file (chmod 000: we run as root, so
            permission kinds cannot bite and are expected to be accepted), a path under a file.
* wfile:    files of a work directory the chain wrote (screen .. optimize), emptied, truncated
            or replaced by binary, read back by ``rkbcal report`` and the next stage.

Each kind runs in its own process with a timeout, in its own temporary directory and process
group: by default a child forked from a process that imported rkbcal once (``rkbcal.cli.main``
with the kind's argv, cwd and environment; ~20x faster than paying the imports per kind), with
``--exec`` an exec of .venv/bin/rkbcal (the verdicts agree; see --compare). No kind may
launch LIGGGHTS: ``RKBCAL_LIGGGHTS`` names a file that does not exist, so a command whose input
passed every check stops at "engine not found" (counted as *accepted*), and fake ``mpirun`` /
``sbatch`` / ``liggghts`` first on PATH record any launch (class ENGINE).

A kind is CLEAN when it exits 0 (accepted, and acceptance was right) or exits 2 with exactly one
stderr line ``rkbcal: error: ...`` naming the file, field, option or value (no traceback, no
Python warning), and leaves no ``*.tmp`` and no empty output file behind. NOT CLEAN classes:
HANG, TRACEBACK, EXIT (any other code), MULTILINE, UNNAMED, PYWARN, PARTIAL, WRONG_ACCEPT (a
physically absurd or malformed value accepted), WRONG_REFUSE (a legitimate variant, e.g. a BOM
or CRLF line ends, refused), ENGINE.

Deterministic: every random choice comes from ``random.Random(SEED)``.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import multiprocessing as mp
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import tomli_w
import tomllib

ROOT = Path(__file__).resolve().parents[1]
RKBCAL = str(ROOT / ".venv" / "bin" / "rkbcal")
SMOKE = ROOT / "cases" / "smoke.toml"
RKB = ROOT / "cases" / "rkb.toml"
LAB = ROOT / "cases" / "lab-example"
TABLE3 = ROOT / "tests" / "data" / "stages" / "table3_corrected_pa.csv"
TABLE5 = ROOT / "tests" / "data" / "paper" / "table5.csv"
TABLE6 = ROOT / "tests" / "data" / "paper" / "table6.csv"
SEED = 14
TIMEOUT = 60.0
NO_ENGINE = "fuzz-no-engine/liggghts"
CLASSES = (
    "HANG",
    "TRACEBACK",
    "EXIT",
    "MULTILINE",
    "UNNAMED",
    "PYWARN",
    "PARTIAL",
    "WRONG_ACCEPT",
    "WRONG_REFUSE",
    "ENGINE",
)


# --------------------------------------------------------------------------- kinds


@dataclass
class Kind:
    group: str
    name: str
    argv: list[str]  # after `rkbcal`; {T} is the kind's temporary directory
    expect: str = "either"  # refuse | accept | either
    hints: tuple[str, ...] = ()  # the message must name one of these
    setup: list[tuple] = field(default_factory=list)  # ("write", rel, bytes) ("tree", template, rel) ...
    mutation: str = ""  # the kind of damage, for --quick sampling and the table


class Inline(dict):
    """A table written where a scalar belongs (a marker for _prune: it is the fuzzed value)."""


BAD_VALUES = {  # mutation -> value written into the TOML
    "string": "fuzz",
    "bool": True,
    "list": [1.0, 2.0],
    "table": Inline(a=1),
    "empty": "",
    "nan": math.nan,
    "inf": math.inf,
    "-inf": -math.inf,
    "negative": None,
    "zero": None,
    "huge": 1e308,
    "tiny": 1e-308,
    "long-string": "x" * 10000,
    "newline-string": "two\nlines",
    "numeric-string": None,
}
BIG_INT = 10**20

# Optional keys the README documents that the seed cases leave out.
README_OPTIONAL = {
    "geometry": ["floor_radius"],
    "process": ["measurement_moment", "settle_ke_threshold", "fill_max_time", "settle_max_time"],
    "lab": ["tube_diameter", "tube_height", "bean_count", "fill_mass"],
}
REQUIRED = {
    "case.name",
    "bean.spheres_mm",
    "bean.density",
    "wall.poisson",
    "wall.shear_modulus",
    "wall.density",
    "geometry.cylinder_diameter",
    "geometry.cylinder_height",
    "process.bean_count",
    "process.lift_speed",
    "process.ke_threshold",
    "process.max_time",
    "case",
    "bean",
    "wall",
    "factors",
    "geometry",
    "process",
}
FACTOR_KIND = {
    "poisson_bean": "poisson",
    "youngs_modulus_bean": "youngs",
    "static_friction_pp": "friction",
    "rolling_friction_pp": "friction",
    "restitution_pp": "restitution",
    "static_friction_pw": "friction",
    "rolling_friction_pw": "friction",
    "restitution_pw": "restitution",
}
SYMBOLS = dict(zip("ABCDEFGH", FACTOR_KIND))


def sane(path: str, value, doc: dict) -> bool | None:
    """The fuzzer's own idea of a physically sane value of a case field (independent of rkbcal's
    limits): True sane, False absurd, None either. ``doc`` is the whole mutated case."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return False
    v = float(value)
    g = doc.get("geometry", {}) if isinstance(doc.get("geometry"), dict) else {}
    p = doc.get("process", {}) if isinstance(doc.get("process"), dict) else {}
    if path.startswith("factors."):
        name, key = path.split(".")[1:3]
        kind = FACTOR_KIND[name]
        ok = {"poisson": 0 < v < 0.5, "youngs": 1e5 <= v <= 1e12, "friction": 0 <= v <= 10, "restitution": 0 < v <= 1}[
            kind
        ]
        if not ok:
            return False
        body = doc["factors"][name]
        lo, hi = body.get("low"), body.get("high")
        if key in ("low", "high") and isinstance(lo, (int, float)) and isinstance(hi, (int, float)) and not lo < hi:
            return False
        return True
    if re.match(r"bean\.spheres_mm\[0\]\[[012]\]", path):
        return abs(v) <= 1000  # mm
    if path == "bean.spheres_mm[0][3]":
        return 0.01 <= v <= 1000  # mm
    ints = {
        "geometry.wall_segments": (8, 720),
        "geometry.wall_rings": (1, 200),
        "process.bean_count": (1, 10**6),
        "run.repeats": (1, 1000),
        "run.mpi_ranks": (1, 4096),
    }
    if path in ints:
        lo, hi = ints[path]
        return float(v).is_integer() and lo <= v <= hi
    table = {
        "bean.density": (100, 1e5),
        "wall.shear_modulus": (1e6, 1e12),
        "wall.density": (100, 1e5),
        "geometry.cylinder_diameter": (0.032, 10),
        "geometry.cylinder_height": (0.032, 10),
        "process.lift_speed": (1e-4, 10),
        "process.max_time": (0.01, 86400),
        "process.fill_max_time": (0.01, 86400),
        "process.check_interval": (1e-4, 86400),
        "numerics.timestep_fraction": (1e-4, 0.9999),
        "numerics.ke_log_interval": (1e-4, 86400),
        "run.timeout": (1, 1e7),
    }
    if path == "wall.poisson":  # cork's is about 0
        return None if 0 < v < 0.5 else False
    if path == "numerics.skin":  # a tiny skin rebuilds the neighbour lists every step: slow, not wrong
        return None if 0 < v <= 10 else False
    if path in table:
        lo, hi = table[path]
        return lo <= v <= hi
    if path == "geometry.floor_radius":
        if v == 0:
            return True
        d = g.get("cylinder_diameter")
        return isinstance(d, (int, float)) and d / 2 <= v <= 10
    if path == "numerics.dump_interval":
        return v == 0 or 1e-4 <= v <= 86400
    if path in ("process.hold_time", "process.settle_max_time"):
        return None if 0 <= v <= 86400 else False
    if path == "process.clearance":
        return None if 0 <= v <= 10 else False
    if path in ("process.ke_threshold", "process.settle_ke_threshold"):
        return None if 0 < v <= 1e6 else False  # a tiny threshold only disables the adaptive stop
    if path == "process.measurement_moment":
        mt = p.get("max_time")
        return isinstance(mt, (int, float)) and 0.01 <= v <= mt
    if path == "run.alpha":
        return None if 0 < v < 1 else False
    if path.startswith("lab.repose_angle"):
        return None if 0 < v < 90 else False
    if path.startswith("lab."):
        return False  # tube and fill of [lab] contradict the geometry/process values of the seeds
    return None


def walk(doc, prefix=""):
    """(path, container, key) of every table and key, lists into their first element."""
    if isinstance(doc, dict):
        items = list(doc.items())
    else:  # a list: the first row of a list of rows, every element of a short list of numbers
        items = list(enumerate(doc[:1] if doc and isinstance(doc[0], list) or len(doc) > 4 else doc))
    for k, v in items:
        path = f"{prefix}.{k}" if prefix and isinstance(doc, dict) else f"{prefix}[{k}]" if prefix else str(k)
        yield path, doc, k
        if isinstance(v, dict) or (isinstance(v, list) and v and isinstance(v[0], (list, int, float))):
            yield from walk(v, path)


def case_kinds(case: Path, rng: random.Random) -> list[Kind]:
    base = tomllib.loads(case.read_text())
    for sec, keys in README_OPTIONAL.items():
        for _k in keys:
            base.setdefault(sec, {})
    kinds = []
    cname = case.name
    paths = list(walk(base))
    # the README's optional keys the seed leaves out: set them too (not "missing")
    extra = [(f"{s}.{k}", base[s], k) for s, ks in README_OPTIONAL.items() for k in ks if k not in base[s]]
    for path, _, _ in paths + extra:
        orig = _get_path(base, path)
        is_table = isinstance(orig, dict)
        muts = list(BAD_VALUES)
        if isinstance(orig, int) and not isinstance(orig, bool) and not is_table:
            muts += ["bigint", "fraction"]
        if orig is not None:
            muts.append("missing")
        for mut in muts:
            doc = copy.deepcopy(base)
            if mut == "missing":
                _del_path(doc, path)
                value = None
            else:
                value = BAD_VALUES.get(mut)
                if mut == "negative":
                    number = isinstance(orig, (int, float)) and not isinstance(orig, bool)
                    value = -abs(orig) if number and orig else -1.0
                elif mut == "zero":
                    value = 0 if isinstance(orig, int) and not isinstance(orig, bool) else 0.0
                elif mut == "bigint":
                    value = BIG_INT
                elif mut == "fraction":
                    value = 2.5
                elif mut == "numeric-string":
                    value = str(orig if isinstance(orig, (int, float)) and not isinstance(orig, bool) else 1)
                _set_path(doc, path, value)
            _prune(doc)
            expect = _case_expect(path, mut, orig, value, doc, base)
            leaf = path.split("[")[0].split(".")[-1]
            kinds.append(
                Kind(
                    "case",
                    f"{cname} {path} {mut}",
                    ["check", "{T}/" + cname],
                    expect,
                    hints=(path.split("[")[0], leaf),
                    mutation=f"{mut}",
                    setup=[("write", cname, tomli_w.dumps(doc).encode())],
                )
            )
    for path, _, _ in [(p, c, k) for p, c, k in paths if isinstance(_get_path(base, p), dict)] + [("", None, None)]:
        doc = copy.deepcopy(base)
        target = _get_path(doc, path) if path else doc
        target["fuzz_extra"] = 1.0
        _prune(doc)
        kinds.append(
            Kind(
                "case",
                f"{cname} {path or '<top>'} unknown-key",
                ["check", "{T}/" + cname],
                "refuse",
                hints=("fuzz_extra",),
                mutation="unknown-key",
                setup=[("write", cname, tomli_w.dumps(doc).encode())],
            )
        )
    text = case.read_bytes()
    whole = {
        "empty-file": (b"", "refuse"),
        "binary": (bytes(rng.randrange(256) for _ in range(512)), "refuse"),
        "truncated-half": (text[: len(text) // 2], "refuse"),
        "bom": (b"\xef\xbb\xbf" + text, "either"),
        "crlf": (text.replace(b"\n", b"\r\n"), "accept"),
        "latin1-comment": (b"# caf\xe9\n" + text, "either"),
        "duplicate-key": (text + b'\n[case]\nname = "x"\n', "refuse"),
        "nul-bytes": (text[:200] + b"\x00\x00" + text[200:], "refuse"),
        "deep-nesting": (b"a = " + b"[" * 5000 + b"]" * 5000 + b"\n" + text, "refuse"),
    }
    for mut, (data, expect) in whole.items():
        kinds.append(
            Kind(
                "case",
                f"{cname} file {mut}",
                ["check", "{T}/" + cname],
                expect,
                hints=(cname,),
                mutation=mut,
                setup=[("write", cname, data)],
            )
        )
    return kinds


def _get_path(doc, path):
    cur = doc
    for part in re.findall(r"[^.\[\]]+", path):
        cur = cur[int(part)] if isinstance(cur, list) else cur.get(part)
        if cur is None:
            return None
    return cur


def _parent(doc, path):
    parts = re.findall(r"[^.\[\]]+", path)
    cur = doc
    for part in parts[:-1]:
        cur = cur[int(part)] if isinstance(cur, list) else cur[part]
    last = parts[-1]
    return cur, (int(last) if isinstance(cur, list) else last)


def _set_path(doc, path, value):
    cur, key = _parent(doc, path)
    cur[key] = value


def _del_path(doc, path):
    cur, key = _parent(doc, path)
    del cur[key]


def _prune(doc):
    for k in [
        k
        for k, v in doc.items()
        if isinstance(v, dict) and not isinstance(v, Inline) and not v and k in README_OPTIONAL
    ]:
        del doc[k]


def _case_expect(path, mut, orig, value, doc, base) -> str:
    leaf = path.split(".")[-1]
    if mut == "missing":
        return (
            "refuse"
            if path in REQUIRED
            or re.match(r"factors\.\w+(\.(default|low|high))?$", path)
            or path.startswith("bean.spheres_mm[0][")
            else "either"
        )  # a row less is another clump
    if isinstance(orig, dict):
        return "refuse"  # a table replaced by a value
    if path in ("case.name",):
        return {"string": "accept", "numeric-string": "accept"}.get(mut, "refuse")
    if path == "case.description":
        return "accept" if mut in ("string", "empty", "newline-string", "numeric-string", "long-string") else "refuse"
    if isinstance(orig, str) or path.startswith("contact.") or leaf in ("floor", "symbol"):
        return "refuse"  # enumerations and symbols: "fuzz" and "" are not among them
    if path == "bean.spheres_mm":
        return "refuse"
    if path == "lab.repose_angles":
        return "either" if mut == "list" else "refuse"
    if path == "bean.spheres_mm[0]":
        return "refuse"
    ok = sane(path, value, doc)
    return "either" if ok is None else "accept" if ok else "refuse"


SET_KEYS = list("ABCDEFGH") + [
    "bean.density",
    "wall.poisson",
    "geometry.cylinder_diameter",
    "process.lift_speed",
    "numerics.timestep_fraction",
    "run.repeats",
    "contact.rolling_model",
    "case.name",
    "lab.repose_angle_mean",
]
SET_LITERALS = {
    "string": '"fuzz"',
    "bool": "true",
    "list": "[1, 2]",
    "table": "{a = 1}",
    "empty": '""',
    "nan": "nan",
    "inf": "inf",
    "-inf": "-inf",
    "negative": "-1",
    "zero": "0",
    "huge": "1e308",
    "tiny": "1e-308",
    "bare-word": "abc",
}
SET_MALFORMED = {  # text -> expectation
    "C": "refuse",
    "=0.3": "refuse",
    "C=": "refuse",
    "C==0.3": "refuse",
    "C=0.3=0.4": "refuse",
    "c=0.3": "refuse",
    "Z=1": "refuse",
    "process=1": "refuse",
    "process.=1": "refuse",
    ".lift_speed=1": "refuse",
    "process.lift_speed.x=1": "refuse",
    "factors.C=0.3": "refuse",
    "C=[0.3": "refuse",
    'C="0.3': "refuse",
    "C = 0.3": "accept",
    "C=0.3 # note": "accept",
    "C=0x10": "refuse",
    "C=0_1": "refuse",
    "run.repeats=2.5": "refuse",
    "process.measurement_moment=12": "accept",
    "bean.spheres_mm=[[0,0,0,1]]": "either",
    "C=\x01": "refuse",
    "nosuch.field=1": "refuse",
    "factors.static_friction_pp.default=0.3": "either",
}


def set_kinds() -> list[Kind]:
    base = tomllib.loads(RKB.read_text())
    kinds = []
    for key in SET_KEYS:
        path = f"factors.{SYMBOLS[key]}.default" if key in SYMBOLS else key
        orig = _get_path(base, path)
        for mut, lit in SET_LITERALS.items():
            if mut == "negative" and isinstance(orig, (int, float)) and orig:
                lit = repr(-abs(orig))
            if mut == "string" and isinstance(orig, str):
                lit = '"fuzz"'
            value = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}.get(mut)
            if value is None:
                try:
                    value = tomllib.loads(f"v = {lit}")["v"]
                except tomllib.TOMLDecodeError:
                    value = lit
            doc = copy.deepcopy(base)
            _set_path(doc, path, value)
            expect = _case_expect(path, mut, orig, value, doc, base)
            if mut == "bare-word":
                expect = "accept" if key == "case.name" else "refuse"
            kinds.append(
                Kind(
                    "set",
                    f"--set {key}={lit}",
                    ["check", str(RKB), "--set", f"{key}={lit}"],
                    expect,
                    hints=(key, key.split(".")[-1], SYMBOLS.get(key, "~"), "--set"),
                    mutation=mut,
                )
            )
    for text, expect in SET_MALFORMED.items():
        kinds.append(
            Kind(
                "set",
                f"--set {text!r}",
                ["check", str(RKB), "--set", text],
                expect,
                hints=("--set", text.split("=")[0].strip() or "--set"),
                mutation="malformed",
            )
        )
    return kinds


# --------------------------------------------------------------------------- CSV damage


def parse_csv(data: bytes) -> tuple[list[str], list[list[str]]]:
    rows = [r.split(",") for r in data.decode().splitlines() if r.strip()]
    return rows[0], rows[1:]


def join_csv(header, rows) -> bytes:
    return ("\n".join(",".join(r) for r in [header, *rows]) + "\n").encode()


def _numeric_col(rows, i) -> bool:
    try:
        [float(r[i]) for r in rows if r[i] != ""]
        return any(r[i] != "" for r in rows)
    except ValueError:
        return False


def csv_mutations(data: bytes, rng: random.Random, *, extra_cells=False, text_cols=()):
    """(mutation, bytes, expectation, column) of one CSV seed."""
    header, rows = parse_csv(data)
    out = []
    row = min(len(rows) - 1, 1) if rows else 0
    for i, col in enumerate(header):
        numeric = _numeric_col(rows, i) and col not in text_cols
        h2 = header[:i] + header[i + 1 :]
        out.append(("drop-column", join_csv(h2, [r[:i] + r[i + 1 :] for r in rows]), "either", col))
        h3 = header.copy()
        h3[i] = col + "_x"
        out.append(("rename-column", join_csv(h3, rows), "refuse", col))
        cells = {"empty-cell": "", "nonnumeric-cell": "abc", "inf-cell": "inf"}
        if extra_cells:
            cells.update({"negative-cell": None, "huge-cell": "1e308"})
        for mut, cell in cells.items():
            if mut == "negative-cell":
                try:
                    v = float(rows[row][i])
                except ValueError:
                    continue
                cell = repr(-abs(v)) if v else "-1"
            r2 = [r.copy() for r in rows]
            r2[row][i] = cell
            expect = "refuse" if numeric else "either"
            out.append((mut, join_csv(header, r2), expect, col))
    if header:
        i = rng.randrange(len(header))
        out.append(
            ("duplicate-column", join_csv(header + [header[i]], [r + [r[i]] for r in rows]), "refuse", header[i])
        )
    out += [
        ("header-only", join_csv(header, []), "refuse", None),
        ("empty-file", b"", "refuse", None),
        ("binary", bytes(rng.randrange(256) for _ in range(400)), "refuse", None),
        ("semicolon-delimiter", data.replace(b",", b";"), "refuse", None),
        ("bom", b"\xef\xbb\xbf" + data, "accept", None),
        ("crlf", data.replace(b"\n", b"\r\n"), "accept", None),
        ("blank-lines", data.replace(b"\n", b"\n\n", 2), "accept", None),
        ("quoted-cells", join_csv([f'"{h}"' for h in header], [[f'"{c}"' for c in r] for r in rows]), "accept", None),
        ("trailing-comma", join_csv(header + [""], [r + [""] for r in rows]), "either", None),
        ("short-row", join_csv(header, [r[:-1] if k == row else r for k, r in enumerate(rows)]), "refuse", None),
        ("long-row", join_csv(header, [r + ["9"] if k == row else r for k, r in enumerate(rows)]), "refuse", None),
        ("latin1-cell", join_csv(header, rows).replace(b"\n", "\n# caf\xe9\n".encode("latin-1"), 1), "refuse", None),
        ("nul-byte", data[: len(data) // 2] + b"\x00" + data[len(data) // 2 :], "refuse", None),
    ]
    return out


def results_kinds(rng: random.Random, runs_csv: bytes) -> list[Kind]:
    seeds = [
        (
            "table3",
            TABLE3.read_bytes(),
            lambda f: ["screen", str(RKB), "--workdir", "{T}/W", "--results", f, "--quiet"],
            None,
        ),
        (
            "table5",
            TABLE5.read_bytes(),
            lambda f: ["ascent", "--workdir", "{T}/W", "--results", f, "--quiet"],
            "screen",
        ),
        ("table6", TABLE6.read_bytes(), lambda f: ["ccd", "--workdir", "{T}/W", "--results", f, "--quiet"], "ascent"),
        ("runs.csv", runs_csv, lambda f: ["screen", str(RKB), "--workdir", "{T}/W", "--results", f, "--quiet"], None),
    ]
    kinds = []
    for label, data, argv, template in seeds:
        for mut, blob, expect, col in csv_mutations(
            data,
            rng,
            text_cols=("status", "job_id", "message", "rolling_convention", "repose_angle_quality", "measurand"),
        ):
            if mut == "empty-cell" and col not in RESULTS_USED:
                expect = "either"  # the README's --results columns are the factors, repose_angle, seed, point
            if label == "runs.csv" and mut == "rename-column":
                expect = "refuse"
            if mut == "drop-column" and col == "repose_angle":
                expect = "refuse"
            setup = [("write", "res.csv", blob)]
            if template:
                setup.insert(0, ("tree", template, "W"))
            kinds.append(
                Kind(
                    "results",
                    f"{label} {mut}{' ' + col if col else ''}",
                    argv("{T}/res.csv"),
                    expect,
                    hints=("res.csv",) + ((col,) if col else ()),
                    setup=setup,
                    mutation=mut,
                )
            )
    return kinds


RESULTS_USED = {*"ABCDEFGH", *FACTOR_KIND, "repose_angle", "seed", "point"}
LAB_INDEX = {"test", "bean"}  # reading numbers: any value is fine
LAB_SIGNED = {"x", "y"}  # traced coordinates, mm (a point left of the axis is negative)


def lab_kinds(rng: random.Random) -> list[Kind]:
    kinds = []
    for f in sorted(LAB.glob("*.csv")):
        data = f.read_bytes()
        header, _ = parse_csv(data)
        for mut, blob, expect, col in csv_mutations(data, rng, extra_cells=True, text_cols=("side",)):
            if mut == "negative-cell":
                expect = "either" if col in LAB_INDEX | LAB_SIGNED else "refuse"
            if mut in ("empty-cell", "nonnumeric-cell", "inf-cell") and col in LAB_INDEX:
                expect = "either"
            if mut == "drop-column" and col not in LAB_INDEX:
                expect = "refuse"
            if mut == "huge-cell":
                expect = "either" if col in LAB_INDEX else "refuse"
            if mut == "rename-column" and col in LAB_INDEX:
                expect = "either"
            kinds.append(
                Kind(
                    "lab",
                    f"{f.name} {mut}{' ' + col if col else ''}",
                    ["lab", "{T}/lab", "--out", "{T}/out"],
                    expect,
                    hints=(f.name,) + ((col,) if col else ()),
                    mutation=mut,
                    setup=[("tree", str(LAB), "lab"), ("write", f"lab/{f.name}", blob)],
                )
            )
    return kinds


def boundary_kinds(rng: random.Random) -> list[Kind]:
    kinds = []
    data = (LAB / "repose_1.csv").read_bytes()
    for mut, blob, expect, col in csv_mutations(data, rng, extra_cells=True, text_cols=("side",)):
        if mut == "negative-cell":
            expect = "either"
        if mut == "drop-column":
            expect = "refuse"
        if mut == "duplicate-column":
            expect = "refuse"
        kinds.append(
            Kind(
                "boundary",
                f"repose_1.csv {mut}{' ' + col if col else ''}",
                ["angle", "--boundary", "{T}/b.csv"],
                expect,
                hints=("b.csv",) + ((col,) if col else ()),
                mutation=mut,
                setup=[("write", "b.csv", blob)],
            )
        )
    return kinds


# --------------------------------------------------------------------------- dumps

DUMP_COLUMNS = "id type mol x y z vx vy vz radius"


def pile_rows(seed: int = SEED, angle: float = 25.0, base: float = 0.06, r: float = 2.825e-3):
    """Beans of 7 spheres in a settled cone (the apex height from ``angle``), deterministic."""
    rng = random.Random(seed)
    tan = math.tan(math.radians(angle))
    height = base * tan
    rows, mol, atom = [], 0, 0
    z = r
    while z < height:
        step = 7.5e-3
        n = int(base / step) + 1
        for i in range(-n, n + 1):
            for j in range(-n, n + 1):
                x = i * step + rng.uniform(-1e-3, 1e-3)
                y = j * step + rng.uniform(-1e-3, 1e-3)
                surface = height - tan * math.hypot(x, y)
                if z + r > surface:
                    continue
                mol += 1
                phi = rng.uniform(0, math.pi)
                for k in range(-3, 4):
                    atom += 1
                    sx, sy = x + k * 1.1e-3 * math.cos(phi), y + k * 1.1e-3 * math.sin(phi)
                    rows.append(f"{atom} 1 {mol} {sx:.7g} {sy:.7g} {z + rng.uniform(0, 3e-4):.7g} 0 0 0 {r:g}")
        z += 2 * r * 0.95
    return rows


def dump_bytes(rows, timestep=1000, n=None, header=DUMP_COLUMNS, box="-0.2 0.2\n-0.2 0.2\n-0.001 0.3") -> bytes:
    n = len(rows) if n is None else n
    text = (
        f"ITEM: TIMESTEP\n{timestep}\nITEM: NUMBER OF ATOMS\n{n}\nITEM: BOX BOUNDS ff ff ff\n{box}\n"
        f"ITEM: ATOMS {header}\n" + "".join(r + "\n" for r in rows)
    )
    return text.encode()


def dump_kinds(rng: random.Random) -> list[Kind]:
    rows = pile_rows()
    good = dump_bytes(rows)
    L = len(good)

    def col(rs, c, value):
        k = DUMP_COLUMNS.split().index(c)
        out = []
        for i, r in enumerate(rs):
            t = r.split()
            if i == len(rs) // 2:
                t[k] = value
            out.append(" ".join(t))
        return out

    variants = {"valid": (good, "accept")}
    for frac in (0.0005, 0.002, 0.01, 0.25, 0.5, 0.75, 0.999):
        variants[f"truncated-at-{int(frac * L)}B"] = (good[: int(frac * L)], "refuse")
    variants["truncated-last-char"] = (good[:-2], "either")
    variants["second-snapshot-truncated"] = (good + dump_bytes(rows, 2000)[: L // 2], "accept")
    variants["first-snapshot-truncated"] = (good[: L // 2] + dump_bytes(rows, 2000), "refuse")
    variants["one-atom"] = (dump_bytes(rows[:1]), "refuse")
    variants["zero-atoms"] = (dump_bytes([]), "refuse")
    variants["nan-x"] = (dump_bytes(col(rows, "x", "nan")), "refuse")
    variants["inf-z"] = (dump_bytes(col(rows, "z", "inf")), "refuse")
    variants["nan-everywhere"] = (dump_bytes([" ".join(r.split()[:3] + ["nan"] * 7) for r in rows]), "refuse")
    variants["text-cell"] = (dump_bytes(col(rows, "y", "abc")), "refuse")
    variants["huge-coordinate"] = (dump_bytes(col(rows, "x", "1e308")), "refuse")
    variants["negative-radius"] = (dump_bytes(col(rows, "radius", "-0.002825")), "refuse")
    variants["zero-radius"] = (dump_bytes(col(rows, "radius", "0")), "refuse")
    variants["wrong-timestep-header"] = (good.replace(b"ITEM: TIMESTEP", b"ITEM: TIMESTOP"), "refuse")
    variants["no-atoms-header"] = (good.replace(b"ITEM: ATOMS", b"ITEM: ATOMZ"), "refuse")
    variants["no-x-column"] = (dump_bytes(rows, header=DUMP_COLUMNS.replace(" x ", " q ")), "refuse")
    variants["no-radius-column"] = (dump_bytes(rows, header=DUMP_COLUMNS.replace("radius", "rad")), "refuse")
    variants["duplicate-column"] = (dump_bytes(rows, header=DUMP_COLUMNS.replace(" y ", " x ")), "refuse")
    variants["atoms-count-text"] = (dump_bytes(rows, n="many"), "refuse")
    variants["atoms-count-negative"] = (dump_bytes(rows, n=-5), "refuse")
    variants["atoms-count-huge"] = (dump_bytes(rows, n=10**15), "refuse")
    variants["atoms-count-fewer"] = (dump_bytes(rows, n=len(rows) - 10), "refuse")
    variants["box-nan"] = (dump_bytes(rows, box="nan nan\n-0.2 0.2\n-0.001 0.3"), "refuse")
    variants["box-one-number"] = (dump_bytes(rows, box="-0.2\n-0.2 0.2\n-0.001 0.3"), "refuse")
    variants["timestep-text"] = (dump_bytes(rows, timestep="abc"), "refuse")
    variants["binary"] = (bytes(rng.randrange(256) for _ in range(4096)), "refuse")
    variants["binary-after-header"] = (good[:200] + bytes(rng.randrange(256) for _ in range(4096)), "refuse")
    variants["crlf"] = (good.replace(b"\n", b"\r\n"), "accept")
    variants["short-row"] = (
        dump_bytes([r if i != 5 else " ".join(r.split()[:6]) for i, r in enumerate(rows)]),
        "refuse",
    )
    variants["long-row"] = (dump_bytes([r if i != 5 else r + " 7" for i, r in enumerate(rows)]), "refuse")
    variants["one-sphere-below-floor"] = (dump_bytes(col(rows, "z", "-1")), "either")
    variants["all-spheres-below-floor"] = (
        dump_bytes([" ".join(t[:5] + [repr(float(t[5]) - 1.0)] + t[6:]) for t in (r.split() for r in rows)]),
        "refuse",
    )
    variants["scaled-xs-ys-zs"] = (dump_bytes(rows, header=DUMP_COLUMNS.replace("x y z", "xs ys zs")), "either")
    import gzip

    kinds = []
    for mut, (blob, expect) in variants.items():
        kinds.append(
            Kind(
                "dump",
                f"pile.dump {mut}",
                ["angle", "{T}/pile.dump"],
                expect,
                hints=("pile.dump",),
                mutation=mut,
                setup=[("write", "pile.dump", blob)],
            )
        )
    gz = gzip.compress(good, mtime=0)
    for mut, (blob, expect) in {
        "gzip": (gz, "accept"),
        "gzip-truncated": (gz[: len(gz) // 2], "refuse"),
        "gzip-name-plain-text": (good, "refuse"),
        "gzip-garbage": (b"\x1f\x8b" + gz[10:200], "refuse"),
        "gzip-empty": (gzip.compress(b"", mtime=0), "refuse"),
    }.items():
        kinds.append(
            Kind(
                "dump",
                f"pile.dump.gz {mut}",
                ["angle", "{T}/pile.dump.gz"],
                expect,
                hints=("pile.dump.gz",),
                mutation=mut,
                setup=[("write", "pile.dump.gz", blob)],
            )
        )
    return kinds


# --------------------------------------------------------------------------- options

NUMERIC_METAVARS = ("INTEGER RANGE", "FLOAT RANGE", "INTEGER", "FLOAT", "V1,V2,...", "LIMIT", "SIZE", "C,D")
FACTOR_LIST_VALUES = {
    "empty": ("", "refuse"),
    "unknown": ("Z", "refuse"),
    "twice": ("C,C", "refuse"),
    "empty-item": ("C,,D", "either"),
    "lower-case": ("c,d", "either"),
    "comma": (",", "refuse"),
    "nine": ("A,B,C,D,E,F,G,H,I", "refuse"),
    "by-name": ("static_friction_pp", "either"),
    "spaces": (" C , D ", "either"),
    "number": ("1", "refuse"),
}
OPTION_VALUES = {
    "negative": "-1",
    "zero": "0",
    "huge": "1e308",
    "bigint": str(BIG_INT),
    "nan": "nan",
    "inf": "inf",
    "text": "abc",
}
ZERO_OK = {"--floor", "--initial", "--retries", "--seed", "--design-seed", "--center-points"}
NEG_OK = {"--floor"}


def command_bases() -> dict[str, tuple[list[str], str | None]]:
    """A valid invocation of each command that does not simulate (or stops at the missing engine),
    and the work-directory template it needs."""
    return {
        "check": (["check", str(SMOKE)], None),
        "angle": (["angle", "{T}/pile.dump"], None),
        "run": (["run", str(SMOKE), "--workdir", "{T}/W"], None),
        "lab": (["lab", str(LAB), "--out", "{T}/out"], None),
        "study": (["study", str(SMOKE), "--workdir", "{T}/W", "--quiet"], None),
        "screen": (["screen", str(RKB), "--workdir", "{T}/W", "--results", str(TABLE3), "--quiet"], None),
        "ascent": (["ascent", "--workdir", "{T}/W", "--results", str(TABLE5), "--quiet"], "screen"),
        "ccd": (["ccd", "--workdir", "{T}/W", "--results", str(TABLE6), "--quiet"], "ascent"),
        "optimize": (["optimize", "--workdir", "{T}/W", "--optimizer-seeds", "1", "--iterations", "200"], "ccd"),
        "validate": (["validate", "--workdir", "{T}/W", "--quiet", "--no-render"], "optimize"),
        "calibrate": (["calibrate", str(SMOKE), "--workdir", "{T}/W", "--quiet"], None),
        "full-run": (["full-run", str(SMOKE), "--workdir", "{T}/W", "--quiet", "--preset", "smoke"], None),
        "report": (["report", "--workdir", "{T}/W"], "optimize"),
    }


def list_commands() -> list[str]:
    text = subprocess.run([RKBCAL, "--help"], capture_output=True, text=True).stdout
    part = text.split("Commands:", 1)[1]
    return [m.group(1) for m in re.finditer(r"^\s{2}([\w-]+)\s", part, re.M)]


_HELP: dict[str, str] = {}


def help_text(cmd: str) -> str:
    if cmd not in _HELP:
        _HELP[cmd] = subprocess.run(
            [RKBCAL, cmd, "--help"], capture_output=True, text=True, env={**os.environ, "COLUMNS": "200"}
        ).stdout
    return _HELP[cmd]


def generic_base(cmd: str) -> list[str]:
    """A command the fuzzer has no base for: CASE if its usage takes one, its required options
    at their lower bound, a fresh work directory."""
    text = help_text(cmd)
    usage = text.splitlines()[0] if text else ""
    argv = [cmd] + ([str(SMOKE)] if "CASE" in usage else [])
    blocks = re.split(r"^(?=\s{2}--)", text, flags=re.M)[1:]
    for block in blocks:
        m = re.match(r"\s{2}(--[\w-]+)", block)
        req = re.search(r"\[([^\]]*required[^\]]*)\]", " ".join(block.split()))
        if m and req:
            lo = re.search(r"(\d+)<=x", req.group(1))
            argv += [m.group(1), lo.group(1) if lo else "1"]
    if "--workdir" in text:
        argv += ["--workdir", "{T}/W"]
    if "--quiet" in text:
        argv.append("--quiet")
    return argv


def numeric_options(cmd: str) -> list[tuple[str, str]]:
    text = help_text(cmd)
    out = []
    for m in re.finditer(r"^\s{2}(--[\w-]+) (.+?)(?:\s{2,}|$)", text, re.M):
        meta = m.group(2).strip()
        if meta in NUMERIC_METAVARS:
            out.append((m.group(1), meta))
    return out


def option_kinds() -> list[Kind]:
    bases = command_bases()
    kinds = []
    for cmd in list_commands():
        argv, template = bases.get(cmd) or (generic_base(cmd), None)
        setup = [("tree", template, "W")] if template else []
        if cmd == "angle":
            setup.append(("write", "pile.dump", dump_bytes(pile_rows())))
        for opt, meta in numeric_options(cmd):
            extra = ["--backend", "slurm"] if meta in ("LIMIT", "SIZE") else []
            values = dict(OPTION_VALUES)
            if meta == "V1,V2,...":
                values.update({"empty-item": "0.01,,0.02", "semicolons": "0.01;0.02", "one-speed": "0.01"})
            if "INTEGER" not in meta:
                values.pop("bigint")
            else:
                values.update({"fraction": "2.5", "padded": " 3", "plus-sign": "+3", "hex": "0x10"})
            if meta == "C,D":
                values = {k: v for k, (v, _) in FACTOR_LIST_VALUES.items()}
            for mut, val in values.items():
                expect = "refuse"
                if mut == "zero" and opt in ZERO_OK or mut == "negative" and opt in NEG_OK:
                    expect = "either"
                if mut == "one-speed":
                    expect = "either"
                if mut in ("padded", "plus-sign"):
                    expect = "either"  # click's int() takes " 3" and "+3"
                if meta == "C,D":
                    expect = FACTOR_LIST_VALUES[mut][1]
                if meta in ("LIMIT", "SIZE") and mut in ("bigint", "zero"):
                    expect = "either"  # SLURM: --time=0 is no limit, --mem=0 the whole node
                if mut == "empty-item":
                    expect = "either"  # "0.01,,0.02": an empty item is skipped
                args = [*argv, *extra, f"{opt}={val}"]
                files = tuple(Path(a).name for a in argv if a.startswith("{T}/") and "." in Path(a).name)
                kinds.append(
                    Kind(
                        "option",
                        f"{cmd} {opt} {val}",
                        args,
                        expect,
                        hints=(opt, val) + files,
                        setup=list(setup),
                        mutation=mut,
                    )
                )
    return kinds


# --------------------------------------------------------------------------- paths


def path_kinds() -> list[Kind]:
    bases = command_bases()
    kinds = []
    smoke = SMOKE.read_bytes()

    def add(cmd, label, argv, expect, setup, template=None, hints=()):
        s = ([("tree", template, "W")] if template else []) + setup
        kinds.append(
            Kind(
                "path", f"{cmd} {label}", argv, expect, hints=hints or ("{T}",), setup=s, mutation=label.split(" ")[-1]
            )
        )

    file_damage = {  # label -> (path as given, setup, expectation)
        "nonexistent": ("{T}/nope.x", [], "refuse"),
        "directory": ("{T}/adir", [("mkdir", "adir")], "refuse"),
        "under-a-file": ("{T}/afile/x.x", [("write", "afile", b"x")], "refuse"),
        "fifo": ("{T}/fifo", [("fifo", "fifo")], "refuse"),
        "dev-null": ("/dev/null", [], "refuse"),
        "name-too-long": ("{T}/" + "n" * 300 + ".x", [], "refuse"),
        "symlink-loop": ("{T}/loop", [("symlink", "loop", "loop")], "refuse"),
        "dangling-symlink": ("{T}/dangling", [("symlink", "nowhere", "dangling")], "refuse"),
    }

    def file_kinds(cmd, make_argv, good_rel, good_blob, template=None):
        for label, (p, setup, expect) in file_damage.items():
            add(cmd, label, make_argv(p), expect, setup, template, hints=(p.replace("{T}/", "")[:40], p))
        # unreadable: root reads it anyway, so the command is expected to accept it
        add(
            cmd,
            "chmod-000",
            make_argv("{T}/" + good_rel),
            "either" if os.geteuid() == 0 else "refuse",
            [("write", good_rel, good_blob), ("chmod", good_rel, 0)],
            template,
            hints=(good_rel,),
        )

    file_kinds("check", lambda p: ["check", p], "c.toml", smoke)
    file_kinds("run", lambda p: ["run", p, "--workdir", "{T}/W"], "c.toml", smoke)
    file_kinds("angle", lambda p: ["angle", p], "pile.dump", dump_bytes(pile_rows()))
    file_kinds("angle --boundary", lambda p: ["angle", "--boundary", p], "b.csv", (LAB / "repose_1.csv").read_bytes())
    file_kinds(
        "screen --results",
        lambda p: ["screen", str(RKB), "--workdir", "{T}/W", "--results", p, "--quiet"],
        "r.csv",
        TABLE3.read_bytes(),
    )
    file_kinds(
        "ccd CASE",
        lambda p: ["ccd", p, "--workdir", "{T}/W", "--results", str(TABLE6), "--quiet"],
        "c.toml",
        RKB.read_bytes(),
    )
    file_kinds(
        "lab FILE", lambda p: ["lab", p, "--out", "{T}/out"], "slip_bean.csv", (LAB / "slip_bean.csv").read_bytes()
    )
    # directories given where rkbcal writes or reads a folder
    dir_damage = {
        "is-a-file": ("{T}/afile", [("write", "afile", b"x")], "refuse"),
        "under-a-file": ("{T}/afile/sub", [("write", "afile", b"x")], "refuse"),
        "in-proc": ("/proc/fuzz-rkbcal", [], "refuse"),
        "name-too-long": ("{T}/" + "w" * 300, [], "refuse"),
        "symlink-loop": ("{T}/loop", [("symlink", "loop", "loop")], "refuse"),
        "chmod-000-dir": (
            "{T}/locked",
            [("mkdir", "locked"), ("chmod", "locked", 0)],
            "either" if os.geteuid() == 0 else "refuse",
        ),
    }
    for cmd in list_commands():
        argv, template = bases.get(cmd) or (generic_base(cmd), None)
        if "--workdir" not in argv:
            continue
        i = argv.index("--workdir")
        for label, (p, setup, expect) in dir_damage.items():
            a = argv.copy()
            a[i + 1] = p
            add(cmd, f"--workdir {label}", a, expect, setup, None, hints=(p.replace("{T}/", "")[:40], p, "workdir"))
        # an existing W whose case.toml / jobs are of the wrong kind
        for label, setup in {
            "case.toml-is-dir": [("mkdir", "W/case.toml")],
            "jobs-is-file": [("write", "W/jobs", b"x")],
        }.items():
            add(cmd, f"--workdir {label}", argv, "refuse", setup, template, hints=("case.toml", "jobs", "W"))
    for label, (p, setup, expect) in dir_damage.items():
        add(
            "report --out",
            label,
            ["report", "--workdir", "{T}/W", "--out", p],
            expect,
            setup,
            "optimize",
            hints=(p.replace("{T}/", "")[:40], p, "--out"),
        )
        add(
            "lab --out",
            label,
            ["lab", str(LAB), "--out", p],
            expect,
            setup,
            hints=(p.replace("{T}/", "")[:40], p, "--out"),
        )
    add("lab", "empty-dir", ["lab", "{T}/adir"], "refuse", [("mkdir", "adir")], hints=("adir",))
    add(
        "lab",
        "dir-of-non-csv",
        ["lab", "{T}/adir"],
        "refuse",
        [("mkdir", "adir"), ("write", "adir/x.txt", b"1")],
        hints=("adir",),
    )
    add(
        "lab",
        "unknown-csv-name",
        ["lab", "{T}/zz.csv"],
        "refuse",
        [("write", "zz.csv", b"a,b\n1,2\n")],
        hints=("zz.csv",),
    )
    add("report", "empty-workdir", ["report", "--workdir", "{T}/adir"], "either", [("mkdir", "adir")], hints=("adir",))
    add("report", "nonexistent-workdir", ["report", "--workdir", "{T}/nope"], "refuse", [], hints=("nope",))
    add(
        "report --out",
        "html-is-dir",
        ["report", "--workdir", "{T}/W", "--out", "{T}/r.html"],
        "either",
        [("mkdir", "r.html")],
        "optimize",
        hints=("r.html",),
    )
    add(
        "full-run --lab",
        "not-lab",
        ["full-run", str(SMOKE), "--workdir", "{T}/W", "--lab", "{T}/x.txt"],
        "refuse",
        [("write", "x.txt", b"hello")],
        hints=("x.txt",),
    )
    add("optimize", "no-ccd", ["optimize", "--workdir", "{T}/W"], "refuse", [], "ascent", hints=("model.json", "ccd"))
    add(
        "validate",
        "no-optimize",
        ["validate", "--workdir", "{T}/W"],
        "refuse",
        [],
        "ccd",
        hints=("summary.csv", "optimize"),
    )
    add(
        "ascent",
        "no-screen",
        ["ascent", str(RKB), "--workdir", "{T}/W"],
        "refuse",
        [],
        None,
        hints=("screen", "significant"),
    )
    return kinds


def wfile_kinds(templates: dict[str, Path], rng: random.Random) -> list[Kind]:
    """Files of a finished chain (W after optimize), damaged, read by report and the next stage."""
    w = templates["optimize"]
    consumers = {
        "screen": ["ascent", "--workdir", "{T}/W", "--results", str(TABLE5), "--quiet"],
        "ascent": ["ccd", "--workdir", "{T}/W", "--quiet", "--results", str(TABLE6)],
        "ccd": ["optimize", "--workdir", "{T}/W", "--optimizer-seeds", "1", "--iterations", "100"],
        "optimize": ["validate", "--workdir", "{T}/W", "--quiet", "--no-render"],
    }
    kinds = []
    files = sorted(
        p.relative_to(w)
        for p in w.rglob("*")
        if p.is_file() and (p.suffix in (".csv", ".json", ".toml") or p.name == ".rkbcal.lock")
    )
    for rel in files:
        data = (w / rel).read_bytes()
        damage = {
            "empty": b"",
            "truncated": data[: len(data) // 2],
            "binary": bytes(rng.randrange(256) for _ in range(300)),
        }
        users = [["report", "--workdir", "{T}/W"]]
        stage = rel.parts[0] if len(rel.parts) > 1 else None
        if stage in consumers:
            users.append(consumers[stage])
        for mut, blob in damage.items():
            for argv in users:
                kinds.append(
                    Kind(
                        "wfile",
                        f"W/{rel} {mut} -> {argv[0]}",
                        argv,
                        "either",
                        hints=(rel.name, str(rel), stage or rel.name),
                        mutation=mut,
                        setup=[("tree", "optimize", "W"), ("write", f"W/{rel}", blob)],
                    )
                )
    return kinds


# --------------------------------------------------------------------------- running

_TEMPLATES: dict[str, Path] = {}
_FAKEBIN: Path | None = None
_MARK: Path | None = None


def env_for(root: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("RKBCAL_", "SLURM_"))}
    env.update(
        {
            "RKBCAL_LIGGGHTS": str(root / NO_ENGINE),
            "PATH": f"{root / 'fakebin'}:{env.get('PATH', '')}",
            "PYTHONWARNINGS": "default",
            "MPLBACKEND": "Agg",
            "COLUMNS": "200",
            "LC_ALL": "C.UTF-8",
            "OPENBLAS_NUM_THREADS": "1",
            "OMP_NUM_THREADS": "1",
        }
    )
    return env


def make_fakebin(root: Path) -> None:
    fb = root / "fakebin"
    fb.mkdir(exist_ok=True)
    for name in ("liggghts", "lmp_auto", "mpirun", "mpiexec", "sbatch", "srun", "squeue", "scancel", "sacct", "sinfo"):
        mark = "SLURM_CALLED" if name.startswith("s") else "ENGINE_LAUNCHED"
        p = fb / name
        p.write_text(f'#!/bin/sh\necho "$0 $*" >> {root / mark}\necho fuzz-fake-{name} >&2\nexit 1\n')
        p.chmod(0o755)


def build_templates(root: Path) -> dict[str, Path]:
    """W after screen, ascent, ccd and optimize on the paper's tables (no simulation)."""
    env = env_for(root)
    steps = [
        ("screen", ["screen", str(RKB), "--results", str(TABLE3), "--quiet"]),
        ("ascent", ["ascent", "--results", str(TABLE5), "--quiet"]),
        ("ccd", ["ccd", "--results", str(TABLE6), "--quiet"]),
        ("optimize", ["optimize", "--optimizer-seeds", "1", "--iterations", "200"]),
    ]
    w = root / "templates" / "W"
    out = {}
    for name, argv in steps:
        r = subprocess.run([RKBCAL, *argv, "--workdir", str(w)], capture_output=True, text=True, env=env, timeout=300)
        if r.returncode != 0:
            raise SystemExit(f"template {name} failed: {r.stderr.strip()[-2000:]}")
        dest = root / "templates" / name
        shutil.copytree(w, dest, symlinks=True)
        out[name] = dest
    return out


def _apply(setup, T: Path) -> None:
    for op in setup:
        if op[0] == "tree":
            src = _TEMPLATES.get(op[1]) or Path(op[1])
            shutil.copytree(src, T / op[2], symlinks=True)
        elif op[0] == "write":
            p = T / op[1]
            p.parent.mkdir(parents=True, exist_ok=True)
            if p.is_dir():
                shutil.rmtree(p)
            p.write_bytes(op[2])
        elif op[0] == "mkdir":
            p = T / op[1]
            if p.is_file():
                p.unlink()
            p.mkdir(parents=True, exist_ok=True)
        elif op[0] == "chmod":
            os.chmod(T / op[1], op[2])
        elif op[0] == "fifo":
            os.mkfifo(T / op[1])
        elif op[0] == "symlink":
            os.symlink(op[1], T / op[2])


def _snapshot(T: Path) -> dict[str, int]:
    out = {}
    for dirpath, dirnames, filenames in os.walk(T):
        for n in filenames + [d for d in dirnames if d.endswith(".tmp")]:
            p = Path(dirpath) / n
            try:
                out[str(p.relative_to(T))] = p.lstat().st_size if not p.is_dir() else -1
            except OSError:
                pass
    return out


def preload() -> bool:
    """Import rkbcal and everything its commands import lazily, once, so that each kind runs in a
    forked child (its own process, cwd, environment, process group and timeout) without paying
    ~2 s of imports. False when rkbcal cannot be imported here (then kinds are exec'd)."""
    os.environ.update({"MPLBACKEND": "Agg", "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"})
    try:
        import click

        import rkbcal.cli as cli
    except Exception:  # noqa: BLE001 -- whatever it is, the exec mode shows it per kind
        return False
    import importlib
    import pkgutil

    import rkbcal
    import rkbcal.stages

    cli.main.list_commands(click.Context(cli.main))  # loads every lazy command module
    for pkg in (rkbcal, rkbcal.stages):
        for info in pkgutil.iter_modules(pkg.__path__, pkg.__name__ + "."):
            try:
                importlib.import_module(info.name)
            except Exception:  # noqa: BLE001 -- a module mid-edit: the kind that needs it will show it
                pass
    try:
        import matplotlib.pyplot  # noqa: F401
    except Exception:  # noqa: BLE001
        pass
    return True


def _child(argv: list[str], T: Path, env: dict, out_path: Path, err_path: Path) -> None:
    """In the forked child: become `rkbcal ARGV` run in T with env; never returns."""
    code = 1
    try:
        os.setsid()
        for sig in (signal.SIGTERM, signal.SIGHUP, signal.SIGPIPE):
            signal.signal(sig, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        os.chdir(T)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.dup2(os.open(out_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644), 1)
        os.dup2(os.open(err_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644), 2)
        os.environ.clear()
        os.environ.update(env)
        import warnings

        warnings.resetwarnings()
        warnings.simplefilter("default")  # as PYTHONWARNINGS=default
        sys.argv = ["rkbcal", *argv]
        try:
            from rkbcal.cli import main as rkbcal_main

            rkbcal_main.main(args=argv, prog_name="rkbcal")
            code = 0
        except SystemExit as exc:
            if exc.code is None:
                code = 0
            elif isinstance(exc.code, int):
                code = exc.code
            else:
                print(exc.code, file=sys.stderr)
                code = 1
        except BaseException:  # noqa: BLE001 -- as the interpreter does: traceback, exit code 1
            import traceback

            traceback.print_exc()
            code = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def _run_forked(argv, T, env, timeout, io_dir: Path) -> tuple[int, str, str, bool]:
    out_path, err_path = io_dir / "out", io_dir / "err"
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:
        _child(argv, T, env, out_path, err_path)
    deadline = time.monotonic() + timeout
    hung = False
    while True:
        wpid, status = os.waitpid(pid, os.WNOHANG)
        if wpid:
            break
        if time.monotonic() > deadline:
            hung = True
            try:
                os.killpg(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            _, status = os.waitpid(pid, 0)
            break
        time.sleep(0.005)
    try:  # whatever the child left running in its session (it should be nothing)
        os.killpg(pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    rc = os.waitstatus_to_exitcode(status)
    return rc, out_path.read_bytes().decode(errors="replace"), err_path.read_bytes().decode(errors="replace"), hung


def _run_exec(argv, T, env, timeout) -> tuple[int, str, str, bool]:
    proc = subprocess.Popen(
        [RKBCAL, *argv],
        cwd=T,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    try:
        out, err = proc.communicate(timeout=timeout)
        hung = False
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        hung = True
    return proc.returncode, out.decode(errors="replace"), err.decode(errors="replace"), hung


def run_kind(args) -> dict:
    kind, root, timeout, forked = args
    T = Path(tempfile.mkdtemp(prefix="k", dir=root / "runs"))
    io_dir = Path(tempfile.mkdtemp(prefix="io", dir=root / "io"))
    try:
        _apply(kind.setup, T)
        before = _snapshot(T)
        argv = [a.replace("{T}", str(T)) for a in kind.argv]
        mark = root / "ENGINE_LAUNCHED"
        mark_before = mark.stat().st_size if mark.exists() else 0
        slurm = root / "SLURM_CALLED"
        slurm_before = slurm.stat().st_size if slurm.exists() else 0
        t0 = time.monotonic()
        env = env_for(root)
        rc, out, err, hung = _run_forked(argv, T, env, timeout, io_dir) if forked else _run_exec(argv, T, env, timeout)
        dt = time.monotonic() - t0
        after = _snapshot(T)
        launched = (mark.stat().st_size if mark.exists() else 0) > mark_before
        slurm_called = (slurm.stat().st_size if slurm.exists() else 0) > slurm_before
        verdict = judge(kind, rc, out, err, hung, launched, before, after, str(T), slurm_called)
        verdict.update(seconds=round(dt, 2))
        return verdict
    finally:
        for dirpath, dirnames, _ in os.walk(T):
            for d in dirnames:
                try:
                    os.chmod(Path(dirpath) / d, 0o700)
                except OSError:
                    pass
        shutil.rmtree(T, ignore_errors=True)
        shutil.rmtree(io_dir, ignore_errors=True)


WARNING_RE = re.compile(r"\b\w*Warning: ")


def judge(kind, rc, out, err, hung, launched, before, after, T, slurm_called=False) -> dict:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    engine = NO_ENGINE in err or slurm_called  # the input passed every check: the run would start here
    classes = []
    if launched:
        classes.append("ENGINE")
    if hung:
        classes.append("HANG")
    elif "Traceback (most recent call last)" in out + err:
        classes.append("TRACEBACK")
    elif rc not in (0, 2):
        classes.append("EXIT")
    if any(WARNING_RE.search(ln) and not ln.startswith("rkbcal: warning:") for ln in lines):
        classes.append("PYWARN")
    accepted = rc == 0 or (rc == 2 and engine)
    if rc == 2 and not engine and not hung:
        if len(lines) != 1 or not lines[0].startswith("rkbcal: error: "):
            classes.append("MULTILINE")
        else:
            line = lines[0]
            hints = [h.replace("{T}", T).replace("{T}/", "") for h in kind.hints]
            if not any(h and h in line for h in hints) or "np.float64" in line or "np.int64" in line:
                classes.append("UNNAMED")
    if accepted and kind.expect == "refuse" and not hung:
        classes.append("WRONG_ACCEPT")
    if rc == 2 and not engine and kind.expect == "accept":
        classes.append("WRONG_REFUSE")
    new = {k: v for k, v in after.items() if k not in before}
    tmps = [k for k in after if k.endswith(".tmp")]
    empties = [k for k, v in new.items() if v == 0 and not k.endswith((".rkbcal.lock", "stage.log"))]
    if tmps or (rc != 0 and empties):
        classes.append("PARTIAL")
    return {
        "group": kind.group,
        "name": kind.name,
        "mutation": kind.mutation,
        "expect": kind.expect,
        "rc": rc,
        "accepted": accepted,
        "engine": engine,
        "classes": classes,
        "stderr": "\n".join(lines[-6:])[:1500].replace(T, "{T}"),
        "tmp": tmps[:5],
        "empty": empties[:5],
    }


def quick_sample(kinds: list[Kind], rng: random.Random, fraction: float = 0.12) -> list[Kind]:
    """Every (group, mutation) once, plus a seeded sample of the rest."""
    seen, out = set(), []
    for k in kinds:
        key = (k.group, k.mutation)
        if key not in seen or rng.random() < fraction:
            seen.add(key)
            out.append(k)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="every kind of damage once plus a seeded sample")
    ap.add_argument("--jobs", type=int, default=2, help="parallel kinds (at most 2)")
    ap.add_argument(
        "--only", default=None, help="comma-separated groups (case,set,results,lab,boundary,dump,option,path,wfile)"
    )
    ap.add_argument("--json", default=None, help="write every verdict to this file")
    ap.add_argument("--timeout", type=float, default=TIMEOUT)
    ap.add_argument("--list", action="store_true", help="list the kinds and exit")
    ap.add_argument("--show", type=int, default=400, help="not-clean kinds to print")
    ap.add_argument(
        "--exec",
        dest="exec_mode",
        action="store_true",
        help="exec .venv/bin/rkbcal for every kind (slow: ~2 s of imports each) instead of forking "
        "a child of a process that imported rkbcal once",
    )
    ap.add_argument(
        "--compare",
        action="store_true",
        help="run the kinds both forked and exec'd and list the kinds whose verdicts differ",
    )
    a = ap.parse_args()
    jobs = max(1, min(2, a.jobs))
    rng = random.Random(SEED)
    t0 = time.monotonic()
    root = Path(tempfile.mkdtemp(prefix="rkbcal-fuzz-"))
    (root / "runs").mkdir()
    (root / "io").mkdir()
    make_fakebin(root)
    global _TEMPLATES
    try:
        _TEMPLATES = build_templates(root)
        runs_csv = (_TEMPLATES["screen"] / "screen" / "runs.csv").read_bytes()
        groups = {
            "case": lambda: case_kinds(SMOKE, rng) + case_kinds(RKB, rng),
            "set": set_kinds,
            "results": lambda: results_kinds(rng, runs_csv),
            "lab": lambda: lab_kinds(rng),
            "boundary": lambda: boundary_kinds(rng),
            "dump": lambda: dump_kinds(rng),
            "option": option_kinds,
            "path": path_kinds,
            "wfile": lambda: wfile_kinds(_TEMPLATES, rng),
        }
        wanted = a.only.split(",") if a.only else list(groups)
        kinds = [k for g in wanted for k in groups[g]()]
        names = Counter(k.name for k in kinds)
        dup = [n for n, c in names.items() if c > 1]
        for k in kinds:  # names must be unique (they key the before/after comparison)
            if k.name in dup:
                names[k.name] -= 1
                k.name += f" #{names[k.name]}"
        if a.quick:
            kinds = quick_sample(kinds, random.Random(SEED + 1))
        if a.list:
            for k in kinds:
                print(f"{k.group:<9} {k.expect:<7} {k.name}")
            print(f"{len(kinds)} kinds")
            return 0
        forked = not a.exec_mode and preload()
        print(
            f"fuzz: {len(kinds)} kinds, {jobs} worker(s), timeout {a.timeout:g} s, "
            f"{'forked children' if forked else 'exec'}, root {root}",
            file=sys.stderr,
        )
        results = []
        ctx = mp.get_context("fork")
        with ctx.Pool(jobs) as pool:
            for i, r in enumerate(pool.imap(run_kind, [(k, root, a.timeout, forked) for k in kinds], chunksize=1)):
                results.append(r)
                if (i + 1) % 250 == 0:
                    print(f"  {i + 1}/{len(kinds)} ({time.monotonic() - t0:.0f} s)", file=sys.stderr)
        if a.compare and forked:
            with ctx.Pool(jobs) as pool:
                execd = pool.map(run_kind, [(k, root, a.timeout, False) for k in kinds], chunksize=1)

            def verdict(r):
                return r["rc"], sorted(r["classes"]), r["accepted"]

            differ = [(f, e) for f, e in zip(results, execd) if verdict(f) != verdict(e)]
            for f, e in differ:
                print(f"DIFFER {f['name']}: forked rc {f['rc']} {f['classes']} / exec rc {e['rc']} {e['classes']}")
            print(f"compare: {len(kinds) - len(differ)} of {len(kinds)} kinds agree forked vs exec")
        if a.json:
            Path(a.json).write_text(json.dumps(results, indent=1) + "\n")
        report(results, time.monotonic() - t0, a.show)
        return 0 if all(not r["classes"] for r in results) else 1
    finally:
        shutil.rmtree(root, ignore_errors=True)


def report(results, seconds, show) -> None:
    by_group = defaultdict(list)
    for r in results:
        by_group[r["group"]].append(r)
    print(f"{'group':<9} {'tried':>6} {'clean':>6} {'accepted':>8} {'refused':>7}  not clean by class")
    for g, rs in by_group.items():
        bad = Counter(c for r in rs for c in set(r["classes"]))
        clean = sum(not r["classes"] for r in rs)
        acc = sum(r["accepted"] for r in rs)
        cls = ", ".join(f"{c} {bad[c]}" for c in CLASSES if bad[c]) or "-"
        print(f"{g:<9} {len(rs):>6} {clean:>6} {acc:>8} {len(rs) - acc:>7}  {cls}")
    total = len(results)
    clean = sum(not r["classes"] for r in results)
    bad = Counter(c for r in results for c in set(r["classes"]))
    print(f"{'total':<9} {total:>6} {clean:>6}")
    print(
        f"kinds tried {total}, clean {clean}, not clean {total - clean} "
        f"({', '.join(f'{c} {bad[c]}' for c in CLASSES if bad[c]) or 'none'}); {seconds:.0f} s"
    )
    shown = 0
    for r in results:
        if r["classes"] and shown < show:
            shown += 1
            last = r["stderr"].splitlines()[-1] if r["stderr"] else ""
            print(
                f"NOT CLEAN [{','.join(r['classes'])}] {r['group']}: {r['name']} (expect {r['expect']}, rc "
                f"{r['rc']}): {last[:240]}"
            )


if __name__ == "__main__":
    sys.exit(main())
