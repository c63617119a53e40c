"""Packings of known bulk density in a cylinder on the floor z = 0, for tests/test_bulk_density.py.

Held apart from the estimator (this module does not import rkbcal.bulk_density): its own geometry,
seeded and deterministic. Every packing is struck off level at a plane ``z = height``, as the lab strikes
a container off at its rim: beans (or spheres) whose centre lies above the plane are removed, the rest
stay whole. The true bulk density is the exact mass of solid between the floor and the plane, inside the
cylinder, over the cylinder's volume below the plane, ``pi R^2 height``.

* :func:`cubic_lattice`: simple cubic lattice of equal spheres, spacing one diameter (exact truth).
* :func:`hcp_lattice`: hexagonal close packing of equal spheres (exact truth, sphere caps).
* :func:`deposited_spheres`: a random loose packing of spheres of unequal radius, dropped one by one
  (exact truth, sphere caps).
* :func:`deposited_rods`: a random loose packing of 3-sphere rods, a small sphere at each end (truth by
  Monte-Carlo over the rods the plane cuts, its standard error returned).

Lengths in m, densities in kg/m3. Sphere ``mol`` is the bean id (0 for single spheres).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

COLUMNS = ["id", "type", "mol", "x", "y", "z", "vx", "vy", "vz", "radius"]


@dataclass(frozen=True)
class Packing:
    atoms: pd.DataFrame  # the dump's columns
    true_density: float  # kg/m3: solid mass below the plane / (pi R^2 height)
    true_error: float  # kg/m3: standard error of true_density (0 when exact)
    height: float  # m: the strike-off plane
    tube_radius: float  # m
    bean_volume: float  # m3: solid volume of one bean (the union of its spheres; one sphere for mol 0)
    bean_length: float  # m: twice the bean's bounding radius about its centroid
    density: float  # kg/m3, particle density
    clump: tuple = ()  # a bean's spheres (x, y, z, r) about its centroid, for beans added later


def frame(x, y, z, r, mol=None) -> pd.DataFrame:
    """Spheres as a dump's atoms table (ids from 1, at rest)."""
    n = len(x)
    zeros = np.zeros(n)
    return pd.DataFrame(
        {
            "id": np.arange(1, n + 1),
            "type": np.ones(n, dtype=int),
            "mol": np.zeros(n, dtype=int) if mol is None else np.asarray(mol, dtype=int),
            "x": np.asarray(x, float),
            "y": np.asarray(y, float),
            "z": np.asarray(z, float),
            "vx": zeros,
            "vy": zeros,
            "vz": zeros,
            "radius": np.asarray(r, float),
        }
    )[COLUMNS]


def sphere_volume_below(zc, r, h):
    """Volume of spheres (centre height zc, radius r) below the plane z = h: pi a^2 (3 r - a) / 3, a the cap height."""
    a = np.clip(h - (np.asarray(zc) - r), 0.0, 2.0 * np.asarray(r))
    return math.pi * a * a * (3.0 * r - a) / 3.0


def lens_volume(r1: float, r2: float, d: float) -> float:
    """Volume of the overlap of two spheres of radii r1, r2 with centres d apart."""
    if d >= r1 + r2:
        return 0.0
    if d <= abs(r1 - r2):
        return 4.0 / 3.0 * math.pi * min(r1, r2) ** 3
    return math.pi * (r1 + r2 - d) ** 2 * (d * d + 2 * d * (r1 + r2) - 3 * (r1 - r2) ** 2) / (12.0 * d)


def _truth_spheres(z, r, height, tube_radius, density) -> float:
    mass = density * float(np.sum(sphere_volume_below(z, r, height) - sphere_volume_below(z, r, 0.0)))
    return mass / (math.pi * tube_radius**2 * height)


# ------------------------------------------------------------------ lattices


def cubic_lattice(
    tube_radius: float,
    r: float,
    layers: int,
    *,
    density: float = 1271.0,
    centre_inside: bool = True,
    offset: float = 0.5,
) -> Packing:
    """Simple cubic lattice, spacing 2 r, bottom layer on the floor, struck off at its top (``layers * 2 r``).

    Columns at ((i + offset) 2r, (j + offset) 2r). ``centre_inside``: a column is kept when its centre is
    inside the cylinder (the cross-section then holds, per layer, as many spheres as columns, the
    hand count of the bulk solid fraction 2/3 N r^2 / R^2, pi/6 for a wide cylinder); otherwise only
    columns wholly inside (radial distance <= R - r), as in a real tube.
    """
    n = int(math.ceil(tube_radius / (2 * r))) + 2
    i, j = np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1), indexing="ij")
    cx, cy = ((i.ravel() + offset) * 2 * r), ((j.ravel() + offset) * 2 * r)
    rho = np.hypot(cx, cy)
    keep = rho < tube_radius if centre_inside else rho <= tube_radius - r
    cx, cy = cx[keep], cy[keep]
    zs = r + 2 * r * np.arange(layers)
    x, y, z = np.tile(cx, layers), np.tile(cy, layers), np.repeat(zs, len(cx))
    height = 2 * r * layers
    return _equal_spheres(x, y, z, r, height, tube_radius, density)


