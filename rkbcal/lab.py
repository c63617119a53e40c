"""Lab readings of the beans (paper section 2.1 and 3.1) -> summary table + case fragment.

One CSV per test, recognised by its file name (``docs/lab.md`` has the full
reference):

==========================  ============================  ====================================
file name                   columns                       derived value (per data row)
==========================  ============================  ====================================
``restitution_bean*.csv``   ``H_m,h_m`` (or ``H,h``,      restitution, Eq. 1: sqrt(h / H)
``restitution_acrylic*``    ``H_mm,h_mm``, ``H_cm,h_cm``)
``slip_bean*.csv``          ``alpha_deg`` (or ``alpha``)  static friction: tan(alpha)
``slip_acrylic*.csv``
``rolling_bean*.csv``       ``d_i,d_h,theta_deg`` (or     rolling friction, Eq. 2:
``rolling_acrylic*.csv``    ``d_i_mm,d_h_mm``, ...)       d_i sin(theta) / (d_i cos(theta) + d_h)
``density*.csv``            ``mass_g,volume_ml``          particle density, kg/m3
``bulk_density*.csv``       ``mass_g,volume_ml``          bulk density, kg/m3: the mass of
                            (or ``volume_l``) of the      beans that fills a container of
                            container                     known volume, poured and struck off
``discharge*.csv``          ``mass_g,time_s``             hopper mass flow rate, kg/s: the mass
                            (one timed discharge)         collected over its time (steady flow)
``drum*.csv``               ``angle_deg`` (one            rotating drum's dynamic angle of repose,
                            photograph or frame)          deg: the lab's line fitted to the free
                                                          surface in steady rotation
``tkw*.csv``                ``mass_g``                    thousand-kernel weight, g
``dimensions*.csv``         ``L_mm,W_mm,T_mm``            length, width, thickness, mm
``repose*.csv``             ``side,x,y`` (one photograph) left and right flank angles, deg
``setup*.csv``              ``tube_diameter_mm,``         the lab's raising-cylinder set-up:
                            ``tube_height_mm`` and        tube (inner) and fill, one row
                            ``bean_count`` or
                            ``fill_mass_g``
==========================  ============================  ====================================

``*`` is an optional ``_suffix`` (``restitution_bean_day2.csv``); files of one
kind are pooled. Other columns (a ``note``, a ``sample`` number) are ignored.
Bad readings raise :class:`InputError` naming the file, the line (1-based line
of the file, the header is line 1) and data row (1-based, blank lines not
counted), and the column.

Pure functions (``restitution``, ``static_friction``, ``rolling_friction``,
``particle_density``, ``container_bulk_density``, ``mass_flow_rate``, ``describe``,
``suggest_levels``) carry the formulas;
:func:`analyse_lab` reads the files and writes ``summary.csv``,
``readings.csv``, ``repose.csv``, ``case-fragment.toml`` and ``dimensions.png``.
"""

from __future__ import annotations

import csv
import io
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import cast

import numpy as np
import pandas as pd

from . import pile
from .case import DEFAULT_MEASURAND, DYNAMIC_ANGLE_ALLOWED, MASS_FLOW_RATE_ALLOWED, MEASURANDS
from .errors import InputError
from .limits import MAX_SPREAD, check_float
from .util import atomic_write_csv, atomic_write_text, check_columns_once, ensure_dir

__all__ = [
    "restitution",
    "static_friction",
    "rolling_friction",
    "particle_density",
    "container_bulk_density",
    "mass_flow_rate",
    "describe",
    "suggest_levels",
    "classify",
    "collect_files",
    "read_readings",
    "analyse_lab",
    "LabOutput",
    "KINDS",
    "DEFAULT_SPREAD",
    "FACTOR_OF",
]

DEFAULT_SPREAD = 2.0  # suggested screening levels: mean -/+ DEFAULT_SPREAD * sd
MIN_HALF_WIDTH = 0.10  # ... but never narrower than -/+ 10 % of the mean (n = 1 or sd = 0)
MAX_READING = 1e9  # |value| of any cell read: beyond it a typo (1e200), and the statistics would overflow
RESTITUTION_FLOOR = 0.01  # restitution levels are clipped to [0.01, 1]; friction levels to >= 0

