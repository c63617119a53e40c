"""Recompute the reference cost per run of rkbcal/run/cost.py from the committed job records.

    python bench/bench_cost.py

Prints the distinct finished runs of cases/rkb.toml (500 beans) under docs/data/, their median
and 10-90 % CPU-seconds, the median time step, and the CPU-s per sphere-step (the load moves it).
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main() -> int:
    runs = {}
    for f in sorted((ROOT / "docs" / "data").glob("**/jobs/*/result.json")):
        r = json.loads(f.read_text())
        p = json.loads((f.parent / "params.json").read_text())
        if r.get("status") == "ok" and r.get("cpu_time") and p.get("case") == "rkb" and r.get("bean_count") == 500:
            runs[r["job_id"]] = (float(r["cpu_time"]), float(p["timestep"]), float(r["sim_time"]))
    cpu = sorted(c for c, _, _ in runs.values())
    q = statistics.quantiles(cpu, n=10)
    per_step = [c / (3500 * s / dt) for c, dt, s in runs.values()]
    print(f"runs: {len(runs)} distinct finished runs of cases/rkb.toml (500 beans x 7 spheres)")
    print(
        f"CPU-s per run: median {statistics.median(cpu):.1f}, 10 % {q[0]:.0f}, 90 % {q[-1]:.0f}, "
        f"range {cpu[0]:.0f}-{cpu[-1]:.0f}"
    )
    print(f"time step: median {statistics.median(dt for _, dt, _ in runs.values()):.3g} s")
    print(f"simulated time: median {statistics.median(s for _, _, s in runs.values()):.2f} s")
    print(
        f"CPU-s per sphere-step: median {statistics.median(per_step):.3g} "
        f"(range {min(per_step):.3g}-{max(per_step):.3g}: the host's load)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
