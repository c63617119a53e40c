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
2. Axis. The geometric median (x, y) of the spheres in the upper 30 % of
   the pile height: the centre of the top, so it sits on the apex of a sharp
   cone, in the middle of the flat top of a truncated one, and is not dragged
   far sideways by the long flank of an asymmetric pile.
3. Side views. For a view the image's horizontal coordinate is
   ``s = (x - xa) cos(view) + (y - ya) sin(view)``; the camera looks along the
   perpendicular horizontal direction ``t``, so depth is lost as in a photograph.
   Sphere tops ``z + r`` are binned in ``s`` (bins anchored at the axis, so no
   bin straddles it) and the highest top of each bin is an envelope point, kept
   at that sphere's own ``s`` rather than the bin centre, so the point lies on
   the silhouette. Left flank is ``s < 0``, right flank ``s > 0``. This maximum
   over all depths reads cones of known slope 0.2-0.3° flat (the depth window near
   the silhouette widens with the distance from the axis). ``view_slab=W``
   (section views, ``SECTION_VIEW_DIAMETERS`` = 6 tested) sees only the spheres
   within an arc distance of W diameters from the plane ``t = 0``, each at its
   distance ``sign(s) hypot(s, t)`` from the axis: unbiased on cones, but not
   the photograph's measurand (docs/estimator.md).
4. Pooled radial envelope. Highest top per polar cell (ring width ``bin_width``,
   at least two diameters along the ring), then per ring the median over the
   cells. Not the highest top of the whole ring: an outer ring holds more
   spheres, so its extreme sits higher above the surface and the slope comes
   out flatter; equal cells hold equally many spheres.
5. Flank fit. The plateau edge ``d_p`` (where the slope starts) comes from a
   hinge fit ``h = H0`` for ``d < d_p``, ``H0 - t (d - d_p)`` beyond, over the
   envelope above the toe; for a sharp cone ``d_p`` is near zero. The shoulder
   is rounded: a hinge with a fitted parabolic rounding of half-width ``δ``
   (``_round_hinge``) is fitted to every flank, and the pile's shoulder end is the
   median over the flanks of ``d_p + max(δ, one bin)`` (one flank alone is too
   noisy). The fitted stretch of each flank runs from its own plateau edge plus
   one bin, the pile's shoulder end, or where its hinge line falls below the band
   top, whichever is farthest out (its own start if the shoulder would leave fewer
   than ``AUTO_MIN_POINTS``), to where the line reaches the band bottom. Points are
   chosen by distance, not by their own noisy height (choosing by height flattens
   the slope). The band is ``band`` times the apex height (the highest sphere top
   above the floor), but never below 1.5 sphere diameters: the toe is a single
   layer of beans on the floor with tops about one diameter up whatever the slope.
   A least-squares line over the stretch gives ``angle = atan(|slope|)`` and R²
   (``TOE_FIT_DIAMETERS``: where the line ends; measured and left at the toe layer's
   bound, docs/estimator.md "Shallow piles"). A 0° flank too sparse to fit is
   replaced by the fitted flank pointing nearest to it.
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
from .util import check_columns_once, csv_header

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
    "DEFAULT_VIEWS",
    "quality",
    "alignment",
    "pile_arrays",
    "main_pile",
    "surface_envelope",
    "fit_hinge",
    "fit_line",
]

# Default envelope bin width, in sphere diameters (for the beans: 5.65 mm).
# Narrower bins hold too few surface spheres (the radial cells then read low);
# wider ones leave few points on a lab-size flank (~10 at one diameter). On the
# synthetic piles 0.75-1.5 diameters agree within 0.1 degree.
DEFAULT_BIN_DIAMETERS = 1.0
# Fit band, fractions of the apex height: above the toe, below the shoulder.
DEFAULT_BAND = (0.15, 0.85)
# Bumped whenever a change moves the angle read from a given dump: a cached result.json of another
# version is measured again from its dump (jobs.stale_estimate), so a stage never mixes estimators.
ESTIMATOR_VERSION = "2026-12-21.180views.shoulder.flank0"
# Side views, evenly spaced over 180°. Turning a real pile about its axis within one view
# spacing moves the reading by sd 0.54° with 4 views; DEFAULT_VIEWS is the smallest count
# tested that brings it to 0.05° or less on the worst of 10 real piles (docs/estimator.md,
# bench/bench_estimator.py rotation: 90 views 0.063°, 180 views 0.035°).
DEFAULT_VIEWS = 180
# The automatic bin width is the widest whose radial envelope has this many rings in the band.
AUTO_MIN_POINTS = 6

