"""Bulk density of the settled fill in the raising-cylinder tube, read from the dump taken before the lift.

The lab's analogue is the mass that fills a container of known volume, poured and struck off level, over
that volume (``rkbcal lab``, ``bulk_density*.csv``). In the simulation the tube is the container and the bed's surface
is its rim: :func:`bulk_density` finds the surface from the fill's solid-fraction profile and divides the
solid mass below it by the tube's volume below it.

How (and why):

1. Tube. Only spheres whose centre is within ``tube_radius`` of the z axis count.
2. Mass. A bean (spheres of one ``mol`` > 0) weighs ``bean_density * bean_volume``, the union volume of its
   overlapping spheres; it is spread over its spheres in proportion to r^3, normalised over the bean's
   spheres, so the bean's total is exact. A sphere of ``mol`` 0 (or with no ``mol``) is a bean of its own
   volume.
3. Profile. ``S(z)``, the solid volume between the floor and height z, is exact on a grid of spacing at
   most a tenth of the smallest sphere radius (each sphere adds its share times the fraction of its
   volume below z, a spherical cap). The solid fraction ``phi(z)`` is the solid in a window one median sphere
   diameter tall centred on z, over the tube's volume in that window. A window, not a thin slice: the
   thin-slice profile of a layered bed (every lattice, the first layers on a flat floor) falls to near
   zero between layers, i.e. through any threshold, inside the bed; averaged over one layer period it is
   flat in the bed. The window average of a bed struck off at a plane (beans centred above it removed)
   still crosses half the bed's fraction at that plane: phi(H + d) + phi(H - d) = phi_b about it.
4. Plateau. ``phi_b``, the bed's fraction, is the median of ``phi`` over the bed's middle: heights where
   ``S`` is between 25 % and 75 % of the solid, so beans above the surface barely move it.
5. Surface. H is where ``phi`` first falls through ``phi_b / 2`` going up from the middle and stays below
   for a window (linear between grid points): a few stray beans or a bean resting on top, above the
   surface, do not move it.
6. Reading. Mass below H (spheres the plane cuts add the fraction of their volume below it) over
   ``pi R^2 (H - floor_z)``.

Quality is "poor" (one reason) when no plateau is found (the middle spans under MIN_PLATEAU_WINDOWS
windows, or its 10-90 % range exceeds MAX_PLATEAU_SPREAD of phi_b), fewer than ``MIN_BEANS`` beans are in the tube, or
the bed is shallower than ``MIN_BED_LENGTHS`` bean lengths; the value is still given. Lengths in m, masses in
kg, densities in kg/m3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from .errors import InputError

if TYPE_CHECKING:
    from .case import Case

__all__ = ["ESTIMATOR_VERSION", "BulkDensity", "bulk_density", "bulk_density_of_case", "case_inputs"]

# Bumped whenever a change moves the density read from a given dump.
ESTIMATOR_VERSION = "2026-12-22.profile"

SLICE_RADII = 0.1  # grid spacing, in smallest sphere radii
WINDOW_DIAMETERS = 1.0  # profile window, in median sphere diameters (one layer period)
MIDDLE = (0.25, 0.75)  # the bed's middle: heights between these fractions of the solid, from the floor
SURFACE_FRACTION = 0.5  # the surface is where the profile falls through this fraction of the plateau
# Quality: below these a reading is "poor".
MIN_BED_LENGTHS = 3.0  # bed depth, in bean lengths: shallower, the floor layer and the surface dominate
MIN_BEANS = 20  # beans in the tube
MIN_PLATEAU_WINDOWS = 2.0  # the middle must span this many profile windows to hold a plateau
MAX_PLATEAU_SPREAD = 0.3  # 10-90 % range of the profile over the middle, as a fraction of the plateau


@dataclass(frozen=True)
class BulkDensity:
    """Bulk density of a settled fill: ``value`` = mass below the surface / tube volume below it."""

    value: float  # kg/m3
    surface_height: float  # m: the bed's surface H found from the profile
    solid_fraction: float  # value / particle density
    bean_count: int  # beans with a sphere centre in the tube
    quality: str  # "good" or "poor: <why>"
    plateau_fraction: float = math.nan  # phi_b, the profile's median over the bed's middle
    mass: float = math.nan  # kg between the floor and H
    bed_lengths: float = math.nan  # (H - floor_z) in bean lengths
    bean_length: float = math.nan  # m
    highest_top: float = math.nan  # m: the highest sphere top in the tube
    n_spheres: int = 0  # spheres in the tube
    floor_z: float = 0.0  # m
    tube_radius: float = math.nan  # m

    def to_dict(self) -> dict:
        return {
            "value": float(self.value),
            "surface_height": float(self.surface_height),
            "solid_fraction": float(self.solid_fraction),
            "bean_count": int(self.bean_count),
            "quality": str(self.quality),
            "plateau_fraction": _num(self.plateau_fraction),
            "mass": _num(self.mass),
            "bed_lengths": _num(self.bed_lengths),
            "bean_length": _num(self.bean_length),
            "highest_top": _num(self.highest_top),
            "n_spheres": int(self.n_spheres),
            "floor_z": float(self.floor_z),
            "tube_radius": _num(self.tube_radius),
            "estimator_version": ESTIMATOR_VERSION,
        }


def _num(v: float) -> float | None:
    """JSON has no NaN: a figure that does not exist is null."""
    return float(v) if math.isfinite(float(v)) else None


def _positive(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"value {value!r} is not a number; allowed: a positive finite number", field=name) from None
    if not (math.isfinite(v) and v > 0):
        raise InputError(f"value {v:g}; allowed: a positive finite number", field=name)
    return v


def _cap_fraction(h: float | np.ndarray, z: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Fraction of each sphere's volume below height h: a spherical cap of height a, a^2 (3r - a) / (4 r^3)."""
    t = np.clip((h - (z - r)) / r, 0.0, 2.0)  # cap height in radii
    return t * t * (3.0 - t) / 4.0


