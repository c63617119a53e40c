"""Render the RCM deck (templates/rcm.in.j2) for one design point and seed.

Every value is typed and checked before it reaches Jinja2, and the environment
uses StrictUndefined so a missing value is an error, never an empty string.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import jinja2
import numpy as np

from .. import rolling
from ..case import Case
from ..errors import InputError
from ..limits import MAX_ENGINE_STEPS, check_seed
from ..util import template_dir
from .geometry import SimulationBox, layout

TEMPLATE_DIR = template_dir()
DECK_TEMPLATE = "rcm.in.j2"
CYLINDER_FILE = "cylinder.stl"
FLOOR_FILE = "floor.stl"
CLUMP_FILE = "bean.clump"
_SAFE_WORD = re.compile(r"^[A-Za-z0-9_.\-]+$")
FILL_DUMP = "post/fill.dump"  # the settled fill before the lift (the bulk density's dump)
# Deck lines that only write a snapshot, added after runs were on record: a snapshot changes nothing in
# the trajectory, so a job's identity leaves them out and the jobs run before them keep their ids (they
# have no fill dump: their bulk density reads "not measured").
_SNAPSHOT_ONLY = re.compile(r"^write_dump +all custom post/fill\.dump [^\n]*\n", re.MULTILINE)


def identity_text(deck_text: str) -> str:
    """The deck as its job's identity sees it: without the snapshot-only lines (``_SNAPSHOT_ONLY``)."""
    return _SNAPSHOT_ONLY.sub("", deck_text)


@dataclass(frozen=True)
class DeckParams:
    """The typed values of one deck. Numbers are floats or ints; words are whitelisted."""

    case_name: str
    seed: int
    seed_template: int
    seed_distribution: int
    seed_insert: int
    box: SimulationBox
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
    floor: str
    cylinder_file: str
    floor_file: str
    clump_file: str
    density_bean: float
    spheres_per_bean: int
    bean_count: int
    sphere_count: int
    sphere_radius_max: float
    insert_radius: float
    insert_zlo: float
    insert_zhi: float
    insert_rate: float
    insert_every: int
    check_steps: int
    ke_log_steps: int
    dump_steps: int
    fill_chunks: int
    settle_chunks: int
    settle_ke_threshold: float
    lift_speed: float
    lift_travel: float
    clearance: float
    ke_threshold: float
    max_steps: int
    moment_steps: int
    lift_chunks: int
    hold_checks: int

    def __post_init__(self):
        check_deck_values(self)


def check_deck_values(params: Any) -> None:
    """The typed values of a deck dataclass (every experiment's): floats finite, ints non-negative, words
    safe (whitelisted characters), so nothing rendered into a deck can be more than a value."""
    for f in dataclasses.fields(params):
        v = getattr(params, f.name)
        if f.type in ("float", float):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise TypeError(f"deck value {f.name}={v!r} is not a finite number")
        elif f.type in ("int", int):
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise TypeError(f"deck value {f.name}={v!r} is not a non-negative integer")
        elif f.type in ("str", str):
            if not isinstance(v, str) or not _SAFE_WORD.match(v):
                raise TypeError(f"deck value {f.name}={v!r} is not a safe word")


def seed_primes(seed: int, count: int = 3) -> tuple[int, ...]:
    """Map a user seed 0, 1, 2, ... to distinct primes > 10000, as LIGGGHTS requires.

    Seed s takes the primes numbered count*s ... count*s+count-1 above 10000, so no
    two seeds share a prime."""
    seed = check_seed(seed)  # the sieve below grows with the seed: bounded by limits.MAX_SEED
    need = count * (seed + 1)
    limit = 20000
    while True:
        sieve = np.ones(limit + 1, dtype=bool)
        sieve[:2] = False
        for i in range(2, int(limit**0.5) + 1):
            if sieve[i]:
                sieve[i * i :: i] = False
        primes = np.flatnonzero(sieve[10001:]) + 10001
        if len(primes) >= need:
            return tuple(int(p) for p in primes[count * seed : need])
        limit *= 2


