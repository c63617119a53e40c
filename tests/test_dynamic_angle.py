"""The rotating-drum estimator: the free-surface angle of one frame (on random beds of known slope)
and the mean of a series with an SE that holds for autocorrelated frames (checked by its coverage)."""

import json
import math

import numpy as np
import pytest
import statsmodels.api as sm
from scipy import stats

from rkbcal import dynamic_angle as da
from rkbcal.dynamic_angle import dynamic_angle, surface_angle, synthetic_bed, synthetic_series
from rkbcal.errors import InputError

REAL = {"drum_radius": 0.1, "fill_fraction": 0.3, "slab_depth": 0.03}  # m; the experiment's drum
SMOKE = {"drum_radius": 0.04, "fill_fraction": 0.35, "slab_depth": 0.02}  # cases/smoke-size drum
ANGLES = (20.0, 25.0, 30.0, 35.0, 40.0)


def read(angle, size, seed, **kw):
    x, _, z, r = synthetic_bed(angle, seed=seed, **size, **kw)
    return surface_angle(x, z, r, drum_radius=size["drum_radius"], rising_side=kw.get("rising_side", -1))


# ---------------------------------------------------------------- one frame


def test_bed_geometry_follows_the_request():
    x, y, z, r = synthetic_bed(30.0, seed=0, **REAL)
    R, rs = REAL["drum_radius"], da.SPHERE_RADIUS
    assert (r == rs).all() and (np.abs(y) < REAL["slab_depth"] / 2).all()
    assert (np.hypot(x, z) <= R - rs + 1e-12).all()  # inside the drum
    pts = np.column_stack([x, y, z])
    from scipy.spatial import cKDTree

    d, _ = cKDTree(pts).query(pts, k=2)
    assert d[:, 1].min() >= 1.6 * rs - 1e-12  # no two centres closer than 1.6 r
    # the solid fraction of the slab's spheres in the filled area (the sphere centres' region) is the packing's
    area = REAL["fill_fraction"] * math.pi * R**2
    solid = len(x) * 4 / 3 * math.pi * rs**3 / (area * REAL["slab_depth"])
    assert 0.45 < solid < 0.55  # 0.55 in the centres' region, which is smaller than the filled area
    # the surface falls toward +x: the bed is higher at -x
    top = z + r
    assert top[x < -0.03].max() > top[x > 0.03].max() + 0.03


@pytest.mark.parametrize("angle", ANGLES)
def test_real_size_drum_reads_the_bed_slope(angle):
    # Per frame at R = 0.1 m the angle's error has sd ~0.25 deg (60 beds: worst 0.63 deg) and no
    # bias: it is the roughness of a random packing's top in one-diameter bins, which no bin
    # rule removes (wider bins measured no better). The 0.3 deg bound holds for the mean of
    # frames (next test); one frame gets 0.7 deg. Worst over these 20 beds: 0.552 deg.
    for seed in range(4):
        fit = read(angle, REAL, seed)
        assert fit.status == "ok" and fit.quality == "good", fit
        assert fit.angle == pytest.approx(angle, abs=0.7)
        assert fit.n_bins >= 14 and fit.r2 > 0.98 and fit.n_detached == 0
        # the fit range is the central 60 % of the chord where the line meets the wall
        lo, hi = fit.chord
        assert (fit.x_hi - fit.x_lo) == pytest.approx(0.6 * (hi - lo), abs=2 * fit.bin_width)
        assert -0.1 < lo < hi < 0.1


@pytest.mark.parametrize("angle", (25.0, 40.0))
def test_mean_of_frames_is_unbiased(angle):
    # 10 frames: the mean's error has sd ~0.08 deg; measured over 12 seeds x 5 angles the bias is < 0.09 deg
    errs = [read(angle, REAL, seed).angle - angle for seed in range(10)]
    assert abs(np.mean(errs)) < 0.3
    assert np.std(errs) > 0.05  # the frames do differ: the bound is not met by a degenerate bed


def test_smoke_drum_is_looser():
    # R = 0.04 m: the fit range holds only 6-8 bins, per-frame sd ~1.3 deg (200 beds: worst 3.6 deg;
    # these 30: 3.17 deg); the frames' quality says so. The mean of 10 frames is within 1.5 deg.
    for angle in (20.0, 30.0, 40.0):
        fits = [read(angle, SMOKE, seed) for seed in range(10)]
        assert all(f.status == "ok" and f.quality.startswith("poor: only") for f in fits)
        errs = np.array([f.angle - angle for f in fits])
        assert np.abs(errs).max() < 4.0
        assert abs(errs.mean()) < 1.5