MAX_COORD = 1e4  # m: |x|, |y|, |z|, radius and box bounds of a dump (a pile is under a metre across)
MAX_TRACE = 1e9  # |x|, |y| of a traced boundary, in its own unit (pixels, mm)
MAX_FLOOR = 1000.0  # m: |floor_z| (a pile is a fraction of a metre; beyond this it is a typo)
MIN_PILE_SPHERES = 30  # fewer spheres than this cannot make a measurable pile
MIN_FIT_POINTS = 4  # envelope points needed for one flank line
AXIS_TOP_FRACTION = 0.3  # spheres in the upper 30 % of the pile locate the axis
RADIAL_CELL_DIAMETERS = 2.0  # radial-envelope cells at least this long along the ring
TOE_LAYER_DIAMETERS = 1.5  # band bottom at least this many sphere diameters up
# Where the band lines stop, in sphere diameters up. Measured (issue 25 item 8, docs/estimator.md
# "Shallow piles"): stopping at 2 diameters, above the toe layer's one-sphere step, did not reduce the
# bias of poured shallow piles (both within 0.35 deg) and read terraced ones 0.7-1.9 deg steep, so the line
# ends at the toe layer's bound, as before; the knob stays for bench/bench_shallow_piles.py to compare.
TOE_FIT_DIAMETERS = TOE_LAYER_DIAMETERS
# ... and, if it is set higher, the line keeps at least this many points of its stretch (those nearest the axis)
TOE_FIT_MIN_POINTS = AUTO_MIN_POINTS
_HINGE_TRIALS = 200  # plateau-edge positions tried per flank
_ROUND_TRIALS = 11  # shoulder roundings tried per plateau edge (0, 0.1, ..., 1 times d_p)
# Section views (``repose_angle(view_slab=...)``, default off): a side view sees only the spheres
# within an arc distance of this many diameters from the vertical plane through the axis (the
# plane where a cone's silhouette lies), each at its distance from the axis. With every sphere
# (0, a photograph's silhouette, the default) the envelope is a maximum over a depth that grows
# with the distance from the axis, so it sits closer to the surface farther out and reads cones
# of known slope 0.2-0.3° flat. An arc distance, not a depth |t|: a slab of constant depth holds
# up to pi/2 times more spheres per distance bin near the axis, which read small cones
# 0.25-0.3° steep. 6 diameters keeps turned real piles' 90-view readings near sd 0.05°. Not the
# default: it moves the real piles by +0.74° (more than on cones), reads the steep side of an
# asymmetric pile up to 2.7° high, and a lab photograph sees the silhouette (docs/estimator.md).
SECTION_VIEW_DIAMETERS = 6.0
VIEW_SLAB_DIAMETERS = 0.0
VIEW_ARC = True  # False: the constant-depth slab |t| <= VIEW_SLAB_DIAMETERS diameters

# Integer-valued per-atom quantities of LAMMPS/LIGGGHTS dumps.
_INT_COLUMNS = frozenset({"id", "type", "mol", "proc", "procp1", "ix", "iy", "iz"})
# positions and radii, m (scaled xs, ys, zs are fractions of the box)
_LENGTH_COLUMNS = frozenset({"x", "y", "z", "xu", "yu", "zu", "radius"})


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
        problem = snaps[-1].problem
        assert problem is not None  # none is complete: the last has its problem
        raise InputError(problem, file=name)
    return lines, complete


def _read_lines(path) -> list[str]:
    name = str(path)
    p = Path(path)
    if not p.exists():
        raise InputError("no such file", file=name)
    if not p.is_file():
        raise InputError("not a file", file=name)
    import zlib

    opener = gzip.open if p.suffix == ".gz" else open
    try:
        with opener(p, "rt", encoding="utf-8", errors="replace") as fh:
            text = fh.read()
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror or exc}", file=name) from None
    except (EOFError, zlib.error) as exc:  # a .gz cut short or damaged (EOFError would read as Ctrl-D)
        raise InputError(f"not a whole gzip file ({exc}); allowed: a complete .gz of a text dump", file=name) from None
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
        for item, attr in (
            ("ITEM: NUMBER OF ATOMS", "n_atoms"),
            ("ITEM: BOX BOUNDS", "box"),
            ("ITEM: ATOMS", "columns"),
        ):
            if head.startswith(item) and getattr(snap, attr) is not None:  # its snapshot's TIMESTEP line was lost
                raise InputError(
                    f"line {i + 1}: a second '{item}' in the snapshot at timestep {snap.timestep} (a "
                    f"snapshot cut short mid-line?); allowed: 'ITEM: TIMESTEP' before each snapshot",
                    file=name,
                )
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
                raise InputError(
                    f"line {i + 1}: 'ITEM: ATOMS' header lists column {twice!r} twice; allowed: each column once",
                    file=name,
                    field=twice,
                )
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
    # every header was there (rows is set with columns)
    assert snap.n_atoms is not None and snap.columns is not None and snap.rows is not None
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
            raise InputError(
                f"line {i + k + 2}: box bounds {lo:g} {hi:g} are out of range; allowed: finite bounds "
                f"within +-{MAX_COORD:g} m",
                file=name,
            )
        box.append((lo, hi))
    return tuple(box)


def _parse_snapshot(lines: list[str], snap: _Snapshot, name: str) -> Dump:
    # a complete snapshot (problem None): every header field is set
    assert snap.timestep is not None and snap.n_atoms is not None and snap.box is not None
    assert snap.columns is not None and snap.rows is not None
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
        raise InputError(
            f"line {first + r + 1}: value {tokens[r * ncol + c]} m is out of range; allowed: "
            f"|{cols[c]}| <= {MAX_COORD:g} m",
            file=name,
            field=cols[c],
        )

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
        assert snap.columns is not None  # a complete snapshot (_parse_snapshot)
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
    whole: float = math.nan  # degrees: the paper's line through the whole boundary of this flank

    def to_dict(self) -> dict:
        return {
            "view": float(self.view),
            "side": self.side,
            "angle": float(self.angle),
            "r2": float(self.r2),
            "n_points": int(self.n_points),
            "plateau_radius": float(self.plateau_radius),
            "whole": _num(self.whole),
        }


