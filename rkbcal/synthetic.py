"""Synthetic piles of bean clumps with a known slope, for testing the repose-angle estimator.

A pile is built by deposition under a prescribed surface ``S(x, y)`` (a sharp, truncated
or round-topped cone, with possibly unequal left and right flanks): clumps of the paper's
Table 1 bean (7 spheres) at uniformly random orientations are dropped at uniformly random
horizontal positions and fall straight down until a sphere touches the floor or a sphere
already placed; a clump is kept only if every sphere top stays under ``S`` at that
sphere's own (x, y). Dropping continues until the surface is saturated (many drops per
bean footprint), so every patch of ``S`` is covered by beans as far as they fit.

The true angle is the generating cone's slope, ``atan(tan_left)`` / ``atan(tan_right)``; for
a quantity averaged over side views (``PileAngle.mean``) it is the same average of the true
flank angles of the generating surface (:func:`true_flank_angles`), which on an unequal-flank
cone is not the mean of its two slopes.
Why the envelope of sphere tops has the same slope: along a straight flank the process is
the same at every distance from the axis, up to a shift along the surface (the deposit
below is deep, drops are uniform in area and saturate everywhere), so the gap between
``S`` and the highest tops is statistically constant along the flank. A constant gap
shifts the envelope down without tilting it. The gap does change near the floor (one
bean layer) and near the apex or shoulder, which the estimator's band leaves out.

Lengths in metres, angles in degrees. Everything is seeded and numpy-vectorised per drop;
only a surface layer is filled, so the cost grows with the footprint area: a pile of 0.19 m
radius (``RADIUS``, about 1000 beans) takes 2-3 s on this machine under load.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

# The paper's Table 1 clump (cases/rkb.toml [bean] spheres_mm), x y z r in mm.
TABLE1_MM = (
    (-5.12608, -0.737998, 0.001023, 2.825),
    (-1.71011, -0.437636, 0.000504428, 2.825),
    (1.70689, -0.437273, 9.96663e-05, 2.825),
    (5.12392, -0.736911, -0.000191162, 2.825),
    (-3.00124, 0.791227, 0.000190607, 2.825),
    (-0.00130533, 1.39955, -0.000395664, 2.825),
    (2.99876, 0.791864, -0.000520125, 2.825),
)
R_SPHERE = 2.825e-3  # m


@dataclass(frozen=True)
class Cone:
    """The generating surface: apex at (x0, y0) and height ``height`` above the floor,
    flat to ``plateau`` (m) from the axis, then falling at ``angle_left`` for x < x0 and
    ``angle_right`` for x > x0 (degrees). ``round_top`` (m) replaces the apex by a
    paraboloid tangent to the cone out to that radius (a rounded top)."""

    angle_left: float
    angle_right: float
    base: float  # m: where the steeper flank meets the floor
    plateau: float = 0.0
    round_top: float = 0.0
    x0: float = 0.0
    y0: float = 0.0

    @property
    def height(self) -> float:
        t = max(math.tan(math.radians(self.angle_left)), math.tan(math.radians(self.angle_right)))
        h = (self.base - self.plateau) * t
        return h - 0.5 * t * self.round_top if self.round_top else h

    def surface(self, x, y):
        dx, dy = np.asarray(x) - self.x0, np.asarray(y) - self.y0
        tan = np.where(dx < 0, math.tan(math.radians(self.angle_left)), math.tan(math.radians(self.angle_right)))
        rho = np.maximum(np.hypot(dx, dy) - self.plateau, 0.0)
        if self.round_top:
            # h = H0 - tan rho^2 / (2 a) inside a, H0 - tan (rho - a/2) beyond: slope continuous at a
            a = self.round_top
            fall = np.where(rho < a, rho * rho / (2.0 * a), rho - 0.5 * a)
        else:
            fall = rho
        top = max(math.tan(math.radians(self.angle_left)), math.tan(math.radians(self.angle_right)))
        h0 = (self.base - self.plateau) * top - (0.5 * top * self.round_top if self.round_top else 0.0)
        return h0 - tan * fall


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    """n uniformly random rotation matrices (from uniform unit quaternions)."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        1,
    )