def test_mirrored_bed_gives_the_same_angle():
    x, _, z, r = synthetic_bed(32.0, seed=5, **REAL)
    xm, _, zm, rm = synthetic_bed(32.0, seed=5, rising_side=1, **REAL)
    assert np.array_equal(xm, -x) and np.array_equal(zm, z)
    a = surface_angle(x, z, r, drum_radius=0.1)
    b = surface_angle(xm, zm, rm, drum_radius=0.1, rising_side=1)
    assert b.angle == pytest.approx(a.angle, abs=1e-9) and b.slope == pytest.approx(-a.slope, abs=1e-12)
    assert (b.x_lo, b.x_hi) == pytest.approx((-a.x_hi, -a.x_lo), abs=1e-12)
    # read with the wrong rising side, the same bed is a negative angle, and poor
    wrong = surface_angle(xm, zm, rm, drum_radius=0.1)
    assert wrong.status == "ok" and wrong.angle == pytest.approx(-a.angle, abs=1e-9)
    assert "slopes the wrong way" in wrong.quality


def test_centre_offset_is_honoured():
    x, _, z, r = synthetic_bed(28.0, seed=2, **REAL)
    a = surface_angle(x, z, r, drum_radius=0.1)
    b = surface_angle(x + 0.3, z - 0.2, r, drum_radius=0.1, centre=(0.3, -0.2))
    assert b.angle == pytest.approx(a.angle, abs=1e-6)
    assert b.x_lo == pytest.approx(a.x_lo + 0.3, abs=1e-9)
    # z = a + b x in dump coordinates
    assert b.intercept == pytest.approx(a.intercept - 0.2 - b.slope * 0.3, abs=1e-9)
    # the same bed read about the wrong centre meets a different chord
    c = surface_angle(x + 0.3, z - 0.2, r, drum_radius=0.1)
    assert c.chord != pytest.approx(b.chord, abs=1e-3)


def test_airborne_spheres_do_not_pull_the_surface_up():
    angle, seed = 30.0, 3
    clean = read(angle, REAL, seed)
    x, _, z, r = synthetic_bed(angle, seed=seed, airborne=8, **REAL)
    fit = surface_angle(x, z, r, drum_radius=0.1)
    assert fit.n_detached == 8 and fit.n_spheres == clean.n_spheres + 8
    assert fit.angle == pytest.approx(clean.angle, abs=1e-9)  # the bed part is the same packing
    assert fit.angle == pytest.approx(angle, abs=0.7) and fit.quality == "good"
    # without the bed rule the same bins read differently: the test has teeth
    xb, xs, zs = da._profile(x, z + r, fit.bin_width)
    sel = (xb >= fit.x_lo) & (xb <= fit.x_hi)
    naive = math.degrees(math.atan(-da._ols(xs[sel], zs[sel])[1]))
    assert abs(naive - fit.angle) > 0.3


def test_an_airborne_bean_is_its_own_cluster():
    x, _, z, r = synthetic_bed(30.0, seed=4, **REAL)
    clean = surface_angle(x, z, r, drum_radius=0.1)
    # a bean of 7 overlapping spheres (centres 10.3 mm x 2.3 mm) standing on end, 1.2 diameters above the surface
    xs0 = 0.0
    surf = clean.intercept + clean.slope * xs0
    bz = surf + 1.2 * 2 * da.SPHERE_RADIUS + da.SPHERE_RADIUS + np.linspace(0.0, 10.3e-3, 7)
    bx = xs0 + np.array([0, 1.15, -1.15, 0, 1.15, -1.15, 0]) * 1e-3
    fit = surface_angle(np.r_[x, bx], np.r_[z, bz], np.r_[r, np.full(7, da.SPHERE_RADIUS)], drum_radius=0.1)
    assert fit.n_detached == 7 and fit.angle == pytest.approx(clean.angle, abs=1e-9)
    # a sphere resting on the surface is bed: it is as rough as the surface itself
    top = np.argmax(np.where(np.abs(x) < 0.003, z, -1.0))
    on = surface_angle(np.r_[x, x[top]], np.r_[z, z[top] + 1.9 * da.SPHERE_RADIUS], np.r_[r, r[top]], drum_radius=0.1)
    assert on.n_detached == 0


def test_too_few_bins_is_a_status_not_an_error():
    x, _, z, r = synthetic_bed(30.0, seed=0, **REAL)
    fit = surface_angle(x, z, r, drum_radius=0.1, bin_width=0.04)
    assert fit.status == "too_few_bins" and math.isnan(fit.angle) and fit.n_bins < 4
    assert "allowed: >= 4" in fit.quality
    d = fit.to_dict()
    assert d["angle_deg"] is None and json.loads(json.dumps(d)) == d


