"""Issue 27, item 3: which responses pin (C, D), measured on real LIGGGHTS runs.

Reads the job records of any number of work directories (or their committed records), each holding runs of
one experiment at one point (`rkbcal noise CASE --repeats 8 [--set C=... --set D=...]`), and prints, for every
response (the repose angle by each of its readings, the bulk density, the flow rate, the dynamic angle):

* each point's mean with its 95 % t CI, per-run sd and n (ok runs only);
* the gradient in C and D per coded unit of the paper's box (C 0.1-0.7: 0.3 per unit; D 0.02-0.22: 0.1 per
  unit), from a weighted least-squares plane through the points' means (weights n / s^2, s the pooled per-run
  sd), with its 95 % CI; with one step each way this is the central difference, with one step the forward one;
* the gradient scaled by the per-run sd (sd per coded unit), and its direction's angle to the reference
  response's (default the repose angle, whole-boundary reading), with a 95 % interval by drawing both
  gradients from their standard errors;
* the area of the linearised 95 % set in the coded box [-1, 1]^2 for the reference alone and for it with each
  other response: the (C, D) where sum_k ((g_k . dx) / s_k)^2 <= chi2_{2, 0.95}, with s_k the SE of a target
  matched by ``--runs`` simulation runs against a lab mean of the same SE (s_k = sd_k sqrt(2 / runs)); a
  linearisation about the centre point, so an estimate of the set's size, not the set;
* CPU-s per run of each experiment (the median of its ok runs).

Usage:
  python bench/identifiability.py W [W ...] [--reference repose_angle:whole] [--runs 8] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy import stats

HALF = {"static_friction_pp": 0.3, "rolling_friction_pp": 0.1}  # natural units per coded unit (paper's box)
CENTRE = {"static_friction_pp": 0.4, "rolling_friction_pp": 0.12}
SYMBOL = {"static_friction_pp": "C", "rolling_friction_pp": "D"}
AXES = tuple(HALF)


def records(w: Path) -> list[dict]:
    jobs = w / "jobs"
    return [json.loads(p.read_text()) for p in sorted(jobs.glob("*/result.json"))] if jobs.is_dir() else []


def response_values(r: dict) -> dict[str, float]:
    """name -> value of one ok record; a response with readings gives name:reading for each."""
    out: dict[str, float] = {}
    for name, rec in (r.get("responses") or {}).items():
        if not isinstance(rec, dict):
            continue
        readings = rec.get("readings")
        if isinstance(readings, dict):
            for k, v in readings.items():
                if isinstance(v, (int, float)) and math.isfinite(v):
                    out[f"{name}:{k}"] = float(v)
        v = rec.get("value")
        if isinstance(v, (int, float)) and math.isfinite(v):
            out[name] = float(v)
    return out


def gather(paths: list[str]) -> tuple[dict, dict]:
    """(values[response][point] -> list, cpu[experiment] -> list); a point is a (C, D) tuple."""
    values: dict[str, dict[tuple, list[float]]] = defaultdict(lambda: defaultdict(list))
    cpu: dict[str, list[float]] = defaultdict(list)
    for p in paths:
        for r in records(Path(p)):
            if r.get("status") != "ok":
                continue
            exp = str(r.get("experiment") or "rcm")
            point = tuple(round(float(r["point"][a]), 10) for a in AXES)
            for name, v in response_values(r).items():
                values[name][point].append(v)
            if isinstance(r.get("cpu_time"), (int, float)):
                cpu[exp].append(float(r["cpu_time"]))
    return values, cpu


def coded(point: tuple) -> np.ndarray:
    return np.array([(point[i] - CENTRE[a]) / HALF[a] for i, a in enumerate(AXES)])


def describe(x) -> dict:
    x = np.asarray(x, float)
    n = len(x)
    m = float(x.mean())
    sd = float(x.std(ddof=1)) if n > 1 else math.nan
    h = float(stats.t.ppf(0.975, n - 1)) * sd / math.sqrt(n) if n > 1 else math.nan
    return {"n": n, "mean": m, "sd": sd, "lo": m - h, "hi": m + h}


def gradient(by_point: dict[tuple, list[float]]) -> dict:
    """WLS plane through the points' means: value = a + g . x (x coded), weights n_i / s^2 with s pooled."""
    pts = [p for p, v in by_point.items() if len(v) >= 2]
    if len(pts) < 3:
        return {"points": len(pts)}
    resid = [np.asarray(by_point[p]) - np.mean(by_point[p]) for p in pts]
    df = sum(len(r) - 1 for r in resid)
    sd = math.sqrt(sum(float(r @ r) for r in resid) / df)
    X = np.array([[1.0, *coded(p)] for p in pts])
    y = np.array([np.mean(by_point[p]) for p in pts])
    w = np.array([len(by_point[p]) for p in pts], float) / sd**2
    cov = np.linalg.inv(X.T @ (w[:, None] * X))
    beta = cov @ X.T @ (w * y)
    se = np.sqrt(np.diag(cov))
    q = float(stats.t.ppf(0.975, df))
    return {
        "points": len(pts),
        "sd": sd,
        "df": df,
        "centre": float(beta[0]),
        "g": beta[1:],
        "se": se[1:],
        "cov": cov[1:, 1:],
        "lo": beta[1:] - q * se[1:],
        "hi": beta[1:] + q * se[1:],
    }


