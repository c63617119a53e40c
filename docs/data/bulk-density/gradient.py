"""Issue 26: the gradient of both raising-cylinder responses at the paper's set, and whether the bulk density
pins D. Reads the job records of three work directories (the paper's set, a step in C, a step in D; 8 seeds
each, `rkbcal noise cases/rkb.toml --repeats 8 [--set C=... | --set D=...]`) and prints, per response:

* each point's mean with its 95 % t CI, per-run sd and n;
* the forward-difference gradient in C and in D per coded unit of the paper's box (C 0.1-0.7: 0.3 per unit;
  D 0.02-0.22: 0.1 per unit) with its 95 % Welch CI;
* the angle between the two responses' gradients (coded units; scaling each by its per-run sd changes its
  length, not its direction), and each gradient's length in per-run sds per coded unit;
* the linearised solution sets within +-2 % of each response's mean at the paper's set: the area of the angle's
  band across the box against the area of the two bands' intersection.

Usage: python docs/data/bulk-density/gradient.py W_P0 W_C W_D   (work directories or their committed records)
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
from scipy import stats

HALF = {"C": 0.3, "D": 0.1}  # the paper's box, natural units per coded unit
TOL = 0.02


def values(w: Path) -> tuple[dict, dict[str, list[float]]]:
    point, out = None, {"repose_angle": [], "bulk_density": []}
    for p in sorted((w / "jobs").glob("*/result.json")) if (w / "jobs").is_dir() else ():
        r = json.loads(p.read_text())
        if r.get("status") != "ok":
            continue
        point = point or r["point"]
        resp = r.get("responses") or {}
        a = (resp.get("repose_angle") or {}).get("readings", {}).get("whole")
        b = (resp.get("bulk_density") or {}).get("value")
        if a is not None:
            out["repose_angle"].append(float(a))
        if b is not None:
            out["bulk_density"].append(float(b))
    return point or {}, out


def describe(x) -> dict:
    x = np.asarray(x, float)
    n = len(x)
    m, sd = float(x.mean()), float(x.std(ddof=1)) if n > 1 else math.nan
    h = float(stats.t.ppf(0.975, n - 1)) * sd / math.sqrt(n) if n > 1 else math.nan
    return {"n": n, "mean": m, "sd": sd, "lo": m - h, "hi": m + h}


def welch(a: dict, b: dict) -> tuple[float, float, float]:
    d = b["mean"] - a["mean"]
    va, vb = a["sd"] ** 2 / a["n"], b["sd"] ** 2 / b["n"]
    se = math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va**2 / (a["n"] - 1) + vb**2 / (b["n"] - 1))
    h = float(stats.t.ppf(0.975, df)) * se
    return d, d - h, d + h


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    """The angle (deg, 0-90) between two gradients' lines: the directions of their level sets differ by it."""
    cos = abs(float(a @ b)) / (float(np.linalg.norm(a)) * float(np.linalg.norm(b)))
    return math.degrees(math.acos(min(1.0, cos)))


def main(paths: list[str]) -> None:
    w0, wc, wd = (Path(p) for p in paths)
    (p0, v0), (pc, vc), (pd_, vd) = values(w0), values(wc), values(wd)
    # a step whose directory holds fewer than 2 valid runs is not read yet (a part still to run)
    have = {s: len(v["repose_angle"]) >= 2 for s, v in (("C", vc), ("D", vd))}
    step = {
        "C": (pc["static_friction_pp"] - p0["static_friction_pp"]) / HALF["C"] if have["C"] else math.nan,
        "D": (pd_["rolling_friction_pp"] - p0["rolling_friction_pp"]) / HALF["D"] if have["D"] else math.nan,
    }
    print(f"paper's set C {p0['static_friction_pp']:g}, D {p0['rolling_friction_pp']:g}; steps (coded): {step}")
    grads, means, ses = {}, {}, {}
    for name, unit in (("repose_angle", "deg"), ("bulk_density", "kg/m^3")):
        d0 = describe(v0[name])
        print(f"\n{name} ({unit}):")
        g, se, sds = {}, {}, [d0["sd"] ** 2]
        for label, s, v in (("paper's set", None, v0), ("C step", "C", vc), ("D step", "D", vd)):
            if s is not None and not have[s]:
                print(f"  {label:<12} not run yet ({len(v[name])} runs)")
                g[s] = se[s] = math.nan
                continue
            d = describe(v[name])
            ci = f"95 % CI {d['lo']:.4g}..{d['hi']:.4g}"
            print(f"  {label:<12} mean {d['mean']:.4g} ({ci}), sd {d['sd']:.3g}, n {d['n']}")
            if s is None:
                continue
            sds.append(d["sd"] ** 2)
            diff, lo, hi = welch(d0, d)
            g[s] = diff / step[s]
            se[s] = (hi - lo) / (2 * 1.96) / step[s]  # near enough for the draws below
            print(f"  d/d{s} per coded unit: {g[s]:.4g} (95 % CI {lo / step[s]:.4g}..{hi / step[s]:.4g})")
        pooled = math.sqrt(float(np.mean(sds)))
        grads[name], means[name] = np.array([g["C"], g["D"]]), d0["mean"]
        ses[name] = np.array([se.get("C", math.nan), se.get("D", math.nan)])
        length = np.linalg.norm(grads[name]) / pooled
        print(f"  pooled per-run sd {pooled:.3g} {unit}; gradient length {length:.3g} sd per coded unit")
    ga, gb = grads["repose_angle"], grads["bulk_density"]
    if not (np.isfinite(ga).all() and np.isfinite(gb).all()):
        print("\nthe angle between the gradients and the joint set need both steps")
        return
    theta = _angle(ga, gb)
    # its uncertainty: each gradient component drawn from a normal with its Welch standard error (seeded)
    rng = np.random.default_rng(1)
    draws = [_angle(rng.normal(ga, ses["repose_angle"]), rng.normal(gb, ses["bulk_density"])) for _ in range(20_000)]
    lo, hi = np.percentile(draws, [2.5, 97.5])
    print(
        f"\nangle between the gradients (coded units): {theta:.1f} deg (95 % interval {lo:.1f}..{hi:.1f} by "
        f"drawing the gradients from their standard errors; 90: independent directions, 0: parallel)"
    )
    # linearised +-2 % bands, |g . dx| <= h, in the coded box [-1, 1]^2 centred on the paper's set
    ha = TOL * means["repose_angle"]
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, size=(400_000, 2))
    in_a = np.abs(x @ ga) <= ha
    for tol_b in (TOL, 0.01, 0.005):
        in_b = np.abs(x @ gb) <= tol_b * means["bulk_density"]
        print(
            f"sets in the coded box (area 4), the angle +-2 %: {4 * in_a.mean():.3g}; the bulk density "
            f"+-{100 * tol_b:g} %: {4 * in_b.mean():.3g}; both: {4 * (in_a & in_b).mean():.3g} "
            f"({100 * (in_a & in_b).mean() / max(in_a.mean(), 1e-12):.0f} % of the angle's)"
        )


if __name__ == "__main__":
    main(sys.argv[1:])
