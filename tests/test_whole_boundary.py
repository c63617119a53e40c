"""The paper's whole-boundary fit (``PileAngle.whole``, ``BoundaryAngle.whole``) against analytic answers (issue 25).

The whole fit is one least-squares line through every envelope point of a flank, from the axis out to the
toe (the paper, section 2.2.1), averaged over both flanks of every side view. It takes in the flat top and
the toe, so on a truncated cone it reads lower than the flank slope, by an amount set by the plateau
fraction ``phi = p / R`` (plateau radius over the distance from the axis to the toe). These tests derive
that amount from the generating profile, not from the estimator, and check the estimator against it
(docs/estimator.md, last section; the table there is ``bench/bench_whole_boundary.py``, which uses the
generators and expectations of this file).

**Closed form.** Points uniform in the distance ``d`` from the axis over ``[0, R]``, on the profile
``h(d) = H`` for ``d < p`` and ``H - t (d - p)`` for ``p < d < R`` (``t`` the tangent of the flank slope,
``q = R - p``): ``var d = R²/12`` and ``cov(d, h) = -t q² (3R - 2q) / (12 R)``, so the least-squares slope is
``-t k`` with ``k(phi) = (1 - phi)² (1 + 2 phi)``, and ``whole = atan(k tan a)``: k = 1 on a sharp cone,
0.784 at phi = 0.3 (a 30° flank reads 24.35°), 0.5 at phi = 0.5 (30° reads 16.10°).

**Bin model** (the same profile, sampled where the estimator samples it). A side view's envelope is the
highest sphere top per bin of width ``w`` (one diameter), bins anchored at the axis, each point kept at its
sphere's own distance. On a falling flank the highest top of a bin is the bin's sphere nearest the axis, at
the bin's inner edge; on the flat top every sphere of the bin is as high and any may be kept: on average
the centre of the bin's flat part. The bin model is the least-squares line through the profile at those
positions, one per bin out to the toe; at 22 bins per flank it is within 0.1° of the closed form.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pandas as pd
import pytest

from rkbcal import pile, synthetic

R_S = 2.825e-3  # m: the beans' sphere radius (Table 1, cases/rkb.toml)
D = 2.0 * R_S
W = pile.DEFAULT_BIN_DIAMETERS * D  # the envelope bin at the estimator's first automatic width
# Axis to toe, m: 21.6 bins, so the last bin (21.0-21.6 bins out) holds a sphere near the view plane in nearly
# every view (at 21.25 bins it was empty in some views, and the envelope's end moved from view to view).
R_PILE = 21.6 * W
SLOPES = (20.0, 30.0)
PLATEAUS = (0.0, 0.3, 0.5)
# |whole - expectation| on the sphere piles, degrees. Budget: the flank points sit 0-0.2 bin beyond the bin's
# inner edge (the bin model moves by up to 0.14° over that range at phi = 0.5); a silhouette point lies below
# the profile at its own distance by up to 0.9 mm (its sphere is off the view plane), which reads sharp
# cones 0.05-0.1° flat; 4 seeds scatter by 0.04°. Sum 0.28°.
TOL_SPHERES = 0.3


# ------------------------------------------------------------------------------------ analytic expectations


def flank_factor(phi: float) -> float:
    """k(phi): the whole line's slope over the flank's, for points uniform in d from the axis to the toe."""
    return (1.0 - phi) ** 2 * (1.0 + 2.0 * phi)


def closed_form(angle: float, phi: float) -> float:
    """Whole-boundary reading (degrees) of a truncated cone of flank slope ``angle``, plateau fraction ``phi``."""
    return math.degrees(math.atan(flank_factor(phi) * math.tan(math.radians(angle))))


def exact_slope(knots_d, knots_h, lo: float, hi: float) -> float:
    """Least-squares slope of the piecewise-linear profile through the knots (constant beyond the end
    knots) for d uniform on [lo, hi]: exact integrals of 1, d, d², h and d h over each linear piece."""
    kd = np.concatenate([[min(lo, knots_d[0])], knots_d, [max(hi, knots_d[-1])]])
    kh = np.concatenate([[knots_h[0]], knots_h, [knots_h[-1]]])
    m = np.zeros(5)
    for a0, b0, ha, hb in zip(kd[:-1], kd[1:], kh[:-1], kh[1:]):
        a, b = max(a0, lo), min(b0, hi)
        if b <= a:
            continue
        g = (hb - ha) / (b0 - a0)  # h = c0 + g d on this piece
        c0 = ha - g * a0
        i0, i1, i2 = b - a, (b * b - a * a) / 2.0, (b**3 - a**3) / 3.0
        m += [i0, i1, i2, c0 * i0 + g * i1, c0 * i1 + g * i2]
    n, sd, sdd, sh, sdh = m / m[0]
    return (sdh - sd * sh) / (sdd - sd * sd)


def profile(r, angle: float, phi: float, radius: float = R_PILE):
    """Height of the sphere tops at distance ``r`` from the axis: flat out to ``phi * radius``, then falling at
    ``angle`` to one diameter (a sphere on the floor) at ``radius``, the toe."""
    p = phi * radius
    return D + math.tan(math.radians(angle)) * np.clip(radius - np.maximum(r, p), 0.0, None)


def bin_positions(phi: float, radius: float = R_PILE, width: float = W) -> np.ndarray:
    """The bin model's distances: per bin out to the toe, the centre of its flat part or its inner edge."""
    p = phi * radius
    lo = width * np.arange(math.ceil(radius / width))
    hi = np.minimum(lo + width, radius)
    return np.where(lo >= p, lo, 0.5 * (lo + np.minimum(hi, p)))