PAIRS = MappingProxyType({"bean": "bean-bean", "acrylic": "bean-acrylic"})
# (quantity, pair) -> case factor name, symbol (paper Table 2)
FACTOR_OF = MappingProxyType(
    {
        ("static_friction", "bean-bean"): ("static_friction_pp", "C"),
        ("rolling_friction", "bean-bean"): ("rolling_friction_pp", "D"),
        ("restitution", "bean-bean"): ("restitution_pp", "E"),
        ("static_friction", "bean-acrylic"): ("static_friction_pw", "F"),
        ("rolling_friction", "bean-acrylic"): ("rolling_friction_pw", "G"),
        ("restitution", "bean-acrylic"): ("restitution_pw", "H"),
    }
)
UNITS = MappingProxyType(
    {
        "restitution": "-",
        "static_friction": "-",
        "rolling_friction": "-",
        "density": "kg/m3",
        "bulk_density": "kg/m3",
        "mass_flow_rate": "kg/s",
        "dynamic_angle": "deg",
        "thousand_kernel_weight": "g",
        "length": "mm",
        "width": "mm",
        "thickness": "mm",
        "repose_angle": "deg",
    }
)
SUMMARY_COLUMNS = ("quantity", "pair", "mean", "sd", "n", "ci95_low", "ci95_high", "unit", "min", "max")
READING_COLUMNS = ("quantity", "pair", "value", "unit", "file", "line", "note")
# left/right/mean: the band rule of the dump extractor; whole_*: the paper's line through the whole side
REPOSE_COLUMNS = (
    "photo",
    "file",
    "left",
    "right",
    "mean",
    "left_r2",
    "right_r2",
    "n_left",
    "n_right",
    "whole_left",
    "whole_right",
    "whole",
    "quality",
)


# --------------------------------------------------------------------------- formulas
def restitution(H: float, h: float) -> float:
    """Coefficient of restitution from drop height H and rebound height h, Eq. 1: sqrt(h/H)."""
    return math.sqrt(h / H)


def static_friction(alpha_deg: float) -> float:
    """Coefficient of static friction from the slip angle of the inclined sheet: tan(alpha)."""
    return math.tan(math.radians(alpha_deg))


def rolling_friction(d_i: float, d_h: float, theta_deg: float) -> float:
    """Coefficient of rolling friction, Eq. 2: d_i sin(theta) / (d_i cos(theta) + d_h).

    d_i: distance rolled down the slope from the start to the shaft; d_h: distance
    rolled on the horizontal sheet; any length unit, the same for both."""
    th = math.radians(theta_deg)
    return d_i * math.sin(th) / (d_i * math.cos(th) + d_h)


def particle_density(mass_g: float, volume_ml: float) -> float:
    """Particle density in kg/m3 from a mass in g and the displaced water volume in ml (cm3)."""
    return 1000.0 * mass_g / volume_ml


def container_bulk_density(mass_g: float, volume_ml: float) -> float:
    """Bulk density in kg/m3: the mass in g of the beans that fill a container of ``volume_ml`` ml,
    poured and struck off level (the standard method)."""
    return 1000.0 * mass_g / volume_ml


def mass_flow_rate(mass_g: float, time_s: float) -> float:
    """A hopper's mass flow rate in kg/s: the mass in g collected in ``time_s`` s of one timed discharge
    (the steady-flow method: the mass that passes between two marks inside the steady flow)."""
    return 1e-3 * mass_g / time_s


def describe(values: Iterable[float]) -> dict:
    """mean, sample sd (ddof 1), n, Student-t 95 % confidence interval of the mean, min, max.

    With one value sd and the interval are NaN."""
    from scipy import stats

    v = np.asarray(list(values), dtype=float)
    n = int(len(v))
    if n == 0:
        return {
            "mean": math.nan,
            "sd": math.nan,
            "n": 0,
            "ci95_low": math.nan,
            "ci95_high": math.nan,
            "min": math.nan,
            "max": math.nan,
        }
    mean = float(v.mean())
    sd = float(v.std(ddof=1)) if n > 1 else math.nan
    if n > 1:
        half = float(stats.t.ppf(0.975, n - 1)) * sd / math.sqrt(n)
        lo, hi = mean - half, mean + half
    else:
        lo = hi = math.nan
    return {
        "mean": mean,
        "sd": sd,
        "n": n,
        "ci95_low": lo,
        "ci95_high": hi,
        "min": float(v.min()),
        "max": float(v.max()),
    }


def suggest_levels(quantity: str, mean: float, sd: float, spread: float = DEFAULT_SPREAD) -> tuple[float, float]:
    """Screening levels (low, high) from the measured readings.

    Rule: mean -/+ ``spread`` * sd, the half-width at least 10 % of the mean
    (so one reading or identical readings still give a range), then clipped to the
    physical range: restitution [0.01, 1], friction >= 0. Values are rounded to 4
    significant digits.
    """
    half = spread * sd if (sd == sd and sd > 0) else 0.0
    half = max(half, MIN_HALF_WIDTH * abs(mean))
    lo, hi = mean - half, mean + half
    if quantity == "restitution":
        lo, hi = max(lo, RESTITUTION_FLOOR), min(hi, 1.0)
    else:
        lo = max(lo, 0.0)
    lo, hi = _sig(lo), _sig(hi)
    if not lo < hi:  # only when the mean sits on a physical bound
        raise InputError(
            f"cannot suggest levels for {quantity}: mean {mean:g} leaves no range inside the physical bounds",
            field=quantity,
        )
    return lo, hi