def deposit(
    cone: Cone,
    *,
    seed: int = 0,
    shell: float = 0.025,
    trials_per_volume: float = 3.0e7,
    clump=TABLE1_MM,
    n_strays: int = 0,
    batch: int = 2000,
    stray_side: float | None = None,
) -> pd.DataFrame:
    """Spheres (x, y, z, radius, mol) of clumps packed under ``cone.surface`` on z = 0.

    Random sequential placement: candidate clumps at uniformly random positions in the
    layer ``shell`` (m, vertical) under the surface and uniformly random orientations are
    kept when no sphere overlaps a sphere already placed, every sphere top stays under
    the surface at that sphere's own (x, y) and no sphere goes below the floor. About
    ``trials_per_volume`` candidates per m³ of the layer (3e7 is ~16 per bean volume)
    bring the packing close to its jamming limit, so the surface is covered as densely as
    beans fit, like the free surface of a settled pile. Only the surface layer is
    filled (the interior is never seen by the estimator and would only cost time).
    ``n_strays`` loose beans lie flat on the floor beyond the toe; with ``stray_side`` (degrees
    from +x) all of them within 45° of that direction.
    """
    rng = np.random.default_rng(seed)
    body = np.asarray(clump, float)[:, :3] * 1e-3
    body -= body.mean(axis=0)
    r = float(np.asarray(clump, float)[0, 3]) * 1e-3
    t_min = min(math.tan(math.radians(cone.angle_left)), math.tan(math.radians(cone.angle_right)))
    foot = cone.plateau + cone.height / t_min + 0.5 * (cone.round_top or 0.0)  # gentle side reaches farthest
    n_trials = int(trials_per_volume * math.pi * foot * foot * shell)
    placed = np.empty((0, 3))
    tree = None
    for start in range(0, n_trials, batch):
        m = min(batch, n_trials - start)
        rho = foot * np.sqrt(rng.uniform(0, 1, m))
        phi = rng.uniform(0, 2 * math.pi, m)
        cx, cy = cone.x0 + rho * np.cos(phi), cone.y0 + rho * np.sin(phi)
        cz = cone.surface(cx, cy) - rng.uniform(0, shell, m)
        sph = np.einsum("nij,kj->nki", random_rotations(rng, m), body) + np.stack([cx, cy, cz], -1)[:, None, :]
        ok = np.all(sph[:, :, 2] + r <= cone.surface(sph[:, :, 0], sph[:, :, 1]), axis=1)
        ok &= np.all(sph[:, :, 2] >= r, axis=1)
        flat = sph.reshape(-1, 3)
        if tree is not None:
            hit = np.asarray([bool(h) for h in tree.query_ball_point(flat, 2.0 * r * (1 - 1e-9))])
            ok &= ~hit.reshape(m, -1).any(axis=1)
        # conflicts among this batch's candidates: the earlier accepted one wins
        idx = np.flatnonzero(ok)
        if len(idx):
            from scipy.spatial import cKDTree

            cand = sph[idx].reshape(-1, 3)
            owner = np.repeat(np.arange(len(idx)), len(body))
            pairs = cKDTree(cand).query_pairs(2.0 * r * (1 - 1e-9), output_type="ndarray")
            clash: dict[int, set] = {}
            for a, b in owner[pairs]:
                if a != b:
                    lo, hi = (a, b) if a < b else (b, a)
                    clash.setdefault(hi, set()).add(lo)
            kept = np.zeros(len(idx), bool)
            for k in range(len(idx)):
                kept[k] = not any(kept[j] for j in clash.get(k, ()))
            placed = np.vstack([placed, sph[idx[kept]].reshape(-1, 3)])
            tree = cKDTree(placed)
    n_beans = len(placed) // len(body)
    mol = np.repeat(np.arange(1, n_beans + 1), len(body))
    out = pd.DataFrame({"x": placed[:, 0], "y": placed[:, 1], "z": placed[:, 2], "radius": r, "mol": mol})
    if n_strays:
        out = pd.concat([out, _strays(cone, foot, body, r, rng, n_strays, n_beans, stray_side)], ignore_index=True)
    return out


