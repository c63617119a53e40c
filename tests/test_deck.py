"""Deck rendering and geometry: every case value reaches the deck, nothing is left undefined."""

import dataclasses
import math
import re

import jinja2
import meshio
import numpy as np
import pytest

from rkbcal.run import deck, geometry

POINT = {"A": 0.27, "B": 14.5e6, "C": 0.321, "D": 0.0456, "E": 0.211, "F": 0.432, "G": 0.0789, "H": 0.345}


def _fix_values(text, prop):
    m = re.search(rf"^fix\s+\S+\s+all\s+property/global\s+{prop}\s+(\S+)\s+(.*)$", text, re.M)
    assert m, prop
    vals = m.group(2).split()
    if m.group(1) == "peratomtypepair":
        vals = vals[1:]
    return [float(v) for v in vals]


def test_every_case_parameter_reaches_the_deck(smoke_case):
    case = smoke_case
    p = deck.deck_params(case, POINT, seed=3)
    text = deck.render_deck(p)
    # the 8 factors, parsed back from the property/global fixes
    assert _fix_values(text, "youngsModulus") == [14.5e6, case.wall.youngs_modulus]
    assert _fix_values(text, "poissonsRatio") == [0.27, case.wall.poisson]
    assert _fix_values(text, "coefficientRestitution") == [0.211, 0.345, 0.345, 0.345]
    assert _fix_values(text, "coefficientFriction") == [0.321, 0.432, 0.432, 0.432]
    # rolling friction: EDEM's D and G times the case's lever conversion (rkbcal.rolling)
    k = case.rolling_scale
    assert _fix_values(text, "coefficientRollingFriction") == pytest.approx(
        [0.0456 * k.pp, 0.0789 * k.pw, 0.0789 * k.pw, 0.0789 * k.pw], rel=1e-15
    )
    # contact model, on the pair style and on both walls
    assert re.search(r"^pair_style\s+gran model hertz tangential history rolling_friction epsd2$", text, re.M)
    assert len(re.findall(r"wall/gran model hertz tangential history rolling_friction epsd2", text)) == 2
    # every bean enters at a random orientation, and the keyword precedes region (LIGGGHTS insists)
    assert re.search(r"^fix\s+ins all insert/rate/region .* orientation random region fillzone", text, re.M)
    # process and numerics
    dt = float(re.search(r"^timestep\s+(\S+)", text, re.M).group(1))
    assert dt == pytest.approx(0.14 * case.rayleigh_time(case.point(POINT)), rel=1e-12)
    assert re.search(rf"move/mesh mesh cyl linear 0.0 0.0 {case.process.lift_speed!r}", text)
    assert f"v_ketot<{case.process.ke_threshold!r}" in text
    assert f"nparticles {case.process.bean_count} " in text
    assert f"density constant {case.bean.density!r}" in text
    assert f"neighbor        {case.numerics.skin!r} bin" in text
    # seeds: distinct primes above 10000
    seeds = [int(s) for s in re.findall(r"(?:multisphere|discrete|seed) (\d{5,})", text)]
    assert len(set(seeds)) == 3 and all(s > 10000 for s in seeds)
    assert not re.search(r"\{\{|\}\}|\{%", text)
    # hold: ceil(hold_time / check_interval) consecutive checks
    assert f'>= {math.ceil(case.process.hold_time / case.process.check_interval)}"' in text


def test_rolling_model_cdt_and_fixed_moment(smoke_case):
    case = smoke_case.with_overrides({"contact.rolling_model": "cdt", "process.measurement_moment": 5.0})
    text = deck.render_deck(deck.deck_params(case, {}, 0))
    assert "rolling_friction cdt" in text and "rolling_friction epsd2" not in text

    steps = round(5.0 / case.timestep(case.defaults()))
    assert f"variable        moment equal step>={steps}" in text
    assert "variable reason string fixed_moment" in text


