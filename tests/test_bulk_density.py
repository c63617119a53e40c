"""Tests for rkbcal.bulk_density: the settled fill's bulk density, on packings of known density and a real dump.

Packings come from tests/packings.py, a generator with its own geometry (it does not import the estimator),
each struck off level at a plane; its truth is the exact solid mass below the plane over the cylinder's
volume below it. Measured bias (estimator / truth - 1, surface found vs the plane), R = 25 mm:

* simple cubic lattice, r = 2 mm, 15 layers: 0.000 % (surface exact: the profile window is one layer);
* hexagonal close packing, r = 2 mm, 18 layers: -0.06 % (surface +0.06 mm);
* spheres of radius 2.5 mm +- 10 % dropped to 50 mm, seeds 0-5: mean -0.09 %, sd 0.18 %, worst -0.33 %;
* 3-sphere rods (0.8 r, r, 0.8 r; r = 2 mm) dropped to 40 mm, seeds 0-5: mean +0.08 %, sd 0.21 %,
  worst +0.44 % (the truth's Monte-Carlo error is 0.005 %).

The bias of a random packing is the surface's error: a random surface crosses half the bed's fraction
within about 0.3 mm (0.1 sphere radius) of the plane. Tolerance: 1 % per packing.
"""

from __future__ import annotations

import json
import math
import re
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomllib

sys.path.insert(0, str(Path(__file__).resolve().parent))
import packings as P

from rkbcal import pile
from rkbcal.bulk_density import (
    ESTIMATOR_VERSION,
    BulkDensity,
    bulk_density,
    bulk_density_of_case,
)
from rkbcal.case import load_case
from rkbcal.errors import InputError

ROOT = Path(__file__).resolve().parent.parent
FILL = ROOT / "tests" / "data" / "fill" / "smoke-seed0-fill.dump"
TUBE = 0.025  # m, tube inner radius of the generated packings (the smoke case's 50 mm tube)
TOLERANCE = 0.01  # relative, estimator vs a generated packing's truth


def read(p: P.Packing, **kw) -> BulkDensity:
    return bulk_density(p.atoms, tube_radius=p.tube_radius, bean_volume=p.bean_volume, bean_density=p.density, **kw)


@pytest.fixture(scope="module")
def packs() -> dict[str, P.Packing]:
    return {
        "cubic": P.cubic_lattice(TUBE, 0.002, 15, centre_inside=False),
        "hcp": P.hcp_lattice(TUBE, 0.002, 18),
        "spheres": P.deposited_spheres(TUBE, 0.0025, 0.05, seed=0),
        "rods": P.deposited_rods(TUBE, 0.002, 0.04, seed=0),
    }


@pytest.fixture(scope="module")
def smoke():
    case = load_case(ROOT / "cases" / "smoke.toml")
    return case, pile.read_dump(FILL).atoms


def bean_packing(case, atoms) -> P.Packing:
    """The smoke dump as a Packing (no truth), with the case's bean as the clump for added beans."""
    sph = np.asarray(case.bean.spheres, float)
    body = np.column_stack([sph[:, :3] - sph[:, :3].mean(axis=0), sph[:, 3]])
    top = bulk_density_of_case(atoms, case).surface_height
    return P.Packing(
        atoms=atoms,
        true_density=math.nan,
        true_error=0.0,
        height=top,
        tube_radius=case.geometry.cylinder_diameter / 2,
        bean_volume=case.bean.volume_estimate,
        bean_length=case.bean.length,
        density=case.bean.density,
        clump=tuple(map(tuple, body)),
    )


# ------------------------------------------------------------------ the generator itself


def test_generator_is_apart_and_deterministic():
    src = Path(P.__file__).read_text()
    assert not re.search(r"^\s*(import|from)\s+rkbcal", src, re.MULTILINE)
    a, b = P.deposited_spheres(TUBE, 0.0025, 0.03, seed=3), P.deposited_spheres(TUBE, 0.0025, 0.03, seed=3)
    pd.testing.assert_frame_equal(a.atoms, b.atoms)
    assert a.true_density == b.true_density


