"""Cost of the DOE chain screen -> ascent -> ccd.

    python bench/bench_chain.py smoke [--jobs 2]          # run the smoke chain on LIGGGHTS, timed
    python bench/bench_chain.py paper [--single-run S]    # estimate the full paper chain on cases/rkb.toml

``smoke`` runs the CI chain (cases/smoke.toml, 1 repeat, screen 13 runs, ascent
--steps 3, ccd --center-points 2) through the CLI in a fresh work directory and
prints, per stage, the simulations, how many actually ran, their summed engine
wall time and the stage's elapsed time.

``paper`` counts the distinct simulations of the paper's chain on cases/rkb.toml
(PB 12 + 1 centre, 8 ascent steps, CCD 13 with 5 centre runs, 3 repeats each;
job ids computed, so runs shared between stages are counted once) and multiplies
by a measured single-run wall time: ``--single-run S`` seconds, or the median
wall_time of finished rkb runs found under ``--from DIR`` (default work-bench/,
written by ``bench/bench_run.py rkb``), or, with ``--measure``, one run now.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from rkbcal.case import load_case
from rkbcal.run import engine, jobs
from rkbcal.stats import designs

RKBCAL = str(Path(sys.executable).with_name("rkbcal"))


def _stage(args: list[str]) -> tuple[float, str]:
    t = time.perf_counter()
    p = subprocess.run([RKBCAL, *args], cwd=ROOT, capture_output=True, text=True, stdin=subprocess.DEVNULL)
    elapsed = time.perf_counter() - t
    if p.returncode != 0:
        sys.exit(f"rkbcal {' '.join(args)} failed ({p.returncode}): {p.stderr.strip().splitlines()[-1:]}")
    return elapsed, p.stdout


def smoke(jobs_n: int, keep: str | None) -> None:
    w = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="bench-chain-"))
    case = ROOT / "cases" / "smoke.toml"
    rows, total = [], 0.0
    started = time.time()
    el, out = _stage(["screen", str(case), "--workdir", str(w), "--repeats", "1", "--jobs", str(jobs_n), "--quiet"])
    rows.append(("screen", el))
    sig = [ln for ln in out.splitlines() if ln.startswith("significant")]
    force = [] if sig and sig[0].count(",") >= 1 else ["--factors", "C,D"]
    el, out = _stage(
        ["ascent", "--workdir", str(w), "--repeats", "1", "--jobs", str(jobs_n), "--steps", "3", "--quiet", *force]
    )
    rows.append(("ascent", el))
    el, out = _stage(
        ["ccd", "--workdir", str(w), "--repeats", "1", "--jobs", str(jobs_n), "--center-points", "2", "--quiet"]
    )
    rows.append(("ccd", el))
    total = time.time() - started

    import pandas as pd

    print(f"\n### Smoke chain (cases/smoke.toml, 1 repeat, --jobs {jobs_n}, {os.cpu_count()} cores)\n")
    print(
        "| stage | simulations | distinct new | engine wall s (sum, new) | engine wall s (median) | stage elapsed s |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    n_all = fresh_all = 0
    seen: set[str] = set()
    walls = []
    for stage, el in rows:
        runs = pd.read_csv(w / stage / "runs.csv")
        new = runs[~runs["job_id"].isin(seen)].drop_duplicates("job_id")  # not shared with an earlier stage
        fresh = len(new)
        seen.update(new["job_id"])
        wall = new["wall_time"].dropna()
        walls.extend(wall.tolist())
        n_all += len(runs)
        fresh_all += fresh
        print(f"| {stage} | {len(runs)} | {fresh} | {wall.sum():.0f} | {wall.median():.1f} | {el:.0f} |")
    print(
        f"| **total** | {n_all} | {fresh_all} | {sum(walls):.0f} | {statistics.median(walls):.1f} | **{total:.0f}** |"
    )
    model = json.loads((w / "ccd" / "model.json").read_text())
    st = model["statistics"]
    region = ", ".join(f"{r['symbol']} {r['low']:.4g}..{r['high']:.4g}" for r in model["region"])
    print(f"\nregion: {region}; R2 {st['r2']:.3f}, adj R2 {st['adj_r2']:.3f}, pred R2 {st['pred_r2']:.3f}")
    print(f"work directory: {w} (stage elapsed is this invocation's: small when the jobs were cached)")


def _measured_single_run(case, source: Path | None, measure: bool, single: float | None) -> tuple[float, str]:
    if single is not None:
        return single, "given (--single-run)"
    if source is not None and (source / "jobs").is_dir():
        walls = []
        for d in (source / "jobs").iterdir():
            r = jobs.load_result(d)
            params = d / jobs.PARAMS_NAME
            if r and r.get("status") == jobs.VALID and params.is_file():
                p = json.loads(params.read_text())
                if p.get("case") == case.name and p.get("mpi_ranks") == 1:
                    walls.append(float(r["wall_time"]))
        if walls:
            return statistics.median(walls), f"median of {len(walls)} finished run(s) in {source}"
    if not measure:
        sys.exit(
            f"no finished {case.name} run found in {source}; pass --single-run SECONDS, or --measure "
            f"to run one now (tens of minutes)"
        )
    with tempfile.TemporaryDirectory() as tmp:
        r = jobs.run_job(case, case.defaults(), 0, tmp)
    if r["status"] != jobs.VALID:
        sys.exit(f"measuring run {r['status']}: {r['message']}")
    return float(r["wall_time"]), "measured now (one run, seed 0)"


def paper(single: float | None, source: str | None, measure: bool) -> None:
    case = load_case(ROOT / "cases" / "rkb.toml")
    r = case.run.repeats
    fs = designs.as_factors(case.factors)
    pb = designs.plackett_burman(fs, center_points=1)
    # ascent: 8 steps along C, D (paper Table 5); the start is the PB centre when the held
    # factors' defaults are their centres, which makes those runs shared
    fmap = {f.symbol: f for f in fs}
    held = {f.symbol: f.default for f in case.factors}
    path = designs.ascent_path({"C": -8.76, "D": -4.29}, [fmap["C"], fmap["D"]], step=0.1, n_steps=7)
    ccd_fs = [
        designs.Factor("C", "static_friction_pp", 0.1, 0.16),
        designs.Factor("D", "rolling_friction_pp", 0.02, 0.04),
    ]
    ccd = designs.central_composite(ccd_fs, center_points=5)

    def ids(frame, symbols):
        out, seen = [], {}
        for _, row in frame.iterrows():
            point = (
                {**held, **{s: float(row[s]) for s in symbols}}
                if symbols != "all"
                else {f.symbol: float(row[f.symbol]) for f in fs}
            )
            point = {s: float(f"{v:.12g}") for s, v in point.items()}  # as stages.tidy_natural
            key = tuple(sorted(point.items()))
            occ = seen.get(key, 0)
            seen[key] = occ + 1
            out += [jobs.job_spec(case, point, occ * r + k).job_id for k in range(r)]
        return out

    stages = {"screen": ids(pb, "all"), "ascent": ids(path, ["C", "D"]), "ccd": ids(ccd, ["C", "D"])}
    t1, how = _measured_single_run(case, Path(source) if source else ROOT / "work-bench", measure, single)
    print(f"\n### Full paper chain on cases/rkb.toml ({case.process.bean_count} beans, {r} repeats), estimated\n")
    print(f"single run: {t1:.0f} s wall on 1 core ({how})\n")
    print("| stage | design points | simulations | distinct (new) | est. wall h, 1 job | est. wall h, 2 jobs |")
    print("|---|---:|---:|---:|---:|---:|")
    seen: set[str] = set()
    total_new = 0
    for (stage, lst), n_points in zip(stages.items(), (len(pb), len(path), len(ccd))):
        new = len(set(lst) - seen)
        seen |= set(lst)
        total_new += new
        print(f"| {stage} | {n_points} | {len(lst)} | {new} | {new * t1 / 3600:.1f} | {new * t1 / 7200:.1f} |")
    n = sum(len(v) for v in stages.values())
    print(f"| **total** | | {n} | {total_new} | **{total_new * t1 / 3600:.1f}** | **{total_new * t1 / 7200:.1f}** |")
    print("\n(2 jobs assumes two free cores, one rank each; a loaded machine is slower.)")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("section", choices=["smoke", "paper"], nargs="?", default="smoke")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--keep", help="work directory for the smoke chain (default: a temp dir)")
    ap.add_argument("--single-run", type=float, default=None, help="seconds of one rkb run")
    ap.add_argument("--from", dest="source", default=None, help="work dir with finished rkb runs")
    ap.add_argument("--measure", action="store_true", help="run one rkb simulation to time it")
    a = ap.parse_args()
    print(f"LIGGGHTS {engine.engine_version()}, python {sys.version.split()[0]}")
    if a.section == "smoke":
        smoke(a.jobs, a.keep)
    else:
        paper(a.single_run, a.source, a.measure)
