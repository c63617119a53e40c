"""Rolling friction: what the case's coefficients D and G mean, and what LIGGGHTS is given.

The paper calibrated in EDEM (Hertz-Mindlin with standard rolling friction). The two
engines put a different lever arm into the same formula (docs/rolling-friction.md):

* EDEM, standard rolling friction: ``tau_i = -mu_r * F_n * R_i * w_i`` with ``R_i`` "the
  distance of the contact point from the center of mass" and ``w_i`` the particle's own
  unit angular velocity (Altair EDEM help, "The Standard Rolling Friction Model").
* LIGGGHTS 3.8.0, ``cdt`` and the torque limit of ``epsd2``: ``tau = mu_r * F_n * r_eff``
  along the relative angular velocity, ``r_eff = r_i r_j / (r_i + r_j)`` between two
  spheres and ``r_i`` against a wall (``rolling_model_cdt.h``: ``reff = is_wall ? radi :
  radi*radj/(radi+radj)``). For a clump the torque is computed per component sphere and
  summed onto the body (``fix_multisphere.cpp``), so the lever is never the distance to
  the clump's centre of mass. Measured on this build with :func:`rkbcal.run.spindown.spin_down`.

Equal torque per contact needs ``mu_liggghts = mu_edem * R / r_eff``. ``R`` for a clump
(``rolling_lever``) is either the mean distance of the clump's exposed surface from its
centre of mass (``centre_of_mass``, EDEM's documented definition applied to the whole
particle) or the contacting sphere's own radius (``sphere``). This module is the one
place where the conversion is made.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

CONVENTIONS = ("edem", "liggghts")
LEVERS = ("centre_of_mass", "sphere")
DEFAULT_CONVENTION = "edem"
DEFAULT_LEVER = "centre_of_mass"


@dataclass(frozen=True)
class RollingScale:
    """Factors from the case's coefficients to the values written into the deck."""

    convention: str
    lever: str
    lever_arm: float  # m, EDEM's R (0 for the liggghts convention: no conversion)
    reff_pp: float  # m, LIGGGHTS lever between two bean spheres
    reff_pw: float  # m, LIGGGHTS lever against a wall
    pp: float  # rolling_friction_pp (D) factor
    pw: float  # rolling_friction_pw (G) factor

    def to_dict(self) -> dict:
        return {
            "convention": self.convention,
            "lever": self.lever,
            "lever_arm_m": self.lever_arm,
            "reff_pp_m": self.reff_pp,
            "reff_pw_m": self.reff_pw,
            "factor_pp": self.pp,
            "factor_pw": self.pw,
        }


def surface_lever(spheres: Sequence[Sequence[float]], points_per_sphere: int = 20000) -> float:
    """Mean distance (m) of a clump's exposed surface from its centre of mass.

    Deterministic: a Fibonacci lattice on each sphere, points inside another sphere
    dropped; the centre of mass is that of the union, from the same grid as the case's
    clump volume (uniform density)."""
    import numpy as np

    sph = np.asarray(spheres, dtype=float)
    com = _union_centroid(sph)
    k = np.arange(points_per_sphere) + 0.5
    polar = np.arccos(1.0 - 2.0 * k / points_per_sphere)
    azim = math.pi * (1.0 + 5.0**0.5) * k
    unit = np.stack([np.cos(azim) * np.sin(polar), np.sin(azim) * np.sin(polar), np.cos(polar)], axis=1)
    dist = []
    for i, (x, y, z, r) in enumerate(sph):
        p = np.array([x, y, z]) + r * unit
        covered = np.zeros(len(p), bool)
        for j, (xj, yj, zj, rj) in enumerate(sph):
            if j != i:
                covered |= ((p - (xj, yj, zj)) ** 2).sum(axis=1) < rj * rj
        dist.append(np.linalg.norm(p[~covered] - com, axis=1))
    return float(np.concatenate(dist).mean())


def _union_centroid(sph) -> np.ndarray:
    import numpy as np

    from .clump import clump_union

    return np.asarray(clump_union(tuple(tuple(float(v) for v in row) for row in sph))[1])


def rolling_scale(spheres: Sequence[Sequence[float]], convention: str, lever: str) -> RollingScale:
    """The conversion for one clump. Spheres are (x, y, z, r) in m.

    Between two beans the LIGGGHTS lever of a sphere pair is r_i r_j/(r_i + r_j); with the
    clump's spheres of mean radius r that is r/2 (exact for the paper's equal spheres)."""
    if convention not in CONVENTIONS:
        raise ValueError(f"rolling convention {convention!r}; allowed: {', '.join(CONVENTIONS)}")
    if lever not in LEVERS:
        raise ValueError(f"rolling lever {lever!r}; allowed: {', '.join(LEVERS)}")
    r = sum(s[3] for s in spheres) / len(spheres)
    reff_pp, reff_pw = 0.5 * r, r
    if convention == "liggghts":
        return RollingScale(convention, lever, 0.0, reff_pp, reff_pw, 1.0, 1.0)
    arm = surface_lever(tuple(tuple(s) for s in spheres)) if lever == "centre_of_mass" else r
    return RollingScale(convention, lever, arm, reff_pp, reff_pw, arm / reff_pp, arm / reff_pw)


def engine_coefficients(scale: RollingScale, point: Mapping[str, float]) -> tuple[float, float]:
    """(bean-bean, bean-wall) coefficients for LIGGGHTS from the case's D and G."""
    return (point["rolling_friction_pp"] * scale.pp, point["rolling_friction_pw"] * scale.pw)


# --------------------------------------------------------------------------- the measurement