def test_generator_truth_by_slices(packs):
    """The cap-formula truth agrees with a numerical integral of the spheres' cross-sections over z."""
    for name in ("hcp", "spheres"):
        p = packs[name]
        z, r = p.atoms["z"].to_numpy(), p.atoms["radius"].to_numpy()
        zs = np.linspace(0.0, p.height, 20001)
        area = np.clip(r[None, :] ** 2 - (zs[:, None] - z[None, :]) ** 2, 0.0, None).sum(axis=1) * math.pi
        solid = float(np.sum((area[1:] + area[:-1]) / 2 * np.diff(zs)))
        assert p.density * solid / (math.pi * TUBE**2 * p.height) == pytest.approx(p.true_density, rel=1e-5), name


def test_generated_packings_are_sound(packs):
    from scipy.spatial import cKDTree

    for name, p in packs.items():
        a = p.atoms
        xyz, r, mol = a[["x", "y", "z"]].to_numpy(), a["radius"].to_numpy(), a["mol"].to_numpy()
        i, j = cKDTree(xyz).query_pairs(2 * r.max(), output_type="ndarray").T
        other = (mol[i] != mol[j]) | (mol[i] == 0)
        gap = np.linalg.norm(xyz[i] - xyz[j], axis=1) - r[i] - r[j]
        assert (gap[other] > -1e-9).all(), f"{name}: overlapping beans"
        assert (np.hypot(a["x"], a["y"]) + r <= TUBE + 1e-12).all(), f"{name}: a sphere through the wall"
        assert (a["z"] - r >= -1e-12).all(), f"{name}: a sphere through the floor"
    assert packs["rods"].true_error < 1e-3 * packs["rods"].true_density


# ------------------------------------------------------------------ known densities


@pytest.mark.parametrize("name", ["cubic", "hcp", "spheres", "rods"])
def test_recovers_known_density(packs, name):
    p = packs[name]
    b = read(p)
    assert b.value == pytest.approx(p.true_density, rel=TOLERANCE)
    assert b.surface_height == pytest.approx(p.height, abs=0.2 * p.bean_length)
    assert b.solid_fraction == pytest.approx(b.value / p.density)
    assert b.quality == "good"
    assert b.bean_count == (p.atoms["mol"].nunique() if name == "rods" else len(p.atoms))


def test_cubic_lattice_surface_is_exact(packs):
    p = packs["cubic"]
    b = read(p)
    assert b.surface_height == pytest.approx(p.height, abs=1e-9)
    assert b.value == pytest.approx(p.true_density, rel=1e-9)


@pytest.mark.parametrize("seed", [1, 2])
def test_random_packings_other_seeds(seed):
    for p in (P.deposited_spheres(TUBE, 0.0025, 0.05, seed=seed), P.deposited_rods(TUBE, 0.002, 0.04, seed=seed)):
        assert read(p).value == pytest.approx(p.true_density, rel=TOLERANCE)


def test_simple_cubic_bulk_fraction_is_pi_over_6():
    """Spheres of radius r on a cubic lattice of spacing 2r fill pi/6 of space. Columns kept when their
    centre is inside R = 28 r: per layer of height 2r the cross-section holds N spheres of 4/3 pi r^3, so
    the fraction is 2/3 N r^2 / R^2, and the hand count N = 616 (half-integer lattice points of the unit
    disc of radius 14) makes that pi/6 within 0.05 %."""
    r, R = 0.001, 0.028
    n_col = sum((i + 0.5) ** 2 + (j + 0.5) ** 2 < 14**2 for i in range(-15, 15) for j in range(-15, 15))
    assert n_col == 616
    hand = 2.0 / 3.0 * n_col * r**2 / R**2
    assert hand == pytest.approx(math.pi / 6, rel=5e-4)
    p = P.cubic_lattice(R, r, 12, centre_inside=True)
    b = read(p)
    assert b.solid_fraction == pytest.approx(hand, rel=1e-6)
    assert b.plateau_fraction == pytest.approx(hand, rel=1e-6)
    assert b.solid_fraction == pytest.approx(math.pi / 6, rel=1e-3)
    assert b.surface_height == pytest.approx(12 * 2 * r, abs=1e-9)
    assert b.quality == "good"


