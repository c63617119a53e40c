"""The hopper-discharge estimator: a steady mass flow rate over a mass-fraction window, and an SE
that accounts for a cumulative mass's serially correlated residuals (checked by its coverage)."""

import json
import math

import numpy as np
import pytest
import statsmodels.api as sm

from rkbcal import discharge
from rkbcal.discharge import mass_flow, synthetic_discharge
from rkbcal.errors import InputError

RATE, FILL, BEAN, DT = 0.2, 0.5, 5e-4, 2e-3  # kg/s, kg, kg (a red kidney bean), s


def linear(rate=0.3, total=0.5, dt=1e-3, t_end=2.0):
    t = np.arange(0.0, t_end + dt / 2, dt)
    return t, np.minimum(rate * t, total)


def test_linear_flow_is_recovered_exactly():
    t, m = linear()
    d = mass_flow(t, m, 0.5)
    assert d.status == "ok" and d.quality == "good" and d.message == ""
    assert d.value == pytest.approx(0.3, rel=1e-12)
    assert d.se < 1e-12 and d.r2 == pytest.approx(1.0, abs=1e-12)
    # 20 % of 0.5 kg = 0.1 kg at 1/3 s: the first sample at or above it is 0.334 s; 80 % at 4/3 s -> 1.334 s
    assert d.window == (pytest.approx(0.334), pytest.approx(1.334))
    assert d.window_fraction == (0.2, 0.8) and d.n_points == 1001
    # 95 % = 0.475 kg at 0.475 / 0.3 s, interpolated between samples
    assert d.discharge_time == pytest.approx(0.475 / 0.3, rel=1e-9)
    assert d.discharged_fraction == pytest.approx(1.0)


def test_window_bounds_follow_the_stated_fractions():
    t, m = linear()
    d = mass_flow(t, m, 0.5, window=(0.5, 0.6), discharge_fraction=0.99)
    # 0.25 kg at 0.8333 s, 0.30 kg at 1.0 s (rounding may put the first sample at or above it at 1.001 s)
    assert d.window[0] == pytest.approx(0.834)
    assert d.window[1] == pytest.approx(1.0, abs=1.1e-3)
    assert d.window_fraction == (0.5, 0.6)
    assert d.discharge_time == pytest.approx(0.99 * 0.5 / 0.3, rel=1e-9)
    # the window's samples all lie within the fractions, but the first at the upper one
    inside = (t >= d.window[0]) & (t <= d.window[1])
    assert inside.sum() == d.n_points
    assert (m[inside][:-1] < 0.6 * 0.5).all() and (m[inside] >= 0.5 * 0.5).all()


def test_synthetic_flow_is_whole_beans_with_transients():
    t, m = synthetic_discharge(RATE, FILL, BEAN, DT, t_end=4.0, seed=1)
    assert t[0] == 0.0 and np.allclose(np.diff(t), DT)
    steps = np.diff(m)
    assert (steps >= 0).all()
    beans = m / (FILL / 1000)
    assert np.allclose(beans, np.round(beans))  # whole beans only
    assert m[-1] == pytest.approx(FILL)  # the whole fill has left by 4 s (nominal 2.5 s + transients)
    # slower at the start and at the end than in the middle: the window matters
    t5, t20, t80, t99 = (np.interp(f * FILL, m, t) for f in (0.05, 0.2, 0.8, 0.99))
    mid = 0.6 * FILL / (t80 - t20)
    assert 0.05 * FILL / t5 < 0.7 * mid and 0.19 * FILL / (t99 - np.interp(0.8 * FILL, m, t)) < mid
    same = synthetic_discharge(RATE, FILL, BEAN, DT, t_end=4.0, seed=1)
    assert np.array_equal(same[1], m)  # seeded


def test_known_rate_from_step_flows_lies_within_its_se():
    for seed, jitter in ((3, 1.0), (4, 0.3)):
        t, m = synthetic_discharge(RATE, FILL, BEAN, DT, t_end=4.0, seed=seed, jitter=jitter)
        d = mass_flow(t, m, FILL)
        assert d.status == "ok" and d.quality == "good", d
        assert abs(d.value - RATE) < 3 * d.se
        assert 0.002 < d.se / RATE < 0.1  # a Poisson stream of 600 beans: a few per cent


def test_window_that_takes_in_the_slowdown_is_biased():
    # a regular flow (small SE): the default window recovers the rate; one that reaches into the
    # hopper's emptying (the last 10 % of the fill) is biased low well beyond that SE
    t, m = synthetic_discharge(RATE, FILL, BEAN, DT, t_end=4.0, seed=0, jitter=0.05)
    d = mass_flow(t, m, FILL)
    assert abs(d.value - RATE) < 3 * d.se and d.se / RATE < 0.02
    late = mass_flow(t, m, FILL, window=(0.6, 0.999))
    assert RATE - late.value > 10 * d.se


def coverage(jitter, n_series=400):
    """Fraction of seeded synthetic series whose 95 % interval covers the true rate, per SE."""
    hits = {"increments HAC": 0, "levels OLS": 0, "levels HAC": 0}
    for seed in range(n_series):
        t, m = synthetic_discharge(RATE, FILL, BEAN, DT, t_end=4.0, seed=seed, jitter=jitter)
        d = mass_flow(t, m, FILL)
        assert d.status == "ok"
        hits["increments HAC"] += abs(d.value - RATE) < 1.96 * d.se
        inside = (t >= d.window[0]) & (t <= d.window[1])
        x, y = sm.add_constant(t[inside]), m[inside]
        ols = sm.OLS(y, x).fit()
        hits["levels OLS"] += abs(ols.params[1] - RATE) < 1.96 * ols.bse[1]
        lag = math.ceil(4 * (len(y) / 100) ** (2 / 9))  # Newey-West's rule, on the levels' residuals
        hac = sm.OLS(y, x).fit(cov_type="HAC", cov_kwds={"maxlags": lag})
        hits["levels HAC"] += abs(hac.params[1] - RATE) < 1.96 * hac.bse[1]
    return {k: v / n_series for k, v in hits.items()}


