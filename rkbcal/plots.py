"""Figures for the statistics stages: Pareto chart (paper Fig. 11) and RSM contour.

Each function draws with matplotlib's Agg backend (no display needed) and
writes one PNG atomically (temp file in the target folder + ``os.replace``),
so a crashed run never leaves a half-written figure.  Returns the path.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import matplotlib

matplotlib.use("Agg")  # headless: set before pyplot is imported
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from scipy import stats  # noqa: E402

from .stats.designs import coded_column  # noqa: E402
from .errors import InputError  # noqa: E402
from .stats.rsm import QuadraticModel, ScreeningResult  # noqa: E402
from .util import atomic_write_bytes  # noqa: E402

__all__ = ["pareto_chart", "surface_contour"]

POSITIVE = "#d95f02"  # orange: raising the factor raises the response
NEGATIVE = "#1f78b4"  # blue: raising the factor lowers it


def _save(fig, path: str | os.PathLike) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=150, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return path


def pareto_chart(
    screening_result: ScreeningResult,
    alpha: float = 0.05,
    path: str | os.PathLike = "pareto.png",
    *,
    bonferroni: bool = True,
    names: Mapping[str, str] | None = None,
) -> Path:
    """Horizontal bars of |standardised effect| (t), largest on top, as paper Fig. 11.

    Bars are coloured by the sign of the effect.  The vertical line is the
    two-sided critical t_{alpha/2, df_resid}; with ``bonferroni`` a dashed
    line at t_{alpha/(2m), df_resid} for m effects is added.  ``names`` maps
    symbol -> label (default: the symbol).
    """
    eff = screening_result.effects.sort_values("rank", ascending=False)  # smallest first: barh draws bottom-up
    t = eff["t"].to_numpy(dtype=float)
    labels = [f"{s}" if not names or s not in names else f"{s}: {names[s]}" for s in eff.index]
    df = screening_result.df_resid
    m = len(eff)

    fig, ax = plt.subplots(figsize=(6.5, 0.45 * m + 1.6))
    ax.barh(labels, np.abs(t), color=[POSITIVE if v >= 0 else NEGATIVE for v in t], edgecolor="black", linewidth=0.5)
    if df > 0:
        t_crit = float(stats.t.ppf(1 - alpha / 2, df))
        ax.axvline(t_crit, color="black", linewidth=1.2, label=f"t limit {t_crit:.3f} (α={alpha:g}, df={df})")
        if bonferroni and m > 1:
            t_bonf = float(stats.t.ppf(1 - alpha / (2 * m), df))
            ax.axvline(t_bonf, color="black", linestyle="--", linewidth=1.0, label=f"Bonferroni limit {t_bonf:.3f}")
    ax.bar(0, 0, color=POSITIVE, label="positive effect")  # legend handles for the colours
    ax.bar(0, 0, color=NEGATIVE, label="negative effect")
    ax.set_xlabel("|standardised effect| (t value)")
    ax.set_title(f"Pareto chart of effects on {screening_result.response}")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(axis="x", alpha=0.3)
    return _save(fig, path)


def _as_frame(points: Any) -> pd.DataFrame | None:
    if points is None:
        return None
    if isinstance(points, pd.DataFrame):
        return points
    if isinstance(points, Mapping):
        return pd.DataFrame({k: np.atleast_1d(v) for k, v in points.items()})
    return pd.DataFrame(list(points))


def _natural_column(frame: pd.DataFrame, factor) -> np.ndarray:
    if factor.symbol in frame.columns:
        return frame[factor.symbol].to_numpy(dtype=float)
    if coded_column(factor.symbol) in frame.columns:
        return factor.to_natural(frame[coded_column(factor.symbol)].to_numpy(dtype=float))
    raise InputError(f"points need a {factor.symbol!r} or {coded_column(factor.symbol)!r} column", field=factor.symbol)


def surface_contour(
    model: QuadraticModel,
    target: float | None,
    path: str | os.PathLike = "surface.png",
    points: Any = None,
    solutions: Any = None,
    *,
    axes: Sequence[str] | None = None,
    fixed: Mapping[str, float] | None = None,
    grid: int = 121,
) -> Path:
    """Filled contour of the predicted response over two factors, natural units on the axes.

    ``target`` (e.g. the measured RPA) is drawn as a thick contour line.
    ``points`` (DataFrame/mapping/records with natural ``S`` or ``S_coded``
    columns, default: the model's own design points) are overlaid as dots;
    ``solutions`` as star markers (one row each, optional ``label`` column),
    joined by a line when there are more than a few (a solution curve).
    ``axes`` picks the two symbols (default: the first two); with more than
    two factors the others are held at ``fixed`` natural values or their centre.
    The plotted box spans the factors' low-high region, widened to include
    every point (e.g. CCD axial runs at +-alpha).
    """
    fs = {f.symbol: f for f in model.factors}
    if len(fs) < 2:
        raise InputError("a contour plot needs a model of at least two factors")
    ax_syms = list(axes) if axes is not None else model.symbols[:2]
    if len(ax_syms) != 2 or any(s not in fs for s in ax_syms) or ax_syms[0] == ax_syms[1]:
        raise InputError(f"axes must be two distinct symbols of {model.symbols}, got {ax_syms}", field="axes")
    fx, fy = fs[ax_syms[0]], fs[ax_syms[1]]
    pts = _as_frame(points) if points is not None else model.observations
    sols = _as_frame(solutions)

    def span(f):
        lo, hi = f.low, f.high
        for frame in (pts, sols):
            if frame is not None and len(frame):
                v = _natural_column(frame, f)
                lo, hi = min(lo, float(np.min(v))), max(hi, float(np.max(v)))
        pad = 0.03 * (hi - lo)
        return lo - pad, hi + pad

    gx = np.linspace(*span(fx), grid)
    gy = np.linspace(*span(fy), grid)
    X, Y = np.meshgrid(gx, gy)
    values = {}
    for s, f in fs.items():
        if s == fx.symbol:
            values[s] = X.ravel()
        elif s == fy.symbol:
            values[s] = Y.ravel()
        else:
            values[s] = np.full(X.size, float((fixed or {}).get(s, f.centre)))
    Z = model.predict(values).reshape(X.shape)

    fig, ax = plt.subplots(figsize=(6.8, 5.4))
    filled = ax.contourf(X, Y, Z, levels=20, cmap="viridis")
    lines = ax.contour(X, Y, Z, levels=10, colors="white", linewidths=0.5, alpha=0.7)
    ax.clabel(lines, fontsize=7, fmt="%.1f")
    fig.colorbar(filled, ax=ax, label=f"predicted {model.response}")
    if target is not None and np.nanmin(Z) <= target <= np.nanmax(Z):
        tc = ax.contour(X, Y, Z, levels=[target], colors="red", linewidths=2.5)
        ax.clabel(tc, fmt=lambda v: f"target {v:g}", fontsize=8)
        ax.plot([], [], color="red", linewidth=2.5, label=f"target {model.response} = {target:g}")
    elif target is not None:
        ax.plot([], [], " ", label=f"target {target:g} outside predicted range")
    ax.add_patch(plt.Rectangle((fx.low, fy.low), fx.high - fx.low, fy.high - fy.low,
                               fill=False, edgecolor="white", linestyle=":", linewidth=1))
    if pts is not None and len(pts):
        ax.scatter(_natural_column(pts, fx), _natural_column(pts, fy), c="white", edgecolors="black",
                   s=30, zorder=3, label="design points")
    if sols is not None and len(sols):
        sx, sy = _natural_column(sols, fx), _natural_column(sols, fy)
        if len(sols) > 5:
            ax.plot(sx, sy, color="orange", linewidth=1.5, zorder=4, label="solutions")
        else:
            ax.scatter(sx, sy, marker="*", c="orange", edgecolors="black", s=160, zorder=4, label="solutions")
            if "label" in sols.columns:
                for xv, yv, text in zip(sx, sy, sols["label"]):
                    ax.annotate(str(text), (xv, yv), xytext=(5, 5), textcoords="offset points", fontsize=8)
    ax.set_xlabel(f"{fx.symbol}: {fx.name}" + (f" [{fx.unit}]" if fx.unit else ""))
    ax.set_ylabel(f"{fy.symbol}: {fy.name}" + (f" [{fy.unit}]" if fy.unit else ""))
    others = [s for s in fs if s not in ax_syms]
    title = f"Response surface of {model.response}"
    if others:
        title += " (" + ", ".join(f"{s}={values[s][0]:g}" for s in others) + ")"
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8, framealpha=0.8)
    return _save(fig, path)
