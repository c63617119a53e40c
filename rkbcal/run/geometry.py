"""Cylinder and floor meshes (ASCII STL) and the simulation box, from a case.

The meshes are rkbcal's own (a polygonal tube, a square plate) unless the case names the
user's (geometry.cylinder_mesh / floor_mesh, read and checked by rkbcal.usermesh)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..case import FILL_PACKING, Case


@dataclass(frozen=True)
class SimulationBox:
    """The LIGGGHTS simulation box (the deck's ``region domain block``, ``create_box``): axis-aligned bounds, m."""

    xlo: float
    xhi: float
    ylo: float
    yhi: float
    zlo: float
    zhi: float


@dataclass(frozen=True)
class Layout:
    """Everything geometric the deck needs, in metres."""

    box: SimulationBox
    fill_height: float  # estimated height of the bean column in the tube
    lift_travel: float  # how far the cylinder is lifted before it stops moving
    insert_radius: float  # radius of the insertion region
    insert_zlo: float
    insert_zhi: float
    floor_radius: float


def fill_height(case: Case) -> float:
    area = math.pi * (0.5 * case.geometry.cylinder_diameter) ** 2
    return case.process.bean_count * case.bean.volume_estimate / (FILL_PACKING * area)


def pile_radius_estimate(case: Case, min_angle_deg: float = 15.0) -> float:
    """Base radius of a cone holding the beans at a shallow angle: room for the floor."""
    volume = case.process.bean_count * case.bean.volume_estimate / 0.6
    return (3.0 * volume / (math.pi * math.tan(math.radians(min_angle_deg)))) ** (1.0 / 3.0)


def layout(case: Case) -> Layout:
    g = case.geometry
    bean_len = case.bean.length
    radius = 0.5 * g.cylinder_diameter
    h_fill = fill_height(case)
    r_out = g.cylinder_mesh.outer_radius if g.cylinder_mesh is not None else radius
    floor_r = g.floor_radius or max(1.5 * pile_radius_estimate(case), r_out + 3.0 * bean_len)
    if g.floor_mesh is not None:  # the box holds the whole plate
        lo, hi = g.floor_mesh.bounds
        floor_r = max(floor_r, 1.001 * max(abs(float(v)) for v in (*lo[:2], *hi[:2])))
    # the pile apex is never above the packed column, so this clears it
    lift_travel = 1.5 * h_fill + case.process.clearance + bean_len
    zhi = g.cylinder_height + lift_travel + bean_len
    box = SimulationBox(-floor_r, floor_r, -floor_r, floor_r, -bean_len, zhi)
    ins_r = radius - case.bean.bounding_radius - 0.5e-3
    ins_zlo = min(max(h_fill, bean_len), g.cylinder_height - 2.0 * bean_len)
    ins_zhi = g.cylinder_height - case.bean.bounding_radius
    return Layout(box, h_fill, lift_travel, ins_r, ins_zlo, ins_zhi, floor_r)


def _facet_normals(tri: np.ndarray) -> np.ndarray:
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def stl_text(name: str, triangles: np.ndarray) -> str:
    """ASCII STL; fixed formatting so the bytes (and the job hash) are reproducible."""
    normals = _facet_normals(triangles)
    out = [f"solid {name}"]
    for n, t in zip(normals, triangles):
        out.append(f"  facet normal {n[0]:.9e} {n[1]:.9e} {n[2]:.9e}")
        out.append("    outer loop")
        for v in t:
            out.append(f"      vertex {v[0]:.9e} {v[1]:.9e} {v[2]:.9e}")
        out.append("    endloop")
        out.append("  endfacet")
    out.append(f"endsolid {name}")
    return "\n".join(out) + "\n"


def cylinder_triangles(diameter: float, height: float, segments: int, rings: int) -> np.ndarray:
    """An open tube from z = 0 to height. Vertices sit on the circumscribed circle so
    that every flat facet is at the inner radius: the inner diameter is exact."""
    r_v = 0.5 * diameter / math.cos(math.pi / segments)
    phi = 2.0 * math.pi * np.arange(segments) / segments
    z = np.linspace(0.0, height, rings + 1)
    ring = np.stack([r_v * np.cos(phi), r_v * np.sin(phi)], axis=1)
    tris = []
    for k in range(rings):
        for i in range(segments):
            j = (i + 1) % segments
            a = (*ring[i], z[k])
            b = (*ring[j], z[k])
            c = (*ring[j], z[k + 1])
            d = (*ring[i], z[k + 1])
            tris.append((a, b, c))
            tris.append((a, c, d))
    return np.asarray(tris, dtype=float)


def floor_triangles(half_width: float, z: float = 0.0) -> np.ndarray:
    w = half_width
    a, b, c, d = (-w, -w, z), (w, -w, z), (w, w, z), (-w, w, z)
    return np.asarray([(a, b, c), (a, c, d)], dtype=float)


def cylinder_stl(case: Case) -> str:
    g = case.geometry
    if g.cylinder_mesh is not None:
        return stl_text("cylinder", g.cylinder_mesh.triangles)
    return stl_text(
        "cylinder", cylinder_triangles(g.cylinder_diameter, g.cylinder_height, g.wall_segments, g.wall_rings)
    )


def floor_stl(case: Case) -> str:
    if case.geometry.floor_mesh is not None:
        return stl_text("floor", case.geometry.floor_mesh.triangles)
    return stl_text("floor", floor_triangles(layout(case).floor_radius * 0.999))


def clump_text(case: Case) -> str:
    """Sphere file for fix particletemplate/multisphere, in metres."""
    return "".join(f"{x:.9e} {y:.9e} {z:.9e} {r:.9e}\n" for x, y, z, r in case.bean.spheres)


# --------------------------------------------------------------------------- the hopper (experiments.hopper)
def annulus_triangles(r_in: float, r_out: float, segments: int, z: float = 0.0) -> np.ndarray:
    """A flat ring at height z between an inner hole and an outer edge, two triangles per segment,
    normals up. The vertices sit on the circumscribed circles, so the hole's flat edges are at r_in:
    the hole is at least r_in wide everywhere (the orifice is exact, not narrowed by the facets)."""
    c = 1.0 / math.cos(math.pi / segments)
    phi = 2.0 * math.pi * np.arange(segments) / segments
    inner = np.stack([r_in * c * np.cos(phi), r_in * c * np.sin(phi), np.full(segments, z)], axis=1)
    outer = np.stack([r_out * c * np.cos(phi), r_out * c * np.sin(phi), np.full(segments, z)], axis=1)
    tris = []
    for i in range(segments):
        j = (i + 1) % segments
        tris.append((inner[i], outer[i], outer[j]))
        tris.append((inner[i], outer[j], inner[j]))
    return np.asarray(tris, dtype=float)


def hopper_wall_stl(diameter: float, height: float, segments: int, z0: float) -> str:
    """The hopper's cylindrical wall, one ring of tall triangles from z0 to z0 + height (inner diameter exact)."""
    tris = cylinder_triangles(diameter, height, segments, 1)
    tris[:, :, 2] += z0
    return stl_text("hopper_wall", tris)


def hopper_floor_stl(diameter: float, orifice_diameter: float, segments: int, z0: float) -> str:
    """The hopper's flat bottom at z0: an annulus from the centred orifice out past the wall's vertices."""
    r_out = 0.5 * diameter / math.cos(math.pi / segments) * 1.02
    return stl_text("hopper_floor", annulus_triangles(0.5 * orifice_diameter, r_out, segments, z0))


# --------------------------------------------------------------------------- the rotating drum (experiments.drum)
def disc_triangles(radius: float, segments: int, z: float = 0.0) -> np.ndarray:
    """A flat disc at height z, a fan of ``segments`` triangles about its centre; vertices on the circumscribed
    circle, so the disc covers the circle of ``radius`` everywhere."""
    r_v = radius / math.cos(math.pi / segments)
    phi = 2.0 * math.pi * np.arange(segments) / segments
    ring = np.stack([r_v * np.cos(phi), r_v * np.sin(phi), np.full(segments, z)], axis=1)
    centre = np.array([0.0, 0.0, z])
    return np.asarray([(centre, ring[i], ring[(i + 1) % segments]) for i in range(segments)], dtype=float)


def drum_triangles(diameter: float, length: float, segments: int) -> np.ndarray:
    """A closed drum with its axis along y, centred at the origin: one ring of ``segments`` long facets at the
    inner radius (as the tube's), and the two end walls as discs reaching just past the facets' vertices."""
    tube = cylinder_triangles(diameter, length, segments, 1)
    tube[:, :, 2] -= 0.5 * length
    r_cap = 0.5 * diameter / math.cos(math.pi / segments) * 1.02
    caps = [disc_triangles(r_cap, segments, z) for z in (-0.5 * length, 0.5 * length)]
    tris = np.concatenate([tube, *caps])
    # a proper rotation (x, y, z) -> (x, z, -y) turns the z axis into the y axis
    return np.stack([tris[:, :, 0], tris[:, :, 2], -tris[:, :, 1]], axis=2)


def drum_stl(diameter: float, length: float, segments: int) -> str:
    return stl_text("drum", drum_triangles(diameter, length, segments))
