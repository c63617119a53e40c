"""Rotating drum: the dynamic angle of repose of the free surface, with an honest standard error.

A run dumps, every sample interval once the drum is in steady rotation, the spheres of the
mid-section slab: centres ``x, y, z`` (m) and radii (m). The drum is a cylinder of radius ``R``
about the y axis, turning about +y (right-hand rule): the bed is carried up on the -x side and
the free surface falls toward +x.

Method, one frame (:func:`surface_angle`)
-----------------------------------------
* The bed. Spheres are linked when their (x, z) projections touch or overlap (centre distance
  at most ``LINK`` times the sum of the radii); the bed is the largest connected cluster (and any
  other cluster at least ``BED_SHARE`` of its size). A saltating sphere, or a whole airborne
  bean (a clump of 7 spheres is its own small cluster), lifted clear of the surface (its
  projection touching no bed sphere's) is not part of it and cannot pull a bin up. The
  projection is used because the dump has no y neighbours outside the slab: in 3-D a surface
  sphere near the slab's faces may touch the bed only through spheres that were not dumped. A
  sphere grazing the surface stays in the bed: it is within its diameter of the surface, as
  rough as the surface itself.
* The profile. The bed is cut into bins along x (default width one sphere diameter, twice the
  median radius, anchored at the drum centre so that a mirrored bed gives mirrored bins); each
  bin's surface point is the top ``(x, z + r)`` of its highest bed sphere.
* The chord. The line is first fitted to the central ``fit_fraction`` of the bed's x-extent,
  then that range is re-centred on the chord where the fitted line meets the drum wall, and the
  line refitted, until the bins used no longer change. Only the bins whose centres lie in the
  central ``fit_fraction`` of the chord enter the OLS fit ``z = a + b x``: near the wall the
  surface curves (and the bed below the chord can reach past it).
* The angle is ``atan(-b)`` for ``rising_side = -1`` (the bed rises toward -x) and ``atan(b)``
  for +1, in degrees. A surface sloping the wrong way reads negative; it is reported, not hidden.

On synthetic beds (random sequential packings below a plane, :func:`synthetic_bed`) the
per-frame angle has no measurable bias (< 0.09 deg over 60 beds) and an error sd of ~0.25 deg
at R = 0.1 m (worst 0.63 deg in 60 beds; about 18 bins in the fit), ~1.3 deg at the smoke drum
R = 0.04 m (worst 3.6 deg in 200 beds; 6-8 bins). That is the roughness of a random packing's
top in one-diameter bins (the highest of ~1 sphere per mm of column height); wider bins measured
no better. The response is the mean over frames, which averages it out.

Method, the series (:func:`dynamic_angle`)
------------------------------------------
The response is the mean of the per-frame angles; frames whose fit failed (nan) are dropped
and counted. The frames are autocorrelated (a frame interval is short against the time the
surface takes to relax), so the SE of the mean is from **batch means**: the series is cut into
``b`` consecutive batches of near-equal size ``m``, ``SE = sd(batch means) / sqrt(b)``, and the
CI uses the t quantile on ``b - 1`` df. The batch size is ``m = ceil(3 tau)`` frames, ``tau = (1 +
p) / (1 - p)`` the integrated correlation time of an AR(1) with the lag-1 autocorrelation ``p``
(Kendall's bias correction ``p + (1 + 3p)/n`` applied, capped at 0.98), with ``3 <= b <= 30``.

Why batch means and not a Newey-West HAC of the mean (statsmodels): at the lengths we have
(30-200 frames) and lag-1 correlations up to ~0.9 the HAC's variance is biased low and its normal
quantile ignores how few effective samples there are. Measured 95 % CI coverage over 1000 AR(1)
replicates each (this function / NW with the lag rule ``ceil(4 (n/100)^(2/9))`` / NW with lag
``sqrt(n)``; the NW columns from the design study with normal quantiles):

=========  ========  =======  ============  ===========
phi        n         batch    NW (n^2/9)    NW sqrt(n)
=========  ========  =======  ============  ===========
0.0        40        0.945    0.908         0.892
0.5        120       0.936    0.893         0.893
0.5        30        0.930    0.854         0.850
0.8        60        0.916    0.727         0.786
0.8        30        0.905    0.644         0.649
0.9        60        0.901    0.576         0.635
0.9        200       0.932    0.663         0.792
=========  ========  =======  ============  ===========

The price is a wide CI when the series is short against its correlation time (few batches, a
large t quantile): that is the honest answer. Batch means are exact for independent normal
frames (the t on ``b - 1`` df).

Steady state. The OLS trend of angle on time, times the series' duration, is compared with its
SE (from the batch means of the detrended residuals, on ``b - 2`` df): a drift over the series
larger than ``DRIFT_SE`` SE and ``DRIFT_DEG`` deg is status ``drifting`` (the drum was not yet in
steady state); the mean is still reported.

Assumptions: the frames are (close to) uniformly spaced in time (the batches are by count), the
series is stationary, and within one frame the bed is a single connected cluster.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rkbcal.errors import InputError

ESTIMATOR_VERSION = "2026-12-22.surface"

SPHERE_RADIUS = 2.825e-3  # m, a bean's component sphere
MIN_SPHERES = 30  # fewer spheres in a frame: not a bed
MIN_FIT_BINS = 4  # fewer bins in the fit range: no line (status too_few_bins)
GOOD_BINS = 10  # fewer: quality poor (the smoke drum has ~8)
GOOD_RMS = 0.5  # bin widths: a rougher surface about the line is poor
LINK = 1.0  # projected centre distance / (r_i + r_j) that links two spheres
BED_SHARE = 0.2  # a cluster at least this share of the largest is bed too
MAX_ITER = 8  # chord refinements
MAX_RSA_ROUNDS = 30  # synthetic_bed: rounds of candidates for the random sequential packing

MIN_FRAMES = 10  # fewer valid frames: status too_few_frames
BATCH_C = 3.0  # batch size in integrated correlation times
MIN_BATCHES, MAX_BATCHES = 3, 30
MAX_LAG1 = 0.98
DRIFT_SE, DRIFT_DEG = 2.0, 1.0


def _num(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


def _bad(field: str, value: object, allowed: str, what: str = "is out of range") -> InputError:
    return InputError(f"value {value} {what}; allowed: {allowed}", field=field)


@dataclass(frozen=True)
class SurfaceFit:
    """The free surface of one frame (see the module docstring for the method)."""

    angle: float  # deg, the dynamic angle (nan if not ok)
    slope: float  # dz/dx of the fitted line
    intercept: float  # m, z of the line at x = 0 (dump coordinates)
    r2: float
    n_bins: int  # bins in the fit
    x_lo: float  # m, the fitted x-range (dump coordinates)
    x_hi: float
    status: str  # "ok" | "too_few_bins"
    quality: str  # "good" or "poor: <why>"
    chord: tuple[float, float] = (math.nan, math.nan)  # m, where the line meets the drum wall
    rms: float = math.nan  # m, rms residual of the surface points about the line
    n_spheres: int = 0
    n_detached: int = 0  # spheres not in the bed (airborne)
    bin_width: float = math.nan  # m

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_dict(self) -> dict:
        return {
            "estimator_version": ESTIMATOR_VERSION,
            "status": self.status,
            "angle_deg": _num(self.angle),
            "slope": _num(self.slope),
            "intercept_m": _num(self.intercept),
            "r2": _num(self.r2),
            "n_bins": int(self.n_bins),
            "x_range_m": [_num(self.x_lo), _num(self.x_hi)],
            "chord_m": [_num(self.chord[0]), _num(self.chord[1])],
            "rms_m": _num(self.rms),
            "n_spheres": int(self.n_spheres),
            "n_detached": int(self.n_detached),
            "bin_width_m": _num(self.bin_width),
            "quality": self.quality,
        }


@dataclass(frozen=True)
class DynamicAngle:
    """The dynamic angle of repose of a run: the mean of its frames' angles (module docstring)."""

    value: float  # deg, mean of the valid frames
    se: float  # deg, batch-means SE of the mean
    ci: tuple[float, float]  # deg, at 1 - alpha
    sd: float  # deg, frame-to-frame
    n_frames: int  # valid frames used
    n_eff: float  # effective sample size, sd^2 / se^2
    lag1: float  # lag-1 autocorrelation of the frames (not bias-corrected)
    method: str
    status: str  # "ok" | "too_few_frames" | "drifting"
    quality: str  # "good" or "poor: <why>"
    n_dropped: int = 0  # nan frames (failed fits)
    n_batches: int = 0
    drift: float = math.nan  # deg, OLS trend times the series' duration
    drift_se: float = math.nan
    alpha: float = 0.05

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_dict(self) -> dict:
        return {
            "estimator_version": ESTIMATOR_VERSION,
            "status": self.status,
            "value_deg": _num(self.value),
            "se_deg": _num(self.se),
            "ci_deg": [_num(self.ci[0]), _num(self.ci[1])],
            "alpha": float(self.alpha),
            "sd_deg": _num(self.sd),
            "n_frames": int(self.n_frames),
            "n_dropped": int(self.n_dropped),
            "n_eff": _num(self.n_eff),
            "n_batches": int(self.n_batches),
            "lag1": _num(self.lag1),
            "drift_deg": _num(self.drift),
            "drift_se_deg": _num(self.drift_se),
            "method": self.method,
            "quality": self.quality,
        }