def _equal_spheres(x, y, z, r: float, height: float, tube_radius: float, density: float) -> Packing:
    """A packing of equal one-sphere beans of radius r, struck off at ``height``."""
    rad = np.full(len(x), r)
    return Packing(
        atoms=frame(x, y, z, rad),
        true_density=_truth_spheres(z, rad, height, tube_radius, density),
        true_error=0.0,
        height=height,
        tube_radius=tube_radius,
        bean_volume=4.0 / 3.0 * math.pi * r**3,
        bean_length=2 * r,
        density=density,
        clump=((0.0, 0.0, 0.0, r),),
    )


def hcp_lattice(tube_radius: float, r: float, layers: int, *, density: float = 1271.0) -> Packing:
    """Hexagonal close packing (ABAB...), bottom layer on the floor, spheres wholly inside the cylinder.

    Struck off half a layer spacing above the top layer's centres (midway to the next layer, where a
    lattice's free surface lies), so the top layer's caps above the plane are not counted in the truth.
    """
    c = 2 * r * math.sqrt(2.0 / 3.0)  # layer spacing
    n = int(math.ceil(tube_radius / r)) + 2
    i, j = np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1), indexing="ij")
    ax = (2 * i + (j % 2)).ravel() * r
    ay = j.ravel() * math.sqrt(3.0) * r
    xs, ys, zs = [], [], []
    for k in range(layers):
        sx, sy = (r, r / math.sqrt(3.0)) if k % 2 else (0.0, 0.0)
        lx, ly = ax + sx, ay + sy
        keep = np.hypot(lx, ly) <= tube_radius - r
        xs.append(lx[keep])
        ys.append(ly[keep])
        zs.append(np.full(int(keep.sum()), r + k * c))
    x, y, z = np.concatenate(xs), np.concatenate(ys), np.concatenate(zs)
    height = r + (layers - 0.5) * c
    return _equal_spheres(x, y, z, r, height, tube_radius, density)


# ------------------------------------------------------------------ random deposition

# Candidate drop positions tried per particle; the lowest landing is kept, so low spots fill first and the
# surface rises evenly (a plain random drop with sticking builds a tenuous, uneven heap).
DROP_TRIALS = 24


def _landing(px, py, pz, pr, cx, cy, oz, orad, floor_z=0.0):
    """Landing height of the reference point of rigid bodies dropped straight down.

    Candidates: sphere centres (cx, cy) of shape (k, m), their heights oz (k, m) and radii orad (m,)
    relative to the body's reference point. Existing spheres px, py, pz, pr. The body stops at its first
    contact with a sphere or the floor, so it overlaps nothing."""
    land = (floor_z + orad[None, :] - oz).max(axis=1)  # floor contact
    if len(px):
        dx = cx[:, :, None] - px[None, None, :]
        dy = cy[:, :, None] - py[None, None, :]
        reach = (orad[None, :, None] + pr[None, None, :]) ** 2 - dx * dx - dy * dy
        hit = np.where(reach > 0, pz[None, None, :] + np.sqrt(np.maximum(reach, 0.0)), -np.inf)
        land = np.maximum(land, (hit.max(axis=2) - oz).max(axis=1))
    return land