@dataclass(frozen=True)
class PileAngle:
    """Angle of repose of one pile; angles in degrees, lengths in metres.

    ``left``/``right`` are the two flanks of the 0° view (the image's horizontal axis
    along the dump's x, the camera looking along y), as one photograph would read them
    (a flank of that view too sparse to fit is replaced by the fitted flank pointing
    nearest to it, :func:`_nearest_flank`; ``whole_left``/``whole_right`` likewise);
    ``mean`` is over every flank of every view. ``steep``/``gentle`` are the largest and
    smallest flank angle after averaging each flank with its neighbours within
    ``SIDE_ARC`` degrees of outward azimuth (one flank fit scatters by 2-4° on a real
    pile), and ``steep_azimuth``/``gentle_azimuth`` where they point (degrees, from +x
    towards +y). ``quality`` is "good" or "poor: <why>" (see :func:`quality`)."""

    left: float  # left flank of the 0° view (s < 0, towards -x)
    right: float  # right flank of the 0° view (s > 0, towards +x)
    mean: float  # mean of all flank angles
    std: float  # sample SD of all flank angles (0 with one flank)
    r2: float  # mean R² of the flank fits
    radial: float  # pooled radial-envelope angle, all azimuths
    radial_r2: float
    apex_height: float  # highest sphere top above the floor
    axis: tuple  # (x, y) of the pile axis
    n_spheres: int  # spheres in the pile after dropping strays
    n_strays: int  # spheres dropped as strays
    flanks: tuple  # FlankFit per view and side (flanks too sparse to fit are left out)
    plateau_radius: float  # radius of the flat top from the radial envelope
    bin_width: float  # m
    band: tuple  # requested band, fractions of the apex height
    fit_heights: tuple  # (low, high) m above the floor actually fitted
    n_views: int = 0
    steep: float = math.nan
    steep_azimuth: float = math.nan
    gentle: float = math.nan
    gentle_azimuth: float = math.nan
    n_skipped: int = 0  # flanks left out: too few envelope points at this bin width
    whole: float = math.nan  # the paper's whole-boundary fit, mean over the flanks of every view
    whole_left: float = math.nan  # ... of the 0° view
    whole_right: float = math.nan
    quality: str = "good"

    @property
    def points_per_flank(self) -> float:
        return float(np.median([f.n_points for f in self.flanks])) if self.flanks else 0.0

    def to_dict(self) -> dict:
        # per view one row, columns as lists: 90 views stay a few kB in result.json
        views = sorted({f.view for f in self.flanks})
        by = {(f.view, f.side): f for f in self.flanks}

        def col(side, attr, digits):
            return [round(float(getattr(by[(v, side)], attr)), digits) if (v, side) in by else None for v in views]

        table: dict[str, list] = {"view": [round(float(v), 6) for v in views]}
        for side in ("left", "right"):
            table[side] = col(side, "angle", 4)
            table[f"{side}_r2"] = col(side, "r2", 4)
            table[f"{side}_n"] = [int(by[(v, side)].n_points) if (v, side) in by else None for v in views]
            table[f"{side}_plateau"] = col(side, "plateau_radius", 6)
            table[f"{side}_whole"] = col(side, "whole", 4)
        return {
            "left": float(self.left),
            "right": float(self.right),
            "mean": float(self.mean),
            "std": float(self.std),
            "r2": float(self.r2),
            "radial": float(self.radial),
            "radial_r2": float(self.radial_r2),
            "steep": _num(self.steep),
            "steep_azimuth": _num(self.steep_azimuth),
            "gentle": _num(self.gentle),
            "gentle_azimuth": _num(self.gentle_azimuth),
            "whole": _num(self.whole),
            "whole_left": _num(self.whole_left),
            "whole_right": _num(self.whole_right),
            "quality": self.quality,
            "points_per_flank": self.points_per_flank,
            "n_views": int(self.n_views),
            "n_skipped": int(self.n_skipped),
            "apex_height": float(self.apex_height),
            "axis": [float(self.axis[0]), float(self.axis[1])],
            "n_spheres": int(self.n_spheres),
            "n_strays": int(self.n_strays),
            "flanks": table,
            "plateau_radius": float(self.plateau_radius),
            "bin_width": float(self.bin_width),
            "band": [float(self.band[0]), float(self.band[1])],
            "fit_heights": [float(self.fit_heights[0]), float(self.fit_heights[1])],
        }


def _num(v) -> float | None:
    """JSON has no NaN: a figure that does not exist is null."""
    return float(v) if v is not None and math.isfinite(float(v)) else None


# Quality of an angle (see quality()): below these a reading is "poor".
QUALITY_MIN_POINTS = 6  # median envelope points per flank fit
QUALITY_MIN_R2 = 0.8  # mean R² of the flank fits
QUALITY_MAX_SPREAD = 5.0  # degrees: sample SD of the flank angles
QUALITY_MAX_SKIPPED = 0.1  # fraction of flanks too sparse to fit
SIDE_ARC = 22.5  # degrees each way: the flanks averaged into one side's steep/gentle figure


def quality(points_per_flank: float, r2: float, spread: float, skipped: float = 0.0) -> str:
    """ "good", or "poor: <why>" naming every figure past its limit.

    The limits: a line through fewer than 6 points per flank, a mean R² below 0.8 or a
    spread of the flank angles above 5° reads several degrees off on piles of known
    slope (a 27° pile of 40 mm radius reads 23.3° from 4-5 points, R² 0.64); the real
    250-1000-bean piles of docs/instrument.md have 8-12 points, R² 0.85-0.95 and a
    spread of 2-4°."""
    why = []
    if points_per_flank < QUALITY_MIN_POINTS:
        why.append(f"{points_per_flank:g} points per flank (need {QUALITY_MIN_POINTS})")
    if r2 < QUALITY_MIN_R2:
        why.append(f"R² {r2:.2f} (need {QUALITY_MIN_R2})")
    if spread > QUALITY_MAX_SPREAD:
        why.append(f"flank angles spread sd {spread:.1f}° (limit {QUALITY_MAX_SPREAD:g}°)")
    if skipped > QUALITY_MAX_SKIPPED:
        why.append(f"{100 * skipped:.0f} % of flanks too sparse to fit (limit {100 * QUALITY_MAX_SKIPPED:.0f} %)")
    return "poor: " + "; ".join(why) if why else "good"


def _sides(flanks) -> tuple:
    """(steep, its azimuth, gentle, its azimuth): each flank averaged with those pointing
    within SIDE_ARC degrees of it, then the largest and the smallest."""
    az = np.array([f.view + (180.0 if f.side == "left" else 0.0) for f in flanks])
    ang = np.array([f.angle for f in flanks])
    if len(az) == 0:
        return (math.nan,) * 4
    gap = np.abs((az[:, None] - az[None, :] + 180.0) % 360.0 - 180.0)
    near = gap <= SIDE_ARC + 1e-9
    smooth = (near * ang[None, :]).sum(axis=1) / near.sum(axis=1)
    i, j = int(smooth.argmax()), int(smooth.argmin())
    return float(smooth[i]), float(az[i] % 360.0), float(smooth[j]), float(az[j] % 360.0)