def test_mass_spread_by_sphere_volume():
    """Rods straddling the tube wall count by their spheres inside: a rod (0.8 r, r, 0.8 r) with one end sphere
    outside counts (0.512 + 1) / 2.024 of its union volume (equal shares would give 2/3); single spheres
    (mol 0) count their own volume."""
    r = 0.002
    bed = P.cubic_lattice(TUBE, r, 15, centre_inside=False)
    base = read(bed)
    clump = P.rod(r)
    v_rod = P.clump_volume(clump)
    rows = []
    for k, ang in enumerate(np.linspace(0, 2 * math.pi, 4, endpoint=False)):
        ux, uy = math.cos(ang), math.sin(ang)
        for dx, _, _, rad in clump:  # along the radius; the outer end sphere's centre 0.4 r beyond the wall
            rho = TUBE - 0.8 * r + dx
            rows.append((rho * ux, rho * uy, 0.01, rad, k + 1))
    extra = np.array(rows)
    a = bed.atoms
    atoms = P.frame(
        np.concatenate([a["x"], extra[:, 0]]),
        np.concatenate([a["y"], extra[:, 1]]),
        np.concatenate([a["z"], extra[:, 2]]),
        np.concatenate([a["radius"], extra[:, 3]]),
        np.concatenate([a["mol"], extra[:, 4].astype(int)]),
    )
    b = bulk_density(atoms, tube_radius=TUBE, bean_volume=v_rod, bean_density=bed.density)
    assert b.surface_height == pytest.approx(base.surface_height, abs=1e-12)
    share = (0.8**3 + 1) / (2 * 0.8**3 + 1)
    assert b.mass - base.mass == pytest.approx(4 * bed.density * v_rod * share, rel=1e-9)
    assert b.bean_count == base.bean_count + 4

    lone = atoms.assign(mol=0)
    b0 = bulk_density(lone, tube_radius=TUBE, bean_volume=v_rod, bean_density=bed.density)
    own = 4 * 4.0 / 3.0 * math.pi * (r**3 + (0.8 * r) ** 3)  # the inner two spheres of each rod
    assert b0.mass - base.mass == pytest.approx(bed.density * own, rel=1e-9)


# ------------------------------------------------------------------ robustness of the surface


@pytest.mark.parametrize("name", ["hcp", "spheres", "rods"])
def test_strays_and_a_bean_on_top_barely_move_it(packs, name):
    p = packs[name]
    b0 = read(p)
    for seed in (0, 1):
        strays = read(P.with_strays(p, 3, 3 * p.bean_length, seed=seed))
        assert strays.value == pytest.approx(b0.value, rel=0.005)
        assert strays.surface_height == pytest.approx(b0.surface_height, abs=0.05 * p.bean_length)
        assert strays.highest_top > b0.highest_top + 2 * p.bean_length  # they were there
        on_top = read(P.with_bean_on_top(p, seed=seed))
        assert on_top.value == pytest.approx(b0.value, rel=0.005)


def test_smoke_strays_and_a_bean_on_top(smoke):
    """On the 100-bean smoke fill one bean is 1 % of the fill: a bean on top moves the reading by 0.25-0.43 %
    (seeds 0-2: the surface rises into its looser zone); 3 strays by 0.07 % (the middle's bounds move)."""
    case, atoms = smoke
    p = bean_packing(case, atoms)
    b0 = read(p)
    for seed in (0, 1, 2):
        assert read(P.with_strays(p, 3, 3 * p.bean_length, seed=seed)).value == pytest.approx(b0.value, rel=0.002)
        assert read(P.with_bean_on_top(p, seed=seed)).value == pytest.approx(b0.value, rel=0.005)