def deposited_spheres(
    tube_radius: float,
    r: float,
    height: float,
    *,
    spread: float = 0.1,
    seed: int = 0,
    density: float = 1271.0,
) -> Packing:
    """Spheres of radius uniform in r (1 +- spread), dropped one at a time at the lowest of DROP_TRIALS random
    spots inside the cylinder (wholly inside: radial distance <= R - radius), until the bed stands two
    diameters above ``height``; struck off at ``height`` (spheres centred above it removed). Truth exact.
    """
    rng = np.random.default_rng(seed)
    rmax = r * (1 + spread)
    px, py, pz, pr = (np.empty(0) for _ in range(4))
    while True:
        rad = r * (1 + spread * rng.uniform(-1, 1))
        rho = (tube_radius - rad) * np.sqrt(rng.uniform(0, 1, DROP_TRIALS))
        ang = rng.uniform(0, 2 * math.pi, DROP_TRIALS)
        cx, cy = (rho * np.cos(ang))[:, None], (rho * np.sin(ang))[:, None]
        land = _landing(px, py, pz, pr, cx, cy, np.zeros((DROP_TRIALS, 1)), np.array([rad]))
        best = int(np.argmin(land))
        if land[best] > height + 2 * rmax:
            break
        px, py = np.append(px, cx[best, 0]), np.append(py, cy[best, 0])
        pz, pr = np.append(pz, land[best]), np.append(pr, rad)
    keep = pz <= height
    px, py, pz, pr = px[keep], py[keep], pz[keep], pr[keep]
    return Packing(
        atoms=frame(px, py, pz, pr),
        true_density=_truth_spheres(pz, pr, height, tube_radius, density),
        true_error=0.0,
        height=height,
        tube_radius=tube_radius,
        bean_volume=4.0 / 3.0 * math.pi * r**3,  # unused for mol 0: each sphere is its own bean
        bean_length=2 * r,
        density=density,
        clump=((0.0, 0.0, 0.0, r),),
    )


def rod(r: float) -> tuple:
    """A 3-sphere rod along x about its centroid: end spheres 0.8 r, middle r, centres 1.2 r apart."""
    return ((-1.2 * r, 0.0, 0.0, 0.8 * r), (0.0, 0.0, 0.0, r), (1.2 * r, 0.0, 0.0, 0.8 * r))


def clump_volume(clump: tuple) -> float:
    """Exact union volume of a chain of spheres where only neighbours overlap (a rod)."""
    vol = sum(4.0 / 3.0 * math.pi * s[3] ** 3 for s in clump)
    for a, b in zip(clump[:-1], clump[1:]):
        vol -= lens_volume(a[3], b[3], math.dist(a[:3], b[:3]))
    return vol


