"""Case files: TOML in, frozen typed dataclasses out, validated before anything runs.

Units: SI everywhere inside rkbcal. The one exception in the file is the clump
sphere table, which is in millimetres as in the paper's Table 1.
"""

from __future__ import annotations

import copy
import functools
import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, cast

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from . import rolling, usermesh
from .clump import clump_union
from .errors import InputError
from .limits import MAX_DUMPS, MAX_ENGINE_STEPS, MAX_MPI_RANKS, MAX_REPEATS, MAX_TIMEOUT, MIN_TIMEOUT
from .stats.designs import Factor
from .util import shown

# Hertz in LIGGGHTS refuses softer materials (see liggghts-notes.md).
YOUNGS_MODULUS_FLOOR = 5e6
# Upper bounds of the factors that have no natural one: far above any seed or wall
# material (steel is 2e11 Pa; friction and rolling friction of grains are below ~1.5),
# they catch a unit slip or a typo (1e308) before it overflows the coding.
YOUNGS_MODULUS_CEILING = 1e12
FRICTION_CEILING = 10.0
# Upper bounds of set-up fields with no natural one, far beyond any raising-cylinder test:
# they keep a typo (1e308) from overflowing the derived numbers (fill height, box, steps).
MAX_SPHERES = 200  # spheres per bean clump
MAX_SPHERE_MM = 1000.0  # |x|, |y|, |z|, r of a clump sphere, mm
MIN_SPHERE_MM = 0.01  # r of a clump sphere, mm: smaller makes a vanishing time step and bean mass
MAX_DENSITY = 1e5  # kg/m3 (osmium is 2.26e4)
MIN_DENSITY = 1.0  # kg/m3: lighter than air (1.2 kg/m3) is no seed or wall material
MAX_LENGTH = 10.0  # m: tube, floor, clearance, skin
MAX_SIM_TIME = 86400.0  # s simulated: process times and intervals
# epsd and epsd3 need a rolling viscous damping that the case does not carry.
ROLLING_MODELS = ("epsd2", "cdt")
# epsd2 by data (docs/instrument.md): with cdt, EDEM's constant directional torque, the KE stop
# fired while a pile still crept (1.1-1.2 deg after the stop); epsd2 comes to rest
DEFAULT_ROLLING_MODEL = "epsd2"
# Packing fraction used only to check that the cylinder can hold the beans.
FILL_PACKING = 0.55


# --------------------------------------------------------------------------- factors
# A case factor is a stats.designs.Factor with its default, kind and description set.


# The fields of a case factor as case_summary lists them, in this order (a Factor also has a unit).
SUMMARY_FACTOR_FIELDS = ("name", "symbol", "default", "low", "high", "kind", "description")

# Canonical factor table: name -> (symbol, kind, description). Table 2 order A..H.
FACTOR_TABLE: Mapping[str, tuple[str, str, str]] = MappingProxyType(
    {
        "poisson_bean": ("A", "poisson", "Poisson's ratio of the bean"),
        "youngs_modulus_bean": ("B", "youngs_modulus", "Young's modulus of the bean, Pa"),
        "static_friction_pp": ("C", "friction", "coefficient of static friction bean-bean"),
        "rolling_friction_pp": ("D", "friction", "coefficient of rolling friction bean-bean"),
        "restitution_pp": ("E", "restitution", "coefficient of restitution bean-bean"),
        "static_friction_pw": ("F", "friction", "coefficient of static friction bean-wall"),
        "rolling_friction_pw": ("G", "friction", "coefficient of rolling friction bean-wall"),
        "restitution_pw": ("H", "restitution", "coefficient of restitution bean-wall"),
    }
)
SYMBOL_TO_NAME = MappingProxyType({sym: name for name, (sym, _, _) in FACTOR_TABLE.items()})


# --------------------------------------------------------------------------- sections
@dataclass(frozen=True)
class Bean:
    spheres: tuple[tuple[float, float, float, float], ...]  # x, y, z, r in m
    density: float  # kg/m3

    @property
    def sphere_radius_max(self) -> float:
        return max(s[3] for s in self.spheres)

    @property
    def bounding_radius(self) -> float:
        """Radius of the sphere about the clump centroid enclosing every sphere."""
        cx, cy, cz = (sum(s[i] for s in self.spheres) / len(self.spheres) for i in range(3))
        return max(math.dist((cx, cy, cz), s[:3]) + s[3] for s in self.spheres)

    @property
    def length(self) -> float:
        return 2.0 * self.bounding_radius

    @property
    def volume_estimate(self) -> float:
        """Clump volume by a fixed midpoint grid (deterministic), m3."""
        return clump_union(self.spheres)[0]


@functools.lru_cache(maxsize=64)
def _rolling_scale(spheres: tuple, convention: str, lever: str) -> rolling.RollingScale:
    return rolling.rolling_scale(spheres, convention, lever)


@dataclass(frozen=True)
class Wall:
    poisson: float
    shear_modulus: float  # Pa
    density: float  # kg/m3

    @property
    def youngs_modulus(self) -> float:
        return 2.0 * self.shear_modulus * (1.0 + self.poisson)


@dataclass(frozen=True)
class Geometry:
    cylinder_diameter: float  # inner, m
    cylinder_height: float  # m
    wall_segments: int  # facets around the circumference
    wall_rings: int  # facet rings along the height (1 is exact for a cylinder)
    floor: str  # "plane" (primitive z = 0) or "mesh" (square STL plate, or floor_mesh)
    floor_radius: float  # half-width of the floor and the box, m (0 = derive from bean count)
    # the user's own tube / floor (rkbcal.usermesh), None = rkbcal's own
    cylinder_mesh: usermesh.UserMesh | None = None
    floor_mesh: usermesh.UserMesh | None = None


@dataclass(frozen=True)
class Process:
    bean_count: int
    lift_speed: float  # m/s
    ke_threshold: float  # J, total translational + rotational
    hold_time: float  # s the KE must stay below the threshold
    check_interval: float  # s between stop checks
    max_time: float  # s simulated, cap
    clearance: float  # m the cylinder bottom must be above the top bean
    settle_ke_threshold: float  # J, end of settling before the lift
    fill_max_time: float  # s simulated allowed for inserting all beans
    settle_max_time: float  # s simulated allowed for settling
    measurement_moment: float | None  # s; if set, stop at this fixed moment instead


@dataclass(frozen=True)
class Numerics:
    timestep_fraction: float  # of the Rayleigh time
    skin: float  # neighbour skin, m
    dump_interval: float  # s between intermediate dumps (0 = final dump only)
    ke_log_interval: float  # s between rows of the KE time series


@dataclass(frozen=True)
class Run:
    repeats: int
    mpi_ranks: int
    timeout: float  # wall-clock seconds per simulation
    alpha: float  # significance level for the statistics stages
    noise_sd: float | None = None  # per-run sd of the repose angle, deg (docs/noise.md); None: not stated


# The two angles read from one pile (pile.PileAngle: mean, whole). lab.measurand names the one the lab
# measured; every stage then targets it. "whole" is the paper's (section 2.2.1: one line through the
# traced boundary of each side, lab photograph and simulated pile alike); "band" fits 15-85 % of the apex
# height, rkbcal's own, the default of a case that does not say (the earlier records' measurand).
MEASURANDS = MappingProxyType(
    {
        "band": "band fit, 15-85 % of the apex height",
        "whole": "whole-boundary fit, the paper's",
    }
)
DEFAULT_MEASURAND = "band"

# Where a case's lab readings come from: a Welch test against "illustrative" readings is labelled so,
# and with "published-mean" (a mean without its readings) none is run, only the one-sample tests.
READINGS_SOURCES = MappingProxyType(
    {
        "measured": "measured lab readings",
        "illustrative": "ILLUSTRATIVE readings (invented, not measured)",
        "published-mean": "a published mean, no readings",
    }
)