def test_fit_to_dict_is_json():
    fit = read(30.0, REAL, 0)
    d = fit.to_dict()
    assert json.loads(json.dumps(d)) == d
    assert d["estimator_version"] == da.ESTIMATOR_VERSION == "2026-12-22.surface"
    assert d["angle_deg"] == pytest.approx(fit.angle) and d["status"] == "ok"


def test_same_seed_same_bed():
    a = synthetic_bed(33.0, seed=11, airborne=3, **SMOKE)
    b = synthetic_bed(33.0, seed=11, airborne=3, **SMOKE)
    c = synthetic_bed(33.0, seed=12, airborne=3, **SMOKE)
    assert all(np.array_equal(p, q) for p, q in zip(a, b))
    assert len(a[0]) != len(c[0]) or not np.array_equal(a[0], c[0])
    assert np.array_equal(synthetic_series(30, n=50, dt=0.1, phi=0.7, sd=1, seed=1)[1],
                          synthetic_series(30, n=50, dt=0.1, phi=0.7, sd=1, seed=1)[1])  # fmt: skip


def test_the_fill_is_the_requested_share_of_the_drum():
    # the area below the line: fill * pi R^2 (checked by sampling the disc)
    R, fill = 0.1, 0.3
    d = da._segment_offset(R, fill)
    rng = np.random.default_rng(0)
    p = rng.uniform(-R, R, (200_000, 2))
    p = p[np.hypot(*p.T) <= R]
    th = math.radians(30)
    share = np.mean(p[:, 0] * math.sin(th) + p[:, 1] * math.cos(th) <= d)
    assert share == pytest.approx(fill, abs=0.005)


# ---------------------------------------------------------------- bad input

GOOD = synthetic_bed(30.0, seed=0, **SMOKE)


def _frame(**over):
    x, _, z, r = GOOD
    kw = {"x": x, "z": z, "radius": r, "drum_radius": 0.04}
    kw.update(over)
    return kw


@pytest.mark.parametrize(
    ("over", "field", "value"),
    [
        ({"z": GOOD[2][:-1]}, "x, z, radius", "differ"),
        ({"x": np.r_[np.nan, GOOD[0][1:]]}, "x[0]", "nan"),
        ({"radius": np.r_[GOOD[3][:3], -1e-3, GOOD[3][4:]]}, "radius[3]", "-0.001"),
        ({"drum_radius": 0.0}, "drum_radius", "0.0"),
        ({"drum_radius": -0.1}, "drum_radius", "-0.1"),
        ({"fit_fraction": 0.0}, "fit_fraction", "0.0"),
        ({"fit_fraction": 1.5}, "fit_fraction", "1.5"),
        ({"x": GOOD[0][:20], "z": GOOD[2][:20], "radius": GOOD[3][:20]}, "x", "20 spheres"),
        ({"rising_side": 0}, "rising_side", "0"),
        ({"bin_width": -1.0}, "bin_width", "-1.0"),
        ({"centre": (0.0,)}, "centre", "(0.0,)"),
    ],
)
def test_bad_frame_raises_one_line(over, field, value):
    kw = _frame(**over)
    with pytest.raises(InputError) as err:
        surface_angle(kw.pop("x"), kw.pop("z"), kw.pop("radius"), **kw)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"{field}: ") and value in msg and "allowed" in msg
    assert err.value.field == field


@pytest.mark.parametrize(
    ("t", "a", "kw", "field"),
    [
        (np.arange(20.0), np.ones(19), {}, "t, angles"),
        (np.r_[0.0, 2.0, 1.0, np.arange(3.0, 20.0)], np.ones(20), {}, "t[2]"),
        (np.arange(20.0), np.r_[np.inf, np.ones(19)], {}, "angles[0]"),
        (np.r_[np.nan, np.arange(1.0, 20.0)], np.ones(20), {}, "t[0]"),
        (np.arange(20.0), np.ones(20), {"alpha": 1.5}, "alpha"),
        (np.arange(20.0), np.ones(20), {"maxlags": -1}, "maxlags"),
    ],
)
def test_bad_series_raises_one_line(t, a, kw, field):
    with pytest.raises(InputError) as err:
        dynamic_angle(t, a, **kw)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"{field}: ") and "allowed" in msg


@pytest.mark.parametrize(
    ("kw", "field"),
    [({"fill_fraction": 1.0}, "fill_fraction"), ({"packing": 0.7}, "packing"), ({"slab_depth": 0.0}, "slab_depth")],
)
def test_bad_synthetic_raises(kw, field):
    args = {**REAL, **kw}
    with pytest.raises(InputError, match=f"^{field}: "):
        synthetic_bed(30.0, seed=0, **args)


# ---------------------------------------------------------------- the series


