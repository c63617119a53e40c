"""The chain's confidence region for (C, D): the points where the CCD model's 95 % confidence interval of the
mean angle holds the target, i.e. |y_hat(x) - T| <= t(0.975, df_resid) * se(y_hat(x)), inside the rotatable
design's circle (coded radius <= alpha, cut to C, D >= 0: the corners of the axial box beyond it are
extrapolation, where se grows and the band fans out). Reads W/ccd/model.json (and W/optimize/summary.csv, W/validate/
summary.csv if present); prints the region's extent and the intervals of C at the recommended D and of D at
the recommended C; draws OUT (default chain-surface.png beside this script).

    python docs/data/calibration-rkb/part4_regions.py [W] [--target 22.1] [--out PNG]

W: a work directory or the committed records (default docs/data/calibration-rkb/work-chain-rkb). Seconds.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[2]))
from rkbcal.stages.optimize import load_model  # noqa: E402
from rkbcal.stats import rsm  # noqa: E402


def band(model: rsm.QuadraticModel, coded: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Mean prediction and its standard error at coded points."""
    n = len(next(iter(coded.values())))
    X = rsm._term_columns(coded, model.terms, n)
    beta = np.array([model.coefficients[t] for t in model.terms])
    se = np.sqrt(np.einsum("ij,jk,ik->i", X, model.cov_coded, X))
    return X @ beta, se


def interval(values: np.ndarray, inside: np.ndarray) -> tuple[float, float] | None:
    return (float(values[inside].min()), float(values[inside].max())) if inside.any() else None


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("workdir", nargs="?", default=str(HERE / "work-chain-rkb"))
    ap.add_argument("--target", type=float, default=22.1)
    ap.add_argument("--out", default=str(HERE / "chain-surface.png"))
    a = ap.parse_args(argv)
    w = Path(a.workdir)
    loaded = load_model(w)  # the model and its axial distance, as `rkbcal optimize` reads them
    model, alpha = loaded.model, loaded.alpha
    fc, fd = model.factors
    df = model.statistics.df_resid
    t = stats.t.ppf(0.975, df)
    g = np.linspace(-alpha, alpha, 401)
    cc, dd = np.meshgrid(g, g)
    C, D = fc.to_natural(cc), fd.to_natural(dd)
    ok = (C >= 0) & (D >= 0) & (cc**2 + dd**2 <= alpha**2 + 1e-12)
    y, se = band(model, {fc.symbol: cc.ravel(), fd.symbol: dd.ravel()})
    y, se = y.reshape(cc.shape), se.reshape(cc.shape)
    inside = ok & (np.abs(y - a.target) <= t * se)
    print(f"model: {w / 'ccd' / 'model.json'}; residual df {df}, t {t:.3f}; rmse {model.statistics.std_dev:.3f} deg")
    print(
        f"design circle (coded radius {alpha:.4f}): C {C[ok].min():.4g}..{C[ok].max():.4g}, D {D[ok].min():.4g}..{D[ok].max():.4g}"
    )
    print(
        f"predicted {np.nanmin(y[ok]):.2f}..{np.nanmax(y[ok]):.2f} deg; se of the mean {se[ok].min():.2f}..{se[ok].max():.2f} deg"
    )
    if inside.any():
        print(
            f"95 % region (CI of the mean holds {a.target:g} deg): {inside.sum() / ok.sum():.1%} of the circle; "
            f"C {C[inside].min():.4g}..{C[inside].max():.4g}, D {D[inside].min():.4g}..{D[inside].max():.4g}"
        )
    else:
        print(f"95 % region: empty (no point's CI holds {a.target:g} deg)")
    rec = None
    opt = w / "optimize" / "summary.csv"
    if opt.is_file():
        s = pd.read_csv(opt)
        r = s[s["algorithm"] == "recommended"].iloc[0]
        rec = (float(r[fc.symbol]), float(r[fd.symbol]))
        fine = np.linspace(-alpha, alpha, 20001)
        for name, vary, fixed in ((fc, fine, fd.to_coded(rec[1])), (fd, fine, fc.to_coded(rec[0]))):
            pts = {name.symbol: vary, (fd if name is fc else fc).symbol: np.full_like(vary, fixed)}
            yy, ss = band(model, pts)
            nat = name.to_natural(vary)
            r2 = vary**2 + fixed**2
            iv = interval(nat, (nat >= 0) & (r2 <= alpha**2 + 1e-12) & (np.abs(yy - a.target) <= t * ss))
            other = f"{(fd if name is fc else fc).symbol} = {rec[1] if name is fc else rec[0]:.4g}"
            shown = f"{iv[0]:.4g}..{iv[1]:.4g}" if iv else "empty"
            print(
                f"recommended {fc.symbol}={rec[0]:.4g}, {fd.symbol}={rec[1]:.4g}: {name.symbol} interval at {other}: {shown}"
            )
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, ax = plt.subplots(figsize=(6.4, 5.0), dpi=110)
    cs = ax.contour(C, D, np.where(ok, y, np.nan), levels=12, colors="0.5", linewidths=0.7)
    ax.clabel(cs, fmt="%.0f", fontsize=7)
    ax.contourf(C, D, inside.astype(float), levels=[0.5, 1.5], colors=["tab:orange"], alpha=0.35)
    ax.contour(C, D, np.where(ok, y, np.nan), levels=[a.target], colors="tab:red", linewidths=1.5)
    th = np.linspace(0, 2 * np.pi, 400)
    ax.plot(fc.to_natural(alpha * np.cos(th)), fd.to_natural(alpha * np.sin(th)), "k--", lw=0.7)
    obs = model.observations
    ax.scatter(obs[fc.symbol], obs[fd.symbol], s=18, c="k", label="CCD runs", zorder=3)
    if rec:
        ax.scatter(*rec, marker="*", s=160, c="tab:blue", label="recommended (optimize)", zorder=4)
    ax.set_xlabel(f"{fc.symbol} {fc.name}")
    ax.set_ylabel(f"{fd.symbol} {fd.name}")
    ax.set_title(f"CCD model: {a.target:g}° contour (red), 95 % region (orange) in the design circle", fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(a.out)
    print(f"figure: {a.out}")


if __name__ == "__main__":
    main()