def _sig(v: float, digits: int = 4) -> float:
    return float(f"{v:.{digits}g}")


# --------------------------------------------------------------------------- files
@dataclass(frozen=True)
class Kind:
    """One test type: how its file is named and read."""

    name: str  # restitution | slip | rolling | density | tkw | dimensions | repose
    pattern: re.Pattern
    # column groups; each group lists alternatives (tuples of column names that go together)
    columns: tuple = ()


KINDS = (
    Kind(
        "restitution",
        re.compile(r"^restitution_(bean|acrylic)(_.*)?$"),
        ((("H_m", "h_m"), ("H_mm", "h_mm"), ("H_cm", "h_cm"), ("H", "h")),),
    ),
    Kind("slip", re.compile(r"^slip_(bean|acrylic)(_.*)?$"), ((("alpha_deg",), ("alpha",)),)),
    Kind(
        "rolling",
        re.compile(r"^rolling_(bean|acrylic)(_.*)?$"),
        (
            (("d_i", "d_h"), ("d_i_m", "d_h_m"), ("d_i_mm", "d_h_mm"), ("d_i_cm", "d_h_cm")),
            (("theta_deg",), ("theta",)),
        ),
    ),
    Kind("density", re.compile(r"^density(_.*)?$"), ((("mass_g",),), (("volume_ml",), ("volume_cm3",)))),
    Kind(
        "bulk_density",
        re.compile(r"^bulk_density(_.*)?$"),
        ((("mass_g",),), (("volume_ml",), ("volume_cm3",), ("volume_l",))),
    ),
    Kind("discharge", re.compile(r"^discharge(_.*)?$"), ((("mass_g",),), (("time_s",),))),
    Kind("drum", re.compile(r"^drum(_.*)?$"), ((("angle_deg",),),)),
    Kind("tkw", re.compile(r"^tkw(_.*)?$"), ((("mass_g",), ("tkw_g",)),)),
    Kind("dimensions", re.compile(r"^dimensions(_.*)?$"), ((("L_mm", "W_mm", "T_mm"), ("L", "W", "T")),)),
    Kind("repose", re.compile(r"^repose(_.*)?$")),
    Kind(
        "setup",
        re.compile(r"^setup(_.*)?$"),
        ((("tube_diameter_mm",),), (("tube_height_mm",),), (("bean_count",), ("fill_mass_g",))),
    ),
)
ALLOWED_NAMES = (
    "restitution_bean, restitution_acrylic, slip_bean, slip_acrylic, rolling_bean, "
    "rolling_acrylic, density, bulk_density, discharge, drum, tkw, dimensions, repose_<photo>, setup "
    "(each .csv, optional _suffix)"
)


def classify(path: str | Path) -> tuple[Kind, str | None]:
    """(kind, pair) of a lab file from its name; pair is 'bean-bean' / 'bean-acrylic' or None."""
    p = Path(path)
    stem = p.stem.lower() if p.suffix.lower() == ".csv" else None
    for kind in KINDS:
        m = kind.pattern.match(stem) if stem is not None else None
        if m:
            pair = PAIRS[m.group(1)] if kind.name in ("restitution", "slip", "rolling") else None
            return kind, pair
    raise InputError(f"file name not recognised; allowed: {ALLOWED_NAMES}", file=str(path))


def collect_files(inputs: Sequence[str | Path]) -> list[Path]:
    """A directory (its *.csv, sorted; other files such as a README are ignored) or CSV files."""
    if not inputs:
        raise InputError("no lab files given; allowed: a directory of CSVs or CSV files", field="lab")
    files: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.is_file() and q.suffix.lower() == ".csv")
            if not found:
                raise InputError("no .csv files in the directory", file=str(p))
            files.extend(found)
        elif p.is_file():
            files.append(p)
        else:
            raise InputError("no such file or directory", file=str(p))
    seen = set()
    out = []
    for f in files:
        key = f.resolve()
        if key not in seen:
            seen.add(key)
            out.append(f)
    return out


@dataclass(frozen=True)
class Row:
    line: int  # 1-based line of the file (header = line 1)
    data_row: int  # 1-based data row, blank lines not counted
    values: dict  # logical column -> float


def _where(row_line: int, data_row: int) -> str:
    return f"line {row_line} (data row {data_row})"