# the [lab] fields of each response the lab can measure: its readings and its (published) mean
LAB_FIELDS: Mapping[str, tuple[str, str]] = MappingProxyType(
    {
        "repose_angle": ("lab.repose_angles", "lab.repose_angle_mean"),
        "bulk_density": ("lab.bulk_densities", "lab.bulk_density_mean"),
        "mass_flow_rate": ("lab.mass_flow_rates", "lab.mass_flow_rate_mean"),
        "dynamic_angle": ("lab.dynamic_angles", "lab.dynamic_angle_mean"),
    }
)
# The open interval, kg/s, of a hopper's steady mass flow rate, the lab's (rkbcal lab, discharge*.csv) and a
# case's [lab] mass_flow_rates alike: the interval the hopper experiment's Response "mass_flow_rate" declares
# (Response.allowed). Hard-coded here, not read from rkbcal.experiments, while the hopper is being written;
# tests/test_lab_discharge.py checks the two agree.
MASS_FLOW_RATE_ALLOWED = (0.0, 100.0)
# The open interval, deg, of a rotating drum's dynamic angle of repose, the lab's (rkbcal lab, drum*.csv) and a
# case's [lab] dynamic_angles alike: the drum experiment's Response "dynamic_angle" declares the same
# (tests/test_lab_drum.py checks the two agree).
DYNAMIC_ANGLE_ALLOWED = (0.0, 90.0)


@dataclass(frozen=True)
class Lab:
    repose_angles: tuple[float, ...]  # degrees
    repose_angle_mean: float  # degrees
    bulk_densities: tuple[float, ...] = ()  # kg/m3, the fill in a container of known volume
    bulk_density_mean: float = math.nan  # kg/m3
    mass_flow_rates: tuple[float, ...] = ()  # kg/s, the steady discharge of the lab's hopper, one per trial
    mass_flow_rate_mean: float = math.nan  # kg/s
    dynamic_angles: tuple[float, ...] = ()  # deg, the free surface of the lab's turning drum, one per trial
    dynamic_angle_mean: float = math.nan  # deg
    measurand: str = "band"  # which angle the lab measured and the stages target (pile.MEASURANDS)
    readings_source: str = "measured"  # READINGS_SOURCES
    tube_stated: bool = False  # [lab] gives the lab's tube (inner diameter and height)
    fill_stated: bool = False  # [lab] gives the lab's fill (bean count or fill mass)
    fill_mass: float | None = None  # kg, as measured (bean_count derives from it)

    def readings(self, response: str) -> tuple[float, ...]:
        """The lab's readings of a response by its name (rkbcal.experiments), () if it has none."""
        return {
            "repose_angle": self.repose_angles,
            "bulk_density": self.bulk_densities,
            "mass_flow_rate": self.mass_flow_rates,
            "dynamic_angle": self.dynamic_angles,
        }.get(response, ())

    @staticmethod
    def fields(response: str) -> tuple[str, str]:
        """The [lab] fields of a response by its name: (its readings, its mean), for a message."""
        return LAB_FIELDS.get(response, (f"lab.{response}", ""))

    def mean(self, response: str) -> float:
        """The lab's mean of a response by its name, NaN if it has none (the stages' default target)."""
        return {
            "repose_angle": self.repose_angle_mean,
            "bulk_density": self.bulk_density_mean,
            "mass_flow_rate": self.mass_flow_rate_mean,
            "dynamic_angle": self.dynamic_angle_mean,
        }.get(response, math.nan)

    @property
    def measurand_label(self) -> str:
        """The measurand in words, for every line that shows an angle or a target."""
        return MEASURANDS[self.measurand]

    @property
    def readings_label(self) -> str:
        return READINGS_SOURCES[self.readings_source]

    @property
    def setup_stated(self) -> bool:
        """The case reproduces a stated lab set-up, not rkbcal's default tube and fill."""
        return self.tube_stated and self.fill_stated


@dataclass(frozen=True)
class Case:
    name: str
    description: str
    path: str
    bean: Bean
    wall: Wall
    factors: tuple[Factor, ...]
    rolling_model: str
    rolling_convention: str  # what D and G mean: "edem" (the paper's) or "liggghts" (the deck's own)
    rolling_lever: str  # EDEM's lever arm for a clump: "centre_of_mass" or "sphere" (rkbcal.rolling)
    geometry: Geometry
    process: Process
    numerics: Numerics
    run: Run
    lab: Lab
    experiment: str = "rcm"  # rkbcal.experiments kind
    experiment_options: Mapping[str, Any] = field(default_factory=dict)  # its [experiment] fields, parsed
    raw: Mapping[str, Any] = field(repr=False, compare=False, default_factory=dict)

    @property
    def rolling_scale(self) -> rolling.RollingScale:
        """Factors from D and G to the deck's LIGGGHTS coefficients (rkbcal.rolling)."""
        return _rolling_scale(self.bean.spheres, self.rolling_convention, self.rolling_lever)

    # -- factors
    def factor(self, key: str) -> Factor:
        for f in self.factors:
            if key in (f.name, f.symbol):
                return f
        allowed = ", ".join(f"{f.name} ({f.symbol})" for f in self.factors)
        raise InputError(f"unknown factor {key!r}; allowed: {allowed}", file=self.path)

    def defaults(self) -> dict[str, float]:
        # a case's factors always carry their default (load_case_dict sets it)
        return {f.name: cast(float, f.default) for f in self.factors}

    def point(self, values: Mapping[str, float] | None = None) -> dict[str, float]:
        """Full parameter set: defaults overridden by values (keyed by name or symbol)."""
        p = self.defaults()
        for key, value in (values or {}).items():
            f = self.factor(key)
            _check_factor_value(self.path, f"point.{f.name}", f.kind, float(value))
            p[f.name] = float(value)
        return p

    # -- derived numerics
    def rayleigh_time(self, point: Mapping[str, float]) -> float:
        """Rayleigh time of the smallest sphere at this point, s."""
        return rayleigh_time(self.bean, point["poisson_bean"], point["youngs_modulus_bean"])

    def timestep(self, point: Mapping[str, float]) -> float:
        return self.numerics.timestep_fraction * self.rayleigh_time(point)

    def with_overrides(self, overrides: Mapping[str, Any]) -> Case:
        return load_case_dict(apply_overrides(self.raw, overrides, self.path), self.path)


def rayleigh_time(bean: Bean, poisson: float, youngs_modulus: float) -> float:
    """Rayleigh time of the bean's smallest sphere, s."""
    shear = youngs_modulus / (2.0 * (1.0 + poisson))
    r = min(s[3] for s in bean.spheres)
    return math.pi * r * math.sqrt(bean.density / shear) / (0.1631 * poisson + 0.8766)


