#!/usr/bin/env python3
"""Systematic fuzzing of bad input across every rkbcal command (issue 14).

Not a test. Run from the repository root:

    .venv/bin/python bench/fuzz_inputs.py [--quick] [--jobs 2] [--only GROUP,...] [--match REGEX] [--json OUT.json]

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
* experiment: the case section ``[experiment]`` of both seeds: ``kind`` (``"rcm"``, unknown kinds,
            module paths, case and white-space variants, wrong types), unknown fields, the section
            as a value or twice; ``--set experiment.kind=...``. Run as ``rkbcal check CASE``.
* bulk:     ``[lab] bulk_densities`` (every element and the list as a whole) and
            ``bulk_density_mean`` with the case kinds' values, against ``bean.density`` and
            ``readings_source = "published-mean"`` (cases/rkb.toml); ``--set`` of both.
* labbulk:  cases/lab-example/bulk_density.csv through ``rkbcal lab``: its other column names
            (volume_cm3, volume_l), units mixed up, zero and subnormal cells, name variants.
* response: ``--response NAME`` of ``screen`` and ``ccd`` (on the paper's tables, and on the same
            tables with a seeded bulk_density column): the two responses, unknown names, empty,
            odd characters, a reading's name; a refused NAME must leave no W/<stage>-* behind.
* hopper:   the second experiment's inputs: ``[experiment]`` fields of cases/hopper-smoke.toml (each with
            the case kinds' values, unknown fields, a conical bottom), ``[lab] mass_flow_rates`` and
            ``mass_flow_rate_mean``, a ``discharge.csv`` beside the example lab files through ``rkbcal lab``,
            and ``calibrate --target NAME=VALUE`` / ``--noise-sd NAME=SD`` values (refusals only: an
            accepted one would calibrate).
* drum:     the rotating drum's inputs: every ``[experiment]`` field of cases/drum-smoke.toml
            (rkbcal.experiments.drum.FIELDS, each with the case kinds' values and left out), unknown
            and other experiments' fields, a sample interval longer than the measured revolutions;
            ``process.bean_count`` not the fill's; ``[lab] dynamic_angles`` and ``dynamic_angle_mean``
            (the bounds 0 and 90 deg, published-mean); a ``drum.csv`` beside the example lab files
            through ``rkbcal lab`` (bounds, units, names).
* measure:  ``rkbcal measure DUMP [CASE]``: the dump kinds' damage of a final dump, a generated
            settled fill (post/fill.dump) with and without CASE, damaged, a job directory whose
            fill.dump, params.json or bean.clump is damaged, path kinds of DUMP and CASE.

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

Deterministic: every random choice comes from ``random.Random(SEED)`` (the groups from experiment on
each from their own ``random.Random(f"{SEED}:{group}")``, so that the older groups' kinds are the
same as before they were added, and theirs the same whichever groups --only selects).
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
HOPPER = ROOT / "cases" / "hopper-smoke.toml"
DRUM = ROOT / "cases" / "drum-smoke.toml"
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
    needs: tuple[str, ...] = ()  # a refusal must name every one of these as well (UNNAMED otherwise)
    forbid: tuple[str, ...] = ()  # globs under {T} a refused kind must not leave behind (PARTIAL otherwise)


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
# columns the reader ignores: reading numbers and notes (docs/lab.md: "any other column is ignored"), any value
# or none is fine
LAB_INDEX = {"test", "bean", "trial", "run", "photo", "note"}
LAB_SIGNED = {"x", "y"}  # traced coordinates, mm (a point left of the axis is negative)


def lab_kinds(rng: random.Random) -> list[Kind]:
    kinds = []
    for f in sorted(LAB.glob("*.csv")):
        data = f.read_bytes()
        header, _ = parse_csv(data)
        for mut, blob, expect, col in csv_mutations(data, rng, extra_cells=True, text_cols=("side",)):
            if mut == "short-row" and header[-1] in LAB_INDEX:
                expect = "either"  # the row lacks only an ignored last cell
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


def dump_variants(rng: random.Random) -> dict[str, tuple[bytes, str]]:
    """mutation -> (bytes, expectation) of the generated pile's final dump (plain text)."""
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
    return variants


def dump_kinds(rng: random.Random) -> list[Kind]:
    import gzip

    variants = dump_variants(rng)
    good = variants["valid"][0]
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
        "measure": (["measure", "{T}/pile.dump"], None),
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
        if cmd in ("angle", "measure"):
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


# --------------------------------------------------------------------------- newer inputs
# [experiment], [lab] bulk_densities / bulk_density_mean, the bulk-density CSV of `rkbcal lab`,
# --response of screen and ccd, `rkbcal measure DUMP [CASE]`.

KIND_VALUES = {  # mutation -> ([experiment] kind, expectation)
    "rcm": ("rcm", "accept"),
    "upper-case": ("RCM", "refuse"),
    "padded": (" rcm ", "refuse"),
    "trailing-newline": ("rcm\n", "refuse"),
    "unknown": ("fuzz", "refuse"),
    "empty": ("", "refuse"),
    "blank": ("   ", "refuse"),
    "module-path": ("rkbcal.experiments.rcm:RaisingCylinder", "refuse"),
    "import-target": ("os:system", "refuse"),
    "entry-point-line": ("rcm = rkbcal.experiments.rcm:RaisingCylinder", "refuse"),
    "dotted": ("rkbcal.experiments.rcm", "refuse"),
    "path": ("../rcm", "refuse"),
    "long-string": ("x" * 10000, "refuse"),
    "unicode": ("rcm\u00e9", "refuse"),
    "control-char": ("rcm\x01", "refuse"),
    "bool": (True, "refuse"),
    "integer": (1, "refuse"),
    "float": (1.5, "refuse"),
    "nan": (math.nan, "refuse"),
    "inf": (math.inf, "refuse"),
    "list": (["rcm"], "refuse"),
    "empty-list": ([], "refuse"),
    "table": (Inline(kind="rcm"), "refuse"),
    "date": (None, "refuse"),  # a TOML date, set below
}
EXPERIMENT_SECTIONS = {  # mutation -> ([experiment] as a whole, expectation, the field a refusal names)
    "empty-section": ({}, "accept", "experiment"),
    "unknown-field": ({"kind": "rcm", "fuzz_extra": 1.0}, "refuse", "experiment.fuzz_extra"),
    "unknown-field-no-kind": ({"fuzz_extra": 1.0}, "refuse", "experiment.fuzz_extra"),
    "lab-field-here": ({"kind": "rcm", "measurand": "band"}, "refuse", "experiment.measurand"),
    "process-field-here": ({"kind": "rcm", "lift_speed": 0.014}, "refuse", "experiment.lift_speed"),
    "nested-table": ({"kind": "rcm", "sub": {"a": 1}}, "refuse", "experiment.sub"),
    "upper-case-key": ({"KIND": "rcm"}, "refuse", "experiment.KIND"),
    "unknown-kind-and-field": ({"kind": "fuzz", "fuzz_extra": 1}, "refuse", "experiment"),
    "section-string": ("rcm", "refuse", "experiment"),
    "section-number": (1, "refuse", "experiment"),
    "section-array-of-tables": ([{"kind": "rcm"}], "refuse", "experiment"),
}
SET_EXPERIMENT = {  # --set text -> expectation
    'experiment.kind="rcm"': "accept",
    "experiment.kind=rcm": "accept",  # a bare word is taken as a string
    'experiment.kind="fuzz"': "refuse",
    "experiment.kind=fuzz": "refuse",
    'experiment.kind=""': "refuse",
    "experiment.kind=1": "refuse",
    "experiment.kind=true": "refuse",
    "experiment.kind=[1]": "refuse",
    'experiment.kind="os:system"': "refuse",
    "experiment.fuzz_extra=1": "refuse",
    "experiment=1": "refuse",
    "experiment.=1": "refuse",
}


def _case_kind(group, name, case_name, blob, expect, mutation, hints, needs=(), argv=None) -> Kind:
    return Kind(
        group,
        name,
        argv or ["check", "{T}/" + case_name],
        expect,
        hints=hints,
        mutation=mutation,
        setup=[("write", case_name, blob)],
        needs=needs,
    )


def _plain(value) -> bool:
    """A value a message shows as itself (no quoting or escaping to guess)."""
    return isinstance(value, str) and bool(re.fullmatch(r"[\w:.]{1,60}", value))


