"""A user's own tube or floor: an STL or OBJ mesh exported from CAD, read with meshio.

``[geometry] cylinder_mesh`` / ``floor_mesh`` name the files (relative to the case file),
``mesh_scale`` is metres per mesh unit (0.001 for a CAD export in mm). The mesh is checked
here against what the deck assumes: a tube is an open surface around the z axis from z = 0
up, wide enough for a bean; a floor's top is at z = 0, under the tube and the pile. The
job directory gets it as the ASCII STL the deck loads (geometry.stl_text), so the job hash
covers its content.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path, PurePath

import numpy as np

from .errors import InputError

SUFFIXES = (".stl", ".obj")
MAX_MESH_BYTES = 64 * 2**20  # a tube or plate needs far less; the cost grows with the triangles
MAX_MESH_TRIANGLES = 100_000
MAX_ANGLE_GAP = 100.0  # deg: the largest gap in azimuth between a tube's vertices (4 sides still pass)


@dataclass(frozen=True)
class UserMesh:
    given: str  # the path as the case file gives it
    path: str  # where it was read
    scale: float  # m per mesh unit
    sha256: str  # of the file's bytes
    triangles: np.ndarray = field(compare=False, repr=False)  # (n, 3, 3), m

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        pts = self.triangles.reshape(-1, 3)
        return pts.min(axis=0), pts.max(axis=0)

    @property
    def inner_radius(self) -> float:
        """The least distance from the z axis to the surface, m (exact for flat facets)."""
        return float(axis_distance(self.triangles).min())

    @property
    def outer_radius(self) -> float:
        return float(np.hypot(self.triangles[..., 0], self.triangles[..., 1]).max())

    def record(self) -> dict:
        """What a job's params.json says of it."""
        return {"file": self.given, "sha256": self.sha256, "scale": self.scale, "triangles": len(self.triangles)}


def axis_distance(tri: np.ndarray) -> np.ndarray:
    """Distance of each triangle from the z axis: of its xy projection from the origin (0 where it
    covers the axis)."""
    p = tri[..., :2]
    best = np.full(len(tri), np.inf)
    for i in range(3):
        a, b = p[:, i], p[:, (i + 1) % 3]
        ab = b - a
        den = np.einsum("ij,ij->i", ab, ab)
        t = np.clip(np.divide(-np.einsum("ij,ij->i", a, ab), den, out=np.zeros_like(den), where=den > 0), 0.0, 1.0)
        best = np.minimum(best, np.hypot(*(a + t[:, None] * ab).T))

    # the origin inside the projection: the same sign of all three edge cross products
    def cross2(u, v):
        return u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]

    cross = np.stack([cross2(p[:, (i + 1) % 3] - p[:, i], -p[:, i]) for i in range(3)], axis=1)
    inside = (cross >= 0).all(axis=1) | (cross <= 0).all(axis=1)
    return np.where(inside & (np.abs(cross).sum(axis=1) > 0), 0.0, best)


def read_mesh(given: str, *, case_file: str, where: str, scale: float) -> UserMesh:
    """The triangles of the mesh file `given` (relative to `case_file`), in metres; InputError naming
    the case file, `where` (the field) and the value for a file that is missing, unreadable, not
    triangles, empty or degenerate."""

    def bad(what: str, allowed: str) -> InputError:
        return InputError(f"value {given!r}: {what}; allowed: {allowed}", file=case_file, field=where)

    rel = PurePath(given)
    if not given.strip():
        raise bad("no file named", "the path of an STL or OBJ file, relative to the case file")
    if not rel.is_absolute() and ".." in rel.parts:
        raise bad(
            "leaves the case file's folder",
            "a path inside the case file's folder (the work directory "
            "keeps a copy beside its case.toml), or an absolute path",
        )
    if rel.suffix.lower() not in SUFFIXES:
        raise bad(f"is not an STL or OBJ file (suffix {rel.suffix or 'none'!r})", "a .stl or .obj file")
    path = Path(given) if rel.is_absolute() else Path(case_file).parent / given
    if not path.is_file():
        raise bad(
            f"{'is not a file' if path.exists() else 'no such file'} ({path})",
            "an STL or OBJ file, relative to the case file",
        )
    try:
        data = path.read_bytes() if path.stat().st_size <= MAX_MESH_BYTES else None
    except OSError as exc:
        raise bad(f"cannot read ({exc.strerror or exc})", "a readable STL or OBJ file") from None
    if data is None:
        raise bad(f"is larger than {MAX_MESH_BYTES // 2**20} MiB", f"a mesh of at most {MAX_MESH_TRIANGLES} triangles")
    points, cells = _read_cells(path, bad)
    kinds = sorted({k for k, c in cells if len(c)})
    if not kinds:
        raise bad("holds no faces", "a surface of triangles")
    if kinds != ["triangle"]:
        other = [k for k in kinds if k != "triangle"]
        raise bad(f"holds {', '.join(other)} cells", "triangles only (export the surface triangulated)")
    index = np.concatenate([np.asarray(c, dtype=np.int64) for k, c in cells if k == "triangle" and len(c)])
    if len(index) > MAX_MESH_TRIANGLES:
        raise bad(
            f"has {len(index)} triangles",
            f"at most {MAX_MESH_TRIANGLES} (the run's cost grows with them; a tube needs one ring of tall facets)",
        )
    points = np.asarray(points, dtype=float)[:, :3] if len(points) else np.zeros((0, 3))
    if index.min() < 0 or index.max() >= len(points):
        raise bad("has faces naming missing vertices", "a well-formed STL or OBJ file")
    tri = points[index] * scale
    if not np.isfinite(tri).all():
        raise bad("has vertices that are not finite numbers", "finite coordinates")
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    size = float(np.ptp(tri.reshape(-1, 3), axis=0).max())
    flat = int((area <= (1e-9 * size) ** 2).sum()) if size > 0 else len(tri)
    if flat:
        raise bad(f"has {flat} of {len(tri)} triangles of zero area", "triangles with three distinct corners")
    return UserMesh(
        given=given, path=str(path), scale=float(scale), sha256=hashlib.sha256(data).hexdigest(), triangles=tri
    )