def read_readings(path: str | Path, groups: Sequence[Sequence[Sequence[str]]]) -> tuple[list[str], list[Row]]:
    """Read the numeric columns of one lab CSV.

    ``groups``: per logical group the alternative column-name tuples (the first
    alternative present in the header wins). Returns the chosen column names and
    the rows; blank lines are skipped; every chosen cell must be a finite number.
    """
    name = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise InputError("not a UTF-8 text file", file=name) from None
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror or exc}", file=name) from None
    if "\x00" in text:
        raise InputError("contains a NUL byte (binary data?); allowed: a text CSV file", file=name)
    try:
        records = list(csv.reader(io.StringIO(text)))
    except csv.Error as exc:
        raise InputError(f"not a readable CSV: {exc}", file=name) from None
    numbered = [(i + 1, r) for i, r in enumerate(records) if any(c.strip() for c in r)]
    if not numbered:
        raise InputError("empty file, no header", file=name)
    header_line, header = numbered[0]
    header = [h.strip() for h in header]
    check_columns_once(header, name)
    chosen: list[str] = []
    for alts in groups:
        pick = next((a for a in alts if all(c in header for c in a)), None)
        if pick is None:
            want = " or ".join(",".join(a) for a in alts)
            missing = next(c for c in alts[0] if c not in header)
            raise InputError(f"missing column; allowed: {want} (have: {','.join(header)})", file=name, field=missing)
        chosen.extend(pick)
    index = {c: header.index(c) for c in chosen}
    rows: list[Row] = []
    for k, (line, rec) in enumerate(numbered[1:], start=1):
        if any(c.strip() for c in rec[len(header) :]):
            raise InputError(
                f"{_where(line, k)}: {len(rec)} fields but the header has {len(header)} columns; "
                f"allowed: one field per header column",
                file=name,
            )
        vals = {}
        for col, j in index.items():
            cell = rec[j].strip() if j < len(rec) else ""
            if cell == "":
                raise InputError(f"{_where(line, k)}: empty cell", file=name, field=col)
            try:
                v = float(cell)
            except ValueError:
                raise InputError(f"{_where(line, k)}: non-numeric value {cell!r}", file=name, field=col) from None
            if not math.isfinite(v):
                raise InputError(f"{_where(line, k)}: non-finite value {cell!r}", file=name, field=col)
            if abs(v) > MAX_READING:
                raise InputError(
                    f"{_where(line, k)}: value {cell} is out of range; allowed: a reading within +-{MAX_READING:g}",
                    file=name,
                    field=col,
                )
            vals[col] = v
        rows.append(Row(line, k, vals))
    if not rows:
        raise InputError("no data rows below the header", file=name)
    return chosen, rows


def _bad(path, row: Row, col: str, message: str) -> InputError:
    return InputError(f"{_where(row.line, row.data_row)}: {message}", file=str(path), field=col)


# --------------------------------------------------------------------------- per kind
def _read_restitution(path, kind) -> list[tuple[float, int]]:
    (c_H, c_h), rows = read_readings(path, kind.columns)
    out = []
    for r in rows:
        H, h = r.values[c_H], r.values[c_h]
        if H <= 0:
            raise _bad(path, r, c_H, f"value {H:g} out of range; allowed: drop height H > 0")
        if h < 0:
            raise _bad(path, r, c_h, f"value {h:g} out of range; allowed: rebound height h >= 0")
        if h > H:
            raise _bad(path, r, c_h, f"value {h:g} out of range; allowed: rebound height h <= drop height H = {H:g}")
        out.append((restitution(H, h), r.line))
    return out


def _angle_ok(path, r: Row, col: str) -> float:
    a = r.values[col]
    if not 0.0 < a < 90.0:
        raise _bad(path, r, col, f"value {a:g} out of range; allowed: an angle in (0, 90) deg")
    return a


def _read_slip(path, kind) -> list[tuple[float, int]]:
    (c_a,), rows = read_readings(path, kind.columns)
    return [(static_friction(_angle_ok(path, r, c_a)), r.line) for r in rows]


def _read_rolling(path, kind) -> list[tuple[float, int]]:
    (c_i, c_h, c_t), rows = read_readings(path, kind.columns)
    out = []
    for r in rows:
        d_i, d_h = r.values[c_i], r.values[c_h]
        if d_i <= 0:
            raise _bad(path, r, c_i, f"value {d_i:g} out of range; allowed: d_i > 0")
        if d_h < 0:
            raise _bad(path, r, c_h, f"value {d_h:g} out of range; allowed: d_h >= 0")
        out.append((rolling_friction(d_i, d_h, _angle_ok(path, r, c_t)), r.line))
    return out


def _positive(path, r: Row, col: str) -> float:
    v = r.values[col]
    if v <= 0:
        raise _bad(path, r, col, f"value {v:g} out of range; allowed: > 0")
    return v


def _read_density(path, kind) -> list[tuple[float, int]]:
    (c_m, c_v), rows = read_readings(path, kind.columns)
    return [(particle_density(_positive(path, r, c_m), _positive(path, r, c_v)), r.line) for r in rows]