def test_twice_as_deep_reads_the_same():
    """A cubic lattice twice as deep reads the same (its density does not depend on depth); a close-packed one
    reads its own truth, which rises with depth (the top layer's caps above the plane are a smaller part)."""
    cubic = [P.cubic_lattice(TUBE, 0.002, n, centre_inside=False) for n in (12, 24)]
    assert read(cubic[1]).value == pytest.approx(read(cubic[0]).value, rel=1e-9)
    for n in (12, 24):
        p = P.hcp_lattice(TUBE, 0.002, n)
        b = read(p)
        assert b.value == pytest.approx(p.true_density, rel=0.002)
        assert b.surface_height == pytest.approx(p.height, abs=1e-4)


def test_twice_as_tall_tube_reads_the_same(smoke):
    case, atoms = smoke
    tall = replace(case, geometry=replace(case.geometry, cylinder_height=2 * case.geometry.cylinder_height))
    assert bulk_density_of_case(atoms, tall) == bulk_density_of_case(atoms, case)


# ------------------------------------------------------------------ the real smoke fill


def test_smoke_fill_dump(smoke):
    """100 beans of 1271 kg/m3 in the 50 mm tube. The bed's plateau (its middle) holds solid fraction 0.575
    (731 kg/m3), inside the 0.55-0.65 of random packings of bean-shaped clumps; the whole fill below the
    surface reads 693 kg/m3 (0.546), lower because the bed's upper half is looser (0.55-0.56) and the
    surface zone is a quarter of this shallow bed. The surface, 36.3 mm, lies 8 mm below the highest bean top
    (beans resting on the rough poured top). 2.3 bean lengths deep: poor (need 3)."""
    case, atoms = smoke
    b = bulk_density_of_case(atoms, case)
    assert b.bean_count == 100 and b.n_spheres == 700
    assert 0.55 <= b.plateau_fraction <= 0.65
    assert 650 <= b.value <= 760
    assert b.value == pytest.approx(693.34, rel=1e-3)  # a change here bumps ESTIMATOR_VERSION
    assert b.solid_fraction == pytest.approx(b.value / 1271.0)
    top = float((atoms["z"] + atoms["radius"]).max())
    assert b.highest_top == pytest.approx(top)
    assert 0.030 < b.surface_height < top - case.bean.length / 4
    assert b.quality == "poor: bed 2.3 bean lengths deep (need 3)"
    d = b.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["value"] == b.value and d["quality"] == b.quality and d["estimator_version"] == ESTIMATOR_VERSION
    assert isinstance(d["bean_count"], int) and isinstance(d["surface_height"], float)


def test_speed_3500_spheres(smoke):
    case, atoms = smoke
    top = float((atoms["z"] + atoms["radius"]).max())
    stack = pd.concat([atoms.assign(z=atoms["z"] + k * top, mol=atoms["mol"] + 100 * k) for k in range(5)])
    assert len(stack) == 3500
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        bulk_density_of_case(stack, case)
        best = min(best, time.perf_counter() - t0)
    assert best < 0.1


# ------------------------------------------------------------------ quality and bad input


def test_quality_flags():
    few = P.cubic_lattice(0.006, 0.002, 12, centre_inside=False)  # 4 columns x 12 layers: 48 beans
    assert read(few).quality == "good"
    thin = read(P.cubic_lattice(TUBE, 0.002, 2, centre_inside=False))
    assert thin.quality.startswith("poor: ")
    assert math.isfinite(thin.value) and thin.value > 0
    lonely = read(P.cubic_lattice(0.004, 0.002, 4, centre_inside=True))  # 4 columns x 4 layers = 16 spheres
    assert lonely.bean_count == 16
    assert lonely.quality == "poor: 16 beans in the tube (need 20)"
    shallow = read(P.cubic_lattice(TUBE, 0.002, 8, centre_inside=False), bean_length=0.012)
    assert shallow.quality == "poor: bed 2.7 bean lengths deep (need 3)"


def test_no_plateau_is_poor():
    """A tall thin column on a low bed: the profile has no flat middle."""
    bed = P.cubic_lattice(TUBE, 0.002, 3, centre_inside=False)
    a = bed.atoms
    n = 40
    col = P.frame(np.zeros(n), np.zeros(n), 0.012 + 0.002 + 0.004 * np.arange(n), np.full(n, 0.002))
    atoms = pd.concat([a, col], ignore_index=True)
    b = bulk_density(atoms, tube_radius=TUBE, bean_volume=bed.bean_volume, bean_density=bed.density)
    assert b.quality == "poor: no plateau in the solid-fraction profile"
    assert math.isfinite(b.value)