def _below(grid: np.ndarray, z: np.ndarray, r: np.ndarray, vol: np.ndarray, step: float) -> np.ndarray:
    """Solid volume below each height of the evenly spaced ``grid`` (spheres below grid[0] included).

    Sparse: a sphere is whole above its top edge and only the ~2r/step edges it spans need its cap."""
    k_lo = np.clip(np.floor((z - r - grid[0]) / step).astype(np.int64) + 1, 0, len(grid))
    k_hi = np.clip(np.ceil((z + r - grid[0]) / step).astype(np.int64), 0, len(grid))  # first edge above the top
    whole = np.bincount(k_hi, weights=vol, minlength=len(grid) + 1)[: len(grid)].cumsum()
    counts = np.maximum(k_hi - k_lo, 0)
    owner = np.repeat(np.arange(len(z)), counts)
    edge = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts) + k_lo[owner]
    part = vol[owner] * _cap_fraction(grid[edge], z[owner], r[owner])
    return whole + np.bincount(edge, weights=part, minlength=len(grid))


def bulk_density(
    atoms: pd.DataFrame,
    *,
    tube_radius: float,
    bean_volume: float,
    bean_density: float,
    floor_z: float = 0.0,
    bean_length: float | None = None,
) -> BulkDensity:
    """Bulk density (kg/m3) of the fill in a vertical tube of radius ``tube_radius`` (m) on the floor ``floor_z``.

    ``atoms``: a dump's spheres (columns x, y, z, radius, and mol: the bean id, 0 for a lone sphere);
    ``bean_volume``: a bean's solid volume (m3, the union of its spheres); ``bean_density``: particle density;
    ``bean_length`` (m): for the depth check, else twice the bounding radius of the bean with the most
    spheres. The method is in the module's docstring. InputError when no sphere is in the tube."""
    R = _positive("tube_radius", tube_radius)
    v_bean = _positive("bean_volume", bean_volume)
    rho = _positive("bean_density", bean_density)
    try:
        floor = float(floor_z)
    except (TypeError, ValueError):
        raise InputError(f"value {floor_z!r} is not a number; allowed: a finite height in m", field="floor_z") from None
    if not math.isfinite(floor):
        raise InputError(f"value {floor:g}; allowed: a finite height in m", field="floor_z")
    missing = [c for c in ("x", "y", "z", "radius") if c not in atoms.columns]
    if missing:
        raise InputError(f"no column {', '.join(missing)}; allowed: a dump with x y z radius (and mol)", field="atoms")
    x, y, z, r = (atoms[c].to_numpy(dtype=float) for c in ("x", "y", "z", "radius"))
    mol = atoms["mol"].fillna(0).to_numpy(dtype=np.int64) if "mol" in atoms.columns else np.zeros(len(x), np.int64)
    bad = ~(np.isfinite(x) & np.isfinite(y) & np.isfinite(z) & np.isfinite(r) & (r > 0))
    if bad.any():
        raise InputError(f"{int(bad.sum())} spheres with a non-finite position or a radius <= 0", field="atoms")

    # each sphere's share of its bean's solid volume, normalised over the bean's spheres in the dump
    vol = 4.0 / 3.0 * math.pi * r**3
    clumped = mol > 0
    if clumped.any():
        _, inv = np.unique(mol[clumped], return_inverse=True)
        own = r[clumped] ** 3
        vol[clumped] = v_bean * own / np.bincount(inv, weights=own)[inv]

    inside = np.hypot(x, y) < R
    if not inside.any():
        raise InputError(
            f"no sphere centre inside the tube (radius {R * 1e3:.4g} mm about the z axis) among {len(x)} spheres; "
            "nothing to measure",
            field="atoms",
        )
    x, y, z, r, mol, vol = x[inside], y[inside], z[inside], r[inside], mol[inside], vol[inside]
    clumped = mol > 0
    beans = int(len(np.unique(mol[clumped]))) + int((~clumped).sum())
    length = _bean_length(x, y, z, r, mol) if bean_length is None else _positive("bean_length", bean_length)
    area = math.pi * R * R

    # grid spacing at most SLICE_RADII smallest radii, and a whole number of steps in the half-window, so the
    # window is exactly one median diameter (one layer period of a lattice: its profile is then flat)
    half_window = WINDOW_DIAMETERS * float(np.median(r))
    half = max(1, int(math.ceil(half_window / (SLICE_RADII * float(r.min())))))  # half-window, in grid steps
    step = half_window / half
    top = float((z + r).max())
    if top <= floor:
        raise InputError(
            f"every sphere in the tube lies below the floor z = {floor:g} m; nothing to measure", field="atoms"
        )
    n_edges = int(math.ceil((top - floor) / step)) + 2 * half + 2
    grid = floor + step * np.arange(n_edges)
    solid = _below(grid, z, r, vol, step)
    solid -= float(np.sum(vol * _cap_fraction(floor, z, r)))  # below the floor is not fill
    total = float(solid[-1])

    # profile at grid[half : -half], over a window of 2 * half steps
    phi = (solid[2 * half :] - solid[: -2 * half]) / (area * 2 * half * step)
    at = grid[half:-half]
    lo_k, hi_k = np.searchsorted(solid, [MIDDLE[0] * total, MIDDLE[1] * total])
    lo_k = min(max(int(lo_k) - half, 0), len(phi) - 1)
    hi_k = min(max(int(hi_k) - half, lo_k), len(phi) - 1)
    middle = phi[lo_k : hi_k + 1]
    phi_b = float(np.median(middle))
    if phi_b <= 0:
        raise InputError("no solid in the middle of the tube's profile; nothing to measure", field="atoms")
    p10, p90 = np.percentile(middle, [10, 90])
    plateau = (hi_k - lo_k) / (2 * half) >= MIN_PLATEAU_WINDOWS and p90 - p10 <= MAX_PLATEAU_SPREAD * phi_b

    # first sustained fall through phi_b / 2 above the middle's bottom
    level = SURFACE_FRACTION * phi_b
    low = phi < level
    run = 2 * half + 1
    cs = np.concatenate([[0], np.cumsum(low)])
    ends = np.minimum(np.arange(len(phi)) + run, len(phi))
    sustained = low & (cs[ends] - cs[: len(phi)] == ends - np.arange(len(phi)))
    sustained[: lo_k + 1] = False
    k = int(np.argmax(sustained)) if sustained.any() else len(phi) - 1
    # phi[k - 1] >= level > phi[k]: linear between them
    H = float(at[k - 1] + step * (phi[k - 1] - level) / (phi[k - 1] - phi[k])) if phi[k - 1] > phi[k] else float(at[k])

    mass = rho * float(np.sum(vol * (_cap_fraction(H, z, r) - _cap_fraction(floor, z, r))))
    value = mass / (area * (H - floor))
    depth = (H - floor) / length
    if not plateau:
        quality = "poor: no plateau in the solid-fraction profile"
    elif beans < MIN_BEANS:
        quality = f"poor: {beans} beans in the tube (need {MIN_BEANS})"
    elif depth < MIN_BED_LENGTHS:
        quality = f"poor: bed {depth:.1f} bean lengths deep (need {MIN_BED_LENGTHS:g})"
    else:
        quality = "good"
    return BulkDensity(
        value=value,
        surface_height=H,
        solid_fraction=value / rho,
        bean_count=beans,
        quality=quality,
        plateau_fraction=phi_b,
        mass=mass,
        bed_lengths=depth,
        bean_length=length,
        highest_top=top,
        n_spheres=int(len(z)),
        floor_z=floor,
        tube_radius=R,
    )


def _bean_length(x, y, z, r, mol) -> float:
    """Twice the bounding radius about the centroid of the bean with the most spheres (a lone sphere: 2 r)."""
    clumped = mol > 0
    if not clumped.any():
        return 2.0 * float(np.median(r))
    ids, counts = np.unique(mol[clumped], return_counts=True)
    one = mol == ids[int(np.argmax(counts))]
    c = np.array([x[one].mean(), y[one].mean(), z[one].mean()])
    return 2.0 * float(np.max(np.linalg.norm(np.column_stack([x[one], y[one], z[one]]) - c, axis=1) + r[one]))


def case_inputs(case: Case) -> dict[str, float]:
    """What :func:`bulk_density` needs of a case: its tube's inner radius, its beans' volume, density, length."""
    return {
        "tube_radius": case.geometry.cylinder_diameter / 2.0,
        "bean_volume": case.bean.volume_estimate,
        "bean_density": case.bean.density,
        "bean_length": case.bean.length,
    }


def bulk_density_of_case(atoms: pd.DataFrame, case: Case) -> BulkDensity:
    """:func:`bulk_density` of a fill in the case's tube, on the floor z = 0 (:func:`case_inputs`)."""
    return bulk_density(atoms, floor_z=0.0, **case_inputs(case))
