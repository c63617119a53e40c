"""Benchmark GWO vs FPA on the paper's Eq. 4 objective (section 3.3.2, Table 7).

Not a test.  Run from the repo root:

    .venv/bin/python bench/bench_optimizers.py [--repeats 5] [--seeds 10]

Prints a markdown table with, for 1000 iterations, population 30, d = 2:
wall time per run (median of the repeats, the two algorithms timed
interleaved in the same process), the FPA/GWO time ratio, and iterations to
RE < 1e-6 over seeds 0..N-1 (median, min, max).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rkbcal.stats.optimizers import OPTIMIZERS

MEASURED_RPA = 22.1
CODED_BOX = [(-1.414, 1.414), (-1.414, 1.414)]
PAPER = {"gwo": 840, "fpa": 36}  # Table 7, iterations with RE < 0.0001 %


def rpa_eq4(X: np.ndarray) -> np.ndarray:
    c, d = X[:, 0], X[:, 1]
    return 21.88 + 1.36 * c + 0.5015 * d - 0.1125 * c * d + 0.1396 * c**2 + 0.5569 * d**2


def relative_error(X: np.ndarray) -> np.ndarray:
    return np.abs(rpa_eq4(X) - MEASURED_RPA) / MEASURED_RPA


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=1000)
    ap.add_argument("--population", type=int, default=30)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--threshold", type=float, default=1e-6)
    args = ap.parse_args(argv)
    names = list(OPTIMIZERS)
    kw = dict(population=args.population, iterations=args.iterations)

    # warm-up, then time the algorithms interleaved so both see the same machine state
    for name in names:
        OPTIMIZERS[name](relative_error, CODED_BOX, seed=0, **kw)
    times: dict[str, list[float]] = {n: [] for n in names}
    for _ in range(args.repeats):
        for name in names:
            t0 = time.perf_counter()
            OPTIMIZERS[name](relative_error, CODED_BOX, seed=0, **kw)
            times[name].append(time.perf_counter() - t0)
    med = {n: statistics.median(times[n]) for n in names}

    its: dict[str, list[int | None]] = {n: [] for n in names}
    final: dict[str, list[float]] = {n: [] for n in names}
    for seed in range(args.seeds):
        for name in names:
            res = OPTIMIZERS[name](relative_error, CODED_BOX, seed=seed, **kw)
            its[name].append(res.iterations_to(args.threshold))
            final[name].append(res.fun)

    print(
        f"Eq. 4 objective |RPA - {MEASURED_RPA}| / {MEASURED_RPA}, coded box [-1.414, 1.414]^2, "
        f"population {args.population}, {args.iterations} iterations; "
        f"time = median of {args.repeats} interleaved runs (seed 0); "
        f"iterations to RE < {args.threshold:g} over seeds 0..{args.seeds - 1}\n"
    )
    print(
        "| algorithm | wall time / run (ms) | time / GWO | iters to RE<thr: median | min | max "
        "| seeds reaching | median final RE | paper (Table 7) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name in names:
        hit = [i for i in its[name] if i is not None]
        if hit:
            mid, lo, hi = statistics.median(hit), min(hit), max(hit)
            cells = f"{mid:g} | {lo} | {hi}"
        else:
            cells = "- | - | -"
        print(
            f"| {name.upper()} | {med[name] * 1e3:.1f} | {med[name] / med['gwo']:.2f} | {cells} "
            f"| {len(hit)}/{args.seeds} | {statistics.median(final[name]):.2e} | {PAPER.get(name, '-')} |"
        )
    print()
    for name in names:
        print(f"{name}: iterations_to per seed = {its[name]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
