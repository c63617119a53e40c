"""Shallow piles (issue 25 item 8): the band reading of piles 4-8 sphere diameters high.

The piles are made here by a generator of their own, not rkbcal/synthetic.py nor the generators of
tests/test_pile.py: spheres of the beans' radius are poured one at a time onto the floor and come to
rest in the lowest of a few spots near where they fall (a pocket of the spheres below, a random
loose-close packing), and a sphere is kept only if its top stays under a prescribed profile: a cone or
truncated cone of known slope. The floor layer runs one sphere diameter past the point where the
profile is one diameter up, so the toe's last layer ends in a one-sphere step (the case the reviewer
found: its step is where the band's old lower edge, 1.5 diameters up, falls). A few strays: some far
out on the floor, some touching the toe.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy.spatial import cKDTree

from rkbcal import pile

R = 2.825e-3  # m: the beans' sphere radius
D = 2.0 * R


def profile(angle, height, base, *, steep=None, toe_step=1.0):
    """Height (m) under which sphere tops must stay, as a function of (x, y): flat out to the
    plateau edge, then falling at ``angle`` degrees (``steep`` for x > 0, if given) to the floor at
    ``base`` m from the axis on the ``angle`` side. Near the floor the floor layer is allowed
    ``toe_step`` diameters beyond where the cone is one diameter up."""
    tan = math.tan(math.radians(angle))
    tan_x = tan if steep is None else math.tan(math.radians(steep))
    plateau = base - height / tan
    if plateau < 0:
        raise ValueError(f"a {angle} deg cone {height * 1e3:.1f} mm high needs a base of {height / tan:.3f} m")

    def ceiling(x, y):
        t = np.where(x > 0, tan_x, tan)
        out = np.maximum(np.hypot(x, y) - plateau, 0.0)
        c = height - t * out
        return np.where(c + toe_step * D * t >= D, np.maximum(c, D), c)

    reach = plateau + height / min(tan, tan_x) + toe_step * D
    return ceiling, reach


def poured(angle, height, base, seed, *, steep=None, toe_step=1.0, n_far=4, n_toe=2, tries=16, patience=1500):
    """Spheres poured under the profile (see the module docstring); returns an atoms table.

    Each round drops a batch of spheres far enough apart not to meet; each is tried at ``tries``
    spots within half a diameter of where it falls and rests at the lowest (the floor, or on the
    highest sphere it touches below it); it stays if its top is under the profile. Pouring stops
    after ``patience`` drops in a row found no room."""
    rng = np.random.default_rng([seed, 25, 8])
    ceiling, reach = profile(angle, height, base, steep=steep, toe_step=toe_step)
    pts = np.zeros((0, 3))
    idle = 0
    while idle < patience:
        fall = rng.uniform(-reach, reach, (300, 2))
        fall = fall[np.hypot(fall[:, 0], fall[:, 1]) <= reach]
        apart = np.ones(len(fall), bool)
        for i, j in sorted(cKDTree(fall).query_pairs(2.2 * D)):
            if apart[i] and apart[j]:
                apart[j] = False
        fall = fall[apart]
        spots = (fall[:, None, :] + rng.uniform(-R, R, (len(fall), tries, 2))).reshape(-1, 2)
        z = np.full(len(spots), R)
        if len(pts):
            # every sphere within one diameter across (a column of the pile holds fewer than 64)
            dist, idx = cKDTree(pts[:, :2]).query(spots, 64, distance_upper_bound=D)
            assert not np.isfinite(dist[:, -1]).any()
            near = np.isfinite(dist)
            idx = np.where(near, idx, 0)
            on = np.where(near, pts[idx, 2] + np.sqrt(np.maximum(D * D - dist * dist, 0.0)), 0.0)
            z = np.maximum(z, on.max(axis=1))
        z = np.where(z + R <= ceiling(spots[:, 0], spots[:, 1]) + 1e-12, z, np.inf).reshape(len(fall), tries)
        best = z.argmin(axis=1)
        rows = np.arange(len(fall))
        kept = np.isfinite(z[rows, best])
        spots = spots.reshape(len(fall), tries, 2)[rows, best]
        pts = np.vstack([pts, np.column_stack([spots[kept], z[rows, best][kept]])])
        idle = idle + len(fall) if not kept.any() else 0
    # strays: spheres far out on the floor (dropped as strays) and spheres lying against the toe,
    # touching one of its 30 outermost spheres (kept as part of the pile)
    rho = np.hypot(pts[:, 0], pts[:, 1])
    phi = rng.uniform(0.0, 2.0 * math.pi, n_far)
    far = rng.uniform(rho.max() + 4 * D, rho.max() + 10 * D, n_far)
    edge = pts[rng.choice(np.argsort(rho)[-30:], n_toe, replace=False)]
    out = edge[:, :2] / np.hypot(edge[:, 0], edge[:, 1])[:, None]
    strays = np.vstack(
        [
            np.column_stack([far * np.cos(phi), far * np.sin(phi), np.full(n_far, R)]),
            np.column_stack([edge[:, :2] + D * out, np.full(n_toe, R)]),
        ]
    )
    pts = np.vstack([pts, strays])
    return pd.DataFrame({"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2], "radius": R})


def turned(atoms: pd.DataFrame, degrees: float) -> pd.DataFrame:
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    out = atoms.copy()
    out["x"], out["y"] = c * atoms["x"] - s * atoms["y"], s * atoms["x"] + c * atoms["y"]
    return out


# (true angle in degrees, height in sphere diameters, footprint radius in m): truncated cones, plateaus
# of 15-50 mm, footprints of 75-130 mm like the real piles' (docs/estimator.md: reach about 80 mm)
SHALLOW = [(15, 4, 0.100), (18, 5, 0.100), (20, 6, 0.110), (22, 8, 0.130), (25, 4, 0.075), (25, 6, 0.095)]
STEEP = [(27, 6, 0.090), (38, 7, 0.075)]
SEEDS = 4  # piles per shallow configuration; 2 per steep one


@pytest.fixture(scope="module")
def readings():
    """Band reading (``mean``, the default silhouette) minus the true angle, per configuration."""
    out = {}
    for angle, height, base in SHALLOW + STEEP:
        n = SEEDS if (angle, height, base) in SHALLOW else 2
        out[angle, height] = [pile.repose_angle(poured(angle, height * D, base, s)).mean - angle for s in range(n)]
    return out


def test_shallow_piles_read_their_slope(readings):
    # The bound is |bias| <= 0.3 deg. One pile 4 diameters high is a noisy reading (sd 0.3-0.8 deg from
    # pile to pile: 7-9 envelope points per flank band), so per configuration the mean over its piles
    # must lie within 0.3 deg plus two standard errors of that mean (a bias well beyond 0.3 deg would
    # show as a mean outside it), and over all shallow piles together (24, standard error about 0.07 deg)
    # within 0.3 deg outright. Most of the bias is the silhouette's own flat offset, which a photograph
    # shares (docs/estimator.md: -0.2 to -0.36 deg on cones, more on smaller piles); section views read
    # the same kind of piles within 0.1 deg per shallow configuration (bench/bench_shallow_piles.py).
    for (angle, height), errs in readings.items():
        m, se = float(np.mean(errs)), float(np.std(errs, ddof=1)) / math.sqrt(len(errs))
        assert abs(m) <= 0.3 + 2.0 * se, (angle, height, np.round(errs, 2))
    shallow = {(angle, height) for angle, height, _ in SHALLOW}
    pooled = [e for key, errs in readings.items() if key in shallow for e in errs]
    assert len(pooled) == SEEDS * len(SHALLOW)
    assert abs(float(np.mean(pooled))) <= 0.3, np.round(pooled, 2)


def test_turning_a_pile_does_not_make_its_reading_jump():
    # A small pile (386 spheres, 4.5 diameters high) whose +x half falls at 50 deg, the rest at 22: in
    # the views near the x axis its steep flank is too short to fit at one-diameter bins. Turned about
    # its axis in 8 steps of 5.6 deg, the 0-deg view's steep flank is too sparse at most turns. It
    # used to raise, which sent the whole pile to finer bins: the readings jumped between 22.9, 25.7
    # and 27.6 deg (bin widths 1, 0.5 and 0.25 diameters). Now that flank is replaced by the nearest
    # fitted one. Bound 0.3 deg: turning a pile changes only which spheres each view samples, which
    # moves readings by 0.01-0.13 deg on these piles, while a switch of bin width moves this pile by
    # 2.8 deg or more (and moved the reviewer's 100-bean smoke pile by about 1.1 deg).
    angle = 22.0
    height = 4.5 * D
    atoms = poured(angle, height, height / math.tan(math.radians(angle)) + 0.01, 0, steep=50.0)
    res = [pile.repose_angle(turned(atoms, 5.6 * k)) for k in range(8)]
    means = [r.mean for r in res]
    assert len({r.bin_width for r in res}) == 1, [r.bin_width / D for r in res]
    assert max(means) - min(means) <= 0.3, np.round(means, 2)
    # the case the test is about: at some turns the 0-deg view had a flank too sparse to fit
    sparse0 = [r for r in res if {f.side for f in r.flanks if f.view == 0.0} != {"left", "right"}]
    assert sparse0 and all(r.n_skipped > 0 for r in sparse0)
    for r in sparse0:  # the 0-deg readings are fitted flanks of the nearest views, both sides
        fitted = {(f.angle, f.whole) for f in r.flanks}
        assert (r.left, r.whole_left) in fitted and (r.right, r.whole_right) in fitted
    # and the pile reads between its two slopes: the gentle half takes most of the flanks
    assert all(angle < m < 50.0 for m in means), np.round(means, 2)
