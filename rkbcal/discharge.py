"""Hopper discharge: the steady mass flow rate of a DEM run, with an honest standard error.

A run records the cumulative discharged mass ``m(t)`` (kg, beans that have left through the
orifice) at times ``t`` (s since the gate opened, ``t0 = 0``) and the mass of the fill ``M``.

Method
------
* The steady window is where the discharged mass lies between ``window[0] * M`` and
  ``window[1] * M`` (default 20-80 %): from the first sample at or above the lower fraction to
  the first sample at or above the upper one. This drops the start-up transient (the gate
  opening, the arch of the first beans) and the slow-down as the hopper empties.
* The flow rate ``W`` is the slope of an OLS line ``m = a + W t`` on the window.
* Its standard error. ``m`` is a cumulative sum: its residuals about the line are a random
  walk (every bean that comes early or late shifts all later samples), not a short-memory
  series, so neither the plain OLS SE nor a Newey-West HAC SE of the levels fit with a lag of a
  few samples is right -- both are far too small (``tests/test_discharge.py`` measures the
  undercoverage). What *is* short-memory is the increments ``u_k = dm_k - W dt_k``: the beans that
  arrive in one sample interval (correlated only over a few bean inter-arrival times). The OLS
  slope is a linear combination of the increments, ``W_hat - W = sum_k D_k u_k`` with ``D_k =
  sum_{i >= k} c_i`` and ``c_i = (t_i - tbar) / Sxx`` its weights on the levels; the ``D_k`` vary
  slowly, so ``Var(W_hat) = s2 * sum_k D_k^2 dt_k`` with ``s2`` the long-run variance of the
  increments per second. ``s2`` is estimated with a Newey-West (HAC, Bartlett) covariance from
  statsmodels on the increments, with the lag rule of :func:`hac_lags`.

Assumptions: sampling close to uniform in time (the variance of an increment is taken as
proportional to its interval), a flow that is stationary within the window (the HAC allows any
short-range correlation of the arrivals, but not a drift of the rate), and ``m`` that only grows
(a bean that has left does not come back). A flow that stops for ``stall_time`` s at the end of the
series before the window's upper fraction has left is an arched orifice (``blocked``); a series
that ends, still flowing, before that is ``no_steady_window``. Neither raises.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rkbcal.errors import InputError

ESTIMATOR_VERSION = "2026-12-22.window.heel"  # a heel: the window is of the mass that left

STALL_TIME = 0.2  # s without any mass arriving at the end of the series: an arch over the orifice
GOOD_POINTS = 30  # fewer samples in the window: the slope rests on too few points
GOOD_STEPS = 20  # fewer distinct beans (mass steps) in the window: the rate is bean-quantised
GOOD_R2 = 0.98


@dataclass(frozen=True)
class Discharge:
    """The steady discharge of one run (see the module docstring for the method)."""

    status: str  # "ok" | "blocked" | "no_steady_window"
    value: float  # kg/s, mass flow rate in steady discharge (nan if not ok)
    se: float  # kg/s, its standard error, from the HAC long-run variance of the increments
    window: tuple[float, float]  # s, the fit's time window (nan, nan when not found)
    window_fraction: tuple[float, float]  # the discharged-mass fractions that define it
    n_points: int
    r2: float
    discharge_time: float  # s from t0 until discharge_fraction of the fill has left (nan if never)
    discharged_fraction: float  # at the last sample
    quality: str  # "good" or "poor: <why>"
    message: str  # why, when not ok
    hac_lags: int = 0  # the Newey-West lag used for the SE
    discharge_fraction: float = 0.95  # the fraction that defines discharge_time

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_dict(self) -> dict:
        def num(x: float) -> float | None:
            return None if not math.isfinite(x) else float(x)

        return {
            "estimator_version": ESTIMATOR_VERSION,
            "status": self.status,
            "value_kg_s": num(self.value),
            "se_kg_s": num(self.se),
            "window_s": [num(self.window[0]), num(self.window[1])],
            "window_fraction": [float(self.window_fraction[0]), float(self.window_fraction[1])],
            "n_points": int(self.n_points),
            "r2": num(self.r2),
            "discharge_time_s": num(self.discharge_time),
            "discharge_fraction": float(self.discharge_fraction),
            "discharged_fraction": num(self.discharged_fraction),
            "quality": self.quality,
            "message": self.message,
            "hac_lags": int(self.hac_lags),
        }


def hac_lags(n: int, n_steps: int | None = None) -> int:
    """Newey-West lag for ``n`` increments of which ``n_steps`` carry mass.

    ``ceil(4 (n/100)^(2/9))`` is Newey and West's (1994) rule of thumb for the Bartlett kernel,
    made for a short-memory series, which the increments are. The increments are correlated over
    about one bean inter-arrival time (a regular flow that delivers a bean every few samples
    leaves zeros between its steps, a negative correlation out to that spacing), so the lag is
    at least twice the mean number of samples per step, ``2 n / n_steps``."""
    lag = math.ceil(4.0 * (n / 100.0) ** (2.0 / 9.0))
    if n_steps:
        lag = max(lag, math.ceil(2.0 * n / n_steps))
    return max(1, min(lag, n - 1))


def _bad(field: str, value: object, allowed: str, what: str = "is out of range") -> InputError:
    return InputError(f"value {value} {what}; allowed: {allowed}", field=field)


def _check(t: np.ndarray, m: np.ndarray, total_mass: float, window, discharge_fraction, min_points, stall_time) -> None:
    if t.ndim != 1 or m.ndim != 1:
        raise _bad("t, m", f"of shapes {t.shape}, {m.shape}", "one-dimensional arrays", "is not 1-D")
    if len(t) != len(m):
        raise _bad("t, m", f"of lengths {len(t)}, {len(m)}", "arrays of equal length", "differ")
    if len(t) < 2:
        raise _bad("t", f"of length {len(t)}", "at least 2 samples", "is too short")
    for name, a in (("t", t), ("m", m)):
        bad = ~np.isfinite(a)
        if bad.any():
            i = int(np.argmax(bad))
            raise _bad(f"{name}[{i}]", a[i], "finite numbers", "is not finite")
    steps = np.diff(t)
    if (steps <= 0).any():
        i = int(np.argmax(steps <= 0)) + 1
        raise _bad(f"t[{i}]", f"{t[i]:g} s (after {t[i - 1]:g} s)", "strictly increasing times", "is not increasing")
    if not (math.isfinite(total_mass) and total_mass > 0):
        raise _bad("total_mass", total_mass, "total_mass > 0 kg")
    try:
        lo, hi = (float(window[0]), float(window[1]))
        ok = len(window) == 2 and 0.0 < lo < hi < 1.0
    except (TypeError, ValueError, IndexError):
        ok = False
    if not ok:
        raise _bad("window", tuple(window) if isinstance(window, (list, tuple)) else window, "0 < lo < hi < 1")
    if not (0.0 < discharge_fraction <= 1.0):
        raise _bad("discharge_fraction", discharge_fraction, "0 < discharge_fraction <= 1")
    if int(min_points) != min_points or min_points < 3:
        raise _bad("min_points", min_points, "an integer >= 3")
    if not (math.isfinite(stall_time) and stall_time > 0):
        raise _bad("stall_time", stall_time, "stall_time > 0 s")


def _first_at_or_above(m: np.ndarray, level: float) -> int | None:
    idx = np.flatnonzero(m >= level)
    return int(idx[0]) if len(idx) else None


def _crossing_time(t: np.ndarray, m: np.ndarray, level: float) -> float:
    """First time ``m`` reaches ``level``, interpolated linearly between the bracketing samples."""
    i = _first_at_or_above(m, level)
    if i is None:
        return math.nan
    if i == 0 or m[i] == m[i - 1]:
        return float(t[i])
    f = (level - m[i - 1]) / (m[i] - m[i - 1])
    return float(t[i - 1] + f * (t[i] - t[i - 1]))


def slope_se(t: np.ndarray, m: np.ndarray, maxlags: int | None = None) -> tuple[float, float, float, int]:
    """OLS slope of ``m`` on ``t``, its SE from the HAC long-run variance of the increments, r2, lag.

    See the module docstring for why the SE comes from the increments, not the levels' residuals."""
    import statsmodels.api as sm

    n = len(t)
    tc = t - t.mean()
    sxx = float(tc @ tc)
    c = tc / sxx  # W_hat = sum c_i m_i
    slope = float(c @ m)
    resid = m - m.mean() - slope * tc
    sst = float(((m - m.mean()) ** 2).sum())
    r2 = 1.0 - float(resid @ resid) / sst if sst > 0 else math.nan
    dm, dt = np.diff(m), np.diff(t)
    # D_k = sum_{i >= k} c_i for the increment between samples k-1 and k (k = 1..n-1)
    d = np.cumsum(c[::-1])[::-1][1:]
    lag = maxlags if maxlags is not None else hac_lags(n - 1, int(np.count_nonzero(dm)))
    if np.ptp(dm) == 0.0:
        return slope, 0.0, r2, lag  # a perfectly regular series: no fluctuation to propagate
    fit = sm.OLS(dm, np.ones(n - 1)).fit(cov_type="HAC", cov_kwds={"maxlags": lag})
    lrv_per_step = (n - 1) * float(fit.bse[0]) ** 2  # long-run variance of one increment, kg^2
    s2 = lrv_per_step / float(dt.mean())  # per second, kg^2/s
    se = math.sqrt(s2 * float((d**2 * dt).sum()))
    return slope, se, r2, lag