# ---------------------------------------------------------------- one frame


def _array(name: str, a) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 1:
        raise _bad(name, f"of shape {arr.shape}", "a one-dimensional array", "is not 1-D")
    bad = ~np.isfinite(arr)
    if bad.any():
        i = int(np.argmax(bad))
        raise _bad(f"{name}[{i}]", arr[i], "finite numbers", "is not finite")
    return arr


def _positive(name: str, v, unit: str = "m") -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise _bad(name, repr(v), f"a number > 0 {unit}", "is not a number") from None
    if not (math.isfinite(f) and f > 0):
        raise _bad(name, v, f"{name} > 0 {unit}")
    return f


def _check_frame(x, z, radius, drum_radius, centre, bin_width, fit_fraction, rising_side):
    x, z, r = _array("x", x), _array("z", z), _array("radius", radius)
    if not len(x) == len(z) == len(r):
        raise _bad("x, z, radius", f"of lengths {len(x)}, {len(z)}, {len(r)}", "arrays of equal length", "differ")
    if len(x) < MIN_SPHERES:
        raise _bad("x", f"of {len(x)} spheres", f"at least {MIN_SPHERES} spheres in a frame", "is too few")
    if (r <= 0).any():
        i = int(np.argmax(r <= 0))
        raise _bad(f"radius[{i}]", r[i], "radii > 0 m")
    R = _positive("drum_radius", drum_radius)
    try:
        cx, cz = (float(centre[0]), float(centre[1]))
        ok = len(centre) == 2 and math.isfinite(cx) and math.isfinite(cz)
    except (TypeError, ValueError, IndexError):
        ok = False
    if not ok:
        raise _bad("centre", centre, "two finite numbers (x, z) in m")
    w = None if bin_width is None else _positive("bin_width", bin_width)
    if not (isinstance(fit_fraction, (int, float)) and 0.0 < fit_fraction <= 1.0):
        raise _bad("fit_fraction", fit_fraction, "0 < fit_fraction <= 1")
    if rising_side not in (-1, 1) or isinstance(rising_side, bool):
        raise _bad("rising_side", rising_side, "-1 (bed rises toward -x) or +1")
    return x, z, r, R, cx, cz, w