def experiment_kinds(rng: random.Random) -> list[Kind]:
    import datetime

    kinds = []
    for case in (SMOKE, RKB):
        base = tomllib.loads(case.read_text())
        cname = case.name
        for mut, (value, expect) in KIND_VALUES.items():
            if mut == "date":
                value = datetime.date(2026, 12, 22)
            doc = copy.deepcopy(base)
            doc["experiment"] = {"kind": value}
            needs = ("experiment.kind", cname) + ((value,) if _plain(value) and expect == "refuse" else ())
            kinds.append(
                _case_kind(
                    "experiment",
                    f"{cname} experiment.kind {mut}",
                    cname,
                    tomli_w.dumps(doc).encode(),
                    expect,
                    mut,
                    hints=("experiment.kind",),
                    needs=needs,
                )
            )
        for mut, (section, expect, where) in EXPERIMENT_SECTIONS.items():
            doc = copy.deepcopy(base)
            doc["experiment"] = copy.deepcopy(section)
            kinds.append(
                _case_kind(
                    "experiment",
                    f"{cname} [experiment] {mut}",
                    cname,
                    tomli_w.dumps(doc).encode(),
                    expect,
                    mut,
                    hints=(where,),
                    needs=(cname, where),
                )
            )
        text = case.read_bytes()
        raw = {  # the TOML text itself
            "appended-section": (text + b'\n[experiment]\nkind = "rcm"\n', "accept"),
            "dotted-key-top-level": (b'experiment.kind = "rcm"  # a dotted key\n' + text, "accept"),
            "inline-table": (b'experiment = { kind = "rcm" }\n' + text, "accept"),
            "inline-table-unknown": (b'experiment = { kind = "fuzz" }\n' + text, "refuse"),
            "kind-twice": (text + b'\n[experiment]\nkind = "rcm"\nkind = "rcm"\n', "refuse"),
            "section-twice": (text + b'\n[experiment]\nkind = "rcm"\n[experiment]\n', "refuse"),
            "kind-top-level": (b'kind = "rcm"\n' + text, "refuse"),
            "kind-unquoted": (text + b"\n[experiment]\nkind = rcm\n", "refuse"),
            "kind-in-lab": (text.replace(b"[lab]\n", b'[lab]\nkind = "rcm"\n', 1), "refuse"),
        }
        for mut, (blob, expect) in raw.items():
            hints = {"kind-top-level": ("kind",), "kind-in-lab": ("lab.kind",)}.get(mut, (cname,))
            kinds.append(
                _case_kind("experiment", f"{cname} file {mut}", cname, blob, expect, mut, hints=hints, needs=(cname,))
            )
    for text, expect in SET_EXPERIMENT.items():
        key = text.split("=")[0]
        kinds.append(
            Kind(
                "experiment",
                f"--set {text}",
                ["check", str(RKB), "--set", text],
                expect,
                hints=(key, "--set", "experiment"),
                mutation="set",
            )
        )
    return kinds


BULK_READINGS = [784.2, 779.6, 788.9]  # kg/m3, cases/lab-example/bulk_density.csv
BULK_VALUES = {  # mutation -> value of one reading or of the mean (None: from the seed, below)
    "string": "fuzz",
    "bool": True,
    "list": [784.2],
    "table": Inline(a=1),
    "empty": "",
    "nan": math.nan,
    "inf": math.inf,
    "-inf": -math.inf,
    "negative": -784.2,
    "zero": 0.0,
    "zero-int": 0,
    "huge": 1e308,
    "bigint": BIG_INT,
    "tiny": 1e-308,
    "numeric-string": "784.2",
    "bean-density": None,  # = bean.density: a fill without voids
    "just-below-bean-density": None,
    "above-bean-density": 2000.0,
    "water": 1000.0,
    "plausible": 716.3,
    "integer": 716,
    "air": 1.2,
}


