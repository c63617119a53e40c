"""The rotating drum: the dynamic angle of repose of the free surface of a turning bed.

A closed drum (a cylindrical shell and two end walls, all of the wall material, turning as one body with
``fix move/mesh ... rotate``), its axis horizontal along y, is filled to ``fill_fraction`` of its volume and
left to settle at rest; it then turns at ``rotation_speed_rpm`` for ``spinup_revolutions`` to reach steady
state, and for ``measure_revolutions`` more, while the deck dumps the spheres of the mid-section slab (the
middle ``slab_fraction`` of the length, away from the end walls' drag) every ``sample_interval`` s. Each frame
gives the inclination of its free surface (``rkbcal.dynamic_angle.surface_angle``: a line fitted to the
surface's middle); the response ``dynamic_angle`` is their mean over the measured revolutions, with a
standard error that allows for the frames' time correlation (``rkbcal.dynamic_angle.dynamic_angle``).

The case: ``[experiment] kind = "drum"`` with the drum's fields (``FIELDS``); the bean, materials, factors,
contact model and numerics are the case's, and so are the settling settings of ``[process]``. The fill is
``process.bean_count``, which must be the number of beans that fill ``fill_fraction`` of the drum at the fill
packing (case.FILL_PACKING): the check states the number, so the two fields cannot disagree.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import dynamic_angle
from ..case import DYNAMIC_ANGLE_ALLOWED
from ..errors import InputError
from . import (
    Experiment,
    Response,
    RunInput,
    fill_markers,
    finite_or_none,
    not_settled_message,
    parse_fields,
    run_params,
    stand_in_log,
)

if TYPE_CHECKING:
    from ..case import Case
    from ..run import engine
    from ..run.deck import DeckParams

DECK_NAME = "in.drum"
TEMPLATE = "drum.in.j2"
DRUM_FILE = "drum.stl"
FRAMES_FILE = "post/frames.dump"  # the deck writes it (templates/drum.in.j2)
FINAL_DUMP = "post/final.dump"
LOST_TOLERANCE = 0.01  # fraction of the spheres that may leave the drum (through a facet's edge)
BEAN_COUNT_TOLERANCE = 0.02  # process.bean_count within 2 % (or one bean) of the fill fraction's count


# field -> (type, default (None: required), lo, hi, unit); every float range open at lo, closed at hi
FIELDS: Mapping[str, tuple[type, float | int | None, float, float, str]] = MappingProxyType(
    {
        "diameter": (float, None, 0.0, 10.0, " m"),  # inner diameter of the shell
        "length": (float, None, 0.0, 10.0, " m"),  # inner length, end wall to end wall
        "fill_fraction": (float, None, 0.0, 0.6, ""),  # of the drum's volume, at the fill packing
        "rotation_speed_rpm": (float, None, 0.0, 600.0, " rpm"),
        "spinup_revolutions": (float, 1.0, 0.0, 1000.0, ""),  # turned before measuring: to steady state
        "measure_revolutions": (float, 1.0, 0.0, 1000.0, ""),  # turned while the frames are dumped
        "sample_interval": (float, 0.05, 0.0, 10.0, " s"),  # between frames
        "slab_fraction": (float, 0.5, 0.0, 1.0, ""),  # the mid-section slab, of the length
        "fit_fraction": (float, 0.6, 0.0, 1.0, ""),  # of the free surface's chord fitted by the line
        "wall_segments": (int, 72, 12, 720, ""),
    }
)


class Drum(Experiment):
    kind = "drum"
    title = "rotating drum: dynamic angle of repose"
    deck_name = DECK_NAME
    end_marker = "drum_done"
    statuses = MappingProxyType(
        {
            "not_settled": "the fill was still moving when settle_max_time ran out",
            "short_insertion": "not every bean was inserted in the fill time",
            "lost_beans": "more than 1 % of the spheres left the drum",
            "no_surface": "too few frames gave a free surface to fit a line to",
            "not_steady": "the angle drifted over the measured revolutions: the bed was not in steady state",
            "bad_dump": "the frames' dump is unreadable",
        }
    )
    responses = (
        Response(
            "dynamic_angle",
            "deg",
            "dynamic angle of repose in the drum's mid-section",
            dynamic_angle.ESTIMATOR_VERSION,
            allowed=DYNAMIC_ANGLE_ALLOWED,  # the case's, which [lab] dynamic_angles and rkbcal lab check too
        ),
    )

    # ------------------------------------------------------------------ the case
    def parse_options(self, options: Mapping[str, Any], path: str) -> Mapping[str, Any]:
        out = parse_fields(options, FIELDS, path)
        if out["sample_interval"] > out["measure_revolutions"] * 60.0 / out["rotation_speed_rpm"]:
            raise InputError(
                f"value {out['sample_interval']:g} s is longer than the measured revolutions; allowed: at most "
                f"{out['measure_revolutions'] * 60.0 / out['rotation_speed_rpm']:g} s",
                file=path,
                field="experiment.sample_interval",
            )
        return out

    def apparatus_lines(self, case: Case) -> list[str]:
        o = case.experiment_options
        period = 60.0 / o["rotation_speed_rpm"]
        frames = int(o["measure_revolutions"] * period / o["sample_interval"])
        return [
            f"drum: {o['diameter'] * 1e3:.4g} x {o['length'] * 1e3:.4g} mm (inner diameter x length); fill: "
            f"{case.process.bean_count} beans, {o['fill_fraction']:g} of its volume",
            f"rotation: {o['rotation_speed_rpm']:g} rpm (Froude number "
            f"{froude_number(o['diameter'], o['rotation_speed_rpm']):.2g}); {o['spinup_revolutions']:g} "
            f"revolutions to steady state, then {o['measure_revolutions']:g} measured: about {frames} frames of "
            f"the middle {o['slab_fraction']:g} of the length, every {o['sample_interval']:g} s",
        ]

    # ------------------------------------------------------------------ write the input
    def write_input(self, case: Case, point: Mapping[str, float], seed: int) -> RunInput:
        from ..run import deck, geometry

        dp = drum_params(case, point, seed)
        opts = case.experiment_options
        files = {
            DECK_NAME: deck.render_deck(dp, TEMPLATE),
            DRUM_FILE: geometry.drum_stl(opts["diameter"], opts["length"], opts["wall_segments"]),
            deck.CLUMP_FILE: geometry.clump_text(case),
        }
        params = run_params(
            case,
            point,
            dp.shared,
            {
                "drum": dict(opts),
                "froude_number": froude_number(opts["diameter"], opts["rotation_speed_rpm"]),
            },
        )
        return RunInput(files, params)

    # ------------------------------------------------------------------ read the results
    def blank_record(self, case: Case) -> dict[str, Any]:
        return {
            "beans_requested": case.process.bean_count,
            "beans_inserted": None,
            "settled": None,
            "spin_start": None,
            "measure_start": None,
            "sim_time": None,
            "lost_spheres": None,
            "frames": None,
            "drum_angle": None,
            "responses": {},
        }

    def read_results(self, path: Path, case: Case, info: engine.LogInfo, record: dict[str, Any]) -> None:
        m = info.markers
        inserted_spheres, inserted, settled = fill_markers(case, m)
        final = m.get("final_spheres")
        record.update(
            {
                "beans_inserted": inserted,
                "settled": settled,
                "spin_start": m.get("spin_start"),
                "measure_start": m.get("measure_start"),
                "sim_time": m.get("sim_time"),
                "lost_spheres": (
                    int(inserted_spheres - final)
                    if isinstance(inserted_spheres, float) and isinstance(final, float)
                    else None
                ),
            }
        )

        def fail(status: str, message: str) -> None:
            if record.get("status", "ok") == "ok":
                record["status"], record["message"] = status, message

        bean_count = case.process.bean_count
        if (inserted or 0) < bean_count:
            fail("short_insertion", f"only {inserted} of {bean_count} beans inserted")
        lost = record["lost_spheres"]
        if isinstance(lost, int) and isinstance(inserted_spheres, float) and lost > LOST_TOLERANCE * inserted_spheres:
            fail("lost_beans", f"{lost} of {inserted_spheres:.0f} spheres left the drum")
        if record["settled"] is False:
            fail("not_settled", not_settled_message(case, m))
        try:
            frames = read_frames(path / FRAMES_FILE, timestep=_job_timestep(path, case))
        except (OSError, ValueError, InputError) as exc:
            record["responses"] = self._blank_responses(f"poor: {str(exc).splitlines()[0][:160]}")
            return fail("bad_dump", f"{FRAMES_FILE}: {str(exc).splitlines()[0][:200]}")
        record["responses"] = self._responses(frames, case, record)
        est = record.get("drum_angle") or {}
        if est.get("status") == "too_few_frames":
            return fail("no_surface", f"dynamic angle estimator: {est.get('quality')}")
        if est.get("status") == "drifting":
            return fail("not_steady", f"dynamic angle estimator: {est.get('quality')}")
        return None

    @staticmethod
    def _blank_responses(quality: str | None) -> dict[str, Any]:
        return {
            "dynamic_angle": {
                "unit": "deg",
                "value": None,
                "se": None,
                "quality": quality,
                "estimator_version": dynamic_angle.ESTIMATOR_VERSION,
            }
        }

    @staticmethod
    def _responses(frames: list[tuple[float, np.ndarray]], case: Case, record: dict[str, Any]) -> dict[str, Any]:
        out = Drum._blank_responses(None)
        r = out["dynamic_angle"]
        opts = case.experiment_options
        radius = 0.5 * opts["diameter"]
        times, angles = [], []
        for t, xyzr in frames:
            try:
                fit = dynamic_angle.surface_angle(
                    xyzr[:, 0], xyzr[:, 2], xyzr[:, 3], drum_radius=radius, fit_fraction=opts["fit_fraction"]
                )
                angle = fit.angle if fit.status == "ok" else math.nan
            except InputError:  # a frame with too few spheres to be a bed
                angle = math.nan
            times.append(t)
            angles.append(angle)
        fitted = int(np.isfinite(angles).sum())
        record["frames"] = {"dumped": len(frames), "fitted": fitted, "failed": len(frames) - fitted}
        if not frames:
            record["drum_angle"] = {"status": "too_few_frames", "quality": "no frame in the dump"}
            r["quality"] = "poor: no frame in the dump"
            return out
        d = dynamic_angle.dynamic_angle(np.asarray(times), np.asarray(angles))
        detail = d.to_dict()
        detail.pop("frames", None)
        record["drum_angle"] = {
            **detail,
            "angles": [round(a, 4) for a in angles],
            "times": [round(t, 6) for t in times],
        }
        if d.status == "too_few_frames":  # no mean worth a standard error
            r["quality"] = f"poor: {d.quality}"
            return out
        r.update(value=finite_or_none(d.value), se=finite_or_none(d.se), quality=d.quality)
        return out

    def check_outputs(self, path: Path) -> None:
        from .. import pile

        pile.read_dumps(path / FRAMES_FILE)

    # ------------------------------------------------------------------ the synthetic stand-in
    def stand_in(
        self, job_dir: Path, outcome: Any, params: Mapping[str, Any], *, version: str, pile_beans: int | None
    ) -> None:
        """Write the log.liggghts and the frames of a run that turned out as ``outcome``: beds whose free
        surface is inclined at ``outcome.value`` deg (rkbcal.dynamic_angle.synthetic_bed), one per frame."""
        from ..run import engine

        beans = max(1, int(params["bean_count"]))
        per_bean = int(params["spheres_per_bean"])
        inserted = beans if outcome.status != "short_insertion" else max(1, beans // 2)
        total = inserted * per_bean
        drum = params["drum"]
        lines = stand_in_log(version, total, outcome.status, ["RKBCAL spin_start 1.0", "RKBCAL measure_start 2.0"])
        if outcome.status not in ("failed", "timeout"):
            lines += [
                "RKBCAL sim_time 3.0",
                "RKBCAL ke_total 1e-3",
                f"RKBCAL final_spheres {total}",
                "RKBCAL drum_done 1",
            ]
        (job_dir / engine.LOG_NAME).write_text("\n".join(lines) + "\n")
        (job_dir / engine.STDOUT_NAME).write_text("")
        if outcome.status in ("failed", "timeout"):
            return
        angle = float(outcome.value if outcome.value is not None else 35.0)
        dt = float(params["timestep"])
        every = max(1, int(round(float(drum["sample_interval"]) / dt)))
        n_frames = 3 if outcome.status == "no_surface" else 12
        snaps = []
        for k in range(n_frames):
            x, y, z, r = dynamic_angle.synthetic_bed(
                angle,
                drum_radius=0.5 * float(drum["diameter"]),
                fill_fraction=float(drum["fill_fraction"]),
                slab_depth=float(drum["slab_fraction"]) * float(drum["length"]),
                seed=k,
            )
            xyzr = np.stack([x, y, z, r], axis=1)
            snaps.append(_dump_snapshot(100000 + k * every, xyzr, 0.5 * float(drum["diameter"])))
        (job_dir / "post").mkdir(exist_ok=True)
        text = "".join(snaps)
        if outcome.status == "bad_dump":
            text = "ITEM: TIMESTEP\nnot-a-number\n"
        (job_dir / FRAMES_FILE).write_text(text)


# ---------------------------------------------------------------------------- helpers
def _job_timestep(path: Path, case: Case) -> float:
    """The run's time step, s, from its params.json (the frames' dump carries only step numbers)."""
    import json

    from ..run.jobs import PARAMS_NAME

    try:
        dt = float(json.loads((path / PARAMS_NAME).read_text())["timestep"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{PARAMS_NAME} holds no time step ({exc})") from None
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"{PARAMS_NAME}: time step {dt!r} is not a positive number")
    return dt


def _dump_snapshot(step: int, xyzr: np.ndarray, half: float) -> str:
    rows = "".join(f"{i + 1} 1 {i // 7 + 1} {x:.6e} {y:.6e} {z:.6e} {r:.6e}\n" for i, (x, y, z, r) in enumerate(xyzr))
    b = f"{-half:.6e} {half:.6e}\n"
    return (
        f"ITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n{len(xyzr)}\nITEM: BOX BOUNDS ff ff ff\n{b}{b}{b}"
        f"ITEM: ATOMS id type mol x y z radius\n{rows}"
    )


def froude_number(diameter: float, rotation_speed_rpm: float) -> float:
    """omega^2 R / g: below about 1e-2 a drum of free-flowing grains rolls; far above it cascades, cataracts."""
    omega = 2.0 * math.pi * rotation_speed_rpm / 60.0
    return omega * omega * 0.5 * diameter / 9.81


def fill_bean_count(case: Case) -> int:
    """The beans that fill ``fill_fraction`` of the drum at the fill packing (case.FILL_PACKING)."""
    from ..case import FILL_PACKING

    opts = case.experiment_options
    volume = math.pi * (0.5 * opts["diameter"]) ** 2 * opts["length"]
    return max(1, int(round(opts["fill_fraction"] * volume * FILL_PACKING / case.bean.volume_estimate)))


def read_frames(path: Path, *, timestep: float) -> list[tuple[float, np.ndarray]]:
    """The mid-section frames of a run: (time in s, an (n, 4) array of x, y, z, radius), in file order.
    Raises InputError, OSError or ValueError if the dump is missing or none of its snapshots is whole."""
    from .. import pile

    out = []
    for d in pile.read_dumps(path):
        a = d.atoms
        xyzr = np.stack([a[c].to_numpy(dtype=float) for c in ("x", "y", "z", "radius")], axis=1)
        out.append((d.timestep * timestep, xyzr))
    return out


@dataclass(frozen=True)
class DrumParams:
    """The typed values of one drum deck: the shared part (run.deck.deck_params: seeds, materials, contact,
    time step, fill and settling) and the drum's own, checked as run.deck.DeckParams' are."""

    shared: DeckParams
    box: Any
    drum_file: str
    drum_radius: float
    drum_length: float
    insert_radius: float
    insert_ylo: float
    insert_yhi: float
    slab_ylo: float
    slab_yhi: float
    rotation_period: float
    spinup_steps: int
    measure_steps: int
    sample_steps: int

    def __post_init__(self) -> None:
        from ..run.deck import check_deck_values

        check_deck_values(self)


def drum_params(case: Case, point: Mapping[str, float], seed: int) -> DrumParams:
    from ..run import deck
    from ..run.geometry import SimulationBox

    opts = case.experiment_options
    radius, length = 0.5 * opts["diameter"], opts["length"]
    bean_len, r_bound = case.bean.length, case.bean.bounding_radius
    if radius - r_bound - 0.5e-3 <= 0 or length <= 2.0 * (r_bound + 0.5e-3):
        field = "experiment.diameter" if radius - r_bound - 0.5e-3 <= 0 else "experiment.length"
        raise InputError(
            f"value {opts[field.split('.')[1]]:g} m holds no bean ({bean_len * 1e3:.3g} mm long); allowed: > "
            f"{2 * (r_bound + 0.5e-3):.4g} m",
            file=case.path,
            field=field,
        )
    want = fill_bean_count(case)
    have = case.process.bean_count
    if abs(have - want) > max(1.0, BEAN_COUNT_TOLERANCE * want):
        raise InputError(
            f"value {have} is not the drum's fill; allowed: {want} (experiment.fill_fraction "
            f"{opts['fill_fraction']:g} of the drum at packing 0.55), or change fill_fraction",
            file=case.path,
            field="process.bean_count",
        )
    dp = deck.deck_params(case, point, seed)
    dt = dp.timestep

    def steps(seconds: float, field: str) -> int:
        n = seconds / dt
        if not n <= deck.MAX_ENGINE_STEPS:
            raise InputError(
                f"{seconds:g} s of simulated time is {n:.3g} time steps of {dt:.3g} s; allowed: at most "
                f"{deck.MAX_ENGINE_STEPS:g} steps",
                file=case.path,
                field=field,
            )
        return max(1, int(round(n)))

    period = 60.0 / opts["rotation_speed_rpm"]
    # the box holds the turning mesh (its end walls reach 2 % past the facets' vertices) with a margin
    half = 0.5 * opts["diameter"] / math.cos(math.pi / opts["wall_segments"]) * 1.02 + bean_len
    box = SimulationBox(-half, half, -0.5 * length - bean_len, 0.5 * length + bean_len, -half, half)
    margin = 0.5e-3  # all_in yes keeps each bean's bounding sphere inside the region: no more margin needed
    slab = 0.5 * opts["slab_fraction"] * length
    return DrumParams(
        shared=dp,
        box=box,
        drum_file=DRUM_FILE,
        drum_radius=radius,
        drum_length=length,
        insert_radius=radius - margin,
        insert_ylo=-0.5 * length + margin,
        insert_yhi=0.5 * length - margin,
        slab_ylo=-slab,
        slab_yhi=slab,
        rotation_period=period,
        spinup_steps=steps(opts["spinup_revolutions"] * period, "experiment.spinup_revolutions"),
        measure_steps=steps(opts["measure_revolutions"] * period, "experiment.measure_revolutions"),
        sample_steps=steps(opts["sample_interval"], "experiment.sample_interval"),
    )