# --------------------------------------------------------------------------- loading
SCHEMA: Mapping[str, dict[str, tuple[type, bool]]] = MappingProxyType(
    {
        # section -> field -> (type, required)
        "case": {"name": (str, True), "description": (str, False)},
        # the experiment the case simulates (rkbcal.experiments); its own fields are its parser's
        "experiment": {"kind": (str, False)},
        "bean": {"spheres_mm": (list, True), "density": (float, True)},
        "wall": {"poisson": (float, True), "shear_modulus": (float, True), "density": (float, True)},
        "contact": {"rolling_model": (str, False), "rolling_convention": (str, False), "rolling_lever": (str, False)},
        "geometry": {
            "cylinder_diameter": (float, False),  # required unless [lab] states the tube
            "cylinder_height": (float, False),
            "wall_segments": (int, False),
            "wall_rings": (int, False),
            "floor": (str, False),
            "floor_radius": (float, False),
            "cylinder_mesh": (str, False),  # an STL / OBJ file, relative to the case file
            "floor_mesh": (str, False),
            "mesh_scale": (float, False),  # m per mesh unit
        },
        "process": {
            "bean_count": (int, False),  # required unless [lab] states the fill
            "lift_speed": (float, True),
            "ke_threshold": (float, True),
            "hold_time": (float, False),
            "check_interval": (float, False),
            "max_time": (float, True),
            "clearance": (float, False),
            "settle_ke_threshold": (float, False),
            "fill_max_time": (float, False),
            "settle_max_time": (float, False),
            "measurement_moment": (float, False),
        },
        "numerics": {
            "timestep_fraction": (float, False),
            "skin": (float, False),
            "dump_interval": (float, False),
            "ke_log_interval": (float, False),
        },
        "run": {
            "repeats": (int, False),
            "mpi_ranks": (int, False),
            "timeout": (float, False),
            "alpha": (float, False),
            "noise_sd": (float, False),
        },
        "lab": {
            "repose_angles": (list, False),
            "repose_angle_mean": (float, False),
            # the fill's bulk density, kg/m3: the mass that fills a container of known volume (rkbcal lab)
            "bulk_densities": (list, False),
            "bulk_density_mean": (float, False),
            # the hopper's steady mass flow rate, kg/s: timed discharges, the steady-flow method (rkbcal lab)
            "mass_flow_rates": (list, False),
            "mass_flow_rate_mean": (float, False),
            # the rotating drum's dynamic angle of repose, deg: photographs of the free surface (rkbcal lab)
            "dynamic_angles": (list, False),
            "dynamic_angle_mean": (float, False),
            "measurand": (str, False),  # pile.MEASURANDS
            "readings_source": (str, False),  # READINGS_SOURCES
            # the lab's own raising-cylinder set-up, which the simulation reproduces
            "tube_diameter": (float, False),
            "tube_height": (float, False),
            "bean_count": (int, False),
            "fill_mass": (float, False),
        },
        "factors": {},  # handled separately
    }
)
FACTOR_FIELDS = MappingProxyType(
    {"symbol": (str, False), "default": (float, True), "low": (float, True), "high": (float, True)}
)
OPTIONAL_SECTIONS = frozenset({"experiment", "contact", "numerics", "run", "lab"})


def load_case(path: str | Path, overrides: Mapping[str, Any] | None = None) -> Case:
    path = Path(path)
    spath = str(path)
    if not path.is_file():
        raise InputError(
            "is a directory, not a case file; allowed: a case .toml file" if path.is_dir() else "case file not found",
            file=spath,
        )
    try:
        raw = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"not valid TOML: {' '.join(str(exc).split())}", file=spath) from None
    except RecursionError:
        raise InputError("not valid TOML: nested too deeply", file=spath) from None
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror or exc}", file=spath) from None
    if overrides:
        raw = apply_overrides(raw, overrides, spath)
    try:
        return load_case_dict(raw, spath)
    except InputError as exc:
        raise _from_override(exc, overrides) from None


def override_field(key: str) -> str:
    """The case field an override sets: a factor (by name or symbol) sets its default."""
    name = SYMBOL_TO_NAME.get(key, key)
    return f"factors.{name}.default" if name in FACTOR_TABLE else key


def _from_override(exc: InputError, overrides: Mapping[str, Any] | None) -> InputError:
    """A refusal of a value that came from --set says so (the file never held it)."""
    for key in overrides or {}:
        where = override_field(key)
        named = where in exc.message  # a check of two fields names the other in its message
        if named or exc.field and (exc.field == where or exc.field.startswith((where + ".", where + "["))):
            return InputError(f"{exc.message} (given by --set {key})", file=exc.file, field=exc.field)
    return exc


def apply_overrides(raw: Mapping[str, Any], overrides: Mapping[str, Any], path: str) -> dict:
    """Apply `--set` overrides: a factor name or symbol sets its default; a dotted
    `section.field` sets that field."""
    out: dict = copy.deepcopy(dict(raw))
    for key, value in overrides.items():
        name = SYMBOL_TO_NAME.get(key, key)
        if name in FACTOR_TABLE:
            table = out.setdefault("factors", {})
            if not isinstance(table, dict) or not isinstance(table.setdefault(name, {}), dict):
                raise InputError("expected a table with default, low, high", file=path, field=f"factors.{name}")
            table[name]["default"] = value
            continue
        if "." not in key:
            allowed = ", ".join(list(FACTOR_TABLE) + ["<section>.<field>"])
            raise InputError(f"unknown override {key!r}; allowed: {allowed}", file=path, field="--set")
        section, fname = key.split(".", 1)
        if section not in SCHEMA or (section != "factors" and fname not in SCHEMA[section]):
            allowed = (
                ", ".join(f"{section}.{f}" for f in SCHEMA[section])
                if section in SCHEMA and SCHEMA[section]
                else ", ".join(list(FACTOR_TABLE) + [f"{s}.<field>" for s in SCHEMA if s != "factors"])
            )
            raise InputError(f"unknown override {key!r}; allowed: {allowed}", file=path, field="--set")
        if not isinstance(out.setdefault(section, {}), dict):
            raise InputError("expected a table", file=path, field=section)
        out[section][fname] = value
    return out


def parse_override(text: str) -> tuple[str, Any]:
    """`name=value` from the command line; the value is parsed as a TOML value."""
    if "=" not in text:
        raise InputError(f"--set expects name=value, got {text!r}", field="--set")
    key, value = text.split("=", 1)
    key = key.strip()
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except (tomllib.TOMLDecodeError, RecursionError):
        parsed = value.strip()
    return key, parsed


def _field(sec: Mapping, section: str, name: str, path: str, default: Any = None):
    """Field ``name`` of the case section ``sec`` (named ``section``), typed by SCHEMA; ``default``
    when absent, or an InputError if SCHEMA requires it."""
    ftype, required = SCHEMA[section][name]
    if name not in sec:
        if required:
            raise InputError("missing required field", file=path, field=f"{section}.{name}")
        return default
    return _typed(sec[name], ftype, path, f"{section}.{name}")


def _typed(value: Any, ftype: type, path: str, where: str):
    if ftype is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"value {value!r} has the wrong type; allowed: a number", file=path, field=where)
        value = float(value)
        if not math.isfinite(value):
            raise InputError(f"value {value!r} is not finite; allowed: a finite number", file=path, field=where)
        return value
    if ftype is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise InputError(f"value {value!r} has the wrong type; allowed: an integer", file=path, field=where)
        return value
    if not isinstance(value, ftype):
        raise InputError(f"value {value!r} has the wrong type; allowed: {ftype.__name__}", file=path, field=where)
    return value


def range_problem(
    value: float, lo: float | None, hi: float | None, lo_open: bool = False, hi_open: bool = False, unit: str = ""
) -> str | None:
    """``value X is out of range; allowed: [lo, hi]`` when value is outside, else None."""
    value = float(value)
    bad = (
        math.isnan(value)
        or (lo is not None and (value < lo or (lo_open and value == lo)))
        or (hi is not None and (value > hi or (hi_open and value == hi)))
    )
    if not bad:
        return None
    left = "(" if lo_open else "["
    right = ")" if hi_open else "]"
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    return f"value {value:g}{unit} is out of range; allowed: {left}{lo_s}, {hi_s}{right}{unit}"


def _range(
    path: str,
    where: str,
    value: float,
    lo: float | None,
    hi: float | None,
    lo_open: bool = False,
    hi_open: bool = False,
    unit: str = "",
) -> None:
    problem = range_problem(value, lo, hi, lo_open, hi_open, unit)
    if problem:
        raise InputError(problem, file=path, field=where)


def _at_most(
    path: str, where: str, value: float, hi: float, unit: str = "", why: str = "far beyond any raising-cylinder test"
) -> None:
    """The upper bound of a field whose own range is open above (kept apart so that its
    lower-bound message stays ``allowed: [lo, inf]``)."""
    if float(value) > hi:
        raise InputError(
            f"value {float(value):g}{unit} is out of range ({why}); allowed: <= {hi:g}{unit}", file=path, field=where
        )


