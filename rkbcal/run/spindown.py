"""Rolling friction measured on this LIGGGHTS build: the lever arm by spin-down (see rkbcal.rolling).

A sphere spun on a frozen sphere (or the floor) with sliding friction off decelerates only by
rolling friction, so its angular deceleration gives the lever arm LIGGGHTS puts into the torque.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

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


def spin_down(
    workdir: str | Path,
    *,
    model: str,
    radius: float,
    partner_radius: float | None,
    mu: float = 0.1,
    omega0: float = 100.0,
    binary: str | None = None,
) -> SpinDown:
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
        partner = (
            f"fix floor all wall/gran model hertz tangential history rolling_friction {model} "
            f"primitive type 1 zplane 0.0"
        )
        z_a = radius
    else:
        partner = f"create_atoms 1 single 0 0 0 units box\nset atom 2 diameter {2 * partner_radius!r} density 1271"
        z_a = radius + partner_radius
    (work / "in.spin").write_text(
        SPIN_DECK.format(
            mu=repr(float(mu)),
            model=model,
            z_a=repr(z_a),
            d_a=repr(2 * radius),
            partner=partner,
            settle=50000,
            omega0=repr(float(omega0)),
            spin=80000,
        )
    )
    exe = engine.find_liggghts(binary)
    subprocess.run(
        [exe, "-in", "in.spin", "-log", "log.spin", "-echo", "none"],
        cwd=work,
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        timeout=300,
    )
    data = np.loadtxt(work / "omega.dat", comments="#")
    t, w = data[:, 0], data[:, 1]
    t0 = t[0]
    sel = (t > t0 + 0.002) & (t < t0 + 0.06) & (w > 0.05 * omega0)
    alpha = -float(np.polyfit(t[sel], w[sel], 1)[0])
    g = 9.81
    lever = 0.4 * radius**2 * alpha / (mu * g)
    if partner_radius is None:
        expected, partner_r = radius, 0.0
    else:
        expected, partner_r = radius * partner_radius / (radius + partner_radius), partner_radius
    return SpinDown(model, "wall" if wall else "sphere", radius, partner_r, alpha, lever, expected)