def _strays(cone, foot, body, r, rng, n, first_mol, side=None) -> pd.DataFrame:
    """Beans lying flat on the floor beyond the toe: half touching the pile's edge, half
    one to four bean lengths out (a real pile's rolled-away beans)."""
    rows = []
    length = float(np.ptp(body[:, 0])) + 2 * r
    for k in range(n):
        phi = rng.uniform(0, 2 * math.pi) if side is None else math.radians(side) + rng.uniform(-0.25, 0.25) * math.pi
        out = rng.uniform(0.0, 0.5) if k % 2 == 0 else rng.uniform(1.0, 4.0)
        rho = foot + out * length + 0.5 * length
        turn = rng.uniform(0, 2 * math.pi)
        c, s = math.cos(turn), math.sin(turn)
        x = cone.x0 + rho * math.cos(phi) + c * body[:, 0] - s * body[:, 1]
        y = cone.y0 + rho * math.sin(phi) + s * body[:, 0] + c * body[:, 1]
        rows.append(pd.DataFrame({"x": x, "y": y, "z": r + body[:, 2], "radius": r, "mol": first_mol + k + 1}))
    return pd.concat(rows, ignore_index=True)


# The pile size of the bias table: footprint radius (m) of the steeper flank. The real
# LIGGGHTS piles of docs/instrument.md reach about 0.13 m, where one synthetic pile's reading
# scatters by sd 0.2-0.8° from pile to pile (15-30°); the scatter falls faster than 1/radius
# (docs/estimator.md), and at 0.19 m (850-1900 beans, 2-3 s per pile) it is 0.05-0.35°.
RADIUS = 0.19
STRAYS = 6


def pile_types(a: float, radius: float = RADIUS) -> dict[str, dict]:
    """Pile types of the bias table: name -> Cone keyword arguments at slope ``a`` (degrees),
    footprint radius ``radius`` (m). ``off-axis``: the apex is 0.4 radius away from the origin
    of the floor and three times as many strays all lie on one side, half of them touching the
    toe (so they stay in the pile): neither the floor's centre nor the centroid of the beans,
    nor of the footprint, is under the apex (``deposit_kind``)."""
    k = radius / 0.085
    return {
        "sharp": dict(angle_left=a, angle_right=a, base=radius),
        "truncated": dict(angle_left=a, angle_right=a, base=radius, plateau=0.3 * radius),
        "round": dict(angle_left=a, angle_right=a, base=radius, round_top=0.45 * radius),
        "off-axis": dict(angle_left=a, angle_right=a, base=radius, x0=0.031 * k, y0=-0.017 * k),
        "unequal": dict(angle_left=a, angle_right=a + 8.0, base=radius),
    }


def deposit_kind(kind: str, cone: Cone, seed: int, n_strays: int = STRAYS) -> pd.DataFrame:
    """The bias table's pile of one type: ``off-axis`` has its strays on one side."""
    if kind == "off-axis":  # its own random stream (not the sharp pile moved), strays on one side
        return deposit(cone, seed=seed + 1000, n_strays=3 * n_strays, stray_side=0.0)
    return deposit(cone, seed=seed, n_strays=n_strays)


