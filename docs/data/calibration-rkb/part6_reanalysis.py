"""Part 6 of docs/calibration-rkb.md: every committed real run read by both measurands, no LIGGGHTS.

    python docs/data/calibration-rkb/part6_reanalysis.py [RECORD_DIR ...]

For each design point with runs at the case defaults of the other factors (C and D varied): the number of
valid runs, and the mean with its 95 % t-interval and the per-run sd by the band fit (result.json's
repose_angle) and by the paper's whole-boundary fit (pile.whole). Runs are read once per job id, from every
record folder given (default: every work-* folder beside this script and the folders given).
"""

from __future__ import annotations

import json
import math
import sys
from collections import defaultdict
from pathlib import Path

from scipy import stats

HERE = Path(__file__).resolve().parent
POINTS = {  # (C, D) -> name, the points docs/calibration-rkb.md names
    (0.1338, 0.0308): "the paper's set",
    (0.08497, 0.026985): "part 5: calibrate's point (band, widened box)",
    (0.1, 0.02): "parts 1-3: the box corner",
    (0.059297, 0.087317): "part 4: the chain's optimum (band)",
}


def ci(x: list[float]) -> str:
    n = len(x)
    m = sum(x) / n
    if n < 2:
        return f"{m:.2f}"
    sd = math.sqrt(sum((v - m) ** 2 for v in x) / (n - 1))
    half = stats.t.ppf(0.975, n - 1) * sd / math.sqrt(n)
    return f"{m:.2f} ({m - half:.2f}-{m + half:.2f}), sd {sd:.2f}"


def main(folders: list[str]) -> None:
    dirs = [Path(f) for f in folders] or sorted(HERE.glob("work-*"))
    runs: dict[str, dict] = {}
    for d in dirs:
        for f in sorted(d.glob("jobs/*/result.json")):
            r = json.loads(f.read_text())
            if r.get("status") == "ok" and isinstance(r.get("pile"), dict):
                runs[r["job_id"]] = r
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in runs.values():
        p = r["point"]
        groups[(round(p["static_friction_pp"], 6), round(p["rolling_friction_pp"], 6))].append(r)
    print(f"{len(runs)} valid runs in {len(dirs)} record folder(s)")
    print("| point | C | D | runs | band fit: mean (95 % CI), sd ° | whole-boundary fit (the paper's) ° |")
    print("|---|---:|---:|---:|---|---|")
    for (c, d), name in POINTS.items():
        rs = groups.get((c, d), [])
        if rs:
            band = [float(r["repose_angle"]) for r in rs]
            whole = [float(r["pile"]["whole"]) for r in rs]
            print(f"| {name} | {c:g} | {d:g} | {len(rs)} | {ci(band)} | {ci(whole)} |")


if __name__ == "__main__":
    main(sys.argv[1:])
