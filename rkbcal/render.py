"""Pictures of simulated piles (paper Figure 13): a 3-D side view beside the repose-angle fit.

For each pile, two panels side by side:

* left: the beans seen from the side, camera on the -y axis looking along +y
  (parallel projection, z up), so the image's horizontal axis is x, the
  ``0°`` view of :func:`rkbcal.pile.repose_angle`.  Drawn with pyvista
  off screen (the optional ``render`` extra: ``pip install 'rkbcal[render]'``);
  without pyvista (or without a working OpenGL) the same view is drawn with
  matplotlib as depth-shaded circles, and the caller is told so.
* right: the silhouette of that view -- every sphere top, the envelope (the
  highest top per bin), the fitted height band -- and the left and right
  flank lines with their angles, recomputed with :mod:`rkbcal.pile`'s own
  steps (stray removal, axis, envelope, hinge fit, least-squares line), so the
  angles are those of the 0° view in ``result.json``.

The figure is written atomically (temp file + ``os.replace``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from . import pile
from .plots import plt, save_figure

__all__ = [
    "PilePanel",
    "SideProfile",
    "RenderResult",
    "side_profile",
    "render_side_image",
    "pile_figure",
    "pyvista_available",
]

BEAN_COLOUR = "#8e1b1b"  # red kidney bean
IMAGE_SIZE = (900, 640)


@dataclass(frozen=True)
class PilePanel:
    """One pile to draw: its final dump and a caption."""

    dump: Path
    title: str = ""
    measured: float | None = None  # lab angle, deg, drawn as a reference slope


@dataclass(frozen=True)
class FlankLine:
    side: str
    angle: float  # deg
    r2: float
    s: tuple[float, float]  # image coordinate (signed distance from the axis), m, line ends
    h: tuple[float, float]  # heights above the floor at those ends, m
    n_points: int


@dataclass(frozen=True, eq=False)
class SideProfile:
    """The 0° side view of a pile, in metres relative to the pile axis and the floor."""

    s: np.ndarray  # every kept sphere: horizontal image coordinate
    top: np.ndarray  # its top above the floor
    env_s: np.ndarray
    env_h: np.ndarray
    band: tuple[float, float]  # fitted height range, m (repose_angle's fit_heights)
    apex: float
    axis: tuple[float, float]
    flanks: tuple[FlankLine, ...]
    n_strays: int
    bin_width: float
    mean_angle: float  # repose_angle's mean over all views, deg


@dataclass(frozen=True)
class RenderResult:
    path: Path
    backend: str  # "pyvista" or "matplotlib"
    notes: tuple[str, ...] = field(default_factory=tuple)


def pyvista_available() -> bool:
    try:
        import pyvista  # noqa: F401
    except Exception:  # noqa: BLE001 -- ImportError, or a broken VTK build
        return False
    return True


# --------------------------------------------------------------------------- the fit, recomputed


def side_profile(atoms: pd.DataFrame, floor_z: float = 0.0, band: tuple = pile.DEFAULT_BAND) -> SideProfile:
    """Silhouette and flank lines of the 0° view.

    :func:`rkbcal.pile.repose_angle` is run first for the official numbers (its
    bin width, which it may have narrowed for a small pile, and its fitted
    height band); the envelope and the lines are then redone with its steps to
    get the points to draw.  The angles shown are ``repose_angle``'s own.
    """
    official = pile.repose_angle(atoms, floor_z=floor_z, band=band)
    width = float(official.bin_width)
    x, y, z, rad, mol = pile.pile_arrays(atoms)
    diameter = 2.0 * float(np.median(rad))  # as repose_angle: over every sphere, strays too
    keep = pile.main_pile(x, y, z, rad, mol)
    x, y, z, rad = x[keep], y[keep], z[keep], rad[keep]
    top = z + rad - floor_z
    apex = float(top.max())
    xa, ya = official.axis
    # the band's bottom edge (the hinge and the stretch) and where the fitted line stops (fit_heights)
    lo = max(band[0] * apex, pile.TOE_LAYER_DIAMETERS * diameter)
    stop, hi = (float(v) for v in official.fit_heights)
    angle_of = {f.side: f for f in official.flanks if float(f.view) == 0.0}
    s = x - xa
    env_s, env_h = pile.surface_envelope(s, top, width)
    flanks = []
    for side, sign, on_side in (("left", -1.0, env_s < 0), ("right", 1.0, env_s > 0)):
        d, h = np.abs(env_s[on_side]), env_h[on_side]
        _, sel, _, _ = pile._flank_stretch(d, h, lo, hi, width, stop=stop)
        if sel.sum() < 2:
            continue
        slope, r2 = pile.fit_line(d[sel], h[sel])
        icpt = float(h[sel].mean() - slope * d[sel].mean())
        d0, d1 = float(d[sel].min()), float(d[sel].max())
        off = angle_of.get(side)
        flanks.append(
            FlankLine(
                side,
                float(off.angle) if off else math.degrees(math.atan(abs(slope))),
                float(off.r2) if off else r2,
                (sign * d0, sign * d1),
                (icpt + slope * d0, icpt + slope * d1),
                int(sel.sum()),
            )
        )
    return SideProfile(
        s,
        top,
        env_s,
        env_h,
        (stop, hi),
        apex,
        (float(xa), float(ya)),
        tuple(flanks),
        int(official.n_strays),
        width,
        float(official.mean),
    )


# --------------------------------------------------------------------------- the 3-D view


def render_side_image(atoms: pd.DataFrame, size: tuple[int, int] = IMAGE_SIZE) -> np.ndarray:
    """RGB image (h, w, 3) of the spheres from the side, rendered off screen with pyvista.

    Raises ImportError when pyvista is missing; other exceptions when VTK cannot render.
    """
    import pyvista as pv

    pv.OFF_SCREEN = True
    pts = atoms[["x", "y", "z"]].to_numpy(dtype=float)
    rad = atoms["radius"].to_numpy(dtype=float)
    cloud = pv.PolyData(pts)
    cloud["diameter"] = 2.0 * rad
    balls = cloud.glyph(
        geom=pv.Sphere(radius=0.5, theta_resolution=14, phi_resolution=14), scale="diameter", orient=False
    )
    span = float(np.ptp(pts[:, 0])) if len(pts) > 1 else 1.0
    cx, cy = float(np.median(pts[:, 0])), float(np.median(pts[:, 1]))
    floor = pv.Plane(
        center=(cx, cy, 0.0), direction=(0, 0, 1), i_size=1.3 * span + 4 * rad.max(), j_size=1.3 * span + 4 * rad.max()
    )
    plotter = pv.Plotter(off_screen=True, window_size=list(size))
    try:
        plotter.set_background("white")  # type: ignore[arg-type]  # pyvista's decorator types drop the bound self
        plotter.add_mesh(floor, color="#d9d9d9")
        plotter.add_mesh(balls, color=BEAN_COLOUR, smooth_shading=True, specular=0.3)
        try:
            plotter.enable_anti_aliasing("ssaa")
        except Exception:  # noqa: BLE001 -- older VTK: jagged edges are fine
            pass
        plotter.enable_parallel_projection()  # type: ignore[call-arg]  # pyvista's decorator types drop the bound self
        plotter.camera_position = [
            (cx, cy - 10.0 * span - 1.0, float(np.median(pts[:, 2]))),
            (cx, cy, float(np.median(pts[:, 2]))),
            (0.0, 0.0, 1.0),
        ]
        plotter.reset_camera()  # type: ignore[call-arg]  # pyvista's decorator types drop the bound self
        plotter.camera.zoom(1.1)
        img = plotter.screenshot(return_img=True)
    finally:
        plotter.close()
    return _crop(np.asarray(img)[..., :3])


def _crop(img: np.ndarray, margin: int = 12) -> np.ndarray:
    """Cut the white border off a rendered image (keeps ``margin`` pixels)."""
    ink = np.any(img < 250, axis=2)
    rows, cols = np.flatnonzero(ink.any(axis=1)), np.flatnonzero(ink.any(axis=0))
    if not rows.size:
        return img
    r0, r1 = max(rows[0] - margin, 0), min(rows[-1] + margin + 1, img.shape[0])
    c0, c1 = max(cols[0] - margin, 0), min(cols[-1] + margin + 1, img.shape[1])
    return img[r0:r1, c0:c1]


def _draw_side_matplotlib(ax, atoms: pd.DataFrame) -> None:
    """Fallback side view: one circle per sphere, farther ones drawn first and darker."""
    from matplotlib.collections import EllipseCollection

    x = atoms["x"].to_numpy(dtype=float)
    y = atoms["y"].to_numpy(dtype=float)
    z = atoms["z"].to_numpy(dtype=float)
    d = 2.0 * atoms["radius"].to_numpy(dtype=float)
    order = np.argsort(-y)  # far (large y) first; the camera is at -y
    depth = (y - y.min()) / (np.ptp(y) or 1.0)
    base = np.array([0x8E, 0x1B, 0x1B]) / 255.0
    colours = np.clip(base[None, :] * (1.15 - 0.6 * depth[:, None]), 0, 1)
    coll = EllipseCollection(
        d[order],
        d[order],
        np.zeros(len(x)),
        units="xy",
        offsets=np.column_stack([x, z])[order],
        offset_transform=ax.transData,
        facecolors=colours[order],
        edgecolors="black",
        linewidths=0.2,
    )
    ax.add_collection(coll)
    pad = float(d.max())
    ax.set_xlim(x.min() - pad, x.max() + pad)
    ax.set_ylim(min(0.0, z.min() - pad), z.max() + 2 * pad)
    ax.axhline(0.0, color="grey", linewidth=1)
    ax.set_aspect("equal")
    ax.set_xlabel("x, m")
    ax.set_ylabel("z, m")


def _draw_profile(ax, prof: SideProfile, measured: float | None) -> None:
    mm = 1e3
    ax.scatter(prof.s * mm, prof.top * mm, s=4, c="#bbbbbb", label="sphere tops")
    ax.scatter(prof.env_s * mm, prof.env_h * mm, s=14, c="black", label="envelope (silhouette)")
    ax.axhspan(prof.band[0] * mm, prof.band[1] * mm, color="#fdd49e", alpha=0.35, label="fitted height band")
    colours = {"left": "#1f78b4", "right": "#d95f02"}
    for f in prof.flanks:
        ax.plot(
            np.array(f.s) * mm,
            np.array(f.h) * mm,
            color=colours[f.side],
            linewidth=2.5,
            label=f"{f.side} flank {f.angle:.1f}° (R² {f.r2:.2f}, n={f.n_points})",
        )
        if measured is not None:  # the measured slope through the line's midpoint, for comparison
            sm, hm = np.mean(f.s), np.mean(f.h)
            half = 0.5 * abs(f.s[1] - f.s[0])
            slope = math.tan(math.radians(measured)) * (1 if f.side == "left" else -1)
            ax.plot(
                np.array([sm - half, sm + half]) * mm,
                np.array([hm - slope * half, hm + slope * half]) * mm,
                color="green",
                linestyle="--",
                linewidth=1.2,
            )
    if measured is not None and prof.flanks:
        ax.plot([], [], color="green", linestyle="--", label=f"measured {measured:g}° (lab)")
    ax.axhline(0, color="grey", linewidth=1)
    ax.set_aspect("equal")
    ax.set_xlabel("distance from the pile axis (0° view), mm")
    ax.set_ylabel("height above the floor, mm")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.3), ncol=3, frameon=False)
    ax.grid(alpha=0.25)


def pile_figure(panels: Sequence[PilePanel], path: str | os.PathLike, *, use_pyvista: bool = True) -> RenderResult:
    """One row per pile: 3-D side view | silhouette with flank fits.  Returns the backend used."""
    notes: list[str] = []
    backend = "pyvista" if use_pyvista else "matplotlib"
    if use_pyvista and not pyvista_available():
        backend = "matplotlib"
        notes.append("pyvista is not installed (optional extra `render`); the pile view is drawn with matplotlib")
    loaded = [(p, pile.read_dump(p.dump).atoms) for p in panels]
    images: list[np.ndarray | None] = []
    for _, atoms in loaded:
        img = None
        if backend == "pyvista":
            try:
                img = render_side_image(atoms)
            except Exception as exc:  # noqa: BLE001 -- VTK without a usable OpenGL: say so and fall back
                backend = "matplotlib"
                notes.append(f"pyvista could not render ({type(exc).__name__}: {exc}); drawn with matplotlib")
        images.append(img)

    fig, axes = plt.subplots(
        len(loaded), 2, figsize=(14, 3.9 * len(loaded)), squeeze=False, gridspec_kw={"width_ratios": [1.15, 1]}
    )
    for row, ((panel, atoms), img) in enumerate(zip(loaded, images)):
        left, right = axes[row]
        if img is not None and backend == "pyvista":
            left.imshow(img)
            left.set_axis_off()
        else:
            _draw_side_matplotlib(left, atoms)
        left.set_title(panel.title or panel.dump.parent.parent.name, fontsize=10)
        try:
            prof = side_profile(atoms)
        except Exception as exc:  # noqa: BLE001 -- an unmeasurable pile still gets its picture
            right.text(
                0.5,
                0.5,
                f"no flank fit: {exc}",
                ha="center",
                va="center",
                wrap=True,
                fontsize=9,
                transform=right.transAxes,
            )
            right.set_axis_off()
            continue
        _draw_profile(right, prof, panel.measured)
        right.set_title(f"silhouette of the 0° view; repose angle over all views {prof.mean_angle:.1f}°", fontsize=10)
    fig.tight_layout()
    return RenderResult(save_figure(fig, path), backend, tuple(notes))
