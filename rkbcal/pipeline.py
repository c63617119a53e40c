"""The whole calibration chain, unattended: lab -> screen -> ascent -> ccd -> optimize -> validate.

:func:`full_run` calls the stage functions in order on one work directory W.
Every simulation goes through the content-hashed job directories (``W/jobs``),
so a second call (after an interruption, or with more stages) only simulates
what is missing and re-analyses the rest.

Two decisions a person would take between stages are made by stated rules,
printed and written to ``W/pipeline/full_run.json``:

* **Ascent factors** (:data:`FACTOR_RULE`): the screening's significant factors
  when there are at least two; otherwise the significant ones topped up, in
  order of |t| (the Pareto order), to two -- a CCD needs two factors and a
  noisy screening (the 100-bean smoke case) may find none.  ``factors=`` forces
  the choice.
* **Optimisation region** (:data:`REGION_RULE`): the CCD's factorial box; when
  the model's prediction there does not reach the measured angle, the axial box
  ``[-alpha, +alpha]`` (extrapolation, noted); when neither does, optimize stops
  the chain with its one-line error.

Presets (:data:`PRESETS`) hold the per-stage sizes: ``paper`` is the paper's
chain (the case's repeats, 8 ascent steps, 5 CCD centre points), ``smoke`` the CI
chain (1 repeat, 3 steps, 2 centre points, 2 validation repeats).  Anything in
``stage_options`` overrides the preset.

Stages never print; ``full_run`` reports through the ``echo`` callback (a line of
text) and per-simulation ``progress`` callbacks, both optional.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

import pandas as pd

from . import __version__
from .errors import InputError
from .run import jobs, lock
from .run.runner import Runner, runner_for
from .run.workdir import CASE_NAME
from .util import atomic_write_json, fmt_num

RECORD = ("pipeline", "full_run.json")
FACTOR_RULE = (
    "the screening's significant factors if at least two; otherwise the significant ones topped up "
    "to two in order of |t| (the Pareto order)"
)
REGION_RULE = (
    "the CCD's factorial box; the axial box [-alpha, +alpha] if the model does not reach the measured "
    "angle in the factorial box"
)

Echo = Callable[[str], None]


@dataclass(frozen=True)
class Settings:
    """Per-stage sizes and options of a full run (see :data:`PRESETS`)."""

    repeats: int | None = None  # screen/ascent/ccd repeats per point (None: the case's run.repeats)
    screen_center_points: int = 1
    ascent_steps: int = 8
    ascent_step: float = 0.5
    factors: str | None = None  # force the ascent factors ("C,D")
    ccd_center_points: int = 5
    optimize_seeds: int = 5
    optimize_iterations: int = 1000
    optimize_population: int = 30
    validate_repeats: int | None = None  # None: the case's run.repeats
    ranks: int | None = None
    timeout: float | None = None


PRESETS: Mapping[str, Settings] = MappingProxyType(
    {
        "paper": Settings(),
        "smoke": Settings(repeats=1, ascent_steps=3, ccd_center_points=2, validate_repeats=2),
    }
)


@dataclass
class StageRecord:
    stage: str
    status: str  # "done", "failed", "skipped"
    elapsed_s: float = 0.0
    simulations: int = 0  # rows of the stage's runs.csv
    new_jobs: int = 0  # job directories that got a result during this call
    summary: str = ""
    notes: list[str] = field(default_factory=list)


@dataclass
class FullRunOutput:
    workdir: Path
    case_name: str
    preset: str
    settings: Settings
    stages: list[StageRecord]
    decisions: dict[str, Any]
    elapsed_s: float
    record: Path

    @property
    def new_jobs(self) -> int:
        return sum(s.new_jobs for s in self.stages)

    @property
    def simulations(self) -> int:
        """Distinct finished jobs in W/jobs."""
        return count_jobs(self.workdir)


def count_jobs(workdir: str | Path) -> int:
    root = Path(workdir) / "jobs"
    if not root.is_dir():
        return 0
    return sum(
        1 for d in root.iterdir() if d.is_dir() and not d.name.startswith(".") and (d / jobs.RESULT_NAME).is_file()
    )


def make_settings(
    preset: str = "paper", stage_options: Mapping[str, Any] | None = None, *, repeats: int | None = None
) -> Settings:
    if preset not in PRESETS:
        raise InputError(f"unknown preset {preset!r}; allowed: {', '.join(PRESETS)}", field="--preset")
    s = PRESETS[preset]
    opts = {k: v for k, v in dict(stage_options or {}).items() if v is not None}
    if repeats is not None:
        opts["repeats"] = repeats
    known = {f.name for f in fields(Settings)}
    unknown = sorted(set(opts) - known)
    if unknown:
        raise InputError(
            f"unknown stage option {unknown[0]!r}; allowed: {', '.join(sorted(known))}", field="stage_options"
        )
    return replace(s, **opts)


def check_factors(case, spec) -> list[str] | None:
    """The forced ascent factors (``--factors``) of a full run: factors of the case, two or more
    (the CCD fits a quadratic model in them). None when not forced."""
    if spec is None:
        return None
    from .stages import parse_factors

    forced = parse_factors(case, spec)
    assert forced is not None  # spec is not None
    if len(forced) < 2:
        raise InputError(
            f"value {spec!r} gives {len(forced)} factor; allowed: 2 or more factors (the CCD fits a "
            f"quadratic model in them), e.g. C,D",
            field="--factors",
        )
    return forced


def choose_factors(effects: pd.DataFrame, significant: list[str], minimum: int = 2) -> tuple[list[str], str]:
    """:data:`FACTOR_RULE`: (symbols, the sentence saying why)."""
    if len(significant) >= minimum:
        return list(significant), f"significant in the screening: {', '.join(significant)}"
    ranked = effects.assign(abs_t=effects["t"].abs()).sort_values("abs_t", ascending=False, kind="stable")
    chosen = list(significant)
    for s in ranked["symbol"].astype(str):
        if len(chosen) >= minimum:
            break
        if s not in chosen:
            chosen.append(s)
    added = [s for s in chosen if s not in significant]
    sig = ", ".join(significant) if significant else "none"
    ts = ", ".join(f"{s} |t| {abs(float(ranked.set_index('symbol').loc[s, 't'])):.3g}" for s in added)
    return chosen, (
        f"significant in the screening: {sig}; a CCD needs {minimum} factors, so the largest |t| "
        f"were added ({ts}) -- a forced choice, not evidence of an effect"
    )


def _runs_count(path: Path) -> int:
    try:
        return len(pd.read_csv(path))
    except (OSError, pd.errors.EmptyDataError, pd.errors.ParserError):
        return 0


def full_run(
    workdir: str | Path,
    case: str | Path,
    *,
    runner: Runner | None = None,
    lab: str | Path | None = None,
    repeats: int | None = None,
    preset: str = "paper",
    stage_options: Mapping[str, Any] | None = None,
    echo: Echo | None = None,
) -> FullRunOutput:
    """Run lab (when ``lab`` is a folder or CSVs of lab readings) -> screen -> ascent -> ccd ->
    optimize -> validate on ``workdir``, resuming whatever finished before.

    ``runner``: the run context of every stage's simulations (None: :class:`rkbcal.run.runner.Runner`
    with the library's defaults); its progress gets the stage's name in ``result["stage"]``.
    ``repeats`` (screen/ascent/ccd) and ``stage_options`` (fields of :class:`Settings`)
    override the ``preset``.
    A stage's InputError is recorded in ``W/pipeline/full_run.json`` and re-raised: the
    chain stops there and a rerun resumes from the finished jobs.
    """
    from .case import load_case
    from .stages.ascent import ascent
    from .stages.ccd import ccd
    from .stages.screen import screen
    from .stages.validate import validate

    say = echo or (lambda line: None)
    settings = make_settings(preset, stage_options, repeats=repeats)
    case_path = Path(case)
    w = lock.check_workdir(workdir)
    if runner is None:  # a library call: the settings' ranks and timeout, else the case's
        runner = Runner(w, ranks=settings.ranks, timeout=settings.timeout)
    runner = runner_for(w, runner)
    jobs_n = runner.workers(load_case(case_path))
    the_case = load_case(case_path)  # one-line error for a bad case, before anything is written
    check_factors(the_case, settings.factors)  # a typo must not wait for the screening's simulations
    target = w / CASE_NAME
    if target.is_file() and target.read_text() != case_path.read_text():
        raise InputError(
            f"the work directory already holds a different {CASE_NAME} (case "
            f"{load_case(target).name!r}); allowed: the same case, or a fresh --workdir",
            file=str(case_path),
            field="case",
        )
    lock.prepare_workdir(w)

    t_start = time.perf_counter()
    records: list[StageRecord] = []
    decisions: dict[str, Any] = {"factor_rule": FACTOR_RULE, "region_rule": REGION_RULE}
    record_path = w.joinpath(*RECORD)

    def write_record(status: str, error: str | None = None) -> None:
        atomic_write_json(
            record_path,
            {
                "case": the_case.name,
                "case_path": str(case_path),
                "workdir": str(w),
                "preset": preset,
                "settings": asdict(settings),
                "jobs": jobs_n,
                "lab": str(lab) if lab is not None else None,
                "status": status,
                "error": error,
                "decisions": decisions,
                "stages": [asdict(r) for r in records],
                "elapsed_s": round(time.perf_counter() - t_start, 3),
                "distinct_jobs": count_jobs(w),
                "rkbcal_version": __version__,
                "finished_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            },
        )

    say(f"full-run: case {the_case.name} ({case_path}), work directory {w}, preset {preset}, {jobs_n} job(s)")
    say("settings: " + ", ".join(f"{k}={v}" for k, v in asdict(settings).items() if v is not None))

    def stage(name: str, fn: Callable[[], tuple[str, list[str]]], runs_csv: Path | None = None) -> None:
        before = count_jobs(w)
        t0 = time.perf_counter()
        say(f"== {name}")
        try:
            line, notes = fn()
        except InputError as exc:
            records.append(
                StageRecord(
                    name,
                    "failed",
                    round(time.perf_counter() - t0, 3),
                    _runs_count(runs_csv) if runs_csv else 0,
                    count_jobs(w) - before,
                    str(exc),
                )
            )
            write_record("failed", f"{name}: {exc}")
            raise
        rec = StageRecord(
            name,
            "done",
            round(time.perf_counter() - t0, 3),
            _runs_count(runs_csv) if runs_csv else 0,
            count_jobs(w) - before,
            line,
            list(notes),
        )
        records.append(rec)
        say(f"{name}: {line}")
        for n in notes:
            say(f"note: {n}")
        if runs_csv is not None:
            say(f"{name}: {rec.simulations} simulation(s), {rec.new_jobs} new, {rec.elapsed_s:.0f} s")
        write_record("running")

    # -- lab
    if lab is not None:

        def do_lab():
            from .lab import analyse_lab

            out = analyse_lab([str(lab)], w / "lab", measurand=the_case.lab.measurand)
            notes = list(out.notes)
            rep = out.summary[out.summary["quantity"] == "repose_angle"]
            line = f"{len(out.readings)} readings from {len(out.inputs)} file(s) into {w / 'lab'}"
            if len(rep):
                m = float(rep["mean"].iloc[0])
                line += f"; lab repose angle {m:.4g} deg"
                cm = the_case.lab.repose_angle_mean
                if not math.isnan(cm) and abs(m - cm) > 0.005:
                    notes.append(
                        f"the lab readings give {m:.4g} deg but the case's lab.repose_angle_mean is "
                        f"{cm:g} deg, which the chain calibrates against; paste {w / 'lab'}/"
                        f"case-fragment.toml into the case to use the readings"
                    )
            return line, notes

        stage("lab", do_lab)
    else:
        records.append(StageRecord("lab", "skipped", summary="no lab data given"))

    # -- screen
    def do_screen():
        out = screen(w, case_path, runner=runner, repeats=settings.repeats, center_points=settings.screen_center_points)
        decisions["screen_significant"] = list(out.significant)
        if settings.factors:
            chosen, why = None, f"forced: {settings.factors}"
        else:
            chosen, why = choose_factors(out.effects, list(out.significant))
        decisions["ascent_factors"] = chosen if chosen is not None else settings.factors
        decisions["ascent_factors_why"] = why
        line = (
            f"{out.n_runs} runs ({out.n_valid} valid), R2 {out.result.r2:.3f}; significant (p < {out.alpha:g}): "
            f"{', '.join(out.significant) or 'none'}; pareto order {' > '.join(out.pareto_order)}"
        )
        return line, [*out.notes, f"ascent factors: {', '.join(chosen) if chosen else settings.factors} ({why})"]

    stage("screen", do_screen, w / "screen" / "runs.csv")

    # -- ascent
    def do_ascent():
        f = decisions["ascent_factors"]
        out = ascent(
            w,
            runner=runner,
            repeats=settings.repeats,
            step=settings.ascent_step,
            steps=settings.ascent_steps,
            factors=",".join(f) if isinstance(f, list) else f,
        )
        region = ", ".join(f"{r.symbol} {r.low:.4g}..{r.high:.4g}" for r in out.region.itertuples())
        decisions["region"] = {r.symbol: [float(r.low), float(r.high)] for r in out.region.itertuples()}
        return (
            f"{len(out.path)} steps along {', '.join(out.symbols)}; best step point {out.best_point} RPA "
            f"{out.best_angle:.4g} deg (RE {100 * out.best_relative_error:.2f} %); region {region}"
        ), out.notes

    stage("ascent", do_ascent, w / "ascent" / "runs.csv")

    # -- ccd
    def do_ccd():
        out = ccd(w, runner=runner, repeats=settings.repeats, center_points=settings.ccd_center_points)
        st = out.model.statistics
        return (
            f"{out.n_runs} runs ({out.n_valid} valid); R2 {st.r2:.3f}, adj R2 {st.adj_r2:.3f}, pred R2 "
            f"{st.pred_r2:.3f}, lack of fit p {fmt_num(st.lack_of_fit_p)}"
        ), out.notes

    stage("ccd", do_ccd, w / "ccd" / "runs.csv")

    # -- optimize
    def do_optimize():
        from .stages import optimize as opt

        region, why = pick_region(w)
        decisions["optimize_region"] = region
        decisions["optimize_region_why"] = why
        out = opt.optimize(
            w,
            seeds=settings.optimize_seeds,
            iterations=settings.optimize_iterations,
            population=settings.optimize_population,
            region=region,
        )
        rec = ", ".join(f"{s}={v:.5g}" for s, v in out.recommended.items())
        span = ", ".join(f"{s} {lo:.4g}..{hi:.4g}" for s, (lo, hi) in out.span.items())
        decisions["recommended"] = dict(out.recommended)
        return (f"recommended {rec} ({opt.RULE}); {len(out.solutions)} solutions, span {span}; region {region}"), [
            why,
            *out.notes,
        ]

    stage("optimize", do_optimize)

    # -- validate
    def do_validate():
        out = validate(w, runner=runner, repeats=settings.validate_repeats)
        from .report import validation_text

        r = out.summary.iloc[0]
        return (
            f"vs measured {out.measured:g} deg ({out.case.lab.measurand_label}; {out.case.lab.readings_label}): "
            f"{validation_text(r)}; {int(r['n_valid'])}/{int(r['n_runs'])} runs valid"
        ), out.notes

    stage("validate", do_validate, w / "validate" / "runs.csv")

    elapsed = time.perf_counter() - t_start
    write_record("done")
    say(
        f"full-run: done in {elapsed:.0f} s; {sum(r.new_jobs for r in records)} new simulation(s), "
        f"{count_jobs(w)} distinct in {w / 'jobs'}"
    )
    return FullRunOutput(w, the_case.name, preset, settings, records, decisions, elapsed, record_path)


def pick_region(workdir: str | Path) -> tuple[str, str]:
    """:data:`REGION_RULE` -> (region kind, why)."""
    from .run.workdir import measured_angle
    from .stages import optimize as opt
    from .stages import stage_case
    from .stats.surface import Surface, prediction_range

    lm = opt.load_model(workdir)
    case, _ = stage_case(workdir)
    target = measured_angle(case)
    surface = Surface.from_model(lm.model)
    ranges = {}
    for kind in opt.REGIONS:
        reg = opt.make_region(lm.model, kind, lm.alpha, case)
        (ymin, _), (ymax, _) = prediction_range(surface, reg)
        ranges[kind] = (ymin, ymax)
        if ymin - 1e-9 <= target <= ymax + 1e-9:
            if kind == "factorial":
                return kind, (
                    f"region factorial: the model predicts {ymin:.4g}..{ymax:.4g} deg there, "
                    f"the measured {target:g} deg is inside"
                )
            lo, hi = ranges["factorial"]
            return kind, (
                f"region axial: the model predicts only {lo:.4g}..{hi:.4g} deg in the factorial box, "
                f"{ymin:.4g}..{ymax:.4g} deg in the axial box [-{lm.alpha:.4g}, +{lm.alpha:.4g}]; the "
                f"recommended point may be an extrapolation"
            )
    return "factorial", "no region reaches the measured angle; optimize says why"


def load_record(workdir: str | Path) -> dict | None:
    p = Path(workdir).joinpath(*RECORD)
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text())
    except (json.JSONDecodeError, OSError):
        return None
