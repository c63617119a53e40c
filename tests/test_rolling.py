"""Rolling friction conventions: EDEM's lever arm against LIGGGHTS's, checked analytically
and by spinning a sphere down on the real engine."""

import math

import numpy as np
import pandas as pd
import pytest

from rkbcal import pile, rolling
from rkbcal.errors import InputError
from rkbcal.run import spindown

R = 2.825e-3


def test_sphere_lever_doubles_bean_bean_and_keeps_bean_wall():
    # equal spheres: LIGGGHTS uses r/2 between beans and r at a wall, EDEM's R = r
    s = rolling.rolling_scale([(0, 0, 0, R), (0.004, 0, 0, R)], "edem", "sphere")
    assert (s.pp, s.pw) == (pytest.approx(2.0), pytest.approx(1.0))
    assert rolling.engine_coefficients(s, {"rolling_friction_pp": 0.03, "rolling_friction_pw": 0.09}) == (
        pytest.approx(0.06),
        pytest.approx(0.09),
    )


def test_liggghts_convention_passes_coefficients_through():
    s = rolling.rolling_scale([(0, 0, 0, R)], "liggghts", "centre_of_mass")
    assert (s.pp, s.pw) == (1.0, 1.0)


def test_centre_of_mass_lever_of_one_sphere_is_its_radius():
    assert rolling.surface_lever([(0.001, -0.002, 0.003, R)]) == pytest.approx(R, rel=1e-9)


def test_centre_of_mass_lever_of_two_touching_spheres_is_four_thirds_r():
    # a sphere of radius r whose centre is a = r from the origin: mean |p| over its surface is
    # r + a^2 / (3 r) = 4r/3; touching spheres hide none of each other's surface
    lever = rolling.surface_lever([(-R, 0, 0, R), (R, 0, 0, R)], points_per_sphere=40000)
    assert lever == pytest.approx(4.0 * R / 3.0, rel=2e-3)


def test_paper_bean_lever_lies_between_its_half_width_and_half_length(smoke_case):
    s = rolling.rolling_scale(smoke_case.bean.spheres, "edem", "centre_of_mass")
    # the Table 1 clump is 15.9 x 7.96 x 5.65 mm: every surface point is 2.8 to 8.0 mm from the centre
    assert 2.825e-3 < s.lever_arm < 7.95e-3
    assert s.pp == pytest.approx(2.0 * s.pw) and s.pw == pytest.approx(s.lever_arm / R)


def test_bad_convention_and_lever_are_refused():
    with pytest.raises(ValueError, match="edem, liggghts"):
        rolling.rolling_scale([(0, 0, 0, R)], "rocky", "sphere")
    with pytest.raises(ValueError, match="centre_of_mass, sphere"):
        rolling.rolling_scale([(0, 0, 0, R)], "edem", "tip")


def _clumps(phis, rng):
    rows = []
    for mol, phi in enumerate(phis, start=1):
        c = rng.uniform(-0.05, 0.05, 2)
        for k in range(-3, 4):  # 7 spheres along the long axis
            rows.append((mol, c[0] + 0.0025 * k * math.cos(phi), c[1] + 0.0025 * k * math.sin(phi), 0.003))
    return pd.DataFrame(rows, columns=["mol", "x", "y", "z"])


def test_alignment_is_one_when_parallel_and_small_when_random():
    rng = np.random.default_rng(4)
    s, n = pile.alignment(_clumps([0.7] * 50, rng))
    assert n == 50 and s == pytest.approx(1.0)
    # axes at 0 and 90 deg cancel exactly (phi -> 2 phi)
    assert pile.alignment(_clumps([0.0, math.pi / 2] * 20, rng))[0] == pytest.approx(0.0, abs=1e-12)
    s, n = pile.alignment(_clumps(rng.uniform(0, math.pi, 400), rng))
    assert s < 4.0 / math.sqrt(400)


def test_alignment_needs_clump_ids():
    with pytest.raises(InputError, match="mol"):
        pile.alignment(pd.DataFrame({"x": [0.0], "y": [0.0], "z": [0.0]}))


@pytest.mark.liggghts
@pytest.mark.parametrize("model", ["cdt", "epsd2"])
@pytest.mark.parametrize("partner", [None, R, 2 * R], ids=["wall", "equal-sphere", "double-sphere"])
def test_spin_down_lever_is_the_liggghts_effective_radius(tmp_path, model, partner):
    """alpha = mu m g r_eff / (0.4 m r^2) with r_eff = r (wall) or r r'/(r + r'): measured on the engine."""
    d = spindown.spin_down(tmp_path, model=model, radius=R, partner_radius=partner)
    expected = R if partner is None else R * partner / (R + partner)
    assert d.lever == pytest.approx(expected, rel=0.01)
    # and not EDEM's lever (the sphere's own radius) between two spheres
    if partner is not None:
        assert abs(d.lever - R) > 0.2 * R
