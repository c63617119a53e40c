"""Pile geometry: read LIGGGHTS dumps and measure the angle of repose.

Three entry points:

* ``read_dump`` / ``read_dumps`` parse a text dump written by
  ``dump custom ... id type mol x y z vx vy vz radius``.
* ``repose_angle`` measures the angle of a simulated pile from its sphere
  centres and radii, the way a side photograph of the pile sees it.
* ``boundary_angle`` is the lab method: a line fitted to a boundary traced on a
  photograph of the real pile.

Lengths are SI (metres); angles are reported in degrees.

How ``repose_angle`` works (and why):

1. Strays. Beans that rolled away are not part of the pile. Spheres are linked
   when their surfaces are closer than one sphere radius, spheres of one clump
   (same ``mol`` > 0) are always linked, and only the largest connected group is
   kept. A bean touching the toe stays, which does no harm: the toe is outside
   the fitted band.
2. Axis. The coordinate-wise median (x, y) of the spheres in the upper 30 % of
   the pile height: the centre of the top, so it sits on the apex of a sharp
   cone, in the middle of the flat top of a truncated one, and is not dragged
   far sideways by the long flank of an asymmetric pile.
3. Side views. For a view the image's horizontal coordinate is
   ``s = (x - xa) cos(view) + (y - ya) sin(view)``; the camera looks along the
   perpendicular horizontal direction, so depth is lost as in a photograph.
   Sphere tops ``z + r`` are binned in ``s`` (bins anchored at the axis, so no
   bin straddles it) and the highest top of each bin is an envelope point, kept
   at that sphere's own ``s`` rather than the bin centre, so the point lies on
   the silhouette. Left flank is ``s < 0``, right flank ``s > 0``.
4. Pooled radial envelope. Highest top per polar cell (ring width ``bin_width``,
   at least two diameters along the ring), then per ring the median over the
   cells. Not the highest top of the whole ring: an outer ring holds more
   spheres, so its extreme sits higher above the surface and the slope comes
   out flatter; equal cells hold equally many spheres.
5. Flank fit. The plateau edge ``d_p`` (where the slope starts) comes from a
   hinge fit ``h = H0`` for ``d < d_p``, ``H0 - t (d - d_p)`` beyond, over the
   envelope above the toe; for a sharp cone ``d_p`` is near zero. The fitted
   stretch runs from one bin beyond ``d_p`` (the shoulder is rounded), or from
   where the hinge line falls below the band top if that is farther out, to
   where it reaches the band bottom. Points are chosen by distance, not by
   their own noisy height (choosing by height flattens the slope). The band is
   ``band`` times the apex height (the highest sphere top above the floor),
   but never below 1.5 sphere diameters: the toe is a single layer of beans on
   the floor with tops about one diameter up whatever the slope. A
   least-squares line over the stretch gives ``angle = atan(|slope|)`` and R².
"""

from __future__ import annotations

import gzip
import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .errors import InputError

__all__ = [
    "Dump",
    "read_dump",
    "read_dumps",
    "FlankFit",
    "PileAngle",
    "repose_angle",
    "BoundaryAngle",
    "boundary_angle",
    "DEFAULT_BIN_DIAMETERS",
    "DEFAULT_BAND",
    "alignment",
]

# Default envelope bin width, in sphere diameters (for the beans: 5.65 mm).
# Narrower bins hold too few surface spheres (the radial cells then read low);
# wider ones leave few points on a lab-size flank (~10 at one diameter). On the
# synthetic piles 0.75-1.5 diameters agree within 0.1 degree.
DEFAULT_BIN_DIAMETERS = 1.0
# Fit band, fractions of the apex height: above the toe, below the shoulder.
DEFAULT_BAND = (0.15, 0.85)

MAX_COORD = 1e4  # m: |x|, |y|, |z|, radius and box bounds of a dump (a pile is under a metre across)
MAX_TRACE = 1e9  # |x|, |y| of a traced boundary, in its own unit (pixels, mm)
MAX_FLOOR = 1000.0  # m: |floor_z| (a pile is a fraction of a metre; beyond this it is a typo)
MIN_PILE_SPHERES = 30  # fewer spheres than this cannot make a measurable pile
MIN_FIT_POINTS = 4  # envelope points needed for one flank line
AXIS_TOP_FRACTION = 0.3  # spheres in the upper 30 % of the pile locate the axis
RADIAL_CELL_DIAMETERS = 2.0  # radial-envelope cells at least this long along the ring
TOE_LAYER_DIAMETERS = 1.5  # band bottom at least this many sphere diameters up
_HINGE_TRIALS = 200  # plateau-edge positions tried per flank

# Integer-valued per-atom quantities of LAMMPS/LIGGGHTS dumps.
_INT_COLUMNS = {"id", "type", "mol", "proc", "procp1", "ix", "iy", "iz"}
# positions and radii, m (scaled xs, ys, zs are fractions of the box)
_LENGTH_COLUMNS = {"x", "y", "z", "xu", "yu", "zu", "radius"}


