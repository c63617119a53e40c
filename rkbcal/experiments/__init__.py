"""Experiments: the lab tests rkbcal simulates, each a plug-in behind one narrow interface.

ASE's ``FileIOCalculator`` is the model. An experiment writes the input of one run for a design point
and seed (its deck and the files the deck reads), the backend executes the engine, and the experiment
reads the run's results back: a status and its named responses, each with its value, unit, quality and
the version of the estimator that read it. Everything around that (job directories and their hashes,
the runner, the backends, the stages and the statistics) is the same for every experiment.

An experiment declares:

* ``kind``: the name a case gives in ``[experiment] kind`` (a case without it is ``rcm``);
* ``deck_name``: the file the engine reads;
* ``responses``: what it measures (:class:`Response`), the first one the stages' default;
* ``statuses``: the run statuses of its own, beside the engine's ``ok``, ``failed`` and ``timeout``;
* :meth:`Experiment.write_input`, :meth:`Experiment.read_results`;
* :meth:`Experiment.stand_in`: what the synthetic test backend (``rkbcal.testing``) writes for a run
  whose outcome a test prescribes, so the stages can be tested without the engine.

A new experiment is one module, its template and its tests: subclass :class:`Experiment`, and either
add it to :data:`BUILTIN` or ship it as a plug-in, an installed package with an entry point in the group
``rkbcal.experiments`` (docs/experiments.md).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, ClassVar

from ..errors import InputError

if TYPE_CHECKING:
    from ..case import Case

DEFAULT_KIND = "rcm"
# the engine's own statuses, the same for every experiment
ENGINE_STATUSES: Mapping[str, str] = MappingProxyType(
    {
        "ok": "the run finished and its responses were read",
        "failed": "the engine failed (an ERROR line, a non-zero exit code or no end marker)",
        "timeout": "the run hit its wall-clock limit",
    }
)


@dataclass(frozen=True)
class Response:
    """One measured quantity of an experiment.

    ``readings``: the names of the ways one run's value can be read, when there are several (the repose
    angle's measurands); the case chooses one. Empty: a response with one value.

    ``allowed``: the open interval (lo, hi), in ``unit``, a value of the response must lie in to be taken
    as one: a --results table's cells of it (run.workdir.read_results) are refused outside it, in one line
    naming the interval, and so are ``rkbcal lab``'s bulk density readings (rkbcal.lab). The experiment
    declares it from the physics (an angle of repose is in (0, 90) deg); the default, (-inf, inf), takes
    any finite number.

    ``before_process``: why the experiment's process settings (the raising cylinder's lift speed and
    measurement moment, which ``rkbcal study`` varies) cannot change the response, when it is read before
    them; empty for a response read after them."""

    name: str  # a column name: lower case, digits and underscores
    unit: str  # SI, as printed ("deg", "kg/m^3")
    title: str  # in words, for the report
    estimator_version: str
    readings: tuple[str, ...] = ()
    allowed: tuple[float, float] = (-math.inf, math.inf)  # open interval, in ``unit``
    before_process: str = ""


@dataclass(frozen=True)
class RunInput:
    """What an experiment writes for one run: the files (name -> text, the deck among them) and what
    the job stands for beyond the generic fields, as plain JSON data (params.json)."""

    files: dict[str, str]
    params: dict[str, Any] = field(default_factory=dict)


class Experiment:
    """The interface; see the module docstring. Subclasses set the class attributes and the methods."""

    kind: ClassVar[str]
    title: ClassVar[str]
    deck_name: ClassVar[str]
    responses: ClassVar[tuple[Response, ...]]
    statuses: ClassVar[Mapping[str, str]] = MappingProxyType({})
    end_marker: ClassVar[str] = ""  # the log marker (engine.parse_log) a finished deck prints last

    # ------------------------------------------------------------------ the case
    def parse_options(self, options: Mapping[str, Any], path: str) -> Mapping[str, Any]:
        """Check the fields of the case's [experiment] section beside ``kind`` (one line per error, as
        rkbcal.case does) and return them parsed. By default an experiment has none."""
        for key in options:
            raise InputError("unknown field; allowed: kind", file=path, field=f"experiment.{key}")
        return {}

    # ------------------------------------------------------------------ write the input
    def write_input(self, case: Case, point: Mapping[str, float], seed: int) -> RunInput:
        raise NotImplementedError

    def identity_text(self, name: str, text: str) -> str:
        """A file as its job's identity (the hash) sees it: by default all of it."""
        return text

    # ------------------------------------------------------------------ read the results
    def blank_record(self, case: Case) -> dict[str, Any]:
        """The experiment's fields of result.json before anything is read (a failed run keeps these)."""
        return {"responses": {}}

    def read_results(self, path: Path, case: Case, info: Any, record: dict[str, Any]) -> None:
        """Fill ``record`` (from :meth:`blank_record`, plus the engine's fields) from the finished run in
        ``path``, whose parsed log is ``info`` (run.engine.LogInfo: markers, errors, version): its responses
        and detail; set ``status`` and ``message`` when the run is not usable.
        Never raises for a bad run: a status says what went wrong."""
        raise NotImplementedError

    def flat_view(self, record: dict[str, Any]) -> dict[str, Any]:
        """The record as the readers see it (run.jobs.flat_view): by default as written."""
        return record

    def check_outputs(self, path: Path) -> None:
        """Raise (OSError, ValueError or InputError) if the run in ``path`` cannot be read again."""

    def apparatus_lines(self, case: Case) -> list[str]:
        """What ``rkbcal check`` prints of the apparatus (the raising cylinder's tube, fill and lift; the
        hopper's or the drum's sizes). Empty: check prints nothing of it."""
        return []

    def estimator_versions(self) -> dict[str, str]:
        return {r.name: r.estimator_version for r in self.responses}

    # ------------------------------------------------------------------ the synthetic stand-in
    def stand_in(
        self, job_dir: Path, outcome: Any, params: Mapping[str, Any], *, version: str, pile_beans: int | None
    ) -> None:
        """Write what a run of ``outcome`` (rkbcal.testing.Outcome) leaves in ``job_dir``: the log (with
        ``version`` as the engine's) and the outputs :meth:`read_results` reads. ``pile_beans``: the synthetic
        backend's size hint for an experiment whose outputs are particles (None: the case's)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ lookups
    @property
    def first_response(self) -> Response:
        return self.responses[0]

    def response(self, name: str | None, *, file: str | None = None, field: str = "--response") -> Response:
        """The response called ``name`` (None: the first), or one line naming the allowed ones."""
        if name is None:
            return self.first_response
        for r in self.responses:
            if r.name == name:
                return r
        raise InputError(
            f"value {name!r} is not a response of the {self.kind} experiment; allowed: "
            + ", ".join(r.name for r in self.responses),
            file=file,
            field=field,
        )

    def all_statuses(self) -> dict[str, str]:
        return {**ENGINE_STATUSES, **self.statuses}


def parse_fields(
    options: Mapping[str, Any],
    fields: Mapping[str, tuple[type, Any, float, float, str]],
    path: str,
    *,
    closed_low: frozenset[str] = frozenset(),
) -> dict[str, Any]:
    """An experiment's [experiment] fields checked against its table, one line per error (as rkbcal.case).

    ``fields``: name -> (int or float, default (None: required), lo, hi, unit as printed). An int lies in
    lo..hi; a float in (lo, hi], or [lo, hi] for a name in ``closed_low``. Unknown names are refused."""
    for key in options:
        if key not in fields:
            raise InputError(f"unknown field; allowed: kind, {', '.join(fields)}", file=path, field=f"experiment.{key}")
    out: dict[str, Any] = {}
    for key, (ftype, default, lo, hi, unit) in fields.items():
        where = f"experiment.{key}"
        value = options.get(key, default)
        if value is None:
            raise InputError("missing required field", file=path, field=where)
        if ftype is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise InputError(f"value {value!r} has the wrong type; allowed: an integer", file=path, field=where)
            if not lo <= value <= hi:
                raise InputError(f"value {value} out of range; allowed: {lo:g}..{hi:g}", file=path, field=where)
        else:
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise InputError(
                    f"value {value!r} has the wrong type; allowed: a finite number", file=path, field=where
                )
            value = float(value)
            closed = key in closed_low
            if not ((value >= lo if closed else value > lo) and value <= hi):
                raise InputError(
                    f"value {value:g}{unit} out of range; allowed: {'[' if closed else '('}{lo:g}, {hi:g}]{unit}",
                    file=path,
                    field=where,
                )
        out[key] = value
    return out


def finite_or_none(v: Any) -> float | None:
    """A record's number: ``v`` as a float when it is a finite one, else None (JSON has no NaN)."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def stand_in_log(version: str, total_spheres: int, status: str, markers: list[str]) -> list[str]:
    """The head of a synthetic engine's log.liggghts (Experiment.stand_in): the banner, a thermo block, the
    fill's and the settling's markers, then the experiment's own ``markers``; an ERROR line for ``failed``."""
    lines = [
        f"LIGGGHTS (Version {version}, synthetic engine rkbcal.testing)",
        "Step Atoms KinEng ts[1] ",
        f"       0 {total_spheres} 0 0.12 ",
        f"    1000 {total_spheres} 1.2e-3 0.14 ",
        "Loop time of 0.01 on 1 procs for 1000 steps",
        f"RKBCAL inserted_spheres {total_spheres}",
        "RKBCAL fill_end_time 0.5",
        f"RKBCAL settled {0 if status == 'not_settled' else 1}",
        "RKBCAL settle_ke 5e-7",
        *markers,
    ]
    if status == "failed":
        lines.append("ERROR: synthetic failure (rkbcal.testing)")
    return lines