def _agree(path: str, where: str, value, lab_where: str, lab_value):
    """A set-up value given by the case section, by [lab], or by both alike."""
    if value is None and lab_value is None:
        raise InputError(f"missing required field (or {lab_where})", file=path, field=where)
    if value is not None and lab_value is not None:
        same = value == lab_value if isinstance(value, int) else math.isclose(value, lab_value, rel_tol=1e-9)
        if not same:
            raise InputError(
                f"value {value:g} differs from {lab_where} = {lab_value:g}; allowed: the lab's value, "
                f"or leave {where} out",
                file=path,
                field=where,
            )
    return value if value is not None else lab_value


def factor_value_problem(kind: str, value: float) -> str | None:
    """Why ``value`` is not a physical value of a factor of this kind (None when it is one): the
    one set of factor ranges, for case files, ``--set``, design points and ``--results`` files."""
    if kind == "restitution":
        return range_problem(value, 0.0, 1.0, lo_open=True)
    if kind == "friction":
        return range_problem(value, 0.0, None) or _ceiling(
            value, 0.0, FRICTION_CEILING, "", "no grain has a friction coefficient that large"
        )
    if kind == "poisson":
        return range_problem(value, 0.0, 0.5, lo_open=True, hi_open=True)
    if kind == "youngs_modulus":
        problem = range_problem(value, YOUNGS_MODULUS_FLOOR, None, unit=" Pa")
        if problem and YOUNGS_MODULUS_FLOOR <= float(value) * 1e6 <= YOUNGS_MODULUS_CEILING:
            problem += f" (it looks like MPa: {float(value):g} MPa is {float(value) * 1e6:g} Pa; give it in Pa)"
        return problem or _ceiling(
            value, YOUNGS_MODULUS_FLOOR, YOUNGS_MODULUS_CEILING, " Pa", "stiffer than any seed or wall material"
        )
    return None


def _ceiling(value: float, lo: float, hi: float, unit: str, why: str) -> str | None:
    if float(value) <= hi:
        return None
    return f"value {float(value):g}{unit} is out of range ({why}); allowed: [{lo:g}, {hi:g}]{unit}"


def _check_factor_value(path: str, where: str, kind: str, value: float) -> None:
    problem = factor_value_problem(kind, value)
    if problem:
        raise InputError(problem, file=path, field=where)


def _check_unknown(raw: Mapping, path: str) -> None:
    for section, body in raw.items():
        if section not in SCHEMA:
            raise InputError(f"unknown section; allowed: {', '.join(SCHEMA)}", file=path, field=section)
        if not isinstance(body, dict):
            raise InputError("expected a table", file=path, field=section)
        if section == "factors":
            for fname, fbody in body.items():
                if fname not in FACTOR_TABLE:
                    raise InputError(
                        f"unknown factor; allowed: {', '.join(FACTOR_TABLE)}", file=path, field=f"factors.{fname}"
                    )
                if not isinstance(fbody, dict):
                    raise InputError("expected a table with default, low, high", file=path, field=f"factors.{fname}")
                for key in fbody:
                    if key not in FACTOR_FIELDS:
                        raise InputError(
                            f"unknown field; allowed: {', '.join(FACTOR_FIELDS)}",
                            file=path,
                            field=f"factors.{fname}.{key}",
                        )
            continue
        if section == "experiment":
            continue  # the experiment's own parser checks its fields (_experiment)
        for key in body:
            if key not in SCHEMA[section]:
                raise InputError(
                    f"unknown field; allowed: {', '.join(SCHEMA[section])}", file=path, field=f"{section}.{key}"
                )
    for section in SCHEMA:
        if section not in raw and section not in OPTIONAL_SECTIONS:
            raise InputError("missing required section", file=path, field=section)


def load_case_dict(raw: Mapping[str, Any], path: str = "<case>") -> Case:
    """The case of a parsed TOML table: each section parsed and checked in turn, in the order its
    errors are reported (the [lab] tube before [geometry], the [lab] fill before [process])."""
    _check_unknown(raw, path)
    bean = _parse_bean(raw.get("bean", {}), path)
    wall = _parse_wall(raw.get("wall", {}), path)
    factors = _parse_factors(raw.get("factors", {}), path)
    rolling_model, rolling_convention, rolling_lever = _parse_contact(raw.get("contact", {}), path)
    lab_tube = _parse_lab_tube(raw.get("lab", {}), path)
    geometry = _parse_geometry(raw.get("geometry", {}), path, bean, lab_tube)
    lab_fill = _parse_lab_fill(raw.get("lab", {}), path, bean)
    process = _parse_process(raw.get("process", {}), path, bean, geometry, lab_fill)
    numerics = _parse_numerics(raw.get("numerics", {}), path)
    _check_timing(path, bean, factors, process, numerics, _fill_height(bean, process, geometry))
    run = _parse_run(raw.get("run", {}), path)
    lab = _parse_lab(raw.get("lab", {}), path, bean, lab_tube, lab_fill)
    name = _parse_case_name(raw.get("case", {}), path)
    kind, options = _experiment(raw.get("experiment") or {}, path)
    return Case(
        name=name,
        description=_field(raw.get("case", {}), "case", "description", path, ""),
        path=path,
        bean=bean,
        wall=wall,
        factors=factors,
        rolling_model=rolling_model,
        rolling_convention=rolling_convention,
        rolling_lever=rolling_lever,
        geometry=geometry,
        process=process,
        numerics=numerics,
        run=run,
        lab=lab,
        experiment=kind,
        experiment_options=options,
        raw=copy.deepcopy(dict(raw)),
    )


def _parse_bean(sec: Mapping, path: str) -> Bean:
    """[bean]: the clump's spheres (mm in the file, m here) and its density."""
    spheres_raw = _field(sec, "bean", "spheres_mm", path)
    spheres = []
    if len(spheres_raw) > MAX_SPHERES:
        raise InputError(
            f"{len(spheres_raw)} spheres; allowed: 1..{MAX_SPHERES} [x, y, z, r] rows",
            file=path,
            field="bean.spheres_mm",
        )
    for i, row in enumerate(spheres_raw):
        where = f"bean.spheres_mm[{i}]"
        if not isinstance(row, list) or len(row) != 4:
            raise InputError(f"value {row!r} is not a [x, y, z, r] row in mm", file=path, field=where)
        x, y, z, r = (_typed(v, float, path, where) for v in row)
        _range(path, where + ".r", r, 0.0, None, lo_open=True, unit=" mm")
        if 0 < r < MIN_SPHERE_MM:
            raise InputError(
                f"value {r:g} mm is out of range; allowed: r >= {MIN_SPHERE_MM:g} mm", file=path, field=where + ".r"
            )
        for name, v in zip("xyzr", (x, y, z, r)):
            if abs(v) > MAX_SPHERE_MM:
                raise InputError(
                    f"value {v:g} mm is out of range; allowed: |{name}| <= {MAX_SPHERE_MM:g} mm",
                    file=path,
                    field=f"{where}.{name}",
                )
        spheres.append((x * 1e-3, y * 1e-3, z * 1e-3, r * 1e-3))
    if not spheres:
        raise InputError(
            "value [] has no spheres; allowed: 1 or more [x, y, z, r] rows", file=path, field="bean.spheres_mm"
        )
    density = _field(sec, "bean", "density", path)
    _range(path, "bean.density", density, MIN_DENSITY, None, unit=" kg/m3")
    _at_most(path, "bean.density", density, MAX_DENSITY, " kg/m3", "denser than any material")
    return Bean(spheres=tuple(spheres), density=density)