def test_nothing_in_the_tube_raises(packs):
    p = packs["hcp"]
    moved = p.atoms.assign(x=p.atoms["x"] + 1.0)
    with pytest.raises(InputError, match="no sphere centre inside the tube") as exc:
        read(replace(p, atoms=moved))
    assert "\n" not in str(exc.value)
    with pytest.raises(InputError, match="tube_radius"):
        bulk_density(p.atoms, tube_radius=0.0, bean_volume=p.bean_volume, bean_density=p.density)
    with pytest.raises(InputError, match="radius"):
        bulk_density(p.atoms.drop(columns="radius"), tube_radius=TUBE, bean_volume=1e-7, bean_density=1271.0)


# ------------------------------------------------------------------ the lab's method (rkbcal lab)


def test_lab_bulk_density_by_hand(tmp_path):
    """0.780, 0.795, 0.770 kg in 1 L: 780, 795, 770 kg/m3; mean 781.667, sd sqrt(316.667 / 2) = 12.583,
    95 % CI half-width t(0.975, 2) 12.583 / sqrt(3) = 4.3027 * 7.2648 = 31.258. The fragment carries the
    readings, and a case reads them as its bulk-density target."""
    from rkbcal.case import load_case_dict
    from rkbcal.lab import analyse_lab

    (tmp_path / "bulk_density.csv").write_text("mass_g,volume_l\n780,1\n795,1\n770,1\n")
    out = analyse_lab([tmp_path], tmp_path / "out")
    row = out.summary[out.summary["quantity"] == "bulk_density"].iloc[0]
    assert row["n"] == 3 and row["unit"] == "kg/m3"
    assert row["mean"] == pytest.approx(781.6667, abs=1e-3)
    assert row["sd"] == pytest.approx(12.5831, abs=1e-3)
    assert row["ci95_low"] == pytest.approx(781.6667 - 31.2583, abs=2e-3)
    assert row["ci95_high"] == pytest.approx(781.6667 + 31.2583, abs=2e-3)
    assert "bulk_densities = [780.0, 795.0, 770.0]" in out.fragment
    raw = tomllib.loads((ROOT / "cases" / "smoke.toml").read_text())
    raw["lab"] = {**raw.get("lab", {}), "bulk_densities": [780.0, 795.0, 770.0]}
    case = load_case_dict(raw, "smoke.toml")
    assert case.lab.readings("bulk_density") == (780.0, 795.0, 770.0)
    assert case.lab.mean("bulk_density") == pytest.approx(781.6667, abs=1e-3)


@pytest.mark.parametrize(
    ("csv", "match"),
    [
        ("mass_g,volume_ml\n780,0\n", "volume_ml"),
        ("mass_g,volume_ml\n-5,1000\n", "mass_g"),
        ("mass_g,volume_ml\nheavy,1000\n", "mass_g"),
        ("mass_g\n780\n", "volume"),
    ],
)
def test_lab_bulk_density_bad_input(tmp_path, csv, match):
    from rkbcal.lab import analyse_lab

    (tmp_path / "bulk_density.csv").write_text(csv)
    with pytest.raises(InputError, match=match) as exc:
        analyse_lab([tmp_path / "bulk_density.csv"], tmp_path / "out")
    assert "\n" not in str(exc.value) and "bulk_density.csv" in str(exc.value)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("value", [0.0, -700.0, 1271.0, 5000.0])
def test_case_refuses_a_bulk_density_at_or_above_the_beans_own(value):
    from rkbcal.case import load_case_dict

    raw = tomllib.loads((ROOT / "cases" / "smoke.toml").read_text())
    raw["lab"] = {**raw.get("lab", {}), "bulk_densities": [780.0, value]}
    with pytest.raises(InputError, match=r"lab.bulk_densities\[1\].*allowed: \(0, 1271\) kg/m3") as exc:
        load_case_dict(raw, "smoke.toml")
    assert "\n" not in str(exc.value)
