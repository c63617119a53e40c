"""A bean's clump of overlapping spheres: its union volume and centre of mass, by a fixed grid.

Its own module because both the case (a bean's volume) and rolling (the lever arm's centre) need it, and
neither should import the other for it."""

from __future__ import annotations

import functools
import math

from .errors import InputError


def clump_grid(spheres, n: int = 60):
    """A fixed midpoint grid over a clump's bounding box (deterministic): (points, inside, box volume).

    InputError (no file: the caller's names it) for no spheres, a row that is not (x, y, z, r), a value
    that is not finite, a radius <= 0, or a bounding box whose volume is not a positive finite number."""
    import numpy as np

    try:
        sph = np.asarray(spheres, dtype=float)
    except (TypeError, ValueError):  # ragged rows, or a value that is not a number
        sph = np.empty((0, 0))
    if sph.ndim != 2 or len(sph) == 0 or sph.shape[1] != 4:
        raise InputError(
            f"{len(spheres)} spheres, not all rows of 4 numbers; allowed: 1 or more (x, y, z, r) rows",
            field="spheres",
        )
    if not (np.isfinite(sph).all() and (sph[:, 3] > 0).all()):
        raise InputError(
            "a sphere with a value that is not finite or a radius <= 0; allowed: finite x, y, z and r > 0",
            field="spheres",
        )
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):  # a box no float holds: refused below
        lo = (sph[:, :3] - sph[:, 3:]).min(axis=0)
        hi = (sph[:, :3] + sph[:, 3:]).max(axis=0)
        box = float(np.prod(hi - lo))
    if not (math.isfinite(box) and box > 0):
        raise InputError(
            f"the spheres' bounding box has a volume of {box:g} m3; allowed: a positive finite volume",
            field="spheres",
        )
    axes = [lo[i] + (np.arange(n) + 0.5) * (hi[i] - lo[i]) / n for i in range(3)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    inside = np.zeros(len(g), bool)
    for x, y, z, r in sph:
        inside |= ((g - (x, y, z)) ** 2).sum(axis=1) <= r * r
    return g, inside, box


@functools.lru_cache(maxsize=64)  # a 216k-point grid: once per clump, not once per job
def clump_union(spheres: tuple) -> tuple[float, tuple[float, float, float]]:
    """Volume (m3) and centre of mass (uniform density) of the union of a clump's spheres."""
    g, inside, box = clump_grid(spheres)
    if not inside.any():
        raise InputError(
            f"no point of the {len(g)}-point grid over the spheres' bounding box is inside a sphere; allowed: "
            "spheres that fill their box more than the grid's spacing",
            field="spheres",
        )
    cx, cy, cz = (float(v) for v in g[inside].mean(axis=0))
    return float(inside.mean() * box), (cx, cy, cz)
