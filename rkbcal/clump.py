"""A bean's clump of overlapping spheres: its union volume and centre of mass, by a fixed grid.

Its own module because both the case (a bean's volume) and rolling (the lever arm's centre) need it, and
neither should import the other for it."""

from __future__ import annotations

import functools


def clump_grid(spheres, n: int = 60):
    """A fixed midpoint grid over a clump's bounding box (deterministic): (points, inside, box volume)."""
    import numpy as np

    sph = np.asarray(spheres, dtype=float)
    lo = (sph[:, :3] - sph[:, 3:]).min(axis=0)
    hi = (sph[:, :3] + sph[:, 3:]).max(axis=0)
    axes = [lo[i] + (np.arange(n) + 0.5) * (hi[i] - lo[i]) / n for i in range(3)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    inside = np.zeros(len(g), bool)
    for x, y, z, r in sph:
        inside |= ((g - (x, y, z)) ** 2).sum(axis=1) <= r * r
    return g, inside, float(np.prod(hi - lo))


@functools.lru_cache(maxsize=64)  # a 216k-point grid: once per clump, not once per job
def clump_union(spheres: tuple) -> tuple[float, tuple[float, float, float]]:
    """Volume (m3) and centre of mass (uniform density) of the union of a clump's spheres."""
    g, inside, box = clump_grid(spheres)
    cx, cy, cz = (float(v) for v in g[inside].mean(axis=0))
    return float(inside.mean() * box), (cx, cy, cz)