class SparseFlank(InputError):
    """A flank with too few envelope points for a line at this bin width."""


# bin widths tried in turn, in sphere diameters, when the caller leaves bin_width unset:
# small piles (a few bean layers, as in the smoke case) need finer bins to get points
AUTO_BIN_DIAMETERS = (1.0, 0.5, 0.25)


def repose_angle(
    atoms: pd.DataFrame,
    floor_z: float = 0.0,
    *,
    n_views: int = DEFAULT_VIEWS,
    bin_width: float | None = None,
    band: tuple = DEFAULT_BAND,
    view_slab: float | None = None,
) -> PileAngle:
    """Angle of repose of a pile of spheres on the floor ``z = floor_z``.

    ``view_slab``: a side view sees the spheres within an arc distance of this many sphere
    diameters from the vertical plane through the axis (default ``VIEW_SLAB_DIAMETERS``, 0;
    ``SECTION_VIEW_DIAMETERS`` = 6 is the tested width); 0
    takes every sphere, the silhouette a photograph sees (the estimator before issue 12 item 2).

    With ``bin_width`` unset, the widths of ``AUTO_BIN_DIAMETERS`` sphere diameters are
    tried in turn, and the first at which at least half of the flanks have
    ``AUTO_MIN_POINTS`` envelope points or more is used. A fraction over many views, not
    "every flank", so that turning the pile a little does not switch the width (one thin
    flank used to send the whole pile to half-width bins, 1.3° lower on a real pile). The
    width used is reported in ``PileAngle.bin_width``. See :func:`_repose_angle` for the method.
    """
    _check_views_floor(n_views, floor_z)
    if bin_width is not None:
        return _repose_angle(atoms, floor_z, n_views=n_views, bin_width=bin_width, band=band, view_slab=view_slab)
    diameter = 2.0 * float(np.median(pile_arrays(atoms)[3])) if len(atoms) else 0.0
    for factor in AUTO_BIN_DIAMETERS[:-1]:
        try:
            return _repose_angle(
                atoms,
                floor_z,
                n_views=n_views,
                bin_width=factor * diameter or None,
                band=band,
                min_radial=AUTO_MIN_POINTS,
                view_slab=view_slab,
            )
        except SparseFlank:
            pass
    return _repose_angle(
        atoms,
        floor_z,
        n_views=n_views,
        bin_width=AUTO_BIN_DIAMETERS[-1] * diameter or None,
        band=band,
        min_radial=0,
        view_slab=view_slab,
    )  # the last width: a SparseFlank is raised


def _check_views_floor(n_views, floor_z) -> None:
    from .limits import MAX_VIEWS, check_int

    check_int(n_views, 1, MAX_VIEWS, field="n_views")
    try:
        z = float(floor_z)
    except (TypeError, ValueError):
        raise InputError(f"value {floor_z!r} is not a number; allowed: a floor height in m", field="floor_z") from None
    if not (math.isfinite(z) and abs(z) <= MAX_FLOOR):
        raise InputError(
            f"value {z:g} m is out of range; allowed: a floor height in [-{MAX_FLOOR:g}, {MAX_FLOOR:g}] m",
            field="floor_z",
        )


