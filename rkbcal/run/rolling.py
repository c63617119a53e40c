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
  the clump's centre of mass. Measured on this build with :func:`spin_down`.

Equal torque per contact needs ``mu_liggghts = mu_edem * R / r_eff``. ``R`` for a clump
(``rolling_lever``) is either the mean distance of the clump's exposed surface from its
centre of mass (``centre_of_mass``, EDEM's documented definition applied to the whole
particle) or the contacting sphere's own radius (``sphere``). This module is the one
place where the conversion is made.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Mapping, Sequence

if TYPE_CHECKING:  # for the annotations; the functions import numpy themselves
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
        return {"convention": self.convention, "lever": self.lever, "lever_arm_m": self.lever_arm,
                "reff_pp_m": self.reff_pp, "reff_pw_m": self.reff_pw, "factor_pp": self.pp, "factor_pw": self.pw}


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
    azim = math.pi * (1.0 + 5.0 ** 0.5) * k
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


def _union_centroid(sph) -> "np.ndarray":
    import numpy as np

    from ..case import clump_union  # case imports this module at load time; the grid is cached there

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
SPIN_DECK = """\
# rkbcal spin-down: sphere A spun about a horizontal axis on a frozen partner, no sliding friction
atom_style      sphere
atom_modify     map array
boundary        f f f
newton          off
communicate     single vel yes
units           si
region          domain block -0.02 0.02 -0.02 0.02 -0.02 0.03 units box
create_box      1 domain
neighbor        0.001 bin
neigh_modify    delay 0
fix m1 all property/global youngsModulus peratomtype 15e6
fix m2 all property/global poissonsRatio peratomtype 0.3
fix m3 all property/global coefficientRestitution peratomtypepair 1 0.25
fix m4 all property/global coefficientFriction peratomtypepair 1 0.0
fix m5 all property/global coefficientRollingFriction peratomtypepair 1 {mu}
pair_style      gran model hertz tangential history rolling_friction {model}
pair_coeff      * *
timestep        1e-6
create_atoms    1 single 0 0 {z_a} units box
set             atom 1 diameter {d_a} density 1271
{partner}
group           A id 1
fix             g A gravity 9.81 vector 0.0 0.0 -1.0
fix             nve A nve/sphere
variable        wx equal omegax[1]
variable        za equal z[1]
variable        t equal step*1e-6
run             {settle}
set             atom 1 omegax {omega0}
fix             out all print 200 "${{t}} ${{wx}} ${{za}}" file omega.dat screen no
run             {spin}
"""


@dataclass(frozen=True)
class SpinDown:
    model: str
    partner: str  # "wall" or "sphere"
    radius: float  # m, the spun sphere
    partner_radius: float  # m (0 for the wall)
    alpha: float  # rad/s2, measured angular deceleration
    lever: float  # m, lever implied by alpha = mu m g R / I
    expected: float  # m, r_eff of the LIGGGHTS formula


def spin_down(workdir: str | Path, *, model: str, radius: float, partner_radius: float | None,
              mu: float = 0.1, omega0: float = 100.0, binary: str | None = None) -> SpinDown:
    """Spin a sphere on a frozen sphere (or the floor) and measure its lever arm.

    Sliding friction is zero, so the only torque is rolling friction: I dw/dt = -mu F_n R,
    with F_n = m g at rest and I = 0.4 m r^2, so R = 0.4 r^2 alpha / (mu g). The fit uses
    the first 0.06 s after the spin starts, before a sphere balanced on a sphere drifts off
    its apex."""
    import subprocess

    import numpy as np

    from . import engine

    if model not in ("cdt", "epsd2"):
        raise ValueError(f"rolling model {model!r}; allowed: cdt, epsd2")
    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    wall = partner_radius is None
    if partner_radius is None:  # the wall
        partner = (f"fix floor all wall/gran model hertz tangential history rolling_friction {model} "
                   f"primitive type 1 zplane 0.0")
        z_a = radius
    else:
        partner = f"create_atoms 1 single 0 0 0 units box\nset atom 2 diameter {2 * partner_radius!r} density 1271"
        z_a = radius + partner_radius
    (work / "in.spin").write_text(SPIN_DECK.format(mu=repr(float(mu)), model=model, z_a=repr(z_a),
                                                   d_a=repr(2 * radius), partner=partner, settle=50000,
                                                   omega0=repr(float(omega0)), spin=80000))
    exe = engine.find_liggghts(binary)
    subprocess.run([exe, "-in", "in.spin", "-log", "log.spin", "-echo", "none"], cwd=work, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, timeout=300)
    data = np.loadtxt(work / "omega.dat", comments="#")
    t, w = data[:, 0], data[:, 1]
    t0 = t[0]
    sel = (t > t0 + 0.002) & (t < t0 + 0.06) & (w > 0.05 * omega0)
    alpha = -float(np.polyfit(t[sel], w[sel], 1)[0])
    g = 9.81
    lever = 0.4 * radius ** 2 * alpha / (mu * g)
    if partner_radius is None:
        expected, partner_r = radius, 0.0
    else:
        expected, partner_r = radius * partner_radius / (radius + partner_radius), partner_radius
    return SpinDown(model, "wall" if wall else "sphere", radius, partner_r, alpha, lever, expected)
