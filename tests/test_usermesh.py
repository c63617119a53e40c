"""A user's own tube and floor (geometry.cylinder_mesh / floor_mesh): read with meshio, checked,
written into the job as the STL the deck loads. Small meshes made here with meshio; no engine."""

from __future__ import annotations

import math
import re
import warnings
from pathlib import Path

import meshio
import numpy as np
import pytest
from click.testing import CliRunner

from rkbcal.case import load_case
from rkbcal.cli import main
from rkbcal.errors import InputError
from rkbcal.experiments import rcm
from rkbcal.run import deck, geometry, jobs
from rkbcal.run.workdir import init_workdir

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "cases" / "smoke.toml"
GEOMETRY = re.compile(r"^\[geometry\]\n(?:(?!\[).*\n)*", re.M)


def tube_mesh(path, *, diameter=0.050, height=0.080, segments=48, scale=1.0, quads=False, cap=False):
    """An open polygonal tube around z from z = 0, its facets at diameter / 2, in units of 1 / scale m."""
    tri = geometry.cylinder_triangles(diameter, height, segments, 1) / scale
    points = tri.reshape(-1, 3)
    cells = [("triangle", np.arange(len(points)).reshape(-1, 3))]
    if quads:  # the same points, as quads
        cells = [("quad", np.arange(len(points))[: len(points) // 6 * 4].reshape(-1, 4))]
    if cap:
        r = 0.5 * diameter / scale
        points = np.vstack([points, [[0, 0, 0], [r, 0, 0], [0, r, 0]]])
        cells.append(("triangle", np.array([[len(points) - 3, len(points) - 2, len(points) - 1]])))
    meshio.write_points_cells(str(path), points, cells)
    return path


def floor_mesh(path, *, half=0.2, z=0.0, scale=1.0):
    tri = geometry.floor_triangles(half, z) / scale
    binary = {"binary": True} if str(path).endswith(".stl") else {}  # a binary STL, as CAD tools export
    meshio.write_points_cells(str(path), tri.reshape(-1, 3), [("triangle", np.arange(6).reshape(-1, 3))], **binary)
    return path


def mesh_case(tmp_path, name="case.toml", **fields):
    """smoke.toml with [geometry] replaced by `fields` (TOML values as text)."""
    text = SMOKE.read_text()
    body = "".join(f"{k} = {v}\n" for k, v in fields.items())
    path = tmp_path / name
    path.write_text(GEOMETRY.sub("[geometry]\n" + body + "\n", text, count=1))
    return path


def cli(*args):
    with warnings.catch_warnings():
        warnings.simplefilter("default")
        return CliRunner().invoke(main, [str(a) for a in args])


def stl_triangles(text: str) -> np.ndarray:
    v = [[float(x) for x in m.split()] for m in re.findall(r"vertex (.*)", text)]
    return np.asarray(v).reshape(-1, 3, 3)


def test_obj_tube_and_stl_floor_reach_the_job(tmp_path):
    (tmp_path / "cad").mkdir()
    tube_mesh(tmp_path / "cad" / "tube.obj", diameter=0.052, height=0.085, scale=0.001)  # a CAD export in mm
    floor_mesh(tmp_path / "cad" / "floor.stl", half=0.150, scale=0.001)
    path = mesh_case(tmp_path, cylinder_mesh='"cad/tube.obj"', floor_mesh='"cad/floor.stl"', mesh_scale="0.001")
    case = load_case(path)
    g = case.geometry
    assert g.floor == "mesh"  # implied by floor_mesh
    assert g.cylinder_diameter == pytest.approx(0.052, rel=1e-9) and g.cylinder_height == pytest.approx(0.085)
    spec = jobs.job_spec(case, case.defaults(), 0)
    tube = stl_triangles(spec.files[deck.CYLINDER_FILE])
    assert tube.shape == (96, 3, 3)
    assert tube.reshape(-1, 3).min(axis=0)[2] == pytest.approx(0.0, abs=1e-12)
    assert tube.reshape(-1, 3).max(axis=0)[2] == pytest.approx(0.085)
    r = np.hypot(tube[..., 0], tube[..., 1])
    assert r.max() == pytest.approx(0.026 / math.cos(math.pi / 48), rel=1e-9)  # vertices on the outer circle
    floor = stl_triangles(spec.files[deck.FLOOR_FILE])
    assert floor.shape == (2, 3, 3) and np.abs(floor[..., 2]).max() == 0.0
    assert np.abs(floor[..., :2]).max() == pytest.approx(0.150)
    text = spec.files[rcm.DECK_NAME]
    assert "fix             floormesh all mesh/surface file floor.stl type 2" in text
    box = geometry.layout(case).box
    assert box.xhi >= 0.150 and box.zhi > 0.085
    # the job stands for the mesh: its file on record, a changed mesh is a new job
    assert spec.params["cylinder_mesh"]["file"] == "cad/tube.obj" and len(spec.params["cylinder_mesh"]["sha256"]) == 64
    assert spec.params["floor_mesh"]["triangles"] == 2
    tube_mesh(tmp_path / "cad" / "tube.obj", diameter=0.054, height=0.085, scale=0.001)
    other = jobs.job_spec(load_case(path), case.defaults(), 0)
    assert (
        other.job_id != spec.job_id
        and other.params["cylinder_mesh"]["sha256"] != spec.params["cylinder_mesh"]["sha256"]
    )
    # the work directory keeps a copy beside its case.toml, where W's case finds it
    w = init_workdir(tmp_path / "w", path)
    assert (tmp_path / "w" / "cad" / "tube.obj").read_bytes() == (tmp_path / "cad" / "tube.obj").read_bytes()
    assert jobs.job_spec(w, case.defaults(), 0).job_id == other.job_id


def test_builtin_geometry_unchanged(smoke_case):
    """No mesh named: the same STL text and no mesh entries in params (job ids of old runs stand)."""
    spec = jobs.job_spec(smoke_case, smoke_case.defaults(), 0)
    assert spec.files[deck.CYLINDER_FILE] == geometry.stl_text(
        "cylinder", geometry.cylinder_triangles(0.050, 0.080, 48, 1)
    )
    assert "cylinder_mesh" not in spec.params and "floor_mesh" not in spec.params


def test_check_prints_the_user_meshes(tmp_path):
    tube_mesh(tmp_path / "tube.stl")
    floor_mesh(tmp_path / "floor.obj")
    path = mesh_case(tmp_path, cylinder_mesh='"tube.stl"', floor_mesh='"floor.obj"', cylinder_diameter="0.050")
    res = cli("check", path)
    assert res.exit_code == 0, res.output + res.stderr
    assert "is valid" in res.output
    assert re.search(
        r"tube mesh: tube\.stl \(96 triangles, scale 1 m per unit, inner diameter 50 mm, height 80 mm", res.output
    ), res.output
    assert "floor mesh: floor.obj (2 triangles" in res.output


BAD = [
    # (what, make(tmp_path) -> geometry fields, words of the one line)
    ("missing", lambda t: {"cylinder_mesh": '"nope.stl"'}, ["geometry.cylinder_mesh", "'nope.stl'", "no such file"]),
    ("suffix", lambda t: {"cylinder_mesh": '"tube.step"'}, ["geometry.cylinder_mesh", ".stl or .obj"]),
    ("outside", lambda t: {"cylinder_mesh": '"../tube.stl"'}, ["geometry.cylinder_mesh", "case file's folder"]),
    (
        "garbage",
        lambda t: (t.joinpath("g.stl").write_text("solid x\nfacet nonsense\n"), {"cylinder_mesh": '"g.stl"'})[1],
        ["geometry.cylinder_mesh", "'g.stl'", "cannot be read as STL"],
    ),
    (
        "empty",
        lambda t: (t.joinpath("e.obj").write_text("# nothing\n"), {"floor_mesh": '"e.obj"'})[1],
        ["geometry.floor_mesh", "'e.obj'", "no faces"],
    ),
    (
        "quads",
        lambda t: (tube_mesh(t / "q.obj", quads=True), {"cylinder_mesh": '"q.obj"'})[1],
        ["geometry.cylinder_mesh", "quad", "triangles only"],
    ),
    (
        "capped",
        lambda t: (tube_mesh(t / "c.stl", cap=True), {"cylinder_mesh": '"c.stl"'})[1],
        ["geometry.cylinder_mesh", "covers the z axis"],
    ),
    (
        "in mm, no scale",
        lambda t: (tube_mesh(t / "mm.stl", scale=0.001), {"cylinder_mesh": '"mm.stl"'})[1],
        ["geometry.cylinder_mesh", "mesh_scale"],
    ),
    (
        "too narrow",
        lambda t: (tube_mesh(t / "n.stl", diameter=0.02), {"cylinder_mesh": '"n.stl"'})[1],
        ["geometry.cylinder_mesh", "inner diameter is 0.02 m", "twice the bean length"],
    ),
    (
        "off axis",
        lambda t: (
            meshio.write_points_cells(
                str(t / "o.stl"),
                (geometry.cylinder_triangles(0.05, 0.08, 48, 1) + [0.1, 0, 0]).reshape(-1, 3),
                [("triangle", np.arange(288).reshape(-1, 3))],
            ),
            {"cylinder_mesh": '"o.stl"'},
        )[1],
        ["geometry.cylinder_mesh", "centred on the z axis"],
    ),
    (
        "raised",
        lambda t: (
            meshio.write_points_cells(
                str(t / "r.stl"),
                (geometry.cylinder_triangles(0.05, 0.08, 48, 1) + [0, 0, 0.01]).reshape(-1, 3),
                [("triangle", np.arange(288).reshape(-1, 3))],
            ),
            {"cylinder_mesh": '"r.stl"'},
        )[1],
        ["geometry.cylinder_mesh", "lower rim is at z = 0.01 m"],
    ),
    (
        "diameter differs",
        lambda t: (tube_mesh(t / "d.stl"), {"cylinder_mesh": '"d.stl"', "cylinder_diameter": "0.06"})[1],
        ["geometry.cylinder_diameter", "0.06", "inner diameter of geometry.cylinder_mesh"],
    ),
    (
        "floor above the fill",
        lambda t: (floor_mesh(t / "f.stl", z=0.01), {"floor_mesh": '"f.stl"'})[1],
        ["geometry.floor_mesh", "'f.stl'", "top is at z = 0.01 m"],
    ),
    (
        "floor too small",
        lambda t: (floor_mesh(t / "s.stl", half=0.03), {"floor_mesh": '"s.stl"'})[1],
        ["geometry.floor_mesh", "reaches 0.03 m"],
    ),
    (
        "floor and plane",
        lambda t: (floor_mesh(t / "p.stl"), {"floor_mesh": '"p.stl"', "floor": '"plane"'})[1],
        ["geometry.floor", "'plane'", "floor_mesh"],
    ),
    ("scale", lambda t: {"mesh_scale": "0"}, ["geometry.mesh_scale", "out of range"]),
]


@pytest.mark.parametrize("what,make,words", BAD, ids=[b[0] for b in BAD])
def test_bad_mesh_is_one_line(tmp_path, what, make, words):
    fields = {"cylinder_diameter": "0.050", "cylinder_height": "0.080", "floor": '"plane"'}
    extra = make(tmp_path)
    if "floor_mesh" in extra:
        fields.pop("floor")
    fields.update(extra)
    path = mesh_case(tmp_path, **fields)
    with pytest.raises(InputError) as err:
        load_case(path)
    assert err.value.file == str(path)
    res = cli("check", path)
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("rkbcal: error: ") and "Traceback" not in res.output, res.stderr
    for w in [str(path)] + words:
        assert w in lines[0], (w, lines[0])
