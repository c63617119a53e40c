"""The tables of docs/calibration-rkb.md from run records (issue 13), in seconds, no LIGGGHTS.

    python bench/calibration_rkb.py [DIR]    # DIR: a work directory or saved records
                                             # (default docs/data/calibration-rkb/work-cal-rkb)

Prints one row per finished job (C, D, seed, the repose angle, its quality, CPU-s and wall s), grouped by
point, with each point's mean and 95 % t interval when it has two or more runs, and the CPU-hours of all
of them, and per stage (the job ids in each `W/<stage>/runs.csv`; a job two stages share counts in both
rows but once in the total). The records are each job's params.json and result.json (`rkbcal records save`), so the same
command reads a live work directory and the committed records alike.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from rkbcal.run.jobs import load_result
from rkbcal.stages.noise import mean_ci

DEFAULT = ROOT / "docs" / "data" / "calibration-rkb" / "work-cal-rkb"


def jobs(directory: Path) -> list[dict]:
    rows = []
    for job in sorted((directory / "jobs").glob("*")):
        try:
            params = json.loads((job / "params.json").read_text())
            result = load_result(job) or {}  # the flat view, old and new records alike
        except (OSError, ValueError):
            continue
        point = params.get("point") or {}
        rows.append(
            {
                "job_id": job.name,
                "C": point.get("static_friction_pp"),
                "D": point.get("rolling_friction_pp"),
                "seed": params.get("seed"),
                "status": result.get("status"),
                "angle": result.get("repose_angle"),
                "quality": result.get("repose_angle_quality", ""),
                "cpu": result.get("cpu_time") or math.nan,
                "wall": result.get("wall_time") or math.nan,
            }
        )
    return rows


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("directory", nargs="?", default=str(DEFAULT))
    a = ap.parse_args(argv)
    rows = jobs(Path(a.directory))
    if not rows:
        sys.exit(f"{a.directory}: no job records")
    print("| C | D | seed | repose angle ° | quality | CPU s | wall s | job |")
    print("|---:|---:|---:|---:|---|---:|---:|---|")
    by_point = defaultdict(list)
    for r in sorted(rows, key=lambda r: (r["C"], r["D"], r["seed"])):
        by_point[(r["C"], r["D"])].append(r)
        angle = f"{r['angle']:.2f}" if isinstance(r["angle"], (int, float)) else r["status"]
        print(
            f"| {r['C']:.5g} | {r['D']:.5g} | {r['seed']} | {angle} | {r['quality']} | {r['cpu']:.0f} | "
            f"{r['wall']:.0f} | {r['job_id']} |"
        )
    print("\n| C | D | runs | mean ° | 95 % CI |")
    print("|---:|---:|---:|---:|---|")
    for (c, d), rs in sorted(by_point.items()):
        ys = [r["angle"] for r in rs if r["status"] == "ok"]
        mean, low, high = mean_ci(ys)
        ci = f"{low:.2f}–{high:.2f}" if len(ys) > 1 else "–"
        print(f"| {c:.5g} | {d:.5g} | {len(ys)} | {mean:.2f} | {ci} |" if ys else f"| {c:.5g} | {d:.5g} | 0 | – | – |")
    cpu = sum(r["cpu"] for r in rows if math.isfinite(r["cpu"]))
    stages = by_stage(Path(a.directory), {r["job_id"]: r for r in rows})
    if stages:
        print("\n| stage | runs | CPU-hours |")
        print("|---|---:|---:|")
        for name, (n, h) in stages.items():
            print(f"| {name} | {n} | {h:.2f} |")
    print(f"\n{len(rows)} runs, {cpu / 3600:.2f} CPU-hours")


def by_stage(directory: Path, rows: dict[str, dict]) -> dict[str, tuple[int, float]]:
    """Stage name -> (runs, CPU-hours) of the jobs its runs.csv names (in pipeline order)."""
    order = ["screen", "ascent", "ccd", "optimize", "validate", "calibrate", "noise", "study"]
    out = {}
    for d in sorted(
        (p for p in directory.iterdir() if (p / "runs.csv").is_file()),
        key=lambda p: (order.index(p.name) if p.name in order else len(order), p.name),
    ):
        with open(d / "runs.csv", newline="") as f:
            ids = {r["job_id"] for r in csv.DictReader(f) if r.get("job_id")}
        known = [rows[i] for i in ids if i in rows]
        out[d.name] = (len(known), sum(r["cpu"] for r in known if math.isfinite(r["cpu"])) / 3600)
    return out


if __name__ == "__main__":
    main()