# --------------------------------------------------------------------------- dumps


@dataclass(frozen=True, eq=False)
class Dump:
    """One dump snapshot. ``box`` is ((xlo, xhi), (ylo, yhi), (zlo, zhi)) in m."""

    timestep: int
    box: tuple
    atoms: pd.DataFrame

    @property
    def n_atoms(self) -> int:
        return len(self.atoms)


@dataclass
class _Snapshot:
    """Header of one snapshot and where its atom rows are (0-based line indices)."""

    timestep: int | None
    line: int  # index of the ITEM: TIMESTEP line
    n_atoms: int | None = None
    box: tuple | None = None
    columns: list | None = None
    rows: tuple | None = None  # (first, end) line indices of the atom rows
    problem: str | None = None  # why the snapshot is incomplete, None if complete


def read_dump(path: str | os.PathLike) -> Dump:
    """Return the last complete snapshot of a LAMMPS/LIGGGHTS text dump.

    A final snapshot cut short (the run was killed while writing) is skipped
    when an earlier complete one exists; with none complete, InputError.
    """
    lines, complete = _complete_snapshots(path)
    return _parse_snapshot(lines, complete[-1], str(path))


def read_dumps(path: str | os.PathLike) -> list[Dump]:
    """Return every complete snapshot of a dump, in file order."""
    lines, complete = _complete_snapshots(path)
    return [_parse_snapshot(lines, s, str(path)) for s in complete]


def _complete_snapshots(path) -> tuple[list[str], list[_Snapshot]]:
    """The dump's lines and its complete snapshots (InputError naming the problem when none is)."""
    name = str(path)
    lines = _read_lines(path)
    snaps = _scan_snapshots(lines, name)
    complete = [s for s in snaps if s.problem is None]
    if not complete:
        raise InputError(snaps[-1].problem, file=name)
    return lines, complete


def _read_lines(path) -> list[str]:
    name = str(path)
    p = Path(path)
    if not p.exists():
        raise InputError("no such file", file=name)
    if not p.is_file():
        raise InputError("not a file", file=name)
    opener = gzip.open if p.suffix == ".gz" else open
    try:
        with opener(p, "rt", encoding="utf-8", errors="replace") as fh:
            text = fh.read()
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror or exc}", file=name) from None
    if not text.strip():
        raise InputError("empty file, no dump snapshot", file=name)
    return text.splitlines()


def _scan_snapshots(lines: list[str], name: str) -> list[_Snapshot]:
    """Walk the ITEM: headers only; atom rows are parsed later, in bulk.

    Only the last snapshot may be incomplete (the run stopped while writing it);
    anything else wrong, or an incomplete snapshot before the last, is a
    corrupt file and raises InputError.
    """
    items = [i for i, line in enumerate(lines) if line.startswith("ITEM:")]
    if not items or not lines[items[0]].startswith("ITEM: TIMESTEP"):
        raise InputError("no 'ITEM: TIMESTEP' header; not a LAMMPS/LIGGGHTS text dump", file=name)
    items.append(len(lines))
    snaps: list[_Snapshot] = []
    for i, nxt in zip(items[:-1], items[1:]):
        head = lines[i]
        data = lines[i + 1 : nxt]
        if head.startswith("ITEM: TIMESTEP"):
            snaps.append(_Snapshot(timestep=_header_int(data, i, "timestep", name), line=i))
            continue
        snap = snaps[-1]
        if head.startswith("ITEM: NUMBER OF ATOMS"):
            snap.n_atoms = _header_int(data, i, "number of atoms", name)
        elif head.startswith("ITEM: BOX BOUNDS"):
            snap.box = _header_box(data, i, name)
        elif head.startswith("ITEM: ATOMS"):
            snap.columns = head.split()[2:]
            if not snap.columns:
                raise InputError(f"line {i + 1}: 'ITEM: ATOMS' header lists no columns", file=name)
            twice = next((c for k, c in enumerate(snap.columns) if c in snap.columns[:k]), None)
            if twice is not None:
                raise InputError(f"line {i + 1}: 'ITEM: ATOMS' header lists column {twice!r} twice; allowed: each "
                                 f"column once", file=name, field=twice)
            end = nxt
            while end > i + 1 and not lines[end - 1].strip():
                end -= 1  # trailing blank lines are not atom rows
            snap.rows = (i + 1, end)
        # other items (ITEM: TIME, ITEM: UNITS) carry nothing we need

    for k, snap in enumerate(snaps):
        snap.problem = _truncation(lines, snap, name)
        if snap.problem and k < len(snaps) - 1:
            raise InputError(snap.problem, file=name)
    return snaps


