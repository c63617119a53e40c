"""Tests for rkbcal.stats.optimizers (GWO and FPA)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rkbcal.stats.optimizers import OPTIMIZERS, OptimizeResult, batch, fpa, gwo, mantegna_levy, mantegna_sigma

ALGOS = [gwo, fpa]
ALGO_IDS = ["gwo", "fpa"]


# ------------------------------------------------------------------ test problems


def sphere(X):
    return np.sum(X**2, axis=1)


def rastrigin(X):
    return 10.0 * X.shape[1] + np.sum(X**2 - 10.0 * np.cos(2.0 * np.pi * X), axis=1)


def branin(X):
    x1, x2 = X[:, 0], X[:, 1]
    b, c, t = 5.1 / (4.0 * np.pi**2), 5.0 / np.pi, 1.0 / (8.0 * np.pi)
    return (x2 - b * x1**2 + c * x1 - 6.0) ** 2 + 10.0 * (1.0 - t) * np.cos(x1) + 10.0


BRANIN_MIN = 0.397887357729738
BRANIN_ARGMINS = np.array([(-np.pi, 12.275), (np.pi, 2.275), (3.0 * np.pi, 2.475)])


def rpa_eq4(X):
    """Paper Eq. 4, coded units."""
    c, d = X[:, 0], X[:, 1]
    return 21.88 + 1.36 * c + 0.5015 * d - 0.1125 * c * d + 0.1396 * c**2 + 0.5569 * d**2


def rpa_rel_error(X):
    return np.abs(rpa_eq4(X) - 22.1) / 22.1


CODED_BOX = [(-1.414, 1.414)] * 2


class Recorder:
    """Vectorised objective wrapper that keeps a copy of every evaluated point."""

    def __init__(self, fn):
        self.fn = fn
        self.points = []

    def __call__(self, X):
        self.points.append(np.array(X, copy=True))
        return self.fn(X)

    @property
    def all(self):
        return np.concatenate(self.points)


# ------------------------------------------------------------------ accuracy


@pytest.mark.parametrize("algo", ALGOS, ids=ALGO_IDS)
@pytest.mark.parametrize("dim", [2, 5])
def test_sphere(algo, dim):
    res = algo(sphere, [(-5.0, 5.0)] * dim, iterations=500, seed=3)
    assert res.fun < 1e-8
    assert np.max(np.abs(res.x)) < 1e-4
    assert res.x.shape == (dim,)


@pytest.mark.parametrize("algo", ALGOS, ids=ALGO_IDS)
@pytest.mark.parametrize("seed", [0, 7])
def test_rastrigin_2d_global_minimum(algo, seed):
    # 30 seeds x {gwo, fpa} all reached the global minimum with population 30 and
    # 500..1000 iterations during development; two are pinned here.
    res = algo(rastrigin, [(-5.12, 5.12)] * 2, population=30, iterations=1000, seed=seed)
    assert res.fun < 1e-6
    assert np.max(np.abs(res.x)) < 1e-3


@pytest.mark.parametrize("algo", ALGOS, ids=ALGO_IDS)
@pytest.mark.parametrize("seed", [0, 1])
def test_branin(algo, seed):
    res = algo(branin, [(-5.0, 10.0), (0.0, 15.0)], population=30, iterations=1000, seed=seed)
    assert abs(res.fun - BRANIN_MIN) < 1e-4
    dist = np.min(np.linalg.norm(BRANIN_ARGMINS - res.x, axis=1))
    assert dist < 1e-2, (res.x, dist)


@pytest.mark.parametrize("algo", ALGOS, ids=ALGO_IDS)
def test_one_dimensional(algo):
    res = algo(lambda X: (X[:, 0] - 1.25) ** 2, [(-3.0, 3.0)], iterations=200, seed=0)
    assert res.x.shape == (1,)
    assert abs(res.x[0] - 1.25) < 1e-4


# ------------------------------------------------------------------ paper problem


@pytest.mark.parametrize("algo", ALGOS, ids=ALGO_IDS)
def test_paper_eq4_relative_error(algo):
    res = algo(rpa_rel_error, CODED_BOX, population=30, iterations=1000, seed=0)
    assert res.fun < 1e-6
    n_it = res.iterations_to(1e-6)
    assert n_it is not None and 1 <= n_it <= 1000
    assert res.history[n_it - 1] < 1e-6
    if n_it > 1:
        assert res.history[n_it - 2] >= 1e-6
    # the reported optimum really predicts 22.1 deg and lies in the coded box
    assert abs(rpa_eq4(res.x[None, :])[0] - 22.1) < 22.1 * 1e-6
    assert np.all(np.abs(res.x) <= 1.414)
    print(f"{res.algorithm}: iterations_to(1e-6) = {n_it}, RE = {res.fun:.3g}, x = {res.x}")


# ------------------------------------------------------------------ reproducibility


@pytest.mark.parametrize("algo", ALGOS, ids=ALGO_IDS)
def test_same_seed_same_history_different_seed_different(algo):
    b = [(-5.0, 10.0), (0.0, 15.0)]
    r1 = algo(branin, b, iterations=60, seed=11)
    r2 = algo(branin, b, iterations=60, seed=11)
    r3 = algo(branin, b, iterations=60, seed=12)
    assert np.array_equal(r1.history, r2.history)
    assert np.array_equal(r1.x, r2.x)
    assert r1.fun == r2.fun
    assert not np.array_equal(r1.history, r3.history)


@pytest.mark.parametrize("algo", ALGOS, ids=ALGO_IDS)
def test_scalar_objective_matches_vectorised(algo):
    b = [(-5.0, 10.0), (0.0, 15.0)]
    vec = algo(branin, b, iterations=40, seed=5)
    scalar_fn = lambda x: float(branin(np.asarray(x)[None, :])[0])  # noqa: E731
    sca = algo(scalar_fn, b, iterations=40, seed=5, vectorized=False)
    wrapped = algo(batch(scalar_fn), b, iterations=40, seed=5)
    np.testing.assert_allclose(sca.history, vec.history, rtol=0, atol=1e-12)
    np.testing.assert_allclose(wrapped.history, vec.history, rtol=0, atol=1e-12)


# ------------------------------------------------------------------ bounds


@pytest.mark.parametrize("algo", ALGOS, ids=ALGO_IDS)
@pytest.mark.parametrize(
    "center, expected",
    [
        ((0.3, 8.0), (0.3, 5.0)),  # optimum outside in x2 only -> on the edge x2 = 5
        ((7.0, -9.0), (5.0, -5.0)),  # optimum outside in both -> the corner
    ],
)
def test_bounds_never_violated_and_boundary_optimum(algo, center, expected):
    center = np.asarray(center)
    low, high = np.array([-5.0, -5.0]), np.array([5.0, 5.0])
    rec = Recorder(lambda X: np.sum((X - center) ** 2, axis=1))
    kwargs = {"gamma": 1.0} if algo is fpa else {}  # big Levy jumps stress clipping
    res = algo(rec, list(zip(low, high)), population=25, iterations=300, seed=2, **kwargs)
    pts = rec.all
    assert pts.shape == (res.evaluations, 2) == (25 * 301, 2)
    assert np.all(pts >= low) and np.all(pts <= high)
    # GWO's final precision on an off-centre optimum is ~1e-5 after 300
    # iterations (it is much sharper at the origin), hence 1e-4 here; the
    # coordinates pinned to a face must sit exactly on it.
    np.testing.assert_allclose(res.x, expected, atol=1e-4)
    pinned = np.abs(center) > 5.0
    assert np.array_equal(res.x[pinned], np.asarray(expected)[pinned])
    assert np.all(res.x >= low) and np.all(res.x <= high)


def test_fpa_large_gamma_still_in_bounds():
    low, high = np.array([0.0, -1.0, 10.0]), np.array([1.0, 1.0, 10.5])
    rec = Recorder(sphere)
    fpa(rec, list(zip(low, high)), population=40, iterations=100, seed=4, p=0.0, gamma=50.0)
    pts = rec.all
    assert np.all(pts >= low) and np.all(pts <= high)
    # clipping really happened: many points pinned to the faces
    assert np.mean(np.any((pts == low) | (pts == high), axis=1)) > 0.5


# ------------------------------------------------------------------ history / result


@pytest.mark.parametrize("algo", ALGOS, ids=ALGO_IDS)
def test_history_non_increasing_and_consistent(algo):
    rec = Recorder(rastrigin)
    res = algo(rec, [(-5.12, 5.12)] * 3, population=12, iterations=150, seed=9)
    h = res.history
    assert h.shape == (150,)
    assert np.all(np.diff(h) <= 0)
    assert h[-1] == res.fun
    assert res.fun == pytest.approx(rastrigin(res.x[None, :])[0], abs=0)
    pts = rec.all
    vals = rastrigin(pts)
    # history includes the initial population and is the running best
    assert h[0] <= vals[:12].min()
    assert res.fun == vals.min()
    assert res.evaluations == 12 * 151 == len(pts)
    assert res.algorithm == algo.__name__
    assert res.seed == 9


def test_result_is_frozen_and_read_only():
    res = gwo(sphere, [(-1, 1)] * 2, iterations=5, seed=0)
    with pytest.raises(AttributeError):  # dataclasses.FrozenInstanceError
        res.fun = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        res.history[0] = 1.0
    with pytest.raises(ValueError):
        res.x[0] = 1.0


def test_iterations_to():
    r = OptimizeResult("gwo", np.zeros(2), 0.5, np.array([3.0, 2.0, 1.0, 0.5]), 50, 0)
    assert r.iterations_to(10.0) == 1
    assert r.iterations_to(2.5) == 2
    assert r.iterations_to(1.0) == 4  # strictly below
    assert r.iterations_to(0.5) is None
    assert r.iterations == 4


def test_registry():
    assert OPTIMIZERS == {"gwo": gwo, "fpa": fpa}


# ------------------------------------------------------------------ FPA specifics


@pytest.mark.parametrize("p, expected_global", [(0.8, 0.2), (0.2, 0.8), (1.0, 0.0), (0.0, 1.0)])
def test_fpa_switch_probability_convention(p, expected_global):
    """rand > p -> global Levy step: with gamma tiny a global trial barely moves,
    a local trial x + eps (x_j - x_k) moves by O(box); count the non-movers."""
    n = 4000
    rec = Recorder(sphere)
    fpa(rec, [(-5.0, 5.0)] * 2, population=n, iterations=1, seed=1, p=p, gamma=1e-12)
    parents, trials = rec.points
    moved = np.linalg.norm(trials - parents, axis=1)
    frac_global = np.mean(moved < 1e-6)
    assert abs(frac_global - expected_global) < 0.03, frac_global


def test_mantegna_sigma_and_levy():
    # sigma_u for lambda = 1.5 (standard value 0.6965745...)
    assert mantegna_sigma(1.5) == pytest.approx(0.696574502, rel=1e-8)
    assert mantegna_sigma(1.0) == pytest.approx(1.0, rel=1e-12)
    steps = mantegna_levy(np.random.default_rng(0), (200_000,), 1.5)
    # symmetric and heavy-tailed: median of |L| ~ O(1), but far larger extremes
    assert abs(np.median(steps)) < 0.02
    assert np.max(np.abs(steps)) > 1e3


# ------------------------------------------------------------------ validation


@pytest.mark.parametrize("algo", ALGOS, ids=ALGO_IDS)
@pytest.mark.parametrize(
    "bounds, match",
    [
        ([(1.0, 1.0)], "strictly less"),
        ([(0.0, 1.0), (2.0, -2.0)], r"bounds\[1\]"),
        ([], "non-empty"),
        ([(0.0, 1.0, 2.0)], "pairs"),
        ([(0.0, math.inf)], "finite"),
        ([(0.0, float("nan"))], "finite"),
    ],
)
def test_bad_bounds(algo, bounds, match):
    with pytest.raises(ValueError, match=match):
        algo(sphere, bounds, iterations=2)


@pytest.mark.parametrize("algo", ALGOS, ids=ALGO_IDS)
def test_bad_population_iterations_objective(algo):
    b = [(-1.0, 1.0)]
    with pytest.raises(ValueError, match="population must be >= 4"):
        algo(sphere, b, population=3)
    with pytest.raises(ValueError, match="population must be an integer"):
        algo(sphere, b, population=10.5)
    with pytest.raises(ValueError, match="iterations must be >= 1"):
        algo(sphere, b, iterations=0)
    with pytest.raises(ValueError, match="callable"):
        algo(None, b, iterations=1)
    with pytest.raises(ValueError, match="returned 1 values"):
        algo(lambda X: np.array([0.0]), b, iterations=1)
    res = algo(sphere, b, population=4, iterations=1)
    assert res.evaluations == 8


@pytest.mark.parametrize(
    "kwargs, match",
    [({"p": 1.5}, "p "), ({"p": -0.1}, "p "), ({"gamma": 0.0}, "gamma"), ({"lam": 2.0}, "lam"), ({"lam": 0.0}, "lam")],
)
def test_fpa_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        fpa(sphere, [(-1.0, 1.0)], iterations=2, **kwargs)


def test_non_finite_objective_values_never_best():
    def f(X):
        out = sphere(X)
        out[X[:, 0] < 0] = np.nan
        return out

    for algo in ALGOS:
        res = algo(f, [(-2.0, 2.0)] * 2, iterations=100, seed=0)
        assert np.isfinite(res.fun)
        assert res.x[0] >= 0
