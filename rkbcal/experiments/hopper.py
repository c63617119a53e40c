"""The hopper: discharge of the fill through a centred orifice in a flat-bottomed cylindrical hopper.

The case's beans are inserted into the hopper while a gate plate (a ``fix wall/gran ... primitive zplane``
at the hopper's floor level) closes the orifice; once the fill has settled on it (kinetic energy, from
``compute ke/multisphere`` and ``erotate/multisphere``, below ``process.settle_ke_threshold`` at consecutive
checks for ``process.hold_time``) the gate is removed (``unfix``) at t0 and the beans flow out onto a
catching floor far below, until every bean is out, the flow stalls (an arch) or the stated time is up.
The deck writes ``discharge.dat``: every ``sample_interval`` s the time since t0 and the number of spheres
wholly below the orifice plane; this module turns the count into the discharged mass and hands it to the
estimator ``rkbcal.discharge.mass_flow``.

The case: ``[experiment] kind = "hopper"`` with the hopper's fields (``FIELDS``); the bean, materials,
factors, contact model and numerics are the case's, and so are the fill's bean count and the settling
settings of ``[process]`` (the raising cylinder's lift fields there are unused).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import discharge
from ..case import MASS_FLOW_RATE_ALLOWED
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

DECK_NAME = "in.hopper"
TEMPLATE = "hopper.in.j2"
WALL_FILE = "hopper_wall.stl"
FLOOR_FILE = "hopper_floor.stl"
DISCHARGE_FILE = "discharge.dat"
FINAL_DUMP = "post/final.dump"
LOST_TOLERANCE = 0.01  # fraction of the beans that may leave the box before the gate opens
PILE_ANGLE_DEG = 40.0  # the steepest heap assumed on the catching floor (its height: the floor's depth)
SPREAD_ANGLE_DEG = 15.0  # the shallowest heap assumed (its radius: the catching floor's width)


# field -> (type, default (None: required), lo, hi, unit, open at lo)
FIELDS: Mapping[str, tuple[type, float | int | None, float, float, str]] = MappingProxyType(
    {
        "diameter": (float, None, 0.0, 10.0, " m"),  # inner diameter of the cylinder
        "height": (float, None, 0.0, 10.0, " m"),  # of the cylinder wall above the flat bottom
        "orifice_diameter": (float, None, 0.0, 10.0, " m"),  # centred, in the flat bottom
        "max_discharge_time": (float, 2.0, 0.0, 86400.0, " s"),  # simulated, after t0
        "sample_interval": (float, 0.005, 0.0, 10.0, " s"),  # between rows of discharge.dat
        "stall_time": (float, 0.5, 0.0, 86400.0, " s"),  # no bean out for this long: the flow stopped
        "catch_depth": (float, 0.0, 0.0, 100.0, " m"),  # orifice plane above the catching floor (0: derived)
        "wall_segments": (int, 48, 3, 720, ""),
    }
)
NOT_YET = ("cone_half_angle",)


class Hopper(Experiment):
    kind = "hopper"
    title = "hopper discharge through an orifice"
    deck_name = DECK_NAME
    end_marker = "stop_reason"
    statuses = MappingProxyType(
        {
            "blocked": "the orifice arched: the flow stopped with beans left in the hopper",
            "no_steady_window": "the discharged mass has no steady stretch to read a flow rate from",
            "not_settled": "the fill was still moving on the gate when settle_max_time ran out",
            "short_insertion": "not every bean was inserted in the fill time",
            "lost_beans": "more than 1 % of the beans left the simulation box",
            "bad_dump": "the discharge record is unreadable",
        }
    )
    responses = (
        Response(
            "mass_flow_rate",
            "kg/s",
            "mass flow rate in steady discharge",
            discharge.ESTIMATOR_VERSION,
            allowed=MASS_FLOW_RATE_ALLOWED,  # the case's, which [lab] mass_flow_rates and rkbcal lab check too
        ),
        Response(
            "discharge_time",
            "s",
            "time to discharge the fill, from opening the gate",
            discharge.ESTIMATOR_VERSION,
            allowed=(0.0, 86400.0),
        ),
    )

    # ------------------------------------------------------------------ the case
    def parse_options(self, options: Mapping[str, Any], path: str) -> Mapping[str, Any]:
        for key in options:
            if key in NOT_YET:
                raise InputError(
                    "a conical bottom is not yet supported; allowed: a flat bottom (leave cone_half_angle out)",
                    file=path,
                    field=f"experiment.{key}",
                )
        out = parse_fields(options, FIELDS, path, closed_low=frozenset({"catch_depth"}))
        if out["orifice_diameter"] >= out["diameter"]:
            raise InputError(
                f"value {out['orifice_diameter']:g} m is not narrower than the hopper; allowed: below "
                f"experiment.diameter {out['diameter']:g} m",
                file=path,
                field="experiment.orifice_diameter",
            )
        if out["sample_interval"] > out["max_discharge_time"]:
            raise InputError(
                f"value {out['sample_interval']:g} s is longer than the discharge; allowed: at most "
                f"experiment.max_discharge_time {out['max_discharge_time']:g} s",
                file=path,
                field="experiment.sample_interval",
            )
        return out

    def apparatus_lines(self, case: Case) -> list[str]:
        o = case.experiment_options
        return [
            f"hopper: {o['diameter'] * 1e3:.4g} x {o['height'] * 1e3:.4g} mm (inner diameter x height), flat "
            f"bottom, orifice {o['orifice_diameter'] * 1e3:.4g} mm; fill: {case.process.bean_count} beans, settled "
            f"on the gate (KE < {case.process.settle_ke_threshold:g} J for {case.process.hold_time:g} s)",
            f"discharge: at most {o['max_discharge_time']:g} s, sampled every {o['sample_interval']:g} s; "
            f"stalled after {o['stall_time']:g} s without a bean out; catching floor "
            f"{catch_depth(case) * 1e3:.0f} mm below the orifice",
        ]

    # ------------------------------------------------------------------ write the input
    def write_input(self, case: Case, point: Mapping[str, float], seed: int) -> RunInput:
        from ..run import deck, geometry

        hp = hopper_params(case, point, seed)
        opts = case.experiment_options
        files = {
            DECK_NAME: render(hp),
            WALL_FILE: geometry.hopper_wall_stl(
                opts["diameter"], opts["height"], opts["wall_segments"], hp.hopper_floor_z
            ),
            FLOOR_FILE: geometry.hopper_floor_stl(
                opts["diameter"], opts["orifice_diameter"], opts["wall_segments"], hp.hopper_floor_z
            ),
            deck.CLUMP_FILE: geometry.clump_text(case),
        }
        params = run_params(
            case, point, hp, {"bean_mass": bean_mass(case), "hopper": dict(opts), "hopper_floor_z": hp.hopper_floor_z}
        )
        return RunInput(files, params)

    # ------------------------------------------------------------------ read the results
    def blank_record(self, case: Case) -> dict[str, Any]:
        return {
            "beans_requested": case.process.bean_count,
            "beans_inserted": None,
            "settled": None,
            "gate_time": None,
            "stop_reason": None,
            "discharged_fraction": None,
            "discharge_end": None,
            "sim_time": None,
            "arch_spheres": None,
            "heel_beans": None,
            "catch_gap": None,
            "discharge": None,
            "responses": {},
        }

    def read_results(self, path: Path, case: Case, info: engine.LogInfo, record: dict[str, Any]) -> None:
        m = info.markers
        per_bean = len(case.bean.spheres)
        inserted_spheres, inserted, settled = fill_markers(case, m)
        record.update(
            {
                "beans_inserted": inserted,
                "settled": settled,
                "gate_time": m.get("gate_time"),
                "stop_reason": m.get("stop_reason"),
                "discharge_end": m.get("discharge_end"),
                "sim_time": m.get("sim_time"),
            }
        )

        def fail(status: str, message: str) -> None:
            if record.get("status", "ok") == "ok":
                record["status"], record["message"] = status, message

        try:
            t, spheres = read_discharge(path / DISCHARGE_FILE)
        except (OSError, ValueError) as exc:
            return fail("bad_dump", f"{DISCHARGE_FILE}: {exc}")
        sphere_mass = bean_mass(case) / per_bean
        total_spheres = (
            float(inserted_spheres)
            if isinstance(inserted_spheres, float)
            else float(per_bean * case.process.bean_count)
        )
        total_mass = total_spheres * sphere_mass
        mass = spheres * sphere_mass
        if len(spheres):
            record["discharged_fraction"] = float(spheres[-1] / total_spheres) if total_spheres > 0 else None
        self._final_state(path, case, record)
        # a flow that stopped with no arch over the orifice left a heel (the flat bottom's dead zone, outside
        # the drained angle): the steady window is then a fraction of the mass that left, not of the fill
        heel = (
            m.get("stop_reason") == "stalled"
            and record.get("arch_spheres") == 0
            and (record.get("heel_beans") or 0) > 0
            and len(mass) > 0
            and mass[-1] > 0
        )
        basis_mass = float(mass[-1]) if heel else total_mass
        record["responses"] = self._responses(t, mass, basis_mass, record)
        if isinstance(record.get("discharge"), dict):
            record["discharge"]["window_basis"] = (
                f"the discharged mass: a heel of {record['heel_beans']:g} beans stayed, with no arch"
                if heel
                else "the fill"
            )

        bean_count = case.process.bean_count
        below = m.get("fill_below_spheres")
        if (inserted or 0) < bean_count:
            fail("short_insertion", f"only {inserted} of {bean_count} beans inserted")
        if isinstance(below, float) and below > LOST_TOLERANCE * total_spheres:
            fail("lost_beans", f"{below / per_bean:.0f} beans were below the orifice before the gate opened")
        if record["settled"] is False:
            fail("not_settled", not_settled_message(case, m))
        est = record.get("discharge") or {}
        fraction = record["discharged_fraction"] or 0.0
        if m.get("stop_reason") == "stalled" and (record.get("arch_spheres") or 0) > 0:
            return fail(
                "blocked",
                f"the flow stopped at t = {m.get('discharge_end')} s after the gate opened with "
                f"{100 * fraction:.0f} % of the fill out and {record['arch_spheres']} spheres resting over "
                f"the orifice: it arched",
            )
        status = est.get("status")
        if status in ("blocked", "no_steady_window"):
            return fail(status, f"discharge estimator: {est.get('quality') or status}")
        return None

    @staticmethod
    def _final_state(path: Path, case: Case, record: dict[str, Any]) -> None:
        """From the final dump: ``arch_spheres``, the spheres resting over the middle of the orifice (an
        arch; the heel a flat bottom keeps lies around the orifice, not over it), ``heel_beans`` (left in
        the hopper) and ``catch_gap``, m, from the top of the heap on the catching floor to the orifice
        plane (the heap must never reach it). None each when there is no readable final dump."""
        from .. import pile

        try:
            atoms = pile.read_dump(path / FINAL_DUMP).atoms
        except (InputError, OSError, ValueError):
            return
        opts = case.experiment_options
        z_f = catch_depth(case)
        r_max, per_bean = case.bean.sphere_radius_max, len(case.bean.spheres)
        z, rho = atoms["z"].to_numpy(), np.hypot(atoms["x"].to_numpy(), atoms["y"].to_numpy())
        above = z > z_f - r_max
        over = above & (z < z_f + 3.0 * case.bean.length) & (rho < 0.25 * opts["orifice_diameter"])
        below = ~above
        record["arch_spheres"] = int(over.sum())
        record["heel_beans"] = round(float(above.sum()) / per_bean, 2)
        top = float((z[below] + atoms["radius"].to_numpy()[below]).max()) if below.any() else 0.0
        record["catch_gap"] = round(z_f - top, 6)

    @staticmethod
    def _responses(t: np.ndarray, mass: np.ndarray, total_mass: float, record: dict[str, Any]) -> dict[str, Any]:
        blank: dict[str, Any] = {"value": None, "quality": None, "estimator_version": discharge.ESTIMATOR_VERSION}
        out: dict[str, dict[str, Any]] = {
            "mass_flow_rate": {"unit": "kg/s", **blank},
            "discharge_time": {"unit": "s", **blank},
        }
        try:
            d = discharge.mass_flow(t, mass, total_mass)
        except (ValueError, InputError) as exc:
            for r in out.values():
                r["quality"] = f"poor: {str(exc).splitlines()[0][:160]}"
            return out
        detail = d.to_dict() if hasattr(d, "to_dict") else {}
        record["discharge"] = {**detail, "status": getattr(d, "status", detail.get("status"))}
        quality = getattr(d, "quality", None)
        out["mass_flow_rate"].update(
            value=finite_or_none(d.value), se=finite_or_none(getattr(d, "se", None)), quality=quality
        )
        out["discharge_time"].update(value=finite_or_none(getattr(d, "discharge_time", None)), quality=quality)
        return out

    def check_outputs(self, path: Path) -> None:
        read_discharge(path / DISCHARGE_FILE)

    # ------------------------------------------------------------------ the synthetic stand-in
    def stand_in(
        self, job_dir: Path, outcome: Any, params: Mapping[str, Any], *, version: str, pile_beans: int | None
    ) -> None:
        """Write the log.liggghts and discharge.dat of a run that turned out as ``outcome``: a linear
        discharge at ``outcome.value`` kg/s (a ``blocked`` outcome stops at a third of the fill)."""
        from ..run import engine

        beans = max(1, int(params["bean_count"]))
        per_bean = int(params["spheres_per_bean"])
        sphere_mass = float(params["bean_mass"]) / per_bean
        inserted = beans if outcome.status != "short_insertion" else max(1, beans // 2)
        total = inserted * per_bean
        rate = float(outcome.value if outcome.value is not None else 0.1)  # kg/s
        dt = float(params["hopper"]["sample_interval"])
        t_end = total * sphere_mass / rate if rate > 0 else float(params["hopper"]["max_discharge_time"])
        blocked = outcome.status == "blocked"
        t = np.arange(1, int(math.ceil(t_end / dt)) + 1) * dt
        n = np.minimum(rate * t / sphere_mass, total)
        if blocked:
            n = np.minimum(n, total / 3.0)
        reason = "stalled" if blocked else "discharged"
        lines = stand_in_log(version, total, outcome.status, ["RKBCAL fill_below_spheres 0", "RKBCAL gate_time 1.0"])
        if outcome.status not in ("failed", "timeout"):
            lines += [
                f"RKBCAL discharged_spheres {n[-1]:.0f}",
                f"RKBCAL discharge_end {t[-1]:.6g}",
                f"RKBCAL sim_time {1.0 + t[-1]:.6g}",
                "RKBCAL ke_total 1e-3",
                f"RKBCAL final_spheres {total}",
                f"RKBCAL stop_reason {reason}",
            ]
        (job_dir / engine.LOG_NAME).write_text("\n".join(lines) + "\n")
        (job_dir / engine.STDOUT_NAME).write_text("")
        if outcome.status in ("failed", "timeout"):
            return
        rows = ["# Time-averaged data for fix dis", "# TimeStep v_tdis v_ndis"]
        rows += [f"{50000 + i} {ti:.6g} {ni:.6g}" for i, (ti, ni) in enumerate(zip(t, np.floor(n)))]
        text = "\n".join(rows) + "\n"
        if outcome.status == "bad_dump":
            text = "# Time-averaged data\n1 not-a-number\n"
        (job_dir / DISCHARGE_FILE).write_text(text)


# ---------------------------------------------------------------------------- helpers
def bean_mass(case: Case) -> float:
    """One bean's mass, kg: its density times the clump's union volume."""
    return case.bean.density * case.bean.volume_estimate


def read_discharge(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """discharge.dat (fix ave/time: step, time since t0 in s, spheres below the orifice plane) as
    (t, spheres). Raises OSError or ValueError if it is missing or malformed."""
    rows = [line.split() for line in path.read_text().splitlines() if line.strip() and not line.startswith("#")]
    if any(len(r) != 3 for r in rows):
        raise ValueError("a row without its 3 columns (step, t, spheres)")
    data = np.asarray(rows, dtype=float).reshape(-1, 3)
    if not np.all(np.isfinite(data)):
        raise ValueError("a value that is not a finite number")
    return data[:, 1], data[:, 2]


@dataclass(frozen=True)
class HopperParams:
    """The typed values of one hopper deck (run.deck.DeckParams' checks: finite floats, safe words)."""

    case_name: str
    seed: int
    seed_template: int
    seed_distribution: int
    seed_insert: int
    box: Any
    skin: float
    youngs_modulus_bean: float
    youngs_modulus_wall: float
    poisson_bean: float
    poisson_wall: float
    restitution_pp: float
    restitution_pw: float
    static_friction_pp: float
    static_friction_pw: float
    rolling_friction_pp: float
    rolling_friction_pw: float
    rolling_model: str
    timestep: float
    wall_file: str
    floor_file: str
    clump_file: str
    discharge_file: str
    density_bean: float
    spheres_per_bean: int
    bean_count: int
    sphere_count: int
    insert_radius: float
    insert_zlo: float
    insert_zhi: float
    insert_rate: float
    insert_every: int
    check_steps: int
    dump_steps: int
    fill_chunks: int
    settle_chunks: int
    settle_ke_threshold: float
    hold_checks: int
    hopper_floor_z: float
    below_z: float
    max_discharge_time: float
    max_discharge_steps: int
    sample_steps: int
    stall_checks: int
    discharge_chunks: int

    def __post_init__(self) -> None:
        from ..run.deck import check_deck_values

        check_deck_values(self)


def catch_depth(case: Case) -> float:
    """How far below the orifice plane the catching floor lies: a heap of every bean at PILE_ANGLE_DEG
    under the orifice, plus two bean lengths, so the discharged beans never back up to the orifice."""
    given = float(case.experiment_options.get("catch_depth") or 0.0)
    if given > 0:
        return given
    volume = case.process.bean_count * case.bean.volume_estimate / 0.6
    tan = math.tan(math.radians(PILE_ANGLE_DEG))
    heap = (3.0 * volume * tan * tan / math.pi) ** (1.0 / 3.0)
    return heap + 2.0 * case.bean.length


def hopper_params(case: Case, point: Mapping[str, float], seed: int) -> HopperParams:
    from ..case import FILL_PACKING
    from ..run import deck
    from ..run.geometry import SimulationBox

    dp = deck.deck_params(case, point, seed)  # the shared part: seeds, materials, contact, time step
    opts = case.experiment_options
    bean_len, r_bound = case.bean.length, case.bean.bounding_radius
    radius, height, orifice = 0.5 * opts["diameter"], opts["height"], opts["orifice_diameter"]
    if orifice <= bean_len:
        raise InputError(
            f"value {orifice:g} m is not wider than one bean ({bean_len * 1e3:.3g} mm): no bean could pass; "
            f"allowed: > {bean_len:.4g} m (several bean lengths, or it arches)",
            file=case.path,
            field="experiment.orifice_diameter",
        )
    if radius - r_bound - 0.5e-3 <= 0:
        raise InputError(
            f"value {opts['diameter']:g} m holds no bean ({bean_len * 1e3:.3g} mm long); allowed: > "
            f"{2 * (r_bound + 0.5e-3):.4g} m",
            file=case.path,
            field="experiment.diameter",
        )
    h_fill = case.process.bean_count * case.bean.volume_estimate / (FILL_PACKING * math.pi * radius * radius)
    if h_fill > height - bean_len:
        raise InputError(
            f"value {height:g} m: {case.process.bean_count} beans fill about {h_fill * 1e3:.0f} mm of the hopper; "
            f"allowed: a hopper at least one bean length taller than its fill ({(h_fill + bean_len):.3g} m)",
            file=case.path,
            field="experiment.height",
        )
    z_f = catch_depth(case)
    # the catching floor holds every bean at the shallowest heap; the box is as wide and covers the hopper
    volume = case.process.bean_count * case.bean.volume_estimate / 0.6
    spread = (3.0 * volume / (math.pi * math.tan(math.radians(SPREAD_ANGLE_DEG)))) ** (1.0 / 3.0)
    half = max(1.5 * spread, 1.1 * radius / math.cos(math.pi / opts["wall_segments"]) + bean_len)
    box = SimulationBox(-half, half, -half, half, -bean_len, z_f + height + bean_len)
    dt = dp.timestep

    def steps(seconds: float) -> int:
        return max(1, int(round(seconds / dt)))

    check = dp.check_steps
    max_dis = steps(opts["max_discharge_time"])
    proc = case.process
    return HopperParams(
        case_name=dp.case_name,
        seed=dp.seed,
        seed_template=dp.seed_template,
        seed_distribution=dp.seed_distribution,
        seed_insert=dp.seed_insert,
        box=box,
        skin=dp.skin,
        youngs_modulus_bean=dp.youngs_modulus_bean,
        youngs_modulus_wall=dp.youngs_modulus_wall,
        poisson_bean=dp.poisson_bean,
        poisson_wall=dp.poisson_wall,
        restitution_pp=dp.restitution_pp,
        restitution_pw=dp.restitution_pw,
        static_friction_pp=dp.static_friction_pp,
        static_friction_pw=dp.static_friction_pw,
        rolling_friction_pp=dp.rolling_friction_pp,
        rolling_friction_pw=dp.rolling_friction_pw,
        rolling_model=dp.rolling_model,
        timestep=dt,
        wall_file=WALL_FILE,
        floor_file=FLOOR_FILE,
        clump_file=deck.CLUMP_FILE,
        discharge_file=DISCHARGE_FILE,
        density_bean=dp.density_bean,
        spheres_per_bean=dp.spheres_per_bean,
        bean_count=dp.bean_count,
        sphere_count=dp.sphere_count,
        insert_radius=radius - r_bound - 0.5e-3,
        insert_zlo=z_f + min(max(h_fill, bean_len), height - 2.0 * bean_len),
        insert_zhi=z_f + height - r_bound,
        insert_rate=dp.insert_rate,
        insert_every=dp.insert_every,
        check_steps=check,
        dump_steps=dp.dump_steps,
        fill_chunks=dp.fill_chunks,
        settle_chunks=dp.settle_chunks,
        settle_ke_threshold=dp.settle_ke_threshold,
        hold_checks=max(1, int(math.ceil(proc.hold_time / proc.check_interval))),
        hopper_floor_z=z_f,
        below_z=z_f - case.bean.sphere_radius_max,
        max_discharge_time=float(opts["max_discharge_time"]),
        max_discharge_steps=max_dis,
        sample_steps=steps(opts["sample_interval"]),
        stall_checks=max(1, int(math.ceil(opts["stall_time"] / proc.check_interval))),
        discharge_chunks=int(math.ceil(max_dis / check)) + 1,
    )


def render(hp: HopperParams) -> str:
    """The deck text: templates/hopper.in.j2 in run.deck's strict environment (StrictUndefined)."""
    from ..run import deck

    return deck.render_deck(hp, TEMPLATE)