def bulk_sane(value, bean_density: float) -> str:
    """The fuzzer's expectation of a lab bulk density (kg/m3) given the beans' density: refuse outside
    (0, bean density), accept a plausible fill, either in between."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return "refuse"
    if not 0 < value < bean_density:
        return "refuse"
    return "accept" if 50 <= value <= 0.8 * bean_density else "either"


def bulk_kinds(rng: random.Random) -> list[Kind]:
    kinds = []
    for case in (SMOKE, RKB):
        base = tomllib.loads(case.read_text())
        cname = case.name
        rho = float(base["bean"]["density"])
        published = base.get("lab", {}).get("readings_source") == "published-mean"

        def add(label, doc, expect, mutation, where, needs=(), cname=cname):
            kinds.append(
                _case_kind(
                    "bulk",
                    f"{cname} {label}",
                    cname,
                    tomli_w.dumps(doc).encode(),
                    expect,
                    mutation,
                    hints=(where,),
                    needs=(cname, where, *needs),
                )
            )

        for mut, value in BULK_VALUES.items():
            if mut == "bean-density":
                value = rho
            elif mut == "just-below-bean-density":
                value = rho - 0.1
            # one reading of the list
            i = rng.randrange(len(BULK_READINGS))
            doc = copy.deepcopy(base)
            readings = list(BULK_READINGS)
            readings[i] = value
            doc.setdefault("lab", {})["bulk_densities"] = readings
            expect = "refuse" if published else bulk_sane(value, rho)
            if mut in ("list", "table", "string", "empty", "numeric-string"):
                expect = "refuse"
            where = "lab.bulk_densities" if published else f"lab.bulk_densities[{i}]"
            add(f"lab.bulk_densities[{i}] {mut}", doc, expect, mut, where)
            # the mean
            doc = copy.deepcopy(base)
            doc.setdefault("lab", {})["bulk_density_mean"] = value
            expect = bulk_sane(value, rho)
            if mut in ("list", "table", "string", "empty", "numeric-string"):
                expect = "refuse"
            add(f"lab.bulk_density_mean {mut}", doc, expect, mut, "lab.bulk_density_mean")
        whole = {  # the list as a whole -> expectation
            "string": ("fuzz", "refuse"),
            "number": (784.2, "refuse"),
            "bool": (True, "refuse"),
            "table": (Inline(a=1), "refuse"),
            "empty-list": ([], "accept"),
            "one-reading": ([784.2], "refuse" if published else "accept"),
            "list-of-lists": ([[784.2, 779.6]], "refuse"),
            "mixed-types": ([784.2, "x"], "refuse"),
            "long-list": ([700.0 + (k % 100) for k in range(5000)], "refuse" if published else "accept"),
            "all-nan": ([math.nan] * 3, "refuse"),
        }
        for mut, (value, expect) in whole.items():
            doc = copy.deepcopy(base)
            doc.setdefault("lab", {})["bulk_densities"] = value
            add(f"lab.bulk_densities {mut}", doc, expect, "whole-" + mut, "lab.bulk_densities")
        # the readings against the beans' density, the mean beside the readings, the published-mean rule
        doc = copy.deepcopy(base)
        doc["bean"]["density"] = 700.0
        doc.setdefault("lab", {})["bulk_densities"] = list(BULK_READINGS)
        add(
            "bean.density 700 below the readings",
            doc,
            "refuse",
            "below-readings",
            "lab.bulk_densities" if published else "lab.bulk_densities[0]",
        )
        doc = copy.deepcopy(base)
        doc["bean"]["density"] = 700.0
        doc.setdefault("lab", {})["bulk_density_mean"] = 716.3
        add("bean.density 700 below the mean", doc, "refuse", "below-mean", "lab.bulk_density_mean")
        doc = copy.deepcopy(base)
        doc.setdefault("lab", {}).update(bulk_densities=list(BULK_READINGS), bulk_density_mean=300.0)
        add("mean far from its readings", doc, "either", "mean-vs-readings", "lab.bulk_density")
        if not published:
            doc = copy.deepcopy(base)
            doc["lab"].update(readings_source="published-mean", bulk_densities=list(BULK_READINGS))
            doc["lab"].pop("repose_angles", None)
            add("published-mean with bulk readings", doc, "refuse", "published-readings", "lab.bulk_densities")
    set_values = {  # --set text -> (case, expectation, what a refusal names)
        "lab.bulk_density_mean=716.3": (RKB, "accept", "lab.bulk_density_mean"),
        "lab.bulk_density_mean=-1": (RKB, "refuse", "lab.bulk_density_mean"),
        "lab.bulk_density_mean=nan": (RKB, "refuse", "lab.bulk_density_mean"),
        "lab.bulk_density_mean=1e308": (RKB, "refuse", "lab.bulk_density_mean"),
        'lab.bulk_density_mean="716"': (RKB, "refuse", "lab.bulk_density_mean"),
        "lab.bulk_density_mean=abc": (RKB, "refuse", "lab.bulk_density_mean"),
        "lab.bulk_densities=[700, 710]": (RKB, "refuse", "lab.bulk_densities"),
        "lab.bulk_densities=[700, 710] ": (SMOKE, "accept", "lab.bulk_densities"),
        "lab.bulk_densities=[700, 2000]": (SMOKE, "refuse", "lab.bulk_densities[1]"),
        "lab.bulk_densities=[]": (SMOKE, "accept", "lab.bulk_densities"),
        "lab.bulk_densities=700": (SMOKE, "refuse", "lab.bulk_densities"),
        "lab.bulk_densities=[700,": (SMOKE, "refuse", "lab.bulk_densities"),
        "lab.bulk_density=700": (SMOKE, "refuse", "lab.bulk_density"),
    }
    for text, (case, expect, where) in set_values.items():
        kinds.append(
            Kind(
                "bulk",
                f"{case.name} --set {text}",
                ["check", str(case), "--set", text],
                expect,
                hints=(where,),
                needs=("--set",),
                mutation="set",
            )
        )
    return kinds


def labbulk_kinds(rng: random.Random) -> list[Kind]:
    """The bulk-density CSV of `rkbcal lab`, beyond the lab group's generic CSV damage."""
    seed = (LAB / "bulk_density.csv").read_bytes()
    header, rows = parse_csv(seed)
    im, iv = header.index("mass_g"), header.index("volume_ml")
    kinds = []

    def cell(i, value, row=1):
        r2 = [r.copy() for r in rows]
        r2[row][i] = value
        return join_csv(header, r2)

    def renamed(old, new, scale=None):
        h2 = [new if h == old else h for h in header]
        r2 = [r.copy() for r in rows]
        if scale is not None:
            for r in r2:
                r[iv] = scale(r[iv])
        return join_csv(h2, r2)

    many = [[str(k + 1), f"{rng.uniform(770, 800):.1f}", "1000", "fuzz"] for k in range(1000)]
    variants = {  # mutation -> (files written into lab/, files removed, expectation, what a refusal names)
        "volume_cm3": ({"bulk_density.csv": renamed("volume_ml", "volume_cm3")}, (), "accept", ()),
        "volume_l": ({"bulk_density.csv": renamed("volume_ml", "volume_l", lambda v: "1")}, (), "accept", ()),
        "volume_l-given-in-ml": ({"bulk_density.csv": renamed("volume_ml", "volume_l")}, (), "either", ()),
        "volume_l-and-volume_ml": (
            {"bulk_density.csv": join_csv(header + ["volume_l"], [r + ["1"] for r in rows])},
            (),
            "accept",
            (),
        ),
        "mass_kg": ({"bulk_density.csv": renamed("mass_g", "mass_kg")}, (), "refuse", ("mass_g",)),
        "volume_m3": ({"bulk_density.csv": renamed("volume_ml", "volume_m3")}, (), "refuse", ("volume_ml",)),
        "volume-upper-case": ({"bulk_density.csv": renamed("volume_ml", "VOLUME_ML")}, (), "refuse", ("volume_ml",)),
        "zero-mass": ({"bulk_density.csv": cell(im, "0")}, (), "refuse", ("mass_g", "line 3")),
        "zero-volume": ({"bulk_density.csv": cell(iv, "0")}, (), "refuse", ("volume_ml", "line 3")),
        "negative-zero-volume": ({"bulk_density.csv": cell(iv, "-0")}, (), "refuse", ("volume_ml",)),
        "subnormal-volume": ({"bulk_density.csv": cell(iv, "1e-320")}, (), "either", ("volume_ml",)),
        "subnormal-mass": ({"bulk_density.csv": cell(im, "1e-320")}, (), "either", ("mass_g",)),
        "max-reading-mass": ({"bulk_density.csv": cell(im, "1e9")}, (), "either", ("mass_g",)),
        "above-particle-density": ({"bulk_density.csv": cell(im, "2000")}, (), "either", ("mass_g",)),
        "hex-cell": ({"bulk_density.csv": cell(im, "0x10")}, (), "refuse", ("mass_g",)),
        "underscore-cell": ({"bulk_density.csv": cell(im, "784_2")}, (), "either", ("mass_g",)),
        "comma-decimal": ({"bulk_density.csv": cell(im, '"784,2"')}, (), "refuse", ("mass_g",)),
        "one-row": ({"bulk_density.csv": join_csv(header, rows[:1])}, (), "accept", ()),
        "thousand-rows": ({"bulk_density.csv": join_csv(header, many)}, (), "accept", ()),
        "blank-line-then-bad": (
            {"bulk_density.csv": join_csv(header, rows).replace(b"\n", b"\n\n", 1)[:-1] + b"\n4,abc,1000,x\n"},
            (),
            "refuse",
            ("mass_g", "line 6"),
        ),
        "second-file": ({"bulk_density_day2.csv": seed}, (), "accept", ()),
        "second-file-bad": ({"bulk_density_day2.csv": cell(iv, "abc")}, (), "refuse", ("bulk_density_day2.csv",)),
        "upper-case-name": ({"BULK_DENSITY.CSV": seed}, ("bulk_density.csv",), "accept", ()),
        "hyphen-name": ({"bulk-density.csv": seed}, ("bulk_density.csv",), "refuse", ("bulk-density.csv",)),
        "no-underscore-name": ({"bulkdensity.csv": seed}, ("bulk_density.csv",), "refuse", ("bulkdensity.csv",)),
        "suffix-without-underscore": ({"bulk_density2.csv": seed}, (), "refuse", ("bulk_density2.csv",)),
        "bak-suffix": ({"bulk_density.csv.bak": b"garbage\x00"}, (), "accept", ()),
        "density-columns-in-bulk": (
            {"bulk_density.csv": (LAB / "density.csv").read_bytes()},
            (),
            "either",
            (),
        ),
        "no-particle-density": ({}, ("density.csv",), "accept", ()),
    }
    for mut, (files, removed, expect, needs) in variants.items():
        setup = [("tree", str(LAB), "lab")] + [("write", f"lab/{n}", b) for n, b in files.items()]
        setup += [("remove", f"lab/{n}") for n in removed]
        named = next(iter(files), "bulk_density.csv")
        kinds.append(
            Kind(
                "labbulk",
                f"bulk_density.csv {mut}",
                ["lab", "{T}/lab", "--out", "{T}/out"],
                expect,
                hints=(named,),
                needs=(named, *needs),
                mutation=mut,
                setup=setup,
            )
        )
    # one file given alone, a directory of that name, --json
    for mut, (argv, setup, expect) in {
        "alone": (["lab", "{T}/lab/bulk_density.csv", "--out", "{T}/out"], [("tree", str(LAB), "lab")], "accept"),
        "alone-json": (
            ["lab", "{T}/lab/bulk_density.csv", "--out", "{T}/out", "--json"],
            [("tree", str(LAB), "lab")],
            "accept",
        ),
        "given-twice": (
            ["lab", "{T}/lab/bulk_density.csv", "{T}/lab/bulk_density.csv", "--out", "{T}/out"],
            [("tree", str(LAB), "lab")],
            "accept",
        ),
        "directory-of-that-name": (
            ["lab", "{T}/lab", "--out", "{T}/out"],
            [("tree", str(LAB), "lab"), ("remove", "lab/bulk_density.csv"), ("mkdir", "lab/bulk_density.csv")],
            "either",
        ),
        "directory-given-as-file": (
            ["lab", "{T}/b/bulk_density.csv", "--out", "{T}/out"],
            [("mkdir", "b/bulk_density.csv")],
            "refuse",
        ),
    }.items():
        kinds.append(
            Kind(
                "labbulk",
                f"bulk_density.csv {mut}",
                argv,
                expect,
                hints=("bulk_density.csv",),
                mutation=mut,
                setup=setup,
            )
        )
    return kinds


HOPPER_FIELDS = ("diameter", "height", "orifice_diameter", "max_discharge_time", "sample_interval", "stall_time")
TARGET_VALUES = {  # calibrate --target / --noise-sd value -> what the refusal names
    "porosity=0.4": "porosity",
    "=5": "--target",
    "bulk_density=-5": "bulk_density",
    "bulk_density=nan": "--target",
    "bulk_density=1e308": "bulk_density",
    "bulk_density=abc": "--target",
    "repose_angle=95": "--target",
    "mass_flow_rate=0.1": "mass_flow_rate",  # a response of another experiment
}