def _random_rotations(rng, k: int) -> np.ndarray:
    """k uniformly random rotation matrices (from unit quaternions)."""
    q = rng.normal(size=(k, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=1,
    )


def drop_clumps(atoms: pd.DataFrame, clump: tuple, tube_radius: float, count: int, *, seed: int) -> pd.DataFrame:
    """The atoms with ``count`` more clumps dropped onto them (lowest of DROP_TRIALS spots and orientations)."""
    rng = np.random.default_rng(seed)
    body = np.asarray(clump, float)
    orad = body[:, 3]
    px, py, pz, pr = (atoms[c].to_numpy(float) for c in ("x", "y", "z", "radius"))
    mol = atoms["mol"].to_numpy(int)
    next_mol = int(mol.max()) + 1 if len(mol) else 1
    mols = list(mol)
    for _ in range(count):
        rot = _random_rotations(rng, DROP_TRIALS)
        off = np.einsum("kij,mj->kmi", rot, body[:, :3])  # (k, m, 3) sphere offsets
        reach = np.hypot(off[:, :, 0], off[:, :, 1]) + orad[None, :]
        room = np.maximum(tube_radius - reach.max(axis=1), 0.0)
        rho = room * np.sqrt(rng.uniform(0, 1, DROP_TRIALS))
        ang = rng.uniform(0, 2 * math.pi, DROP_TRIALS)
        cx = (rho * np.cos(ang))[:, None] + off[:, :, 0]
        cy = (rho * np.sin(ang))[:, None] + off[:, :, 1]
        # only spheres near the top can be hit first (the lowest-of-trials surface is rough by a few radii)
        near = pz > pz.max() - 12 * orad.max() if len(pz) else np.zeros(0, bool)
        land = _landing(px[near], py[near], pz[near], pr[near], cx, cy, off[:, :, 2], orad)
        best = int(np.argmin(land))
        px, py = np.append(px, cx[best]), np.append(py, cy[best])
        pz, pr = np.append(pz, land[best] + off[best, :, 2]), np.append(pr, orad)
        mols += [next_mol] * len(orad)
        next_mol += 1
    return frame(px, py, pz, pr, mols)


def deposited_rods(
    tube_radius: float,
    r: float,
    height: float,
    *,
    seed: int = 0,
    density: float = 1271.0,
    mc_points: int = 4000,
) -> Packing:
    """3-sphere rods (:func:`rod`) dropped one at a time at the lowest of DROP_TRIALS random spots and
    orientations until the bed stands a rod length above ``height``; struck off at ``height`` (rods whose
    centroid lies above it removed, the others whole).

    Truth: a rod wholly below the plane holds its exact union volume (:func:`clump_volume`); for a rod the
    plane cuts, its union volume below the plane is a Monte-Carlo estimate: ``mc_points`` points uniform
    in each of its spheres, each weighted by 1 / (how many of the rod's spheres hold it), which is
    unbiased for the union. ``true_error`` is the estimate's standard error."""
    rng = np.random.default_rng(seed)
    clump = rod(r)
    body = np.asarray(clump, float)
    length = 2 * max(math.hypot(*s[:3]) + s[3] for s in clump)
    atoms = frame([], [], [], [])
    step = 20
    while True:  # drop in batches until the bed's lowest landing would be above the plane
        atoms = drop_clumps(atoms, clump, tube_radius, step, seed=int(rng.integers(2**31)))
        last = atoms[atoms["mol"] > atoms["mol"].max() - step]
        if last.groupby("mol")["z"].mean().min() > height + length:
            break
    centroid = atoms.groupby("mol")[["x", "y", "z"]].transform("mean")
    kept_mol = atoms["mol"][centroid["z"] <= height].unique()
    atoms = atoms[atoms["mol"].isin(kept_mol)].reset_index(drop=True)
    atoms["id"] = np.arange(1, len(atoms) + 1)

    v_rod = clump_volume(clump)
    z, rad, mol = atoms["z"].to_numpy(), atoms["radius"].to_numpy(), atoms["mol"].to_numpy()
    top = pd.Series(z + rad).groupby(mol).max()
    whole = int((top <= height).sum())
    solid, var = whole * v_rod, 0.0
    mc = np.random.default_rng(seed + 1)
    for m in top.index[top > height]:
        sph = atoms[mol == m][["x", "y", "z", "radius"]].to_numpy()
        for s in sph:
            d = mc.normal(size=(mc_points, 3))
            d *= (s[3] * mc.uniform(0, 1, mc_points) ** (1 / 3) / np.linalg.norm(d, axis=1))[:, None]
            p = s[:3] + d
            holders = (((p[:, None, :] - sph[None, :, :3]) ** 2).sum(axis=2) <= sph[None, :, 3] ** 2).sum(axis=1)
            w = 4.0 / 3.0 * math.pi * s[3] ** 3 * (p[:, 2] < height) / holders
            solid += float(w.mean())
            var += float(w.var(ddof=1)) / mc_points
    area_h = math.pi * tube_radius**2 * height
    return Packing(
        atoms=atoms,
        true_density=density * solid / area_h,
        true_error=density * math.sqrt(var) / area_h,
        height=height,
        tube_radius=tube_radius,
        bean_volume=v_rod,
        bean_length=length,
        density=density,
        clump=tuple(map(tuple, body)),
    )


def with_strays(p: Packing, count: int, above: float, *, seed: int = 0) -> Packing:
    """The packing with ``count`` beans floating ``above`` m over the plane, spread over the cross-section."""
    rng = np.random.default_rng(seed)
    body = np.asarray(p.clump, float)
    reach = float(np.max(np.hypot(body[:, 0], body[:, 1]) + body[:, 3]))
    a = p.atoms
    mol0 = int(a["mol"].max()) + 1
    rows = []
    for k in range(count):
        rho = (p.tube_radius - reach) * math.sqrt(rng.uniform(0.1, 1.0))
        ang = rng.uniform(0, 2 * math.pi)
        for s in body:
            rows.append(
                (rho * math.cos(ang) + s[0], rho * math.sin(ang) + s[1], p.height + above + s[2], s[3], mol0 + k)
            )
    extra = np.array(rows)
    mols = np.concatenate([a["mol"].to_numpy(), extra[:, 4].astype(int)])
    atoms = frame(
        np.concatenate([a["x"], extra[:, 0]]),
        np.concatenate([a["y"], extra[:, 1]]),
        np.concatenate([a["z"], extra[:, 2]]),
        np.concatenate([a["radius"], extra[:, 3]]),
        mols,
    )
    return replace(p, atoms=atoms)


def with_bean_on_top(p: Packing, *, seed: int = 0) -> Packing:
    """The packing with one more bean dropped onto its struck surface."""
    return replace(p, atoms=drop_clumps(p.atoms, p.clump, p.tube_radius, 1, seed=seed))