def _repose_angle(
    atoms: pd.DataFrame,
    floor_z: float,
    *,
    n_views: int,
    bin_width: float | None,
    band: tuple,
    min_radial: int = 0,
    view_slab: float | None = None,
) -> PileAngle:
    """The measurement at one bin width (``None``: ``DEFAULT_BIN_DIAMETERS`` median
    sphere diameters). ``atoms`` needs columns x, y, z, radius (m); ``mol`` (clump
    id), if present, keeps the spheres of a bean together when strays are dropped.
    ``n_views`` side views have azimuths equally spaced over 180°; ``band`` is the
    fitted height range as fractions of the apex height."""
    x, y, z, rad, mol = pile_arrays(atoms)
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

    keep = main_pile(x, y, z, rad, mol)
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
    lo = max(lo_frac * apex, TOE_LAYER_DIAMETERS * diameter)  # never into the toe layer
    stop = max(lo, TOE_FIT_DIAMETERS * diameter)  # the band lines stop above the toe's last layer
    hi = hi_frac * apex
    if lo >= hi:
        raise InputError(
            f"pile too low to measure: apex {apex * 1e3:.1f} mm above the floor leaves no "
            f"flank between the toe layer ({lo * 1e3:.1f} mm) and the band top ({hi * 1e3:.1f} mm)"
        )
    slab = VIEW_SLAB_DIAMETERS if view_slab is None else float(view_slab)
    if not (math.isfinite(slab) and slab >= 0):
        raise InputError(f"view_slab must be >= 0 sphere diameters, got {view_slab}", field="view_slab")
    if slab:  # a section is taken through the axis: it must go through the apex (docs/estimator.md)
        xa, ya = _apex_axis(x, y, top, (xa, ya), lo, bin_width, n_views)
    dx, dy = x - xa, y - ya

    arc = max(bin_width, RADIAL_CELL_DIAMETERS * diameter)
    env_r, env_h = _radial_envelope(dx, dy, top, bin_width, arc)
    radial, radial_r2, n_radial, plateau = _fit_flank(
        env_r, env_h, lo, hi, bin_width, "pooled radial envelope", rounded=True, stop=stop
    )[:4]

    sections = []  # (view, side, d, h) of every flank
    for k in range(n_views):
        view = 180.0 * k / n_views
        phi = math.radians(view)
        s = dx * math.cos(phi) + dy * math.sin(phi)
        if slab:
            t = -dx * math.sin(phi) + dy * math.cos(phi)
            rho = np.hypot(s, t)
            if VIEW_ARC:  # arc distance from the view plane: equal area per distance bin
                near = rho * np.arctan2(np.abs(t), np.abs(s)) <= slab * diameter
            else:
                near = np.abs(t) <= slab * diameter
            s_near = np.copysign(rho[near], s[near])
            env_s, env_h = surface_envelope(s_near, top[near], bin_width)
        else:
            env_s, env_h = surface_envelope(s, top, bin_width)
        for side, on_side in (("left", env_s < 0), ("right", env_s > 0)):
            sections.append((view, side, np.abs(env_s[on_side]), env_h[on_side]))
    shoulder = _shoulder(sections, lo, bin_width)

    flanks, sparse = [], []
    for view, side, d, h in sections:
        where = f"{side} flank of the {view:g}° view"
        try:
            f_angle, f_r2, f_n, f_plateau = _fit_flank(d, h, lo, hi, bin_width, where, shoulder=shoulder, stop=stop)[:4]
        except SparseFlank as exc:
            sparse.append(exc)  # one thin flank among many views is left out, counted in quality
            continue
        whole = fit_line(d, h)[0] if len(d) >= 2 else math.nan  # the paper: the whole boundary, toe to apex
        flanks.append(FlankFit(view, side, f_angle, f_r2, f_n, f_plateau, whole=math.degrees(math.atan(abs(whole)))))
    n_flanks = 2 * n_views
    thin = len(sparse) + sum(f.n_points < min_radial for f in flanks)
    if thin > n_flanks // 2 or len(flanks) < max(1, n_flanks - n_flanks // 2):
        raise (
            sparse[0]
            if sparse
            else SparseFlank(
                f"{thin} of {n_flanks} flanks have fewer than {min_radial} envelope points at bin width "
                f"{bin_width * 1e3:.2f} mm"
            )
        )  # too many thin flanks at this width: try a finer one
    # A 0° flank too sparse to fit is replaced by the fitted flank pointing nearest to it (raising sent
    # the whole pile to finer bins, so that turning a small pile made its reading jump by about 1°)
    view0 = {side: _nearest_flank(flanks, 0.0, side) for side in ("left", "right")}

    angles = np.array([f.angle for f in flanks])
    steep, steep_az, gentle, gentle_az = _sides(flanks)
    spread = float(angles.std(ddof=1)) if len(angles) > 1 else 0.0
    mean_r2 = float(np.mean([f.r2 for f in flanks]))
    ppf = float(np.median([f.n_points for f in flanks]))
    return PileAngle(
        left=float(view0["left"].angle),
        right=float(view0["right"].angle),
        mean=float(angles.mean()),
        std=spread,
        r2=mean_r2,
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
        fit_heights=(stop, hi),
        n_views=int(n_views),
        steep=steep,
        steep_azimuth=steep_az,
        gentle=gentle,
        gentle_azimuth=gentle_az,
        n_skipped=len(sparse),
        whole=float(np.nanmean([f.whole for f in flanks])),
        whole_left=float(view0["left"].whole),
        whole_right=float(view0["right"].whole),
        quality=quality(ppf, mean_r2, spread, len(sparse) / n_flanks),
    )


def _nearest_flank(flanks, view: float, side: str) -> FlankFit:
    """The flank of ``view``'s ``side`` if it was fitted, else the fitted flank whose outward
    azimuth (``view``, plus 180° on the left) is nearest to it; ties go to the same side, then
    to the lower view. ``flanks`` is not empty (``_repose_angle`` raises before)."""

    def outward(v, s):
        return (v + (180.0 if s == "left" else 0.0)) % 360.0

    want = outward(view, side)

    def key(f):
        gap = abs((outward(f.view, f.side) - want + 180.0) % 360.0 - 180.0)
        return (gap, f.side != side, f.view)

    return min(flanks, key=key)


def pile_arrays(atoms: pd.DataFrame):
    """(x, y, z, radius, mol) of an atoms table as float arrays (mol None when absent); InputError when bad."""
    missing = [c for c in ("x", "y", "z", "radius") if c not in atoms]
    if missing:
        raise InputError(f"atoms table lacks column(s) {', '.join(missing)}", field=missing[0])
    cols = {}
    for c in ("x", "y", "z", "radius"):
        v = pd.to_numeric(atoms[c], errors="coerce").to_numpy(dtype=float)
        if not np.all(np.isfinite(v)):
            raise InputError("non-numeric or non-finite value in atoms table", field=c)
        if np.any(np.abs(v) > MAX_COORD):
            raise InputError(
                f"value {float(v[np.abs(v) > MAX_COORD][0]):g} m is out of range; allowed: |{c}| <= {MAX_COORD:g} m",
                field=c,
            )
        cols[c] = v
    if np.any(cols["radius"] <= 0):
        raise InputError("sphere radius must be > 0 m", field="radius")
    mol = None
    if "mol" in atoms:
        mol = pd.to_numeric(atoms["mol"], errors="coerce").to_numpy(dtype=float)
        if not np.all(np.isfinite(mol)):
            raise InputError("non-numeric or non-finite value in atoms table", field="mol")
    return cols["x"], cols["y"], cols["z"], cols["radius"], mol


def main_pile(x, y, z, rad, mol) -> np.ndarray:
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
    """Centre of the top of the pile: the geometric median of the (x, y) of its upper part.

    A median, so a long flank on one side does not drag it far; the geometric one, not
    the coordinate-wise one, because it turns with the pile: the coordinate-wise median of
    a turned pile is another point, which moved real piles' readings by up to 0.1°.
    """
    upper = top >= (1.0 - AXIS_TOP_FRACTION) * apex
    px, py = x[upper], y[upper]
    cx, cy = float(np.median(px)), float(np.median(py))
    for _ in range(100):  # Weiszfeld's iteration
        w = 1.0 / np.maximum(np.hypot(px - cx, py - cy), 1e-9)
        nx, ny = float((w * px).sum() / w.sum()), float((w * py).sum() / w.sum())
        done = math.hypot(nx - cx, ny - cy) < 1e-9
        cx, cy = nx, ny
        if done:
            break
    return cx, cy


