"""Run benchmarks for the RCM primitive (figures go to docs/benchmarks.md).

    python bench/bench_run.py overhead   # rkbcal run vs bare liggghts -in, same deck
    python bench/bench_run.py moment     # KE-adaptive stop vs the fixed 12 s moment
    python bench/bench_run.py rkb        # cases/rkb.toml on 1 and 2 MPI ranks

Each section prints a markdown table. Speed figures are ratios measured side by
side in one invocation.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from rkbcal.case import load_case
from rkbcal.experiments import rcm
from rkbcal.run import engine, jobs

RKBCAL = str(Path(sys.executable).with_name("rkbcal"))


def _timed(argv, cwd):
    t = time.perf_counter()
    subprocess.run(
        argv, cwd=cwd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL
    )
    return time.perf_counter() - t


def overhead(repeats: int = 3, case_path: str = "cases/smoke.toml"):
    case = load_case(ROOT / case_path)
    spec = jobs.job_spec(case, case.defaults(), 0)
    exe = engine.find_liggghts()
    bare, full = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeats):
            # bare engine on the rendered deck
            d = Path(tmp, f"bare{i}")
            (d / "post").mkdir(parents=True)
            for name, text in spec.files.items():
                (d / name).write_text(text)
            bare.append(_timed([exe, "-in", rcm.DECK_NAME, "-log", "log.liggghts", "-echo", "none"], d))
            # the whole rkbcal CLI: load, render, run, analyse, write result.json
            w = Path(tmp, f"work{i}")
            full.append(_timed([RKBCAL, "run", str(ROOT / case_path), "--workdir", str(w)], ROOT))
    b, f = statistics.median(bare), statistics.median(full)
    print(f"\n### Overhead: `rkbcal run` vs bare `liggghts -in` ({case_path}, {repeats} interleaved pairs)\n")
    print("| | median wall s | runs |")
    print("|---|---:|---|")
    print(f"| bare liggghts | {b:.2f} | {', '.join(f'{x:.2f}' for x in bare)} |")
    print(f"| rkbcal run | {f:.2f} | {', '.join(f'{x:.2f}' for x in full)} |")
    print(f"\nratio rkbcal / bare = **{f / b:.3f}** (absolute overhead {f - b:.2f} s per run)")


def moment(seeds=(0, 1, 2), case_path: str = "cases/smoke.toml"):
    base = load_case(ROOT / case_path)
    fixed_case = base.with_overrides({"process.max_time": 14.0, "process.measurement_moment": 12.0})
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in seeds:
            for label, case in (("adaptive", base), ("fixed 12 s", fixed_case)):
                r = jobs.run_job(case, case.defaults(), seed, tmp)
                rows.append((label, seed, r))
    print(f"\n### KE-adaptive stop vs fixed 12 s moment ({case_path}, seeds {list(seeds)})\n")
    print("| stop | seed | status | simulated s | wall s | repose angle deg | KE at stop J |")
    print("|---|---:|---|---:|---:|---:|---:|")
    for label, seed, r in rows:
        print(
            f"| {label} | {seed} | {r['status']} | {r['sim_time']:.2f} | {r['wall_time']:.1f} | "
            f"{r['repose_angle']:.2f} | {r['ke_final']:.2e} |"
        )
    for what in ("sim_time", "wall_time"):
        a = statistics.mean(r[what] for lab, _, r in rows if lab == "adaptive")
        f = statistics.mean(r[what] for lab, _, r in rows if lab != "adaptive")
        print(f"\n{what}: adaptive / fixed = **{a / f:.3f}**")
    ang = {lab: [r["repose_angle"] for l2, _, r in rows if l2 == lab] for lab in ("adaptive", "fixed 12 s")}
    for lab, v in ang.items():
        sd = statistics.stdev(v) if len(v) > 1 else float("nan")
        print(f"\nangle {lab}: mean {statistics.mean(v):.2f} deg, sd over seeds {sd:.2f} deg")


def rkb(case_path: str = "cases/rkb.toml", ranks=(1, 2), workdir: str = "work-bench"):
    case = load_case(ROOT / case_path)
    rows = []
    for k in ranks:
        r = jobs.run_job(case, case.defaults(), 0, ROOT / workdir, ranks=k)
        rows.append((k, r))
    print(f"\n### One `{case_path}` run ({case.process.bean_count} beans) on 1 and 2 MPI ranks\n")
    print(
        "| ranks | status | beans | lost | simulated s | wall s | peak RSS per rank MB | peak RSS all ranks MB "
        "| repose angle deg (L / R / sd) | cached |"
    )
    print("|---:|---|---:|---:|---:|---:|---:|---:|---|---|")
    for k, r in rows:
        print(
            f"| {k} | {r['status']} | {r['bean_count']} | {r['beans_lost']} | {r['sim_time']:.2f} | "
            f"{r['wall_time']:.0f} | {r['peak_memory_mb']:.0f} | {r['peak_memory_total_mb']:.0f} | "
            f"{r['repose_angle']:.2f} "
            f"({r['repose_angle_left']:.2f} / {r['repose_angle_right']:.2f} / {r['repose_angle_std']:.2f}) | "
            f"{r['cached']} |"
        )
    if len(rows) == 2:
        print(f"\nspeed-up 2 ranks = **{rows[0][1]['wall_time'] / rows[1][1]['wall_time']:.2f}x**")


if __name__ == "__main__":
    sections = sys.argv[1:] or ["overhead", "moment", "rkb"]
    print(f"LIGGGHTS {engine.engine_version()}, python {sys.version.split()[0]}")
    for name in sections:
        {"overhead": overhead, "moment": moment, "rkb": rkb}[name]()
