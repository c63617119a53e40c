"""Stage ``optimize``: the RSM optimum by GWO and FPA, and the set of all optima (paper 3.3.2, Table 7, Fig. 12).

Input: ``W/ccd/model.json`` (a :class:`rkbcal.stats.rsm.QuadraticModel` dict; extra
keys are ignored) and the measured angle of the case (``lab.repose_angle_mean``
or the mean of ``lab.repose_angles``).

Objective (paper Eq. 3 without the 100 %)::

    RE(x) = |RPA_pred(x) - RPA_measured| / RPA_measured,   x in natural units

minimised over the region by :func:`rkbcal.stats.optimizers.gwo` and
:func:`rkbcal.stats.optimizers.fpa`, each from several seeds.

Region
------
``factorial`` (default): the CCD's factorial box, coded [-1, +1] on every
factor, i.e. the ``low``..``high`` of the model's coding.  This is the region
the paper optimised in: its GWO answer D = 0.0200 is exactly the -1 level, a
point on the region boundary.  It is also the region where the quadratic is
interpolating (the box's corners are design points).  ``axial``: the box
[-alpha, +alpha] that also spans the axial runs; its corners are
extrapolation (a rotatable CCD covers the circle of radius alpha, not the
square).  Either box is intersected with the physical range of each factor
(friction >= 0, restitution in (0, 1], ...).

Identifiability
---------------
One response and k >= 2 parameters: RE = 0 holds on a (k-1)-dimensional level
set, and any optimiser lands somewhere on it depending on its seed.  The stage
therefore computes that set (``solutions.csv``; for k = 2 the level curve,
ordered along each branch; for k = 1 the roots; for k > 2 samples) and picks
the recommended point by a stated rule, :data:`RULE`: the solution closest
to the region centre in coded units.  Every listed solution predicts the
measured angle within :data:`SOLUTION_TOL_DEG` (in practice ~1e-12 deg: each
point is an exact root of the quadratic along one axis).

Outputs (``W/optimize/``)
-------------------------
``history.csv``     algorithm, seed, iteration, best_relative_error
``summary.csv``     one row per algorithm (its best seed, with the spread
                    over seeds) and a ``recommended`` row; also the digest of
                    model.json and the measured angle, so ``validate`` can
                    refuse a stale summary
``solutions.csv``   the RE = 0 set in the region
``convergence.png`` Figure 12: best RE per iteration, every seed, median bold
``surface.png``     response contour with the target line and the solutions
``optimize.json``   settings, region, span of the solution set, notes

No solution in the region (the target is outside the model's predicted range
there): InputError naming the closest point and its RE, and nothing is
written (an earlier summary is left alone; ``validate`` notices it no longer
matches the model or the measured angle only if those changed).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd

from ..case import FRICTION_CEILING, YOUNGS_MODULUS_CEILING, YOUNGS_MODULUS_FLOOR, Case
from ..stats.designs import coded_column, rotatable_alpha
from ..errors import InputError
from ..limits import MAX_ITERATIONS, MAX_OPT_SEEDS, MAX_POPULATION, MIN_POPULATION, check_int
from ..stats.optimizers import OPTIMIZERS, OptimizeResult
from ..stats.rsm import QuadraticModel
from ..util import atomic_write_csv, atomic_write_json
from ..run.workdir import measured_angle, require, stage_dir
from . import stage_case

__all__ = [
    "STAGE", "THRESHOLD", "THRESHOLD_COLUMN", "REGIONS", "SPACES", "RULE", "SOLUTION_TOL_DEG",
    "LoadedModel", "Surface", "Region", "OptimizeOutcome",
    "load_model", "model_digest", "make_region", "relative_error_objective", "prediction_range",
    "solution_set", "closest_to_centre", "optimize", "stationary_point", "stationary_note",
]

STAGE = "optimize"
MODEL_PATH = ("ccd", "model.json")
THRESHOLD = 1e-6  # RE < 1e-6, i.e. 0.0001 %, the paper's Table 7 criterion
THRESHOLD_COLUMN = "iterations_to_1e-6"
REGIONS = ("factorial", "axial")
SPACES = ("natural", "coded")
RULE = "closest to the region centre in coded units"
SOLUTION_TOL_DEG = 0.01
RE_FLOOR = 1e-17  # RE = 0 drawn at this height on the log axis


# --------------------------------------------------------------------------- model


@dataclass(frozen=True, eq=False)
class LoadedModel:
    model: QuadraticModel
    raw: Mapping[str, Any]
    path: Path
    sha256: str
    alpha: float  # axial distance of the design, coded units
    alpha_source: str


def model_digest(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def load_model(workdir: str | Path) -> LoadedModel:
    """Read ``W/ccd/model.json`` tolerantly: only what QuadraticModel.to_dict writes is needed."""
    path = Path(workdir).joinpath(*MODEL_PATH)
    require(path, "ccd")
    data = path.read_bytes()
    try:
        raw = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"not valid JSON ({exc}); allowed: the model.json written by `rkbcal ccd`",
                         file=str(path)) from None
    if not isinstance(raw, dict):
        raise InputError("not a JSON object; allowed: the model.json written by `rkbcal ccd`", file=str(path))
    try:
        model = QuadraticModel.from_dict(raw)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        raise InputError(f"not a quadratic response-surface model ({type(exc).__name__}: {exc}); "
                         f"allowed: the model.json written by `rkbcal ccd`", file=str(path)) from None
    alpha, source = _design_alpha(raw, model)
    return LoadedModel(model, raw, path, hashlib.sha256(data).hexdigest(), alpha, source)


def _number(v) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v) if math.isfinite(v) and v > 0 else None


def _design_alpha(raw: Mapping[str, Any], model: QuadraticModel) -> tuple[float, str]:
    """Axial distance: a key of model.json if the ccd stage wrote one, else the
    largest |coded| value among the fitted runs, else the rotatable value."""
    for where in (raw, raw.get("region"), raw.get("design")):
        if isinstance(where, Mapping):
            a = _number(where.get("alpha"))
            if a is not None:
                return a, "model.json alpha"
    obs = model.observations
    cols = [coded_column(s) for s in model.symbols if coded_column(s) in obs.columns]
    if cols:
        a = float(np.nanmax(np.abs(obs[cols].to_numpy(dtype=float))))
        if math.isfinite(a) and a >= 1.0:
            return a, "largest coded value of the fitted runs"
    return rotatable_alpha(len(model.symbols)), "rotatable CCD value"


_TERM = re.compile(r"^(?:(Intercept)|(\w+?)\^2|(\w+):(\w+)|(\w+))$")


@dataclass(frozen=True, eq=False)
class Surface:
    """The model's polynomial in coded units as ``y = b0 + b.x + x'Bx`` (fast, vectorised)."""

    symbols: tuple[str, ...]
    centre: np.ndarray
    half: np.ndarray
    b0: float
    b: np.ndarray
    B: np.ndarray

    @classmethod
    def from_model(cls, model: QuadraticModel) -> "Surface":
        symbols = tuple(model.symbols)
        idx = {s: i for i, s in enumerate(symbols)}
        k = len(symbols)
        b0, b, B = 0.0, np.zeros(k), np.zeros((k, k))
        for term, c in model.coefficients.items():
            m = _TERM.match(term)
            if m is None:
                raise InputError(f"unknown model term {term!r}", field="terms")
            inter, sq, a1, a2, lin = m.groups()
            try:
                if inter:
                    b0 += c
                elif sq:
                    B[idx[sq], idx[sq]] += c
                elif a1:
                    i, j = idx[a1], idx[a2]
                    B[i, j] += c / 2.0
                    B[j, i] += c / 2.0
                else:
                    b[idx[lin]] += c
            except KeyError as exc:
                raise InputError(f"model term {term!r} names an unknown factor {exc}", field="terms") from None
        centre = np.array([f.centre for f in model.factors])
        half = np.array([f.half_range for f in model.factors])
        return cls(symbols, centre, half, float(b0), b, B)

    def to_coded(self, X) -> np.ndarray:
        return (np.asarray(X, dtype=float) - self.centre) / self.half

    def to_natural(self, Xc) -> np.ndarray:
        return self.centre + np.asarray(Xc, dtype=float) * self.half

    def coded(self, Xc) -> np.ndarray:
        Xc = np.atleast_2d(np.asarray(Xc, dtype=float))
        return self.b0 + Xc @ self.b + np.einsum("ni,ij,nj->n", Xc, self.B, Xc)

    def natural(self, X) -> np.ndarray:
        return self.coded(self.to_coded(np.atleast_2d(X)))

    def grad_coded(self, xc) -> np.ndarray:
        return self.b + 2.0 * self.B @ np.asarray(xc, dtype=float)

    def axis_roots(self, xc: np.ndarray, i: int, target: float) -> np.ndarray:
        """Real roots t of y(x with x_i = t) = target, all other coordinates as in ``xc``."""
        x0 = np.array(xc, dtype=float)
        x0[i] = 0.0
        a = self.B[i, i]
        lin = self.b[i] + 2.0 * (self.B[i] @ x0)
        const = float(self.coded(x0)[0]) - target
        scale = max(abs(lin), abs(const), 1e-300)
        if abs(a) <= 1e-14 * scale:
            return np.array([-const / lin]) if lin != 0 else np.empty(0)
        disc = lin * lin - 4.0 * a * const
        if disc < 0:
            if disc > -1e-12 * lin * lin:  # tangent, lost to rounding
                return np.array([-lin / (2.0 * a)])
            return np.empty(0)
        sq = math.sqrt(disc)
        q = -0.5 * (lin + math.copysign(sq, lin)) if lin != 0 else 0.5 * sq  # stable form
        roots = [q / a, const / q] if q != 0 else [0.0]
        return np.unique(np.array(roots, dtype=float))


# --------------------------------------------------------------------------- region


@dataclass(frozen=True)
class Region:
    kind: str  # "factorial" or "axial"
    half_width: float  # coded: 1 or alpha
    symbols: tuple[str, ...]
    coded_low: np.ndarray
    coded_high: np.ndarray
    low: np.ndarray  # natural
    high: np.ndarray
    notes: tuple[str, ...] = ()

    @property
    def bounds(self) -> list[tuple[float, float]]:
        return [(float(a), float(b)) for a, b in zip(self.low, self.high)]

    @property
    def coded_bounds(self) -> list[tuple[float, float]]:
        return [(float(a), float(b)) for a, b in zip(self.coded_low, self.coded_high)]

    def describe(self) -> str:
        parts = [f"{s} {lo:.6g}..{hi:.6g}" for s, lo, hi in zip(self.symbols, self.low, self.high)]
        return f"{self.kind} box (coded +-{self.half_width:.4g}): " + ", ".join(parts)


def _physical_limits(kind: str) -> tuple[float, float]:
    tiny = 1e-9
    return {
        "friction": (0.0, FRICTION_CEILING),  # case.factor_value_problem's ranges
        "restitution": (tiny, 1.0),
        "poisson": (tiny, 0.5 - tiny),
        "youngs_modulus": (YOUNGS_MODULUS_FLOOR, YOUNGS_MODULUS_CEILING),
    }.get(kind, (-math.inf, math.inf))


def make_region(model: QuadraticModel, kind: str, alpha: float, case: Case | None = None) -> Region:
    if kind not in REGIONS:
        raise InputError(f"unknown region {kind!r}; allowed: {', '.join(REGIONS)}", field="--region")
    w = 1.0 if kind == "factorial" else float(alpha)
    surface = Surface.from_model(model)
    clo = np.full(len(surface.symbols), -w)
    chi = np.full(len(surface.symbols), w)
    notes = []
    if case is not None:
        for j, s in enumerate(surface.symbols):
            try:
                f = case.factor(s)
            except InputError:
                raise InputError(f"the model's factor {s} is not a factor of the case; allowed: "
                                 f"{', '.join(x.symbol for x in case.factors)}", file=case.path, field=s) from None
            plo, phi = _physical_limits(f.kind)
            nlo, nhi = surface.to_natural(clo)[j], surface.to_natural(chi)[j]
            if nlo < plo or nhi > phi:
                clo[j] = max(clo[j], (plo - surface.centre[j]) / surface.half[j])
                chi[j] = min(chi[j], (phi - surface.centre[j]) / surface.half[j])
                notes.append(f"region of {s} clipped to its physical range {plo:g}..{phi:g}")
                if not clo[j] < chi[j]:
                    raise InputError(f"the {kind} region of {s} lies outside its physical range", field=s)
    return Region(kind, w, surface.symbols, clo, chi, surface.to_natural(clo), surface.to_natural(chi), tuple(notes))


# --------------------------------------------------------------------------- objective and solutions


def relative_error_objective(surface: Surface, target: float):
    """Vectorised RE of natural points (n, k) -> (n,)."""

    def objective(X: np.ndarray) -> np.ndarray:
        return np.abs(surface.natural(X) - target) / abs(target)

    return objective


def prediction_range(surface: Surface, region: Region) -> tuple[tuple[float, np.ndarray], tuple[float, np.ndarray]]:
    """((min, coded argmin), (max, coded argmax)) of the prediction over the region."""
    from scipy.optimize import minimize

    k = len(surface.symbols)
    lo, hi = region.coded_low, region.coded_high
    if k <= 3:
        axes = [np.linspace(lo[j], hi[j], 61 if k < 3 else 31) for j in range(k)]
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, k)
    else:
        rng = np.random.default_rng(0)
        pts = lo + (hi - lo) * rng.random((20000, k))
    vals = surface.coded(pts)
    out = []
    for sign in (1.0, -1.0):
        best_x, best_v = None, math.inf
        for i in np.argsort(sign * vals)[:5]:
            res = minimize(lambda x: sign * float(surface.coded(x)[0]), pts[i],
                           jac=lambda x: sign * surface.grad_coded(x), bounds=list(zip(lo, hi)), method="L-BFGS-B")
            x = np.clip(res.x, lo, hi)
            v = sign * float(surface.coded(x)[0])
            if v < best_v:
                best_x, best_v = x, v
        out.append((sign * best_v, best_x))
    return out[0], out[1]


def stationary_point(surface: Surface) -> tuple[str, np.ndarray | None, float]:
    """(nature, coded stationary point, predicted value) of the quadratic: "concave" (B negative
    definite: a maximum), "convex" (positive definite: a minimum), "saddle", or "degenerate"
    (singular B: no unique stationary point; point None, value nan)."""
    ev = np.linalg.eigvalsh(surface.B) if surface.B.size else np.empty(0)
    scale = max(1e-300, float(np.max(np.abs(ev))) if ev.size else 0.0, float(np.max(np.abs(surface.b))))
    if ev.size == 0 or np.min(np.abs(ev)) <= 1e-12 * scale:
        return "degenerate", None, math.nan
    xs = -0.5 * np.linalg.solve(surface.B, surface.b)
    value = float(surface.coded(xs)[0])
    nature = "concave" if np.all(ev < 0) else "convex" if np.all(ev > 0) else "saddle"
    return nature, xs, value


def stationary_note(surface: Surface, region: Region) -> str:
    """``; the surface is concave with its maximum 23.1 deg at C=.., D=.. (outside the box): no
    target above it is reachable anywhere`` for a concave/convex model, else ""."""
    nature, xs, value = stationary_point(surface)
    if nature not in ("concave", "convex") or xs is None:
        return ""
    word, side = ("maximum", "above") if nature == "concave" else ("minimum", "below")
    where = "inside" if _in_box(xs, region) else "outside"
    return (f"; the surface is {nature} with its {word} {value:.4g} deg at "
            f"{_fmt_point(surface.symbols, surface.to_natural(xs))} ({where} the box): no target {side} "
            f"{value:.4g} deg is reachable anywhere")


def _in_box(xc: np.ndarray, region: Region, tol: float = 1e-12) -> bool:
    return bool(np.all(xc >= region.coded_low - tol) and np.all(xc <= region.coded_high + tol))


def _snap(surface: Surface, region: Region, xc: np.ndarray, target: float, axes: Sequence[int]) -> np.ndarray | None:
    """Move ``xc`` along the first of ``axes`` that has a root in the box onto the level set
    (the nearest root); None if no axis does."""
    for i in axes:
        roots = surface.axis_roots(xc, i, target)
        roots = roots[(roots >= region.coded_low[i] - 1e-12) & (roots <= region.coded_high[i] + 1e-12)]
        if roots.size:
            x = np.array(xc, dtype=float)
            x[i] = float(np.clip(roots[np.argmin(np.abs(roots - xc[i]))], region.coded_low[i], region.coded_high[i]))
            return x
    return None


def _curve_2d(surface: Surface, region: Region, target: float, grid: int) -> list[np.ndarray]:
    import contourpy

    gx = np.linspace(region.coded_low[0], region.coded_high[0], grid)
    gy = np.linspace(region.coded_low[1], region.coded_high[1], grid)
    X, Y = np.meshgrid(gx, gy)
    Z = surface.coded(np.column_stack([X.ravel(), Y.ravel()])).reshape(X.shape)
    lines = contourpy.contour_generator(gx, gy, Z, line_type=contourpy.LineType.Separate).lines(target)
    step = np.array([gx[1] - gx[0], gy[1] - gy[0]])
    branches = []
    for line in lines:
        pts = []
        for v in np.asarray(line, dtype=float):
            on_edge = [j for j in range(2) if min(abs(v[j] - region.coded_low[j]), abs(v[j] - region.coded_high[j]))
                       <= 1e-9 * step[j]]
            if on_edge:  # keep the boundary coordinate, solve along the other
                axes = [1 - on_edge[0]]
            else:  # solve along the axis the surface changes fastest in
                g = np.abs(surface.grad_coded(v)) * step
                axes = [int(np.argmax(g)), int(np.argmin(g))]
            x = _snap(surface, region, v, target, axes)
            if x is not None and np.all(np.abs(x - v) <= 3 * step):
                if not pts or np.any(np.abs(x - pts[-1]) > 1e-12):
                    pts.append(x)
        if pts:
            branches.append(np.array(pts))
    branches.sort(key=len, reverse=True)
    return branches


def _samples_nd(surface: Surface, region: Region, target: float, samples: int) -> list[np.ndarray]:
    k = len(surface.symbols)
    if k == 1:
        roots = surface.axis_roots(np.zeros(1), 0, target)
        roots = np.sort(roots[(roots >= region.coded_low[0] - 1e-12) & (roots <= region.coded_high[0] + 1e-12)])
        return [np.clip(roots, region.coded_low[0], region.coded_high[0])[:, None]] if roots.size else []
    n = max(3, int(round(samples ** (1.0 / (k - 1)))))
    pts = []
    for i in range(k):  # every factor in turn is solved for, the others sweep a grid
        others = [j for j in range(k) if j != i]
        axes = [np.linspace(region.coded_low[j], region.coded_high[j], n) for j in others]
        for combo in np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, k - 1):
            x = np.zeros(k)
            x[others] = combo
            for r in surface.axis_roots(x, i, target):
                if region.coded_low[i] - 1e-12 <= r <= region.coded_high[i] + 1e-12:
                    y = x.copy()
                    y[i] = float(np.clip(r, region.coded_low[i], region.coded_high[i]))
                    pts.append(y)
    return [np.array(pts)] if pts else []


def solution_set(model: QuadraticModel, region: Region, target: float, *, grid: int = 401,
                 samples: int = 2000) -> pd.DataFrame:
    """Points of the region where the model predicts ``target`` (RE = 0).

    Columns: ``branch`` (k = 2: one connected piece of the level curve, longest
    first; else 0), ``order`` (position along the branch), natural ``S``,
    ``S_coded``, ``predicted_repose_angle``, ``relative_error``,
    ``distance_coded`` (from the region centre) and ``recommended`` (False;
    see :func:`closest_to_centre`).  Empty when the region holds no solution.
    """
    surface = Surface.from_model(model)
    k = len(surface.symbols)
    branches = _curve_2d(surface, region, target, grid) if k == 2 else _samples_nd(surface, region, target, samples)
    return _solution_frame(model, surface, branches, target)


def _solution_frame(model: QuadraticModel, surface: Surface, branches: Sequence[np.ndarray], target: float,
                    recommended: Sequence[bool] | None = None) -> pd.DataFrame:
    rows = [(b, o, x) for b, pts in enumerate(branches) for o, x in enumerate(pts)]
    symbols = list(surface.symbols)
    if not rows:
        cols = ["branch", "order", *symbols, *[coded_column(s) for s in symbols], "predicted_repose_angle",
                "relative_error", "distance_coded", "recommended"]
        return pd.DataFrame(columns=cols)
    coded = np.array([x for _, _, x in rows])
    natural = surface.to_natural(coded)
    frame = pd.DataFrame({"branch": [b for b, _, _ in rows], "order": [o for _, o, _ in rows]})
    for j, s in enumerate(symbols):
        frame[s] = natural[:, j]
    for j, s in enumerate(symbols):
        frame[coded_column(s)] = coded[:, j]
    pred = model.predict(natural)  # the model's own evaluator, not Surface
    frame["predicted_repose_angle"] = pred
    frame["relative_error"] = np.abs(pred - target) / abs(target)
    frame["distance_coded"] = np.linalg.norm(coded, axis=1)
    frame["recommended"] = list(recommended) if recommended is not None else False
    return frame[np.abs(pred - target) <= SOLUTION_TOL_DEG].reset_index(drop=True)


def closest_to_centre(model: QuadraticModel, region: Region, target: float, solutions: pd.DataFrame) -> np.ndarray:
    """Coded point of the solution set nearest the region centre (the recommended rule).

    Starts from the nearest listed solution and refines it with SLSQP
    (minimise |x|^2 subject to y(x) = target inside the box), then puts it
    exactly on the level set along one axis.  Falls back to the listed point.
    """
    from scipy.optimize import minimize

    surface = Surface.from_model(model)
    ccols = [coded_column(s) for s in surface.symbols]
    start = solutions.loc[solutions["distance_coded"].idxmin(), ccols].to_numpy(dtype=float)
    best = start
    try:
        res = minimize(lambda x: float(x @ x), start, jac=lambda x: 2.0 * x, method="SLSQP",
                       bounds=region.coded_bounds,
                       constraints=[{"type": "eq", "fun": lambda x: float(surface.coded(x)[0]) - target,
                                     "jac": lambda x: surface.grad_coded(x)}],
                       options={"ftol": 1e-14, "maxiter": 200})
        x = np.clip(res.x, region.coded_low, region.coded_high)
        g = np.abs(surface.grad_coded(x))
        snapped = _snap(surface, region, x, target, list(np.argsort(-g)))
        if snapped is not None and np.linalg.norm(snapped) <= np.linalg.norm(start) + 1e-12 \
                and np.all(np.abs(snapped - x) < 1e-3):
            best = snapped
    except (ValueError, np.linalg.LinAlgError):  # pragma: no cover - scipy edge cases
        pass
    return best


def _with_recommended(model: QuadraticModel, surface: Surface, solutions: pd.DataFrame, xr: np.ndarray,
                      target: float) -> pd.DataFrame:
    """solutions with the recommended point inserted into its branch (recommended=True)."""
    ccols = [coded_column(s) for s in surface.symbols]
    coded = solutions[ccols].to_numpy(dtype=float)
    i = int(np.argmin(np.linalg.norm(coded - xr, axis=1)))
    b = int(solutions.loc[i, "branch"])
    branches = [solutions.loc[solutions["branch"] == j, ccols].to_numpy(dtype=float)
                for j in sorted(solutions["branch"].unique())]
    pts = branches[b]
    pos = int(solutions.loc[i, "order"])
    if np.linalg.norm(pts[pos] - xr) <= 1e-12:
        flags_at = (b, pos)
    else:
        # after pos if the next vertex is nearer than the previous one
        prev = np.linalg.norm(pts[pos - 1] - xr) if pos > 0 else math.inf
        nxt = np.linalg.norm(pts[pos + 1] - xr) if pos + 1 < len(pts) else math.inf
        at = pos + 1 if nxt < prev else pos
        branches[b] = np.insert(pts, at, xr, axis=0)
        flags_at = (b, at)
    flags = [(j == flags_at[0] and o == flags_at[1]) for j, p in enumerate(branches) for o in range(len(p))]
    return _solution_frame(model, surface, branches, target, flags)


# --------------------------------------------------------------------------- the stage


@dataclass(frozen=True, eq=False)
class OptimizeOutcome:
    summary: pd.DataFrame
    history: pd.DataFrame
    solutions: pd.DataFrame
    recommended: dict[str, float]  # natural, by symbol
    target: float
    region: Region
    span: dict[str, tuple[float, float]]  # natural min/max of the solution set per factor
    n_branches: int
    runs: dict[str, list[OptimizeResult]]
    notes: list[str]
    paths: dict[str, Path] = field(default_factory=dict)


def _fmt_point(symbols, x) -> str:
    return ", ".join(f"{s}={v:.6g}" for s, v in zip(symbols, x))


def optimize(workdir: str | Path, case: str | Path | None = None, *, seeds: int = 5,
             iterations: int = 1000, population: int = 30, region: str = "factorial",
             algorithms: Sequence[str] = ("gwo", "fpa"), space: str = "coded",
             plots: bool = True, target: float | None = None) -> OptimizeOutcome:
    """Run the optimize stage on W (see the module docstring); returns what it wrote.

    ``space``: the coordinates the swarms move in, ``natural`` (default, as the
    paper) or ``coded``.  The optimum is reported in natural units either way.
    FPA moves by differences and is indifferent to the choice; GWO is not (its
    step ``|C X_leader - X|`` scales with the distance from the origin), and
    in a narrow natural box far from 0 it converges much more slowly.

    ``target``: the angle to reach, deg, instead of the case's lab angle (``--target``).
    """
    if space not in SPACES:
        raise InputError(f"unknown space {space!r}; allowed: {', '.join(SPACES)}", field="--space")
    seeds = check_int(seeds, 1, MAX_OPT_SEEDS, field="--seeds")
    iterations = check_int(iterations, 1, MAX_ITERATIONS, field="--iterations")
    population = check_int(population, MIN_POPULATION, MAX_POPULATION, field="--population")
    unknown = [a for a in algorithms if a not in OPTIMIZERS]
    if unknown:
        raise InputError(f"unknown algorithm {unknown[0]!r}; allowed: {', '.join(OPTIMIZERS)}", field="--algorithms")
    lm = load_model(workdir)
    case, notes = stage_case(workdir, case)
    if target is not None:
        if isinstance(target, bool) or not isinstance(target, (int, float)) or not (
                math.isfinite(target) and 0 < target < 90):
            raise InputError(f"value {target!r} is out of range; allowed: an angle in (0, 90) deg", field="--target")
        target = float(target)
        target_source = "--target"
    else:
        target = measured_angle(case)
        target_source = "lab"
    model = lm.model
    surface = Surface.from_model(model)
    symbols = list(surface.symbols)
    reg = make_region(model, region, lm.alpha, case)
    notes = list(notes) + list(reg.notes)

    # no solution: say so before spending time on the swarms
    (ymin, xmin), (ymax, xmax) = prediction_range(surface, reg)
    if not (ymin - 1e-9 <= target <= ymax + 1e-9):
        xc = xmin if target < ymin else xmax
        y = ymin if target < ymin else ymax
        stationary = stationary_note(surface, reg)
        raise InputError(
            f"no parameter combination in the {reg.kind} region predicts {target:g} deg (the model predicts "
            f"{ymin:.4g}..{ymax:.4g} deg over the box); closest: {_fmt_point(symbols, surface.to_natural(xc))} "
            f"predicting {y:.4g} deg (RE {abs(y - target) / target:.3%}){stationary}; nothing written; allowed: "
            f"a target inside the predicted range, --region axial, or a CCD region around the target",
            file=str(lm.path))

    if space == "natural":
        objective, bounds = relative_error_objective(surface, target), reg.bounds
    else:
        def objective(Xc):
            return np.abs(surface.coded(Xc) - target) / abs(target)
        bounds = reg.coded_bounds
    runs: dict[str, list[OptimizeResult]] = {}
    wall: dict[str, float] = {}
    for name in algorithms:
        fn = OPTIMIZERS[name]
        t0 = time.perf_counter()
        rs = [fn(objective, bounds, population=population, iterations=iterations, seed=s) for s in range(seeds)]
        wall[name] = (time.perf_counter() - t0) / seeds
        if space == "coded":  # report natural positions
            rs = [dataclasses.replace(r, x=surface.to_natural(r.x)) for r in rs]
        runs[name] = rs

    solutions = solution_set(model, reg, target)
    if solutions.empty:  # tangent to the level set: the optimisers' best point is the solution
        best = min((r for rs in runs.values() for r in rs), key=lambda r: r.fun)
        solutions = _solution_frame(model, surface, [surface.to_coded(best.x)[None, :]], target)
        notes.append("the level set only touches the region; the solution set is the optimisers' best point")
    xr = closest_to_centre(model, reg, target, solutions)
    solutions = _with_recommended(model, surface, solutions, xr, target)
    rec = solutions[solutions["recommended"]].iloc[0]
    recommended = {s: float(rec[s]) for s in symbols}
    n_branches = int(solutions["branch"].nunique())
    span = {s: (float(solutions[s].min()), float(solutions[s].max())) for s in symbols}
    if n_branches > 1:
        notes.append(f"the solution set has {n_branches} separate branches in the region")

    history = pd.DataFrame([
        {"algorithm": name, "seed": r.seed, "iteration": it + 1, "best_relative_error": float(v)}
        for name, rs in runs.items() for r in rs for it, v in enumerate(r.history)])

    common = {"measured_repose_angle": target, "target_repose_angle": target, "target_source": target_source,
              "region": reg.kind, "space": space, "seeds": seeds, "iterations": iterations,
              "population": population, "model_sha256": lm.sha256}
    rows = []
    for name, rs in runs.items():
        best = min(rs, key=lambda r: (r.fun, r.seed))
        X = np.array([r.x for r in rs])
        its = np.array([r.iterations_to(THRESHOLD) or np.nan for r in rs], dtype=float)
        reached = its[np.isfinite(its)]
        pred = float(model.predict(best.x[None, :])[0])
        row = {"algorithm": name, **{s: float(best.x[j]) for j, s in enumerate(symbols)},
               "predicted_repose_angle": pred, "relative_error": abs(pred - target) / target,
               THRESHOLD_COLUMN: best.iterations_to(THRESHOLD), "seed": best.seed}
        row.update({
            f"{THRESHOLD_COLUMN}_median": float(np.median(reached)) if reached.size else np.nan,
            f"{THRESHOLD_COLUMN}_min": float(reached.min()) if reached.size else np.nan,
            f"{THRESHOLD_COLUMN}_max": float(reached.max()) if reached.size else np.nan,
            "seeds_reaching_1e-6": int(reached.size),
            "relative_error_max_over_seeds": float(max(r.fun for r in rs)),
            "relative_error_first_iteration_median": float(np.median([r.history[0] for r in rs])),
        })
        for j, s in enumerate(symbols):
            row[f"{s}_min"], row[f"{s}_max"] = float(X[:, j].min()), float(X[:, j].max())
            row[f"{s}_sd"] = float(X[:, j].std(ddof=1)) if len(rs) > 1 else 0.0
        row.update({"distance_coded": float(np.linalg.norm(surface.to_coded(best.x))),
                    "wall_time_per_run_s": wall[name], "rule": "", **common})
        rows.append(row)
    rows.append({"algorithm": "recommended", **recommended,
                 "predicted_repose_angle": float(rec["predicted_repose_angle"]),
                 "relative_error": float(rec["relative_error"]), THRESHOLD_COLUMN: None, "seed": None,
                 "distance_coded": float(rec["distance_coded"]), "rule": RULE, **common})
    summary = pd.DataFrame(rows)
    summary = summary[[c for c in summary.columns if c != "rule"] + ["rule"]]
    for col in (THRESHOLD_COLUMN, "seed", "seeds_reaching_1e-6"):
        summary[col] = summary[col].astype("Int64")

    out = stage_dir(workdir, STAGE)
    paths = {"history": out / "history.csv", "summary": out / "summary.csv", "solutions": out / "solutions.csv",
             "report": out / "optimize.json"}
    if plots:
        paths["convergence"] = convergence_plot(history, out / "convergence.png", target=target)
        paths["surface"] = _surface_plot(model, target, solutions, summary, out / "surface.png")
    report = {
        "stage": STAGE, "measured_repose_angle": target, "target_repose_angle": target,
        "target_source": target_source, "model": str(lm.path), "model_sha256": lm.sha256,
        "region": {"kind": reg.kind, "half_width_coded": reg.half_width, "alpha": lm.alpha,
                   "alpha_source": lm.alpha_source,
                   "natural": {s: [float(a), float(b)] for s, a, b in zip(symbols, reg.low, reg.high)}},
        "predicted_range": [ymin, ymax],
        "settings": {"algorithms": list(algorithms), "space": space, "seeds": seeds, "iterations": iterations,
                     "population": population, "threshold": THRESHOLD},
        "solutions": {"points": int(len(solutions)), "branches": n_branches,
                      "span": {s: list(v) for s, v in span.items()}},
        "recommended": {"rule": RULE, **recommended, "predicted_repose_angle": float(rec["predicted_repose_angle"]),
                        "distance_coded": float(rec["distance_coded"])},
        "notes": notes,
    }
    atomic_write_csv(paths["history"], history)
    atomic_write_csv(paths["solutions"], solutions)
    atomic_write_json(paths["report"], report)
    atomic_write_csv(paths["summary"], summary)  # last: validate reads it
    return OptimizeOutcome(summary, history, solutions, recommended, target, reg, span, n_branches, runs, notes,
                           paths)


# --------------------------------------------------------------------------- figures


def convergence_plot(history: pd.DataFrame, path: str | Path, *, target: float | None = None,
                     threshold: float = THRESHOLD) -> Path:
    """Figure 12: best RE (%) against iteration, log-log; every seed thin, the median bold."""
    from ..plots import _save, plt

    colours = {"gwo": "#1f78b4", "fpa": "#d95f02"}
    labels = {"gwo": "GWO", "fpa": "FPA"}
    fig, ax = plt.subplots(figsize=(6.8, 4.6))
    for name, g in history.groupby("algorithm", sort=False):
        c = colours.get(name, None)
        wide = g.pivot(index="iteration", columns="seed", values="best_relative_error")
        it = wide.index.to_numpy()
        vals = np.maximum(wide.to_numpy(dtype=float), RE_FLOOR) * 100.0
        ax.plot(it, vals, color=c, linewidth=0.6, alpha=0.35)
        ax.plot(it, np.median(vals, axis=1), color=c, linewidth=2.2,
                label=f"{labels.get(name, name)} median of {vals.shape[1]} seed(s)")
    ax.axhline(threshold * 100.0, color="black", linestyle="--", linewidth=1,
               label=f"RE = {threshold * 100:g} %")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel("best relative error, %" + (f" (target {target:g}°)" if target is not None else ""))
    ax.set_title(f"Convergence (RE = 0 drawn at {RE_FLOOR * 100:g} %)")
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=8)
    return _save(fig, path)


def _surface_plot(model: QuadraticModel, target: float, solutions: pd.DataFrame, summary: pd.DataFrame,
                  path: Path) -> Path:
    from ..plots import surface_contour

    symbols = model.symbols
    optima = summary[symbols].copy()
    optima["label"] = summary["algorithm"]
    if len(symbols) == 1:
        return _line_plot(model, target, solutions, optima, path)
    if len(symbols) == 2:
        sols = solutions[solutions["branch"] == 0] if len(solutions[solutions["branch"] == 0]) > 5 else optima
        return surface_contour(model, target, path, solutions=sols[symbols])
    rec = summary[summary["algorithm"] == "recommended"].iloc[0]
    fixed = {s: float(rec[s]) for s in symbols[2:]}
    return surface_contour(model, target, path, solutions=optima, fixed=fixed)


def _line_plot(model: QuadraticModel, target: float, solutions: pd.DataFrame, optima: pd.DataFrame,
               path: Path) -> Path:
    from ..plots import _save, plt

    f = model.factors[0]
    x = np.linspace(f.to_natural(-1.5), f.to_natural(1.5), 400)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ax.plot(x, model.predict(x[:, None]), label=f"predicted {model.response}")
    ax.axhline(target, color="red", label=f"target {target:g}")
    ax.axvspan(f.low, f.high, color="grey", alpha=0.15, label="factorial region")
    ax.scatter(solutions[f.symbol], solutions["predicted_repose_angle"], marker="*", s=150, c="orange",
               edgecolors="black", zorder=3, label="solutions")
    ax.set_xlabel(f"{f.symbol}: {f.name}")
    ax.set_ylabel(model.response)
    ax.legend(fontsize=8)
    return _save(fig, path)
