"""The band reading of shallow piles (issue 25 item 8, docs/estimator.md "Shallow piles").

    python bench/bench_shallow_piles.py [--seeds N]

Prints a Markdown table: per pile configuration (true angle, height in sphere diameters, footprint
radius), over N seeds (default 6), the band reading (``PileAngle.mean``, the default silhouette) with
the line stopping at the old 1.5 diameters above the floor (``pile.TOE_FIT_DIAMETERS`` set to
``pile.TOE_LAYER_DIAMETERS``, the rule kept) and at the 2 diameters that were tried, their bias (mean
error ± 95 % t interval),
per-pile sd, the new section-view reading (``view_slab=6``, which removes the silhouette's own flat
offset) and whether ``whole`` is bit-identical between old and new on every pile. The piles are
tests/test_shallow_piles.py's (spheres poured under a cone profile, a one-sphere step at the toe, a
few strays); ``--layered`` adds piles of flat close-packed layers (a stress case: terraces).

    python bench/bench_shallow_piles.py rotation [--rkbcal DIR]

turns the small unequal pile of ``test_turning_a_pile_does_not_make_its_reading_jump`` in 8 steps of
5.6° and prints the reading, bin width and whether the 0° view had both flanks. ``--rkbcal DIR``
imports rkbcal from DIR instead (an old version: ``git archive a9cea30 rkbcal | tar -x -C DIR``).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _rkbcal_dir(argv: list[str]) -> str:
    """The directory to import rkbcal from: ``--rkbcal DIR`` (read before the imports), else the repository."""
    for i, a in enumerate(argv):
        if a == "--rkbcal" and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--rkbcal="):
            return a.split("=", 1)[1]
    return str(ROOT)


sys.path.insert(0, str(ROOT / "tests"))  # the generator of the tests
sys.path.insert(0, _rkbcal_dir(sys.argv[1:]))

import numpy as np
import pandas as pd
import test_shallow_piles as sp
from scipy import stats

from rkbcal import pile


def layered(angle: float, layers: int, base: float, seed: int) -> pd.DataFrame:
    """Flat close-packed (ABC) layers, turned and shifted at random, each sphere kept if its top is
    under a truncated cone whose top is the top layer's (``layers`` layers), with the floor layer
    one diameter past where the cone is one diameter up (no strays)."""
    D, R = sp.D, sp.R
    rng = np.random.default_rng([seed, 25, 8, 1])
    dz = D * math.sqrt(2.0 / 3.0)
    height = D + (layers - 1) * dz
    ceiling, reach = sp.profile(angle, height, base)
    m = int(reach / D) + 3
    i, j = np.meshgrid(np.arange(-m, m + 1), np.arange(-m, m + 1))
    bx, by = ((i + 0.5 * j) * D).ravel(), (j * D * math.sqrt(3.0) / 2.0).ravel()
    turn, shift = rng.uniform(0.0, 2.0 * math.pi), rng.uniform(-D, D, 2)
    c, s = math.cos(turn), math.sin(turn)
    pts = []
    for k in range(layers + 1):
        x0 = bx + (k % 3) * 0.5 * D + shift[0]
        y0 = by + (k % 3) * D / (2.0 * math.sqrt(3.0)) + shift[1]
        x, y = c * x0 - s * y0, s * x0 + c * y0
        z = np.full(x.size, R + k * dz)
        ok = z + R <= ceiling(x, y) + 1e-12
        pts.append(np.column_stack([x[ok], y[ok], z[ok]]))
    p = np.vstack(pts)
    return pd.DataFrame({"x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "radius": R})


def _stats(errs):
    m = statistics.fmean(errs)
    sd = statistics.stdev(errs) if len(errs) > 1 else math.nan
    ci = stats.t.ppf(0.975, len(errs) - 1) * sd / math.sqrt(len(errs)) if len(errs) > 1 else math.nan
    return m, ci, sd


def bias_table(seeds: int, with_layered: bool) -> None:
    D = sp.D
    rows = [("poured", a, h, b) for a, h, b in sp.SHALLOW + sp.STEEP]
    if with_layered:
        rows += [("layered", a, n, b) for a, n, b in [(15, 5, 0.1), (18, 6, 0.1), (20, 7, 0.11), (25, 7, 0.095)]]
    print(
        "| pile | true ° | height (diameters) | footprint m | piles | kept (1.5 d): bias ± 95 % CI ° | sd ° "
        "| tried (2 d): bias ± 95 % CI ° | sd ° | section views (1.5 d): bias ± CI ° | `whole` kept = tried |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    keep = 2.0  # the stop that was tried (the adopted one is pile.TOE_LAYER_DIAMETERS)
    for kind, angle, h, base in rows:
        old, new, sec, same = [], [], [], True
        for seed in range(seeds):
            atoms = sp.poured(angle, h * D, base, seed) if kind == "poured" else layered(angle, h, base, seed)
            try:
                pile.TOE_FIT_DIAMETERS = pile.TOE_LAYER_DIAMETERS
                r_old = pile.repose_angle(atoms)
            finally:
                pile.TOE_FIT_DIAMETERS = keep
            pile.TOE_FIT_DIAMETERS = keep
            try:
                r_new = pile.repose_angle(atoms)
            finally:
                pile.TOE_FIT_DIAMETERS = pile.TOE_LAYER_DIAMETERS
            old.append(r_old.mean - angle)
            new.append(r_new.mean - angle)
            sec.append(pile.repose_angle(atoms, view_slab=pile.SECTION_VIEW_DIAMETERS).mean - angle)
            same &= r_old.whole == r_new.whole and r_old.bin_width == r_new.bin_width
            height = r_new.apex_height / D
        (mo, co, so), (mn, cn, sn), (ms, cs, _) = _stats(old), _stats(new), _stats(sec)
        print(
            f"| {kind} | {angle:g} | {height:.1f} | {base:.3f} | {seeds} | {mo:+.2f} ± {co:.2f} | {so:.2f} "
            f"| {mn:+.2f} ± {cn:.2f} | {sn:.2f} | {ms:+.2f} ± {cs:.2f} | {'yes' if same else 'NO'} |",
            flush=True,
        )


def rotation() -> None:
    D = sp.D
    angle, height = 22.0, 4.5 * D
    atoms = sp.poured(angle, height, height / math.tan(math.radians(angle)) + 0.01, 0, steep=50.0)
    print(f"rkbcal from {Path(pile.__file__).parent}, ESTIMATOR_VERSION {pile.ESTIMATOR_VERSION}")
    print("| turn ° | mean ° | left ° | right ° | whole ° | bin width (diameters) | 0° view's flanks fitted |")
    print("|---:|---:|---:|---:|---:|---:|---|")
    for k in range(8):
        r = pile.repose_angle(sp.turned(atoms, 5.6 * k))
        v0 = sorted(f.side for f in r.flanks if f.view == 0.0)
        print(
            f"| {5.6 * k:.1f} | {r.mean:.2f} | {r.left:.2f} | {r.right:.2f} | {r.whole:.2f} "
            f"| {r.bin_width / D:.2f} | {', '.join(v0)} |",
            flush=True,
        )


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", nargs="?", default="bias", choices=["bias", "rotation"])
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--layered", action="store_true", help="add piles of flat close-packed layers")
    ap.add_argument("--rkbcal", help="import rkbcal from this directory (an old version)")
    args = ap.parse_args(argv)
    t0 = time.time()
    if args.what == "rotation":
        rotation()
    else:
        bias_table(args.seeds, args.layered)
    print(f"\n{time.time() - t0:.0f} s", file=sys.stderr)


if __name__ == "__main__":
    main()