def true_flank_angles(cone: Cone, n_views: int, slab: float | None = None, n_grid: int = 801) -> dict:
    """The true flank angle of every side view of the generating surface, degrees.

    For a view at azimuth ``v`` (image horizontal ``s``, depth ``t``) the flank is the upper
    edge of ``S`` over the slab ``|t| <= slab`` plotted against the distance from the apex
    ``sign(s) hypot(s, t)`` -- what ``pile.repose_angle`` measures on the spheres -- or, with
    ``slab=None``, the photograph's silhouette ``max over all t`` against ``|s|``. It is
    computed on a grid and a line fitted between 15 % and 60 % of the height (below any flat
    or rounded top, above the floor). On a symmetric cone both are the generator line. On an
    unequal-flank cone the silhouette of a flank can come from the other, gentler half
    (slope ``min(tan own, tan other / |sin v|)``), so its mean over views is not the mean of
    the two slopes; the slab flank is the own half's slope except within the slab of the
    join. Returns {(view, side): angle}."""
    h0 = float(cone.surface(cone.x0, cone.y0))
    foot = (
        cone.plateau
        + cone.height / min(math.tan(math.radians(cone.angle_left)), math.tan(math.radians(cone.angle_right)))
        + cone.round_top
    )
    depth = foot if slab is None else slab
    t = np.linspace(-depth, depth, n_grid if slab is None else 41)
    d = np.linspace(0.0, foot, 200)
    out = {}
    for k in range(n_views):
        v = math.radians(180.0 * k / n_views)
        c, sn = math.cos(v), math.sin(v)
        for side, sign in (("left", -1.0), ("right", 1.0)):
            if slab is None:
                s = sign * d[:, None] + 0.0 * t[None, :]
            else:  # points at distance d from the apex, depth t: s = sqrt(d^2 - t^2)
                s = sign * np.sqrt(np.maximum(d[:, None] ** 2 - t[None, :] ** 2, 0.0))
            tt = np.where(np.abs(t[None, :]) <= d[:, None], t[None, :], 0.0) if slab is not None else t[None, :]
            x = cone.x0 + s * c - tt * sn
            y = cone.y0 + s * sn + tt * c
            z = cone.surface(x, y)
            if slab is not None:  # pile.VIEW_ARC: within an arc distance `slab` of the view plane
                z = np.where(d[:, None] * np.arctan2(np.abs(tt), np.abs(s)) <= slab, z, -np.inf)
            edge = z.max(axis=1)
            sel = (edge >= 0.15 * h0) & (edge <= 0.60 * h0)
            slope = np.polyfit(d[sel], edge[sel], 1)[0]
            out[(180.0 * k / n_views, side)] = math.degrees(math.atan(abs(slope)))
    return out


def bias_rows(
    kinds=None,
    angles=(15.0, 22.0, 30.0, 38.0, 45.0),
    seeds=range(8),
    radius: float = RADIUS,
    n_views: int | None = None,
    estimator=None,
) -> list[dict]:
    """One row per synthetic pile and compared quantity: ``mean`` (over every flank of every
    view) against the mean of the true flank angles of the same views, and for ``unequal``
    piles also ``left`` / ``right`` (the 0° view) against the true left and right slopes."""
    if estimator is None:
        from . import pile as estimator
    kinds = kinds or ("sharp", "truncated", "round", "off-axis", "unequal")
    rows = []
    for a in angles:
        for kind in kinds:
            kw = pile_types(a, radius)[kind]
            if kind == "unequal" and a + 8.0 > 46.0:
                continue
            cone = Cone(**kw)
            truth = None
            for seed in seeds:
                atoms = deposit_kind(kind, cone, seed)
                res = estimator.repose_angle(atoms, **({} if n_views is None else {"n_views": n_views}))
                if truth is None:
                    # the estimator's own measurand: section within its arc, or the silhouette
                    slab = getattr(estimator, "VIEW_SLAB_DIAMETERS", 0.0) * 2.0 * R_SPHERE or None
                    truth = true_flank_angles(cone, res.n_views, slab)
                true_mean = float(np.mean([truth[(f.view, f.side)] for f in res.flanks]))
                base = {
                    "kind": kind,
                    "angle": a,
                    "seed": seed,
                    "radius": radius,
                    "n_beans": int(atoms["mol"].nunique()),
                    "quality": res.quality,
                    "axis_error": math.hypot(res.axis[0] - cone.x0, res.axis[1] - cone.y0),
                }
                rows.append({**base, "what": "mean", "true": true_mean, "read": res.mean})
                if kind == "unequal":
                    rows.append({**base, "what": "left", "true": truth[(0.0, "left")], "read": res.left})
                    rows.append({**base, "what": "right", "true": truth[(0.0, "right")], "read": res.right})
    for r in rows:
        r["error"] = r["read"] - r["true"]
    return rows