APEX_ROUNDS = 3  # refinements of the apex axis: each splits the flanks again at the last axis (stops at 0.1 mm)


def _apex_axis(x, y, top, start, lo, width, n_views) -> tuple:
    """The vertical through the apex: where the two flank lines of the silhouettes meet.

    In a side view at azimuth v (image horizontal ``s`` along ``u = (cos v, sin v)``) the
    left and right flank lines of the silhouette meet above the apex's ``s``, whatever the
    assumed axis (a silhouette does not depend on it), on a sharp cone, a truncated or
    round top (the lines meet above its centre) and a cone with unequal flanks alike. Each
    view gives one projection ``apex . u``; the least-squares point of all views, with views
    more than 3 MADs off dropped, is the apex axis. Why not the centre of the top part (the
    start, :func:`_pile_axis`): on a pile with a gentle and a steep side that centre lies
    towards the gentle side (10-15 mm on the 0.19 m synthetic piles with 15° and 23°), and a
    section through it is distorted near the axis. The flank lines are the hinge fits
    (:func:`_round_hinge`) of each silhouette side above the toe layer."""
    xa, ya = start
    phis = np.radians(180.0 * np.arange(n_views) / n_views)
    for _ in range(APEX_ROUNDS):
        u, proj = [], []
        for phi in phis:
            c, sn = math.cos(phi), math.sin(phi)
            env_s, env_h = surface_envelope((x - xa) * c + (y - ya) * sn, top, width)
            lines = []
            for on in (env_s < 0, env_s > 0):
                on &= env_h >= lo
                d_p, h0, t, _ = _round_hinge(np.abs(env_s[on]), env_h[on])
                if t <= 0:
                    break
                lines.append((h0 + t * d_p, t))  # h = A - t |s|
            if len(lines) < 2:
                continue
            (a_l, t_l), (a_r, t_r) = lines  # left: A_l + t_l s, right: A_r - t_r s
            u.append((c, sn))
            proj.append((a_r - a_l) / (t_l + t_r) + xa * c + ya * sn)
        if len(u) < 2:
            return xa, ya
        u, proj = np.asarray(u), np.asarray(proj)
        keep = np.ones(len(u), bool)
        for _trim in range(2):
            sol = np.linalg.lstsq(u[keep], proj[keep], rcond=None)[0]
            res = proj - u @ sol
            mad = float(np.median(np.abs(res[keep] - np.median(res[keep])))) or math.inf
            keep = np.abs(res) <= 3.0 * 1.4826 * mad
            if keep.sum() < 2:
                break
        moved = math.hypot(sol[0] - xa, sol[1] - ya)
        xa, ya = float(sol[0]), float(sol[1])
        if moved < 1e-4:
            break
    return xa, ya


def surface_envelope(s: np.ndarray, top: np.ndarray, width: float):
    """Highest top per bin of ``s``: returns that sphere's (s, top) per bin."""
    _, idx = _top_per_bin(np.floor(s / width).astype(np.int64), top)
    return s[idx], top[idx]


def _top_per_bin(key: np.ndarray, top: np.ndarray):
    """Bins (ascending) and the index of the highest top in each, for integer bin keys; of equal
    highest tops, the last. One pass per bin table instead of a sort when the keys span a range not
    much wider than their count, as a pile's bins do: 15x faster (bench/bench_estimator.py speed)."""
    if len(key) == 0:
        return key[:0], np.zeros(0, dtype=np.intp)
    lo = int(key.min())
    k = key - lo
    n_bins = int(k.max()) + 1
    if n_bins > 4 * len(key) + 1024:  # sparse keys: sort by bin, highest top last
        order = np.lexsort((top, key))
        ks = key[order]
        last = np.ones(len(ks), dtype=bool)
        last[:-1] = ks[1:] != ks[:-1]
        return ks[last], order[last]
    best = np.full(n_bins, -np.inf)
    np.maximum.at(best, k, top)
    at_top = np.flatnonzero(top == best[k])
    idx = np.full(n_bins, -1, dtype=np.intp)
    np.maximum.at(idx, k[at_top], at_top)
    bins = np.flatnonzero(idx >= 0)
    return bins + lo, idx[bins]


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


def _shoulder(sections, lo, width) -> float:
    """Where the pile's rounded shoulder ends, m from the axis: the median over every flank
    of the end of its fitted rounding (:func:`_round_hinge`, at least one bin past the plateau
    edge). One figure for the pile: a single flank's rounding is too noisy to fit, and the
    median over 2 x n_views flanks moves smoothly when the pile is turned (one fit to the
    pooled radial envelope jumped between its grid values and moved 90-view readings of
    turned real piles by sd 0.1°)."""
    ends = []
    for _, _, d, h in sections:
        above = h >= lo
        if above.sum() >= MIN_FIT_POINTS:
            d_p, _, t, delta = _round_hinge(d[above], h[above])
            if t > 0:
                ends.append(d_p + max(width, delta))
    return float(np.median(ends)) if ends else 0.0


