"""Scale benchmarks (issue 6): concurrency, MPI layout, and the SLURM backend's overhead.

    python bench/bench_scale.py            # everything (about 6 minutes on 2 cores)
    python bench/bench_scale.py jobs       # 4 smoke runs: --jobs 1 vs --jobs 2; 2 x 1 rank vs 1 x 2 ranks
    python bench/bench_scale.py slurm      # the same 4 runs through --backend slurm vs local, 2 at a time

Each section prints a markdown table; the figures compared are measured side by side in
one invocation on fresh work directories. Run on an otherwise idle machine: it prints the
load average first and warns above 1.5. The SLURM section starts the private
single-node test cluster of tests/slurm_cluster.py (root, scripts/install-slurm.sh)
unless SLURM_CONF already points at a running one.
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import pandas as pd

from rkbcal.case import load_case
from rkbcal.run import backends, jobs
from rkbcal.run.runner import Runner

CASE = ROOT / "cases" / "smoke.toml"
RUNS = 4


def load() -> float:
    return os.getloadavg()[0]


def _batch(w: Path, *, jobs_n: int, ranks: int = 1, backend=None) -> tuple[float, pd.DataFrame, list[dict]]:
    """RUNS smoke runs (the case defaults, seeds 0..RUNS-1) in a fresh W; wall s, runs, results."""
    case = load_case(CASE)
    design = pd.DataFrame([{"point": 1, **{f.symbol: f.default for f in case.factors}}])
    t = time.perf_counter()
    runs = Runner(w, backend=backend, jobs=jobs_n, ranks=ranks).run_points(case, design, repeats=RUNS, stage="bench")
    wall = time.perf_counter() - t
    results = [jobs.load_result(jobs.job_dir(w, j)) for j in runs["job_id"]]
    bad = runs[runs["status"] != "ok"]
    if len(bad):
        print(f"warning: {len(bad)} run(s) not ok: {list(bad['status'])}", file=sys.stderr)
    return wall, runs, results


def _row(label: str, wall: float, results: list[dict], la: tuple[float, float]) -> str:
    per = [r["wall_time"] for r in results]
    return (
        f"| {label} | {wall:.1f} | {statistics.mean(per):.1f} | {RUNS / wall * 60:.2f} | "
        f"{', '.join(f'{x:.1f}' for x in per)} | {la[0]:.2f} / {la[1]:.2f} |"
    )


def _loaded(fn):
    """fn() and the 1-minute load average before and after it (this benchmark's own runs included)."""
    before = load()
    out = fn()
    return out, (before, load())


def bench_jobs() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        (t1, _, r1), l1 = _loaded(lambda: _batch(Path(tmp, "j1"), jobs_n=1))
        (t2, _, r2), l2 = _loaded(lambda: _batch(Path(tmp, "j2"), jobs_n=2))
        (tm, _, rm), lm = _loaded(lambda: _batch(Path(tmp, "m2"), jobs_n=1, ranks=2))
    print(f"\n### Throughput: {RUNS} smoke runs (cases/smoke.toml, 100 beans), {backends.cores()} cores\n")
    print("| layout | batch wall s | mean run wall s | runs / min | per-run wall s | load before / after |")
    print("|---|---:|---:|---:|---|---|")
    print(_row("--jobs 1 (1 rank)", t1, r1, l1))
    print(_row("--jobs 2 (1 rank each)", t2, r2, l2))
    print(_row("--jobs 1 --mpi 2", tm, rm, lm))
    print(
        f"\nspeed-up --jobs 2 / --jobs 1 = **{t1 / t2:.2f}x** (target >= 1.8x); "
        f"2 jobs x 1 rank vs 1 job x 2 ranks = **{tm / t2:.2f}x** in favour of "
        f"{'jobs' if tm > t2 else 'ranks'}"
    )


def _overhead(results: list[dict]) -> list[float]:
    """Driver time of each run (scratch written -> result.json) minus its engine wall time."""
    return [r["finished_at"] - r["started_at"] - r["wall_time"] for r in results]


def bench_slurm(poll: float = 2.0) -> None:
    cluster = None
    if not os.environ.get("SLURM_CONF"):
        import slurm_cluster

        lack = slurm_cluster.missing()
        if lack:
            print(f"\n(SLURM section skipped: needs {', '.join(lack)})")
            return
        root = Path(tempfile.mkdtemp(prefix="rkbcal-slurm-"))
        cluster = slurm_cluster.start(root)
        os.environ["SLURM_CONF"] = str(cluster.conf)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            tl, _, rl = _batch(Path(tmp, "local"), jobs_n=2)
            rows = []
            for p in (poll, 0.5):
                # 2 submitted at a time, as locally: no run waits in the queue, so the overhead is
                # the backend's own (sbatch, scheduling, job start-up, polling, collection)
                ts, _, rs = _batch(Path(tmp, f"slurm{p}"), jobs_n=2, backend=backends.SlurmBackend(poll_interval=p))
                rows.append((p, ts, rs))
            same = all(a["repose_angle"] == b["repose_angle"] for a, b in zip(rl, rows[0][2]))
        print(f"\n### SLURM backend overhead: {RUNS} smoke runs, 2 at a time (single-node cluster on localhost)\n")
        print("| backend | batch wall s | mean engine wall s | mean overhead per run s | overheads s |")
        print("|---|---:|---:|---:|---|")
        ol = _overhead(rl)
        print(
            f"| local --jobs 2 | {tl:.1f} | {statistics.mean(r['wall_time'] for r in rl):.1f} | "
            f"{statistics.mean(ol):.2f} | {', '.join(f'{x:.2f}' for x in ol)} |"
        )
        for p, ts, rs in rows:
            o = _overhead(rs)
            print(
                f"| slurm, squeue every {p:g} s | {ts:.1f} | {statistics.mean(r['wall_time'] for r in rs):.1f} | "
                f"{statistics.mean(o):.2f} | {', '.join(f'{x:.2f}' for x in o)} |"
            )
        print(
            f"\noverhead = (result recorded - scratch written) - engine wall time, per run; "
            f"batch ratio slurm / local = **{rows[0][1] / tl:.2f}x** (poll {poll:g} s), "
            f"**{rows[1][1] / tl:.2f}x** (poll 0.5 s); same repose angles as local: {same}"
        )
    finally:
        if cluster is not None:
            slurm_cluster.stop(cluster)
            os.environ.pop("SLURM_CONF", None)


def main(argv: list[str]) -> None:
    what = argv[1:] or ["jobs", "slurm"]
    la = load()
    print(
        f"load average (1 min) at start: {la:.2f}"
        + ("  **warning: above 1.5, figures unreliable**" if la > 1.5 else "")
    )
    for w in what:
        {"jobs": bench_jobs, "slurm": bench_slurm}[w]()
    print(f"\nload average (1 min) at end: {load():.2f}")


if __name__ == "__main__":
    main(sys.argv)