def hopper_kinds(rng: random.Random) -> list[Kind]:
    """The hopper experiment's case fields, its lab readings and discharge.csv, and calibrate's named targets."""
    kinds = []
    base = tomllib.loads(HOPPER.read_text())
    cname = HOPPER.name

    def bad(mut, orig):
        """A case kinds' bad value for a positive number ``orig``, and whether it must be refused."""
        value = {"negative": -abs(orig), "zero": 0.0, "numeric-string": str(orig)}.get(mut, BAD_VALUES[mut])
        return value, "either" if mut in ("huge", "tiny") else "refuse"  # range checks of their own, or none

    for key in HOPPER_FIELDS:
        for mut in BAD_VALUES:
            value, expect = bad(mut, float(base["experiment"][key]))
            doc = copy.deepcopy(base)
            doc["experiment"][key] = value
            where = f"experiment.{key}"
            blob = tomli_w.dumps(doc).encode()
            kinds.append(_case_kind("hopper", f"hopper {where} {mut}", cname, blob, expect, mut, (where,), (where,)))
    for mut, section in {
        "unknown-field": {"fuzz": 1.0},
        "cone": {"cone_half_angle": 30.0},
        "orifice-as-wide": {"orifice_diameter": float(base["experiment"]["diameter"])},
        "orifice-of-one-bean": {"orifice_diameter": 0.005},
    }.items():
        doc = copy.deepcopy(base)
        doc["experiment"].update(section)
        where = f"experiment.{next(iter(section))}"
        argv = ["run", "{T}/" + cname, "--workdir", "{T}/w"] if mut == "orifice-of-one-bean" else None
        blob = tomli_w.dumps(doc).encode()
        name = f"hopper [experiment] {mut}"
        kinds.append(_case_kind("hopper", name, cname, blob, "refuse", mut, (where,), argv=argv))
    for mut in BAD_VALUES:
        value, expect = bad(mut, 0.12)
        if mut == "tiny":  # a reading of 1e-308 kg/s is inside (0, 100): accepted
            continue
        expect = "refuse"  # (0, 100) kg/s: huge too
        doc = copy.deepcopy(base)
        doc.setdefault("lab", {})["mass_flow_rates"] = [0.13, value]
        where = "lab.mass_flow_rates"
        blob = tomli_w.dumps(doc).encode()
        kinds.append(_case_kind("hopper", f"hopper {where} {mut}", cname, blob, expect, mut, (where,)))
    header, rows = ["trial", "mass_g", "time_s"], [["1", "412", "3.2"], ["2", "410", "3.3"]]
    for mut, (cell, col) in {
        "zero-time": ("0", "time_s"),
        "subnormal-time": ("1e-320", "time_s"),
        "negative-mass": ("-410", "mass_g"),
        "text-mass": ("abc", "mass_g"),
        "inf-time": ("inf", "time_s"),
        "huge-mass": ("1e300", "time_s"),
    }.items():
        r2 = [r.copy() for r in rows]
        r2[1][header.index(col)] = cell
        setup = [("tree", str(LAB), "lab"), ("write", "lab/discharge.csv", join_csv(header, r2))]
        kinds.append(
            Kind(
                "hopper",
                f"discharge.csv {mut}",
                ["lab", "{T}/lab", "--out", "{T}/out"],
                "refuse" if mut != "huge-mass" else "either",
                hints=("discharge.csv",),
                needs=("discharge.csv",),
                mutation=mut,
                setup=setup,
                forbid=("out",),
            )
        )
    for value, names in TARGET_VALUES.items():
        for option in ("--target", "--noise-sd"):
            kinds.append(
                Kind(
                    "hopper",
                    f"calibrate {option} {value}",
                    ["calibrate", str(SMOKE), "--workdir", "{T}/w", option, value],
                    "refuse",
                    hints=(option, names),
                    mutation=f"{option} {value}",
                    forbid=("w/calibrate/summary.csv",),
                )
            )
    return kinds


DRUM_ANGLE = 30.0  # deg, a plausible dynamic angle: the seed of the [lab] values