def _parse_wall(sec: Mapping, path: str) -> Wall:
    """[wall]: the tube and floor material."""
    wall = Wall(
        poisson=_field(sec, "wall", "poisson", path),
        shear_modulus=_field(sec, "wall", "shear_modulus", path),
        density=_field(sec, "wall", "density", path),
    )
    _range(path, "wall.poisson", wall.poisson, 0.0, 0.5, lo_open=True, hi_open=True)
    _range(path, "wall.density", wall.density, MIN_DENSITY, None, unit=" kg/m3")
    _at_most(path, "wall.density", wall.density, MAX_DENSITY, " kg/m3", "denser than any material")
    _range(
        path, "wall.youngs_modulus (from shear_modulus)", wall.youngs_modulus, YOUNGS_MODULUS_FLOOR, None, unit=" Pa"
    )
    _at_most(
        path,
        "wall.youngs_modulus (from shear_modulus)",
        wall.youngs_modulus,
        YOUNGS_MODULUS_CEILING,
        " Pa",
        "stiffer than any wall material",
    )
    return wall


def _parse_factors(sec: Mapping, path: str) -> tuple[Factor, ...]:
    """[factors]: every one of Table 2 must be present, in Table 2's order."""
    factors = []
    for name, (symbol, kind, desc) in FACTOR_TABLE.items():
        if name not in sec:
            raise InputError("missing required factor", file=path, field=f"factors.{name}")
        body = sec[name]
        vals = {}
        for key in ("default", "low", "high"):
            where = f"factors.{name}.{key}"
            if key not in body:
                raise InputError("missing required field", file=path, field=where)
            vals[key] = _typed(body[key], float, path, where)
            _check_factor_value(path, where, kind, vals[key])
        sym = body.get("symbol", symbol)
        if sym != symbol:
            raise InputError(
                f"value {sym!r} does not match the paper's symbol; allowed: {symbol!r}",
                file=path,
                field=f"factors.{name}.symbol",
            )
        if not vals["low"] < vals["high"]:
            raise InputError(
                f"low {vals['low']:g} must be below high {vals['high']:g}", file=path, field=f"factors.{name}"
            )
        factors.append(Factor(name=name, symbol=symbol, kind=kind, description=desc, **vals))
    return tuple(factors)


def _parse_contact(sec: Mapping, path: str) -> tuple[str, str, str]:
    """[contact]: (rolling_model, rolling_convention, rolling_lever)."""
    rolling_model = _field(sec, "contact", "rolling_model", path, DEFAULT_ROLLING_MODEL)
    if rolling_model not in ROLLING_MODELS:
        raise InputError(
            f"value {rolling_model!r} is not allowed; allowed: {', '.join(ROLLING_MODELS)}",
            file=path,
            field="contact.rolling_model",
        )
    rolling_convention = _field(sec, "contact", "rolling_convention", path, rolling.DEFAULT_CONVENTION)
    if rolling_convention not in rolling.CONVENTIONS:
        raise InputError(
            f"value {rolling_convention!r} is not allowed; allowed: {', '.join(rolling.CONVENTIONS)}",
            file=path,
            field="contact.rolling_convention",
        )
    rolling_lever = _field(sec, "contact", "rolling_lever", path, rolling.DEFAULT_LEVER)
    if rolling_lever not in rolling.LEVERS:
        raise InputError(
            f"value {rolling_lever!r} is not allowed; allowed: {', '.join(rolling.LEVERS)}",
            file=path,
            field="contact.rolling_lever",
        )
    return rolling_model, rolling_convention, rolling_lever


def _parse_lab_tube(sec: Mapping, path: str) -> tuple[float | None, float | None]:
    """[lab]'s tube: (tube_diameter, tube_height), None for those it does not give."""
    lab_d = _field(sec, "lab", "tube_diameter", path)
    lab_h = _field(sec, "lab", "tube_height", path)
    for where, v in (("lab.tube_diameter", lab_d), ("lab.tube_height", lab_h)):
        if v is not None:
            _range(path, where, v, 0.0, None, lo_open=True, unit=" m")
            _at_most(path, where, v, MAX_LENGTH, " m")
    return lab_d, lab_h


def _parse_geometry(sec: Mapping, path: str, bean: Bean, lab_tube: tuple[float | None, float | None]) -> Geometry:
    """[geometry]: the tube (its size from here, [lab] or a user mesh) and the floor."""
    lab_d, lab_h = lab_tube
    tube, floor_mesh, cyl_d, cyl_h = _user_meshes(sec, path, bean, lab_d)
    geometry = Geometry(
        cylinder_diameter=_tube_size(
            path, "geometry.cylinder_diameter", cyl_d, "inner diameter", "lab.tube_diameter", lab_d, sec
        ),
        cylinder_height=_tube_size(path, "geometry.cylinder_height", cyl_h, "height", "lab.tube_height", lab_h, sec),
        wall_segments=_field(sec, "geometry", "wall_segments", path, 48),
        wall_rings=_field(sec, "geometry", "wall_rings", path, 1),
        floor=_field(sec, "geometry", "floor", path, "mesh" if floor_mesh is not None else "plane"),
        floor_radius=_field(sec, "geometry", "floor_radius", path, 0.0),
        cylinder_mesh=tube,
        floor_mesh=floor_mesh,
    )
    if floor_mesh is not None and geometry.floor != "mesh":
        raise InputError(
            f"value {geometry.floor!r} with geometry.floor_mesh {floor_mesh.given!r}; allowed: "
            f'"mesh" (or leave geometry.floor out), or no floor_mesh',
            file=path,
            field="geometry.floor",
        )
    if geometry.floor not in ("plane", "mesh"):
        raise InputError(
            f"value {geometry.floor!r} is not allowed; allowed: plane, mesh", file=path, field="geometry.floor"
        )
    _range(path, "geometry.wall_segments", geometry.wall_segments, 8, 720)
    _range(path, "geometry.wall_rings", geometry.wall_rings, 1, 200)
    _range(path, "geometry.floor_radius", geometry.floor_radius, 0.0, None, unit=" m")
    _at_most(path, "geometry.floor_radius", geometry.floor_radius, MAX_LENGTH, " m")
    for where, v in (
        ("geometry.cylinder_diameter", geometry.cylinder_diameter),
        ("geometry.cylinder_height", geometry.cylinder_height),
    ):
        _at_most(path, where, v, MAX_LENGTH, " m")
    # insertion needs room for a whole bean inside the tube
    min_d = 2.0 * bean.length
    if geometry.cylinder_diameter < min_d:
        raise InputError(
            f"value {geometry.cylinder_diameter:g} m is smaller than the bean; allowed: >= {min_d:.4g} m "
            f"(twice the bean length {bean.length * 1e3:.3g} mm)",
            file=path,
            field="geometry.cylinder_diameter",
        )
    if geometry.cylinder_height < min_d:
        raise InputError(
            f"value {geometry.cylinder_height:g} m is out of range; allowed: >= {min_d:.4g} m",
            file=path,
            field="geometry.cylinder_height",
        )
    min_floor = (tube.outer_radius if tube is not None else 0.5 * geometry.cylinder_diameter) + bean.length
    if geometry.floor_radius and geometry.floor_radius < min_floor:
        raise InputError(
            f"value {geometry.floor_radius:g} m is smaller than the tube with a bean beside it; allowed: "
            f"0 (derived from the bean count) or >= {min_floor:.4g} m (the tube radius plus a bean length)",
            file=path,
            field="geometry.floor_radius",
        )
    return geometry


def _parse_lab_fill(sec: Mapping, path: str, bean: Bean) -> tuple[int | None, float | None]:
    """[lab]'s fill: (bean_count, fill_mass); a fill mass gives the bean count it makes."""
    lab_n = _field(sec, "lab", "bean_count", path)
    lab_mass = _field(sec, "lab", "fill_mass", path)
    if lab_n is not None and lab_mass is not None:
        raise InputError(
            "the fill is given twice; allowed: lab.bean_count or lab.fill_mass, not both",
            file=path,
            field="lab.fill_mass",
        )
    if lab_mass is not None:
        _range(path, "lab.fill_mass", lab_mass, 0.0, None, lo_open=True, unit=" kg")
        bean_mass = bean.density * bean.volume_estimate
        beans = lab_mass / bean_mass if bean_mass > 0 else math.inf
        if not 0.5 <= beans <= 1_000_000:  # also catches an overflow to inf
            raise InputError(
                f"value {lab_mass:g} kg is about {beans:.3g} beans of {bean_mass * 1e3:.3g} g; "
                f"allowed: a fill of 1..1e+06 beans",
                file=path,
                field="lab.fill_mass",
            )
        lab_n = max(1, int(round(beans)))
    return lab_n, lab_mass


