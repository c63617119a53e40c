"""Tests for rkbcal.pile: dump reading, repose angle of synthetic piles, traced boundaries."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pandas as pd
import pytest

from rkbcal.errors import InputError
from rkbcal.pile import boundary_angle, read_dump, read_dumps, repose_angle

R_SPHERE = 2.825e-3  # m, bean clump sphere radius
V_SPHERE = 4.0 / 3.0 * math.pi * R_SPHERE**3
BASE = 0.127  # m, footprint radius of the piles seen in LIGGGHTS runs
PLATEAU = 0.04  # m, radius of their flat top


# ------------------------------------------------------------------ synthetic piles


def make_pile(
    angle,
    *,
    angle_right=None,
    plateau=0.0,
    base=BASE,
    noise=0.5e-3,
    n_strays=10,
    seed=0,
    solid_fraction=0.6,
):
    """Spheres filling a (possibly truncated, possibly asymmetric) cone on z = 0.

    The surface ``h(x, y)`` is where sphere tops reach: flat to ``plateau``, then
    falling at ``angle`` (for x < 0) / ``angle_right`` (x > 0) to the floor at
    ``base`` on the steeper side. Interior: random centres at the given number
    density with z uniform below the surface and resting on or above the floor.
    Surface: one close layer resting on it (a jittered lattice, so no patch is
    bare), as the free surface of a settled pile is. Gaussian noise on every
    coordinate, then ``n_strays`` spheres far out on the floor.
    """
    rng = np.random.default_rng(seed)
    tan_l = math.tan(math.radians(angle))
    tan_r = math.tan(math.radians(angle if angle_right is None else angle_right))
    height = (base - plateau) * max(tan_l, tan_r)

    def surface(x, y):
        tan = np.where(x < 0, tan_l, tan_r)
        return height - tan * np.maximum(np.hypot(x, y) - plateau, 0.0)

    ext = 2.0 * base
    n = rng.poisson(solid_fraction / V_SPHERE * (2 * ext) ** 2 * height)
    x, y = rng.uniform(-ext, ext, n), rng.uniform(-ext, ext, n)
    z = rng.uniform(R_SPHERE, height, n)
    inside = z + R_SPHERE <= surface(x, y)
    interior = np.column_stack([x[inside], y[inside], z[inside]])

    step = 0.9 * 2 * R_SPHERE
    gx, gy = np.meshgrid(np.arange(-ext, ext, step), np.arange(-ext, ext, step))
    x = gx.ravel() + rng.uniform(-step / 2, step / 2, gx.size)
    y = gy.ravel() + rng.uniform(-step / 2, step / 2, gx.size)
    h = surface(x, y)
    on = h >= 2 * R_SPHERE
    skin = np.column_stack([x[on], y[on], h[on] - R_SPHERE])

    pts = np.vstack([interior, skin])
    pts += rng.normal(0.0, noise, pts.shape)
    phi = rng.uniform(0, 2 * math.pi, n_strays)
    rho = rng.uniform(1.6 * base, 2.2 * base, n_strays)
    strays = np.column_stack([rho * np.cos(phi), rho * np.sin(phi), np.full(n_strays, R_SPHERE)])
    pts = np.vstack([pts, strays])
    return pd.DataFrame({"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2], "radius": R_SPHERE})


def bean(center, direction, mol):
    """A 7-sphere bean clump, 15.9 mm long, lying along ``direction``."""
    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    offsets = np.linspace(-1, 1, 7)[:, None] * (15.9e-3 / 2 - R_SPHERE) * direction
    c = np.asarray(center, float) + offsets
    return pd.DataFrame({"x": c[:, 0], "y": c[:, 1], "z": c[:, 2], "radius": R_SPHERE, "mol": mol})


# ---------------------------------------------------------------------- repose angle


@pytest.mark.parametrize("angle", [20.0, 30.0, 40.0])
def test_full_cone_angle(angle):
    pile = make_pile(angle, seed=0)
    res = repose_angle(pile)
    assert res.mean == pytest.approx(angle, abs=0.3)
    assert res.radial == pytest.approx(angle, abs=0.3)
    assert res.left == pytest.approx(angle, abs=0.5)
    assert res.right == pytest.approx(angle, abs=0.5)
    # 180 views by default (pile.DEFAULT_VIEWS), 1° apart, two flanks each
    assert len(res.flanks) == 360 and {f.view for f in res.flanks} == {1.0 * k for k in range(180)}
    assert res.quality == "good" and res.n_skipped == 0
    assert res.r2 > 0.98 and res.radial_r2 > 0.98
    # all 10 far strays dropped, next to nothing of the pile
    assert 10 <= res.n_strays <= 20
    assert res.n_spheres + res.n_strays == len(pile)
    height = BASE * math.tan(math.radians(angle))
    assert res.apex_height == pytest.approx(height, abs=3e-3)
    assert math.hypot(*res.axis) < 3e-3
    assert res.plateau_radius < 0.015  # a sharp cone has no flat top


@pytest.mark.parametrize("angle", [20.0, 30.0, 40.0])
def test_truncated_cone_angle(angle):
    res = repose_angle(make_pile(angle, plateau=PLATEAU, seed=0))
    assert res.mean == pytest.approx(angle, abs=0.3)
    assert res.radial == pytest.approx(angle, abs=0.3)
    assert res.plateau_radius == pytest.approx(PLATEAU, abs=5e-3)
    # one flank fit of 8-10 points scatters (0.5 mm noise); 180 of them: nearly all within 1.5°
    near = [abs(f.angle - angle) < 1.5 and abs(f.plateau_radius - PLATEAU) < 8e-3 for f in res.flanks]
    assert np.mean(near) > 0.95


@pytest.mark.parametrize("plateau", [0.0, PLATEAU])
def test_no_bias_over_many_piles(plateau):
    # One pile is one draw: with 0.5 mm noise the 8 flank fits of a pile this
    # size scatter by ~0.45° each, the pile mean by ~0.15°. Over several piles
    # the extractor must be unbiased and never far off.
    for angle in (20.0, 30.0, 40.0):
        errors = []
        for seed in range(1, 6):
            res = repose_angle(make_pile(angle, plateau=plateau, seed=seed, n_strays=0))
            errors.append((res.mean - angle, res.radial - angle))
        errors = np.array(errors)
        assert np.all(np.abs(errors.mean(axis=0)) < 0.2), (angle, errors)
        assert np.all(np.abs(errors) < 0.5), (angle, errors)


def test_truncated_cone_plateau_excluded_even_with_band_to_the_top():
    # With the band reaching the apex a band-only extractor fits the flat top too
    # and reads far too low; the plateau rule must keep it out.
    angle = 30.0
    res = repose_angle(make_pile(angle, plateau=PLATEAU, seed=3), band=(0.15, 1.0))
    assert res.mean == pytest.approx(angle, abs=0.4)
    assert res.radial == pytest.approx(angle, abs=0.4)
    assert res.fit_heights[1] == pytest.approx(res.apex_height)


def test_asymmetric_pile_left_and_right_differ():
    res = repose_angle(make_pile(25.0, angle_right=35.0, seed=4))
    view0 = {f.side: f for f in res.flanks if f.view == 0.0}
    assert view0["left"].angle == pytest.approx(25.0, abs=0.5)
    assert view0["right"].angle == pytest.approx(35.0, abs=0.5)
    # seen at 90° the ridge line through the axis lies on the 25° side only
    view90 = [f.angle for f in res.flanks if f.view == 90.0]
    assert view90 == pytest.approx([25.0, 25.0], abs=1.0)
    assert res.right > res.left


def test_bin_width_and_views_barely_matter():
    pile = make_pile(30.0, plateau=PLATEAU, seed=5)
    for kwargs in ({"bin_width": 4e-3}, {"bin_width": 8e-3}, {"n_views": 8}):
        res = repose_angle(pile, **kwargs)
        assert res.mean == pytest.approx(30.0, abs=0.4), kwargs
        assert res.radial == pytest.approx(30.0, abs=0.4), kwargs
    assert len(repose_angle(pile, n_views=8).flanks) == 16


def test_floor_offset():
    pile = make_pile(30.0, seed=6)
    lifted = pile.assign(z=pile["z"] + 0.05)
    a, b = repose_angle(pile), repose_angle(lifted, floor_z=0.05)
    assert b.mean == pytest.approx(a.mean, abs=1e-9)
    assert b.apex_height == pytest.approx(a.apex_height, abs=1e-12)


def test_stray_clumps_dropped_as_whole_beans():
    pile = make_pile(30.0, seed=7, n_strays=0).assign(mol=0)  # mol 0: no clump
    loose_bean = bean((0.25, 0.0, R_SPHERE), (0, 1, 0), mol=1)
    # a bean standing on end far out: its top sphere is 10 mm from the floor
    # sphere, linked only through the clump
    standing = bean((-0.2, -0.15, 0.0), (0, 0, 1), mol=2)
    standing["z"] += 15.9e-3 / 2
    lone_sphere = pd.DataFrame({"x": [0.0], "y": [0.3], "z": [R_SPHERE], "radius": [R_SPHERE], "mol": [0]})
    res = repose_angle(pd.concat([pile, loose_bean, standing, lone_sphere], ignore_index=True))
    base = repose_angle(pile)
    assert res.n_strays - base.n_strays == 7 + 7 + 1
    assert res.mean == pytest.approx(base.mean, abs=1e-9)


def test_too_few_spheres():
    tiny = make_pile(30.0, base=0.01, n_strays=0, seed=8)
    with pytest.raises(InputError, match="too few"):
        repose_angle(tiny)
    with pytest.raises(InputError, match="radius"):
        repose_angle(make_pile(30.0, seed=8).drop(columns="radius"))


def test_to_dict_is_plain_json():
    res = repose_angle(make_pile(30.0, plateau=PLATEAU, seed=9))
    text = json.dumps(res.to_dict())
    data = json.loads(text)
    assert data["mean"] == pytest.approx(res.mean)
    # the per-view table: one row per view, columns as lists (compact: a few kB for 90 views)
    table = data["flanks"]
    assert set(table) == {
        "view",
        *(f"{s}{c}" for s in ("left", "right") for c in ("", "_r2", "_n", "_plateau", "_whole")),
    }
    assert len(table["view"]) == 180 and len(text) < 40_000
    assert table["left"][0] == pytest.approx(res.left, abs=1e-4)
    assert data["quality"] == "good" and data["axis"] == pytest.approx(list(res.axis))


# ----------------------------------------------------------------------------- dumps

COLUMNS = "id type mol x y z vx vy vz radius"


def dump_text(frame: pd.DataFrame, timestep: int) -> str:
    lines = [
        "ITEM: TIMESTEP",
        str(timestep),
        "ITEM: NUMBER OF ATOMS",
        str(len(frame)),
        "ITEM: BOX BOUNDS ff ff ff",
        "-0.3 0.3",
        "-0.3 0.3",
        "-0.001 0.3",
        f"ITEM: ATOMS {COLUMNS}",
    ]
    for row in frame.itertuples(index=False):
        lines.append(f"{row.id} 1 {row.mol} {row.x:.9g} {row.y:.9g} {row.z:.9g} 0 0 -0.001 {row.radius:.9g}")
    return "\n".join(lines) + "\n"


def atoms_frame(n: int, seed: int = 0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    return pd.DataFrame(
        {
            "id": np.arange(1, n + 1),
            "mol": np.arange(n) // 7 + 1,
            "x": rng.uniform(-0.1, 0.1, n),
            "y": rng.uniform(-0.1, 0.1, n),
            "z": rng.uniform(0, 0.05, n),
            "radius": R_SPHERE,
        }
    )


def test_dump_round_trip(tmp_path):
    first, last = atoms_frame(70, seed=1), atoms_frame(70, seed=2)
    path = tmp_path / "dump.pile"
    path.write_text(dump_text(first, 500) + dump_text(last, 1000))
    dump = read_dump(path)
    assert dump.timestep == 1000
    assert dump.box == ((-0.3, 0.3), (-0.3, 0.3), (-0.001, 0.3))
    assert list(dump.atoms.columns) == COLUMNS.split()
    assert dump.atoms["id"].dtype == np.int64 and dump.atoms["mol"].dtype == np.int64
    assert dump.n_atoms == 70
    np.testing.assert_allclose(dump.atoms[["x", "y", "z"]].to_numpy(), last[["x", "y", "z"]].to_numpy(), rtol=1e-8)
    assert dump.atoms["mol"].tolist() == last["mol"].tolist()
    assert dump.atoms["vz"].iloc[0] == pytest.approx(-0.001)
    assert [d.timestep for d in read_dumps(path)] == [500, 1000]


def test_dump_last_snapshot_cut_falls_back_to_previous(tmp_path):
    path = tmp_path / "dump.pile"
    text = dump_text(atoms_frame(70, seed=1), 500) + dump_text(atoms_frame(70, seed=2), 1000)
    path.write_text(text[: len(text) - 400])  # the run died while writing step 1000
    assert read_dump(path).timestep == 500
    assert [d.timestep for d in read_dumps(path)] == [500]


def test_dump_cut_in_header_falls_back_but_corruption_raises(tmp_path):
    path = tmp_path / "dump.pile"
    good = dump_text(atoms_frame(14, seed=1), 500)
    path.write_text(good + "ITEM: TIMESTEP\n1000\nITEM: NUMBER OF ATOMS\n")
    assert read_dump(path).timestep == 500
    # more rows than announced is not a cut file: it is corrupt
    lines = good.splitlines()
    lines[3] = "13"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match="14 atom rows but NUMBER OF ATOMS says 13"):
        read_dump(path)
    # a broken snapshot before the last is corruption too, not a cut
    cut = dump_text(atoms_frame(14, seed=2), 1000).splitlines()[:15]
    path.write_text("\n".join(cut) + "\n" + good)
    with pytest.raises(InputError, match="truncated snapshot at timestep 1000: 6 of 14 atom rows"):
        read_dump(path)


def test_truncated_dump_names_file(tmp_path):
    path = tmp_path / "dump.final"
    lines = dump_text(atoms_frame(700), 500).splitlines()
    path.write_text("\n".join(lines[: 9 + 612]) + "\n")  # header is 9 lines
    with pytest.raises(InputError) as err:
        read_dump(path)
    msg = str(err.value)
    assert str(path) in msg and "\n" not in msg
    assert "truncated snapshot at timestep 500: 612 of 700 atom rows" in msg


def test_dump_cut_mid_row(tmp_path):
    path = tmp_path / "dump.final"
    text = dump_text(atoms_frame(20), 42)
    path.write_text(text[:-25])  # the last row loses its tail
    with pytest.raises(InputError, match=r"truncated snapshot at timestep 42: last atom row"):
        read_dump(path)


def test_empty_and_missing_dump(tmp_path):
    empty = tmp_path / "empty.dump"
    empty.write_text("")
    with pytest.raises(InputError, match=r"empty\.dump: empty file"):
        read_dump(empty)
    with pytest.raises(InputError, match=r"nope\.dump: no such file"):
        read_dump(tmp_path / "nope.dump")


def test_dump_non_numeric_cell(tmp_path):
    path = tmp_path / "bad.dump"
    lines = dump_text(atoms_frame(20), 7).splitlines()
    fields = lines[9 + 4].split()
    fields[5] = "0.0x1"  # z of the 5th atom
    lines[9 + 4] = " ".join(fields)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as err:
        read_dump(path)
    msg = str(err.value)
    assert "bad.dump" in msg and "line 14" in msg and "z" in msg and "'0.0x1'" in msg


def test_dump_missing_columns_and_headers(tmp_path):
    path = tmp_path / "nopos.dump"
    text = dump_text(atoms_frame(5), 7)
    lines = [" ".join(line.split()[:-1]) if i >= 9 else line for i, line in enumerate(text.splitlines())]
    lines[8] = "ITEM: ATOMS id type mol x y z vx vy vz"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"nopos\.dump: .*lacks column\(s\) radius"):
        read_dump(path)

    path = tmp_path / "noatoms.dump"
    path.write_text("ITEM: TIMESTEP\n7\nITEM: NUMBER OF ATOMS\n5\nITEM: BOX BOUNDS ff ff ff\n0 1\n0 1\n0 1\n")
    with pytest.raises(InputError, match=r"noatoms\.dump: .*no 'ITEM: ATOMS' header"):
        read_dump(path)

    path = tmp_path / "text.dump"
    path.write_text("hello\nworld\n")
    with pytest.raises(InputError, match=r"text\.dump: no 'ITEM: TIMESTEP' header"):
        read_dump(path)


def test_dump_read_is_fast_and_feeds_repose_angle(tmp_path):
    pile = make_pile(40.0, seed=10)
    n = len(pile)
    pile = pile.assign(id=np.arange(1, n + 1), mol=np.arange(n) + 1)
    path = tmp_path / "dump.final"
    path.write_text(dump_text(pile, 250000))
    t0 = time.perf_counter()
    dump = read_dump(path)
    elapsed = time.perf_counter() - t0
    assert dump.n_atoms == n > 10000
    assert elapsed < 2.0  # bulk parsing; per-line Python would be far slower
    assert repose_angle(dump.atoms).mean == pytest.approx(repose_angle(pile).mean, abs=1e-6)


# -------------------------------------------------------------------- boundary angle


def traced_boundary(seed=0, n=30):
    """Left on y = tan 22° (x + 100), right on y = -tan 23° (x - 100), 0.2 px noise."""
    rng = np.random.default_rng(seed)
    xl = np.linspace(-100, -20, n)
    xr = np.linspace(20, 100, n)
    yl = math.tan(math.radians(22)) * (xl + 100) + rng.normal(0, 0.2, n)
    yr = -math.tan(math.radians(23)) * (xr - 100) + rng.normal(0, 0.2, n)
    return xl, yl, xr, yr


def test_boundary_angle_long_form(tmp_path):
    xl, yl, xr, yr = traced_boundary()
    frame = pd.DataFrame(
        {"side": ["left"] * len(xl) + ["right"] * len(xr), "x": np.r_[xl, xr], "y": np.r_[yl, yr]}
    ).sample(frac=1.0, random_state=1)  # order must not matter
    path = tmp_path / "trace.csv"
    frame.to_csv(path, index=False)
    res = boundary_angle(path)
    assert res.left == pytest.approx(22.0, abs=0.1)
    assert res.right == pytest.approx(23.0, abs=0.1)
    assert res.mean == pytest.approx(22.5, abs=0.1)
    assert res.left_r2 > 0.99 and res.right_r2 > 0.99
    # band rule: 15-85 % of the apex height above the toe keeps the middle 70 % of each side
    assert (res.n_left, res.n_right) == (21, 20)  # right apex 34.0 above the toe, left 32.3: 70 % of 34
    assert res.whole_left == pytest.approx(22.0, abs=0.1) and res.whole_right == pytest.approx(23.0, abs=0.1)
    assert json.loads(json.dumps(res.to_dict()))["mean"] == pytest.approx(res.mean)


def test_boundary_angle_wide_form_uneven_sides(tmp_path):
    xl, yl, xr, yr = traced_boundary(seed=2)
    frame = pd.DataFrame({"left_x": xl, "left_y": yl, "right_x": xr, "right_y": yr}).astype(object)
    frame.loc[25:, ["right_x", "right_y"]] = ""  # right side traced with fewer points
    path = tmp_path / "wide.csv"
    frame.to_csv(path, index=False)
    res = boundary_angle(path)
    # right traced over its upper 25 points only: the band (toe = lowest point of both sides) keeps 21 / 20
    assert (res.n_left, res.n_right) == (21, 20)  # right apex 34.0 above the toe, left 32.3: 70 % of 34
    assert res.left == pytest.approx(22.0, abs=0.1)
    assert res.right == pytest.approx(23.0, abs=0.1)


def test_boundary_angle_bad_csv(tmp_path):
    path = tmp_path / "trace.csv"
    path.write_text("side,x\nleft,1\nleft,2\nright,3\nright,4\n")
    with pytest.raises(InputError, match=r"trace\.csv: y: missing column 'y'"):
        boundary_angle(path)

    path.write_text("side,x,y\nleft,0,0\n\nleft,1,abc\nright,3,1\nright,4,0\n")
    with pytest.raises(InputError) as err:
        boundary_angle(path)
    msg = str(err.value)
    assert "trace.csv" in msg and "y:" in msg and "line 4" in msg and "'abc'" in msg  # blank line counted

    path.write_text("side,x,y\nleft,0,0\nleft,1,1\nright,3,1\n")
    with pytest.raises(InputError, match="fewer than 2 points on the right side"):
        boundary_angle(path)

    path.write_text("side,x,y\nleft,0,0\nup,1,1\nright,3,1\nright,4,0\n")
    with pytest.raises(InputError, match=r"side: line 3: side must be 'left' or 'right'"):
        boundary_angle(path)

    path.write_text("")
    with pytest.raises(InputError, match="empty file"):
        boundary_angle(path)
    with pytest.raises(InputError, match="no such file"):
        boundary_angle(tmp_path / "missing.csv")


# ------------------------------------------------- issue 12: summary, quality, rotation, clumps


def test_left_right_are_the_0_degree_view_and_steep_gentle_the_sides():
    # 20° towards -x, 30° towards +x: the 0° view sees both flanks; steep/gentle point there
    res = repose_angle(make_pile(20.0, angle_right=30.0, seed=11))
    assert res.left == pytest.approx(20.0, abs=0.6) and res.right == pytest.approx(30.0, abs=0.6)
    assert res.steep == pytest.approx(30.0, abs=0.8) and res.gentle == pytest.approx(20.0, abs=0.8)
    assert min(res.steep_azimuth, 360 - res.steep_azimuth) <= 25.0  # +x
    assert 90.0 < res.gentle_azimuth < 270.0  # the -x half
    # the paper's whole-side fit includes the toe and the apex: near, not equal
    assert abs(res.whole_left - 20.0) < 2.0 and abs(res.whole_right - 30.0) < 2.0


def test_small_pile_is_poor_quality():
    # a 27° pile of 40 mm radius: a few envelope points per flank; it must say so
    res = repose_angle(make_pile(27.0, base=0.04, n_strays=0, seed=12))
    assert res.quality.startswith("poor:")  # today: R² 0.72 (finer bins give it 6+ points per flank)
    assert repose_angle(make_pile(27.0, seed=12)).quality == "good"


def test_quality_rule_names_each_figure():
    from rkbcal.pile import quality

    assert quality(10, 0.95, 2.0) == "good"
    q = quality(4.5, 0.64, 6.0, 0.2)
    assert q.startswith("poor: ") and q.count(";") == 3
    assert "4.5 points per flank" in q and "R² 0.64" in q


def test_turning_a_pile_barely_moves_the_angle():
    # turning about the axis within one view spacing (2°) changes which spheres fall in
    # which bin; with 180 views that noise averages out (docs/estimator.md: sd 0.02° real piles)
    pile = make_pile(30.0, plateau=PLATEAU, seed=13, n_strays=0)
    reads = []
    for turn in (0.0, 0.5, 1.0, 1.5):
        c, s = math.cos(math.radians(turn)), math.sin(math.radians(turn))
        reads.append(repose_angle(pile.assign(x=c * pile.x - s * pile.y, y=s * pile.x + c * pile.y)).mean)
    assert np.std(reads, ddof=1) < 0.05, reads


def test_clump_table_matches_the_case():
    from rkbcal.case import load_case
    from rkbcal.synthetic import TABLE1_MM

    spheres = load_case("cases/rkb.toml").bean.spheres
    np.testing.assert_allclose(np.asarray(TABLE1_MM), np.asarray(spheres) * 1e3, rtol=1e-9)


# Issue 12 item 2 (docs/estimator.md "Bias on synthetic clump piles"): single piles within 0.2°
# on configurations whose bound the 16-seed table shows met with a per-pile sd <= 0.1° at
# synthetic.RADIUS (so one pile is a meaningful check). 2 seeds each, to stay within seconds.
# The bound over 16 seeds is the benchmark's (bench/bench_estimator.py bias), not a test.
@pytest.mark.parametrize(
    "kind, angle",
    [("sharp", 30.0), ("off-axis", 30.0), ("unequal", 30.0), ("sharp", 45.0), ("truncated", 45.0), ("round", 45.0)],
)
def test_clump_piles_read_near_their_slope(kind, angle):
    # dense random-sequential packing of Table 1 clumps under a cone of known slope; the true
    # value of `mean` is the mean of the generating surface's own flank angles over the same
    # views (rkbcal/synthetic.py true_flank_angles; not (a+b)/2 on an unequal cone)
    from rkbcal import pile, synthetic

    # the section views (view_slab): the default photograph silhouette reads cones 0.2-0.3° flat (docs)
    slab = pile.SECTION_VIEW_DIAMETERS
    cone = synthetic.Cone(**synthetic.pile_types(angle)[kind])
    truth = synthetic.true_flank_angles(cone, pile.DEFAULT_VIEWS, slab * 2 * R_SPHERE)
    for seed in (0, 1):
        res = repose_angle(synthetic.deposit_kind(kind, cone, seed), view_slab=slab)
        true_mean = np.mean([truth[(f.view, f.side)] for f in res.flanks])
        assert res.mean == pytest.approx(true_mean, abs=0.2), (kind, angle, seed)
        if kind == "unequal":
            # one flank of one view: per-pile sd 0.2-0.35° (docs), so a single pile is checked
            # at 3 sd; the comparison is with the true slope of that same flank
            assert truth[(0.0, "left")] == pytest.approx(30.0) and truth[(0.0, "right")] == pytest.approx(38.0)
            assert res.left == pytest.approx(truth[(0.0, "left")], abs=0.8)
            assert res.right == pytest.approx(truth[(0.0, "right")], abs=0.8)
        if kind in ("off-axis", "unequal"):
            # the apex, not the origin, nor the centre of the top (10-15 mm towards the gentle side of an
            # unequal pile, which biased `mean` by -0.20 ± 0.05° before pile._apex_axis): 0.4-1.7 mm here
            assert math.hypot(res.axis[0] - cone.x0, res.axis[1] - cone.y0) < 3e-3


def test_true_flank_angles_of_an_unequal_cone():
    # the photograph's silhouette of a flank can come from the other, gentler half:
    # slope min(tan own, tan other / |sin v|); the slab (section) flank is the own half's
    from rkbcal import synthetic

    cone = synthetic.Cone(angle_left=20.0, angle_right=30.0, base=0.1)
    sil = synthetic.true_flank_angles(cone, 8)
    sec = synthetic.true_flank_angles(cone, 8, slab=0.01)
    tl, tr = math.tan(math.radians(20.0)), math.tan(math.radians(30.0))
    for (v, side), a in sil.items():
        sv, cv = abs(math.sin(math.radians(v))), math.cos(math.radians(v))
        own, other = (tl, tr) if (side == "left") == (cv >= 0) else (tr, tl)
        assert a == pytest.approx(math.degrees(math.atan(min(own, other / sv) if sv else own)), abs=0.1)  # grid
    assert sec[(0.0, "left")] == pytest.approx(20.0) and sec[(0.0, "right")] == pytest.approx(30.0)
    assert np.mean(list(sil.values())) < 24.0 < np.mean(list(sec.values()))


def test_angle_command_reads_section_views_on_request(tmp_path):
    # `rkbcal angle --section`: the surface's own slope (sharp 30°, R = 0.19 m: +0.00 ± 0.05° over
    # 8 piles, docs/estimator.md) against the photograph's silhouette (-0.28 ± 0.05°)
    from click.testing import CliRunner

    from rkbcal import synthetic
    from rkbcal.cli import main

    atoms = synthetic.deposit(synthetic.Cone(**synthetic.pile_types(30.0)["sharp"]), seed=0)
    dump = tmp_path / "pile.dump"
    dump.write_text(dump_text(atoms.assign(id=np.arange(1, len(atoms) + 1)), 0))
    read = {}
    for flag in ((), ("--section",)):
        res = CliRunner().invoke(main, ["angle", str(dump), "--json", *flag])
        assert res.exit_code == 0, res.output
        read[bool(flag)] = json.loads(res.output)["mean"]
    assert read[True] == pytest.approx(30.0, abs=0.2)
    assert read[False] < read[True] - 0.1
    res = CliRunner().invoke(main, ["angle", "--boundary", str(dump), "--section"])
    assert res.exit_code == 2 and "--section" in res.output
