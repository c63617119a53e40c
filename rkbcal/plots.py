"""Figures for the statistics stages: Pareto chart (paper Fig. 11), RSM contour, calibrate's GP surface.

Each function draws with matplotlib's Agg backend (no display needed) and
writes one PNG atomically (temp file in the target folder + ``os.replace``),
so a crashed run never leaves a half-written figure.  Returns the path.
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless: set before pyplot is imported
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from scipy import stats

from .errors import InputError
from .stats.designs import coded_column
from .stats.gp import Box, Surrogate, log_prob_within, set_quantile
from .stats.rsm import QuadraticModel, ScreeningResult
from .util import atomic_write_bytes

__all__ = ["save_figure", "pareto_chart", "surface_contour", "calibrate_surface_plot"]

POSITIVE = "#d95f02"  # orange: raising the factor raises the response
NEGATIVE = "#1f78b4"  # blue: raising the factor lowers it


def save_figure(fig, path: str | os.PathLike, *, dpi: int = 150, tight: bool = True) -> Path:
    """Write ``fig`` as a PNG atomically (its folder made if needed), close it; the path.

    ``tight``: crop to the drawn area (``bbox_inches="tight"``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    if tight:
        fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    else:
        fig.savefig(buf, format="png", dpi=dpi)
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
    return save_figure(fig, path)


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

    def span(f) -> tuple[float, float]:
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
    ax.add_patch(
        plt.Rectangle(
            (fx.low, fy.low),
            fx.high - fx.low,
            fy.high - fy.low,
            fill=False,
            edgecolor="white",
            linestyle=":",
            linewidth=1,
        )
    )
    if pts is not None and len(pts):
        ax.scatter(
            _natural_column(pts, fx),
            _natural_column(pts, fy),
            c="white",
            edgecolors="black",
            s=30,
            zorder=3,
            label="design points",
        )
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
    return save_figure(fig, path)


# --------------------------------------------------------------------------- calibrate: the GP surface


def calibrate_surface_plot(
    sur: Surrogate,
    symbols,
    fs,
    box: Box,
    target: float,
    delta: float,
    best_x,
    reused: Sequence,
    own: Sequence,
    status: str,
    path: Path,
    df: float | None = None,
    response: str = "repose_angle",
    unit: str = "deg",
) -> Path:
    """``calibrate``'s surface.png: the GP's posterior mean with the target contour (+- tolerance) and the runs
    (the stage's observations: ``x``, ``y``, ``key``, ``row['kind']``); beside it the map of P.
    ``response``, ``unit``: what the GP predicts (the primary target's)."""
    words = response.replace("_", " ")
    from matplotlib.ticker import FuncFormatter

    k = len(symbols)
    lo, hi = box.lo, box.hi
    ub = box.unit(best_x)
    if k == 1:
        g = np.linspace(0.0, 1.0, 400)[:, None]
        mu, sd = sur.predict(g)
        x = box.natural(g)[:, 0]
        fig, ax = plt.subplots(figsize=(6.8, 4.6))
        ax.fill_between(x, mu - 2 * sd, mu + 2 * sd, color="#9ecae1", alpha=0.6, label="posterior mean +- 2 sd")
        ax.plot(x, mu, color="#08519c", label="posterior mean")
        ax.axhspan(target - delta, target + delta, color="red", alpha=0.15)
        ax.axhline(target, color="red", label=f"target {target:g} {unit} +- {delta:.3g}")
        styles: list[tuple[Sequence, dict[str, Any]]] = [
            (reused, dict(marker="s", c="lightgrey", label="reused runs")),
            (own, dict(marker="o", c="white", label="calibrate runs")),
        ]
        for obs, style in styles:
            ok = [o for o in obs if o.y is not None]
            if ok:
                ax.scatter([o.x[0] for o in ok], [o.y for o in ok], edgecolors="black", s=28, zorder=3, **style)
        ax.scatter(
            [best_x[0]],
            [sur.predict(ub[None, :])[0][0]],
            marker="*",
            s=220,
            c="orange",
            edgecolors="black",
            zorder=4,
            label="best point",
        )
        ax.set_xlabel(f"{fs[0].symbol}: {fs[0].name}")
        if box.log[0]:
            ax.set_xscale("log")
        ax.set_ylabel(f"{words}, {unit}")
        ax.set_title(f"GP surrogate ({status})")
        ax.legend(fontsize=8)
        return save_figure(fig, path)
    n = 121
    gx = np.linspace(0.0, 1.0, n)
    GX, GY = np.meshgrid(gx, gx)
    U = np.tile(ub, (n * n, 1))
    U[:, 0], U[:, 1] = GX.ravel(), GY.ravel()
    mu, sd = sur.predict(U)
    MU = mu.reshape(GX.shape)
    PP = np.exp(log_prob_within(mu, sd, target, delta, df)).reshape(GX.shape)
    NAT = box.natural(U)
    XN = NAT[:, 0].reshape(GX.shape)
    YN = NAT[:, 1].reshape(GX.shape)
    fig, axes = plt.subplots(1, 2, figsize=(13.5, 5.4), layout="constrained")
    ax = axes[0]
    filled = ax.contourf(XN, YN, MU, levels=20, cmap="viridis")
    lines = ax.contour(XN, YN, MU, levels=10, colors="white", linewidths=0.5, alpha=0.7)
    ax.clabel(lines, fontsize=7, fmt="%.1f")
    fig.colorbar(filled, ax=ax, label=f"posterior mean {words}, {unit}")
    if MU.min() <= target <= MU.max():
        ax.contour(XN, YN, MU, levels=[target], colors="red", linewidths=2.2)
        ax.plot([], [], color="red", linewidth=2.2, label=f"target {target:g} {unit}")
    for lvl in (target - delta, target + delta):
        if MU.min() <= lvl <= MU.max():
            ax.contour(XN, YN, MU, levels=[lvl], colors="red", linewidths=0.8, linestyles="--")
    ax.plot([], [], color="red", linewidth=0.8, linestyle="--", label=f"+- {delta / target:.1%}")
    G = (np.abs(mu - target) - delta - set_quantile(df) * sd).reshape(GX.shape)
    if G.min() <= 0 <= G.max():
        ax.contour(XN, YN, G, levels=[0.0], colors="orange", linewidths=1.6)
        ax.plot([], [], color="orange", linewidth=1.6, label="95 % solution set")
    axes[1].contourf(XN, YN, PP, levels=np.linspace(0, 1, 11), cmap="magma")
    shown = "RPA" if response == "repose_angle" else words
    fig.colorbar(axes[1].collections[0], ax=axes[1], label=f"P(|{shown} - target| < tolerance)")
    for a in axes:
        _calibrate_points(a, reused, own, best_x)
        a.set_xlabel(f"{fs[0].symbol}: {fs[0].name}" + (" (log scale)" if box.log[0] else ""))
        a.set_ylabel(f"{fs[1].symbol}: {fs[1].name}" + (" (log scale)" if box.log[1] else ""))
        for is_log, axis, setter in ((box.log[0], a.xaxis, a.set_xscale), (box.log[1], a.yaxis, a.set_yscale)):
            if is_log:
                setter("log")
                axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
                axis.set_minor_formatter(FuncFormatter(lambda v, _: f"{v:g}" if f"{v:.0e}"[0] in "235" else ""))
        a.set_xlim(lo[0], hi[0])
        a.set_ylim(lo[1], hi[1])
    others = ", ".join(f"{s}={v:.4g}" for s, v in zip(symbols[2:], best_x[2:]))
    axes[0].set_title(f"GP surrogate, {len(own)} runs ({status})" + (f"; {others}" if others else ""))
    axes[1].set_title("posterior probability of meeting the tolerance")
    axes[0].legend(loc="best", fontsize=7, framealpha=0.8)
    return save_figure(fig, path)


SET_COLOURS = ("#2171b5", "#cb181d", "#238b45", "#6a51a3")  # one per target response, in order


def calibrate_sets_plot(
    parts: Sequence[tuple[Any, Surrogate, float | None]],
    symbols,
    fs,
    box: Box,
    best_x,
    runs: Sequence,
    path: Path,
    *,
    seed: int = 0,
) -> Path:
    """``calibrate``'s sets.png for several targets over two factors: each response's 95 % solution set
    (shaded, its outline and its posterior-mean level line at the target) and the joint set, where all
    are consistent at once (dark fill), with the runs and the best point. ``parts``: (target, GP, df) per
    response, each target with ``name``, ``unit``, ``value``, ``delta``; the other factors at the best point."""
    from matplotlib.patches import Patch

    n = 121
    gx = np.linspace(0.0, 1.0, n)
    GX, GY = np.meshgrid(gx, gx)
    U = np.tile(box.unit(best_x), (n * n, 1))
    U[:, 0], U[:, 1] = GX.ravel(), GY.ravel()
    NAT = box.natural(U)
    XN, YN = NAT[:, 0].reshape(GX.shape), NAT[:, 1].reshape(GX.shape)
    fig, ax = plt.subplots(figsize=(7.6, 6.0), layout="constrained")
    joint = np.ones(GX.shape, dtype=bool)
    handles = []
    for (t, sur, df), colour in zip(parts, SET_COLOURS):
        mu, sd = sur.predict(U)
        gap = (np.abs(mu - t.value) - t.delta - set_quantile(df) * sd).reshape(GX.shape)
        inside = gap <= 0
        joint &= inside
        if inside.any():
            ax.contourf(XN, YN, inside.astype(float), levels=[0.5, 1.5], colors=[colour], alpha=0.22)
            if gap.min() < 0 < gap.max():
                ax.contour(XN, YN, gap, levels=[0.0], colors=[colour], linewidths=1.2)
        MU = np.asarray(mu).reshape(GX.shape)
        if MU.min() <= t.value <= MU.max():
            ax.contour(XN, YN, MU, levels=[t.value], colors=[colour], linewidths=2.0, linestyles="--")
        share = 100 * float(inside.mean())
        handles.append(
            Patch(
                facecolor=colour,
                alpha=0.4,
                label=f"{t.name} {t.value:g} {t.unit} +- {t.delta:.3g}: 95 % set ({share:.3g} % of the view); "
                "dashed: posterior mean on target",
            )
        )
    if joint.any():
        ax.contourf(XN, YN, joint.astype(float), levels=[0.5, 1.5], colors=["black"], alpha=0.45)
    handles.append(
        Patch(facecolor="black", alpha=0.45, label=f"joint set ({100 * float(joint.mean()):.3g} % of the view)")
    )
    _calibrate_points(
        ax, [o for o in runs if o.source != "calibrate"], [o for o in runs if o.source == "calibrate"], best_x
    )
    ax.set_xlabel(f"{fs[0].symbol}: {fs[0].name}" + (" (log scale)" if box.log[0] else ""))
    ax.set_ylabel(f"{fs[1].symbol}: {fs[1].name}" + (" (log scale)" if box.log[1] else ""))
    if box.log[0]:
        ax.set_xscale("log")
    if box.log[1]:
        ax.set_yscale("log")
    ax.set_xlim(box.lo[0], box.hi[0])
    ax.set_ylim(box.lo[1], box.hi[1])
    ax.set_title("solution sets of each target and their intersection")
    points = ax.get_legend_handles_labels()[0]
    ax.legend(handles=handles + points, loc="upper center", bbox_to_anchor=(0.5, -0.12), fontsize=7, ncol=1)
    return save_figure(fig, path)


def _calibrate_points(ax, reused: Sequence, own: Sequence, best_x) -> None:
    def counts(obs) -> dict[tuple, int]:
        c: dict[tuple, int] = {}
        for o in obs:
            c[o.key] = c.get(o.key, 0) + 1
        return c

    rc = counts([o for o in reused if o.y is not None])
    if rc:
        pts = np.array([k for k in rc])
        ax.scatter(
            pts[:, 0],
            pts[:, 1],
            marker="s",
            c="lightgrey",
            edgecolors="black",
            s=[20 + 8 * v for v in rc.values()],
            zorder=3,
            label="reused runs",
        )
    styles = {
        "design": ("o", "white"),
        "search": ("o", "#fdae6b"),
        "refine": ("D", "#74c476"),
        "repeat": ("D", "#238b45"),
        "confirm": ("P", "#e31a1c"),
    }
    for kind, (marker, colour) in styles.items():
        c = counts([o for o in own if o.row.get("kind") == kind])
        if c:
            pts = np.array([k for k in c])
            ax.scatter(
                pts[:, 0],
                pts[:, 1],
                marker=marker,
                c=colour,
                edgecolors="black",
                s=[24 + 10 * v for v in c.values()],
                zorder=4,
                label=f"{kind} runs",
            )
    ax.scatter(
        [best_x[0]], [best_x[1]], marker="*", s=260, c="orange", edgecolors="black", zorder=5, label="best point"
    )
