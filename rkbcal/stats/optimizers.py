"""Swarm-intelligence optimisers for the response-surface step (paper section 3.3.2).

Two bound-constrained, population-based minimisers, vectorised over the
population with numpy (the only Python loop is over iterations):

* :func:`gwo` -- grey wolf optimizer, Mirjalili, Mirjalili & Lewis (2014),
  *Advances in Engineering Software* 69:46-61.
* :func:`fpa` -- flower pollination algorithm, Yang (2012), "Flower pollination
  algorithm for global optimization", *Unconventional Computation and Natural
  Computation*, LNCS 7445:240-249.

Conventions shared by both
--------------------------
``objective``
    A *vectorised* callable: it receives an ``(n, d)`` float array (one row per
    candidate) and returns ``n`` objective values (shape ``(n,)``; any shape
    with ``n`` elements is accepted and flattened).  A plain scalar function
    ``f(x) -> float`` of one ``(d,)`` vector can be used with
    ``vectorized=False`` (or wrapped once with :func:`batch`).  Non-finite
    values (NaN, +-inf) are treated as ``+inf``, i.e. never selected as best.
``bounds``
    A sequence of ``(low, high)`` pairs, one per dimension, ``low < high``,
    both finite.  Every point handed to the objective lies inside the closed
    box: initial points are drawn uniformly in it and every updated position is
    clipped to it (``np.clip``), so bounds are never violated.
``seed``
    Passed to ``np.random.default_rng(seed)``; one run uses one Generator, so
    the same seed gives bit-identical results.
Iteration accounting
    The initial population (``population`` evaluations) is *not* an iteration.
    Each iteration then moves every individual once and evaluates the whole
    population once, so ``evaluations == population * (iterations + 1)``.
    ``history[k]`` is the best objective value seen over *all* evaluations up
    to and including iteration ``k + 1`` (the initial population included), so
    ``history[0]`` is the best after the first iteration, ``len(history) ==
    iterations`` and ``history`` is non-increasing.
Validation
    ``ValueError`` (with the offending name and value) for bounds that are not
    finite ``(low, high)`` pairs with ``low < high``, ``population < 4`` (GWO
    needs three leaders), ``iterations < 1``, a non-callable objective, an
    objective returning the wrong number of values, and (FPA) ``p`` outside
    [0, 1], ``gamma <= 0`` or ``lam`` outside (0, 2).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

__all__ = ["OptimizeResult", "gwo", "fpa", "batch", "mantegna_levy", "OPTIMIZERS"]

Objective = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True, eq=False)
class OptimizeResult:
    """Outcome of one optimiser run.

    Attributes
    ----------
    algorithm : ``"gwo"`` or ``"fpa"``.
    x : best position found, shape ``(d,)`` (read-only array).
    fun : objective value at ``x`` (float).
    history : best objective after every iteration, shape ``(iterations,)``
        (read-only); ``history[0]`` is after iteration 1 and already includes
        the initial population.  ``history[-1] == fun``.
    evaluations : number of objective evaluations (points), equal to
        ``population * (iterations + 1)``.
    seed : the seed the run was started from.
    """

    algorithm: str
    x: np.ndarray
    fun: float
    history: np.ndarray
    evaluations: int
    seed: int | None

    @property
    def iterations(self) -> int:
        return int(self.history.shape[0])

    def iterations_to(self, threshold: float) -> int | None:
        """First 1-based iteration whose best value is strictly below ``threshold``.

        Returns ``None`` if the run never got below it.  (A value of 1 means the
        best after the first iteration -- which includes the initial
        population -- was already below ``threshold``.)
        """
        hits = np.flatnonzero(self.history < threshold)
        return int(hits[0]) + 1 if hits.size else None


# --------------------------------------------------------------------------- helpers


def batch(func: Callable[[np.ndarray], float]) -> Objective:
    """Wrap a scalar function ``f(x: (d,)) -> float`` into a batch objective.

    The wrapper loops over rows in Python, so it is only as fast as ``func``.
    """

    def _batched(X: np.ndarray) -> np.ndarray:
        return np.fromiter((float(func(row)) for row in X), dtype=float, count=X.shape[0])

    _batched.__wrapped__ = func  # type: ignore[attr-defined]
    return _batched


def _check_bounds(bounds) -> tuple[np.ndarray, np.ndarray]:
    try:
        arr = np.asarray(bounds, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"bounds must be a sequence of (low, high) number pairs: {exc}") from None
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 1:
        raise ValueError(f"bounds must be a non-empty sequence of (low, high) pairs, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"bounds must be finite, got {arr.tolist()}")
    low, high = arr[:, 0].copy(), arr[:, 1].copy()
    bad = np.flatnonzero(~(low < high))
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"bounds[{i}] = ({low[i]}, {high[i]}): low must be strictly less than high")
    return low, high


def _check_int(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


def _check_common(objective, bounds, population, iterations, vectorized):
    if not callable(objective):
        raise ValueError(f"objective must be callable, got {type(objective).__name__}")
    low, high = _check_bounds(bounds)
    population = _check_int("population", population, 4)
    iterations = _check_int("iterations", iterations, 1)
    fn = objective if vectorized else batch(objective)
    return fn, low, high, population, iterations


def _evaluate(fn: Objective, X: np.ndarray) -> np.ndarray:
    """Evaluate a batch; hand the objective a private copy; map non-finite to +inf."""
    n = X.shape[0]
    out = np.asarray(fn(X.copy()), dtype=float)
    if out.size != n:
        raise ValueError(
            f"objective returned {out.size} values (shape {out.shape}) for {n} points; "
            "expected shape (n,) -- pass vectorized=False for a scalar function"
        )
    out = out.reshape(n)
    return np.where(np.isfinite(out), out, np.inf)


def _uniform_init(rng: np.random.Generator, low, high, n: int) -> np.ndarray:
    return low + (high - low) * rng.random((n, low.size))


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.flags.writeable = False
    return a


def mantegna_sigma(lam: float) -> float:
    """Mantegna's sigma_u for Levy exponent ``lam``.

    sigma_u = [Gamma(1+lam) sin(pi lam / 2) / (Gamma((1+lam)/2) lam 2^((lam-1)/2))]^(1/lam)
    (about 0.6966 for lam = 1.5).
    """
    num = math.gamma(1.0 + lam) * math.sin(math.pi * lam / 2.0)
    den = math.gamma((1.0 + lam) / 2.0) * lam * 2.0 ** ((lam - 1.0) / 2.0)
    return (num / den) ** (1.0 / lam)


def mantegna_levy(rng: np.random.Generator, shape, lam: float = 1.5) -> np.ndarray:
    """Levy-stable steps by Mantegna's algorithm: ``u / |v|^(1/lam)``,
    ``u ~ N(0, sigma_u^2)``, ``v ~ N(0, 1)``."""
    u = rng.standard_normal(shape) * mantegna_sigma(lam)
    v = rng.standard_normal(shape)
    return u / np.abs(v) ** (1.0 / lam)


# --------------------------------------------------------------------------- GWO


def gwo(
    objective: Objective,
    bounds: Sequence[tuple[float, float]],
    *,
    population: int = 30,
    iterations: int = 1000,
    seed: int | None = 0,
    vectorized: bool = True,
) -> OptimizeResult:
    """Minimise ``objective`` over the box ``bounds`` with the grey wolf optimizer.

    Follows Mirjalili et al. (2014) and their reference Matlab code:

    * alpha, beta, delta are the three best positions found so far (an archive:
      after each evaluation the three best of {old leaders, current pack} are
      kept, so the alpha score never gets worse);
    * ``a`` decreases linearly from 2 towards 0: at (0-based) iteration ``t``,
      ``a = 2 - 2 t / iterations`` (2 at the first move, ``2/iterations`` at
      the last, as in the reference code);
    * for each leader L in (alpha, beta, delta) and every wolf and dimension,
      with fresh ``r1, r2 ~ U(0, 1)``: ``A = 2 a r1 - a``, ``C = 2 r2``,
      ``D = |C X_L - X|``, ``X_L' = X_L - A D``;
    * new position ``X = (X_alpha' + X_beta' + X_delta') / 3``, clipped to bounds.

    Each iteration = one move of the whole pack + one evaluation of it.  See the
    module docstring for history/evaluation accounting.  ``vectorized=False``
    lets ``objective`` be a scalar function of one ``(d,)`` vector.
    """
    fn, low, high, n, T = _check_common(objective, bounds, population, iterations, vectorized)
    rng = np.random.default_rng(seed)
    d = low.size

    X = _uniform_init(rng, low, high, n)
    f = _evaluate(fn, X)
    order = np.argsort(f, kind="stable")[:3]
    leaders, leader_f = X[order].copy(), f[order].copy()  # (3, d), (3,)

    history = np.empty(T)
    for t in range(T):
        a = 2.0 - 2.0 * t / T
        r1 = rng.random((3, n, d))
        r2 = rng.random((3, n, d))
        A = 2.0 * a * r1 - a
        C = 2.0 * r2
        L = leaders[:, None, :]  # (3, 1, d)
        D = np.abs(C * L - X[None, :, :])
        X = np.clip((L - A * D).mean(axis=0), low, high)
        f = _evaluate(fn, X)
        pool_x = np.concatenate([leaders, X])
        pool_f = np.concatenate([leader_f, f])
        order = np.argsort(pool_f, kind="stable")[:3]  # ties keep the older leader
        leaders, leader_f = pool_x[order], pool_f[order]
        history[t] = leader_f[0]

    return OptimizeResult(
        algorithm="gwo",
        x=_readonly(leaders[0]),
        fun=float(leader_f[0]),
        history=_readonly(history),
        evaluations=n * (T + 1),
        seed=seed,
    )


# --------------------------------------------------------------------------- FPA


def fpa(
    objective: Objective,
    bounds: Sequence[tuple[float, float]],
    *,
    population: int = 30,
    iterations: int = 1000,
    seed: int | None = 0,
    p: float = 0.8,
    gamma: float = 0.01,
    lam: float = 1.5,
    vectorized: bool = True,
) -> OptimizeResult:
    """Minimise ``objective`` over the box ``bounds`` with the flower pollination algorithm.

    Branch convention (Yang's own reference code, ``if rand > p`` -> global)
    -----------------------------------------------------------------------
    For every flower and iteration draw ``r ~ U(0, 1)``:

    * ``r > p``  -> **global** pollination (Levy flight), probability ``1 - p``;
    * ``r <= p`` -> **local** pollination, probability ``p``.

    So with the default switch probability ``p = 0.8`` a flower takes a global
    Levy step with probability **0.2** and a local step with probability
    **0.8**.  (Some public implementations read it the other way round --
    ``rand < p`` -> global, i.e. 0.8 global; this module does not.)

    Moves
    -----
    * global: ``x' = x + gamma * L * (g* - x)``, ``L`` one Levy step per
      dimension by Mantegna's algorithm with exponent ``lam`` (default 1.5) and
      ``sigma_u`` from the gamma-function formula (:func:`mantegna_sigma`);
      ``g*`` is the best flower at the start of the iteration.  ``gamma``
      defaults to 0.01, the factor in Yang's code (``L = 0.01 * step``).
    * local: ``x' = x + eps * (x_j - x_k)``, ``eps ~ U(0, 1)`` (one scalar per
      flower), ``j != k`` two flowers drawn uniformly from the population.
    * ``x'`` is clipped to bounds, evaluated, and replaces ``x`` if
      ``f(x') <= f(x)`` (greedy replacement, ``<=`` as in Yang's code).

    Differences from Yang's Matlab loop, on purpose: the population is updated
    synchronously (all flowers move from the start-of-iteration population and
    ``g*``), because the update is vectorised; and the local step starts from
    the flower's current position ``x_i`` (the paper's formula), not from the
    previous trial vector as the reference code's ``S(i,:)`` does.

    Each iteration = one move of every flower + one evaluation of them.  See the
    module docstring for history/evaluation accounting.
    """
    fn, low, high, n, T = _check_common(objective, bounds, population, iterations, vectorized)
    p = float(p)
    if not (0.0 <= p <= 1.0):
        raise ValueError(f"p (switch probability) must be in [0, 1], got {p}")
    gamma = float(gamma)
    if not (gamma > 0.0 and math.isfinite(gamma)):
        raise ValueError(f"gamma (Levy step scale) must be a positive finite number, got {gamma}")
    lam = float(lam)
    if not (0.0 < lam < 2.0):
        raise ValueError(f"lam (Levy exponent) must be in (0, 2), got {lam}")

    rng = np.random.default_rng(seed)
    d = low.size

    X = _uniform_init(rng, low, high, n)
    f = _evaluate(fn, X)

    history = np.empty(T)
    for t in range(T):
        g = X[np.argmin(f)]
        glob = rng.random(n) > p  # True -> global (Levy), probability 1 - p
        levy = mantegna_levy(rng, (n, d), lam)
        eps = rng.random((n, 1))
        j = rng.integers(0, n, size=n)
        k = (j + rng.integers(1, n, size=n)) % n  # k != j, uniform over the rest
        x_global = X + gamma * levy * (g - X)
        x_local = X + eps * (X[j] - X[k])
        trial = np.clip(np.where(glob[:, None], x_global, x_local), low, high)
        ft = _evaluate(fn, trial)
        better = ft <= f
        X = np.where(better[:, None], trial, X)
        f = np.where(better, ft, f)
        history[t] = f.min()

    best = int(np.argmin(f))
    return OptimizeResult(
        algorithm="fpa",
        x=_readonly(X[best]),
        fun=float(f[best]),
        history=_readonly(history),
        evaluations=n * (T + 1),
        seed=seed,
    )


OPTIMIZERS: Mapping[str, Callable[..., OptimizeResult]] = MappingProxyType({"gwo": gwo, "fpa": fpa})