def run_params(case: Case, point: Mapping[str, float], shared: Any, own: Mapping[str, Any]) -> dict[str, Any]:
    """An experiment's params.json fields for one run: what every experiment records (the seeds' primes, the
    time step, the bean, the contact model, rkbcal's version; ``shared`` the run's run.deck.DeckParams) and
    its ``own`` fields."""
    from .. import __version__

    return {
        "seed_primes": [shared.seed_template, shared.seed_distribution, shared.seed_insert],
        "timestep": shared.timestep,
        "rayleigh_time": case.rayleigh_time(case.point(point)),
        "bean_count": case.process.bean_count,
        "bean_density": case.bean.density,
        "spheres_per_bean": len(case.bean.spheres),
        **own,
        "settle_ke_threshold": case.process.settle_ke_threshold,
        "rolling_model": case.rolling_model,
        "rolling_convention": case.rolling_convention,
        "rolling_lever": case.rolling_lever,
        "rkbcal_version": __version__,
    }


def fill_markers(case: Case, markers: Mapping[str, Any]) -> tuple[float | None, int | None, bool | None]:
    """What a deck that fills and settles (the hopper's, the drum's) logged of it: the spheres inserted, the
    beans they make, and whether the fill settled (None each where the log has no marker)."""
    spheres = markers.get("inserted_spheres")
    spheres = spheres if isinstance(spheres, float) else None
    beans = int(spheres // len(case.bean.spheres)) if spheres is not None else None
    settled = bool(markers["settled"]) if isinstance(markers.get("settled"), float) else None
    return spheres, beans, settled


def not_settled_message(case: Case, markers: Mapping[str, Any]) -> str:
    """Why a fill's status is ``not_settled``, in the case's own settling fields."""
    return (
        f"kinetic energy {markers.get('settle_ke')} J not below process.settle_ke_threshold "
        f"{case.process.settle_ke_threshold} J by settle_max_time {case.process.settle_max_time} s"
    )


# The experiments rkbcal ships, kind -> "module:class". Another is a plug-in: an installed package that
# declares an entry point in this group, ``<kind> = "package.module:Class"`` (docs/experiments.md). A case
# only names a kind; it can never make rkbcal import a module that is not installed as one of these.
BUILTIN: Mapping[str, str] = MappingProxyType(
    {
        "rcm": "rkbcal.experiments.rcm:RaisingCylinder",
        "hopper": "rkbcal.experiments.hopper:Hopper",
        "drum": "rkbcal.experiments.drum:Drum",
    }
)
ENTRY_POINT_GROUP = "rkbcal.experiments"


def _load(target: str) -> Experiment:
    import importlib

    module, _, attr = target.partition(":")
    cls = getattr(importlib.import_module(module), attr)
    exp = cls()
    if not isinstance(exp, Experiment) or getattr(exp, "kind", None) is None:
        raise TypeError(f"{target} is not an rkbcal.experiments.Experiment")
    return exp


def _plugins() -> dict[str, Any]:
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name not in BUILTIN}