def _truncation(lines: list[str], snap: _Snapshot, name: str) -> str | None:
    """Why the snapshot is cut short, or None when complete."""
    where = f"snapshot at timestep {snap.timestep}"
    if snap.timestep is None:
        return f"truncated snapshot at line {snap.line + 1}: no timestep"
    for value, item in ((snap.n_atoms, "NUMBER OF ATOMS"), (snap.box, "BOX BOUNDS"), (snap.columns, "ATOMS")):
        if value is None:
            return f"truncated {where}: no 'ITEM: {item}' header"
    first, end = snap.rows
    n_rows = end - first
    if n_rows < snap.n_atoms:
        return f"truncated {where}: {n_rows} of {snap.n_atoms} atom rows"
    if n_rows > snap.n_atoms:
        raise InputError(f"{where}: {n_rows} atom rows but NUMBER OF ATOMS says {snap.n_atoms}", file=name)
    n_vals = len(lines[end - 1].split()) if n_rows else len(snap.columns)
    if n_vals < len(snap.columns):
        return f"truncated {where}: last atom row (line {end}) has {n_vals} of {len(snap.columns)} values"
    return None


def _header_int(data: list[str], i: int, what: str, name: str) -> int | None:
    """The integer under an ITEM: line; None when the file ends first."""
    if not data:
        return None
    try:
        return int(data[0].split()[0])
    except (IndexError, ValueError):
        raise InputError(f"line {i + 2}: missing or non-integer {what}", file=name) from None


def _header_box(data: list[str], i: int, name: str) -> tuple | None:
    """((xlo, xhi), (ylo, yhi), (zlo, zhi)); None when the file ends first."""
    if len(data) < 3:
        return None
    box = []
    for k, line in enumerate(data[:3]):
        try:
            # Triclinic boxes carry a third (tilt) value per line; keep the bounds.
            lo, hi = (float(v) for v in line.split()[:2])
        except ValueError:
            raise InputError(f"line {i + k + 2}: box bounds need two numbers 'lo hi'", file=name) from None
        if not all(math.isfinite(v) and abs(v) <= MAX_COORD for v in (lo, hi)):
            raise InputError(f"line {i + k + 2}: box bounds {lo:g} {hi:g} are out of range; allowed: finite bounds "
                             f"within +-{MAX_COORD:g} m", file=name)
        box.append((lo, hi))
    return tuple(box)


def _parse_snapshot(lines: list[str], snap: _Snapshot, name: str) -> Dump:
    first, end = snap.rows
    cols = snap.columns
    ncol = len(cols)
    tokens = " ".join(lines[first:end]).split()
    if len(tokens) != snap.n_atoms * ncol:
        for k in range(first, end):  # slow path, only to name the bad row
            n_vals = len(lines[k].split())
            if n_vals != ncol:
                raise InputError(
                    f"line {k + 1}: atom row has {n_vals} values, 'ITEM: ATOMS' lists {ncol} columns",
                    file=name,
                )
    try:
        values = np.array(tokens, dtype=float).reshape(snap.n_atoms, ncol)
    except ValueError:
        k = next(j for j, tok in enumerate(tokens) if not _is_float(tok))
        raise InputError(
            f"line {first + k // ncol + 1}: non-numeric value {tokens[k]!r}",
            file=name,
            field=cols[k % ncol],
        ) from None
    bad = ~np.isfinite(values)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise InputError(
            f"line {first + r + 1}: non-finite value {tokens[r * ncol + c]!r}",
            file=name,
            field=cols[c],
        )

    big = np.zeros_like(bad)
    for c, col in enumerate(cols):
        if col in _LENGTH_COLUMNS:
            big[:, c] = np.abs(values[:, c]) > MAX_COORD
    if big.any():
        r, c = np.argwhere(big)[0]
        raise InputError(f"line {first + r + 1}: value {tokens[r * ncol + c]} m is out of range; allowed: "
                         f"|{cols[c]}| <= {MAX_COORD:g} m", file=name, field=cols[c])

    atoms = pd.DataFrame(values, columns=cols)
    for col in cols:
        if col in _INT_COLUMNS and np.all(atoms[col] == np.round(atoms[col])):
            atoms[col] = atoms[col].astype(np.int64)
    atoms = _unscaled_positions(atoms, snap, name)
    return Dump(timestep=snap.timestep, box=snap.box, atoms=atoms)


def _unscaled_positions(atoms: pd.DataFrame, snap: _Snapshot, name: str) -> pd.DataFrame:
    """Ensure x, y, z columns, accepting unwrapped (xu) or scaled (xs) positions."""
    for axis, (lo, hi) in zip("xyz", snap.box or ((0.0, 1.0),) * 3):
        if axis in atoms:
            continue
        if f"{axis}u" in atoms:
            atoms[axis] = atoms[f"{axis}u"]
        elif f"{axis}s" in atoms and snap.box is not None:
            atoms[axis] = lo + atoms[f"{axis}s"] * (hi - lo)
    missing = [c for c in ("x", "y", "z", "radius") if c not in atoms]
    if missing:
        raise InputError(
            f"snapshot at timestep {snap.timestep}: 'ITEM: ATOMS' lacks column(s) "
            f"{', '.join(missing)} (has: {' '.join(snap.columns)})",
            file=name,
        )
    return atoms