def drum_kinds(rng: random.Random) -> list[Kind]:
    """The drum experiment's case fields and fill, its lab readings, and drum.csv through rkbcal lab."""
    from rkbcal.experiments.drum import FIELDS

    kinds = []
    base = tomllib.loads(DRUM.read_text())
    cname = DRUM.name

    def add(name, doc, expect, mut, hints, needs=()):
        blob = tomli_w.dumps(doc).encode()
        kinds.append(_case_kind("drum", f"drum {name}", cname, blob, expect, mut, tuple(hints), tuple(needs)))

    # every [experiment] field with the case kinds' values, and left out
    for key, (ftype, default, _lo, _hi, _unit) in FIELDS.items():
        orig = base["experiment"].get(key, default)
        where = f"experiment.{key}"
        for mut in BAD_VALUES:
            value = {"negative": -abs(orig), "zero": 0 * orig, "numeric-string": str(orig)}.get(mut, BAD_VALUES[mut])
            if mut == "huge" and ftype is int:
                value = BIG_INT
            doc = copy.deepcopy(base)
            doc["experiment"][key] = value
            if mut == "tiny" and ftype is float:
                # inside (0, hi]: accepted by the field, then the drum holds no bean, the fill is not the bean
                # count, or the sample interval outlasts the measured revolutions; any one named
                add(f"{where} {mut}", doc, "either", mut, (where, "process.bean_count", "experiment."))
            else:
                add(f"{where} {mut}", doc, "refuse", mut, (where,), (where,))
        if key in base["experiment"]:
            doc = copy.deepcopy(base)
            del doc["experiment"][key]
            if default is None:
                add(f"{where} missing", doc, "refuse", "missing", (where,), (where,))
            else:
                add(f"{where} missing", doc, "accept", "missing", (where,))
    exp = base["experiment"]
    period = 60.0 / exp["rotation_speed_rpm"]
    for mut, (section, expect, where) in {
        "unknown-field": ({"fuzz": 1.0}, "refuse", "experiment.fuzz"),
        "hopper-field": ({"orifice_diameter": 0.02}, "refuse", "experiment.orifice_diameter"),
        "rcm-field": ({"lift_speed": 0.05}, "refuse", "experiment.lift_speed"),
        "upper-case-field": ({"DIAMETER": 0.08}, "refuse", "experiment.DIAMETER"),
        "fill-above-0.6": ({"fill_fraction": 0.61}, "refuse", "experiment.fill_fraction"),
        "speed-above-600": ({"rotation_speed_rpm": 601.0}, "refuse", "experiment.rotation_speed_rpm"),
        "segments-below-12": ({"wall_segments": 11}, "refuse", "experiment.wall_segments"),
        "segments-float": ({"wall_segments": 72.0}, "refuse", "experiment.wall_segments"),
        "sample-longer-than-measuring": (
            {"sample_interval": exp["measure_revolutions"] * period * 1.5},
            "refuse",
            "experiment.sample_interval",
        ),
        "sample-equal-to-measuring": ({"sample_interval": exp["measure_revolutions"] * period}, "accept", ""),
        "integer-diameter": ({"diameter": 1}, "refuse", "process.bean_count"),  # a 1 m drum: another fill
        "drum-narrower-than-a-bean": ({"diameter": 0.005}, "refuse", "experiment.diameter"),
        "drum-shorter-than-a-bean": ({"length": 0.005}, "refuse", "experiment.length"),
        "slab-whole-length": ({"slab_fraction": 1.0}, "accept", ""),
        "fit-whole-chord": ({"fit_fraction": 1.0}, "accept", ""),
        "kind-only": (None, "refuse", "experiment.diameter"),  # every required field left out
        "kind-upper-case": ({"kind": "DRUM"}, "refuse", "experiment.kind"),
    }.items():
        doc = copy.deepcopy(base)
        if section is None:
            doc["experiment"] = {"kind": "drum"}
        else:
            doc["experiment"].update(section)
        needs = (where,) if where else ()
        add(f"[experiment] {mut}", doc, expect, mut, needs or ("experiment",), needs)
    # process.bean_count against the fill: 77 beans fill 0.35 of the smoke drum (within 2 % or one bean)
    for mut, (count, expect) in {
        "fill": (77, "accept"),
        "one-more": (78, "accept"),
        "two-more": (79, "refuse"),
        "one-less": (76, "accept"),
        "far-too-many": (200, "refuse"),
        "far-too-few": (10, "refuse"),
        "one": (1, "refuse"),
        "zero": (0, "refuse"),
        "negative": (-77, "refuse"),
        "float": (77.0, "accept"),  # the case schema takes a whole float as an int (case._typed)
        "fractional": (77.5, "refuse"),
        "string": ("77", "refuse"),
        "huge": (BIG_INT, "refuse"),
    }.items():
        doc = copy.deepcopy(base)
        doc["process"]["bean_count"] = count
        add(f"process.bean_count {mut}", doc, expect, mut, ("process.bean_count",), ("process.bean_count",))
    for mut, section in {
        "fill-fraction-changed": {"fill_fraction": 0.45},
        "diameter-changed": {"diameter": 0.1},
        "length-changed": {"length": 0.064},
    }.items():
        doc = copy.deepcopy(base)
        doc["experiment"].update(section)
        add(f"process.bean_count {mut}", doc, "refuse", mut, ("process.bean_count",), ("process.bean_count",))
    # [lab] dynamic_angles (one reading, or the list) and dynamic_angle_mean: (0, 90) deg
    angle_values = {
        **{mut: BAD_VALUES[mut] for mut in BAD_VALUES},
        "negative": -DRUM_ANGLE,
        "zero": 0.0,
        "numeric-string": str(DRUM_ANGLE),
        "ninety": 90.0,
        "above-ninety": 90.000001,
        "radians-given": 0.52,  # 30 deg in radians: inside (0, 90), a plausible if wrong unit
        "just-below-ninety": 89.999,
        "integer": 30,
        "zero-int": 0,
        "ninety-int": 90,
        "bigint": BIG_INT,
    }
    accepted = {"tiny", "radians-given", "just-below-ninety", "integer"}
    for field_name, wrap in (("dynamic_angles", lambda v: [31.0, v]), ("dynamic_angle_mean", lambda v: v)):
        where = f"lab.{field_name}"
        for mut, value in angle_values.items():
            if field_name == "dynamic_angle_mean" and mut == "list":
                value = [DRUM_ANGLE]
            doc = copy.deepcopy(base)
            doc.setdefault("lab", {})[field_name] = wrap(value)
            expect = "accept" if mut in accepted else "refuse"
            add(f"{where} {mut}", doc, expect, mut, (where,), (where,) if expect == "refuse" else ())
    for mut, (lab_section, expect, where) in {
        "readings-empty-list": ({"dynamic_angles": []}, "accept", ""),
        "readings-a-number": ({"dynamic_angles": DRUM_ANGLE}, "refuse", "lab.dynamic_angles"),
        "readings-nested": ({"dynamic_angles": [[DRUM_ANGLE]]}, "refuse", "lab.dynamic_angles"),
        "readings-and-mean": ({"dynamic_angles": [29.0, 31.0], "dynamic_angle_mean": 30.5}, "accept", ""),
        "published-mean-only": ({"readings_source": "published-mean", "dynamic_angle_mean": 30.0}, "accept", ""),
        "published-mean-with-readings": (
            {"readings_source": "published-mean", "dynamic_angle_mean": 30.0, "dynamic_angles": [30.0]},
            "refuse",
            "lab.dynamic_angles",
        ),
        "illustrative": ({"readings_source": "illustrative", "dynamic_angles": [29.5, 30.5]}, "accept", ""),
        "singular-name": ({"dynamic_angle": [30.0]}, "refuse", "lab.dynamic_angle"),
        "mean-plural-name": ({"dynamic_angles_mean": 30.0}, "refuse", "lab.dynamic_angles_mean"),
    }.items():
        doc = copy.deepcopy(base)
        doc.setdefault("lab", {}).update(lab_section)
        if lab_section.get("readings_source") == "published-mean":
            doc["lab"].pop("repose_angles", None)
            doc["lab"].setdefault("repose_angle_mean", 22.1)  # published-mean needs the repose mean too
        needs = (where,) if where else ()
        add(f"[lab] {mut}", doc, expect, mut, needs or ("lab",), needs)
    # drum.csv beside the example lab files
    seed = (LAB / "drum.csv").read_bytes()
    header, rows = parse_csv(seed)
    ia = header.index("angle_deg")

    def cell(value, row=1):
        r2 = [r.copy() for r in rows]
        r2[row][ia] = value
        return join_csv(header, r2)

    def renamed(new):
        return join_csv([new if h == "angle_deg" else h for h in header], rows)

    many = [["1", str(k + 1), f"{rng.uniform(28, 33):.1f}", "fuzz"] for k in range(1000)]
    variants = {  # mutation -> (files written into lab/, files removed, expectation, what a refusal names)
        "zero": ({"drum.csv": cell("0")}, (), "refuse", ("angle_deg", "line 3", "(0, 90) deg")),
        "ninety": ({"drum.csv": cell("90")}, (), "refuse", ("angle_deg", "line 3", "(0, 90) deg")),
        "negative": ({"drum.csv": cell("-30.6")}, (), "refuse", ("angle_deg", "line 3")),
        "negative-zero": ({"drum.csv": cell("-0")}, (), "refuse", ("angle_deg",)),
        "above-ninety": ({"drum.csv": cell("120")}, (), "refuse", ("angle_deg", "line 3")),
        "just-above-ninety": ({"drum.csv": cell("90.0001")}, (), "refuse", ("angle_deg",)),
        "just-below-ninety": ({"drum.csv": cell("89.9999")}, (), "accept", ()),
        "subnormal": ({"drum.csv": cell("1e-320")}, (), "either", ("angle_deg",)),
        "nan": ({"drum.csv": cell("nan")}, (), "refuse", ("angle_deg", "non-finite")),
        "inf": ({"drum.csv": cell("inf")}, (), "refuse", ("angle_deg", "non-finite")),
        "huge": ({"drum.csv": cell("1e308")}, (), "refuse", ("angle_deg",)),
        "text": ({"drum.csv": cell("steep")}, (), "refuse", ("angle_deg", "non-numeric")),
        "empty": ({"drum.csv": cell("")}, (), "refuse", ("angle_deg", "empty cell")),
        "degree-sign": ({"drum.csv": cell("30.6\u00b0")}, (), "refuse", ("angle_deg",)),
        "comma-decimal": ({"drum.csv": cell('"30,6"')}, (), "refuse", ("angle_deg",)),
        "hex-cell": ({"drum.csv": cell("0x1e")}, (), "refuse", ("angle_deg",)),
        "radians-column": ({"drum.csv": renamed("angle_rad")}, (), "refuse", ("angle_deg",)),
        "bare-angle-column": ({"drum.csv": renamed("angle")}, (), "refuse", ("angle_deg",)),
        "upper-case-column": ({"drum.csv": renamed("ANGLE_DEG")}, (), "refuse", ("angle_deg",)),
        "no-angle-column": ({"drum.csv": join_csv(["run", "photo"], [r[:2] for r in rows])}, (), "refuse", ()),
        "header-only": ({"drum.csv": join_csv(header, [])}, (), "refuse", ("no data rows",)),
        "one-row": ({"drum.csv": join_csv(header, rows[:1])}, (), "accept", ()),
        "angle-only": ({"drum.csv": join_csv(["angle_deg"], [[r[ia]] for r in rows])}, (), "accept", ()),
        "thousand-rows": ({"drum.csv": join_csv(header, many)}, (), "accept", ()),
        "second-file": ({"drum_day2.csv": seed}, (), "accept", ()),
        "second-file-bad": ({"drum_day2.csv": cell("95")}, (), "refuse", ("drum_day2.csv", "angle_deg")),
        "upper-case-name": ({"DRUM.CSV": seed}, ("drum.csv",), "accept", ()),
        "no-underscore-suffix": ({"drum2.csv": seed}, (), "refuse", ("drum2.csv",)),
        "plural-name": ({"drums.csv": seed}, (), "refuse", ("drums.csv",)),
        "discharge-columns-in-drum": ({"drum.csv": (LAB / "discharge.csv").read_bytes()}, (), "refuse", ()),
        "drum-columns-in-discharge": ({"discharge.csv": seed}, (), "refuse", ("discharge.csv",)),
        "no-drum-file": ({}, ("drum.csv",), "accept", ()),
    }
    for mut, (files, removed, expect, needs) in variants.items():
        setup = [("tree", str(LAB), "lab")] + [("write", f"lab/{n}", b) for n, b in files.items()]
        setup += [("remove", f"lab/{n}") for n in removed]
        named = next(iter(files), "drum.csv")
        kinds.append(
            Kind(
                "drum",
                f"drum.csv {mut}",
                ["lab", "{T}/lab", "--out", "{T}/out"],
                expect,
                hints=(named,),
                needs=(named, *needs),
                mutation=mut,
                setup=setup,
                forbid=("out",),
            )
        )
    return kinds


RESPONSE_NAMES = {  # mutation -> (NAME, expectation on a table without a bulk_density column)
    "repose_angle": ("repose_angle", "accept"),
    "bulk_density": ("bulk_density", "refuse"),  # the paper's tables have no such column
    "empty": ("", "refuse"),
    "unknown": ("fuzz", "refuse"),
    "upper-case": ("REPOSE_ANGLE", "refuse"),
    "hyphen": ("repose-angle", "refuse"),
    "padded": (" repose_angle ", "refuse"),
    "trailing-newline": ("repose_angle\n", "refuse"),
    "tab": ("repose\tangle", "refuse"),
    "two-names": ("repose_angle,bulk_density", "refuse"),
    "a-reading": ("band", "refuse"),
    "the-other-reading": ("whole", "refuse"),
    "a-column": ("repose_angle_quality", "refuse"),
    "seed-column": ("seed", "refuse"),
    "factor-symbol": ("C", "refuse"),
    "factor-name": ("static_friction_pp", "refuse"),
    "unit": ("kg/m^3", "refuse"),
    "path-up": ("../x", "refuse"),
    "dot-dot": ("..", "refuse"),
    "slash": ("/", "refuse"),
    "glob": ("*", "refuse"),
    "shell": ("$(touch pwned)", "refuse"),
    "format": ("%s{}", "refuse"),
    "an-option": ("--json", "refuse"),
    "unicode": ("r\u00e9pose", "refuse"),
    "rtl-mark": ("repose_angle\u200f", "refuse"),
    "long": ("r" * 300, "refuse"),
    "very-long": ("r" * 10000, "refuse"),
}