def kinds() -> tuple[str, ...]:
    """Every experiment a case can name: the built-in ones, then the installed plug-ins."""
    return (*BUILTIN, *sorted(_plugins()))


def get(kind: str, *, file: str | None = None, field: str = "experiment.kind") -> Experiment:
    """The experiment ``kind`` (built in or an installed plug-in), or one line naming the allowed kinds."""
    if isinstance(kind, str) and kind in BUILTIN:
        return _load(BUILTIN[kind])
    plugin = _plugins().get(kind) if isinstance(kind, str) else None
    if plugin is None:
        raise InputError(
            f"value {kind!r} is not a known experiment; allowed: {', '.join(kinds())}", file=file, field=field
        )
    exp = plugin.load()()
    if not isinstance(exp, Experiment) or exp.kind != kind:
        raise InputError(
            f"the plug-in {plugin.value} is not an rkbcal experiment of kind {kind!r}; allowed: a subclass of "
            f"rkbcal.experiments.Experiment whose kind is its entry point's name",
            file=file,
            field=field,
        )
    return exp


def of(case: Case) -> Experiment:
    """The experiment a case simulates."""
    return get(case.experiment, file=case.path)


def of_record(record: Mapping[str, Any]) -> Experiment:
    """The experiment of a job's params.json or result.json (records from before the field: rcm)."""
    return get(str(record.get("experiment") or DEFAULT_KIND))


def response_row(result: Mapping[str, Any], measurands: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The flat columns of a record's responses (``<name>`` and ``<name>_quality``), as runs.csv holds them.

    ``measurands``: for a response with several readings, which one the case reads (name -> reading)."""
    out: dict[str, Any] = {}
    found = result.get("responses")
    for name, rec in (found if isinstance(found, dict) else {}).items():
        if not isinstance(rec, dict):
            continue
        value = rec.get("value")
        if "readings" in rec and measurands and name in measurands:
            value = (rec.get("readings") or {}).get(measurands[name])
        out[name] = value if isinstance(value, (int, float)) and math.isfinite(value) else None
        out[f"{name}_quality"] = rec.get("quality")
    return out