def _is_float(tok: str) -> bool:
    try:
        float(tok)
        return True
    except ValueError:
        return False


# ------------------------------------------------------------------ repose angle


@dataclass(frozen=True)
class FlankFit:
    """Line fitted to one flank of one side view."""

    view: float  # azimuth of the image's horizontal axis, degrees in [0, 180)
    side: str  # "left" (s < 0) or "right" (s > 0)
    angle: float  # degrees
    r2: float
    n_points: int  # envelope points in the fit
    plateau_radius: float  # m from the axis where the slope starts

    def to_dict(self) -> dict:
        return {
            "view": float(self.view),
            "side": self.side,
            "angle": float(self.angle),
            "r2": float(self.r2),
            "n_points": int(self.n_points),
            "plateau_radius": float(self.plateau_radius),
        }


@dataclass(frozen=True)
class PileAngle:
    """Angle of repose of one pile; angles in degrees, lengths in metres."""

    left: float  # mean over views of the left-flank angles
    right: float  # mean over views of the right-flank angles
    mean: float  # mean of all flank angles
    std: float  # sample SD of all flank angles (0 with one flank)
    r2: float  # mean R² of the flank fits
    radial: float  # pooled radial-envelope angle, all azimuths
    radial_r2: float
    apex_height: float  # highest sphere top above the floor
    axis: tuple  # (x, y) of the pile axis
    n_spheres: int  # spheres in the pile after dropping strays
    n_strays: int  # spheres dropped as strays
    flanks: tuple  # FlankFit per view and side
    plateau_radius: float  # radius of the flat top from the radial envelope
    bin_width: float  # m
    band: tuple  # requested band, fractions of the apex height
    fit_heights: tuple  # (low, high) m above the floor actually fitted

    def to_dict(self) -> dict:
        return {
            "left": float(self.left),
            "right": float(self.right),
            "mean": float(self.mean),
            "std": float(self.std),
            "r2": float(self.r2),
            "radial": float(self.radial),
            "radial_r2": float(self.radial_r2),
            "apex_height": float(self.apex_height),
            "axis": [float(self.axis[0]), float(self.axis[1])],
            "n_spheres": int(self.n_spheres),
            "n_strays": int(self.n_strays),
            "flanks": [f.to_dict() for f in self.flanks],
            "plateau_radius": float(self.plateau_radius),
            "bin_width": float(self.bin_width),
            "band": [float(self.band[0]), float(self.band[1])],
            "fit_heights": [float(self.fit_heights[0]), float(self.fit_heights[1])],
        }


class SparseFlank(InputError):
    """A flank with too few envelope points for a line at this bin width."""


# bin widths tried in turn, in sphere diameters, when the caller leaves bin_width unset:
# small piles (a few bean layers, as in the smoke case) need finer bins to get points
AUTO_BIN_DIAMETERS = (1.0, 0.5, 0.25)


def repose_angle(
    atoms: pd.DataFrame,
    floor_z: float = 0.0,
    *,
    n_views: int = 4,
    bin_width: float | None = None,
    band: tuple = DEFAULT_BAND,
) -> PileAngle:
    """Angle of repose of a pile of spheres on the floor ``z = floor_z``.

    With ``bin_width`` unset, the widths of ``AUTO_BIN_DIAMETERS`` sphere diameters
    are tried in turn until every flank has enough envelope points; the width used is
    reported in ``PileAngle.bin_width``. See :func:`_repose_angle` for the method.
    """
    _check_views_floor(n_views, floor_z)
    if bin_width is not None:
        return _repose_angle(atoms, floor_z, n_views=n_views, bin_width=bin_width, band=band)
    diameter = 2.0 * float(np.median(_pile_arrays(atoms)[3])) if len(atoms) else 0.0
    for i, factor in enumerate(AUTO_BIN_DIAMETERS):
        try:
            return _repose_angle(atoms, floor_z, n_views=n_views, bin_width=factor * diameter or None, band=band)
        except SparseFlank:
            if i == len(AUTO_BIN_DIAMETERS) - 1:
                raise


def _check_views_floor(n_views, floor_z) -> None:
    from .limits import MAX_VIEWS, check_int

    check_int(n_views, 1, MAX_VIEWS, field="n_views")
    try:
        z = float(floor_z)
    except (TypeError, ValueError):
        raise InputError(f"value {floor_z!r} is not a number; allowed: a floor height in m", field="floor_z") from None
    if not (math.isfinite(z) and abs(z) <= MAX_FLOOR):
        raise InputError(f"value {z:g} m is out of range; allowed: a floor height in [-{MAX_FLOOR:g}, {MAX_FLOOR:g}] m",
                         field="floor_z")


