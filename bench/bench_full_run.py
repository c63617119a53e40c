"""Cost of the whole chain (`rkbcal full-run`): lab -> screen -> ascent -> ccd -> optimize -> validate.

    python bench/bench_full_run.py smoke [--jobs 2] [--keep W]   # run the smoke full run on LIGGGHTS, timed
    python bench/bench_full_run.py paper [--single-run S | --from DIR | --measure] [--jobs 2]

``smoke`` runs ``rkbcal full-run cases/smoke.toml --preset smoke --lab cases/lab-example`` in a fresh work
directory and prints, per stage, the simulations, how many were new, the stage's elapsed time, then the
total distinct simulations, engine wall time, CPU-hours and the chain's wall time.

``paper`` estimates ``make full-run CASE=cases/rkb.toml`` (preset paper: 3 repeats, 8 ascent steps, 5 CCD
centre points, 3 validation runs). The distinct simulations are counted by running the real pipeline
code on cases/rkb.toml with a synthetic backend (``rkbcal.testing.SyntheticBackend`` in the runner: each
run writes a log and a final dump of a cone that the real job code and estimator measure, about a second
per run; a first-order response with the paper's Table 4 coefficients, so the screening picks C and D and
the shared runs -- the ascent's start is the screening centre, the CCD centre is the ascent's best step --
are counted once), and multiplied by a measured
single-run wall time (bench/bench_chain.py's rule: ``--single-run S``, or the median of finished rkb runs
under ``--from DIR``, default work-bench/, or ``--measure`` one now).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import bench_chain

from rkbcal import pipeline, report, testing
from rkbcal.case import load_case
from rkbcal.run import engine
from rkbcal.run.runner import Runner

SMOKE = ROOT / "cases" / "smoke.toml"
RKB = ROOT / "cases" / "rkb.toml"
LAB = ROOT / "cases" / "lab-example"


def _stage_table(w: Path) -> None:
    rec = json.loads((w / "pipeline" / "full_run.json").read_text())
    results = report.job_results(w)
    print("| stage | simulations | new | engine wall s (new) | stage elapsed s |")
    print("|---|---:|---:|---:|---:|")
    seen: set[str] = set()
    per = report.stage_job_ids(w)
    for s in rec["stages"]:
        ids = [j for j in per.get(s["stage"], []) if j in results]
        new = [j for j in dict.fromkeys(ids) if j not in seen]
        seen.update(new)
        wall = sum(float(results[j].get("wall_time") or 0) for j in new)
        print(f"| {s['stage']} | {s['simulations']} | {s['new_jobs']} | {wall:.0f} | {s['elapsed_s']:.0f} |")


def smoke(jobs_n: int, keep: str | None) -> None:
    w = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="bench-full-run-"))
    t0 = time.perf_counter()
    _, out = bench_chain._stage(
        [
            "full-run",
            str(SMOKE),
            "--workdir",
            str(w),
            "--preset",
            "smoke",
            "--jobs",
            str(jobs_n),
            "--lab",
            str(LAB),
            "--quiet",
        ]
    )
    elapsed = time.perf_counter() - t0
    c = report.cost(w)
    walls = [float(r["wall_time"]) for r in report.job_results(w).values() if r.get("wall_time")]
    print(f"\n### Smoke full run (cases/smoke.toml, preset smoke, --jobs {jobs_n}, {os.cpu_count()} cores)\n")
    _stage_table(w)
    print(
        f"\ntotal: {c['distinct_jobs']} distinct simulations, engine wall {sum(walls):.0f} s (median "
        f"{statistics.median(walls):.1f} s per run), {c['cpu_hours']:.3f} CPU-hours; full run wall time "
        f"**{elapsed:.0f} s** ({elapsed / 60:.1f} min)"
    )
    for line in out.splitlines():
        if line.split(":")[0] in (
            "Screening",
            "Steepest ascent",
            "Response surface (CCD)",
            "Optimisation",
            "Validation",
            "report",
        ):
            print(f"- {line}")
    print(f"\nwork directory: {w}")


class _PaperLikeBackend(testing.SyntheticBackend):
    """A backend without LIGGGHTS: the paper's first-order screening model (Table 4, coded)."""

    COEF = {"C": 8.76, "D": 4.29}  # Table 4's significant ones; the rest is noise of the size of Table 4's MSE
    wall_time = 0.0

    def __init__(self, case):
        super().__init__()  # a pile of the case's 500 beans (fewer: every run a short insertion)
        self.factors = {f.name: f for f in case.factors}

    def respond(self, point, seed, params):
        coded = {
            self.factors[n].symbol: (v - self.factors[n].centre) / self.factors[n].half_range for n, v in point.items()
        }
        y = 29.74 + 1.5 * math.sin(1.7 * seed + 3.0 * sum(coded.values()))
        y += sum(c * coded[s] for s, c in self.COEF.items())
        return y