def _parse_process(
    sec: Mapping, path: str, bean: Bean, geometry: Geometry, lab_fill: tuple[int | None, float | None]
) -> Process:
    """[process]: the fill (its bean count from here or [lab]), the lift and the stop."""
    lab_n, lab_mass = lab_fill
    process = Process(
        bean_count=_agree(
            path,
            "process.bean_count",
            _field(sec, "process", "bean_count", path),
            "lab.fill_mass" if lab_mass is not None else "lab.bean_count",
            lab_n,
        ),
        lift_speed=_field(sec, "process", "lift_speed", path),
        ke_threshold=_field(sec, "process", "ke_threshold", path),
        hold_time=_field(sec, "process", "hold_time", path, 0.1),
        check_interval=_field(sec, "process", "check_interval", path, 0.05),
        max_time=_field(sec, "process", "max_time", path),
        clearance=_field(sec, "process", "clearance", path, 0.005),
        settle_ke_threshold=_field(sec, "process", "settle_ke_threshold", path, 1e-5),
        fill_max_time=_field(sec, "process", "fill_max_time", path, 3.0),
        settle_max_time=_field(sec, "process", "settle_max_time", path, 2.0),
        measurement_moment=_field(sec, "process", "measurement_moment", path, None),
    )
    _range(path, "process.bean_count", process.bean_count, 1, 1_000_000)
    _range(path, "process.lift_speed", process.lift_speed, 0.0, 10.0, lo_open=True, unit=" m/s")
    _range(path, "process.ke_threshold", process.ke_threshold, 0.0, None, lo_open=True, unit=" J")
    _range(path, "process.settle_ke_threshold", process.settle_ke_threshold, 0.0, None, lo_open=True, unit=" J")
    _range(path, "process.check_interval", process.check_interval, 0.0, None, lo_open=True, unit=" s")
    _range(path, "process.hold_time", process.hold_time, 0.0, None, unit=" s")
    _range(path, "process.max_time", process.max_time, 0.0, None, lo_open=True, unit=" s")
    _range(path, "process.clearance", process.clearance, 0.0, None, unit=" m")
    _range(path, "process.fill_max_time", process.fill_max_time, 0.0, None, lo_open=True, unit=" s")
    _range(path, "process.settle_max_time", process.settle_max_time, 0.0, None, unit=" s")
    for name in ("ke_threshold", "settle_ke_threshold"):
        _at_most(path, f"process.{name}", getattr(process, name), 1e6, " J", "no bean pile holds that much energy")
    _at_most(path, "process.clearance", process.clearance, MAX_LENGTH, " m")
    for name in ("check_interval", "hold_time", "max_time", "fill_max_time", "settle_max_time"):
        _at_most(path, f"process.{name}", getattr(process, name), MAX_SIM_TIME, " s", "more than a simulated day")
    if process.measurement_moment is not None:
        _range(
            path,
            "process.measurement_moment",
            process.measurement_moment,
            0.0,
            process.max_time,
            lo_open=True,
            unit=" s",
        )
    fill_height = _fill_height(bean, process, geometry)
    if fill_height > geometry.cylinder_height:
        raise InputError(
            f"value {process.bean_count} beans needs a fill of about {fill_height * 1e3:.0f} mm; allowed: a "
            f"count that fits the {geometry.cylinder_height * 1e3:.0f} mm cylinder",
            file=path,
            field="process.bean_count",
        )
    return process


def _fill_height(bean: Bean, process: Process, geometry: Geometry) -> float:
    """The fill's height in the tube at FILL_PACKING, m."""
    return (
        process.bean_count * bean.volume_estimate / (FILL_PACKING * math.pi * (0.5 * geometry.cylinder_diameter) ** 2)
    )


def _parse_numerics(sec: Mapping, path: str) -> Numerics:
    """[numerics]: time step, skin and output intervals (checked against the process by _check_timing)."""
    numerics = Numerics(
        timestep_fraction=_field(sec, "numerics", "timestep_fraction", path, 0.14),
        skin=_field(sec, "numerics", "skin", path, 0.002),
        dump_interval=_field(sec, "numerics", "dump_interval", path, 0.0),
        ke_log_interval=_field(sec, "numerics", "ke_log_interval", path, 0.01),
    )
    _range(path, "numerics.timestep_fraction", numerics.timestep_fraction, 0.0, 1.0, lo_open=True)
    _range(path, "numerics.skin", numerics.skin, 0.0, None, lo_open=True, unit=" m")
    _range(path, "numerics.dump_interval", numerics.dump_interval, 0.0, None, unit=" s")
    _range(path, "numerics.ke_log_interval", numerics.ke_log_interval, 0.0, None, lo_open=True, unit=" s")
    _at_most(path, "numerics.skin", numerics.skin, MAX_LENGTH, " m")
    for name in ("dump_interval", "ke_log_interval"):
        _at_most(path, f"numerics.{name}", getattr(numerics, name), MAX_SIM_TIME, " s", "more than a simulated day")
    return numerics


def _parse_run(sec: Mapping, path: str) -> Run:
    """[run]: repeats, ranks, timeout, the statistics' alpha and the stated noise."""
    run = Run(
        repeats=_field(sec, "run", "repeats", path, 3),
        mpi_ranks=_field(sec, "run", "mpi_ranks", path, 1),
        timeout=_field(sec, "run", "timeout", path, 3600.0),
        alpha=_field(sec, "run", "alpha", path, 0.05),
        noise_sd=_field(sec, "run", "noise_sd", path, None),
    )
    _range(path, "run.repeats", run.repeats, 1, MAX_REPEATS)
    _range(path, "run.mpi_ranks", run.mpi_ranks, 1, MAX_MPI_RANKS)
    _range(path, "run.timeout", run.timeout, MIN_TIMEOUT, None, unit=" s")  # as --timeout
    _at_most(path, "run.timeout", run.timeout, MAX_TIMEOUT, " s", "more than 100 days of wall clock")
    _range(path, "run.alpha", run.alpha, 0.0, 1.0, lo_open=True, hi_open=True)
    if run.noise_sd is not None:
        _range(path, "run.noise_sd", run.noise_sd, 0.0, 90.0, lo_open=True, hi_open=True, unit=" deg")
    return run