def _repose_angle(atoms: pd.DataFrame, floor_z: float, *, n_views: int, bin_width: float | None,
                  band: tuple) -> PileAngle:
    """The measurement at one bin width (``None``: ``DEFAULT_BIN_DIAMETERS`` median
    sphere diameters). ``atoms`` needs columns x, y, z, radius (m); ``mol`` (clump
    id), if present, keeps the spheres of a bean together when strays are dropped.
    ``n_views`` side views have azimuths equally spaced over 180°; ``band`` is the
    fitted height range as fractions of the apex height."""
    x, y, z, rad, mol = _pile_arrays(atoms)
    if len(x) < MIN_PILE_SPHERES:
        raise InputError(f"too few spheres to measure a pile: {len(x)} (need {MIN_PILE_SPHERES})")
    _check_views_floor(n_views, floor_z)
    lo_frac, hi_frac = (float(b) for b in band)
    if not 0.0 <= lo_frac < hi_frac <= 1.0:
        raise InputError(f"band must satisfy 0 <= low < high <= 1, got {band}", field="band")
    diameter = 2.0 * float(np.median(rad))
    if bin_width is None:
        bin_width = DEFAULT_BIN_DIAMETERS * diameter
    if not bin_width > 0:
        raise InputError(f"bin_width must be > 0 m, got {bin_width}", field="bin_width")

    keep = _main_pile(x, y, z, rad, mol)
    n_total = len(x)
    x, y, z, rad = x[keep], y[keep], z[keep], rad[keep]
    if len(x) < MIN_PILE_SPHERES:
        raise InputError(
            f"too few spheres in the pile to measure an angle: {len(x)} "
            f"(need {MIN_PILE_SPHERES}; {n_total - len(x)} dropped as strays)"
        )

    top = z + rad - floor_z  # photographs see sphere tops, not centres
    apex = float(top.max())
    if apex <= 0:
        raise InputError(f"no sphere top above the floor z = {floor_z} m; wrong floor_z?")
    xa, ya = _pile_axis(x, y, top, apex)
    dx, dy = x - xa, y - ya
    lo = max(lo_frac * apex, TOE_LAYER_DIAMETERS * diameter)  # never into the toe layer
    hi = hi_frac * apex
    if lo >= hi:
        raise InputError(
            f"pile too low to measure: apex {apex * 1e3:.1f} mm above the floor leaves no "
            f"flank between the toe layer ({lo * 1e3:.1f} mm) and the band top ({hi * 1e3:.1f} mm)"
        )

    flanks = []
    for k in range(n_views):
        view = 180.0 * k / n_views
        phi = math.radians(view)
        s = dx * math.cos(phi) + dy * math.sin(phi)
        env_s, env_h = _envelope(s, top, bin_width)
        for side, on_side in (("left", env_s < 0), ("right", env_s > 0)):
            where = f"{side} flank of the {view:g}° view"
            fit = _fit_flank(np.abs(env_s[on_side]), env_h[on_side], lo, hi, bin_width, where)
            flanks.append(FlankFit(view, side, *fit))

    arc = max(bin_width, RADIAL_CELL_DIAMETERS * diameter)
    env_r, env_h = _radial_envelope(dx, dy, top, bin_width, arc)
    radial, radial_r2, _, plateau = _fit_flank(env_r, env_h, lo, hi, bin_width, "pooled radial envelope")

    angles = np.array([f.angle for f in flanks])
    return PileAngle(
        left=float(np.mean([f.angle for f in flanks if f.side == "left"])),
        right=float(np.mean([f.angle for f in flanks if f.side == "right"])),
        mean=float(angles.mean()),
        std=float(angles.std(ddof=1)) if len(angles) > 1 else 0.0,
        r2=float(np.mean([f.r2 for f in flanks])),
        radial=radial,
        radial_r2=radial_r2,
        apex_height=apex,
        axis=(float(xa), float(ya)),
        n_spheres=int(len(x)),
        n_strays=int(n_total - len(x)),
        flanks=tuple(flanks),
        plateau_radius=plateau,
        bin_width=float(bin_width),
        band=(lo_frac, hi_frac),
        fit_heights=(lo, hi),
    )