def _read_bulk_density(path, kind) -> list[tuple[float, int]]:
    """Mass over the container's volume, kg/m3 (a volume in litres is 1000 ml), each reading finite and in
    the interval the experiment allows a bulk density (``Response.allowed``; a subnormal volume would
    otherwise make an infinite one)."""
    from . import experiments

    resp = experiments.get(experiments.DEFAULT_KIND).response("bulk_density")
    (c_m, c_v), rows = read_readings(path, kind.columns)
    per_ml = 1000.0 if c_v == "volume_l" else 1.0
    out = []
    for r in rows:
        mass, volume = _positive(path, r, c_m), _positive(path, r, c_v)
        value = container_bulk_density(mass, per_ml * volume)
        given = f"{volume:g} {c_v.rpartition('_')[2]}"
        out.append(
            (_quotient_in(path, r, c_v, given, c_m, mass, value, "bulk density", resp.allowed, resp.unit), r.line)
        )
    return out


def _quotient_in(path, r: Row, col: str, given: str, c_m: str, mass: float, value: float, what: str, bounds, unit):
    """``value``, a mass over the cell ``col`` (``given``, with its unit), when it is finite and inside the open
    interval ``bounds`` (a tiny divisor would make it infinite); else one line naming the cell."""
    lo, hi = bounds
    if not (math.isfinite(value) and lo < value < hi):
        raise _bad(
            path,
            r,
            col,
            f"value {given}: {c_m} {mass:g} over it is a {what} of {value:g} {unit}; allowed: a {what} in "
            f"({lo:g}, {hi:g}) {unit}",
        )
    return value


def _read_discharge(path, kind) -> list[tuple[float, int]]:
    """One timed discharge per row: the mass collected over its time, kg/s, each rate finite and in the
    interval a hopper's mass flow rate is allowed (case.MASS_FLOW_RATE_ALLOWED; a subnormal time would
    otherwise make an infinite one)."""
    (c_m, c_t), rows = read_readings(path, kind.columns)
    out = []
    for r in rows:
        mass, time = _positive(path, r, c_m), _positive(path, r, c_t)
        value = mass_flow_rate(mass, time)
        rate = _quotient_in(
            path, r, c_t, f"{time:g} s", c_m, mass, value, "mass flow rate", MASS_FLOW_RATE_ALLOWED, "kg/s"
        )
        out.append((rate, r.line))
    return out


def _read_drum(path, kind) -> list[tuple[float, int]]:
    """One dynamic angle of repose per row, deg: the lab's line fitted to the middle of the turning drum's
    free surface in one photograph or video frame, each finite and in case.DYNAMIC_ANGLE_ALLOWED (the
    interval the drum experiment's response allows, so that the fragment loads back into a case)."""
    (c_a,), rows = read_readings(path, kind.columns)
    lo, hi = DYNAMIC_ANGLE_ALLOWED
    out = []
    for r in rows:
        a = r.values[c_a]
        if not lo < a < hi:
            raise _bad(path, r, c_a, f"value {a:g} out of range; allowed: a dynamic angle in ({lo:g}, {hi:g}) deg")
        out.append((a, r.line))
    return out


def _read_tkw(path, kind) -> list[tuple[float, int]]:
    (c_m,), rows = read_readings(path, kind.columns)
    return [(_positive(path, r, c_m), r.line) for r in rows]


def _read_dimensions(path, kind) -> dict[str, list[tuple[float, int]]]:
    cols, rows = read_readings(path, kind.columns)
    out: dict[str, list[tuple[float, int]]] = {"length": [], "width": [], "thickness": []}
    for r in rows:
        for q, c in zip(out, cols):
            out[q].append((_positive(path, r, c), r.line))
    return out


@dataclass(frozen=True)
class Setup:
    """The lab's raising-cylinder set-up: what the simulation must reproduce (SI)."""

    tube_diameter: float  # m, inner
    tube_height: float  # m
    bean_count: int | None
    fill_mass: float | None  # kg
    file: str


def _read_setup(path, kind) -> Setup:
    cols, rows = read_readings(path, kind.columns)
    if len(rows) != 1:
        raise InputError(f"{len(rows)} data rows; allowed: exactly 1 (the lab's tube and fill)", file=str(path))
    r = rows[0]
    from .case import MAX_LENGTH

    for c in cols[:2]:
        if _positive(path, r, c) > MAX_LENGTH * 1e3:
            raise _bad(path, r, c, f"value {r.values[c]:g} mm out of range; allowed: (0, {MAX_LENGTH * 1e3:g}] mm")
    d, h = (_positive(path, r, c) * 1e-3 for c in cols[:2])
    fill_col = cols[2]
    fill = _positive(path, r, fill_col)
    if fill_col == "bean_count":
        if not float(fill).is_integer():
            raise _bad(path, r, fill_col, f"value {fill:g} is not a whole number of beans")
        if fill > 1_000_000:
            raise _bad(path, r, fill_col, f"value {fill:g} out of range; allowed: 1..1000000 beans")
        return Setup(d, h, int(fill), None, str(path))
    return Setup(d, h, None, fill * 1e-3, str(path))