def _parse_lab(
    sec: Mapping,
    path: str,
    bean: Bean,
    lab_tube: tuple[float | None, float | None],
    lab_fill: tuple[int | None, float | None],
) -> Lab:
    """[lab]: the readings, their measurand and source; the tube and fill as _parse_lab_tube and
    _parse_lab_fill read them."""

    def angle_ok(where: str, a: float) -> None:
        _range(path, where, a, 0.0, 90.0, lo_open=True, hi_open=True, unit=" deg")

    angles, mean = _lab_readings(sec, path, "repose_angles", "repose_angle_mean", angle_ok)
    measurand = _field(sec, "lab", "measurand", path, DEFAULT_MEASURAND)
    if measurand not in MEASURANDS:
        raise InputError(
            f"value {shown(measurand)} is not allowed; allowed: "
            + ", ".join(f"{k!r} ({v})" for k, v in MEASURANDS.items()),
            file=path,
            field="lab.measurand",
        )
    source = _field(sec, "lab", "readings_source", path, "measured")
    if source not in READINGS_SOURCES:
        raise InputError(
            f"value {shown(source)} is not allowed; allowed: {', '.join(map(repr, READINGS_SOURCES))}",
            file=path,
            field="lab.readings_source",
        )
    _no_readings_with_a_published_mean(path, source, "repose_angles", "repose_angle_mean", angles)
    densities, bulk_mean = _lab_readings(
        sec, path, "bulk_densities", "bulk_density_mean", lambda where, v: _bulk_density(path, where, v, bean)
    )
    _no_readings_with_a_published_mean(path, source, "bulk_densities", "bulk_density_mean", densities)

    def rate_ok(where: str, v: float) -> None:
        lo, hi = MASS_FLOW_RATE_ALLOWED
        _range(path, where, v, lo, hi, lo_open=True, hi_open=True, unit=" kg/s")

    rates, rate_mean = _lab_readings(sec, path, "mass_flow_rates", "mass_flow_rate_mean", rate_ok)
    _no_readings_with_a_published_mean(path, source, "mass_flow_rates", "mass_flow_rate_mean", rates)

    def dynamic_ok(where: str, a: float) -> None:
        lo, hi = DYNAMIC_ANGLE_ALLOWED
        _range(path, where, a, lo, hi, lo_open=True, hi_open=True, unit=" deg")

    dynamic, dynamic_mean = _lab_readings(sec, path, "dynamic_angles", "dynamic_angle_mean", dynamic_ok)
    _no_readings_with_a_published_mean(path, source, "dynamic_angles", "dynamic_angle_mean", dynamic)
    if source == "published-mean" and all(math.isnan(m) for m in (mean, bulk_mean, rate_mean, dynamic_mean)):
        # a published mean of any response will do: a hopper's or a drum's case need not have an angle
        raise InputError(
            "readings_source 'published-mean' without a mean; allowed: lab.repose_angle_mean in (0, 90) deg, or "
            "another response's: lab.bulk_density_mean, lab.mass_flow_rate_mean, lab.dynamic_angle_mean",
            file=path,
            field="lab.repose_angle_mean",
        )
    (lab_d, lab_h), (lab_n, lab_mass) = lab_tube, lab_fill
    return Lab(
        repose_angles=tuple(angles),
        repose_angle_mean=mean,
        bulk_densities=tuple(densities),
        bulk_density_mean=bulk_mean,
        mass_flow_rates=tuple(rates),
        mass_flow_rate_mean=rate_mean,
        dynamic_angles=tuple(dynamic),
        dynamic_angle_mean=dynamic_mean,
        measurand=measurand,
        readings_source=source,
        tube_stated=lab_d is not None and lab_h is not None,
        fill_stated=lab_n is not None,
        fill_mass=lab_mass,
    )


def _parse_case_name(sec: Mapping, path: str) -> str:
    """[case] name: it names the jobs' decks (its description is read with the Case)."""
    name = _field(sec, "case", "name", path)
    if not name.strip() or len(name) > 200 or not name.isprintable():
        why = "empty" if not name.strip() else "too long" if len(name) > 200 else "not one printable line"
        raise InputError(
            f"value {name[:40]!r} is {why}; allowed: a name of 1..200 printable characters on one line "
            f"(it names the jobs' decks)",
            file=path,
            field="case.name",
        )
    return name


def _experiment(sec: Mapping, path: str) -> tuple[str, Mapping[str, Any]]:
    """[experiment]: its kind (default the raising cylinder) and the fields its own parser accepts."""
    from . import experiments

    kind = _field(sec, "experiment", "kind", path, experiments.DEFAULT_KIND)
    exp = experiments.get(kind, file=path, field="experiment.kind")
    options = {k: v for k, v in sec.items() if k != "kind"}
    return kind, MappingProxyType(dict(exp.parse_options(options, path)))


def _lab_readings(sec: Mapping, path: str, field: str, mean_field: str, check) -> tuple[list[float], float]:
    """A response's lab readings ([lab] ``field``, each checked by ``check(where, value)``) and their mean
    ([lab] ``mean_field`` when given, checked the same way; else the readings' mean; NaN without either)."""
    readings = []
    for i, v in enumerate(_field(sec, "lab", field, path, [])):
        v = _typed(v, float, path, f"lab.{field}[{i}]")
        check(f"lab.{field}[{i}]", v)
        readings.append(v)
    mean = _field(sec, "lab", mean_field, path, None)
    if mean is None:
        return readings, sum(readings) / len(readings) if readings else float("nan")
    check(f"lab.{mean_field}", mean)
    return readings, mean


def _no_readings_with_a_published_mean(path: str, source: str, field: str, mean_field: str, readings) -> None:
    if source == "published-mean" and readings:
        raise InputError(
            f"{len(readings)} readings given with readings_source 'published-mean'; allowed: no lab.{field} "
            f"(only lab.{mean_field}), or readings_source 'measured' or 'illustrative'",
            file=path,
            field=f"lab.{field}",
        )


def _bulk_density(path: str, where: str, value: float, bean: Bean) -> float:
    """A lab bulk density, kg/m3: positive and below the beans' own density (a fill has voids)."""
    if not (math.isfinite(value) and 0.0 < value < bean.density):
        raise InputError(
            f"value {shown(value)} out of range; allowed: (0, {bean.density:g}) kg/m3, below the beans' density "
            f"bean.density (the fill's voids)",
            file=path,
            field=where,
        )
    return value


def _user_meshes(sec: Mapping, path: str, bean: Bean, lab_d: float | None):
    """(tube, floor, the tube's inner diameter, its height): the meshes [geometry] ``sec`` names, read
    and checked (a floor without a tube mesh against the tube of [geometry] or [lab], ``lab_d``); None
    for those it does not name."""
    scale = _field(sec, "geometry", "mesh_scale", path, 1.0)
    _range(path, "geometry.mesh_scale", scale, 0.0, 1e3, lo_open=True)
    tol = 0.5 * min(s[3] for s in bean.spheres)  # a gap under half a sphere holds the beans
    tube = floor = None
    d = h = None
    given = _field(sec, "geometry", "cylinder_mesh", path)
    if given is not None:
        tube = usermesh.read_mesh(given, case_file=path, where="geometry.cylinder_mesh", scale=scale)
        usermesh.check_tube(
            tube, case_file=path, where="geometry.cylinder_mesh", min_diameter=2.0 * bean.length, tolerance=tol
        )
        d, h = 2.0 * tube.inner_radius, float(tube.bounds[1][2])
        for what, v in (("inner diameter", d), ("height", h), ("outer radius", tube.outer_radius)):
            if v > MAX_LENGTH:
                raise InputError(
                    f"value {given!r}: its {what} is {v:.4g} m (far beyond any raising-cylinder test); "
                    f"allowed: <= {MAX_LENGTH:g} m (geometry.mesh_scale is metres per mesh unit, "
                    f"0.001 for mm)",
                    file=path,
                    field="geometry.cylinder_mesh",
                )
    given = _field(sec, "geometry", "floor_mesh", path)
    if given is not None:
        floor = usermesh.read_mesh(given, case_file=path, where="geometry.floor_mesh", scale=scale)
        d_tube = d if d is not None else _field(sec, "geometry", "cylinder_diameter", path) or lab_d or 0.0
        r_out = tube.outer_radius if tube is not None else 0.5 * d_tube
        usermesh.check_floor(
            floor,
            case_file=path,
            where="geometry.floor_mesh",
            cover_radius=r_out + bean.length,
            tolerance=tol,
            depth=bean.length,
        )
        if max(abs(float(v)) for v in (*floor.bounds[0][:2], *floor.bounds[1][:2])) > MAX_LENGTH:
            raise InputError(
                f"value {given!r}: reaches beyond {MAX_LENGTH:g} m from the axis; allowed: a floor "
                f"within {MAX_LENGTH:g} m (geometry.mesh_scale is metres per mesh unit, 0.001 for mm)",
                file=path,
                field="geometry.floor_mesh",
            )
    return tube, floor, d, h