def _fit_flank(d, h, lo, hi, width, where, *, rounded=False, shoulder=0.0, stop=None):
    """Fit the sloped part of one flank: height ``h`` (m) against distance ``d`` from the axis.

    The band is turned into a range of distance through the hinge fit, so points
    are chosen by where they are, not by their own (noisy) height; choosing by
    height would flatten the fitted slope. ``rounded``: the hinge has a fitted
    rounded shoulder (:func:`_round_hinge`; done on the pooled radial envelope, whose
    points are medians over many cells: on one view's flank the rounding is too noisy
    to fit). ``shoulder`` (m from the axis): the flank starts no nearer than this
    (the pooled envelope's shoulder end, for the side views). ``stop`` (m above the
    floor; default ``lo``): where the fitted line ends (:func:`_flank_stretch`).
    Returns (angle in degrees, R², number of points down to ``lo``, plateau radius,
    shoulder end, number of points fitted).
    """
    sel, fit, d_p, delta = _flank_stretch(d, h, lo, hi, width, rounded=rounded, shoulder=shoulder, stop=stop)
    n = int(sel.sum())
    if n < MIN_FIT_POINTS:
        raise SparseFlank(
            f"too few envelope points to fit the {where}: {n} in the height band "
            f"{lo * 1e3:.1f}-{hi * 1e3:.1f} mm (need {MIN_FIT_POINTS}); pile too small "
            f"for bin width {width * 1e3:.2f} mm?"
        )
    slope, r2 = fit_line(d[fit], h[fit])
    return math.degrees(math.atan(abs(slope))), r2, n, d_p, max(d_p + width, d_p + delta), int(fit.sum())


def _flank_stretch(d, h, lo, hi, width, *, rounded=False, shoulder=0.0, stop=None):
    """The points of one flank between the band's top and its bottom ``lo`` (m above the floor),
    and those of them the line is fitted to, which stop where the hinge line reaches ``stop``
    (``TOE_FIT_DIAMETERS`` up; ``None`` or ``<= lo``: at ``lo``). Returns (stretch mask, fitted
    mask, plateau edge d_p, rounding δ).

    The hinge, the stretch's start and the stretch's count (the sparsity checks, hence the bin
    width and the flanks kept) use ``lo``; only the line's end moves up, so that it leaves out
    the one-sphere step at the end of the toe's last layer without changing anything else. The
    line has at least ``TOE_FIT_MIN_POINTS`` points (all of a shorter stretch): the stretch's
    nearest the axis when ``stop`` leaves fewer."""
    above_toe = h >= lo
    if rounded:
        d_p, h0, t, delta = _round_hinge(d[above_toe], h[above_toe])
    else:
        (d_p, h0, t), delta = fit_hinge(d[above_toe], h[above_toe]), 0.0
    # The fitted flank starts beyond the shoulder -- one bin beyond the plateau edge, the
    # end of the fitted rounding or the pooled envelope's shoulder end, whichever is
    # farthest out -- or where the hinge line falls below the band top if that is farther
    # still, and ends where it reaches the band bottom (the toe).
    own = max(d_p + width, d_p + (h0 - hi) / t) if t > 0 else math.inf
    start = max(own, d_p + delta, shoulder)
    end = d_p + (h0 - lo) / t if t > 0 else -math.inf
    sel = (d >= start) & (d <= end)
    if int(sel.sum()) < AUTO_MIN_POINTS and start > own:
        # the shoulder leaves fewer points beyond it on this flank than a good fit needs
        # (it would count as thin and switch the bin width): the flank's own start
        sel = (d >= own) & (d <= end)
    fit = sel
    if stop is not None and stop > lo and int(sel.sum()) >= MIN_FIT_POINTS:
        fit = sel & (d <= d_p + (h0 - stop) / t)
        least = min(TOE_FIT_MIN_POINTS, int(sel.sum()))
        if int(fit.sum()) < least:
            fit = sel & (d <= np.sort(d[sel])[least - 1])
    return sel, fit, d_p, delta


def fit_hinge(d: np.ndarray, h: np.ndarray) -> tuple:
    """(d_p, H0, t) of the sharp-edged hinge (:func:`_round_hinge` with ``δ = 0``)."""
    return _round_hinge(d, h, rounding=False)[:3]


def _round_hinge(d: np.ndarray, h: np.ndarray, rounding: bool = True) -> tuple:
    """Flat-then-straight least-squares fit with a rounded shoulder: returns (d_p, H0, t, δ).

    Model ``h = H0 - t * f(d)``, ``f = 0`` up to ``d_p - δ``, ``d - d_p`` beyond ``d_p + δ``
    and the parabola ``(d - d_p + δ)² / 4δ`` between (tangent to both): ``d_p`` is where the
    flat top and the slope's line meet, ``δ`` the half-width of the rounding (``δ = 0`` is a
    sharp edge; a paraboloid top of radius ``a`` tangent to its cone is ``d_p = δ = a / 2``).
    ``_HINGE_TRIALS`` evenly spaced ``d_p`` times ``_ROUND_TRIALS`` values of ``δ / d_p`` in
    [0, 1] are tried; the least squared error wins. A hinge needs 3 points beyond it and a
    falling slope; ``t = 0`` means no flank was found.
    """
    if len(d) < MIN_FIT_POINTS:
        return 0.0, float(h.max()) if len(h) else 0.0, 0.0, 0.0
    # A fine even grid, so the edge is not tied to where envelope points are.
    n_round = _ROUND_TRIALS if rounding else 1
    cand = np.repeat(np.linspace(0.0, float(d.max()), _HINGE_TRIALS), n_round)
    delta = cand * np.tile(np.linspace(0.0, 1.0, n_round), _HINGE_TRIALS)
    # Only the trials with 3 points beyond the hinge can win, so only they are computed (about 70 %),
    # in place: the same arithmetic per trial, so the same fit to the bit, 1.46x faster
    # (bench/bench_estimator.py speed; docs/estimator.md).
    beyond = len(d) - np.searchsorted(np.sort(d), cand + delta, side="right")
    rows = np.flatnonzero(beyond >= 3)
    if not len(rows):
        return 0.0, float(h.max()), 0.0, 0.0
    c, dl = cand[rows][:, None], delta[rows][:, None]
    x = np.subtract(d[None, :], c)  # distance past the start of the rounding, one row per trial (d_p, δ)
    x += dl
    u = np.subtract(x, dl)  # f on the slope
    q = np.multiply(x, x)
    with np.errstate(divide="ignore", invalid="ignore"):
        q /= 4.0 * dl  # f on the rounding
    np.copyto(u, q, where=x < 2.0 * dl)
    u[x <= 0.0] = 0.0  # f on the flat top
    ub = u.mean(axis=1, keepdims=True)
    u -= ub
    hc = h - h.mean()
    suu = np.multiply(u, u, out=q).sum(axis=1)
    suh = np.multiply(u, hc, out=q).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        sse = (hc * hc).sum() - suh * suh / suu
        slope = suh / suu
    valid = (suu > 0) & (suh < 0)
    if not valid.any():
        return 0.0, float(h.max()), 0.0, 0.0
    j = int(np.where(valid, sse, np.inf).argmin())
    k = int(rows[j])
    t = -float(slope[j])
    h0 = float(h.mean() - slope[j] * ub[j, 0])
    return float(cand[k]), h0, t, float(delta[k])


