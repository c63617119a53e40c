"""What one run of a case costs in CPU-seconds: measured from the case's own finished runs,
or scaled from the reference runs of ``cases/rkb.toml`` when there are none.

The scaling is by spheres x time steps, the work of a DEM step loop; it leaves out the
simulated time, which depends on how long the pile takes to come to rest. So a scaled figure
is a guide (the reference runs alone span 157-348 CPU-s, 10-90 %, by the host's load and the
point), and it is printed as such.
"""

from __future__ import annotations

import json
import statistics
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from . import jobs

# The reference: the 217 distinct finished runs of cases/rkb.toml (500 beans x 7 spheres)
# committed under docs/data/ (2026-12-14..20, this 2-core host, 1-2 runs at a time, often
# beside the test suite). Measured, not invented: `python bench/bench_cost.py` recomputes them.
REFERENCE_CASE = "cases/rkb.toml"
REFERENCE_RUNS = 217
REFERENCE_SPHERES = 3500
REFERENCE_TIMESTEP = 1.99e-5  # s, median over the points (E moves it 1.8-2.2e-5 s)
REFERENCE_CPU_S = 218.0  # median CPU-s per run
REFERENCE_SPREAD_CPU_S = (157.0, 348.0)  # 10 % and 90 % quantiles


@dataclass(frozen=True)
class RunCost:
    cpu_s: float  # expected CPU-seconds per run (median)
    low_s: float
    high_s: float
    n_runs: int  # runs it is measured on (the case's own, or the reference's)
    source: str  # "measured" (this case's runs) or "scaled" (from the reference runs)

    def text(self) -> str:
        if self.source == "measured":
            return (
                f"cost: {self.cpu_s:.0f} CPU-s per run (median of {self.n_runs} finished runs of this case; "
                f"range {self.low_s:.0f}-{self.high_s:.0f})"
            )
        return (
            f"cost: about {self.cpu_s:.0f} CPU-s per run ({self.low_s:.0f}-{self.high_s:.0f}), scaled by "
            f"spheres x time steps from the {REFERENCE_RUNS} runs of {REFERENCE_CASE} (the time to rest is "
            f"not scaled); no run of this case measured yet (--workdir W reads W's)"
        )

    def to_dict(self) -> dict:
        return {
            "cpu_s": self.cpu_s,
            "low_s": self.low_s,
            "high_s": self.high_s,
            "n_runs": self.n_runs,
            "source": self.source,
        }


def scaled_cost(n_spheres: int, timestep: float) -> RunCost:
    """The reference runs' cost scaled to ``n_spheres`` spheres and a ``timestep`` (s)."""
    if n_spheres <= 0 or not timestep > 0:
        raise ValueError(f"n_spheres {n_spheres} and timestep {timestep} must be > 0")
    f = (n_spheres / REFERENCE_SPHERES) * (REFERENCE_TIMESTEP / timestep)
    lo, hi = REFERENCE_SPREAD_CPU_S
    return RunCost(REFERENCE_CPU_S * f, lo * f, hi * f, REFERENCE_RUNS, "scaled")


def measured_cost(cpu_seconds: Iterable[float]) -> RunCost | None:
    """The median and range of finished runs' CPU-seconds; None without any."""
    xs = sorted(float(x) for x in cpu_seconds if x is not None and float(x) > 0)
    if not xs:
        return None
    return RunCost(statistics.median(xs), xs[0], xs[-1], len(xs), "measured")


def case_cost(case, workdir: str | Path | None = None) -> RunCost:
    """The cost of one run of ``case``: the median of the finished runs of this case (same name
    and bean count) in ``workdir``'s jobs, else :func:`scaled_cost`."""
    own = []
    root = Path(workdir) / "jobs" if workdir is not None else None
    if root is not None and root.is_dir():
        for d in sorted(root.iterdir()):
            r = jobs.load_result(d) if d.is_dir() else None
            if r is None or r.get("status") != "ok" or r.get("bean_count") != case.process.bean_count:
                continue
            try:
                name = json.loads((d / jobs.PARAMS_NAME).read_text()).get("case")
            except (OSError, ValueError):
                continue
            if name == case.name and isinstance(r.get("cpu_time"), (int, float)):
                own.append(float(r["cpu_time"]))
    n_spheres = case.process.bean_count * len(case.bean.spheres)
    return measured_cost(own) or scaled_cost(n_spheres, case.timestep(case.defaults()))