def coverage(phi, n, reps, seed0, sd=1.0):
    mu = 31.0
    hit = naive = 0
    for k in range(reps):
        t, a = synthetic_series(mu, n=n, dt=0.05, phi=phi, sd=sd, seed=seed0 + k)
        d = dynamic_angle(t, a)
        hit += d.ci[0] <= mu <= d.ci[1]
        half = stats.t.ppf(0.975, n - 1) * d.sd / math.sqrt(n)
        naive += abs(d.value - mu) <= half
    return hit / reps, naive / reps


@pytest.mark.parametrize(("phi", "n"), [(0.8, 60), (0.5, 120), (0.0, 40)])
def test_ci_covers_the_true_mean(phi, n):
    # measured with these seeds: 0.933 (phi 0.8, n 60), 0.915 (0.5, 120), 0.949 (0, 40); naive 0.46 at phi 0.8
    cov, naive = coverage(phi, n, 1000, seed0=1000 * n)
    assert 0.90 <= cov <= 0.98
    if phi >= 0.8:
        assert naive < 0.85  # sd / sqrt(n) ignores the correlation


def test_newey_west_covers_worse_at_these_lengths():
    # the module's choice: the NW HAC of the mean (statsmodels, lag ceil(4 (n/100)^(2/9))) at phi 0.8, n 60
    n, hit = 60, 0
    lag = math.ceil(4 * (n / 100) ** (2 / 9))
    for k in range(400):
        _, a = synthetic_series(0.0, n=n, dt=1.0, phi=0.8, sd=1.0, seed=k)
        se = float(sm.OLS(a, np.ones(n)).fit(cov_type="HAC", cov_kwds={"maxlags": lag}).bse[0])
        hit += abs(a.mean()) <= 1.96 * se
    assert hit / 400 < 0.85  # ~0.73


def test_series_result_fields():
    t, a = synthetic_series(30.0, n=120, dt=0.05, phi=0.6, sd=0.8, seed=7)
    a = a.copy()
    a[[5, 50]] = np.nan  # two failed frames
    d = dynamic_angle(t, a)
    good = a[~np.isnan(a)]
    assert d.status == "ok" and d.n_frames == 118 and d.n_dropped == 2
    assert d.value == pytest.approx(good.mean()) and d.sd == pytest.approx(good.std(ddof=1))
    assert d.ci[0] < d.value < d.ci[1]
    assert d.n_eff == pytest.approx(d.sd**2 / d.se**2)
    assert d.n_eff < 0.6 * d.n_frames  # correlated: fewer effective frames (true 118 * 0.4 / 1.6 ~ 30)
    assert 0.4 < d.lag1 < 0.75
    assert "batch means" in d.method and "2 frames without a fit dropped" in d.quality
    q = stats.t.ppf(0.975, d.n_batches - 1)
    assert d.ci[1] - d.value == pytest.approx(q * d.se)
    dd = d.to_dict()
    assert json.loads(json.dumps(dd)) == dd and dd["n_dropped"] == 2


def test_maxlags_sets_the_batches():
    t, a = synthetic_series(30.0, n=120, dt=0.05, phi=0.0, sd=1.0, seed=3)
    assert dynamic_angle(t, a, maxlags=10).n_batches == 4  # batches of 30 frames
    assert dynamic_angle(t, a, maxlags=0).n_batches == 30  # independent frames: the most batches allowed
    assert dynamic_angle(t, a, maxlags=100).n_batches == 3  # never fewer than 3


def test_too_few_frames():
    t = np.arange(15.0)
    a = np.full(15, np.nan)
    a[:9] = 30.0 + np.arange(9) * 0.1
    d = dynamic_angle(t, a)
    assert d.status == "too_few_frames" and d.n_frames == 9 and d.n_dropped == 6
    assert math.isnan(d.se) and d.value == pytest.approx(30.4)
    assert dynamic_angle(t[:10], np.full(10, 30.0) + np.arange(10) % 2).status == "ok"


def test_drift_is_flagged():
    t, a = synthetic_series(30.0, n=120, dt=0.05, phi=0.5, sd=0.5, seed=9)
    ramp = dynamic_angle(t, a + np.linspace(0.0, 3.0, len(a)))
    assert ramp.status == "drifting" and ramp.drift == pytest.approx(3.0, abs=0.6)
    assert "not in steady state" in ramp.quality
    assert dynamic_angle(t, a).status == "ok"
    # stationary series are rarely flagged
    flagged = sum(
        dynamic_angle(*synthetic_series(30.0, n=120, dt=0.05, phi=0.5, sd=0.5, seed=s)).status == "drifting"
        for s in range(200)
    )
    assert flagged <= 4
    # a small ramp (0.5 deg, below the 1 deg floor) is not a drift
    assert dynamic_angle(t, a + np.linspace(0.0, 0.5, len(a))).status == "ok"