def line_deg(d, h) -> float:
    dc = d - d.mean()
    return math.degrees(math.atan(abs(float((dc * (h - h.mean())).sum() / (dc * dc).sum()))))


def bin_model(angle: float, phi: float, radius: float = R_PILE) -> float:
    d = bin_positions(phi, radius)
    return line_deg(d, profile(d, angle, phi, radius))


def predicted_stray_shift(angle: float, phi: float, strays_xy: np.ndarray, n_views: int = pile.DEFAULT_VIEWS):
    """Expected change of ``whole`` (degrees) from spheres lying on the floor beyond the toe at ``strays_xy``.

    A stray's top is one diameter up, the lowest top there is: it is an envelope point only in a bin beyond
    the pile's last one (where no pile sphere is), so a view sees it when its distance along the view
    ``|s|`` reaches past ``ceil(R / w)`` bins, i.e. in the views within about ``acos(R / rho)`` of its azimuth,
    on one flank. There it adds the point ``(|s|, D)`` to the bin model's points, and moves that flank's line
    by its residual times its leverage: on a sharp cone the floor beyond the toe lies above the line's
    extension (the line flattens), while the line through a truncated cone passes above the toe by
    ``t R phi² (1 - phi)`` (the residual of the closed form's line at d = R), so it steepens. The change is the
    mean over all flanks, the unaffected ones counting 0."""
    d0 = bin_positions(phi)
    h0 = profile(d0, angle, phi)
    base = line_deg(d0, h0)
    total = 0.0
    for k in range(n_views):
        v = math.pi * k / n_views
        s = strays_xy[:, 0] * math.cos(v) + strays_xy[:, 1] * math.sin(v)
        for side in (-1.0, 1.0):
            d = side * s[side * s > 0]
            extra = {}
            for b, dd in zip(np.floor(d / W).astype(int), d):
                if b >= len(d0):
                    extra.setdefault(b, dd)  # one point per bin; equal tops, any one of them
            if extra:
                dx = np.concatenate([d0, list(extra.values())])
                total += line_deg(dx, np.concatenate([h0, np.full(len(extra), D)])) - base
    return total / (2 * n_views)


# ---------------------------------------------------------------------------------------- sphere piles