def test_edem_convention_converts_rolling_friction_for_the_deck():
    from rkbcal.case import load_case

    case = load_case(deck.TEMPLATE_DIR.parent / "cases" / "rkb.toml")
    k = case.rolling_scale
    assert (k.convention, k.lever) == ("edem", "centre_of_mass") and k.pp == pytest.approx(2 * k.pw)
    text = deck.render_deck(deck.deck_params(case, POINT, seed=0))
    assert _fix_values(text, "coefficientRollingFriction") == pytest.approx(
        [0.0456 * k.pp, 0.0789 * k.pw, 0.0789 * k.pw, 0.0789 * k.pw], rel=1e-15
    )


def test_seeds_give_distinct_primes():
    from rkbcal.run.deck import seed_primes

    seen = set()
    for s in range(300):
        primes = seed_primes(s)
        assert all(p > 10000 and all(p % d for d in range(2, int(p**0.5) + 1)) for p in primes)
        assert not seen & set(primes)
        seen |= set(primes)


def test_strict_undefined_catches_a_missing_value(smoke_case):
    with pytest.raises(jinja2.UndefinedError):
        deck.render_template_text("timestep {{ timestep }}\nskin {{ skni }}", {"timestep": 1e-5})
    # and the real template with one value removed
    p = deck.deck_params(smoke_case, {}, 0)
    values = {f.name: getattr(p, f.name) for f in dataclasses.fields(p)}
    values["box"] = dataclasses.asdict(p.box)
    del values["lift_speed"]
    env = deck._env()
    with pytest.raises(jinja2.UndefinedError, match="lift_speed"):
        env.get_template(deck.DECK_TEMPLATE).render(**values)


def test_deck_params_refuse_untyped_values(smoke_case):
    p = deck.deck_params(smoke_case, {}, 0)
    with pytest.raises(TypeError):
        dataclasses.replace(p, rolling_model="epsd2; shell rm -rf /")
    with pytest.raises(TypeError):
        dataclasses.replace(p, timestep=float("nan"))


def test_cylinder_stl_inner_diameter_is_exact(tmp_path, smoke_case):
    path = tmp_path / "cyl.stl"
    path.write_text(geometry.cylinder_stl(smoke_case))
    mesh = meshio.read(path)
    tri = mesh.cells_dict["triangle"]
    pts = mesh.points
    g = smoke_case.geometry
    assert len(tri) == 2 * g.wall_segments * g.wall_rings
    assert pts[:, 2].min() == pytest.approx(0) and pts[:, 2].max() == pytest.approx(g.cylinder_height)
    # distance from the axis to each facet's plane = inner radius
    a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    dist = np.abs(np.einsum("ij,ij->i", n, a))
    assert np.allclose(dist, g.cylinder_diameter / 2, rtol=1e-6)


def test_floor_mesh_is_closed_square(tmp_path, smoke_case):
    case = smoke_case.with_overrides({"geometry.floor": "mesh"})
    path = tmp_path / "floor.stl"
    path.write_text(geometry.floor_stl(case))
    mesh = meshio.read(path)
    pts = mesh.points
    assert np.allclose(pts[:, 2], 0.0)
    area = (
        0.5
        * np.linalg.norm(
            np.cross(
                pts[mesh.cells_dict["triangle"][:, 1]] - pts[mesh.cells_dict["triangle"][:, 0]],
                pts[mesh.cells_dict["triangle"][:, 2]] - pts[mesh.cells_dict["triangle"][:, 0]],
            ),
            axis=1,
        ).sum()
    )
    half = geometry.layout(case).floor_radius * 0.999
    assert area == pytest.approx((2 * half) ** 2)
    text = deck.render_deck(deck.deck_params(case, {}, 0))
    assert "meshes cyl floormesh" in text and "zplane" not in text


def test_box_holds_the_lifted_cylinder_and_the_pile(smoke_case):
    lay = geometry.layout(smoke_case)
    assert lay.box.zhi > smoke_case.geometry.cylinder_height + lay.lift_travel
    assert lay.lift_travel > lay.fill_height
    assert lay.box.xhi >= geometry.pile_radius_estimate(smoke_case)
    assert 0 < lay.insert_radius < smoke_case.geometry.cylinder_diameter / 2