def _pile_arrays(atoms: pd.DataFrame):
    missing = [c for c in ("x", "y", "z", "radius") if c not in atoms]
    if missing:
        raise InputError(f"atoms table lacks column(s) {', '.join(missing)}", field=missing[0])
    cols = {}
    for c in ("x", "y", "z", "radius"):
        v = pd.to_numeric(atoms[c], errors="coerce").to_numpy(dtype=float)
        if not np.all(np.isfinite(v)):
            raise InputError("non-numeric or non-finite value in atoms table", field=c)
        if np.any(np.abs(v) > MAX_COORD):
            raise InputError(f"value {float(v[np.abs(v) > MAX_COORD][0]):g} m is out of range; allowed: "
                             f"|{c}| <= {MAX_COORD:g} m", field=c)
        cols[c] = v
    if np.any(cols["radius"] <= 0):
        raise InputError("sphere radius must be > 0 m", field="radius")
    mol = None
    if "mol" in atoms:
        mol = pd.to_numeric(atoms["mol"], errors="coerce").to_numpy(dtype=float)
        if not np.all(np.isfinite(mol)):
            raise InputError("non-numeric or non-finite value in atoms table", field="mol")
    return cols["x"], cols["y"], cols["z"], cols["radius"], mol


def _main_pile(x, y, z, rad, mol) -> np.ndarray:
    """Mask of the largest connected group of spheres (the pile).

    Two spheres are linked when the gap between their surfaces is below one
    median radius; all spheres of one clump (same mol > 0) are linked. Beans that
    rolled away across the floor end up in small groups of their own.
    """
    n = len(x)
    if n == 0:
        return np.zeros(0, dtype=bool)
    reach = 2.0 * float(rad.max()) + float(np.median(rad))
    pairs = cKDTree(np.column_stack([x, y, z])).query_pairs(reach, output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    close = np.hypot(np.hypot(x[i] - x[j], y[i] - y[j]), z[i] - z[j]) <= rad[i] + rad[j] + np.median(rad)
    i, j = i[close], j[close]
    if mol is not None:
        # mol <= 0 is LAMMPS for "in no molecule": those spheres are loose.
        order = np.argsort(mol, kind="stable")
        order = order[mol[order] > 0]
        same = mol[order][1:] == mol[order][:-1]
        i = np.concatenate([i, order[:-1][same]])
        j = np.concatenate([j, order[1:][same]])
    graph = coo_matrix((np.ones(len(i), dtype=np.int8), (i, j)), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    return label == np.bincount(label).argmax()


def _pile_axis(x, y, top, apex) -> tuple:
    """Centre of the top of the pile: median (x, y) of its upper part."""
    upper = top >= (1.0 - AXIS_TOP_FRACTION) * apex
    return float(np.median(x[upper])), float(np.median(y[upper]))


def _envelope(s: np.ndarray, top: np.ndarray, width: float):
    """Highest top per bin of ``s``: returns that sphere's (s, top) per bin."""
    _, idx = _top_per_bin(np.floor(s / width).astype(np.int64), top)
    return s[idx], top[idx]


def _top_per_bin(key: np.ndarray, top: np.ndarray):
    """Bins and the index of the highest top in each, for integer bin keys."""
    order = np.lexsort((top, key))  # by bin, highest top last
    ks = key[order]
    last = np.ones(len(ks), dtype=bool)
    last[:-1] = ks[1:] != ks[:-1]
    return ks[last], order[last]


def _radial_envelope(dx: np.ndarray, dy: np.ndarray, top: np.ndarray, width: float, arc: float):
    """Pooled radial envelope: per ring of ``width``, the median over azimuth of
    the highest top in each polar cell (``width`` deep, about ``arc`` long).

    Why not the highest top of the whole ring: a ring farther out holds more
    spheres, so its extreme sits higher above the surface, which flattens the
    slope; equal-area cells hold equally many. The median over the cells of a
    ring ignores cells whose surface sphere is missing and a lobe on one side.
    Returns (distance, height) per ring, each the median over its cells.
    """
    rho = np.hypot(dx, dy)
    ring = np.floor(rho / width).astype(np.int64)
    n_sect = np.maximum(1, np.floor(2.0 * np.pi * (ring + 0.5) * width / arc)).astype(np.int64)
    frac = (np.arctan2(dy, dx) + np.pi) / (2.0 * np.pi)  # azimuth in [0, 1]
    sect = np.minimum((frac * n_sect).astype(np.int64), n_sect - 1)
    cell = ring * (int(n_sect.max()) + 1) + sect
    _, idx = _top_per_bin(cell, top)
    cells = pd.DataFrame({"ring": ring[idx], "rho": rho[idx], "top": top[idx]})
    per_ring = cells.groupby("ring")[["rho", "top"]].median()
    return per_ring["rho"].to_numpy(), per_ring["top"].to_numpy()


def _fit_flank(d, h, lo, hi, width, where):
    """Fit the sloped part of one flank: height ``h`` (m) against distance ``d`` from the axis.

    The band is turned into a range of distance through the hinge fit, so points
    are chosen by where they are, not by their own (noisy) height; choosing by
    height would flatten the fitted slope.
    Returns (angle in degrees, R², number of points, plateau radius).
    """
    above_toe = h >= lo
    d_p, h0, t = _hinge(d[above_toe], h[above_toe])
    # The fitted flank starts one bin beyond the plateau edge (the shoulder is
    # rounded) or where the hinge line falls below the band top, whichever is
    # farther out, and ends where it reaches the band bottom (the toe).
    start = max(d_p + width, d_p + (h0 - hi) / t) if t > 0 else math.inf
    end = d_p + (h0 - lo) / t if t > 0 else -math.inf
    sel = (d >= start) & (d <= end)
    n = int(sel.sum())
    if n < MIN_FIT_POINTS:
        raise SparseFlank(
            f"too few envelope points to fit the {where}: {n} in the height band "
            f"{lo * 1e3:.1f}-{hi * 1e3:.1f} mm (need {MIN_FIT_POINTS}); pile too small "
            f"for bin width {width * 1e3:.2f} mm?"
        )
    slope, r2 = _line(d[sel], h[sel])
    return math.degrees(math.atan(abs(slope))), r2, n, d_p


def _hinge(d: np.ndarray, h: np.ndarray) -> tuple:
    """Flat-then-straight least-squares fit: returns (d_p, H0, t).

    Model ``h = H0 - t * max(0, d - d_p)``: the plateau edge ``d_p`` is where
    the slope starts. ``_HINGE_TRIALS`` evenly spaced distances are tried as
    ``d_p``; the least squared error wins. A hinge needs 3 points beyond it
    and a falling slope; ``t = 0`` means no flank was found.
    """
    if len(d) < MIN_FIT_POINTS:
        return 0.0, float(h.max()) if len(h) else 0.0, 0.0
    # A fine even grid, so the edge is not tied to where envelope points are.
    cand = np.linspace(0.0, float(d.max()), _HINGE_TRIALS)
    u = np.maximum(d[None, :] - cand[:, None], 0.0)  # one row per trial hinge
    ub = u.mean(axis=1, keepdims=True)
    uc = u - ub
    hc = h - h.mean()
    suu = (uc * uc).sum(axis=1)
    suh = (uc * hc).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        sse = (hc * hc).sum() - suh * suh / suu
        slope = suh / suu
    valid = ((d[None, :] > cand[:, None]).sum(axis=1) >= 3) & (suu > 0) & (suh < 0)
    if not valid.any():
        return 0.0, float(h.max()), 0.0
    k = int(np.where(valid, sse, np.inf).argmin())
    t = -float(slope[k])
    h0 = float(h.mean() - slope[k] * ub[k, 0])
    return float(cand[k]), h0, t


def _line(u: np.ndarray, v: np.ndarray) -> tuple:
    """Least-squares slope of v on u and the R² of the line."""
    uc, vc = u - u.mean(), v - v.mean()
    suu = float((uc * uc).sum())
    if suu == 0:
        return math.inf, 0.0
    slope = float((uc * vc).sum()) / suu
    svv = float((vc * vc).sum())
    sse = float(((vc - slope * uc) ** 2).sum())
    r2 = 1.0 - sse / svv if svv > 0 else 1.0
    return slope, r2


# --------------------------------------------------------------- boundary angle


@dataclass(frozen=True)
class BoundaryAngle:
    """Angle of repose from a traced photograph boundary, degrees."""

    left: float
    right: float
    mean: float
    left_r2: float
    right_r2: float
    n_left: int
    n_right: int

    def to_dict(self) -> dict:
        return {
            "left": float(self.left),
            "right": float(self.right),
            "mean": float(self.mean),
            "left_r2": float(self.left_r2),
            "right_r2": float(self.right_r2),
            "n_left": int(self.n_left),
            "n_right": int(self.n_right),
        }


def boundary_angle(csv_path: str | os.PathLike) -> BoundaryAngle:
    """Lab method: regress y on x per side of a traced boundary, tan(angle) = |slope|.

    Long form: columns ``side`` (left/right), ``x``, ``y``. Wide form: columns
    ``left_x, left_y, right_x, right_y`` (a shorter side leaves blank cells).
    Any consistent length unit, y up.
    """
    name = str(csv_path)
    p = Path(csv_path)
    if not p.is_file():
        raise InputError("no such file" if not p.exists() else "not a file", file=name)
    try:
        # Blank lines are kept, then dropped, so index + 2 stays the file line. index_col=False:
        # a row with more fields than the header is refused, not taken as an index.
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", pd.errors.ParserWarning)
            table = pd.read_csv(
                p, dtype=str, keep_default_na=False, skipinitialspace=True,
                skip_blank_lines=False, encoding="utf-8-sig", index_col=False,
            )
    except pd.errors.EmptyDataError:
        raise InputError("empty file, no boundary points", file=name) from None
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise InputError(f"not a readable CSV: {str(exc).splitlines()[0]}", file=name) from None
    if any(issubclass(w.category, pd.errors.ParserWarning) for w in caught):
        raise InputError(f"rows have more fields than the header's {len(table.columns)} columns; allowed: one "
                         f"field per header column", file=name)
    table.columns = [str(c).strip().lower() for c in table.columns]
    table = table[(table.apply(lambda col: col.str.strip()) != "").any(axis=1)]
    if table.empty:
        raise InputError("no boundary points below the header", file=name)

    if {"left_x", "left_y", "right_x", "right_y"} <= set(table.columns):
        sides = {s: _wide_side(table, s, name) for s in ("left", "right")}
    else:
        for col in ("side", "x", "y"):
            if col not in table.columns:
                raise InputError(
                    f"missing column '{col}' (need side,x,y or left_x,left_y,right_x,right_y; "
                    f"have: {','.join(table.columns)})",
                    file=name,
                    field=col,
                )
        side = table["side"].str.strip().str.lower()
        bad = ~side.isin(["left", "right"])
        if bad.any():
            row = bad.idxmax()
            raise InputError(
                f"line {row + 2}: side must be 'left' or 'right', got {table['side'].loc[row]!r}",
                file=name,
                field="side",
            )
        xs, ys = _numeric(table, "x", name), _numeric(table, "y", name)
        sides = {s: (xs[(side == s).to_numpy()], ys[(side == s).to_numpy()]) for s in ("left", "right")}

    fits = {}
    for s, (xs, ys) in sides.items():
        if len(xs) < 2:
            raise InputError(f"fewer than 2 points on the {s} side: {len(xs)}", file=name, field=s)
        slope, r2 = _line(xs, ys)
        if not math.isfinite(slope):
            raise InputError(f"all {s} points share one x; cannot fit a line", file=name, field=s)
        fits[s] = (math.degrees(math.atan(abs(slope))), r2, len(xs))
    (la, lr2, ln), (ra, rr2, rn) = fits["left"], fits["right"]
    return BoundaryAngle(la, ra, (la + ra) / 2.0, lr2, rr2, ln, rn)


def _numeric(table: pd.DataFrame, col: str, name: str, rows=None) -> np.ndarray:
    """Column as floats; InputError names the first bad cell (CSV line, column)."""
    raw = table[col].str.strip() if rows is None else table[col].str.strip()[rows]
    vals = pd.to_numeric(raw, errors="coerce")
    bad = ~np.isfinite(vals.to_numpy(dtype=float))
    if bad.any():
        row = int(raw.index[np.flatnonzero(bad)[0]])
        cell = raw.loc[row]
        what = "empty cell" if cell == "" else f"non-numeric value {cell!r}"
        raise InputError(f"line {row + 2}: {what}", file=name, field=col)
    big = np.abs(vals.to_numpy(dtype=float)) > MAX_TRACE
    if big.any():
        row = int(raw.index[np.flatnonzero(big)[0]])
        raise InputError(f"line {row + 2}: value {raw.loc[row]} is out of range; allowed: |{col}| <= {MAX_TRACE:g} "
                         f"(pixels or mm of the photograph)", file=name, field=col)
    return vals.to_numpy(dtype=float)


def _wide_side(table: pd.DataFrame, side: str, name: str):
    """Points of one side in the wide form; rows blank on both cells are padding."""
    cx, cy = f"{side}_x", f"{side}_y"
    used = (table[cx].str.strip() != "") | (table[cy].str.strip() != "")
    return _numeric(table, cx, name, used), _numeric(table, cy, name, used)


# ------------------------------------------------------------------ bean orientation


def alignment(atoms: pd.DataFrame) -> tuple[float, int]:
    """Horizontal alignment of the beans' long axes: ``S = |mean(exp(2 i phi))|``.

    ``phi`` is the azimuth of each clump's long axis, taken as the line through its two
    farthest-apart sphere centres (the paper's bean: the two end spheres). S is 0 for
    axes spread evenly, 1 when all are parallel, and about ``1/sqrt(N)`` for N beans
    poured at random. Returns (S, N); clumps whose axis is near vertical are skipped."""
    if "mol" not in atoms:
        raise InputError("alignment needs the clump id column 'mol'", field="mol")
    xs = atoms[["mol", "x", "y", "z"]].to_numpy(float)
    xs = xs[np.argsort(xs[:, 0], kind="stable")]
    cuts = np.flatnonzero(np.diff(xs[:, 0])) + 1
    phases = []
    for body in np.split(xs, cuts):
        if len(body) < 2:
            continue
        p = body[:, 1:]
        d2 = ((p[:, None, :] - p[None, :, :]) ** 2).sum(axis=2)
        i, j = np.unravel_index(int(np.argmax(d2)), d2.shape)
        ax, ay = p[j, 0] - p[i, 0], p[j, 1] - p[i, 1]
        if math.hypot(ax, ay) < 0.5 * math.sqrt(d2[i, j]):  # within 30 deg of vertical: no azimuth
            continue
        phases.append(2.0 * math.atan2(ay, ax))
    if not phases:
        raise InputError("no clump with a horizontal long axis to measure alignment")
    ph = np.asarray(phases)
    return float(abs(np.exp(1j * ph).mean())), int(len(ph))
