"""The repose-angle estimator (rkbcal/pile.py) measured on its own (docs/estimator.md).

    python bench/bench_estimator.py rotation [--piles N] [--turns K] [--module PATH]
    python bench/bench_estimator.py bias [--seeds N] [--radius M] [--kinds K,..] [--angles A,..] [--module PATH]
    python bench/bench_estimator.py speed --module PATH [--dumps GLOB] [--rounds R]

``rotation``: real LIGGGHTS piles (the final dumps of ``work-instrument/jobs``, see
docs/instrument.md). Each pile is turned about the vertical through its axis by K angles
evenly spread over one view spacing (180° / n_views) and measured again; the spread of
those readings is noise the camera's azimuth adds, not the pile. Prints, per n_views, the
pooled and the largest per-pile sd of the mean angle and the cost of one analysis (ms,
median over the analyses, on this machine at its current load). ``--module`` measures
another version of the estimator, e.g. the one before issue 12:
``git show b3414be:rkbcal/pile.py > /tmp/pile_old.py`` then ``--module /tmp/pile_old.py``.

``bias``: synthetic piles of bean clumps of known slope (rkbcal/synthetic.py): sharp,
truncated and round-topped cones, 15-45°, at random bean orientations, with strays, an
off-axis apex and unequal flanks. Per pile type and angle, N seeds (N piles): the mean
error with its 95 % confidence interval, the per-pile sd and the largest single-pile error.
``mean`` is compared with the mean of the true flank angles of the same views (computed
from the generating surface), ``left``/``right`` of unequal piles with the true slopes.
``speed``: the cost of one analysis by this estimator against ``--module`` (an older pile.py), side by
side in one process, alternating rounds, on the final dumps matching ``--dumps`` (real LIGGGHTS piles),
and whether every reading (``PileAngle.to_dict()``) is identical.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from rkbcal import pile

VIEWS = (4, 8, 16, 32, 64, 90, 128, 180)


def load_estimator(path: str | None):
    if not path:
        return pile
    spec = importlib.util.spec_from_file_location("rkbcal._pile_other", path, submodule_search_locations=None)
    mod = importlib.util.module_from_spec(spec)
    mod.__package__ = "rkbcal"  # its relative imports (.errors, .limits) resolve to this checkout
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def real_piles(n: int):
    """Every k-th final dump of the instrument study, so each geometry is represented."""
    dumps = sorted((ROOT / "work-instrument" / "jobs").glob("*/post/final.dump"))
    if not dumps:
        sys.exit(
            "no final dumps under work-instrument/jobs (see docs/instrument.md: bench_instrument.py restore "
            "keeps records only; the dumps come from `run`)"
        )
    step = max(1, len(dumps) // n)
    return [(d.parent.parent.name, pile.read_dump(d).atoms) for d in dumps[::step][:n]]


def turned(atoms, axis, angle_deg):
    """The pile turned by ``angle_deg`` about the vertical through ``axis``."""
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    dx, dy = atoms["x"].to_numpy() - axis[0], atoms["y"].to_numpy() - axis[1]
    return atoms.assign(x=axis[0] + c * dx - s * dy, y=axis[1] + s * dx + c * dy)


def rotation(n_piles: int, turns: int, module: str | None, views=VIEWS) -> None:
    est = load_estimator(module)
    piles = real_piles(n_piles)
    print(f"estimator: {module or 'rkbcal/pile.py'}; {len(piles)} real piles, {turns} turns per view spacing")
    print("| n_views | pooled rotation sd ° | largest per-pile sd ° | mean angle ° (pile avg) | ms per analysis |")
    print("|---:|---:|---:|---:|---:|")
    for nv in views:
        sds, means, cost = [], [], []
        for _, atoms in piles:
            axis = est.repose_angle(atoms, n_views=4).axis
            vals = []
            for k in range(turns):
                a = turned(atoms, axis, (180.0 / nv) * k / turns)
                t0 = time.perf_counter()
                vals.append(est.repose_angle(a, n_views=nv).mean)
                cost.append(1e3 * (time.perf_counter() - t0))
            sds.append(statistics.stdev(vals))
            means.append(statistics.fmean(vals))
        pooled = math.sqrt(statistics.fmean([s * s for s in sds]))
        print(
            f"| {nv} | {pooled:.3f} | {max(sds):.3f} | {statistics.fmean(means):.2f} | {statistics.median(cost):.0f} |",
            flush=True,
        )


def bias(seeds: int, radius: float, kinds, angles, module: str | None, rows_out: str | None = None) -> None:
    """Per pile type, angle and compared quantity: mean error over seeds with its 95 % CI,
    the per-pile sd and the largest single-pile error (rkbcal/synthetic.py bias_rows)."""
    import json

    from rkbcal import synthetic

    est = load_estimator(module)
    slab = getattr(est, "VIEW_SLAB_DIAMETERS", 0)
    print(f"side views: {f'section, arc of {slab:g} diameters' if slab else 'photograph silhouette'}")
    t0 = time.perf_counter()
    rows = synthetic.bias_rows(kinds=kinds, angles=angles, seeds=range(seeds), radius=radius, estimator=est)
    took = time.perf_counter() - t0
    if rows_out:
        Path(rows_out).write_text(json.dumps(rows))
    print(
        f"estimator: {module or 'rkbcal/pile.py'}; radius {radius * 1e3:.0f} mm, {seeds} seeds, "
        f"{took / max(1, len(rows)):.1f} s per pile"
    )
    print(
        "| pile | angle ° | compared | beans | true ° | mean error ° | 95 % CI ± | per-pile sd ° | "
        r"largest \|error\| ° | bound met |"
    )
    print("|---|---:|---|---:|---:|---:|---:|---:|---:|---|")
    worst = 0.0
    for g in synthetic.summarise(rows):
        ok = abs(g["mean_error"]) + g["ci"] <= 0.2
        worst = max(worst, abs(g["mean_error"]) + g["ci"])
        print(
            f"| {g['kind']} | {g['angle']:.0f} | {g['what']} | {g['n_beans']:.0f} | {g['true']:.2f} | "
            f"{g['mean_error']:+.3f} | {g['ci']:.3f} | {g['sd']:.3f} | {g['max_abs']:.2f} | "
            f"{'yes' if ok else 'NO'} |",
            flush=True,
        )
    print(f"\nlargest |mean error| + CI: {worst:.3f}° over {len(rows)} readings")


def speed(module: str | None, pattern: str, rounds: int) -> None:
    import glob
    import json

    if not module:
        sys.exit("speed needs --module PATH: the estimator to compare with")
    old = load_estimator(module)
    dumps = sorted(glob.glob(pattern))
    if not dumps:
        sys.exit(f"no dumps match {pattern!r}")
    atoms = [pile.read_dump(d).atoms for d in dumps]
    cost = {"this": 0.0, "other": 0.0}
    same = True
    for _ in range(rounds):
        for name, mod in (("other", old), ("this", pile)):
            t0 = time.perf_counter()
            out = [json.dumps(mod.repose_angle(a).to_dict(), sort_keys=True, default=str) for a in atoms]
            cost[name] += time.perf_counter() - t0
            if name == "other":
                ref = out
        same = same and out == ref
    n = rounds * len(atoms)
    print(
        f"{len(atoms)} piles x {rounds} rounds: this {1e3 * cost['this'] / n:.0f} ms per analysis, "
        f"other {1e3 * cost['other'] / n:.0f} ms; ratio {cost['other'] / cost['this']:.2f}; "
        f"readings identical: {same}"
    )


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("rotation", "bias", "speed"))
    ap.add_argument("--dumps", default="work-*/jobs/*/post/final.dump", help="speed: final dumps (a glob)")
    ap.add_argument("--rounds", type=int, default=3, help="speed: rounds over the dumps")
    ap.add_argument("--piles", type=int, default=10, help="real piles (every k-th of the 52)")
    ap.add_argument("--turns", type=int, default=8, help="turns per view spacing")
    ap.add_argument("--views", type=str, default=",".join(map(str, VIEWS)))
    ap.add_argument("--module", help="path of another pile.py to measure (the 'before' column)")
    ap.add_argument("--seeds", type=int, default=8, help="seeds per synthetic pile type and angle")
    ap.add_argument("--radius", type=float, default=None, help="synthetic footprint radius, m (synthetic.RADIUS)")
    ap.add_argument("--kinds", default="sharp,truncated,round,off-axis,unequal")
    ap.add_argument("--angles", default="15,22,30,38,45")
    ap.add_argument("--rows", help="write every reading to this JSON file")
    ap.add_argument(
        "--view-slab",
        type=float,
        default=None,
        help="side-view arc width in sphere diameters (pile.VIEW_SLAB_DIAMETERS; 0: photograph silhouette)",
    )
    a = ap.parse_args(argv)
    if a.view_slab is not None:
        load_estimator(a.module).VIEW_SLAB_DIAMETERS = a.view_slab
    if a.what == "speed":
        speed(a.module, a.dumps, a.rounds)
    elif a.what == "rotation":
        rotation(a.piles, a.turns, a.module, tuple(int(v) for v in a.views.split(",")))
    else:
        from rkbcal import synthetic

        bias(
            a.seeds,
            a.radius or synthetic.RADIUS,
            a.kinds.split(","),
            tuple(float(v) for v in a.angles.split(",")),
            a.module,
            a.rows,
        )


if __name__ == "__main__":
    main()