# --------------------------------------------------------------------------- the command
@dataclass
class LabOutput:
    summary: pd.DataFrame  # SUMMARY_COLUMNS, one row per quantity and pair
    readings: pd.DataFrame  # READING_COLUMNS, one row per derived reading
    repose: pd.DataFrame  # REPOSE_COLUMNS, one row per photograph
    fragment: str  # the TOML fragment
    files: dict[str, Path]
    inputs: list[Path]
    spread: float
    notes: list[str] = field(default_factory=list)
    setup: Setup | None = None


QUANTITY_ORDER = (
    "restitution",
    "static_friction",
    "rolling_friction",
    "density",
    "bulk_density",
    "mass_flow_rate",
    "dynamic_angle",
    "thousand_kernel_weight",
    "length",
    "width",
    "thickness",
    "repose_angle",
)


def analyse_lab(
    inputs: Sequence[str | Path],
    out_dir: str | Path = "lab-out",
    *,
    spread: float = DEFAULT_SPREAD,
    measurand: str = DEFAULT_MEASURAND,
) -> LabOutput:
    """Read every lab file, derive the readings, write the summary, fragment and histogram.

    ``measurand`` (case.MEASURANDS): which fit of each traced flank is the repose reading; the
    fragment states it, so that the stages read the simulated piles the same way."""
    spread = check_float(spread, 0.0, MAX_SPREAD, lo_open=True, field="--spread", what="a spread in sd")
    if measurand not in MEASURANDS:
        raise InputError(f"value {measurand!r} is not allowed; allowed: {', '.join(MEASURANDS)}", field="--measurand")
    files = collect_files(inputs)
    classified = [(f, *classify(f)) for f in files]  # every name checked before anything is read
    readings: list[dict] = []
    photos: list[dict] = []
    notes: list[str] = []
    setups: list[Setup] = []

    def add(quantity, pair, values, path, note=""):
        for v, line in values:
            readings.append(
                {
                    "quantity": quantity,
                    "pair": pair,
                    "value": v,
                    "unit": UNITS[quantity],
                    "file": str(path),
                    "line": line,
                    "note": note,
                }
            )

    for path, kind, pair in classified:
        if kind.name == "restitution":
            add("restitution", pair, _read_restitution(path, kind), path)
        elif kind.name == "slip":
            add("static_friction", pair, _read_slip(path, kind), path)
        elif kind.name == "rolling":
            add("rolling_friction", pair, _read_rolling(path, kind), path)
        elif kind.name == "density":
            add("density", "bean", _read_density(path, kind), path)
        elif kind.name == "bulk_density":
            add("bulk_density", "bean", _read_bulk_density(path, kind), path)
        elif kind.name == "discharge":
            add("mass_flow_rate", "bean", _read_discharge(path, kind), path)
        elif kind.name == "drum":
            add("dynamic_angle", "bean", _read_drum(path, kind), path)
        elif kind.name == "tkw":
            add("thousand_kernel_weight", "bean", _read_tkw(path, kind), path)
        elif kind.name == "dimensions":
            for q, vals in _read_dimensions(path, kind).items():
                add(q, "bean", vals, path)
        elif kind.name == "setup":
            setups.append(_read_setup(path, kind))
        elif kind.name == "repose":
            b = pile.boundary_angle(path)
            for side, a in (("left", b.left), ("right", b.right)):
                if not 0.0 < a < 90.0:
                    raise InputError(
                        f"{side} flank angle {a:g} deg out of range; allowed: (0, 90) deg", file=str(path), field=side
                    )
            photos.append({"photo": len(photos) + 1, "file": str(path), **b.to_dict()})
            left, right = (getattr(b, side) for side in _flank_fields(measurand))
            add("repose_angle", "bean", [(left, None)], path, f"left flank, {MEASURANDS[measurand]}")
            add("repose_angle", "bean", [(right, None)], path, f"right flank, {MEASURANDS[measurand]}")

    rd = pd.DataFrame(readings, columns=READING_COLUMNS)
    rd["line"] = rd["line"].astype("Int64")  # blank for the repose flanks (a fit over the file)
    rows = []
    for q in QUANTITY_ORDER:
        sub = rd[rd["quantity"] == q]
        for pair in dict.fromkeys(sub["pair"]):  # file order
            vals = sub.loc[sub["pair"] == pair, "value"]
            rows.append({"quantity": q, "pair": pair, **describe(vals), "unit": UNITS[q]})
    summary = pd.DataFrame(rows, columns=SUMMARY_COLUMNS)
    repose = pd.DataFrame(photos, columns=REPOSE_COLUMNS)

    measured = {(r.quantity, r.pair) for r in summary.itertuples()}
    for (q, pair), (fname, sym) in FACTOR_OF.items():
        if (q, pair) not in measured:
            notes.append(f"no {q.replace('_', ' ')} {pair} readings: factor {sym} ({fname}) not in the fragment")
    if len(setups) > 1:
        raise InputError(
            f"the set-up is given twice (also {setups[0].file}); allowed: one setup*.csv", file=setups[1].file
        )
    setup = setups[0] if setups else None
    if setup is None:
        notes.append(
            "no setup.csv: the lab's tube and fill are not in the fragment, and the simulated angle "
            "depends on them (docs/instrument.md)"
        )
    if repose.empty:
        notes.append("no repose_*.csv photographs: the fragment has no lab repose angles")
    elif len(repose) < 3:
        notes.append(f"{len(repose)} repose photograph(s); the paper uses 3 tests x 2 flanks")
    one = summary[summary["n"] < 2]
    for r in one.itertuples():
        notes.append(f"{r.quantity} {r.pair}: a single reading, no sd or confidence interval")

    fragment = case_fragment(
        summary,
        repose,
        spread=spread,
        sources=[str(f) for f in files],
        setup=setup,
        measurand=measurand,
        bulk_readings=rd.loc[rd["quantity"] == "bulk_density", "value"].tolist(),
        flow_readings=rd.loc[rd["quantity"] == "mass_flow_rate", "value"].tolist(),
        drum_readings=rd.loc[rd["quantity"] == "dynamic_angle", "value"].tolist(),
    )
    out = ensure_dir(out_dir, field="--out", hint="an output folder in a writable place")  # before any file
    paths = {"summary": out / "summary.csv", "readings": out / "readings.csv", "fragment": out / "case-fragment.toml"}
    atomic_write_csv(paths["summary"], summary)
    atomic_write_csv(paths["readings"], rd)
    atomic_write_text(paths["fragment"], fragment)
    if not repose.empty:
        paths["repose"] = out / "repose.csv"
        atomic_write_csv(paths["repose"], repose)
    dims = {q: rd.loc[rd["quantity"] == q, "value"].to_numpy() for q in ("length", "width", "thickness")}
    if all(len(v) for v in dims.values()):
        paths["dimensions"] = out / "dimensions.png"
        dimensions_figure(dims, paths["dimensions"])
    else:
        notes.append("no dimensions.csv: no dimensions.png")
    return LabOutput(summary, rd, repose, fragment, paths, files, spread, notes, setup)


