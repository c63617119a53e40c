"""How long to measure a drum run: the precision per CPU-hour of the dynamic angle against the measured length.

Reads the ok drum runs of a work directory (their result.json keep every frame's angle, `drum_angle.angles`)
and, for the first k frames of each run's measured revolutions (k from a quarter of them to all), recomputes
the run's dynamic angle (rkbcal.dynamic_angle.dynamic_angle, as the experiment does) and prints:

* the mean over runs and the per-run sd of the runs' angles, with its 95 % chi-square CI;
* the CPU-s of a run measured that long: its fill, settling and spin-up, plus the measured share, taken as
  proportional to simulated time (the bed's size is the same throughout, so a time step costs the same);
* the SE of a point's mean after one CPU-hour of such runs, sd / sqrt(3600 / CPU-s): the figure of merit.

A second table drops the first j frames (a longer spin-up) to show whether the start of the measured
revolutions was already steady.

Usage: python bench/drum_window.py W
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
from scipy import stats

from rkbcal import dynamic_angle


def runs(w: Path) -> list[dict]:
    out = []
    for p in sorted((w / "jobs").glob("*/result.json")):
        r = json.loads(p.read_text())
        if r.get("status") == "ok" and isinstance(r.get("drum_angle"), dict) and r["drum_angle"].get("angles"):
            out.append(r)
    return out


def sd_ci(x: np.ndarray) -> tuple[float, float, float]:
    n = len(x)
    sd = float(np.std(x, ddof=1))
    lo = sd * math.sqrt((n - 1) / stats.chi2.ppf(0.975, n - 1))
    hi = sd * math.sqrt((n - 1) / stats.chi2.ppf(0.025, n - 1))
    return sd, lo, hi


def table(rs: list[dict], first: int, counts: list[int]) -> list[dict]:
    rows = []
    for k in counts:
        angles, costs = [], []
        for r in rs:
            d = r["drum_angle"]
            a = np.array([np.nan if v is None else v for v in d["angles"]], float)[first : first + k]
            t = np.array(d["times"], float)[first : first + k]
            if len(a) < k:
                continue
            angles.append(dynamic_angle.dynamic_angle(t, a).value)
            # CPU proportional to simulated time: everything before the frames used, then the frames
            sim = float(r["sim_time"])
            t_end = float(t[-1])
            costs.append(float(r["cpu_time"]) * t_end / sim)
        x = np.array(angles)
        sd, lo, hi = sd_ci(x)
        cpu = float(np.mean(costs))
        rows.append(
            {
                "frames": k,
                "skipped": first,
                "n": len(x),
                "mean": float(x.mean()),
                "sd": sd,
                "sd_ci": (lo, hi),
                "cpu_s": cpu,
                "se_per_cpu_hour": sd / math.sqrt(3600.0 / cpu),
            }
        )
    return rows


def main(argv: list[str]) -> None:
    rs = runs(Path(argv[0]))
    if len(rs) < 3:
        raise SystemExit(f"{argv[0]}: {len(rs)} ok drum runs with their frames; need 3 or more")
    total = min(len(r["drum_angle"]["angles"]) for r in rs)
    counts = sorted({max(10, total // 4), max(10, total // 2), max(10, 3 * total // 4), total})
    print(f"{len(rs)} runs, {total} frames each\n")
    print("frames  runs  mean deg  per-run sd (95 % CI)    CPU-s/run  SE after 1 CPU-h")
    for row in table(rs, 0, counts):
        lo, hi = row["sd_ci"]
        print(
            f"{row['frames']:>6}  {row['n']:>4}  {row['mean']:8.2f}  {row['sd']:.3f} ({lo:.3f}..{hi:.3f})"
            f"  {row['cpu_s']:9.0f}  {row['se_per_cpu_hour']:.3f}"
        )
    print("\nthe same half of the frames, after a longer spin-up (the first j frames dropped):")
    half = total // 2
    for j in (0, total // 4, total - half):
        [row] = table(rs, j, [half])
        lo, hi = row["sd_ci"]
        print(f"  skip {j:>3}: mean {row['mean']:.2f} deg, per-run sd {row['sd']:.3f} ({lo:.3f}..{hi:.3f})")


if __name__ == "__main__":
    main(sys.argv[1:])