def mass_flow(
    t,
    m,
    total_mass: float,
    *,
    window: tuple[float, float] = (0.2, 0.8),
    discharge_fraction: float = 0.95,
    min_points: int = 8,
    stall_time: float = STALL_TIME,
) -> Discharge:
    """The steady mass flow rate (kg/s) of a hopper discharge, from cumulative mass ``m`` (kg) at ``t`` (s).

    Raises :class:`InputError` on bad input; a blocked orifice or a series too short for the
    window is a status, not an error."""
    t = np.asarray(t, dtype=float)
    m = np.asarray(m, dtype=float)
    total_mass = float(total_mass)
    _check(t, m, total_mass, window, discharge_fraction, min_points, stall_time)
    lo, hi = float(window[0]), float(window[1])
    frac_end = float(m[-1] / total_mass)
    t_dis = _crossing_time(t, m, discharge_fraction * total_mass)
    nan = math.nan

    def fail(status: str, message: str, n_points: int = 0, span=(nan, nan)) -> Discharge:
        return Discharge(
            status, nan, nan, span, (lo, hi), n_points, nan, t_dis, frac_end, f"poor: {status}", message,
            discharge_fraction=discharge_fraction,
        )  # fmt: skip

    i_lo = _first_at_or_above(m, lo * total_mass)
    i_hi = _first_at_or_above(m, hi * total_mass)
    if i_hi is None:
        # the last time any mass arrived: an arch holds the rest back if that is stall_time before the end
        grew = np.flatnonzero(np.diff(m) > 0)
        t_last = float(t[grew[-1] + 1]) if len(grew) else float(t[0])
        idle = float(t[-1]) - t_last
        reached = f"{frac_end:.1%} of the fill had left by t = {t[-1]:g} s, short of the window's {hi:.0%}"
        if idle >= stall_time:
            return fail("blocked", f"flow stopped at t = {t_last:g} s (no mass for {idle:g} s): {reached}")
        return fail("no_steady_window", f"series ended while still flowing: {reached}")
    assert i_lo is not None  # m reached hi > lo
    n_points = i_hi - i_lo + 1
    span = (float(t[i_lo]), float(t[i_hi]))
    if n_points < min_points:
        return fail(
            "no_steady_window",
            f"only {n_points} samples between {lo:.0%} and {hi:.0%} of the fill; allowed: >= {min_points}",
            n_points,
            span,
        )
    tw, mw = t[i_lo : i_hi + 1], m[i_lo : i_hi + 1]
    value, se, r2, lag = slope_se(tw, mw)
    why = []
    if n_points < GOOD_POINTS:
        why.append(f"only {n_points} points in the window (< {GOOD_POINTS})")
    steps = int(np.count_nonzero(np.diff(mw) > 0))
    if steps < GOOD_STEPS:
        why.append(f"only {steps} mass steps in the window (< {GOOD_STEPS}): the rate is bean-quantised")
    if not r2 >= GOOD_R2:
        why.append(f"r2 {r2:.3f} < {GOOD_R2}")
    if not value > 0:
        why.append(f"non-positive rate {value:g} kg/s")
    quality = "poor: " + "; ".join(why) if why else "good"
    return Discharge(
        "ok", value, se, span, (lo, hi), n_points, r2, t_dis, frac_end, quality, "", hac_lags=lag,
        discharge_fraction=discharge_fraction,
    )  # fmt: skip