def bed_mask(x, z, radius) -> np.ndarray:
    """Which spheres are the bed: the largest cluster of spheres whose (x, z) projections touch.

    Also any other cluster at least ``BED_SHARE`` of its size (a slab cut can part a bed)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    x, z, r = (np.asarray(a, dtype=float) for a in (x, z, radius))
    n = len(x)
    pts = np.column_stack([x, z])
    pairs = cKDTree(pts).query_pairs(LINK * 2.0 * float(r.max()), output_type="ndarray")
    if len(pairs):
        d = np.hypot(*(pts[pairs[:, 0]] - pts[pairs[:, 1]]).T)
        pairs = pairs[d <= LINK * (r[pairs[:, 0]] + r[pairs[:, 1]])]
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    size = np.bincount(label)
    return np.asarray(size[label] >= BED_SHARE * size.max(), dtype=bool)


def _profile(xc: np.ndarray, top: np.ndarray, w: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per bin of width ``w`` (anchored at x = 0): the bin centre and the (x, top) of its highest sphere."""
    k = np.floor(xc / w).astype(np.int64)
    order = np.lexsort((top, k))  # by bin, then height: the last of each bin is its highest
    ks = k[order]
    last = np.flatnonzero(np.r_[ks[1:] != ks[:-1], True])
    pick = order[last]
    return (ks[last] + 0.5) * w, xc[pick], top[pick]