def fit_line(u: np.ndarray, v: np.ndarray) -> tuple:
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
    """Angle of repose from a traced photograph boundary, degrees.

    ``left``/``right``/``mean``: the band rule of the dump extractor, a line through the
    points between ``band`` fractions of the apex height above the toe (the lowest traced
    point). ``whole_*``: the paper's fit, a line through every point of the side."""

    left: float
    right: float
    mean: float
    left_r2: float
    right_r2: float
    n_left: int
    n_right: int
    whole_left: float = math.nan
    whole_right: float = math.nan
    whole: float = math.nan
    whole_left_r2: float = math.nan
    whole_right_r2: float = math.nan
    band: tuple = DEFAULT_BAND
    fit_heights: tuple = (math.nan, math.nan)  # (low, high) above the toe, in the trace's unit
    quality: str = "good"

    def to_dict(self) -> dict:
        return {
            "left": float(self.left),
            "right": float(self.right),
            "mean": float(self.mean),
            "left_r2": float(self.left_r2),
            "right_r2": float(self.right_r2),
            "n_left": int(self.n_left),
            "n_right": int(self.n_right),
            "whole_left": _num(self.whole_left),
            "whole_right": _num(self.whole_right),
            "whole": _num(self.whole),
            "whole_left_r2": _num(self.whole_left_r2),
            "whole_right_r2": _num(self.whole_right_r2),
            "band": [float(self.band[0]), float(self.band[1])],
            "fit_heights": [_num(self.fit_heights[0]), _num(self.fit_heights[1])],
            "quality": self.quality,
        }


def boundary_angle(csv_path: str | os.PathLike, band: tuple = DEFAULT_BAND) -> BoundaryAngle:
    """Lab method: regress y on x per side of a traced boundary, tan(angle) = |slope|.

    Two fits per side: the band rule of :func:`repose_angle` (points from ``band[0]`` to
    ``band[1]`` of the apex height above the toe; the toe is the lowest traced point, the
    apex the highest) and the paper's line through the whole side. A side with fewer than
    2 points in the band is fitted whole, and the quality says so.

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
                p,
                dtype=str,
                keep_default_na=False,
                skipinitialspace=True,
                skip_blank_lines=False,
                encoding="utf-8-sig",
                index_col=False,
            )
    except pd.errors.EmptyDataError:
        raise InputError("empty file, no boundary points", file=name) from None
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise InputError(f"not a readable CSV: {str(exc).splitlines()[0]}", file=name) from None
    if any(issubclass(w.category, pd.errors.ParserWarning) for w in caught):
        raise InputError(
            f"rows have more fields than the header's {len(table.columns)} columns; allowed: one "
            f"field per header column",
            file=name,
        )
    check_columns_once([c.strip().lower() for c in csv_header(p)], name)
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

    lo_frac, hi_frac = (float(b) for b in band)
    if not 0.0 <= lo_frac < hi_frac <= 1.0:
        raise InputError(f"band must satisfy 0 <= low < high <= 1, got {band}", field="band")
    toe = min(float(ys.min()) for xs, ys in sides.values() if len(ys))
    apex = max(float(ys.max()) for xs, ys in sides.values() if len(ys)) - toe
    lo, hi = toe + lo_frac * apex, toe + hi_frac * apex
    fits, whole, why = {}, {}, []
    for s, (xs, ys) in sides.items():
        if len(xs) < 2:
            raise InputError(f"fewer than 2 points on the {s} side: {len(xs)}", file=name, field=s)
        slope, r2 = fit_line(xs, ys)
        if not math.isfinite(slope):
            raise InputError(f"all {s} points share one x; cannot fit a line", file=name, field=s)
        whole[s] = (math.degrees(math.atan(abs(slope))), r2)
        inside = (ys >= lo) & (ys <= hi)
        b_slope, b_r2 = fit_line(xs[inside], ys[inside]) if inside.sum() >= 2 else (math.inf, 0.0)
        if math.isfinite(b_slope):
            fits[s] = (math.degrees(math.atan(abs(b_slope))), b_r2, int(inside.sum()))
        else:
            fits[s] = (whole[s][0], r2, len(xs))
            why.append(f"{s} side fitted whole: {int(inside.sum())} points in the band")
    (la, lr2, ln), (ra, rr2, rn) = fits["left"], fits["right"]
    (wl, wlr2), (wr, wrr2) = whole["left"], whole["right"]
    return BoundaryAngle(
        la,
        ra,
        (la + ra) / 2.0,
        lr2,
        rr2,
        ln,
        rn,
        wl,
        wr,
        (wl + wr) / 2.0,
        wlr2,
        wrr2,
        (lo_frac, hi_frac),
        (lo - toe, hi - toe),
        "poor: " + "; ".join(why) if why else "good",
    )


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
        raise InputError(
            f"line {row + 2}: value {raw.loc[row]} is out of range; allowed: |{col}| <= {MAX_TRACE:g} "
            f"(pixels or mm of the photograph)",
            file=name,
            field=col,
        )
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
