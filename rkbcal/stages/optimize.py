"""Stage ``optimize``: the RSM optimum by GWO and FPA, and the set of all optima (paper 3.3.2, Table 7, Fig. 12).

Input: ``W/ccd/model.json`` (a :class:`rkbcal.stats.rsm.QuadraticModel` dict; extra
keys are ignored) and the measured angle of the case (``lab.repose_angle_mean``
or the mean of ``lab.repose_angles``).

Objective (paper Eq. 3 without the 100 %)::

    RE(x) = |RPA_pred(x) - RPA_measured| / RPA_measured,   x in natural units

minimised over the region by :func:`rkbcal.stats.optimizers.gwo` and
:func:`rkbcal.stats.optimizers.fpa`, each from several seeds.

Region
------
``factorial`` (default): the CCD's factorial box, coded [-1, +1] on every
factor, i.e. the ``low``..``high`` of the model's coding.  This is the region
the paper optimised in: its GWO answer D = 0.0200 is exactly the -1 level, a
point on the region boundary.  It is also the region where the quadratic is
interpolating (the box's corners are design points).  ``axial``: the box
[-alpha, +alpha] that also spans the axial runs; its corners are
extrapolation (a rotatable CCD covers the circle of radius alpha, not the
square).  Either box is intersected with the physical range of each factor
(friction >= 0, restitution in (0, 1], ...).

Identifiability
---------------
One response and k >= 2 parameters: RE = 0 holds on a (k-1)-dimensional level
set, and any optimiser lands somewhere on it depending on its seed.  The stage
therefore computes that set (``solutions.csv``; for k = 2 the level curve,
ordered along each branch; for k = 1 the roots; for k > 2 samples) and picks
the recommended point by a stated rule, :data:`RULE`: the solution closest
to the region centre in coded units.  Every listed solution predicts the
measured angle within :data:`rkbcal.stats.surface.SOLUTION_TOL_DEG` (in
practice ~1e-12 deg: each point is an exact root of the quadratic along one
axis).

Outputs (``W/optimize/``)
-------------------------
``history.csv``     algorithm, seed, iteration, best_relative_error
``summary.csv``     one row per algorithm (its best seed, with the spread
                    over seeds) and a ``recommended`` row; also the digest of
                    model.json and the measured angle, so ``validate`` can
                    refuse a stale summary
``solutions.csv``   the RE = 0 set in the region
``convergence.png`` Figure 12: best RE per iteration, every seed, median bold
``surface.png``     response contour with the target line and the solutions
``optimize.json``   settings, region, span of the solution set, notes

No solution in the region (the target is outside the model's predicted range
there): InputError naming the closest point and its RE, and nothing is
written (an earlier summary is left alone; ``validate`` notices it no longer
matches the model or the measured angle only if those changed).

Another response
----------------
``response`` (``--response bulk_density``): the quadratic of ``W/ccd-<response>/model.json`` against the
lab's mean of that response (or ``target``, in its unit), into ``W/optimize-<response>/``; the columns
and keys named after the angle (``predicted_repose_angle``, ``measured_repose_angle``,
``target_repose_angle``) are named after the response instead (``predicted_bulk_density``, ...).
``validate`` reads ``W/optimize/`` only.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..case import FRICTION_CEILING, YOUNGS_MODULUS_CEILING, YOUNGS_MODULUS_FLOOR, Case
from ..errors import InputError
from ..limits import MAX_ITERATIONS, MAX_OPT_SEEDS, MAX_POPULATION, MIN_POPULATION, check_int
from ..run.workdir import check_target, lab_value, require, stage_dir, stage_response
from ..stats.designs import coded_column, rotatable_alpha
from ..stats.optimizers import OPTIMIZERS, OptimizeResult
from ..stats.rsm import QuadraticModel
from ..stats.surface import (
    Region,
    Surface,
    closest_to_centre,
    in_box,
    prediction_range,
    relative_error_objective,
    solution_frame,
    stationary_point,
    surface_solution_set,
    with_recommended,
)
from ..util import atomic_write_csv, atomic_write_json
from . import stage_case

__all__ = [
    "STAGE",
    "THRESHOLD",
    "THRESHOLD_COLUMN",
    "REGIONS",
    "SPACES",
    "RULE",
    "LoadedModel",
    "OptimizeOutput",
    "load_model",
    "model_digest",
    "make_region",
    "optimize",
    "stationary_note",
]

STAGE = "optimize"
MODEL_PATH = ("ccd", "model.json")
THRESHOLD = 1e-6  # RE < 1e-6, i.e. 0.0001 %, the paper's Table 7 criterion
THRESHOLD_COLUMN = "iterations_to_1e-6"
REGIONS = ("factorial", "axial")
SPACES = ("natural", "coded")
RULE = "closest to the region centre in coded units"
RE_FLOOR = 1e-17  # RE = 0 drawn at this height on the log axis


# --------------------------------------------------------------------------- model


@dataclass(frozen=True, eq=False)
class LoadedModel:
    model: QuadraticModel
    raw: Mapping[str, Any]
    path: Path
    sha256: str
    alpha: float  # axial distance of the design, coded units
    alpha_source: str


def model_digest(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def load_model(workdir: str | Path, response: str | None = None) -> LoadedModel:
    """Read ``W/ccd/model.json`` (``response``: W/ccd-<response>/model.json, the CCD of another response)
    tolerantly: only what QuadraticModel.to_dict writes is needed."""
    if response is None:
        path = Path(workdir).joinpath(*MODEL_PATH)
        require(path, "ccd")
    else:
        path = Path(workdir) / f"{MODEL_PATH[0]}-{response}" / MODEL_PATH[1]
        require(path, f"ccd --response {response}")
    data = path.read_bytes()
    try:
        raw = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(
            f"not valid JSON ({exc}); allowed: the model.json written by `rkbcal ccd`", file=str(path)
        ) from None
    if not isinstance(raw, dict):
        raise InputError("not a JSON object; allowed: the model.json written by `rkbcal ccd`", file=str(path))
    try:
        model = QuadraticModel.from_dict(raw)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        raise InputError(
            f"not a quadratic response-surface model ({type(exc).__name__}: {exc}); "
            f"allowed: the model.json written by `rkbcal ccd`",
            file=str(path),
        ) from None
    alpha, source = _design_alpha(raw, model)
    return LoadedModel(model, raw, path, hashlib.sha256(data).hexdigest(), alpha, source)


def _number(v) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v) if math.isfinite(v) and v > 0 else None


def _design_alpha(raw: Mapping[str, Any], model: QuadraticModel) -> tuple[float, str]:
    """Axial distance: a key of model.json if the ccd stage wrote one, else the
    largest |coded| value among the fitted runs, else the rotatable value."""
    for where in (raw, raw.get("region"), raw.get("design")):
        if isinstance(where, Mapping):
            a = _number(where.get("alpha"))
            if a is not None:
                return a, "model.json alpha"
    obs = model.observations
    cols = [coded_column(s) for s in model.symbols if coded_column(s) in obs.columns]
    if cols:
        a = float(np.nanmax(np.abs(obs[cols].to_numpy(dtype=float))))
        if math.isfinite(a) and a >= 1.0:
            return a, "largest coded value of the fitted runs"
    return rotatable_alpha(len(model.symbols)), "rotatable CCD value"


# --------------------------------------------------------------------------- region


def _physical_limits(kind: str) -> tuple[float, float]:
    tiny = 1e-9
    return {
        "friction": (0.0, FRICTION_CEILING),  # case.factor_value_problem's ranges
        "restitution": (tiny, 1.0),
        "poisson": (tiny, 0.5 - tiny),
        "youngs_modulus": (YOUNGS_MODULUS_FLOOR, YOUNGS_MODULUS_CEILING),
    }.get(kind, (-math.inf, math.inf))


def make_region(model: QuadraticModel, kind: str, alpha: float, case: Case | None = None) -> Region:
    if kind not in REGIONS:
        raise InputError(f"unknown region {kind!r}; allowed: {', '.join(REGIONS)}", field="--region")
    w = 1.0 if kind == "factorial" else float(alpha)
    surface = Surface.from_model(model)
    clo = np.full(len(surface.symbols), -w)
    chi = np.full(len(surface.symbols), w)
    notes = []
    if case is not None:
        for j, s in enumerate(surface.symbols):
            try:
                f = case.factor(s)
            except InputError:
                raise InputError(
                    f"the model's factor {s} is not a factor of the case; allowed: "
                    f"{', '.join(x.symbol for x in case.factors)}",
                    file=case.path,
                    field=s,
                ) from None
            plo, phi = _physical_limits(f.kind)
            nlo, nhi = surface.to_natural(clo)[j], surface.to_natural(chi)[j]
            if nlo < plo or nhi > phi:
                clo[j] = max(clo[j], (plo - surface.centre[j]) / surface.half[j])
                chi[j] = min(chi[j], (phi - surface.centre[j]) / surface.half[j])
                notes.append(f"region of {s} clipped to its physical range {plo:g}..{phi:g}")
                if not clo[j] < chi[j]:
                    raise InputError(f"the {kind} region of {s} lies outside its physical range", field=s)
    return Region(kind, w, surface.symbols, clo, chi, surface.to_natural(clo), surface.to_natural(chi), tuple(notes))


# --------------------------------------------------------------------------- messages


def stationary_note(surface: Surface, region: Region, unit: str = "deg") -> str:
    """``; the surface is concave with its maximum 23.1 deg at C=.., D=.. (outside the box): no
    target above it is reachable anywhere`` for a concave/convex model, else "" (``unit``: the response's)."""
    nature, xs, value = stationary_point(surface)
    if nature not in ("maximum", "minimum") or xs is None:
        return ""
    shape, side = ("concave", "above") if nature == "maximum" else ("convex", "below")
    where = "inside" if in_box(xs, region) else "outside"
    return (
        f"; the surface is {shape} with its {nature} {value:.4g} {unit} at "
        f"{_fmt_point(surface.symbols, surface.to_natural(xs))} ({where} the box): no target {side} "
        f"{value:.4g} {unit} is reachable anywhere"
    )


# --------------------------------------------------------------------------- the stage


@dataclass(frozen=True, eq=False)
class OptimizeOutput:
    summary: pd.DataFrame
    history: pd.DataFrame
    solutions: pd.DataFrame
    recommended: dict[str, float]  # natural, by symbol
    target: float
    region: Region
    span: dict[str, tuple[float, float]]  # natural min/max of the solution set per factor
    n_branches: int
    runs: dict[str, list[OptimizeResult]]
    notes: list[str]
    files: dict[str, Path] = field(default_factory=dict)
    measurand: str = "band"  # which angle the target is (case.MEASURANDS)
    response: str = "repose_angle"  # the response whose surface was optimised (target in its unit)
    unit: str = "deg"


def _fmt_point(symbols, x) -> str:
    return ", ".join(f"{s}={v:.6g}" for s, v in zip(symbols, x))


def optimize(
    workdir: str | Path,
    case: str | Path | None = None,
    *,
    seeds: int = 5,
    iterations: int = 1000,
    population: int = 30,
    region: str = "factorial",
    algorithms: Sequence[str] = ("gwo", "fpa"),
    space: str = "coded",
    plots: bool = True,
    target: float | None = None,
    response: str | None = None,
) -> OptimizeOutput:
    """Run the optimize stage on W (see the module docstring); returns what it wrote.

    ``space``: the coordinates the swarms move in, ``natural`` (default, as the
    paper) or ``coded``.  The optimum is reported in natural units either way.
    FPA moves by differences and is indifferent to the choice; GWO is not (its
    step ``|C X_leader - X|`` scales with the distance from the origin), and
    in a narrow natural box far from 0 it converges much more slowly.

    ``target``: the value to reach, in the response's unit (the angle: deg), instead of the lab's mean of the
    response (``--target``).
    ``response``: the response whose CCD surface is optimised (None: the experiment's first, W/ccd into
    W/optimize; another W/ccd-<response> into W/optimize-<response>, ``target`` in its unit, by default the
    lab's mean of it).
    """
    if space not in SPACES:
        raise InputError(f"unknown space {space!r}; allowed: {', '.join(SPACES)}", field="--space")
    seeds = check_int(seeds, 1, MAX_OPT_SEEDS, field="--optimizer-seeds")
    iterations = check_int(iterations, 1, MAX_ITERATIONS, field="--iterations")
    population = check_int(population, MIN_POPULATION, MAX_POPULATION, field="--population")
    unknown = [a for a in algorithms if a not in OPTIMIZERS]
    if unknown:
        raise InputError(f"unknown algorithm {unknown[0]!r}; allowed: {', '.join(OPTIMIZERS)}", field="--algorithms")
    loaded = load_model(workdir) if response is None else None  # first, as before --response: its message
    case, notes = stage_case(workdir, case)
    resp, folder = stage_response(case, response, STAGE)
    first = folder == STAGE
    lm = loaded if loaded is not None else load_model(workdir, None if first else resp.name)
    if not first and lm.model.response != resp.name:
        raise InputError(
            f"a model of {lm.model.response}, not of {resp.name}; allowed: the model.json written by "
            f"`rkbcal ccd --response {resp.name}`",
            file=str(lm.path),
            field="response",
        )
    unit = resp.unit
    y = resp.name  # the response in the names of the columns and keys
    if target is not None:
        target = check_target(target, response=resp)
        target_source = "--target"
    else:
        target = lab_value(case, resp, " or --target")
        target_source = "lab"
    model = lm.model
    surface = Surface.from_model(model)
    symbols = list(surface.symbols)
    reg = make_region(model, region, lm.alpha, case)
    notes = list(notes) + list(reg.notes)

    # no solution: say so before spending time on the swarms
    (ymin, xmin), (ymax, xmax) = prediction_range(surface, reg)
    if not (ymin - 1e-9 <= target <= ymax + 1e-9):
        xc = xmin if target < ymin else xmax
        near = ymin if target < ymin else ymax
        stationary = stationary_note(surface, reg, unit)
        raise InputError(
            f"no parameter combination in the {reg.kind} region predicts {target:g} {unit} (the model predicts "
            f"{ymin:.4g}..{ymax:.4g} {unit} over the box); closest: {_fmt_point(symbols, surface.to_natural(xc))} "
            f"predicting {near:.4g} {unit} (RE {abs(near - target) / target:.3%}){stationary}; nothing written; "
            f"allowed: a target inside the predicted range, --region axial, or a CCD region around the target",
            file=str(lm.path),
        )

    if space == "natural":
        objective, bounds = relative_error_objective(surface, target), reg.bounds
    else:

        def objective(Xc):
            return np.abs(surface.coded(Xc) - target) / abs(target)

        bounds = reg.coded_bounds
    runs: dict[str, list[OptimizeResult]] = {}
    wall: dict[str, float] = {}
    for name in algorithms:
        fn = OPTIMIZERS[name]
        t0 = time.perf_counter()
        rs = [fn(objective, bounds, population=population, iterations=iterations, seed=s) for s in range(seeds)]
        wall[name] = (time.perf_counter() - t0) / seeds
        if space == "coded":  # report natural positions
            rs = [dataclasses.replace(r, x=surface.to_natural(r.x)) for r in rs]
        runs[name] = rs

    solutions = surface_solution_set(model, reg, target)
    if solutions.empty:  # tangent to the level set: the optimisers' best point is the solution
        best = min((r for rs in runs.values() for r in rs), key=lambda r: r.fun)
        solutions = solution_frame(model, surface, [surface.to_coded(best.x)[None, :]], target)
        notes.append("the level set only touches the region; the solution set is the optimisers' best point")
    xr = closest_to_centre(model, reg, target, solutions)
    solutions = with_recommended(model, surface, solutions, xr, target)
    rec = solutions[solutions["recommended"]].iloc[0]
    recommended = {s: float(rec[s]) for s in symbols}
    n_branches = int(solutions["branch"].nunique())
    span = {s: (float(solutions[s].min()), float(solutions[s].max())) for s in symbols}
    if n_branches > 1:
        notes.append(f"the solution set has {n_branches} separate branches in the region")

    history = pd.DataFrame(
        [
            {"algorithm": name, "seed": r.seed, "iteration": it + 1, "best_relative_error": float(v)}
            for name, rs in runs.items()
            for r in rs
            for it, v in enumerate(r.history)
        ]
    )

    common: dict[str, Any] = {
        f"measured_{y}": target,
        f"target_{y}": target,
        "target_source": target_source,
        "region": reg.kind,
        "space": space,
        "seeds": seeds,
        "iterations": iterations,
        "population": population,
        "model_sha256": lm.sha256,
    }
    rows: list[dict[str, Any]] = []
    for name, rs in runs.items():
        best = min(rs, key=lambda r: (r.fun, r.seed))
        X = np.array([r.x for r in rs])
        its = np.array([r.iterations_to(THRESHOLD) or np.nan for r in rs], dtype=float)
        reached = its[np.isfinite(its)]
        pred = float(model.predict(best.x[None, :])[0])
        row: dict[str, Any] = {
            "algorithm": name,
            **{s: float(best.x[j]) for j, s in enumerate(symbols)},
            f"predicted_{y}": pred,
            "relative_error": abs(pred - target) / target,
            THRESHOLD_COLUMN: best.iterations_to(THRESHOLD),
            "seed": best.seed,
        }
        row.update(
            {
                f"{THRESHOLD_COLUMN}_median": float(np.median(reached)) if reached.size else np.nan,
                f"{THRESHOLD_COLUMN}_min": float(reached.min()) if reached.size else np.nan,
                f"{THRESHOLD_COLUMN}_max": float(reached.max()) if reached.size else np.nan,
                "seeds_reaching_1e-6": int(reached.size),
                "relative_error_max_over_seeds": float(max(r.fun for r in rs)),
                "relative_error_first_iteration_median": float(np.median([r.history[0] for r in rs])),
            }
        )
        for j, s in enumerate(symbols):
            row[f"{s}_min"], row[f"{s}_max"] = float(X[:, j].min()), float(X[:, j].max())
            row[f"{s}_sd"] = float(X[:, j].std(ddof=1)) if len(rs) > 1 else 0.0
        row.update(
            {
                "distance_coded": float(np.linalg.norm(surface.to_coded(best.x))),
                "wall_time_per_run_s": wall[name],
                "rule": "",
                **common,
            }
        )
        rows.append(row)
    rows.append(
        {
            "algorithm": "recommended",
            **recommended,
            f"predicted_{y}": float(rec["predicted_repose_angle"]),
            "relative_error": float(rec["relative_error"]),
            THRESHOLD_COLUMN: None,
            "seed": None,
            "distance_coded": float(rec["distance_coded"]),
            "rule": RULE,
            **common,
        }
    )
    summary = pd.DataFrame(rows)
    summary = summary[[c for c in summary.columns if c != "rule"] + ["rule"]]
    for col in (THRESHOLD_COLUMN, "seed", "seeds_reaching_1e-6"):
        summary[col] = summary[col].astype("Int64")

    out = stage_dir(workdir, folder)
    files = {
        "history": out / "history.csv",
        "summary": out / "summary.csv",
        "solutions": out / "solutions.csv",
        "report": out / "optimize.json",
    }
    if plots:
        files["convergence"] = convergence_plot(history, out / "convergence.png", target=target, unit=unit)
        files["surface"] = _surface_plot(model, target, solutions, summary, out / "surface.png")
    if not first:  # the solutions of another response: its name where the angle's stands
        solutions = solutions.rename(columns={"predicted_repose_angle": f"predicted_{y}"})
    report = {
        "stage": STAGE,
        **({} if first else {"response": y, "unit": unit}),
        f"measured_{y}": target,
        f"target_{y}": target,
        "target_source": target_source,
        "model": str(lm.path),
        "model_sha256": lm.sha256,
        "region": {
            "kind": reg.kind,
            "half_width_coded": reg.half_width,
            "alpha": lm.alpha,
            "alpha_source": lm.alpha_source,
            "natural": {s: [float(a), float(b)] for s, a, b in zip(symbols, reg.low, reg.high)},
        },
        "predicted_range": [ymin, ymax],
        "settings": {
            "algorithms": list(algorithms),
            "space": space,
            "seeds": seeds,
            "iterations": iterations,
            "population": population,
            "threshold": THRESHOLD,
        },
        "solutions": {
            "points": int(len(solutions)),
            "branches": n_branches,
            "span": {s: list(v) for s, v in span.items()},
        },
        "recommended": {
            "rule": RULE,
            **recommended,
            f"predicted_{y}": float(rec["predicted_repose_angle"]),
            "distance_coded": float(rec["distance_coded"]),
        },
        "notes": notes,
    }
    atomic_write_csv(files["history"], history)
    atomic_write_csv(files["solutions"], solutions)
    atomic_write_json(files["report"], report)
    atomic_write_csv(files["summary"], summary)  # last: validate reads it
    return OptimizeOutput(
        summary,
        history,
        solutions,
        recommended,
        target,
        reg,
        span,
        n_branches,
        runs,
        notes,
        files,
        case.lab.measurand,
        response=y,
        unit=unit,
    )


# --------------------------------------------------------------------------- figures


def convergence_plot(
    history: pd.DataFrame,
    path: str | Path,
    *,
    target: float | None = None,
    threshold: float = THRESHOLD,
    unit: str = "deg",
) -> Path:
    """Figure 12: best RE (%) against iteration, log-log; every seed thin, the median bold (``unit``: the
    target's)."""
    from ..plots import plt, save_figure

    colours = {"gwo": "#1f78b4", "fpa": "#d95f02"}
    labels = {"gwo": "GWO", "fpa": "FPA"}
    fig, ax = plt.subplots(figsize=(6.8, 4.6))
    for name, g in history.groupby("algorithm", sort=False):
        c = colours.get(name, None)
        wide = g.pivot(index="iteration", columns="seed", values="best_relative_error")
        it = wide.index.to_numpy()
        vals = np.maximum(wide.to_numpy(dtype=float), RE_FLOOR) * 100.0
        ax.plot(it, vals, color=c, linewidth=0.6, alpha=0.35)
        ax.plot(
            it,
            np.median(vals, axis=1),
            color=c,
            linewidth=2.2,
            label=f"{labels.get(name, name)} median of {vals.shape[1]} seed(s)",
        )
    ax.axhline(threshold * 100.0, color="black", linestyle="--", linewidth=1, label=f"RE = {threshold * 100:g} %")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("iteration")
    shown = "°" if unit == "deg" else f" {unit}"
    ax.set_ylabel("best relative error, %" + (f" (target {target:g}{shown})" if target is not None else ""))
    ax.set_title(f"Convergence (RE = 0 drawn at {RE_FLOOR * 100:g} %)")
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def _surface_plot(
    model: QuadraticModel, target: float, solutions: pd.DataFrame, summary: pd.DataFrame, path: Path
) -> Path:
    from ..plots import surface_contour

    symbols = model.symbols
    optima = summary[symbols].copy()
    optima["label"] = summary["algorithm"]
    if len(symbols) == 1:
        return _line_plot(model, target, solutions, optima, path)
    if len(symbols) == 2:
        sols = solutions[solutions["branch"] == 0] if len(solutions[solutions["branch"] == 0]) > 5 else optima
        return surface_contour(model, target, path, solutions=sols[symbols])
    rec = summary[summary["algorithm"] == "recommended"].iloc[0]
    fixed = {s: float(rec[s]) for s in symbols[2:]}
    return surface_contour(model, target, path, solutions=optima, fixed=fixed)


def _line_plot(model: QuadraticModel, target: float, solutions: pd.DataFrame, optima: pd.DataFrame, path: Path) -> Path:
    from ..plots import plt, save_figure

    f = model.factors[0]
    x = np.linspace(f.to_natural(-1.5), f.to_natural(1.5), 400)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ax.plot(x, model.predict(x[:, None]), label=f"predicted {model.response}")
    ax.axhline(target, color="red", label=f"target {target:g}")
    ax.axvspan(f.low, f.high, color="grey", alpha=0.15, label="factorial region")
    ax.scatter(
        solutions[f.symbol],
        solutions["predicted_repose_angle"],
        marker="*",
        s=150,
        c="orange",
        edgecolors="black",
        zorder=3,
        label="solutions",
    )
    ax.set_xlabel(f"{f.symbol}: {f.name}")
    ax.set_ylabel(model.response)
    ax.legend(fontsize=8)
    return save_figure(fig, path)