def _ols(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float, float]:
    xm, ym = x.mean(), y.mean()
    dx, dy = x - xm, y - ym
    sxx = float(dx @ dx)
    b = float(dx @ dy) / sxx
    a = float(ym - b * xm)
    res = dy - b * dx
    sst = float(dy @ dy)
    r2 = 1.0 - float(res @ res) / sst if sst > 0 else math.nan
    return a, b, r2, math.sqrt(float(res @ res) / len(x))


def _chord(a: float, b: float, R: float) -> tuple[float, float] | None:
    """x where the line z = a + b x meets the circle x^2 + z^2 = R^2 (None if it misses)."""
    qa, qb, qc = 1.0 + b * b, 2.0 * a * b, a * a - R * R
    disc = qb * qb - 4.0 * qa * qc
    if disc <= 0:
        return None
    s = math.sqrt(disc)
    return (-qb - s) / (2.0 * qa), (-qb + s) / (2.0 * qa)


def surface_angle(
    x,
    z,
    radius,
    *,
    drum_radius: float,
    centre: tuple[float, float] = (0.0, 0.0),
    bin_width: float | None = None,
    fit_fraction: float = 0.6,
    rising_side: int = -1,
) -> SurfaceFit:
    """The dynamic angle (deg) of one frame's free surface, from its spheres' centres and radii (m).

    Raises :class:`InputError` on bad input; a valid frame where no line can be fitted (fewer
    than ``MIN_FIT_BINS`` bins in the fit range) is status ``too_few_bins``, angle nan."""
    x, z, r, R, cx, cz, w = _check_frame(x, z, radius, drum_radius, centre, bin_width, fit_fraction, rising_side)
    w = w if w is not None else 2.0 * float(np.median(r))
    xc, zc = x - cx, z - cz
    bed = bed_mask(xc, zc, r)
    n_det = int(len(x) - bed.sum())
    xb, xs, zs = _profile(xc[bed], zc[bed] + r[bed], w)
    nan = math.nan

    def fail(why: str, n_bins: int, lo=nan, hi=nan, chord=(nan, nan)) -> SurfaceFit:
        return SurfaceFit(
            nan, nan, nan, nan, n_bins, lo, hi, "too_few_bins", f"poor: {why}", chord, nan, len(x), n_det, w
        )  # fmt: skip

    # first guess of the chord: the bed's extent; then where the fitted line meets the wall
    ends = (float((xc[bed] - r[bed]).min()), float((xc[bed] + r[bed]).max()))
    chord_found = False
    used = None
    for _ in range(MAX_ITER):
        mid, half = 0.5 * (ends[0] + ends[1]), 0.5 * fit_fraction * (ends[1] - ends[0])
        sel = (xb >= mid - half) & (xb <= mid + half)
        if sel.sum() < MIN_FIT_BINS:
            chord = (ends[0] + cx, ends[1] + cx) if chord_found else (nan, nan)
            return fail(
                f"only {int(sel.sum())} bins of {w:g} m in the fit range; allowed: >= {MIN_FIT_BINS}",
                int(sel.sum()), mid - half + cx, mid + half + cx, chord,
            )  # fmt: skip
        if used is not None and np.array_equal(sel, used):
            break
        used = sel
        a, b, r2, rms = _ols(xs[sel], zs[sel])
        hit = _chord(a, b, R)
        if hit is None:
            break
        ends, chord_found = hit, True
    assert used is not None
    a, b, r2, rms = _ols(xs[used], zs[used])
    n_bins = int(used.sum())
    angle = math.degrees(math.atan(rising_side * b))
    why = []
    if not chord_found:
        why.append(f"the fitted line does not meet the drum wall of radius {R:g} m")
    if n_bins < GOOD_BINS:
        why.append(f"only {n_bins} bins in the fit (< {GOOD_BINS})")
    if rms > GOOD_RMS * w:
        why.append(f"rms {rms:.3g} m about the line > {GOOD_RMS} bin widths")
    if not angle > 0:
        why.append(f"the surface slopes the wrong way for rising_side {rising_side} (angle {angle:.2f} deg)")
    quality = "poor: " + "; ".join(why) if why else "good"
    lo, hi = float(xb[used].min() - 0.5 * w), float(xb[used].max() + 0.5 * w)
    chord = (ends[0] + cx, ends[1] + cx) if chord_found else (nan, nan)
    return SurfaceFit(
        angle, b, a + cz - b * cx, r2, n_bins, lo + cx, hi + cx, "ok", quality, chord, rms, len(x), n_det, w
    )  # fmt: skip