def _flank_fields(measurand: str) -> tuple[str, str]:
    """The left and right readings of a traced photograph (pile.BoundaryAngle, repose.csv) by measurand."""
    return ("whole_left", "whole_right") if measurand == "whole" else ("left", "right")


def _toml_float(v: float) -> str:
    s = f"{v:.6g}"
    return s if any(ch in s for ch in ".en") else s + ".0"


def case_fragment(
    summary: pd.DataFrame,
    repose: pd.DataFrame,
    *,
    spread: float = DEFAULT_SPREAD,
    sources: Sequence[str] = (),
    setup: Setup | None = None,
    measurand: str = DEFAULT_MEASURAND,
    bulk_readings: Sequence[float] = (),
    flow_readings: Sequence[float] = (),
    drum_readings: Sequence[float] = (),
) -> str:
    """TOML to paste into a case: ``[lab]`` and one ``[factors.<name>]`` per measured pair.
    ``bulk_readings``: the bulk densities (kg/m3), one per container fill; ``flow_readings``: the hopper's
    mass flow rates (kg/s), one per timed discharge; ``drum_readings``: the rotating drum's dynamic angles
    (deg), one per photograph of the free surface."""
    get = {(r.quantity, r.pair): r for r in summary.itertuples()}
    lines = [
        "# Generated by `rkbcal lab`" + (f" from {len(sources)} file(s)" if sources else "") + ".",
        "# Paste over the case's [lab] table and the [factors.*] tables of the same name",
        "# (TOML does not allow a table twice). Factors A (poisson_bean) and B (youngs_modulus_bean)",
        "# are not measured in the lab (the paper takes them from the EDEM database and literature).",
        f"# Levels rule: low/high = mean -/+ {spread:g} sd of the readings, half-width at least",
        f"# {MIN_HALF_WIDTH:.0%} of the mean, clipped to the physical range (restitution "
        f"[{RESTITUTION_FLOOR:g}, 1], friction >= 0);",
        "# default = the measured mean.",
    ]
    for q, label in (
        ("density", "bean.density"),
        ("thousand_kernel_weight", "thousand-kernel weight"),
        ("length", "bean length"),
        ("width", "bean width"),
        ("thickness", "bean thickness"),
    ):
        r = get.get((q, "bean"))
        if r is not None:
            sd = "" if math.isnan(r.sd) else f", sd {r.sd:.4g}"
            hint = " (set [bean] density to this)" if q == "density" else ""
            lines.append(f"# measured {label}: {r.mean:.5g} {r.unit}{sd}, n {r.n}{hint}")
    bulk = get.get(("bulk_density", "bean"))
    flow = get.get(("mass_flow_rate", "bean"))
    drum = get.get(("dynamic_angle", "bean"))
    if not repose.empty or setup is not None or any(r is not None for r in (bulk, flow, drum)):
        lines += ["", "[lab]"]
    if not repose.empty:
        angles = [float(getattr(p, side)) for p in repose.itertuples() for side in _flank_fields(measurand)]
        lines += [
            f"# {len(repose)} photograph(s) x 2 flanks (left, right per photograph), {MEASURANDS[measurand]}",
            f'measurand = "{measurand}"',
            'readings_source = "measured"',
            "repose_angles = [" + ", ".join(f"{a:.2f}" for a in angles) + "]",
            f"repose_angle_mean = {float(np.mean(angles)):.3f}",
        ]
    if bulk is not None and bulk_readings:
        values = [float(v) for v in bulk_readings]
        lines += [
            f"# bulk density: {len(values)} container fill(s), mass over the container's volume",
            "bulk_densities = [" + ", ".join(f"{v:.1f}" for v in values) + "]",
        ]
    if flow is not None and flow_readings:
        rates = [float(v) for v in flow_readings]
        lines += [
            f"# mass flow rate: {len(rates)} timed discharge(s) of the lab's hopper, the steady-flow method: the",
            "# mass collected between two marks inside the steady flow over the time between them (docs/lab.md)",
            "mass_flow_rates = [" + ", ".join(_toml_float(v) for v in rates) + "]",
        ]
    if drum is not None and drum_readings:
        dyn = [float(v) for v in drum_readings]
        lines += [
            f"# dynamic angle of repose: {len(dyn)} photograph(s) of the lab's drum in steady rotation, a line",
            "# fitted to the middle of the free surface in the mid-section (docs/lab.md)",
            # as read (shortest repr): a reading rounded to 90.00 or 0.00 would not load back into a case
            "dynamic_angles = [" + ", ".join(repr(a) for a in dyn) + "]",
        ]
    if setup is not None:
        fill_mass = cast(float, setup.fill_mass)  # when bean_count is None (_read_setup sets exactly one)
        lines += [
            f"# the lab's raising cylinder ({setup.file}): the simulation reproduces this tube and fill;",
            "# leave geometry.cylinder_diameter, geometry.cylinder_height and process.bean_count out",
            f"tube_diameter = {_toml_float(setup.tube_diameter)}   # m, inner",
            f"tube_height = {_toml_float(setup.tube_height)}     # m",
            f"bean_count = {setup.bean_count}"
            if setup.bean_count is not None
            else f"fill_mass = {_toml_float(fill_mass)}       # kg (bean count = mass / bean mass)",
        ]
    for (q, pair), (fname, sym) in FACTOR_OF.items():
        r = get.get((q, pair))
        if r is None:
            continue
        lo, hi = suggest_levels(q, r.mean, r.sd, spread)
        default = min(max(_sig(r.mean), lo), hi)
        sd = "n/a" if math.isnan(r.sd) else f"{r.sd:.4g}"
        lines += [
            "",
            f"[factors.{fname}]",
            f"# {q.replace('_', ' ')} {pair}: mean {r.mean:.4g}, sd {sd}, n {r.n}, readings {r.min:.4g}..{r.max:.4g}",
            f'symbol = "{sym}"',
            f"default = {_toml_float(default)}",
            f"low = {_toml_float(lo)}",
            f"high = {_toml_float(hi)}",
        ]
    return "\n".join(lines) + "\n"