def paper_counts(jobs_n: int = 2) -> tuple[list[dict], int, dict]:
    """Distinct simulations per stage of the paper preset on cases/rkb.toml (synthetic backend, ``jobs_n``
    runs at once: the estimator's second per run)."""
    case = load_case(RKB)
    with tempfile.TemporaryDirectory() as tmp:
        runner = Runner(tmp, backend=_PaperLikeBackend(case), jobs=jobs_n)
        out = pipeline.full_run(
            tmp, RKB, runner=runner, preset="paper", stage_options={"optimize_seeds": 1, "optimize_iterations": 100}
        )
        rows = [
            {"stage": s.stage, "simulations": s.simulations, "new": s.new_jobs}
            for s in out.stages
            if s.stage not in ("lab", "optimize")
        ]
        return rows, out.simulations, dict(out.decisions)


def paper(single: float | None, source: str | None, measure: bool, jobs_n: int) -> None:
    case = load_case(RKB)
    rows, total, decisions = paper_counts(jobs_n)
    t1, how = bench_chain._measured_single_run(case, Path(source) if source else ROOT / "work-bench", measure, single)
    print(f"\n### make full-run CASE=cases/rkb.toml ({case.process.bean_count} beans, preset paper), estimated\n")
    print(
        f"single run: {t1:.0f} s wall on 1 core ({how}); ascent factors of the synthetic screening: "
        f"{', '.join(decisions['ascent_factors'])}\n"
    )
    print(f"| stage | simulations | distinct (new) | est. wall h, 1 job | est. wall h, {jobs_n} jobs |")
    print("|---|---:|---:|---:|---:|")
    for r in rows:
        print(
            f"| {r['stage']} | {r['simulations']} | {r['new']} | {r['new'] * t1 / 3600:.1f} | "
            f"{r['new'] * t1 / 3600 / jobs_n:.1f} |"
        )
    print(
        f"| **total** | {sum(r['simulations'] for r in rows)} | {total} | **{total * t1 / 3600:.1f}** | "
        f"**{total * t1 / 3600 / jobs_n:.1f}** |"
    )
    print(
        f"\nCPU-hours: about {total * t1 / 3600:.0f} (1 rank per run); optimize adds seconds. "
        f"({jobs_n} jobs assumes {jobs_n} free cores; a loaded machine is slower.)"
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("section", choices=["smoke", "paper"], nargs="?", default="smoke")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--keep", help="work directory for the smoke full run (default: a temp dir)")
    ap.add_argument("--single-run", type=float, default=None, help="seconds of one rkb run")
    ap.add_argument("--from", dest="source", default=None, help="work dir with finished rkb runs")
    ap.add_argument("--measure", action="store_true", help="run one rkb simulation to time it")
    a = ap.parse_args()
    if a.section == "smoke":
        print(f"LIGGGHTS {engine.engine_version()}, python {sys.version.split()[0]}")
        smoke(a.jobs, a.keep)
    else:
        paper(a.single_run, a.source, a.measure, a.jobs)