def _read_cells(path: Path, bad):
    import warnings

    import meshio

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # meshio warns on what it skips; a bad file fails below
            mesh = meshio.read(str(path), file_format="stl" if path.suffix.lower() == ".stl" else "obj")
    except Exception as exc:  # noqa: BLE001 -- meshio raises ReadError, ValueError, IndexError, ... on a bad file
        msg = " ".join(str(exc).split())[:120] or type(exc).__name__
        raise bad(
            f"cannot be read as {path.suffix.lower()[1:].upper()} ({msg})", "an STL (ASCII or binary) or OBJ file"
        ) from None
    return mesh.points, [(c.type, c.data) for c in mesh.cells]


def check_tube(mesh: UserMesh, *, case_file: str, where: str, min_diameter: float, tolerance: float) -> None:
    """A tube the deck can fill and lift: around the z axis (vertices all round it, none on it),
    open at both ends, its lower rim at z = 0, its inner diameter at least `min_diameter`."""

    def bad(what: str, allowed: str) -> InputError:
        return InputError(f"value {mesh.given!r}: {what}; allowed: {allowed}", file=case_file, field=where)

    lo, hi = mesh.bounds
    pts = mesh.triangles.reshape(-1, 3)
    hint = " (geometry.mesh_scale: metres per mesh unit, 0.001 for mm)"
    if (axis_distance(mesh.triangles) <= 0.0).any():
        raise bad(
            "covers the z axis (a closed end or a floor)",
            "an open tube around the z axis: no cap, the floor is geometry.floor or geometry.floor_mesh",
        )
    azimuth = np.sort(np.degrees(np.arctan2(pts[:, 1], pts[:, 0])))
    gap = float(np.max(np.diff(np.concatenate([azimuth, azimuth[:1] + 360.0])))) if len(azimuth) else 360.0
    if gap > MAX_ANGLE_GAP:
        raise bad(
            f"does not go round the z axis (a gap of {gap:.0f} deg in azimuth; x {lo[0]:.4g}..{hi[0]:.4g} m, "
            f"y {lo[1]:.4g}..{hi[1]:.4g} m)",
            "a tube centred on the z axis (move its axis to x = y = 0)",
        )
    if abs(lo[2]) > tolerance:
        raise bad(
            f"its lower rim is at z = {lo[2]:.4g} m",
            f"the lower rim at z = 0 (within {tolerance:.2g} m: the tube stands on the floor)",
        )
    d = 2.0 * mesh.inner_radius
    if d < min_diameter:
        raise bad(f"its inner diameter is {d:.4g} m", f">= {min_diameter:.4g} m (twice the bean length){hint}")
    if hi[2] < min_diameter:
        raise bad(f"its height is {hi[2]:.4g} m", f">= {min_diameter:.4g} m{hint}")


def check_floor(
    mesh: UserMesh, *, case_file: str, where: str, cover_radius: float, tolerance: float, depth: float
) -> None:
    """A floor the tube stands on: its top at z = 0, no deeper than `depth` (the box's bottom), reaching
    `cover_radius` from the axis every way (under the tube and a bean beyond it)."""

    def bad(what: str, allowed: str) -> InputError:
        return InputError(f"value {mesh.given!r}: {what}; allowed: {allowed}", file=case_file, field=where)

    lo, hi = mesh.bounds
    if abs(hi[2]) > tolerance:
        raise bad(
            f"its top is at z = {hi[2]:.4g} m",
            f"the top at z = 0 (within {tolerance:.2g} m), below the fill and under the tube's rim",
        )
    if lo[2] < -depth:
        raise bad(f"reaches down to z = {lo[2]:.4g} m", f"a floor within {depth:.4g} m (one bean length) below z = 0")
    reach = float(min(-lo[0], hi[0], -lo[1], hi[1]))
    if reach < cover_radius:
        raise bad(
            f"reaches {reach:.4g} m from the z axis (x {lo[0]:.4g}..{hi[0]:.4g} m, y {lo[1]:.4g}..{hi[1]:.4g} m)",
            f">= {cover_radius:.4g} m every way (the tube and a bean beside it; geometry.mesh_scale is "
            f"metres per mesh unit)",
        )
    if not math.isfinite(reach):
        raise bad("has no extent", "a plate under the tube")