def dimensions_figure(dims: dict, path: str | Path) -> Path:
    """Histograms of L, W, T with the fitted normal curve (paper Figure 7)."""
    from scipy import stats

    from .plots import plt, save_figure

    labels = {"length": "Length L", "width": "Width W", "thickness": "Thickness T"}
    colours = {"length": "#1b9e77", "width": "#d95f02", "thickness": "#7570b3"}
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.4))
    for ax, (q, v) in zip(axes, dims.items()):
        v = np.asarray(v, dtype=float)
        bins = max(5, min(25, int(math.ceil(math.sqrt(len(v))))))
        counts, edges, _ = ax.hist(v, bins=bins, color=colours[q], edgecolor="black", linewidth=0.5, alpha=0.8)
        if len(v) > 1 and v.std(ddof=1) > 0:
            mu, sd = float(v.mean()), float(v.std(ddof=1))
            xs = np.linspace(edges[0], edges[-1], 200)
            ax.plot(
                xs,
                stats.norm.pdf(xs, mu, sd) * len(v) * (edges[1] - edges[0]),
                color="black",
                linewidth=1.2,
                label="normal fit",
            )
            ax.set_title(f"{labels[q]}: {mu:.2f} ± {sd:.2f} mm (n={len(v)})", fontsize=10)
        else:
            ax.set_title(f"{labels[q]}: {float(v.mean()):.2f} mm (n={len(v)})", fontsize=10)
        ax.set_xlabel(f"{labels[q]} / mm")
        ax.set_ylabel("number of beans")
        ax.grid(alpha=0.3)
    fig.suptitle("Dimension distributions of the beans", fontsize=11)
    fig.tight_layout()
    return save_figure(fig, path, dpi=130, tight=False)
