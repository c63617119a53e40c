"""Experimental designs for the calibration stages (paper section 2.3 / 3.3).

Three designs, each returned as one pandas DataFrame:

* :func:`plackett_burman` -- two-level screening design (pydoe ``pbdesign``)
  plus centre points (paper Table 3).
* :func:`ascent_path` -- steepest-ascent path from the first-order model
  (paper Table 5).
* :func:`central_composite` -- rotatable central composite design (pydoe
  ``ccdesign``), in the paper's Table 6 order.

Factors and coding
------------------
A factor is anything with ``symbol``, ``name``, ``low`` and ``high`` (natural
units): a :class:`Factor` (the case's factors are Factors too), any other object
with those attributes, or a mapping with those keys (:func:`as_factor` accepts all three).  With
``centre = (low + high) / 2`` and ``half_range = (high - low) / 2``::

    coded = (natural - centre) / half_range

so ``low`` is coded -1 and ``high`` +1 (axial CCD points lie at +-alpha).

Column convention (all design frames)
-------------------------------------
``point``
    1-based run number (``step`` for the ascent path, 0-based, see there).
``kind``
    ``"factorial"``, ``"axial"`` or ``"center"`` (not in the ascent path).
``A``, ``B``, ... (symbol)
    natural units.
``A_coded``, ``B_coded``, ... (symbol + ``_coded``)
    coded units.

Natural columns come first (symbol order of ``factors``), then coded columns.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np
import pandas as pd
import pydoe

from ..errors import InputError

__all__ = [
    "Factor",
    "PAPER_FACTORS",
    "as_factor",
    "as_factors",
    "coded_column",
    "coded_to_natural",
    "natural_to_coded",
    "check_orthogonal",
    "plackett_burman",
    "ascent_path",
    "central_composite",
    "rotatable_alpha",
]

CODED_SUFFIX = "_coded"


@dataclass(frozen=True)
class Factor:
    """One DEM parameter: paper symbol, name, natural range; the one factor type of rkbcal.

    A design needs only symbol, name, low and high.  The case's factors (paper Table 2,
    :func:`rkbcal.case.load_case`) also carry their default (the value held when the factor is
    not varied), their kind (restitution | friction | poisson | youngs_modulus) and a description."""

    symbol: str
    name: str
    low: float
    high: float
    unit: str = ""
    default: float | None = None  # the case's value when the factor is held
    kind: str = ""  # restitution | friction | poisson | youngs_modulus (case factors)
    description: str = ""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.low) and math.isfinite(self.high)) or not self.low < self.high:
            raise InputError(
                f"factor range must be finite with low < high, got low={self.low}, high={self.high}",
                field=self.symbol,
            )

    @property
    def centre(self) -> float:
        return (self.low + self.high) / 2.0

    @property
    def half_range(self) -> float:
        return (self.high - self.low) / 2.0

    def to_coded(self, natural):
        return (np.asarray(natural, dtype=float) - self.centre) / self.half_range

    def to_natural(self, coded):
        return self.centre + np.asarray(coded, dtype=float) * self.half_range


# Paper Table 2 screening ranges in the units the paper's tables print (B in
# MPa, whereas rkbcal.case keeps Pa); names as in rkbcal.case.FACTOR_TABLE.
PAPER_FACTORS: Mapping[str, Factor] = MappingProxyType(
    {
        f.symbol: f
        for f in (
            Factor("A", "poisson_bean", 0.2, 0.4),
            Factor("B", "youngs_modulus_bean", 13.0, 17.0, "MPa"),
            Factor("C", "static_friction_pp", 0.1, 0.7),
            Factor("D", "rolling_friction_pp", 0.02, 0.22),
            Factor("E", "restitution_pp", 0.13, 0.37),
            Factor("F", "static_friction_pw", 0.22, 0.59),
            Factor("G", "rolling_friction_pw", 0.02, 0.16),
            Factor("H", "restitution_pw", 0.19, 0.55),
        )
    }
)


def as_factor(obj: Any) -> Factor:
    """Turn a Factor, a mapping or any object with symbol/name/low/high into a Factor."""
    if isinstance(obj, Factor):
        return obj
    get = obj.get if isinstance(obj, Mapping) else (lambda key, default=None: getattr(obj, key, default))
    symbol = get("symbol")
    low, high = get("low"), get("high")
    if symbol is None or low is None or high is None:
        raise InputError(f"factor spec needs symbol, low and high, got {obj!r}")
    return Factor(str(symbol), str(get("name", symbol) or symbol), float(low), float(high), str(get("unit", "") or ""))


def as_factors(factors: Iterable[Any] | Mapping[str, Any]) -> tuple[Factor, ...]:
    """Normalise a sequence (or symbol-keyed mapping) of factor specs; symbols must be unique."""
    items = factors.values() if isinstance(factors, Mapping) and not _looks_like_factor(factors) else factors
    out = tuple(as_factor(f) for f in items)
    if not out:
        raise InputError("need at least one factor")
    symbols = [f.symbol for f in out]
    if len(set(symbols)) != len(symbols):
        raise InputError(f"duplicate factor symbols in {symbols}")
    return out


def _looks_like_factor(m: Mapping) -> bool:
    return "symbol" in m and "low" in m


def coded_column(symbol: str) -> str:
    return symbol + CODED_SUFFIX


def natural_to_coded(natural, factors) -> Any:
    """Natural -> coded units.

    ``natural`` may be a DataFrame (columns named by symbol; returns a frame
    with ``<symbol>_coded`` columns, same index), a mapping symbol -> value(s)
    (returns a dict keyed by symbol) or an array ``(n, k)`` / ``(k,)`` in the
    order of ``factors`` (returns an array of the same shape).
    """
    fs = as_factors(factors)
    if isinstance(natural, pd.DataFrame):
        _require_columns(natural, [f.symbol for f in fs])
        return pd.DataFrame(
            {coded_column(f.symbol): f.to_coded(natural[f.symbol].to_numpy()) for f in fs}, index=natural.index
        )
    if isinstance(natural, Mapping):
        return {f.symbol: f.to_coded(natural[f.symbol]) for f in fs if f.symbol in natural}
    arr = np.asarray(natural, dtype=float)
    centre, half = _centre_half(fs)
    return (arr - centre) / half


def coded_to_natural(coded, factors) -> Any:
    """Coded -> natural units; the inverse of :func:`natural_to_coded`.

    A DataFrame input may name its columns ``<symbol>_coded`` or just
    ``<symbol>``; the result has natural columns named by symbol.
    """
    fs = as_factors(factors)
    if isinstance(coded, pd.DataFrame):
        cols = {}
        for f in fs:
            col = coded_column(f.symbol) if coded_column(f.symbol) in coded.columns else f.symbol
            _require_columns(coded, [col])
            cols[f.symbol] = f.to_natural(coded[col].to_numpy())
        return pd.DataFrame(cols, index=coded.index)
    if isinstance(coded, Mapping):
        return {f.symbol: f.to_natural(coded[f.symbol]) for f in fs if f.symbol in coded}
    arr = np.asarray(coded, dtype=float)
    centre, half = _centre_half(fs)
    return centre + arr * half


def _centre_half(fs: Sequence[Factor]) -> tuple[np.ndarray, np.ndarray]:
    return np.array([f.centre for f in fs]), np.array([f.half_range for f in fs])


def _require_columns(df: pd.DataFrame, cols: Sequence[str]) -> None:
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise InputError(f"missing column(s) {missing}; have {list(df.columns)}")


def _frame(coded: np.ndarray, fs: Sequence[Factor], lead: Mapping[str, Any]) -> pd.DataFrame:
    """Assemble lead columns, natural columns (by symbol), then coded columns."""
    natural = coded_to_natural(coded, fs)
    data: dict[str, Any] = dict(lead)
    for j, f in enumerate(fs):
        data[f.symbol] = natural[:, j]
    for j, f in enumerate(fs):
        data[coded_column(f.symbol)] = coded[:, j]
    return pd.DataFrame(data)


def check_orthogonal(design, symbols: Sequence[str] | None = None, tol: float = 1e-9) -> None:
    """Raise InputError unless the two-level runs of a design are balanced and orthogonal.

    ``design`` is a coded array ``(n, k)`` or a DataFrame with ``<symbol>_coded``
    columns.  Centre runs (all coordinates 0) are ignored; for the rest every
    column must sum to zero and every pair of columns must have zero dot
    product -- the property that makes each main effect estimable
    independently of the others.
    """
    if isinstance(design, pd.DataFrame):
        if symbols is None:
            symbols = [c[: -len(CODED_SUFFIX)] for c in design.columns if c.endswith(CODED_SUFFIX)]
        cols = [coded_column(s) for s in symbols]
        _require_columns(design, cols)
        x = design[cols].to_numpy(dtype=float)
    else:
        x = np.asarray(design, dtype=float)
        symbols = list(symbols) if symbols is not None else [f"x{j + 1}" for j in range(x.shape[1])]
    x = x[~np.all(np.abs(x) <= tol, axis=1)]
    sums = x.sum(axis=0)
    bad_sum = [s for s, v in zip(symbols, sums) if abs(v) > tol * max(1, len(x))]
    gram = x.T @ x
    off = gram - np.diag(np.diag(gram))
    bad_pairs = [
        f"{symbols[i]}.{symbols[j]}={off[i, j]:g}"
        for i in range(len(symbols))
        for j in range(i + 1, len(symbols))
        if abs(off[i, j]) > tol * max(1, len(x))
    ]
    if bad_sum or bad_pairs:
        parts = []
        if bad_sum:
            parts.append(f"unbalanced columns {bad_sum} (sums {[round(float(v), 6) for v in sums]})")
        if bad_pairs:
            parts.append(f"non-orthogonal column pairs {bad_pairs}")
        raise InputError("design is not orthogonal: " + "; ".join(parts))


def plackett_burman(factors, center_points: int = 1) -> pd.DataFrame:
    """Plackett-Burman screening design plus ``center_points`` centre runs.

    ``pydoe.pbdesign(k)`` gives the smallest PB matrix with k columns (12 runs
    for the paper's 8 factors).  Columns: ``point``, ``kind``, natural by
    symbol, ``<symbol>_coded``.  The factorial runs are checked to be balanced
    and orthogonal (InputError otherwise) because the main-effects ANOVA relies
    on it.
    """
    fs = as_factors(factors)
    if center_points < 0:
        raise InputError(f"center_points must be >= 0, got {center_points}", field="center_points")
    pb = np.asarray(pydoe.pbdesign(len(fs)), dtype=float)
    check_orthogonal(pb, [f.symbol for f in fs])
    coded = np.vstack([pb, np.zeros((center_points, len(fs)))])
    kind = ["factorial"] * len(pb) + ["center"] * center_points
    return _frame(coded, fs, {"point": np.arange(1, len(coded) + 1), "kind": kind})


def ascent_path(
    coefficients: Mapping[str, float],
    factors,
    step: float,
    n_steps: int,
    base_symbol: str | None = None,
    start: Mapping[str, float] | None = None,
) -> pd.DataFrame:
    """Steepest-ascent path of a first-order model, in coded units.

    ``coefficients`` maps symbol -> coded first-order coefficient for the
    factors that move (e.g. the significant ones); other factors in
    ``factors`` stay at their start value.  The direction is proportional to
    the coefficients.  It is scaled so the base factor (``base_symbol``, by
    default the one with the largest ``|coef|``) moves ``|step|`` coded units
    per step (up if its coefficient is positive, down if negative); factor j
    moves ``step * coef_j / |coef_base|``.  Use a negative step (or negated
    coefficients) for steepest descent.

    ``start`` gives natural values for some or all factors (default: centre).

    Step convention: ``step`` column is 0-based; row 0 is the start point and
    rows 1..n_steps are the moves, so the frame has ``n_steps + 1`` rows.
    Columns: ``step``, natural by symbol, ``<symbol>_coded``.
    """
    fs = as_factors(factors)
    symbols = [f.symbol for f in fs]
    unknown = [s for s in coefficients if s not in symbols]
    if unknown:
        raise InputError(f"coefficients for unknown factor(s) {unknown}; factors are {symbols}")
    if not coefficients:
        raise InputError("need at least one coefficient to define a direction")
    if n_steps < 0:
        raise InputError(f"n_steps must be >= 0, got {n_steps}", field="n_steps")
    coef = np.array([float(coefficients.get(s, 0.0)) for s in symbols])
    if base_symbol is None:
        base = int(np.argmax(np.abs(coef)))
    else:
        if base_symbol not in coefficients:
            raise InputError(f"base_symbol {base_symbol!r} has no coefficient", field="base_symbol")
        base = symbols.index(base_symbol)
    if coef[base] == 0.0:
        raise InputError(f"base factor {symbols[base]} has a zero coefficient: no direction", field="base_symbol")
    delta = step * coef / abs(coef[base])
    origin = np.zeros(len(fs))
    for j, f in enumerate(fs):
        if start is not None and f.symbol in start:
            origin[j] = float(f.to_coded(start[f.symbol]))
    steps = np.arange(n_steps + 1)
    coded = origin[None, :] + steps[:, None] * delta[None, :]
    return _frame(coded, fs, {"step": steps})


def rotatable_alpha(k: int) -> float:
    """Axial distance of a rotatable CCD with a full 2^k factorial: (2^k)^(1/4)."""
    return float((2.0**k) ** 0.25)


def central_composite(factors, center_points: int = 5, alpha: str | float = "rotatable") -> pd.DataFrame:
    """Circumscribed central composite design in the paper's Table 6 order.

    Built with ``pydoe.ccdesign(k, center=(0, center_points), alpha=..., face='ccc')``.
    The factorial +-1 runs map to the factors' low/high; axial runs sit at
    ``centre +- alpha * half_range`` (outside the region for alpha > 1).

    ``alpha`` is ``"rotatable"`` ((2^k)^(1/4), 1.41421 for k=2),
    ``"orthogonal"`` or a number (axial distance in coded units).

    Row order (as Table 6): factorial runs in standard (Yates) order -- the
    first factor alternates fastest: (-,-), (+,-), (-,+), (+,+) -- then axial
    runs (-alpha, +alpha on the first factor, then the second, ...), then the
    centre runs.  Columns: ``point``, ``kind``, natural by symbol,
    ``<symbol>_coded``.
    """
    fs = as_factors(factors)
    k = len(fs)
    if center_points < 0:
        raise InputError(f"center_points must be >= 0, got {center_points}", field="center_points")
    if isinstance(alpha, str):
        if alpha not in ("rotatable", "r", "orthogonal", "o"):
            raise InputError(f"alpha must be 'rotatable', 'orthogonal' or a number, got {alpha!r}", field="alpha")
        raw = np.asarray(pydoe.ccdesign(k, center=(0, center_points), alpha=alpha, face="ccc"), dtype=float)
        target = None
    else:
        target = float(alpha)
        if not target > 0:
            raise InputError(f"alpha must be > 0, got {alpha}", field="alpha")
        raw = np.asarray(pydoe.ccdesign(k, center=(0, center_points), alpha="rotatable", face="ccc"), dtype=float)

    tol = 1e-9
    is_centre = np.all(np.abs(raw) <= tol, axis=1)
    is_factorial = np.all(np.abs(np.abs(raw) - 1.0) <= tol, axis=1)
    is_axial = ~is_centre & ~is_factorial & (np.sum(np.abs(raw) > tol, axis=1) == 1)
    if not np.all(is_centre | is_factorial | is_axial):
        raise RuntimeError("pydoe.ccdesign returned runs that are neither factorial, axial nor centre")
    factorial, axial = raw[is_factorial], raw[is_axial]
    if target is not None:
        axial = np.sign(axial) * target
    elif alpha in ("rotatable", "r") and len(axial):
        got = float(np.max(np.abs(axial)))
        if not math.isclose(got, rotatable_alpha(k), rel_tol=1e-9):
            raise RuntimeError(f"pydoe rotatable alpha {got} differs from (2^k)^(1/4) = {rotatable_alpha(k)}")

    # Yates order: the run index is sum_j [x_j = +1] * 2^j, so factor 1 alternates fastest.
    yates = (factorial > 0).astype(int) @ (2 ** np.arange(k))
    factorial = factorial[np.argsort(yates, kind="stable")]
    # Axial: by factor, minus before plus.
    ax_factor = np.argmax(np.abs(axial), axis=1)
    ax_sign = np.sign(axial[np.arange(len(axial)), ax_factor])
    axial = axial[np.lexsort((ax_sign, ax_factor))]
    n_centre = int(is_centre.sum())
    coded = np.vstack([factorial, axial, np.zeros((n_centre, k))])
    kind = ["factorial"] * len(factorial) + ["axial"] * len(axial) + ["center"] * n_centre
    return _frame(coded, fs, {"point": np.arange(1, len(coded) + 1), "kind": kind})