# ---------------------------------------------------------------- the series


def _lag1(y: np.ndarray) -> float:
    d = y - y.mean()
    den = float(d @ d)
    return float(d[1:] @ d[:-1]) / den if den > 0 else 0.0


def dynamic_angle(t, angles, *, maxlags: int | None = None, alpha: float = 0.05) -> DynamicAngle:
    """The dynamic angle of repose (deg): the mean of per-frame ``angles`` at times ``t`` (s), batch-means SE.

    ``maxlags`` (frames), if given, replaces the estimated correlation time: the batches are
    ``ceil(3 maxlags)`` frames long. NaN angles (failed fits) are dropped and counted. Raises
    :class:`InputError` on bad input; too few frames or a drifting series is a status."""
    from scipy import stats

    t = np.asarray(t, dtype=float)
    y = np.asarray(angles, dtype=float)
    if t.ndim != 1 or y.ndim != 1:
        raise _bad("t, angles", f"of shapes {t.shape}, {y.shape}", "one-dimensional arrays", "is not 1-D")
    if len(t) != len(y):
        raise _bad("t, angles", f"of lengths {len(t)}, {len(y)}", "arrays of equal length", "differ")
    _array("t", t)
    if np.isinf(y).any():
        i = int(np.argmax(np.isinf(y)))
        raise _bad(f"angles[{i}]", y[i], "finite numbers, or nan for a failed frame", "is not finite")
    if (np.diff(t) <= 0).any():
        i = int(np.argmax(np.diff(t) <= 0)) + 1
        raise _bad(f"t[{i}]", f"{t[i]:g} s (after {t[i - 1]:g} s)", "strictly increasing times", "is not increasing")
    if not (isinstance(alpha, (int, float)) and 0.0 < alpha < 1.0):
        raise _bad("alpha", alpha, "0 < alpha < 1")
    if maxlags is not None and not (isinstance(maxlags, (int, np.integer)) and maxlags >= 0):
        raise _bad("maxlags", maxlags, "None or an integer >= 0 (frames)")
    keep = ~np.isnan(y)
    t, y = t[keep], y[keep]
    n, n_dropped = len(y), int((~keep).sum())
    nan = math.nan
    value = float(y.mean()) if n else nan
    sd = float(y.std(ddof=1)) if n > 1 else nan
    lag1 = _lag1(y) if n > 2 else nan
    if n < MIN_FRAMES:
        return DynamicAngle(
            value, nan, (nan, nan), sd, n, nan, lag1, "batch means", "too_few_frames",
            f"poor: only {n} valid frames (< {MIN_FRAMES})", n_dropped, alpha=alpha,
        )  # fmt: skip
    if maxlags is None:
        p = min(MAX_LAG1, max(0.0, lag1 + (1.0 + 3.0 * lag1) / n))  # Kendall's small-sample bias
        m = math.ceil(BATCH_C * (1.0 + p) / (1.0 - p))
        basis = f"tau from lag-1 {lag1:.2f}"
    else:
        m = max(1, math.ceil(BATCH_C * maxlags))
        basis = f"maxlags {maxlags}"
    b = int(min(MAX_BATCHES, max(MIN_BATCHES, n // m)))
    batches = np.array_split(np.arange(n), b)
    bm = np.array([y[i].mean() for i in batches])
    se = float(bm.std(ddof=1) / math.sqrt(b))
    q = float(stats.t.ppf(1.0 - alpha / 2.0, b - 1))
    ci = (value - q * se, value + q * se)
    n_eff = sd**2 / se**2 if se > 0 else math.inf
    # steady state: the trend over the series against its SE from the detrended batch means
    tc = t - t.mean()
    slope = float(tc @ (y - value)) / float(tc @ tc)
    resid = y - value - slope * tc
    rm = np.array([resid[i].mean() for i in batches])
    lrv = (n / b) * float(rm @ rm) / (b - 2) if b > 2 else nan  # long-run variance per frame, deg^2
    duration = float(t[-1] - t[0])
    drift = slope * duration
    drift_se = math.sqrt(lrv / float(tc @ tc)) * duration
    drifting = abs(drift) > DRIFT_SE * drift_se and abs(drift) > DRIFT_DEG
    why = []
    if drifting:
        why.append(f"drift {drift:+.2f} deg over the series (SE {drift_se:.2f} deg): not in steady state")
    if n_eff < 5:
        why.append(f"effective sample size {n_eff:.1f} (< 5): the series is short against its correlation")
    steps = np.diff(t)
    if steps.max() > 1.5 * np.median(steps):
        why.append("irregular sampling (an interval > 1.5 x the median)")
    if n_dropped:
        why.append(f"{n_dropped} frames without a fit dropped")
    method = f"batch means: {b} batches of ~{n // b} frames ({basis}), t on {b - 1} df"
    return DynamicAngle(
        value, se, ci, sd, n, n_eff, lag1, method, "drifting" if drifting else "ok",
        "poor: " + "; ".join(why) if why else "good", n_dropped, b, drift, drift_se, alpha,
    )  # fmt: skip


# ---------------------------------------------------------------- synthetic data


def _segment_offset(R: float, fill: float) -> float:
    """Distance ``d`` of the surface line from the centre (along its upward normal) below which
    the disc's area is ``fill * pi R^2``."""
    from scipy.optimize import brentq

    def area(d: float) -> float:
        return R * R * math.acos(-d / R) + d * math.sqrt(max(0.0, R * R - d * d)) - fill * math.pi * R * R

    return float(brentq(area, -R, R, xtol=1e-12 * R))


def synthetic_bed(
    angle_deg: float,
    *,
    drum_radius: float,
    fill_fraction: float,
    sphere_radius: float = SPHERE_RADIUS,
    slab_depth: float,
    seed: int,
    packing: float = 0.55,
    rising_side: int = -1,
    airborne: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A random bed of equal spheres below a straight free surface inclined at ``angle_deg``.

    The surface line's offset is set so the disc below it has area ``fill_fraction * pi R^2``;
    the spheres (solid fraction ``packing``) are a random sequential packing with no two centres
    closer than 1.6 radii, wholly inside the drum and below the line, in a slab thicker than
    ``slab_depth`` and then cut to ``|y| < slab_depth / 2`` (a cut through a bed, as the dump is).
    ``airborne`` spheres are added 1.5-4 diameters above the surface. ``rising_side = -1``: the
    bed rises toward -x. Returns ``(x, y, z, r)`` in m."""
    from scipy.spatial import cKDTree

    R = _positive("drum_radius", drum_radius)
    rs = _positive("sphere_radius", sphere_radius)
    depth = _positive("slab_depth", slab_depth)
    if not (-80.0 <= angle_deg <= 80.0):
        raise _bad("angle_deg", angle_deg, "-80 <= angle_deg <= 80")
    if not (0.0 < fill_fraction < 1.0):
        raise _bad("fill_fraction", fill_fraction, "0 < fill_fraction < 1")
    if not (0.0 < packing <= 0.6):
        raise _bad("packing", packing, "0 < packing <= 0.6 (a random sequential packing jams beyond)")
    if R < 5 * rs:
        raise _bad("drum_radius", R, f">= 5 sphere radii ({5 * rs:g} m)")
    if rising_side not in (-1, 1):
        raise _bad("rising_side", rising_side, "-1 or +1")
    if int(airborne) != airborne or airborne < 0:
        raise _bad("airborne", airborne, "an integer >= 0")
    rng = np.random.default_rng(seed)
    th = math.radians(angle_deg)
    nx, nz = math.sin(th), math.cos(th)  # the surface's upward normal (bed rising toward -x)
    d = _segment_offset(R, fill_fraction)
    dmin = 1.6 * rs
    ymax = 0.5 * depth + dmin  # pack a thicker slab, cut it afterwards: no density layer at the faces
    v_sphere = 4.0 / 3.0 * math.pi * rs**3

    def inside(px: np.ndarray, pz: np.ndarray) -> np.ndarray:
        return (np.hypot(px, pz) <= R - rs) & (px * nx + pz * nz <= d - rs)

    # uniform candidates in the region; the count the packing asks for from their acceptance rate
    box = 2.0 * R * 2.0 * R
    m_try = 20000
    px, pz = rng.uniform(-R, R, m_try), rng.uniform(-R, R, m_try)
    share = float(inside(px, pz).mean())
    n_target = max(1, round(packing * box * share * 2.0 * ymax / v_sphere))

    def candidates(m: int) -> np.ndarray:
        px, pz = rng.uniform(-R, R, m), rng.uniform(-R, R, m)
        ok = inside(px, pz)
        return np.column_stack([px[ok], rng.uniform(-ymax, ymax, int(ok.sum())), pz[ok]])

    # random sequential addition in rounds: each round's candidates, in their random order, are
    # accepted unless within dmin of one accepted before (in an earlier round or this one)
    bed = np.empty((0, 3))
    for _ in range(MAX_RSA_ROUNDS):
        need = n_target - len(bed)
        if need <= 0:
            break
        pts = candidates(int(3 * max(need, n_target // 2, 50) / max(share, 1e-3)))
        if len(bed):
            far = cKDTree(bed).query(pts, distance_upper_bound=dmin)[0] > dmin
            pts = pts[far]
        pairs = cKDTree(pts).query_pairs(dmin, output_type="ndarray")
        both = np.vstack([pairs, pairs[:, ::-1]])
        both = both[np.argsort(both[:, 0], kind="stable")]
        start = np.searchsorted(both[:, 0], np.arange(len(pts) + 1))
        nbr = both[:, 1]
        accepted = np.zeros(len(pts), dtype=bool)
        count = 0
        for i in range(len(pts)):
            if count >= need:
                break
            if not accepted[nbr[start[i] : start[i + 1]]].any():
                accepted[i] = True
                count += 1
        bed = np.vstack([bed, pts[accepted]])
    bed = bed[np.abs(bed[:, 1]) < 0.5 * depth]
    if airborne:
        out: list[tuple[float, float, float]] = []
        while len(out) < airborne:
            h = math.sqrt(max(0.0, R * R - d * d))
            s = rng.uniform(-0.8 * h, 0.8 * h)  # along the surface, in its central part
            gap = rng.uniform(1.5, 4.0) * 2.0 * rs  # sphere bottom above the line, along the normal
            ax = d * nx + s * nz + (gap + rs) * nx
            az = d * nz - s * nx + (gap + rs) * nz
            if math.hypot(ax, az) <= R - rs:
                out.append((ax, rng.uniform(-0.5 * depth, 0.5 * depth), az))
        bed = np.vstack([bed, np.array(out)])
    x, y, z = bed[:, 0].copy(), bed[:, 1].copy(), bed[:, 2].copy()
    if rising_side == 1:
        x = -x
    return x, y, z, np.full(len(x), rs)


def synthetic_series(
    mean_deg: float, *, n: int, dt: float, phi: float, sd: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """A stationary AR(1) series of ``n`` angles (deg) every ``dt`` s: mean ``mean_deg``, marginal
    sd ``sd``, lag-1 correlation ``phi`` (started from its stationary distribution)."""
    from scipy.signal import lfilter

    if int(n) != n or n < 1:
        raise _bad("n", n, "an integer >= 1")
    _positive("dt", dt, "s")
    if not (-1.0 < phi < 1.0):
        raise _bad("phi", phi, "-1 < phi < 1")
    if not (math.isfinite(sd) and sd >= 0):
        raise _bad("sd", sd, "sd >= 0 deg")
    rng = np.random.default_rng(seed)
    e = rng.standard_normal(int(n)) * sd
    e[1:] *= math.sqrt(1.0 - phi * phi)
    x = lfilter([1.0], [1.0, -phi], e)
    return np.arange(int(n)) * float(dt), mean_deg + x