def line_angle(a: np.ndarray, b: np.ndarray) -> float:
    """The angle (deg, 0-90) between two gradients' lines: their level sets' directions differ by it."""
    cos = abs(float(a @ b)) / (float(np.linalg.norm(a)) * float(np.linalg.norm(b)))
    return math.degrees(math.acos(min(1.0, cos)))


def set_area(grads: list[np.ndarray], ses: list[float], at: np.ndarray, n: int = 400_000) -> float:
    """Area, in the coded box [-1, 1]^2 (area 4), where sum_k ((g_k . (x - at)) / s_k)^2 <= chi2_{2, 0.95}: the
    linearised 95 % set of (C, D) for a truth at ``at`` (coded), clipped by the box. Two degrees of freedom
    whatever the number of responses, the two parameters' (a joint set), so that another response can only
    shrink it."""
    x = np.random.default_rng(0).uniform(-1, 1, size=(n, 2)) - at
    q = sum(((x @ g) / s) ** 2 for g, s in zip(grads, ses))
    return 4.0 * float(np.mean(q <= stats.chi2.ppf(0.95, 2)))


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("workdirs", nargs="+")
    ap.add_argument("--reference", default="repose_angle:whole")
    ap.add_argument("--runs", type=int, default=8, help="simulation runs per target matched (the set's SE)")
    ap.add_argument("--at", default="0.1338,0.0308", help="C,D of the truth the sets are drawn about (the paper's set)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    values, cpu = gather(args.workdirs)
    out: dict = {"responses": {}, "cpu_s_per_run": {}, "runs": args.runs, "reference": args.reference}
    grads: dict[str, dict] = {}
    for name in sorted(values):
        by_point = values[name]
        print(f"\n{name}:")
        rows = []
        for p in sorted(by_point):
            d = describe(by_point[p])
            c = coded(p)
            print(
                f"  C {p[0]:<7g} D {p[1]:<7g} (coded {c[0]:+.3f}, {c[1]:+.3f})  mean {d['mean']:.4g} "
                f"(95 % CI {d['lo']:.4g}..{d['hi']:.4g}), sd {d['sd']:.3g}, n {d['n']}"
            )
            rows.append({"C": p[0], "D": p[1], **d})
        g = gradient(by_point)
        entry: dict = {"points": rows}
        if "g" in g:
            grads[name] = g
            scaled = g["g"] / g["sd"]
            for i, a in enumerate(AXES):
                print(
                    f"  d/d{SYMBOL[a]} per coded unit: {g['g'][i]:.4g} (95 % CI {g['lo'][i]:.4g}..{g['hi'][i]:.4g}); "
                    f"{scaled[i]:.3g} per-run sd"
                )
            print(f"  pooled per-run sd {g['sd']:.3g} ({g['df']} df)")
            entry.update(
                gradient=g["g"].tolist(),
                gradient_ci=[g["lo"].tolist(), g["hi"].tolist()],
                sd=g["sd"],
                df=g["df"],
                scaled_gradient=scaled.tolist(),
            )
        else:
            print(f"  gradient: needs 3 points of 2+ runs, has {g['points']}")
        out["responses"][name] = entry
    ref = grads.get(args.reference)
    if ref is not None:
        rng = np.random.default_rng(1)
        s_ref = ref["sd"] * math.sqrt(2.0 / args.runs)
        at = coded(tuple(float(v) for v in args.at.split(",")))
        alone = set_area([ref["g"]], [s_ref], at)
        print(
            f"\nagainst {args.reference} ({args.runs} runs per target, lab SE = the simulation's; sets about "
            f"C,D = {args.at}, clipped by the coded box):"
        )
        print(f"  {args.reference} alone: 95 % set area {alone:.3g} of the coded box's 4")
        out["set_area"] = {args.reference: alone}
        for name, g in grads.items():
            if name == args.reference or name.split(":")[0] == args.reference.split(":")[0]:
                continue
            theta = line_angle(ref["g"], g["g"])
            draws = [
                line_angle(rng.multivariate_normal(ref["g"], ref["cov"]), rng.multivariate_normal(g["g"], g["cov"]))
                for _ in range(5000)
            ]
            lo, hi = np.percentile(draws, [2.5, 97.5])
            area = set_area([ref["g"], g["g"]], [s_ref, g["sd"] * math.sqrt(2.0 / args.runs)], at)
            print(
                f"  + {name}: gradients {theta:.1f} deg apart (95 % interval {lo:.1f}..{hi:.1f}); joint set "
                f"{area:.3g} ({100 * area / max(alone, 1e-12):.0f} % of the angle's)"
            )
            out["responses"][name].update(angle_to_reference=theta, angle_interval=[float(lo), float(hi)])
            out["set_area"][f"{args.reference}+{name}"] = area
    for exp, c in sorted(cpu.items()):
        out["cpu_s_per_run"][exp] = float(np.median(c))
        print(f"cost: {exp} {np.median(c):.0f} CPU-s per run (median of {len(c)})")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return out


if __name__ == "__main__":
    main()