def _with_bulk(data: bytes, rng: random.Random) -> bytes:
    """A results table with a seeded bulk_density column (kg/m3) beside repose_angle."""
    header, rows = parse_csv(data)
    return join_csv(header + ["bulk_density"], [r + [f"{rng.uniform(690, 740):.1f}"] for r in rows])


def response_kinds(rng: random.Random) -> list[Kind]:
    kinds = []
    tables = {
        "screen": (TABLE3, lambda f: ["screen", str(RKB), "--workdir", "{T}/W", "--results", f, "--quiet"], None),
        "ccd": (TABLE6, lambda f: ["ccd", "--workdir", "{T}/W", "--results", f, "--quiet"], "ascent"),
    }
    for cmd, (table, argv, template) in tables.items():
        plain = table.read_bytes()
        bulk = _with_bulk(plain, rng)
        tree = [("tree", template, "W")] if template else []
        # a refused NAME leaves no W/<stage>-<NAME> folder (nor W/x, where "../x" would land, nor pwned)
        forbid = (f"W/{cmd}-*", "W/x", "pwned", "W/pwned")
        for mut, (name, expect) in RESPONSE_NAMES.items():
            needs = ("--response", repr(name)) if expect == "refuse" and mut != "bulk_density" else ()
            hints = ("--response", "res.csv", "bulk_density") if mut == "bulk_density" else ("--response",)
            kinds.append(
                Kind(
                    "response",
                    f"{cmd} --response {mut}",
                    [*argv("{T}/res.csv"), f"--response={name}"],
                    expect,
                    hints=hints,
                    needs=needs,
                    forbid=forbid,
                    mutation=mut,
                    setup=tree + [("write", "res.csv", plain)],
                )
            )
        # a table with the second response
        header, rows = parse_csv(bulk)
        j = header.index("bulk_density")
        row = rng.randrange(len(rows))

        def damaged(value, rows=rows, row=row, j=j, header=header):
            r2 = [r.copy() for r in rows]
            r2[row][j] = value
            return join_csv(header, r2)

        with_bulk = {  # mutation -> (res.csv, NAME, expectation, what a refusal names)
            "bulk-table bulk_density": (bulk, "bulk_density", "accept", ()),
            "bulk-table repose_angle": (bulk, "repose_angle", "accept", ()),
            "bulk-table default": (bulk, None, "accept", ()),
            "bulk-table unknown": (bulk, "fuzz", "refuse", ("--response", "'fuzz'")),
            "bulk-table empty-cell": (damaged(""), "bulk_density", "refuse", ("res.csv",)),
            "bulk-table text-cell": (damaged("abc"), "bulk_density", "refuse", ("res.csv", "bulk_density")),
            "bulk-table inf-cell": (damaged("inf"), "bulk_density", "refuse", ("res.csv", "bulk_density")),
            "bulk-table negative-cell": (damaged("-716"), "bulk_density", "either", ("res.csv",)),
            "bulk-table zero-cell": (damaged("0"), "bulk_density", "either", ("res.csv",)),
            "bulk-table huge-cell": (damaged("1e308"), "bulk_density", "either", ("res.csv",)),
            "bulk-table text-cell other response": (damaged("abc"), "repose_angle", "either", ("res.csv",)),
            "bulk-table renamed": (
                bulk.replace(b"bulk_density", b"bulk_densities", 1),
                "bulk_density",
                "refuse",
                ("res.csv",),
            ),
            "bulk-table twice": (
                join_csv(header + ["bulk_density"], [r + [r[j]] for r in rows]),
                "bulk_density",
                "refuse",
                ("res.csv", "bulk_density"),
            ),
            "bulk-only-table bulk_density": (
                join_csv(
                    [h for h in header if h != "repose_angle"],
                    [[c for h, c in zip(header, r) if h != "repose_angle"] for r in rows],
                ),
                "bulk_density",
                "accept",
                (),
            ),
            "bulk-only-table repose_angle": (
                join_csv(
                    [h for h in header if h != "repose_angle"],
                    [[c for h, c in zip(header, r) if h != "repose_angle"] for r in rows],
                ),
                "repose_angle",
                "refuse",
                ("res.csv", "repose_angle"),
            ),
            "bulk-table all-equal": (
                join_csv(header, [r[:j] + ["716.0"] + r[j + 1 :] for r in rows]),
                "bulk_density",
                "either",
                ("res.csv",),
            ),
        }
        for mut, (blob, name, expect, needs) in with_bulk.items():
            opt = [f"--response={name}"] if name is not None else []
            kinds.append(
                Kind(
                    "response",
                    f"{cmd} --response {mut}",
                    [*argv("{T}/res.csv"), *opt],
                    expect,
                    hints=("res.csv", "--response", "bulk_density"),
                    needs=needs,
                    forbid=forbid if expect == "refuse" else (),
                    mutation=mut.replace(" ", "-"),
                    setup=tree + [("write", "res.csv", blob)],
                )
            )
        # the option's own syntax
        for mut, (extra, expect) in {
            "no-value": (["--response"], "refuse"),
            "twice": (["--response", "repose_angle", "--response", "fuzz"], "refuse"),
            "separate-value": (["--response", "repose_angle"], "accept"),
        }.items():
            kinds.append(
                Kind(
                    "response",
                    f"{cmd} --response {mut}",
                    [*argv("{T}/res.csv"), *extra],
                    expect,
                    hints=("--response",),
                    forbid=forbid,
                    mutation=mut,
                    setup=tree + [("write", "res.csv", plain)],
                )
            )
    # simulating (no --results): the response is checked before any run; an accepted one stops at the engine
    for mut, (name, expect) in {
        "sim bulk_density": ("bulk_density", "either"),
        "sim unknown": ("fuzz", "refuse"),
    }.items():
        kinds.append(
            Kind(
                "response",
                f"screen --response {mut}",
                ["screen", str(SMOKE), "--workdir", "{T}/W", "--quiet", f"--response={name}"],
                expect,
                hints=("--response", "fuzz"),
                forbid=("W/screen-fuzz",) if expect == "refuse" else (),
                mutation=mut.replace(" ", "-"),
            )
        )
    return kinds


def fill_rows(seed: int = SEED, beans: int = 200, tube_radius: float = 0.025, height: float = 0.09):
    """A settled fill of the smoke case's beans in its tube (every sphere centre inside), deterministic:
    bean centres uniform over the tube's section, their heights evenly spaced in random order."""
    rng = random.Random(seed)
    spheres = [[v / 1000.0 for v in s] for s in tomllib.loads(SMOKE.read_text())["bean"]["spheres_mm"]]
    reach = max(math.hypot(s[0], s[1]) for s in spheres)
    levels = list(range(beans))
    rng.shuffle(levels)
    rows, atom = [], 0
    for mol in range(1, beans + 1):
        rho = (tube_radius - reach - 2e-4) * math.sqrt(rng.random())
        phi, turn = rng.uniform(0, 2 * math.pi), rng.uniform(0, 2 * math.pi)
        cx, cy, cz = rho * math.cos(phi), rho * math.sin(phi), height * (levels[mol - 1] + 0.5) / beans
        c, s_ = math.cos(turn), math.sin(turn)
        for x, y, z, r in spheres:
            atom += 1
            px, py = cx + c * x - s_ * y, cy + s_ * x + c * y
            rows.append(f"{atom} 1 {mol} {px:.7g} {py:.7g} {cz + z:.7g} 0 0 0 {r:g}")
    return rows


