"""The instrument study: how the simulated repose angle depends on the deck's physics
and the raising-cylinder geometry (docs/instrument.md). Real LIGGGHTS runs only.

    python bench/bench_instrument.py rolling            # spin-down lever arms (seconds)
    python bench/bench_instrument.py run [GROUP ...]    # the runs of the groups, 2 at a time
    python bench/bench_instrument.py table              # tables from whatever has finished
    python bench/bench_instrument.py save               # records -> docs/data/instrument/records/
    python bench/bench_instrument.py restore            # records -> --workdir (resumes the study)

Every run is an rkbcal job in ``--workdir`` (default work-instrument), so an interrupted
study resumes where it stopped, and a finished run is never repeated. ``table``
re-measures every final dump with ``--views`` side views (default 90, so that the
camera's azimuth adds no noise), writes one row per run to
``docs/data/instrument/runs.csv`` and prints the markdown tables of the doc.
Variants are overrides of cases/rkb.toml at its defaults (the paper's optimum).

The records (each job's result.json and params.json, and the 90-view re-measurement of
its dump) are committed under docs/data/instrument/records/, not the dumps. ``restore``
puts them back into a work directory: ``run`` then skips every finished job, and
``table`` rebuilds the tables from them.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from rkbcal import (
    pile,
    rolling,
)
from rkbcal.case import load_case
from rkbcal.experiments import rcm
from rkbcal.run import jobs, spindown
from rkbcal.util import atomic_write_text

BASE = ROOT / "cases" / "rkb.toml"
RECORDS = ROOT / "docs" / "data" / "instrument" / "runs.csv"
ARCHIVE = ROOT / "docs" / "data" / "instrument" / "records"
KEPT = (jobs.RESULT_NAME, jobs.PARAMS_NAME)
SEEDS = tuple(range(8))


def geom(n: int, d_mm: float, h_mm: float, **extra) -> dict:
    # cdt was the default when the study ran; pinned so that the records keep their job ids
    return {
        "process.bean_count": n,
        "geometry.cylinder_diameter": d_mm / 1e3,
        "geometry.cylinder_height": h_mm / 1e3,
        "contact.rolling_model": "cdt",
        **extra,
    }


# name -> overrides of cases/rkb.toml. The N*-D* series at a fill height of about 2.2 tube
# diameters scales the tube with N^(1/3); D80 and N250-D60 change the diameter and the fill height.
VARIANTS = {
    "N500-D60": geom(500, 60, 220),
    "N500-D60-epsd2": geom(500, 60, 220, **{"contact.rolling_model": "epsd2"}),
    "N500-D60-Dhigh": geom(500, 60, 220, rolling_friction_pp=0.22),
    "N500-D60-epsd2-Dhigh": geom(500, 60, 220, rolling_friction_pp=0.22, **{"contact.rolling_model": "epsd2"}),
    "N500-D80": geom(500, 80, 130),
    "N250-D60": geom(250, 60, 130),
    "N250-D48": geom(250, 48, 175),
    "N1000-D76": geom(1000, 76, 277),
    "N2000-D95": geom(2000, 95, 350),
}
GROUPS = {
    "model": [
        ("N500-D60", SEEDS),
        ("N500-D60-epsd2", SEEDS),
        ("N500-D60-Dhigh", (0, 1)),
        ("N500-D60-epsd2-Dhigh", (0, 1)),
    ],
    "geometry": [("N500-D80", SEEDS), ("N250-D60", SEEDS), ("N250-D48", SEEDS), ("N1000-D76", SEEDS)],
    "large": [("N2000-D95", SEEDS)],
}


def variant_case(name: str):
    return load_case(BASE).with_overrides(VARIANTS[name])


def run(groups, workdir: Path, workers: int) -> None:
    tasks = [(name, seed) for g in groups for name, seeds in GROUPS[g] for seed in seeds]
    cases = {name: variant_case(name) for name, _ in tasks}

    def one(name, seed):
        case = cases[name]
        return name, seed, jobs.run_job(case, case.defaults(), seed, workdir, ranks=1)

    with ThreadPoolExecutor(max_workers=workers) as pool:
        futs = [pool.submit(one, n, s) for n, s in tasks]
        for f in as_completed(futs):
            name, seed, r = f.result()
            print(
                f"{name} seed {seed}: {r['status']} {r.get('repose_angle') or float('nan'):.2f} deg, "
                f"{r['wall_time']:.0f} s wall{' (cached)' if r.get('cached') else ''}",
                flush=True,
            )


def analyse(workdir: Path, views: int) -> list[dict]:
    """One row per finished run of a known variant, re-measured with `views` side views."""
    import numpy as np

    by_id = {}
    for name in VARIANTS:
        case = variant_case(name)
        for seed in range(64):
            by_id[jobs.job_spec(case, case.defaults(), seed, 1).job_id] = (name, seed)
    cache_dir = workdir / "analysis"
    cache_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for jd in sorted((workdir / "jobs").glob("*")):
        if jd.name not in by_id:
            continue
        res = jobs.load_result(jd)
        if res is None:
            continue
        name, seed = by_id[jd.name]
        cache = cache_dir / f"{jd.name}.v{views}.json"
        if cache.is_file():
            row = json.loads(cache.read_text())
        else:
            row = {
                "variant": name,
                "seed": seed,
                "job_id": jd.name,
                "status": res["status"],
                "angle_4views": res.get("repose_angle"),
                "sim_time": res.get("sim_time"),
                "wall_time": res.get("wall_time"),
                "cpu_time": res.get("cpu_time"),
                "stop_reason": res.get("stop_reason"),
                "ke_final": res.get("ke_final"),
                "beans": res.get("bean_count"),
                "beans_lost": res.get("beans_lost"),
            }
            dump = jd / rcm.FINAL_DUMP
            if dump.is_file():
                atoms = pile.read_dump(dump).atoms
                a = pile.repose_angle(atoms, floor_z=0.0, n_views=views)
                s, n = pile.alignment(atoms)
                lefts = [f.angle for f in a.flanks if f.side == "left"]
                rights = [f.angle for f in a.flanks if f.side == "right"]
                row.update(
                    {
                        "angle": a.mean,
                        "angle_left": float(np.mean(lefts)),
                        "angle_right": float(np.mean(rights)),
                        "flank_sd": a.std,
                        "radial": a.radial,
                        "r2": a.r2,
                        "apex_mm": 1e3 * a.apex_height,
                        "flank_height_mm": 1e3 * (a.fit_heights[1] - a.fit_heights[0]),
                        "plateau_mm": 1e3 * a.plateau_radius,
                        "points_per_flank": float(np.mean([f.n_points for f in a.flanks])),
                        "alignment_S": s,
                        "alignment_n": n,
                    }
                )
            atomic_write_text(cache, json.dumps(row))
        rows.append(row)
    rows.sort(key=lambda r: (list(VARIANTS).index(r["variant"]), r["seed"]))
    return rows


COLUMNS = [
    "variant",
    "seed",
    "job_id",
    "status",
    "angle",
    "angle_left",
    "angle_right",
    "angle_4views",
    "flank_sd",
    "radial",
    "r2",
    "apex_mm",
    "flank_height_mm",
    "plateau_mm",
    "points_per_flank",
    "alignment_S",
    "alignment_n",
    "sim_time",
    "wall_time",
    "cpu_time",
    "stop_reason",
    "ke_final",
    "beans",
    "beans_lost",
]


def write_records(rows: list[dict]) -> None:
    lines = [",".join(COLUMNS)]
    for r in rows:
        cells = []
        for c in COLUMNS:
            v = r.get(c)
            cells.append("" if v is None else f"{v:.6g}" if isinstance(v, float) else str(v))
        lines.append(",".join(cells))
    RECORDS.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(RECORDS, "\n".join(lines) + "\n")


def summary(vals: list[float]) -> tuple[float, float, float, float, float]:
    """mean, sd, 95 % CI half-width of the mean, and the 95 % CI (lo, hi) of the sd (chi-square)."""
    from scipy import stats

    n = len(vals)
    m = statistics.fmean(vals)
    sd = statistics.stdev(vals) if n > 1 else float("nan")
    half = stats.t.ppf(0.975, n - 1) * sd / math.sqrt(n) if n > 1 else float("nan")
    lo = sd * math.sqrt((n - 1) / stats.chi2.ppf(0.975, n - 1)) if n > 1 else float("nan")
    hi = sd * math.sqrt((n - 1) / stats.chi2.ppf(0.025, n - 1)) if n > 1 else float("nan")
    return m, sd, half, lo, hi


def table(rows: list[dict]) -> None:
    print(
        "\n| variant | runs ok | mean angle ° (95 % CI) | per-run sd ° (95 % CI) | SE ° | radial ° | "
        "flank height mm | points/flank | S | sim s | wall s | CPU s | stop | SE in 1 CPU-h ° |"
    )
    print("|---|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|")
    for name in VARIANTS:
        rs = [r for r in rows if r["variant"] == name]
        if not rs:
            continue
        ok = [r for r in rs if r["status"] == "ok" and r.get("angle") is not None]
        if not ok:
            print(
                f"| {name} | 0/{len(rs)} | | | | | | | | | | | {', '.join(sorted({str(r['status']) for r in rs}))} | |"
            )
            continue
        m, sd, half, lo, hi = summary([r["angle"] for r in ok])
        se = sd / math.sqrt(len(ok)) if len(ok) > 1 else float("nan")
        mean = lambda k, ok=ok: statistics.fmean(r[k] for r in ok if r.get(k) is not None)  # noqa: E731
        cpu = mean("cpu_time") if any(r.get("cpu_time") for r in ok) else mean("wall_time")
        stops = ", ".join(
            f"{k} {sum(1 for r in rs if r.get('stop_reason') == k)}"
            for k in sorted({str(r.get("stop_reason")) for r in rs})
        )
        # precision per cost: the SE a budget of one CPU-hour buys, sqrt(sd^2 * CPU-h per run)
        eff = math.sqrt(sd**2 * cpu / 3600.0) if len(ok) > 1 else float("nan")
        print(
            f"| {name} | {len(ok)}/{len(rs)} | {m:.2f} ({m - half:.2f}–{m + half:.2f}) | {sd:.2f} ({lo:.2f}–{hi:.2f}) "
            f"| {se:.2f} | {mean('radial'):.2f} | {mean('flank_height_mm'):.0f} | {mean('points_per_flank'):.1f} | "
            f"{mean('alignment_S'):.3f} | {mean('sim_time'):.2f} | {mean('wall_time'):.0f} | {cpu:.0f} | {stops} "
            f"| {eff:.3f} |"
        )
    # bean count at a fixed fill ratio: does the mean still move?
    series = [n for n in SERIES if any(r["variant"] == n and r["status"] == "ok" for r in rows)]
    if len(series) > 1:
        print("\n| bean count step | difference of means ° | its SE ° | |difference| < SE or < 0.3° |")
        print("|---|---:|---:|---|")
        stats_of = {}
        for n in series:
            vals = [r["angle"] for r in rows if r["variant"] == n and r["status"] == "ok"]
            stats_of[n] = (
                statistics.fmean(vals),
                statistics.stdev(vals) / math.sqrt(len(vals)) if len(vals) > 1 else float("nan"),
            )
        for a, b in zip(series, series[1:]):
            d = stats_of[b][0] - stats_of[a][0]
            se = math.hypot(stats_of[a][1], stats_of[b][1])
            print(f"| {a} → {b} | {d:+.2f} | {se:.2f} | {'yes' if abs(d) < se or abs(d) < 0.3 else 'no'} |")


SERIES = ("N250-D48", "N500-D60", "N1000-D76", "N2000-D95")  # fill height about 2.2 tube diameters


def rolling_table() -> None:
    r = 2.825e-3
    print("\n| model | partner | radii mm | measured alpha rad/s² | lever R mm | r_eff formula mm | R / r_eff |")
    print("|---|---|---|---:|---:|---:|---:|")
    with tempfile.TemporaryDirectory() as tmp:
        for model in ("cdt", "epsd2"):
            for partner in (None, r, 2 * r):
                d = spindown.spin_down(Path(tmp, f"{model}-{partner}"), model=model, radius=r, partner_radius=partner)
                radii = f"{r * 1e3:g} on wall" if partner is None else f"{r * 1e3:g} on {partner * 1e3:g}"
                print(
                    f"| {model} | {d.partner} | {radii} | {d.alpha:.1f} | {d.lever * 1e3:.4f} | "
                    f"{d.expected * 1e3:.4f} | {d.lever / d.expected:.4f} |"
                )
    case = load_case(BASE)
    for lever in rolling.LEVERS:
        s = rolling.rolling_scale(case.bean.spheres, "edem", lever)
        print(f"\nEDEM lever {lever}: R = {s.lever_arm * 1e3:.3f} mm, D factor {s.pp:.4f}, G factor {s.pw:.4f}")


def save(workdir: Path, views: int) -> int:
    """Copy the records of every known job (not its dumps) into ARCHIVE."""
    import shutil

    n = 0
    for row in analyse(workdir, views):
        src = workdir / "jobs" / row["job_id"]
        dst = ARCHIVE / "jobs" / row["job_id"]
        dst.mkdir(parents=True, exist_ok=True)
        for name in KEPT:
            shutil.copy2(src / name, dst / name)
        (ARCHIVE / "analysis").mkdir(parents=True, exist_ok=True)
        shutil.copy2(workdir / "analysis" / f"{row['job_id']}.v{views}.json", ARCHIVE / "analysis")
        n += 1
    return n


def restore(workdir: Path) -> int:
    """Put the archived records into a work directory; a job already there is left alone."""
    import shutil

    n = 0
    for src in sorted((ARCHIVE / "jobs").glob("*")):
        dst = workdir / "jobs" / src.name
        if dst.exists():
            continue
        tmp = workdir / "jobs" / f".{src.name}.restore.tmp"
        shutil.copytree(src, tmp, dirs_exist_ok=True)
        os.replace(tmp, dst)
        n += 1
    (workdir / "analysis").mkdir(parents=True, exist_ok=True)
    for f in (ARCHIVE / "analysis").glob("*.json"):
        if not (workdir / "analysis" / f.name).exists():
            shutil.copy2(f, workdir / "analysis" / f.name)
    return n


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("rolling", "run", "table", "save", "restore"))
    ap.add_argument("groups", nargs="*", default=["model", "geometry"])
    ap.add_argument("--workdir", default=str(ROOT / "work-instrument"))
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--views", type=int, default=90)
    a = ap.parse_args(argv)
    if a.what == "rolling":
        rolling_table()
    elif a.what == "run":
        unknown = [g for g in a.groups if g not in GROUPS]
        if unknown:
            ap.error(f"unknown group {unknown}; allowed: {', '.join(GROUPS)}")
        run(a.groups, Path(a.workdir), a.jobs)
    elif a.what == "save":
        print(f"{save(Path(a.workdir), a.views)} job records in {ARCHIVE}")
    elif a.what == "restore":
        print(f"{restore(Path(a.workdir))} job records restored into {a.workdir}")
    else:
        rows = analyse(Path(a.workdir), a.views)
        write_records(rows)
        table(rows)


if __name__ == "__main__":
    main()