def synthetic_discharge(
    rate: float,
    total_mass: float,
    bean_mass: float,
    dt: float,
    *,
    t_end: float,
    seed: int,
    jitter: float = 1.0,
    startup: float = 0.05,
    slowdown: float = 0.10,
) -> tuple[np.ndarray, np.ndarray]:
    """A step-like discharge: whole beans leaving at mean ``rate`` (kg/s), sampled every ``dt`` s to ``t_end``.

    The fill is ``N = round(total_mass / bean_mass)`` equal beans (each ``total_mass / N``, so the
    fill is exactly ``total_mass``). Their inter-arrival gaps are gamma distributed with mean
    ``bean_mass / rate`` and coefficient of variation ``jitter`` (1: a Poisson stream; < 1: the more
    regular flow of a real orifice). The local rate ramps up linearly from 20 % over the first
    ``startup`` fraction of the fill (the gate opening) and falls to 20 % over the last ``slowdown``
    fraction (the hopper's walls emptying), so between them -- and in the default 20-80 % window --
    the true mean rate is exactly ``rate``. Returns ``(t, m)``, ``t`` from 0, ``m`` cumulative kg."""
    if not (rate > 0 and total_mass > 0 and bean_mass > 0 and dt > 0 and t_end > 0 and jitter > 0):
        raise InputError(
            f"value rate={rate}, total_mass={total_mass}, bean_mass={bean_mass}, dt={dt}, t_end={t_end}, "
            f"jitter={jitter} is out of range; allowed: all > 0",
            field="synthetic_discharge",
        )
    rng = np.random.default_rng(seed)
    n = max(1, round(total_mass / bean_mass))
    each = total_mass / n
    frac = (np.arange(n) + 0.5) / n  # discharged fraction at each bean
    speed = np.ones(n)
    if startup > 0:
        speed = np.minimum(speed, 0.2 + 0.8 * frac / startup)
    if slowdown > 0:
        speed = np.minimum(speed, 0.2 + 0.8 * (1.0 - frac) / slowdown)
    shape = 1.0 / jitter**2
    gaps = rng.gamma(shape, 1.0 / shape, n) * (each / rate) / np.clip(speed, 0.2, 1.0)
    arrivals = np.cumsum(gaps)
    t = np.arange(0.0, t_end + 0.5 * dt, dt)
    m = each * np.searchsorted(arrivals, t, side="right")
    return t, m