def measure_kinds(rng: random.Random) -> list[Kind]:
    kinds = []

    def add(name, argv, expect, setup, hints, needs=(), mutation=None):
        kinds.append(
            Kind(
                "measure",
                name,
                argv,
                expect,
                hints=hints,
                needs=needs,
                mutation=mutation or name.split(" ")[-1],
                setup=setup,
            )
        )

    # a final dump outside a job directory: the repose angle only (the dump group's damage)
    for mut, (blob, expect) in dump_variants(rng).items():
        add(
            f"pile.dump {mut}",
            ["measure", "{T}/pile.dump"],
            expect,
            [("write", "pile.dump", blob)],
            ("pile.dump",),
            ("pile.dump",),
            mutation="final-" + mut,
        )
    pile = dump_bytes(pile_rows())
    rows = fill_rows()
    fill = dump_bytes(rows, timestep=50000)
    cols = DUMP_COLUMNS.split()

    def col(c, value, every=False):
        k = cols.index(c)
        out = []
        for i, r in enumerate(rows):
            t = r.split()
            if every or i == len(rows) // 2:
                t[k] = value(t[k]) if callable(value) else value
            out.append(" ".join(t))
        return dump_bytes(out, timestep=50000)

    def drop(c):
        k = cols.index(c)
        return dump_bytes(
            [" ".join(t[:k] + t[k + 1 :]) for t in (r.split() for r in rows)],
            timestep=50000,
            header=" ".join(cols[:k] + cols[k + 1 :]),
        )

    fill_damage = {  # mutation -> (fill.dump, expectation)
        "valid": (fill, "accept"),
        "truncated-half": (fill[: len(fill) // 2], "refuse"),
        "truncated-header": (fill[:60], "refuse"),
        "empty": (b"", "refuse"),
        "whitespace": (b" \n\n\t\n", "refuse"),
        "binary": (bytes(rng.randrange(256) for _ in range(4096)), "refuse"),
        "garbage-text": (b"hello world\n" * 50, "refuse"),
        "zero-atoms": (dump_bytes([], timestep=50000), "refuse"),
        "one-sphere": (dump_bytes(rows[:1], timestep=50000), "either"),
        "one-bean": (dump_bytes(rows[:7], timestep=50000), "either"),
        "no-radius-column": (drop("radius"), "refuse"),
        "no-x-column": (drop("x"), "refuse"),
        "no-z-column": (drop("z"), "refuse"),
        "no-mol-column": (drop("mol"), "either"),
        "no-id-column": (drop("id"), "either"),
        "nan-z": (col("z", "nan"), "refuse"),
        "inf-radius": (col("radius", "inf"), "refuse"),
        "zero-radius": (col("radius", "0"), "refuse"),
        "negative-radius": (col("radius", "-0.002825"), "refuse"),
        "negative-mol": (col("mol", "-3"), "either"),
        "fractional-mol": (col("mol", "1.5"), "either"),
        "huge-mol": (col("mol", "1e300"), "either"),
        "all-outside-tube": (col("x", lambda v: repr(float(v) + 0.5), every=True), "refuse"),
        "all-below-floor": (col("z", lambda v: repr(float(v) - 1.0), every=True), "refuse"),
        "all-at-one-height": (col("z", "0.01", every=True), "either"),
        "flat-layer": (col("z", lambda v: repr(float(v) * 1e-6), every=True), "either"),
        "one-bean-high-above": (col("z", "0.5"), "either"),
        "scaled-xs-ys-zs": (
            dump_bytes(rows, timestep=50000, header=DUMP_COLUMNS.replace("x y z", "xs ys zs")),
            "either",
        ),
        "crlf": (fill.replace(b"\n", b"\r\n"), "accept"),
    }
    for mut, (blob, expect) in fill_damage.items():
        add(
            f"fill.dump smoke.toml {mut}",
            ["measure", "{T}/fill.dump", str(SMOKE)],
            expect,
            [("write", "fill.dump", blob)],
            ("fill.dump",),
            ("fill.dump",),
            mutation="fill-" + mut,
        )
    # the fill's CASE: none, another tube, damaged
    smoke = tomllib.loads(SMOKE.read_text())
    bad_kind = copy.deepcopy(smoke)
    bad_kind["experiment"] = {"kind": "fuzz"}
    bad_bulk = copy.deepcopy(smoke)
    bad_bulk["lab"]["bulk_density_mean"] = -1.0
    case_damage = {  # mutation -> (argv tail, setup, expectation, hints)
        "no-case": ([], [], "refuse", ("CASE",)),
        "rkb-tube": ([str(RKB)], [], "accept", ()),
        "json": ([str(SMOKE), "--json"], [], "accept", ()),
        "case-nonexistent": (["{T}/nope.toml"], [], "refuse", ("nope.toml",)),
        "case-directory": (["{T}/adir"], [("mkdir", "adir")], "refuse", ("adir",)),
        "case-is-the-dump": (["{T}/fill.dump"], [], "refuse", ("fill.dump",)),
        "case-empty": (["{T}/c.toml"], [("write", "c.toml", b"")], "refuse", ("c.toml",)),
        "case-binary": (
            ["{T}/c.toml"],
            [("write", "c.toml", bytes(rng.randrange(256) for _ in range(300)))],
            "refuse",
            ("c.toml",),
        ),
        "case-unknown-experiment": (
            ["{T}/c.toml"],
            [("write", "c.toml", tomli_w.dumps(bad_kind).encode())],
            "refuse",
            ("c.toml", "experiment.kind"),
        ),
        "case-bad-bulk-mean": (
            ["{T}/c.toml"],
            [("write", "c.toml", tomli_w.dumps(bad_bulk).encode())],
            "refuse",
            ("c.toml", "lab.bulk_density_mean"),
        ),
        "case-dev-null": (["/dev/null"], [], "refuse", ("/dev/null",)),
        "case-fifo": (["{T}/fifo"], [("fifo", "fifo")], "refuse", ("fifo",)),
        "extra-argument": ([str(SMOKE), "x"], [], "refuse", ("x",)),
        "floor-above-fill": ([str(SMOKE), "--floor", "1"], [], "refuse", ("fill.dump", "floor")),
        "floor-below-fill": ([str(SMOKE), "--floor", "-1"], [], "either", ("fill.dump", "floor")),
        "floor-mid-fill": ([str(SMOKE), "--floor", "0.05"], [], "either", ("fill.dump", "floor")),
    }
    for mut, (tail, setup, expect, hints) in case_damage.items():
        add(
            f"fill.dump CASE {mut}",
            ["measure", "{T}/fill.dump", *tail],
            expect,
            [("write", "fill.dump", fill), *setup],
            hints or ("fill.dump",),
            hints[:1] if expect == "refuse" else (),
            mutation="case-" + mut,
        )
    # the names measure reads as a fill
    for mut, (name, expect) in {
        "myfill.dump": ("myfill.dump", "either"),
        "fill.dump.gz": ("fill.dump.gz", "either"),
        "FILL.DUMP": ("FILL.DUMP", "either"),
    }.items():
        blob = fill
        if name.endswith(".gz"):
            import gzip

            blob = gzip.compress(fill, mtime=0)
        add(
            f"fill name {mut}",
            ["measure", "{T}/" + name],
            expect,
            [("write", name, blob)],
            (name, "CASE"),
            mutation="name-" + mut,
        )
    # a job directory: post/final.dump, post/fill.dump, params.json, bean.clump
    spheres = [[v / 1000.0 for v in s] for s in smoke["bean"]["spheres_mm"]]
    clump = "".join(f"{x:.9e} {y:.9e} {z:.9e} {r:.9e}\n" for x, y, z, r in spheres).encode()
    params = {"tube_diameter": 0.05, "bean_density": 1271.0, "bean_count": 200}
    J = "W/jobs/j"

    def job(**over):
        files = {
            f"{J}/post/final.dump": pile,
            f"{J}/post/fill.dump": fill,
            f"{J}/params.json": json.dumps(params).encode(),
            f"{J}/bean.clump": clump,
        }
        for k, v in over.items():
            files[f"{J}/" + k.replace("__", "/").replace("_DOT_", ".")] = v
        return [("write", k, v) for k, v in files.items() if v is not None]

    def pj(**kv):
        return json.dumps({**params, **kv}).encode()

    job_damage = {  # mutation -> (setup, expectation, what a refusal names)
        "valid": (job(), "accept", ()),
        "valid-json": (job(), "accept", ()),
        "no-fill": (job(post__fill_DOT_dump=None), "accept", ()),
        "fill-truncated": (job(post__fill_DOT_dump=fill[: len(fill) // 2]), "refuse", ("fill.dump",)),
        "fill-empty": (job(post__fill_DOT_dump=b""), "refuse", ("fill.dump",)),
        "fill-binary": (
            job(post__fill_DOT_dump=bytes(rng.randrange(256) for _ in range(2048))),
            "refuse",
            ("fill.dump",),
        ),
        "fill-no-radius": (job(post__fill_DOT_dump=drop("radius")), "refuse", ("fill.dump",)),
        "fill-zero-radius": (job(post__fill_DOT_dump=col("radius", "0")), "refuse", ("fill.dump",)),
        "fill-outside-tube": (
            job(post__fill_DOT_dump=col("x", lambda v: repr(float(v) + 0.5), every=True)),
            "refuse",
            ("fill.dump",),
        ),
        "fill-is-a-pile": (job(post__fill_DOT_dump=pile), "either", ("fill.dump",)),
        "params-missing": (job(params_DOT_json=None), "either", ("params.json",)),
        "params-empty": (job(params_DOT_json=b""), "either", ("params.json",)),
        "params-not-json": (job(params_DOT_json=b"{tube_diameter: 0.05"), "either", ("params.json",)),
        "params-a-list": (job(params_DOT_json=b"[0.05, 1271]"), "either", ("params.json",)),
        "params-a-number": (job(params_DOT_json=b"0.05"), "either", ("params.json",)),
        "params-no-tube": (
            job(params_DOT_json=json.dumps({"bean_density": 1271.0}).encode()),
            "either",
            ("params.json",),
        ),
        "params-tube-text": (job(params_DOT_json=pj(tube_diameter="abc")), "either", ("params.json",)),
        "params-tube-null": (job(params_DOT_json=pj(tube_diameter=None)), "either", ("params.json",)),
        "params-tube-bool": (job(params_DOT_json=pj(tube_diameter=True)), "either", ("params.json",)),
        "params-tube-negative": (job(params_DOT_json=pj(tube_diameter=-0.05)), "either", ("params.json",)),
        "params-tube-zero": (job(params_DOT_json=pj(tube_diameter=0)), "either", ("params.json",)),
        "params-tube-nan": (
            job(params_DOT_json=b'{"tube_diameter": NaN, "bean_density": 1271.0}'),
            "either",
            ("params.json",),
        ),
        "params-tube-huge": (job(params_DOT_json=pj(tube_diameter=1e308)), "either", ("params.json",)),
        "params-tube-tiny": (job(params_DOT_json=pj(tube_diameter=1e-9)), "either", ("params.json",)),
        "params-density-zero": (job(params_DOT_json=pj(bean_density=0)), "either", ("params.json",)),
        "params-density-negative": (job(params_DOT_json=pj(bean_density=-1271)), "either", ("params.json",)),
        "params-density-text": (job(params_DOT_json=pj(bean_density="x")), "either", ("params.json",)),
        "params-directory": (job(params_DOT_json=None) + [("mkdir", f"{J}/params.json")], "either", ("params.json",)),
        "clump-missing": (job(bean_DOT_clump=None), "either", ("bean.clump",)),
        "clump-empty": (job(bean_DOT_clump=b""), "either", ("bean.clump",)),
        "clump-blank-lines": (job(bean_DOT_clump=b"\n\n\n"), "either", ("bean.clump",)),
        "clump-garbage": (job(bean_DOT_clump=b"hello world\n"), "either", ("bean.clump",)),
        "clump-binary": (job(bean_DOT_clump=bytes(rng.randrange(256) for _ in range(200))), "either", ("bean.clump",)),
        "clump-three-values": (job(bean_DOT_clump=b"0 0 0\n"), "either", ("bean.clump",)),
        "clump-ragged": (job(bean_DOT_clump=b"0 0 0 0.002\n0 0 0\n"), "either", ("bean.clump",)),
        "clump-zero-radius": (job(bean_DOT_clump=b"0 0 0 0\n"), "either", ("bean.clump",)),
        "clump-negative-radius": (job(bean_DOT_clump=b"0 0 0 -0.002825\n"), "either", ("bean.clump",)),
        "clump-nan": (job(bean_DOT_clump=b"nan 0 0 0.002825\n"), "either", ("bean.clump",)),
        "clump-inf": (job(bean_DOT_clump=b"0 0 0 inf\n"), "either", ("bean.clump",)),
        "clump-huge": (job(bean_DOT_clump=b"0 0 0 1e300\n"), "either", ("bean.clump",)),
        "clump-directory": (job(bean_DOT_clump=None) + [("mkdir", f"{J}/bean.clump")], "either", ("bean.clump",)),
    }
    for mut, (setup, expect, hints) in job_damage.items():
        extra = ["--json"] if mut.endswith("-json") else []
        add(
            f"job final.dump {mut}",
            ["measure", f"{{T}}/{J}/post/final.dump", *extra],
            expect,
            setup,
            hints or ("final.dump",),
            hints if expect == "refuse" else (),
            mutation="job-" + mut,
        )
    for mut, (setup, expect, hints) in {
        "valid": (job(), "accept", ()),
        "params-tube-negative": (job(params_DOT_json=pj(tube_diameter=-0.05)), "either", ("params.json",)),
        "clump-empty": (job(bean_DOT_clump=b""), "either", ("bean.clump",)),
        "params-missing": (job(params_DOT_json=None), "either", ("params.json", "CASE")),
    }.items():
        add(
            f"job fill.dump {mut}",
            ["measure", f"{{T}}/{J}/post/fill.dump"],
            expect,
            setup,
            hints or ("fill.dump",),
            mutation="jobfill-" + mut,
        )
    # DUMP itself as a path
    for mut, (path, setup) in {
        "nonexistent": ("{T}/nope.dump", []),
        "directory": ("{T}/adir", [("mkdir", "adir")]),
        "directory-named-fill": ("{T}/fill.dump", [("mkdir", "fill.dump")]),
        "under-a-file": ("{T}/afile/x.dump", [("write", "afile", b"x")]),
        "fifo": ("{T}/fifo", [("fifo", "fifo")]),
        "dev-null": ("/dev/null", []),
        "symlink-loop": ("{T}/loop", [("symlink", "loop", "loop")]),
        "dangling-symlink": ("{T}/dangling", [("symlink", "nowhere", "dangling")]),
        "name-too-long": ("{T}/" + "n" * 300 + ".dump", []),
    }.items():
        short = path.replace("{T}/", "")[:40]
        add(f"DUMP {mut}", ["measure", path], "refuse", setup, (short, path), (short,), mutation="path-" + mut)
    add("DUMP none", ["measure"], "refuse", [], ("DUMP",), mutation="path-none")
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
        elif op[0] == "remove":
            p = T / op[1]
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            elif p.exists() or p.is_symlink():
                p.unlink()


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
        forbidden_before = _forbidden(kind, T)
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
        leftover = sorted(_forbidden(kind, T) - forbidden_before)
        verdict = judge(kind, rc, out, err, hung, launched, before, after, str(T), slurm_called, leftover)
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


def _forbidden(kind, T: Path) -> set[str]:
    """What of the kind's ``forbid`` globs exists under T (files and folders)."""
    return {str(q.relative_to(T)) for pat in kind.forbid for q in T.glob(pat)}


def judge(kind, rc, out, err, hung, launched, before, after, T, slurm_called=False, leftover=()) -> dict:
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
            needs = [n.replace("{T}/", "").replace("{T}", T) for n in kind.needs]
            if not any(h and h in line for h in hints) or "np.float64" in line or "np.int64" in line:
                classes.append("UNNAMED")
            elif any(n not in line for n in needs):
                classes.append("UNNAMED")
    if accepted and kind.expect == "refuse" and not hung:
        classes.append("WRONG_ACCEPT")
    if rc == 2 and not engine and kind.expect == "accept":
        classes.append("WRONG_REFUSE")
    new = {k: v for k, v in after.items() if k not in before}
    tmps = [k for k in after if k.endswith(".tmp")]
    empties = [k for k, v in new.items() if v == 0 and not k.endswith((".rkbcal.lock", "stage.log"))]
    leftover = list(leftover) if not accepted else []  # what a refused kind left that its forbid globs name
    if tmps or (rc != 0 and empties) or leftover:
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
        "leftover": leftover[:5],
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
        "--only",
        default=None,
        help="comma-separated groups (case,set,results,lab,boundary,dump,option,path,wfile,experiment,bulk,"
        "labbulk,response,measure,hopper,drum)",
    )
    ap.add_argument("--match", default=None, help="only the kinds whose name matches this regular expression")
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
            # the newer groups each draw from their own generator (see the module docstring)
            "experiment": lambda: experiment_kinds(random.Random(f"{SEED}:experiment")),
            "bulk": lambda: bulk_kinds(random.Random(f"{SEED}:bulk")),
            "labbulk": lambda: labbulk_kinds(random.Random(f"{SEED}:labbulk")),
            "response": lambda: response_kinds(random.Random(f"{SEED}:response")),
            "measure": lambda: measure_kinds(random.Random(f"{SEED}:measure")),
            "hopper": lambda: hopper_kinds(random.Random(f"{SEED}:hopper")),
            "drum": lambda: drum_kinds(random.Random(f"{SEED}:drum")),
        }
        wanted = a.only.split(",") if a.only else list(groups)
        kinds = [k for g in wanted for k in groups[g]()]
        names = Counter(k.name for k in kinds)
        dup = [n for n, c in names.items() if c > 1]
        for k in kinds:  # names must be unique (they key the before/after comparison)
            if k.name in dup:
                names[k.name] -= 1
                k.name += f" #{names[k.name]}"
        if a.match:
            kinds = [k for k in kinds if re.search(a.match, k.name)]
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