def _tube_size(path: str, where: str, from_mesh: float | None, what: str, lab_where: str, lab_value, sec: Mapping):
    """The tube's diameter or height: from [geometry] and/or [lab]; with geometry.cylinder_mesh the
    mesh's, which those, if given, must match to 1 % (a CAD tube is rarely exact to the digit)."""
    given = _field(sec, "geometry", where.split(".")[1], path)
    if from_mesh is None:
        return _agree(path, where, given, lab_where, lab_value)
    for field_, v in ((where, given), (lab_where, lab_value)):
        if v is not None and not math.isclose(v, from_mesh, rel_tol=0.01):
            raise InputError(
                f"value {v:g} m differs from the {what} of geometry.cylinder_mesh ({from_mesh:.4g} m); "
                f"allowed: the mesh's value (to 1 %), or leave {field_} out",
                file=path,
                field=field_,
            )
    return from_mesh


def _check_timing(path: str, bean: Bean, factors, process: Process, numerics: Numerics, fill_height: float) -> None:
    """What the deck makes of the case's times, before anything runs (each field is in range on its
    own; together they may describe no run): the time step over the levels of A and B (they set the
    Rayleigh time); the run within limits.MAX_ENGINE_STEPS steps; every simulated duration and
    interval at least one step; at most limits.MAX_DUMPS dumps; a lift that raises the tube above
    the fill by process.max_time (and by a fixed measurement moment)."""
    by = {f.name: f for f in factors}
    nu, e = by["poisson_bean"], by["youngs_modulus_bean"]
    dts = [
        numerics.timestep_fraction * rayleigh_time(bean, a, b)
        for a in (nu.low, nu.default, nu.high)
        for b in (e.low, e.default, e.high)
    ]
    dt_min, dt_max = min(dts), max(dts)
    n = process.max_time / dt_min if dt_min > 0 else math.inf
    if not n <= MAX_ENGINE_STEPS:
        raise InputError(
            f"value {numerics.timestep_fraction:g} makes a time step of {dt_min:.3g} s: process.max_time "
            f"{process.max_time:g} s is {n:.3g} steps; allowed: at most {MAX_ENGINE_STEPS:g} steps (a "
            f"larger timestep_fraction, larger spheres, denser or softer beans, or a shorter max_time)",
            file=path,
            field="numerics.timestep_fraction",
        )
    spans = [
        ("process.max_time", process.max_time),
        ("process.fill_max_time", process.fill_max_time),
        ("process.check_interval", process.check_interval),
        ("numerics.ke_log_interval", numerics.ke_log_interval),
        ("process.measurement_moment", process.measurement_moment),
        ("numerics.dump_interval", numerics.dump_interval or None),
    ]
    for where, seconds in spans:
        if seconds is not None and seconds < dt_max:
            raise InputError(
                f"value {seconds:g} s is shorter than one time step ({dt_max:.3g} s); allowed: >= {dt_max:.3g} s",
                file=path,
                field=where,
            )
    if numerics.dump_interval and process.max_time / numerics.dump_interval > MAX_DUMPS:
        raise InputError(
            f"value {numerics.dump_interval:g} s is {process.max_time / numerics.dump_interval:.3g} dumps "
            f"in process.max_time {process.max_time:g} s; allowed: 0 (final dump only) or >= "
            f"{process.max_time / MAX_DUMPS:.3g} s (at most {MAX_DUMPS} dumps, a file each)",
            file=path,
            field="numerics.dump_interval",
        )
    # The tube need not rise above the fill: beans flow out beneath it, and the pile left is far lower
    # (cases/rkb.toml: a 126 mm fill, the tube clear of a 38 mm pile after ~60 mm of lift). Whether it
    # cleared the pile is checked on the run (jobs.analyse: cylinder_gap); refused here is only a lift
    # under one bean length, beneath which no bean can leave.
    v, gap = process.lift_speed, bean.length
    if v * process.max_time < gap:
        raise InputError(
            f"value {v:g} m/s lifts the tube {v * process.max_time * 1e3:.3g} mm in process.max_time = "
            f"{process.max_time:g} s, less than one bean length ({gap * 1e3:.3g} mm): no bean can leave "
            f"it; allowed: >= {gap / process.max_time:.3g} m/s, or a longer max_time",
            file=path,
            field="process.lift_speed",
        )
    moment = process.measurement_moment
    if moment is not None and v * moment < gap:
        raise InputError(
            f"value {moment:g} s: at process.lift_speed {v:g} m/s the tube has risen "
            f"{v * moment * 1e3:.3g} mm by then, less than one bean length ({gap * 1e3:.3g} mm), so no "
            f"bean has left it; allowed: >= {gap / v:.3g} s",
            file=path,
            field="process.measurement_moment",
        )


def case_summary(case: Case) -> dict[str, Any]:
    """Plain data for `rkbcal check`."""
    point = case.defaults()
    return {
        "name": case.name,
        "bean_count": case.process.bean_count,
        "spheres_per_bean": len(case.bean.spheres),
        "bean_length_mm": round(case.bean.length * 1e3, 3),
        "bean_volume_mm3": round(case.bean.volume_estimate * 1e9, 1),
        "rayleigh_time_s": case.rayleigh_time(point),
        "timestep_s": case.timestep(point),
        "timestep_fraction": case.numerics.timestep_fraction,
        "lab_setup": lab_setup_line(case),
        "target": target_line(case),
        "experiment": case.experiment,
        "responses": response_lines(case),
        "rolling_model": case.rolling_model,
        "rolling_convention": case.rolling_convention,
        "rolling_lever": case.rolling_lever,
        "rolling_scale": case.rolling_scale.to_dict(),
        "factors": {f.symbol: {key: getattr(f, key) for key in SUMMARY_FACTOR_FIELDS} for f in case.factors},
    }


def response_lines(case: Case) -> list[str]:
    """One line per response of the case's experiment: its unit and the lab's mean of it, the stages' target."""
    from . import experiments

    out = []
    for r in experiments.of(case).responses:
        mean, n = case.lab.mean(r.name), len(case.lab.readings(r.name))
        given = f"{n} readings" if n else "a mean, no readings"
        lab = f"lab mean {mean:g} {r.unit} ({given})" if math.isfinite(mean) else "no lab reading: not a target"
        out.append(f"{r.name} ({r.title}, {r.unit}): {lab}")
    return out


def target_line(case: Case) -> str:
    """The angle every stage targets, by which measurand, from what: `check` and the stages' headers."""
    lab = case.lab
    n = len(lab.repose_angles)
    source = f"{n} {lab.readings_label}" if n else lab.readings_label
    mean = f"{lab.repose_angle_mean:g} deg" if not math.isnan(lab.repose_angle_mean) else "none (no lab angle)"
    return f"{mean}, {lab.measurand_label} (lab.measurand {lab.measurand!r}); from {source}"


def lab_setup_line(case: Case) -> str:
    """What the tube and fill stand for: the lab's stated set-up, or rkbcal's defaults."""
    g, n = case.geometry, case.process.bean_count
    tube = f"tube {g.cylinder_diameter * 1e3:.4g} x {g.cylinder_height * 1e3:.4g} mm"
    fill = f"{n} beans" + (f" ({case.lab.fill_mass * 1e3:.4g} g)" if case.lab.fill_mass is not None else "")
    if case.lab.setup_stated:
        return f"{tube}, {fill}: the lab's set-up ([lab])"
    missing = " and ".join(w for w, ok in (("tube", case.lab.tube_stated), ("fill", case.lab.fill_stated)) if not ok)
    return (
        f"{tube}, {fill}: the lab's {missing} not stated, so these are defaults; the angle depends on "
        f"them (docs/instrument.md): state lab.tube_diameter, lab.tube_height and lab.bean_count or "
        f"lab.fill_mass"
    )
