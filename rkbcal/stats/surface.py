"""The quadratic response surface of a CCD model as fast arrays, and its level sets (paper 3.3.2).

* :class:`Surface`: the model's polynomial in coded units, ``y = b0 + b.x + x'Bx``, vectorised,
  with its exact roots along one axis (:meth:`Surface.axis_roots`).
* :class:`Region`: a box of the factors (coded and natural bounds); ``optimize`` makes it from
  the model and the case's physical ranges (:func:`rkbcal.stages.optimize.make_region`).
* :func:`prediction_range`, :func:`stationary_point`: what the surface can reach in a region.
* :func:`surface_solution_set`: the points of a region where the model predicts the target (RE = 0),
  :func:`closest_to_centre` the recommended one of them.

Pure functions of the model: no file is read or written here.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..errors import InputError
from .designs import coded_column
from .rsm import QuadraticModel, stationary

__all__ = [
    "SOLUTION_TOL_DEG",
    "Surface",
    "Region",
    "relative_error_objective",
    "prediction_range",
    "stationary_point",
    "in_box",
    "snap",
    "level_curve_2d",
    "level_samples",
    "surface_solution_set",
    "solution_frame",
    "closest_to_centre",
    "with_recommended",
]

SOLUTION_TOL_DEG = 0.01  # a listed solution predicts the target within this, deg


# --------------------------------------------------------------------------- the surface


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
    def from_model(cls, model: QuadraticModel) -> Surface:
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


# --------------------------------------------------------------------------- objective and solutions


def relative_error_objective(surface: Surface, target: float):
    """Vectorised RE of natural points (n, k) -> (n,)."""

    def objective(X: np.ndarray) -> np.ndarray:
        return np.abs(surface.natural(X) - target) / abs(target)

    return objective


def prediction_range(
    surface: Surface, region: Region
) -> tuple[tuple[float, np.ndarray | None], tuple[float, np.ndarray | None]]:
    """((min, coded argmin), (max, coded argmax)) of the prediction over the region (argmin/argmax
    None only when no start reached a value below inf)."""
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
    out: list[tuple[float, np.ndarray | None]] = []
    for sign in (1.0, -1.0):
        best_x: np.ndarray | None = None
        best_v = math.inf
        for i in np.argsort(sign * vals)[:5]:
            res = minimize(
                lambda x, sign=sign: sign * float(surface.coded(x)[0]),
                pts[i],
                jac=lambda x, sign=sign: sign * surface.grad_coded(x),
                bounds=list(zip(lo, hi)),
                method="L-BFGS-B",
            )
            x = np.clip(res.x, lo, hi)
            v = sign * float(surface.coded(x)[0])
            if v < best_v:
                best_x, best_v = x, v
        out.append((sign * best_v, best_x))
    return out[0], out[1]


def stationary_point(surface: Surface) -> tuple[str, np.ndarray | None, float]:
    """(nature, coded stationary point, predicted value) of the quadratic, by :func:`rsm.stationary`
    (the CCD's canonical analysis): "minimum", "maximum", "saddle", or "ridge" (no unique stationary
    point: point None, value nan)."""
    nature, xs, _, _ = stationary(surface.b, surface.B)
    if nature == "ridge":
        return nature, None, math.nan
    return nature, xs, float(surface.coded(xs)[0])


def in_box(xc: np.ndarray, region: Region, tol: float = 1e-12) -> bool:
    """The coded point lies in the region (within ``tol``)."""
    return bool(np.all(xc >= region.coded_low - tol) and np.all(xc <= region.coded_high + tol))


def snap(surface: Surface, region: Region, xc: np.ndarray, target: float, axes: Sequence[int]) -> np.ndarray | None:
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


def level_curve_2d(surface: Surface, region: Region, target: float, grid: int) -> list[np.ndarray]:
    """k = 2: the branches of the level curve y = target in the region, vertices exact roots, longest first."""
    import contourpy

    gx = np.linspace(region.coded_low[0], region.coded_high[0], grid)
    gy = np.linspace(region.coded_low[1], region.coded_high[1], grid)
    X, Y = np.meshgrid(gx, gy)
    Z = surface.coded(np.column_stack([X.ravel(), Y.ravel()])).reshape(X.shape)
    lines = contourpy.contour_generator(gx, gy, Z, line_type=contourpy.LineType.Separate).lines(target)
    step = np.array([gx[1] - gx[0], gy[1] - gy[0]])
    branches = []
    for line in lines:
        pts: list[np.ndarray] = []
        for v in np.asarray(line, dtype=float):
            on_edge = [
                j
                for j in range(2)
                if min(abs(v[j] - region.coded_low[j]), abs(v[j] - region.coded_high[j])) <= 1e-9 * step[j]
            ]
            if on_edge:  # keep the boundary coordinate, solve along the other
                axes = [1 - on_edge[0]]
            else:  # solve along the axis the surface changes fastest in
                g = np.abs(surface.grad_coded(v)) * step
                axes = [int(np.argmax(g)), int(np.argmin(g))]
            x = snap(surface, region, v, target, axes)
            if x is not None and np.all(np.abs(x - v) <= 3 * step):
                if not pts or np.any(np.abs(x - pts[-1]) > 1e-12):
                    pts.append(x)
        if pts:
            branches.append(np.array(pts))
    branches.sort(key=len, reverse=True)
    return branches


def level_samples(surface: Surface, region: Region, target: float, samples: int) -> list[np.ndarray]:
    """k = 1: the roots; k > 2: about ``samples`` points of the level set (each factor solved for in turn)."""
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


def surface_solution_set(
    model: QuadraticModel, region: Region, target: float, *, grid: int = 401, samples: int = 2000
) -> pd.DataFrame:
    """Points of the region where the model predicts ``target`` (RE = 0).

    Columns: ``branch`` (k = 2: one connected piece of the level curve, longest
    first; else 0), ``order`` (position along the branch), natural ``S``,
    ``S_coded``, ``predicted_repose_angle``, ``relative_error``,
    ``distance_coded`` (from the region centre) and ``recommended`` (False;
    see :func:`closest_to_centre`).  Empty when the region holds no solution.
    """
    surface = Surface.from_model(model)
    k = len(surface.symbols)
    branches = (
        level_curve_2d(surface, region, target, grid) if k == 2 else level_samples(surface, region, target, samples)
    )
    return solution_frame(model, surface, branches, target)


def solution_frame(
    model: QuadraticModel,
    surface: Surface,
    branches: Sequence[np.ndarray],
    target: float,
    recommended: Sequence[bool] | None = None,
) -> pd.DataFrame:
    """The solutions frame of coded ``branches`` (see :func:`surface_solution_set`); rows off the target dropped."""
    rows = [(b, o, x) for b, pts in enumerate(branches) for o, x in enumerate(pts)]
    symbols = list(surface.symbols)
    if not rows:
        cols = [
            "branch",
            "order",
            *symbols,
            *[coded_column(s) for s in symbols],
            "predicted_repose_angle",
            "relative_error",
            "distance_coded",
            "recommended",
        ]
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
        res = minimize(
            lambda x: float(x @ x),
            start,
            jac=lambda x: 2.0 * x,
            method="SLSQP",
            bounds=region.coded_bounds,
            constraints=[
                {
                    "type": "eq",
                    "fun": lambda x: float(surface.coded(x)[0]) - target,
                    "jac": lambda x: surface.grad_coded(x),
                }
            ],
            options={"ftol": 1e-14, "maxiter": 200},
        )
        x = np.clip(res.x, region.coded_low, region.coded_high)
        g = np.abs(surface.grad_coded(x))
        snapped = snap(surface, region, x, target, list(np.argsort(-g)))
        if (
            snapped is not None
            and np.linalg.norm(snapped) <= np.linalg.norm(start) + 1e-12
            and np.all(np.abs(snapped - x) < 1e-3)
        ):
            best = snapped
    except (ValueError, np.linalg.LinAlgError):  # pragma: no cover - scipy edge cases
        pass
    return best


def with_recommended(
    model: QuadraticModel, surface: Surface, solutions: pd.DataFrame, xr: np.ndarray, target: float
) -> pd.DataFrame:
    """solutions with the recommended point inserted into its branch (recommended=True)."""
    ccols = [coded_column(s) for s in surface.symbols]
    coded = solutions[ccols].to_numpy(dtype=float)
    i = int(np.argmin(np.linalg.norm(coded - xr, axis=1)))
    b = int(solutions.loc[i, "branch"])
    branches = [
        solutions.loc[solutions["branch"] == j, ccols].to_numpy(dtype=float)
        for j in sorted(solutions["branch"].unique())
    ]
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
    return solution_frame(model, surface, branches, target, flags)