def deck_params(case: Case, point: Mapping[str, float], seed: int) -> DeckParams:
    point = case.point(point)
    lay = layout(case)
    proc, num = case.process, case.numerics
    dt = case.timestep(point)

    def steps(seconds: float) -> int:
        n = seconds / dt if dt > 0 else math.inf
        if not n <= MAX_ENGINE_STEPS:  # a tiny sphere or density makes a tiny Rayleigh time
            raise InputError(
                f"{seconds:g} s of simulated time is {n:.3g} time steps of {dt:.3g} s; allowed: at most "
                f"{MAX_ENGINE_STEPS:g} steps (a larger time step: larger spheres, denser or softer beans, "
                f"or numerics.timestep_fraction)",
                file=case.path,
                field="numerics.timestep_fraction",
            )
        return max(1, int(round(n)))

    check = steps(proc.check_interval)
    s1, s2, s3 = seed_primes(seed)
    fill_rate = proc.bean_count / 0.5  # aim to insert everything in ~0.5 s; overlap checks slow it
    max_steps = steps(proc.max_time)
    # D and G in the case's convention -> the coefficients LIGGGHTS needs for the same torque
    rolling_pp, rolling_pw = rolling.engine_coefficients(case.rolling_scale, point)
    return DeckParams(
        case_name=re.sub(r"[^A-Za-z0-9_.\-]", "_", case.name),
        seed=int(seed),
        seed_template=s1,
        seed_distribution=s2,
        seed_insert=s3,
        box=lay.box,
        skin=num.skin,
        youngs_modulus_bean=point["youngs_modulus_bean"],
        youngs_modulus_wall=case.wall.youngs_modulus,
        poisson_bean=point["poisson_bean"],
        poisson_wall=case.wall.poisson,
        restitution_pp=point["restitution_pp"],
        restitution_pw=point["restitution_pw"],
        static_friction_pp=point["static_friction_pp"],
        static_friction_pw=point["static_friction_pw"],
        rolling_friction_pp=rolling_pp,
        rolling_friction_pw=rolling_pw,
        rolling_model=case.rolling_model,
        timestep=dt,
        floor=case.geometry.floor,
        cylinder_file=CYLINDER_FILE,
        floor_file=FLOOR_FILE,
        clump_file=CLUMP_FILE,
        density_bean=case.bean.density,
        spheres_per_bean=len(case.bean.spheres),
        bean_count=proc.bean_count,
        sphere_count=proc.bean_count * len(case.bean.spheres),
        sphere_radius_max=case.bean.sphere_radius_max,
        insert_radius=lay.insert_radius,
        insert_zlo=lay.insert_zlo,
        insert_zhi=lay.insert_zhi,
        insert_rate=fill_rate,
        insert_every=steps(0.02),
        check_steps=check,
        ke_log_steps=steps(num.ke_log_interval),
        dump_steps=steps(num.dump_interval) if num.dump_interval > 0 else 0,
        fill_chunks=int(math.ceil(steps(proc.fill_max_time) / check)),
        settle_chunks=int(math.ceil(steps(proc.settle_max_time) / check)) if proc.settle_max_time > 0 else 1,
        settle_ke_threshold=proc.settle_ke_threshold,
        lift_speed=proc.lift_speed,
        lift_travel=lay.lift_travel,
        clearance=proc.clearance,
        ke_threshold=proc.ke_threshold,
        max_steps=max_steps,
        moment_steps=steps(proc.measurement_moment) if proc.measurement_moment else 0,
        lift_chunks=int(math.ceil(max_steps / check)) + 1,
        hold_checks=max(1, int(math.ceil(proc.hold_time / proc.check_interval))),
    )


def _env() -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(TEMPLATE_DIR)),
        undefined=jinja2.StrictUndefined,
        keep_trailing_newline=True,
        trim_blocks=True,
        lstrip_blocks=True,
        autoescape=False,
    )


def _fmt(value):
    # repr of a float round-trips exactly, so the deck carries the case's values bit for bit
    if isinstance(value, float):
        return repr(value)
    return value


def render_deck(params: Any, template: str = DECK_TEMPLATE) -> str:
    """A deck dataclass (DeckParams, or another experiment's with a ``box``) rendered into ``template``.

    An experiment's dataclass may hold the shared part as a field ``shared`` (a DeckParams): its values are
    the template's too, and the experiment's own fields of the same name (its ``box``) override them."""
    values: dict[str, Any] = {}
    shared = getattr(params, "shared", None)
    if dataclasses.is_dataclass(shared):
        values.update({f.name: _fmt(getattr(shared, f.name)) for f in dataclasses.fields(shared)})
    values.update({f.name: _fmt(getattr(params, f.name)) for f in dataclasses.fields(params) if f.name != "shared"})
    values["box"] = {k: repr(float(v)) for k, v in dataclasses.asdict(params.box).items()}
    return _env().get_template(template).render(**values)


def render_template_text(text: str, values: Mapping) -> str:
    """Render arbitrary template text with the same strict environment (used by tests)."""
    return _env().from_string(text).render(**values)
