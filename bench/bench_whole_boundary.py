"""The paper's whole-boundary fit on piles of known profile (docs/estimator.md, issue 25).

    python bench/bench_whole_boundary.py [--seeds N]

Prints one Markdown table: per pile, the generating flank slope, the plateau fraction, strays or
not, the whole-boundary reading expected from the generating profile (closed form and bin model,
tests/test_whole_boundary.py), and the estimator's ``whole`` and band ``mean`` (averaged over N seeds,
default 2). Piles:

* ``spheres``: equal spheres of the beans' radius with their tops on the profile (flat top out to
  ``phi R``, then the flank down to the toe at R = 0.122 m); with strays: three beans' worth (three
  radial chains of three spheres) lying on the floor at the toe, expected = bin model + the
  predicted stray shift.
* ``clumps``: rkbcal/synthetic.py's bean clumps (R = 0.13 m, 25°); the plateau fraction is the plateau
  over the distance to the toe where beans end (``base - 2 r / tan a``), expected = closed form at the
  generating slope; with strays: synthetic.py's 6 beans beyond the toe (the column says how many the
  pile kept: main_pile drops a bean with more than a sphere radius of gap to the pile).
* ``lab trace``: a traced boundary (``pile.boundary_angle``), 141 points per side from the axis to the toe.

    python bench/bench_whole_boundary.py --dumps work-paper-whole-rkb/jobs/*/post/final.dump

instead measures real piles' final dumps, and compares ``whole`` with the closed form at the pile's own
band slope, the plateau fraction taken as the flat top's radius over the envelope's reach.

Everything is seeded; about a minute on this 2-core machine under load.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the generators and expectations of the tests

import test_whole_boundary as wb

from rkbcal import pile, synthetic

CLUMP_RADIUS = 0.13
CLUMP_ANGLE = 25.0


def sphere_rows(seeds) -> list[dict]:
    rows = []
    for angle in wb.SLOPES:
        for phi in wb.PLATEAUS:
            kind = "spheres, sharp" if phi == 0 else "spheres, truncated"
            plain, strayed, shifts = [], [], []
            for seed in seeds:
                atoms, res = wb.measured(angle, phi, seed)
                plain.append(res)
                near, xy = wb.add_strays(atoms, seed=seed + 1, n_near=3, chain=3)
                strayed.append(pile.repose_angle(near))
                shifts.append(wb.predicted_stray_shift(angle, phi, xy))
            closed, model = wb.closed_form(angle, phi), wb.bin_model(angle, phi)
            for strays, res, expect in (("no", plain, model), ("3 beans at the toe", strayed, model + mean(shifts))):
                rows.append(row(kind, angle, phi, strays, closed, expect, res))
    return rows


def clump_rows(seeds) -> list[dict]:
    rows = []
    r_toe = CLUMP_RADIUS - 2.0 * synthetic.R_SPHERE / math.tan(math.radians(CLUMP_ANGLE))
    for kind in ("sharp", "truncated"):
        cone = synthetic.Cone(**synthetic.pile_types(CLUMP_ANGLE, CLUMP_RADIUS)[kind])
        phi = cone.plateau / r_toe
        closed = wb.closed_form(CLUMP_ANGLE, phi)
        plain = [pile.repose_angle(synthetic.deposit_kind(kind, cone, s, n_strays=0)) for s in seeds]
        strayed = [pile.repose_angle(synthetic.deposit_kind(kind, cone, s)) for s in seeds]
        # synthetic.py places its strays from the cone's base, beyond where the beans end: count those kept
        kept = sum(b.n_spheres - a.n_spheres for a, b in zip(plain, strayed)) / (len(synthetic.TABLE1_MM) * len(plain))
        rows.append(row(f"clumps, {kind}", CLUMP_ANGLE, phi, "no", closed, math.nan, plain))
        label = f"synthetic.py's {synthetic.STRAYS} beans, {kept:g} kept"
        rows.append(row(f"clumps, {kind}", CLUMP_ANGLE, phi, label, closed, math.nan, strayed))
    return rows


def trace_rows() -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for angle, phi in ((20.0, 0.3), (25.0, 0.3), (30.0, 0.5)):
            res = pile.boundary_angle(wb.write_trace(Path(tmp) / "trace.csv", angle, phi))
            rows.append(row("lab trace", angle, phi, "no", wb.closed_form(angle, phi), math.nan, [res]))
    return rows


def dump_rows(paths) -> list[dict]:
    """Real piles: the estimator on each dump, and the closed form at its band slope with phi = the flat top's
    radius (``plateau_radius``, the pooled envelope's hinge) over the reach of the envelope (the median over
    72 half-views, every 5°, of the farthest pile sphere's distance along the view from the axis)."""
    rows = []
    for path in paths:
        atoms = pile.read_dump(path).atoms
        res = pile.repose_angle(atoms)
        x, y, z, r, mol = pile.pile_arrays(atoms)
        keep = pile.main_pile(x, y, z, r, mol)
        dx, dy = x[keep] - res.axis[0], y[keep] - res.axis[1]
        reach = []
        for v in range(0, 180, 5):
            s = dx * math.cos(math.radians(v)) + dy * math.sin(math.radians(v))
            reach += [float(s.max()), float(-s.min())]
        phi = res.plateau_radius / statistics.median(reach)
        rows.append(
            {
                "dump": str(path),
                "band": res.mean,
                "whole": res.whole,
                "plateau": res.plateau_radius,
                "reach": statistics.median(reach),
                "phi": phi,
                "closed": wb.closed_form(res.mean, phi),
            }
        )
    return rows


def print_dumps(rows) -> None:
    print(
        "| dump | band `mean` ° | flat-top radius mm | reach mm | φ | closed form at the band slope ° "
        "| `whole` read ° | whole − closed form ° |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(
            f"| {r['dump']} | {r['band']:.2f} | {r['plateau'] * 1e3:.1f} | {r['reach'] * 1e3:.0f} | {r['phi']:.3f} "
            f"| {r['closed']:.2f} | {r['whole']:.2f} | {r['whole'] - r['closed']:+.2f} |"
        )


def mean(xs) -> float:
    return statistics.fmean(xs)


def row(kind, angle, phi, strays, closed, model, results) -> dict:
    return {
        "kind": kind,
        "angle": angle,
        "phi": phi,
        "strays": strays,
        "closed": closed,
        "model": model,
        "whole": mean(r.whole for r in results),
        "band": mean(r.mean for r in results),
    }


def fmt(v: float, digits: int = 2) -> str:
    return "–" if not math.isfinite(v) else f"{v:.{digits}f}"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=2, help="piles per row (seeds 0..N-1), default 2")
    ap.add_argument("--dumps", nargs="+", metavar="DUMP", help="instead: real piles' final dumps (see the docstring)")
    args = ap.parse_args(argv)
    seeds = range(args.seeds)
    t0 = time.perf_counter()
    if args.dumps:
        print_dumps(dump_rows(args.dumps))
        print(f"\n{len(args.dumps)} dumps; {time.perf_counter() - t0:.0f} s")
        return
    rows = sphere_rows(seeds) + clump_rows(seeds) + trace_rows()
    print(
        "| pile | flank slope ° | plateau fraction φ | strays | expected: closed form ° | expected: bin model ° "
        "| `whole` read ° | whole − closed form ° | band `mean` read ° |"
    )
    print("|---|---:|---:|---|---:|---:|---:|---:|---:|")
    for r in rows:
        print(
            f"| {r['kind']} | {r['angle']:g} | {r['phi']:.3g} | {r['strays']} | {fmt(r['closed'])} | {fmt(r['model'])} "
            f"| {fmt(r['whole'])} | {r['whole'] - r['closed']:+.2f} | {fmt(r['band'])} |"
        )
    print(f"\n{args.seeds} seeds per pile row; {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