def sphere_pile(angle: float, phi: float, seed: int, radius: float = R_PILE) -> pd.DataFrame:
    """Equal spheres of the beans' radius whose tops lie on ``profile``: a surface layer on a turned, jittered
    hexagonal lattice of touching spheres over the disc out to the toe (centres within ``radius`` of the axis),
    and a second layer one diameter below it, shifted by half a spacing, where it clears the floor. The
    estimator sees sphere tops only; the second layer is there so that the pile is not a single sheet, and it
    never reaches the envelope (its tops are a diameter under the surface, the surface falls at most 0.35 D
    over the half-spacing shift at 30°). Spheres may overlap: only their tops matter, and main_pile links them."""
    rng = np.random.default_rng([seed, 25])
    m = int(radius / D) + 2
    i, j = np.meshgrid(np.arange(-m, m + 1), np.arange(-m, m + 1))
    x0 = ((i + 0.5 * (j % 2)) * D).ravel()
    y0 = (j * D * math.sqrt(3.0) / 2.0).ravel()
    turn = rng.uniform(0.0, 2.0 * math.pi)
    x = x0 * math.cos(turn) - y0 * math.sin(turn) + rng.uniform(-0.2, 0.2, x0.size) * D
    y = x0 * math.sin(turn) + y0 * math.cos(turn) + rng.uniform(-0.2, 0.2, x0.size) * D
    on = np.hypot(x, y) <= radius
    x, y = x[on], y[on]
    top = profile(np.hypot(x, y), angle, phi, radius)
    xs, ys = x + 0.5 * D * math.cos(turn), y + 0.5 * D * math.sin(turn)
    z2 = profile(np.hypot(xs, ys), angle, phi, radius) - D - R_S
    low = z2 >= R_S
    pts = np.vstack([np.column_stack([x, y, top - R_S]), np.column_stack([xs[low], ys[low], z2[low]])])
    return pd.DataFrame({"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2], "radius": R_S})


def add_strays(atoms: pd.DataFrame, seed: int, n_near: int = 0, chain: int = 1, n_far: int = 0):
    """``atoms`` with spheres on the floor (z = R_S) beyond the toe; returns (atoms, near strays' x y).

    Near: ``n_near`` chains of ``chain`` touching spheres running radially out from the outermost pile sphere
    within 10° of a random azimuth (one sphere: a bean's end at the toe; three: a bean lying radially at
    the toe). They touch the pile, so main_pile keeps them. Far: ``n_far`` spheres 4-8 diameters beyond the toe,
    more than one radius of gap from any pile sphere, which main_pile drops."""
    rng = np.random.default_rng([seed, 99])
    x, y = atoms["x"].to_numpy(), atoms["y"].to_numpy()
    rho, az = np.hypot(x, y), np.arctan2(y, x)
    near = []
    for a in rng.uniform(0.0, 2.0 * math.pi, n_near):
        cand = np.flatnonzero(np.abs((az - a + math.pi) % (2.0 * math.pi) - math.pi) < math.radians(10.0))
        k = cand[np.argmax(rho[cand])]
        u = np.array([x[k], y[k]]) / rho[k]
        near += [np.array([x[k], y[k]]) + c * D * u for c in range(1, chain + 1)]
    far = [
        (r * math.cos(a), r * math.sin(a))
        for r, a in zip(R_PILE + rng.uniform(4.0, 8.0, n_far) * D, rng.uniform(0.0, 2.0 * math.pi, n_far))
    ]
    xy = np.array(near + far).reshape(-1, 2)
    extra = pd.DataFrame({"x": xy[:, 0], "y": xy[:, 1], "z": R_S, "radius": R_S})
    return pd.concat([atoms, extra], ignore_index=True), xy[: len(near)]


@functools.cache
def measured(angle: float, phi: float, seed: int = 0):
    atoms = sphere_pile(angle, phi, seed)
    return atoms, pile.repose_angle(atoms)


# ------------------------------------------------------------------------------------------------ tests


@pytest.mark.parametrize("phi", [0.0, 0.1, 0.3, 0.5, 0.8])
def test_closed_form_is_the_least_squares_slope(phi):
    # two derivations of one number: the closed form, and exact integrals over the pieces of the profile
    t = math.tan(math.radians(30.0))
    exact = exact_slope(np.array([phi, 1.0]), np.array([t * (1.0 - phi), 0.0]), 0.0, 1.0)
    assert exact == pytest.approx(-t * flank_factor(phi), rel=1e-12)
    assert flank_factor(0.0) == 1.0 and flank_factor(1.0) == 0.0
    assert flank_factor(0.3) == pytest.approx(0.784) and flank_factor(0.5) == pytest.approx(0.5)
    # the bin model of the estimator's sampling (22 points per flank) is near the closed form
    assert bin_model(30.0, phi) == pytest.approx(closed_form(30.0, phi), abs=0.15 if phi <= 0.5 else 0.5)


@pytest.mark.parametrize("phi", PLATEAUS)
@pytest.mark.parametrize("angle", SLOPES)
def test_whole_reads_the_generating_profile(angle, phi):
    atoms, res = measured(angle, phi)
    expect, model = closed_form(angle, phi), bin_model(angle, phi)
    assert res.n_strays == 0 and res.quality == "good"
    assert res.whole == pytest.approx(expect, abs=TOL_SPHERES)
    assert res.whole == pytest.approx(model, abs=TOL_SPHERES)
    # the band rule fits the flank alone: it reads the flank slope whatever the plateau
    assert res.mean == pytest.approx(angle, abs=TOL_SPHERES)
    if phi == 0.0:
        assert res.whole == pytest.approx(angle, abs=TOL_SPHERES)
        assert res.whole <= angle  # the silhouette's points lie at or below the profile, most below near the apex
    else:
        # a truncated cone reads lower than its flank, by the closed form's offset (-4.1° at 20°, phi = 0.3;
        # -9.7° at 20°, phi = 0.5; -5.6° / -13.9° at 30°)
        offset = res.whole - angle
        assert offset < -3.0
        assert offset == pytest.approx(expect - angle, abs=TOL_SPHERES)
        assert res.mean - res.whole == pytest.approx(angle - expect, abs=2 * TOL_SPHERES)
    # one photograph (the 0° view) alone: its two flanks' lines, 22 points of one silhouette each. A flank's
    # line scatters about the bin model: the flat top's points sit anywhere in their bins (that alone is sd
    # 0.10-0.17°, the bin model with those positions drawn at random) and the envelope's end moves by a bin
    # from view to view; over the pile's 360 flanks sd 0.08-0.10° on sharp cones, 0.22-0.46° on truncated
    # ones (seeds 0-1). The 0° view's flanks are two of them: within 4 sd plus the silhouette's 0.15°.
    flank_sd = float(np.std([f.whole for f in res.flanks]))
    assert flank_sd < (0.15 if phi == 0.0 else 0.5)
    for one in (res.whole_left, res.whole_right):
        assert one == pytest.approx(model, abs=4.0 * flank_sd + 0.15)


@pytest.mark.parametrize(("angle", "phi"), [(30.0, 0.0), (30.0, 0.3), (30.0, 0.5), (20.0, 0.5)])
def test_strays_beyond_the_toe(angle, phi):
    atoms, base = measured(angle, phi)
    # far strays: separate from the pile, dropped by main_pile, so nothing changes at all
    far, _ = add_strays(atoms, seed=1, n_far=4)
    res = pile.repose_angle(far)
    assert res.n_strays == 4 and res.n_spheres == base.n_spheres
    assert res.whole == base.whole and res.mean == base.mean
    # strays touching the toe stay in the pile (n_strays 0) and move `whole` by what the bin model predicts;
    # the band rule does not see them (they are below its bottom, 1.5 diameters up)
    for n_near, chain in ((3, 1), (3, 3)):
        near, xy = add_strays(atoms, seed=1, n_near=n_near, chain=chain)
        res = pile.repose_angle(near)
        assert res.n_strays == 0 and res.n_spheres == base.n_spheres + n_near * chain
        shift, predicted = res.whole - base.whole, predicted_stray_shift(angle, phi, xy)
        # measured within 0.052° and 14 % of the prediction (40 cases: seeds 0-2, two generator versions):
        # the pile's own last bin is empty in a few views and its toe points sit a little past their bins'
        # inner edges, which the bin model does not know; at phi = 0.3 the toe's residual nearly cancels
        # (-0.004 to +0.06°)
        assert shift == pytest.approx(predicted, abs=0.04 + 0.15 * abs(predicted)), (n_near, chain)
        assert abs(res.mean - base.mean) < 0.02
        if phi == 0.0:
            assert shift < 0  # the floor beyond the toe is above the line's extension: flatter
        elif phi == 0.5:
            assert shift > 0  # the line passes above the toe by t R phi² (1 - phi): steeper
        # three beans' worth at the toe move it by at most 0.6° (30°, phi = 0.5, 3 chains of 3)
        assert abs(shift) < 0.7


# ------------------------------------------------------------------------------------------ lab traces


def write_trace(path, angle, phi, *, start=0.0, end=1.0, n=141, radius=140.0, x_axis=640.0, y_floor=20.0):
    """A traced boundary of a truncated cone in pixels (long form: side, x, y; image y up): both sides from
    ``start`` to ``end`` times the toe distance ``radius`` from the axis at pixel ``x_axis``, ``n`` points each
    at the centres of ``n`` equal cells (a midpoint rule of the closed form's integrals: end points included
    would weigh the ends one cell too much, an O(1/n) error, 0.05° at n = 141), on the profile (the floor
    ``y_floor`` beyond the toe)."""
    d = start * radius + (np.arange(n) + 0.5) * (end - start) * radius / n
    t = math.tan(math.radians(angle))
    y = y_floor + t * np.clip(radius - np.maximum(d, phi * radius), 0.0, None)
    frame = pd.DataFrame(
        {"side": ["left"] * n + ["right"] * n, "x": np.r_[x_axis - d[::-1], x_axis + d], "y": np.r_[y[::-1], y]}
    )
    frame.to_csv(path, index=False, float_format="%.6f")
    return path


@pytest.mark.parametrize("phi", PLATEAUS)
@pytest.mark.parametrize("angle", SLOPES)
def test_lab_trace_whole_is_the_closed_form(tmp_path, angle, phi):
    # 141 points per side from the axis to the toe, at the centres of equal cells: the sums of the least-squares
    # fit are midpoint sums of the closed form's integrals, off by O(1/n²) ~ 1e-4 relative: 0.0003° here
    res = pile.boundary_angle(write_trace(tmp_path / "trace.csv", angle, phi))
    assert res.whole_left == pytest.approx(closed_form(angle, phi), abs=0.005)
    assert res.whole_right == pytest.approx(closed_form(angle, phi), abs=0.005)
    assert res.whole == pytest.approx(closed_form(angle, phi), abs=0.005)
    # the band (15-85 % of the apex height above the toe) leaves the flat top out: exactly the flank slope
    assert res.mean == pytest.approx(angle, abs=1e-4)


@pytest.mark.parametrize(
    ("start", "end", "what"),
    [
        (0.0, 1.0, "axis to toe (the paper)"),
        (0.3, 1.0, "shoulder to toe: the flank alone"),
        (0.15, 1.0, "half of the flat top"),
        (0.0, 1.25, "axis to toe and a quarter radius of floor"),
        (0.0, 0.9, "axis to 90 %: the toe cut off"),
    ],
)
def test_lab_trace_whole_depends_on_where_the_trace_ends(tmp_path, start, end, what):
    # phi = 0.3, 25°: the exact least-squares slope of the traced stretch of the profile
    angle, phi = 25.0, 0.3
    t = math.tan(math.radians(angle))
    expect = math.degrees(math.atan(-exact_slope(np.array([phi, 1.0]), np.array([t * (1 - phi), 0.0]), start, end)))
    res = pile.boundary_angle(write_trace(tmp_path / "trace.csv", angle, phi, start=start, end=end, n=201))
    assert res.whole == pytest.approx(expect, abs=0.005), what
    if start >= phi and end <= 1.0:
        assert res.whole == pytest.approx(angle, abs=1e-3)
    elif (start, end) == (0.0, 1.0):
        assert res.whole == pytest.approx(closed_form(angle, phi), abs=0.005)
    # axis to toe reads 20.08°; from half the flat top 23.16°, stopping 10 % short of the toe 19.06°, running
    # on a quarter radius along the floor 19.30°, from the shoulder 25.00°: the ends move it by 0.8-4.9°
    assert 15.0 < res.whole <= angle + 1e-3


# -------------------------------------------------------------------------------------- clump piles


def test_clump_piles_whole_below_band_by_the_closed_form():
    # synthetic.py's bean clumps (R = 0.13 m, 25°, one seed each). Beans cannot lie lower than a bean
    # lying flat (tops one diameter up), so a pile under the cone S ends where S is one diameter up:
    # R_toe = base - 2 r / tan a, and its plateau fraction is p / R_toe (0.331 here, not the nominal 0.3).
    # The predicted offset of the whole fit below the band is a_band - atan(k(phi) tan a_band), 5.8-5.9°.
    # Tolerance 1°: the whole fit also takes in the apex, which beans cannot fill to a point, and the
    # one-bean toe, where the envelope leaves the line: on sharp clump piles of this size they put `whole`
    # -0.1 to +0.9° below the band (4 seeds; up to 1.65° at R = 0.1 m, hence 1.5° for the sharp pile), and
    # the truncated ones' offset is -0.05 to +0.5° above the prediction (4 seeds).
    angle, radius = 25.0, 0.13
    reads = {}
    for kind in ("sharp", "truncated"):
        cone = synthetic.Cone(**synthetic.pile_types(angle, radius)[kind])
        res = pile.repose_angle(synthetic.deposit_kind(kind, cone, seed=0, n_strays=0))
        reads[kind] = res
    sharp, trunc = reads["sharp"], reads["truncated"]
    assert abs(sharp.mean - sharp.whole) < 1.5
    phi = 0.3 * radius / (radius - 2 * synthetic.R_SPHERE / math.tan(math.radians(angle)))
    assert phi == pytest.approx(0.331, abs=1e-3)
    predicted = trunc.mean - closed_form(trunc.mean, phi)
    assert trunc.mean - trunc.whole == pytest.approx(predicted, abs=1.0)
    assert trunc.mean - trunc.whole > 4.0  # clearly lower: the sharp pile's gap is under 1°
    assert trunc.mean - trunc.whole > sharp.mean - sharp.whole + 3.0
