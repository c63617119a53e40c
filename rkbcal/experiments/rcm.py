"""The raising-cylinder method (RCM): the paper's angle-of-repose test, and the fill's bulk density.

A tube standing on the floor is filled with beans, which settle; the tube is lifted at the lift speed
and the pile left on the floor is measured at rest (or at a fixed moment). Two responses per run:

* ``repose_angle`` (deg): the pile's angle (rkbcal.pile), read two ways, the case's ``lab.measurand``
  choosing one: ``band`` (15-85 % of the apex height) and ``whole`` (the paper's whole boundary);
* ``bulk_density`` (kg/m^3): the settled fill inside the tube before the lift (rkbcal.bulk_density),
  from the deck's snapshot ``post/fill.dump``. It costs no run of its own.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from .. import __version__, bulk_density, pile
from ..errors import InputError
from . import Experiment, Response, RunInput

if TYPE_CHECKING:
    from ..case import Case
    from ..run import engine

DECK_NAME = "in.rcm"
FINAL_DUMP = "post/final.dump"
LOST_TOLERANCE = 0.01  # fraction of the beans that may leave the box (deleted: thermo lost ignore)


class RaisingCylinder(Experiment):
    kind = "rcm"
    title = "raising-cylinder method"
    deck_name = DECK_NAME
    end_marker = "stop_reason"
    statuses = MappingProxyType(
        {
            "not_settled": "the pile was still moving at the end, or the tube had not cleared it at the moment",
            "lost_beans": "more than 1 % of the beans left the simulation box",
            "short_insertion": "not every bean was inserted in the fill time",
            "bad_dump": "the final dump is unreadable or holds no pile to measure",
        }
    )

    responses = (
        Response(
            "repose_angle",
            "deg",
            "angle of repose",
            pile.ESTIMATOR_VERSION,
            readings=("band", "whole"),
            allowed=(0.0, 90.0),  # a pile's flank, between the flat floor and the vertical
        ),
        Response(
            "bulk_density",
            "kg/m^3",
            "bulk density of the settled fill",
            bulk_density.ESTIMATOR_VERSION,
            # a fill has voids, so it is lighter than its beans; 20000 kg/m^3 is far above any seed's own
            # (particle) density, about 1000-1500 kg/m^3, so only a unit slip (a volume in litres taken for
            # ml: a thousand times too dense) or a broken number exceeds it. Not the case's bean.density: a
            # lab folder comes without a case, and a table's check needs no bean
            allowed=(0.0, 20000.0),
            before_process="it is read from the settled fill before the lift, which neither the lift speed nor "
            "the measurement moment can change",
        ),
    )

    # ------------------------------------------------------------------ write the input
    def write_input(self, case: Case, point: Mapping[str, float], seed: int) -> RunInput:
        from ..run import deck, geometry

        dp = deck.deck_params(case, point, seed)
        files = {
            DECK_NAME: deck.render_deck(dp),
            deck.CYLINDER_FILE: geometry.cylinder_stl(case),
            deck.CLUMP_FILE: geometry.clump_text(case),
        }
        if case.geometry.floor == "mesh":
            files[deck.FLOOR_FILE] = geometry.floor_stl(case)
        params: dict[str, Any] = {
            "seed_primes": [dp.seed_template, dp.seed_distribution, dp.seed_insert],
            "timestep": dp.timestep,
            "rayleigh_time": case.rayleigh_time(case.point(point)),
            "bean_count": case.process.bean_count,
            "bean_density": case.bean.density,
            "tube_diameter": case.geometry.cylinder_diameter,
            "lift_speed": case.process.lift_speed,
            "ke_threshold": case.process.ke_threshold,
            "measurement_moment": case.process.measurement_moment,
            "rolling_model": case.rolling_model,
            "rolling_convention": case.rolling_convention,
            "rolling_lever": case.rolling_lever,
            "rolling_friction_engine": {"pp": dp.rolling_friction_pp, "pw": dp.rolling_friction_pw},
            "rkbcal_version": __version__,
        }
        # the user's meshes: the STL text above is in the hash; the file it came from is on record
        for key in ("cylinder_mesh", "floor_mesh"):
            if getattr(case.geometry, key) is not None:
                params[key] = getattr(case.geometry, key).record()
        return RunInput(files, params)

    def apparatus_lines(self, case: Case) -> list[str]:
        from ..case import FILL_PACKING
        from ..run.geometry import layout

        g, p, lay = case.geometry, case.process, layout(case)
        out = [
            f"tube: {g.cylinder_diameter * 1e3:.4g} x {g.cylinder_height * 1e3:.4g} mm (inner diameter x height); "
            f"fill: {p.bean_count} beans, about {lay.fill_height * 1e3:.0f} mm high "
            f"({lay.fill_height / g.cylinder_diameter:.2g} tube diameters; packing {FILL_PACKING:g} assumed)"
        ]
        moment = f"; measured at {p.measurement_moment:g} s" if p.measurement_moment is not None else ""
        out.append(
            f"lift: {p.lift_speed:g} m/s, at most {lay.lift_travel * 1e3:.0f} mm; measured at rest (KE < "
            f"{p.ke_threshold:g} J for {p.hold_time:g} s, tube {p.clearance * 1e3:g} mm above the top bean){moment}"
        )
        for what, mesh in (("tube", g.cylinder_mesh), ("floor", g.floor_mesh)):
            if mesh is not None:
                lo, hi = mesh.bounds
                size = (
                    f"inner diameter {2e3 * mesh.inner_radius:.4g} mm, height {hi[2] * 1e3:.4g} mm"
                    if what == "tube"
                    else f"x {lo[0] * 1e3:.4g}..{hi[0] * 1e3:.4g} mm, y {lo[1] * 1e3:.4g}..{hi[1] * 1e3:.4g} mm, "
                    f"top z {hi[2] * 1e3:.3g} mm"
                )
                out.append(
                    f"{what} mesh: {mesh.given} ({len(mesh.triangles)} triangles, scale {mesh.scale:g} m per unit, "
                    f"{size}, sha256 {mesh.sha256[:12]})"
                )
        return out

    def identity_text(self, name: str, text: str) -> str:
        from ..run import deck

        return deck.identity_text(text) if name == DECK_NAME else text

    # ------------------------------------------------------------------ read the results
    def blank_record(self, case: Case) -> dict[str, Any]:
        return {
            "beans_requested": case.process.bean_count,
            "beans_inserted": None,
            "bean_count": None,
            "beans_lost": None,
            "sim_time": None,
            "lift_start_time": None,
            "stop_reason": None,
            "ke_final": None,
            "cylinder_gap": None,
            # each response once, in ``responses``; the angle's fits in ``pile`` (pile.PileAngle.to_dict). The
            # angle fields of the records before (``repose_angle``, ``repose_angle_left``, ...) are the readers'
            # flat view of these (run.jobs.flat_view)
            "pile": None,
            "responses": {},
        }

    def read_results(self, path: Path, case: Case, info: engine.LogInfo, record: dict[str, Any]) -> None:
        m = info.markers
        per_bean = len(case.bean.spheres)
        record.update(
            {
                "beans_inserted": int(m["inserted_spheres"] // per_bean) if "inserted_spheres" in m else None,
                "sim_time": m.get("sim_time"),
                "lift_start_time": m.get("lift_start_time"),
                "stop_reason": m.get("stop_reason"),
                "ke_final": m.get("ke_total"),
                "cylinder_gap": m.get("cylinder_gap"),
            }
        )

        def fail(status: str, message: str) -> None:
            record["status"], record["message"] = status, message

        try:
            dump = pile.read_dump(path / FINAL_DUMP)
        except InputError as exc:
            return fail("bad_dump", str(exc))
        atoms = dump.atoms
        beans = int(atoms["mol"].nunique()) if "mol" in atoms else int(len(atoms) // per_bean)
        record["bean_count"] = beans
        if record["beans_inserted"] is not None:
            record["beans_lost"] = record["beans_inserted"] - beans
        record["responses"]["bulk_density"] = self._bulk_density(path, case)
        try:
            angle = pile.repose_angle(atoms, floor_z=0.0)
        except InputError as exc:
            return fail("bad_dump", f"no repose angle: {exc}")
        record["pile"] = angle.to_dict()  # the estimator's detail: each flank's fit, the sides, the band's R2
        record["responses"] = {
            "repose_angle": {
                "unit": "deg",
                "value": angle.mean,  # the band fit, as ``repose_angle`` has been since the first records
                "readings": {"band": angle.mean, "whole": angle.whole},
                "quality": angle.quality,  # "good" or "poor: <why>" (pile.quality)
                "estimator_version": pile.ESTIMATOR_VERSION,
            },
            **record["responses"],
        }
        bean_count = case.process.bean_count
        if (record["beans_inserted"] or 0) < bean_count:
            return fail("short_insertion", f"only {record['beans_inserted']} of {bean_count} beans inserted")
        if (record["beans_lost"] or 0) > LOST_TOLERANCE * bean_count:
            return fail(
                "lost_beans",
                f"{record['beans_lost']} of {record['beans_inserted']} beans left the simulation box "
                f"(more than {100 * LOST_TOLERANCE:g} %): the pile is incomplete",
            )
        gap = record["cylinder_gap"]
        if gap is not None and gap < 0 and case.process.measurement_moment is not None:
            return fail(
                "not_settled",
                f"the cylinder had not cleared the pile at the measurement moment "
                f"{case.process.measurement_moment} s (gap {gap:.4f} m)",
            )
        if m.get("stop_reason") == "max_time":
            return fail(
                "not_settled",
                f"kinetic energy {m.get('ke_total')} J not below "
                f"{case.process.ke_threshold} J by max_time {case.process.max_time} s",
            )
        return None

    @staticmethod
    def _bulk_density(path: Path, case: Case) -> dict[str, Any]:
        from ..run.deck import FILL_DUMP

        out: dict[str, Any] = {
            "unit": "kg/m^3",
            "value": None,
            "quality": None,
            "estimator_version": bulk_density.ESTIMATOR_VERSION,
        }
        if not (path / FILL_DUMP).is_file():
            out["quality"] = f"not measured: no {FILL_DUMP} (a run from before the deck wrote it)"
            return out
        try:
            bd = bulk_density.bulk_density_of_case(pile.read_dump(path / FILL_DUMP).atoms, case)
        except InputError as exc:
            out["quality"] = f"poor: {str(exc).splitlines()[0][:160]}"
            return out
        detail = bd.to_dict()
        out.update({k: v for k, v in detail.items() if k not in ("value", "quality")})
        out["value"], out["quality"] = bd.value, bd.quality
        return out

    # the flat view's fields of the angle's detail, each from its pile.PileAngle.to_dict key
    PILE_FIELDS: ClassVar[tuple[tuple[str, str], ...]] = (
        ("repose_angle_left", "left"),
        ("repose_angle_right", "right"),
        ("repose_angle_std", "std"),
        ("repose_angle_radial", "radial"),
        ("fit_r2", "r2"),
    )

    def flat_view(self, record: dict[str, Any]) -> dict[str, Any]:
        """The angle's fields at the top level, as the readers use them: ``repose_angle`` and
        ``repose_angle_quality`` from ``responses.repose_angle``, ``repose_angle_left``, ``_right``, ``_std``,
        ``_radial`` and ``fit_r2`` from ``pile`` (None where there is none: a failed run). A record written
        before 2026-12-22 (``repose_angle`` at the top level, as every committed record in docs/data) is its
        own view, as written; so is a view."""
        if "repose_angle" in record:
            return record
        found, pile_found = record.get("responses"), record.get("pile")
        angle = found.get("repose_angle") if isinstance(found, dict) else None
        resp: dict = angle if isinstance(angle, dict) else {}
        pile_d: dict = pile_found if isinstance(pile_found, dict) else {}
        return {
            **record,
            "repose_angle": resp.get("value"),
            **{k: pile_d.get(key) for k, key in self.PILE_FIELDS},
            "repose_angle_quality": resp.get("quality"),
        }

    def check_outputs(self, path: Path) -> None:
        pile.read_dump(path / FINAL_DUMP)

    # ------------------------------------------------------------------ the synthetic stand-in
    def stand_in(
        self, job_dir: Path, outcome: Any, params: Mapping[str, Any], *, version: str, pile_beans: int | None
    ) -> None:
        """Write the log.liggghts and post/final.dump of a run that turned out as ``outcome``
        (rkbcal.testing.Outcome): a lattice pile at its angle (rkbcal.synthetic.lattice_cone)."""
        from .. import synthetic
        from ..run import engine
        from ..run.deck import FILL_DUMP

        bean_count, seed, moment = int(params["bean_count"]), int(params["seed"]), params.get("measurement_moment")
        beans = max(1, bean_count)  # the run's beans: the log's count and the dump's mol ids
        size = max(100, -(-beans // 7), int(pile_beans or min(beans, 200)))  # the lattice, in beans of 7 spheres
        inserted = beans if outcome.status != "short_insertion" else max(1, beans // 2)
        lines = [
            f"LIGGGHTS (Version {version}, synthetic engine rkbcal.testing)",
            "Step Atoms KinEng ts[1] ",
            f"       0 {7 * inserted} 0 0.12 ",
            f"    1000 {7 * inserted} 1.2e-3 0.14 ",
            "Loop time of 0.01 on 1 procs for 1000 steps",
            f"RKBCAL inserted_spheres {7 * inserted}",
            "RKBCAL fill_end_time 0.5",
            "RKBCAL lift_start_time 0.6",
        ]
        if outcome.status == "failed":
            lines.append("ERROR: synthetic failure (rkbcal.testing)")
        elif outcome.status != "timeout":
            reason = (
                "max_time" if outcome.status == "not_settled" else "fixed_moment" if moment is not None else "settled"
            )
            lines += [
                f"RKBCAL stop_reason {reason}",
                "RKBCAL sim_time 2.5",
                f"RKBCAL ke_total {2e-3 if outcome.status == 'not_settled' else 5e-7}",
                "RKBCAL ke_translational 4e-7",
                "RKBCAL cylinder_gap 0.01",
                f"RKBCAL final_spheres {7 * size}",
            ]
        (job_dir / engine.LOG_NAME).write_text("\n".join(lines) + "\n")
        (job_dir / engine.STDOUT_NAME).write_text("")
        if outcome.status in ("failed", "timeout"):
            return
        atoms = synthetic.lattice_cone(float(outcome.value or 30.0), size, seed)
        if size != beans:  # the case's beans over the lattice's spheres (each bean at least one sphere)
            atoms["mol"] = np.random.default_rng([seed, 43]).permutation(np.arange(len(atoms)) % beans) + 1
        if outcome.status == "lost_beans":
            atoms = atoms[atoms["mol"] > beans // 4]  # a quarter of the beans gone
        bulk = outcome.responses.get("bulk_density")
        if bulk is not None:
            fill = _stand_in_fill(job_dir, params, float(bulk), seed)
            (job_dir / "post").mkdir(exist_ok=True)
            (job_dir / FILL_DUMP).write_text(synthetic.dump_text(fill, timestep=50000))
        text = synthetic.dump_text(atoms, timestep=125000)
        if outcome.status == "bad_dump":
            text = text[: len(text) // 2]  # cut mid-write
        (job_dir / FINAL_DUMP).parent.mkdir(parents=True, exist_ok=True)
        (job_dir / FINAL_DUMP).write_text(text)


def _stand_in_fill(job_dir: Path, params: Mapping[str, Any], bulk: float, seed: int):
    """A fill of the job's beans (its clump file) at uniformly random places in the tube, as many to a
    height as make ``bulk`` kg/m^3 (every sphere centre inside the tube, so every bean counts): a stand-in
    whose bulk density reads close to ``bulk``."""
    import math

    import pandas as pd

    from ..clump import clump_union
    from ..run.deck import CLUMP_FILE

    spheres = tuple(tuple(float(v) for v in line.split()) for line in (job_dir / CLUMP_FILE).read_text().splitlines())
    volume = clump_union(spheres)[0]
    beans = max(1, int(params["bean_count"]))
    radius = 0.5 * float(params["tube_diameter"])
    height = beans * float(params["bean_density"]) * volume / (bulk * math.pi * radius * radius)
    sph = np.asarray(spheres)
    reach = float(np.hypot(sph[:, 0], sph[:, 1]).max())  # every sphere centre stays in the tube, so all count
    rng = np.random.default_rng([seed, 45])
    rho, phi = max(radius - reach, 0.0) * np.sqrt(rng.random(beans)), 2 * math.pi * rng.random(beans)
    # heights evenly spaced (in random order): the fill's top is then as flat as a settled bed's, so the
    # stand-in reads close to ``bulk`` for every seed, as a real fill's seed scatter is small
    top = height - 0.3 * float((sph[:, 2] + sph[:, 3]).max())  # the bed's top at ``height`` as the estimator reads it
    levels = top * (rng.permutation(beans) + 0.5) / beans
    centres = np.column_stack([rho * np.cos(phi), rho * np.sin(phi), levels])
    xyz = (centres[:, None, :] + sph[None, :, :3]).reshape(-1, 3)
    n = len(xyz)
    return pd.DataFrame(
        {
            "id": np.arange(1, n + 1),
            "type": 1,
            "mol": np.repeat(np.arange(1, beans + 1), len(sph)),
            "x": xyz[:, 0],
            "y": xyz[:, 1],
            "z": xyz[:, 2],
            "vx": 0.0,
            "vy": 0.0,
            "vz": 0.0,
            "radius": np.tile(sph[:, 3], beans),
        }
    )