@pytest.mark.parametrize("jitter", [1.0, 0.3])
def test_hac_se_covers_the_true_rate_at_about_the_nominal_rate(jitter):
    cov = coverage(jitter)
    # 400 series: a true 95 % gives 92.8-97.2 % two SEs either side
    assert 0.90 <= cov["increments HAC"] <= 0.99, cov
    # the residuals of a cumulative mass are a random walk: the plain SE, and a short-lag HAC of the
    # levels, are several times too small
    assert cov["levels OLS"] < 0.5 and cov["levels HAC"] < 0.5, cov


def test_arched_orifice_is_blocked():
    t, m = synthetic_discharge(RATE, FILL, BEAN, DT, t_end=4.0, seed=5)
    stop = int(np.argmax(m >= 0.5 * FILL))
    m = m.copy()
    m[stop:] = m[stop]  # the arch forms at half the fill and holds to the run's end
    d = mass_flow(t, m, FILL)
    assert d.status == "blocked" and math.isnan(d.value) and math.isnan(d.se)
    assert math.isnan(d.discharge_time) and d.discharged_fraction == pytest.approx(0.5, abs=0.01)
    assert "flow stopped at t = " in d.message and d.quality.startswith("poor")
    assert json.loads(json.dumps(d.to_dict(), allow_nan=False))["value_kg_s"] is None
    # a stall shorter than stall_time at the end of the series is a run cut short, not an arch
    short = mass_flow(t[: stop + 50], m[: stop + 50], FILL)  # 0.1 s of no flow
    assert short.status == "no_steady_window"
    assert mass_flow(t[: stop + 50], m[: stop + 50], FILL, stall_time=0.05).status == "blocked"


def test_run_that_ends_before_the_window_has_no_steady_window():
    t, m = synthetic_discharge(RATE, FILL, BEAN, DT, t_end=4.0, seed=6)
    end = int(np.argmax(m >= 0.6 * FILL))
    d = mass_flow(t[: end + 1], m[: end + 1], FILL)
    assert d.status == "no_steady_window" and "still flowing" in d.message
    assert math.isnan(d.value) and d.discharged_fraction == pytest.approx(0.6, abs=0.01)
    # the same flow, complete, is fine
    assert mass_flow(t, m, FILL).status == "ok"


def test_too_few_points_in_the_window_is_no_steady_window_and_few_is_poor():
    t, m = linear(dt=0.2)  # 20-80 % is 1/3 .. 4/3 s: samples 0.4 .. 1.4 s, 6 of them
    d = mass_flow(t, m, 0.5)
    assert d.status == "no_steady_window" and d.n_points == 6 and "allowed: >= 8" in d.message
    d = mass_flow(t, m, 0.5, min_points=4)
    assert d.status == "ok" and d.value == pytest.approx(0.3) and d.quality.startswith("poor: only 6 points")


def test_to_dict_is_json_ready():
    t, m = linear()
    out = mass_flow(t, m, 0.5).to_dict()
    back = json.loads(json.dumps(out, allow_nan=False))
    assert back["status"] == "ok" and back["value_kg_s"] == pytest.approx(0.3)
    assert back["estimator_version"] == discharge.ESTIMATOR_VERSION and back["window_fraction"] == [0.2, 0.8]


def test_hac_lag_rule():
    assert discharge.hac_lags(100) == 4 and discharge.hac_lags(1000) == 7
    # a flow that puts one bean every 10 samples: the lag reaches over two arrivals
    assert discharge.hac_lags(1000, 100) == 20


T, M = linear()


@pytest.mark.parametrize(
    "args, kwargs, field",
    [
        ((T, M[:-1], 0.5), {}, "t, m"),
        ((T, np.where(T > 1, np.nan, M), 0.5), {}, "m[1001]"),
        ((np.where(T > 1, np.inf, T), M, 0.5), {}, "t[1001]"),
        ((T[::-1], M, 0.5), {}, "t[1]"),
        ((np.r_[T[:5], T[4], T[6:]], M, 0.5), {}, "t[5]"),
        ((T, M, 0.0), {}, "total_mass"),
        ((T, M, -1.0), {}, "total_mass"),
        ((T, M, 0.5), {"window": (0.8, 0.2)}, "window"),
        ((T, M, 0.5), {"window": (0.0, 0.8)}, "window"),
        ((T, M, 0.5), {"window": (0.2, 1.0)}, "window"),
        ((T, M, 0.5), {"window": (0.2,)}, "window"),
        ((T, M, 0.5), {"discharge_fraction": 1.5}, "discharge_fraction"),
        ((T, M, 0.5), {"min_points": 2}, "min_points"),
        ((T, M, 0.5), {"stall_time": 0.0}, "stall_time"),
    ],
)
def test_bad_input_is_one_line_naming_field_value_and_allowed(args, kwargs, field):
    with pytest.raises(InputError) as e:
        mass_flow(*args, **kwargs)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{field}: value ") and "; allowed: " in msg
    assert e.value.field == field