def summarise(rows: list[dict]) -> list[dict]:
    """Per (kind, angle, what): n, mean error, 95 % CI half-width (t), per-pile sd, largest |error|."""
    from scipy import stats

    groups: dict = {}
    for r in rows:
        groups.setdefault((r["kind"], r["angle"], r["what"]), []).append(r)
    out = []
    for (kind, a, what), rs in groups.items():
        e = np.array([r["error"] for r in rs])
        n = len(e)
        sd = float(e.std(ddof=1)) if n > 1 else math.nan
        half = float(stats.t.ppf(0.975, n - 1) * sd / math.sqrt(n)) if n > 1 else math.nan
        out.append(
            {
                "kind": kind,
                "angle": a,
                "what": what,
                "n": n,
                "true": float(np.mean([r["true"] for r in rs])),
                "mean_error": float(e.mean()),
                "ci": half,
                "sd": sd,
                "max_abs": float(np.abs(e).max()),
                "radius": rs[0]["radius"],
                "n_beans": float(np.mean([r["n_beans"] for r in rs])),
                "poor": sum(r["quality"] != "good" for r in rs),
            }
        )
    return out


# --------------------------------------------------------------------------- a fast pile for a fake engine


def lattice_cone(angle: float, n_beans: int, seed: int) -> pd.DataFrame:
    """A cheap pile of known angle for a stand-in engine: ``7 n_beans`` spheres of the Table 1 radius on
    a jittered, turned hexagonal lattice of touching spheres over a disc, each raised so that its top
    lies on a sharp cone of slope ``angle`` (degrees). The beans are 7 spheres each by ``mol``, not
    clumps: only the envelope of the tops matters to the estimator. Milliseconds to build, unlike
    :func:`deposit`; the 180-view estimator reads it 0.04-0.1 deg low (100-200 beans, 12-50 deg)."""
    if not (0.0 < angle < 90.0) or n_beans < 1:
        raise ValueError(f"lattice_cone: angle {angle!r} deg and n_beans {n_beans!r}; allowed: 0 < angle < 90, n >= 1")
    rng = np.random.default_rng([int(seed), 41])
    n = 7 * int(n_beans)
    a = 2.0 * R_SPHERE  # touching neighbours
    radius = math.sqrt(n * (math.sqrt(3.0) / 2.0) * a * a / math.pi)
    m = int(radius / a) + 2
    i, j = np.meshgrid(np.arange(-m, m + 1), np.arange(-m, m + 1))
    x = ((i + 0.5 * (j % 2)) * a).ravel() + rng.uniform(-0.25, 0.25, i.size) * a
    y = (j * a * math.sqrt(3.0) / 2.0).ravel() + rng.uniform(-0.25, 0.25, i.size) * a
    keep = np.argsort(np.hypot(x, y), kind="stable")[:n]
    turn = rng.uniform(0.0, 2.0 * math.pi)
    x, y = x[keep] * math.cos(turn) - y[keep] * math.sin(turn), x[keep] * math.sin(turn) + y[keep] * math.cos(turn)
    rho = np.hypot(x, y)
    tan = math.tan(math.radians(angle))
    z = np.maximum(tan * (rho.max() + R_SPHERE - rho) - R_SPHERE, R_SPHERE)
    return pd.DataFrame(
        {
            "id": np.arange(1, n + 1),
            "type": 1,
            "mol": rng.permutation(np.repeat(np.arange(1, int(n_beans) + 1), 7)),
            "x": x,
            "y": y,
            "z": z,
            "vx": 0.0,
            "vy": 0.0,
            "vz": 0.0,
            "radius": R_SPHERE,
        }
    )


def dump_text(atoms: pd.DataFrame, timestep: int = 0) -> str:
    """``atoms`` as one snapshot of a LIGGGHTS custom text dump (the columns in their order)."""
    lo = [float(atoms[c].min()) - 0.01 for c in ("x", "y", "z")]
    hi = [float(atoms[c].max()) + 0.01 for c in ("x", "y", "z")]
    head = [
        "ITEM: TIMESTEP",
        str(int(timestep)),
        "ITEM: NUMBER OF ATOMS",
        str(len(atoms)),
        "ITEM: BOX BOUNDS ff ff ff",
        *(f"{a:.6g} {b:.6g}" for a, b in zip(lo, hi)),
        "ITEM: ATOMS " + " ".join(atoms.columns),
    ]
    ints = {"id", "type", "mol"}
    rows = [
        " ".join(str(int(v)) if c in ints else repr(float(v)) for c, v in zip(atoms.columns, row))
        for row in atoms.itertuples(index=False)
    ]
    return "\n".join(head + rows) + "\n"
