"""Process study (paper sections 2.2.2 and 3.2, Figures 8 and 10): lift speed and measurement moment.

Two parts, one command (``rkbcal study CASE --workdir W``), everything under ``W/study/``:

* **Lift speed** (Figure 8). The case at its default parameters is run at each
  speed with ``repeats`` seeds, stopping adaptively (KE below the threshold for
  the hold time after the tube has cleared the pile). Per run: repose angle,
  simulated time (total and after the lift started), wall time, peak memory ->
  ``lift_speed.csv``; per speed mean/sd and a one-way ANOVA of the angle across
  speeds -> ``lift_speed_summary.csv`` and ``lift_speed_anova.csv``;
  ``lift_speed.png``.
  A slower lift needs longer to clear the pile, so ``process.max_time`` is raised
  for speeds below the case's by the extra lift time over the full travel
  (``max_time + travel * (1/v - 1/v_case)``); the value used is in the CSV. A
  ``process.measurement_moment`` in the case is ignored for the sweep (a fixed
  moment would hide the time to rest).
* **Measurement moment** (Figure 10). One run at the case's speed, seed 0, with
  intermediate dumps every ``dump_interval`` s and a fixed end at
  ``fixed_moment`` s, so the series runs past the adaptive stop. The repose
  angle is measured on every dump once the tube has cleared the pile (cylinder
  bottom above the top bean plus the clearance, from ``ke.dat``); earlier dumps
  get NaN (the angle with the tube still around the pile is kept, for the
  figure only, as ``repose_angle_raw``). ``moment.csv`` (per dump),
  ``moment_ke.csv`` (the KE series), ``moment.png``.
  ``t*`` is the first dump time at or after which (a) the tube has cleared and
  the total KE stays below the threshold to the end of the series, and (b) every
  later angle is within ``tolerance`` deg of the angle at the end.
  The adaptive stop for comparison is the ``sim_time`` of the plain run at the
  case's speed, seed 0 (the same trajectory: dumps and the stop rule do not
  change the dynamics).

``recommendation.csv`` holds the recommended lift speed (with the rule used),
``t*``, the fixed moment and the adaptive stop, each with its angle.

Both parts are about the pile's angle (``--response repose_angle``, the default): the lift speed and the
moment act after the lift starts, and the raising cylinder's other response, the bulk density, is read from
the settled fill before it (rkbcal.experiments.rcm) -- every speed fills the tube alike, so a sweep of it
shows no effect by construction and would "recommend" the fastest speed for nothing. ``--response
bulk_density`` is therefore refused (one line naming the allowed response) rather than swept.
"""

from __future__ import annotations

import math
import re
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..case import MAX_SIM_TIME, Case, load_case_dict
from ..errors import InputError
from ..experiments import rcm
from ..limits import MAX_TOLERANCE_DEG, check_float
from ..run import jobs
from ..run.runner import Runner, Task, runner_for
from ..run.workdir import read_ok, stage_dir, stage_response
from ..util import atomic_write_csv
from . import stage_case

STAGE = "study"
DEFAULT_SPEEDS = (0.004, 0.014, 0.034, 0.054)  # m/s, the paper's range 0.004..0.054
DEFAULT_DUMP_INTERVAL = 0.25  # s
DEFAULT_FIXED_MOMENT = 12.0  # s, the paper's moment
DEFAULT_TOLERANCE = 0.5  # deg
SPEED_RULES = ("tolerance", "ttest")
RUN_COLUMNS = (
    "speed",
    "repeat",
    "seed",
    "repose_angle",
    "sim_time",
    "time_to_rest",
    "wall_time",
    "peak_memory_mb",
    "status",
    "job_id",
    "lift_start_time",
    "max_time",
    "stop_reason",
    "message",
)
SUMMARY_COLUMNS = (
    "speed",
    "n_runs",
    "n_valid",
    "repose_angle_mean",
    "repose_angle_sd",
    "delta_vs_slowest",
    "sim_time_mean",
    "time_to_rest_mean",
    "wall_time_mean",
    "wall_time_sd",
    "peak_memory_mb_mean",
    "anova_F",
    "anova_p",
)
MOMENT_COLUMNS = (
    "time",
    "step",
    "ke_total",
    "cylinder_z",
    "top_z",
    "gap",
    "cleared",
    "repose_angle",
    "repose_angle_std",
    "repose_angle_raw",
    "note",
)
KE_COLUMNS = ("step", "time", "ke_translational", "ke_rotational", "ke_total", "top_z", "cylinder_z", "gap")
RECOMMENDATION_COLUMNS = ("item", "value", "unit", "repose_angle", "rule", "detail")
_DUMP_NAME = re.compile(r"^dump\.(\d+)\.txt$")


# --------------------------------------------------------------------------- cases
def study_response(case: Case, response: str | None) -> str:
    """The response the study analyses (None: the experiment's first); an unknown name is the experiment's
    one line, a response the study cannot change (its ``before_process``, the experiment's reason) one line
    naming the allowed ones."""
    from .. import experiments

    resp, _ = stage_response(case, response, STAGE)
    if resp.before_process:
        studied = [r.name for r in experiments.of(case).responses if not r.before_process]
        raise InputError(
            f"value {resp.name!r} is not a response the study analyses: {resp.before_process}; allowed: "
            + ", ".join(studied),
            field="--response",
        )
    return resp.name


def sweep_base(case: Case) -> tuple[Case, list[str]]:
    """The case with any fixed measurement_moment removed (the sweep stops adaptively)."""
    if case.process.measurement_moment is None:
        return case, []
    raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in case.raw.items()}
    raw["process"] = {k: v for k, v in raw["process"].items() if k != "measurement_moment"}
    note = (
        f"the case's process.measurement_moment {case.process.measurement_moment:g} s is ignored for the "
        f"lift-speed sweep (it stops adaptively)"
    )
    return load_case_dict(raw, case.path), [note]


def speed_case(case: Case, speed: float) -> Case:
    """The case at lift speed ``speed``; max_time raised by the extra lift time below the case's speed."""
    from ..run.geometry import layout

    v0 = case.process.lift_speed
    if abs(speed - v0) <= 1e-12 * max(abs(v0), 1.0):
        return case  # the very same deck as a plain run: its job is shared with the other stages
    over: dict = {"process.lift_speed": float(speed)}
    if speed < v0:
        extra = layout(case).lift_travel * (1.0 / speed - 1.0 / v0)
        over["process.max_time"] = math.ceil((case.process.max_time + extra) * 10.0) / 10.0
    return case.with_overrides(over)


def moment_case(case: Case, dump_interval: float, fixed_moment: float) -> Case:
    """The case with intermediate dumps and a fixed end (max_time two checks above it)."""
    dump_interval = check_float(
        dump_interval, 0.0, MAX_SIM_TIME, lo_open=True, field="--moment-dump-interval", what="an interval", unit=" s"
    )
    fixed_moment = check_float(
        fixed_moment, 0.0, MAX_SIM_TIME, lo_open=True, field="--fixed-moment", what="a moment", unit=" s"
    )
    if dump_interval >= fixed_moment:
        raise InputError(
            f"value {dump_interval:g} s out of range; allowed: below the fixed moment {fixed_moment:g} s",
            field="--moment-dump-interval",
        )
    return case.with_overrides(
        {
            "numerics.dump_interval": float(dump_interval),
            "process.measurement_moment": float(fixed_moment),
            "process.max_time": float(fixed_moment) + 2.0 * case.process.check_interval,
        }
    )


def parse_speeds(spec: str | Sequence[float] | None) -> list[float]:
    if spec is None:
        return list(DEFAULT_SPEEDS)
    items = [s.strip() for s in spec.split(",") if s.strip()] if isinstance(spec, str) else list(spec)
    out = []
    for s in items:
        try:
            v = float(s)
        except (TypeError, ValueError):
            raise InputError(
                f"value {s!r} is not a number; allowed: speeds in m/s, e.g. 0.004,0.014", field="--speeds"
            ) from None
        if not (0 < v <= 10 and math.isfinite(v)):
            raise InputError(f"value {v:g} out of range; allowed: (0, 10] m/s", field="--speeds")
        out.append(v)
    if not out:
        raise InputError("empty speed list; allowed: e.g. 0.004,0.014,0.034,0.054", field="--speeds")
    return sorted(dict.fromkeys(out))


# --------------------------------------------------------------------------- statistics
def summarise_speeds(runs: pd.DataFrame) -> pd.DataFrame:
    """Per speed: counts, angle mean/sd over valid runs, time and memory means; slowest first."""
    rows = []
    ok = _valid(runs)
    speeds = sorted(runs["speed"].unique())
    for s in speeds:
        g = runs[runs["speed"] == s]
        v = ok[ok["speed"] == s]
        rows.append(
            {
                "speed": float(s),
                "n_runs": int(len(g)),
                "n_valid": int(len(v)),
                "repose_angle_mean": _mean(v["repose_angle"]),
                "repose_angle_sd": _sd(v["repose_angle"]),
                "sim_time_mean": _mean(v["sim_time"]),
                "time_to_rest_mean": _mean(v["time_to_rest"]),
                "wall_time_mean": _mean(v["wall_time"]),
                "wall_time_sd": _sd(v["wall_time"]),
                "peak_memory_mb_mean": _mean(v["peak_memory_mb"]),
            }
        )
    out = pd.DataFrame(rows)
    if out.empty:
        return pd.DataFrame(columns=SUMMARY_COLUMNS)
    ref = out.loc[out["n_valid"] > 0, "repose_angle_mean"]
    out["delta_vs_slowest"] = out["repose_angle_mean"] - (ref.iloc[0] if len(ref) else math.nan)
    out["anova_F"] = math.nan
    out["anova_p"] = math.nan
    return out[list(SUMMARY_COLUMNS)]


def one_way_anova(runs: pd.DataFrame, alpha: float = 0.05) -> dict:
    """One-way ANOVA of the repose angle across speeds (scipy.stats.f_oneway).

    Each speed needs at least 2 valid runs; speeds with fewer are left out (and
    named in the note). With fewer than 2 speeds left, or no spread within the
    speeds, F and p are NaN and the note says why."""
    from scipy import stats

    ok = _valid(runs)
    groups: list[tuple[float, np.ndarray]] = []
    left_out: list[tuple[float, np.ndarray]] = []
    for s in sorted(runs["speed"].unique()):
        vals = ok.loc[ok["speed"] == s, "repose_angle"].to_numpy(dtype=float)
        (groups if len(vals) >= 2 else left_out).append((float(s), vals))
    res: dict[str, Any] = {
        "test": "one-way ANOVA (scipy.stats.f_oneway)",
        "k": len(groups),
        "n": int(sum(len(v) for _, v in groups)),
        "F": math.nan,
        "p": math.nan,
        "df_between": math.nan,
        "df_within": math.nan,
        "alpha": float(alpha),
        "significant": None,
        "speeds": ",".join(f"{s:g}" for s, _ in groups),
        "note": "",
    }
    notes = []
    if left_out:
        notes.append("left out (fewer than 2 valid runs): " + ", ".join(f"{s:g} m/s ({len(v)})" for s, v in left_out))
    if len(groups) < 2:
        notes.append(
            "needs at least 2 speeds with at least 2 valid runs each (use --repeats 2 or more); F and p not computed"
        )
        res["note"] = "; ".join(notes)
        return res
    res["df_between"] = len(groups) - 1
    res["df_within"] = res["n"] - len(groups)
    within = sum(float(((v - v.mean()) ** 2).sum()) for _, v in groups)
    if within <= 0:
        notes.append("no spread within the speeds (identical repeats); F and p not computed")
        res["note"] = "; ".join(notes)
        return res
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        F, p = stats.f_oneway(*[v for _, v in groups])
    res["F"], res["p"] = float(F), float(p)
    res["significant"] = bool(p < alpha)
    res["note"] = "; ".join(notes)
    return res


def recommend_speed(
    summary: pd.DataFrame,
    runs: pd.DataFrame,
    *,
    tolerance: float = DEFAULT_TOLERANCE,
    rule: str = "tolerance",
    alpha: float = 0.05,
) -> dict:
    """The fastest acceptable speed, compared with the slowest speed (the quasi-static reference).

    Eligible speeds have every run valid. ``tolerance``: |mean angle - mean angle at
    the slowest eligible speed| <= tolerance deg. ``ttest``: Welch's t-test of the
    angles against the slowest speed's gives p >= alpha (both need 2 or more runs).
    Returns speed (NaN if none), its mean angle, the rule in words, a detail line."""
    from scipy import stats

    if rule not in SPEED_RULES:
        raise InputError(f"value {rule!r} is not allowed; allowed: {', '.join(SPEED_RULES)}", field="--speed-rule")
    elig = summary[(summary["n_valid"] > 0) & (summary["n_valid"] == summary["n_runs"])].sort_values("speed")
    skipped = summary[~summary["speed"].isin(elig["speed"])]
    if elig.empty:
        return {
            "speed": math.nan,
            "repose_angle": math.nan,
            "rule": "no speed with all runs valid",
            "detail": "every speed had a failed run",
        }
    ref = elig.iloc[0]
    ok = _valid(runs)
    ref_vals = ok.loc[ok["speed"] == ref["speed"], "repose_angle"].to_numpy(dtype=float)
    details = []
    best = ref
    if rule == "tolerance":
        words = (
            f"fastest speed whose mean RPA is within {tolerance:g} deg of the mean RPA at the slowest speed "
            f"({ref['speed']:g} m/s), all its runs valid"
        )
        for r in elig.itertuples():
            d = r.repose_angle_mean - ref["repose_angle_mean"]
            details.append(f"{r.speed:g}: {d:+.2f}")
            if abs(d) <= tolerance:
                best = elig[elig["speed"] == r.speed].iloc[0]
        detail = "delta vs slowest (deg): " + ", ".join(details)
    else:
        words = (
            f"fastest speed whose RPA is not significantly different from the slowest speed's "
            f"({ref['speed']:g} m/s; Welch t-test p >= {alpha:g}, 2+ runs each), all its runs valid"
        )
        for r in elig.itertuples():
            vals = ok.loc[ok["speed"] == r.speed, "repose_angle"].to_numpy(dtype=float)
            if r.speed == ref["speed"]:
                continue
            if len(vals) < 2 or len(ref_vals) < 2:
                details.append(f"{r.speed:g}: n/a (fewer than 2 runs)")
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                p = float(stats.ttest_ind(vals, ref_vals, equal_var=False).pvalue)
            details.append(f"{r.speed:g}: p {p:.3g}")
            if p == p and p >= alpha:
                best = elig[elig["speed"] == r.speed].iloc[0]
        detail = "Welch t vs slowest: " + (", ".join(details) or "no other speed")
    if len(skipped):
        detail += "; not eligible (failed runs): " + ", ".join(f"{s:g}" for s in skipped["speed"])
    return {
        "speed": float(best["speed"]),
        "repose_angle": float(best["repose_angle_mean"]),
        "rule": words,
        "detail": detail,
    }


# --------------------------------------------------------------------------- time series
def read_ke(path: str | Path, clearance: float = 0.0) -> pd.DataFrame:
    """ke.dat -> KE_COLUMNS (gap = cylinder bottom - top bean - clearance, m)."""
    p = Path(path)
    if not p.is_file():
        raise InputError("no KE series (ke.dat) in the job directory", file=str(p))
    try:
        data = np.loadtxt(p, comments="#", ndmin=2)
    except ValueError as exc:
        raise InputError(f"not a readable KE series: {exc}", file=str(p)) from None
    if data.size == 0 or data.shape[1] < 6:
        raise InputError("KE series needs 6 columns (step, time, KE trans, KE rot, top z, cylinder z)", file=str(p))
    ke = pd.DataFrame(data[:, :6], columns=["step", "time", "ke_translational", "ke_rotational", "top_z", "cylinder_z"])
    ke["step"] = ke["step"].astype(np.int64)
    ke.loc[ke["top_z"] < -1e19, "top_z"] = math.nan  # bound() of an empty group: no beans inserted yet
    ke["ke_total"] = ke["ke_translational"] + ke["ke_rotational"]
    ke["gap"] = ke["cylinder_z"] - ke["top_z"] - clearance
    return ke[list(KE_COLUMNS)]


def clear_time(ke: pd.DataFrame) -> float:
    """First time after which the tube stays clear of the pile (gap > 0 with the tube lifted)."""
    clear = ((ke["gap"] > 0) & (ke["cylinder_z"] > 0)).to_numpy()
    if not clear.any() or not clear[-1]:
        return math.nan
    last_blocked = np.flatnonzero(~clear)
    k = int(last_blocked[-1]) + 1 if len(last_blocked) else 0
    return float(ke["time"].iloc[k])


def rest_time(ke: pd.DataFrame, threshold: float) -> float:
    """First time after which the total KE stays below ``threshold`` to the end (NaN if it ends above)."""
    above = (ke["ke_total"] >= threshold).to_numpy()
    if not len(above) or above[-1]:
        return math.nan
    idx = np.flatnonzero(above)
    k = int(idx[-1]) + 1 if len(idx) else 0
    return float(ke["time"].iloc[k])


def settle_moment(
    series: pd.DataFrame, ke: pd.DataFrame, threshold: float, tolerance: float = DEFAULT_TOLERANCE
) -> dict:
    """t*: the first dump time at or after the rest time (tube clear and KE below the threshold
    for good) from which every angle stays within ``tolerance`` deg of the last angle.

    ``series``: per dump ``time``, ``repose_angle`` (NaN before the tube cleared, or where no
    angle could be measured), last row = end of the run. Returns t_clear, t_ke, t_rest,
    t_rpa, t_star, the final angle and the angle at t*, and a note when undefined."""
    t_clear, t_ke = clear_time(ke), rest_time(ke, threshold)
    t_rest = max(t_clear, t_ke) if not (math.isnan(t_clear) or math.isnan(t_ke)) else math.nan
    out: dict[str, Any] = {
        "t_clear": t_clear,
        "t_ke": t_ke,
        "t_rest": t_rest,
        "t_rpa": math.nan,
        "t_star": math.nan,
        "rpa_final": math.nan,
        "rpa_at_t_star": math.nan,
        "note": "",
    }
    s = series.sort_values("time").reset_index(drop=True)
    notes = []
    if math.isnan(t_clear):
        notes.append("the tube had not cleared the pile by the end of the series")
    if math.isnan(t_ke):
        notes.append(f"the kinetic energy was not below {threshold:g} J at the end of the series")
    if s.empty or math.isnan(float(s["repose_angle"].iloc[-1])):
        notes.append("no repose angle at the end of the series")
    else:
        final = float(s["repose_angle"].iloc[-1])
        out["rpa_final"] = final
        a = s["repose_angle"].to_numpy(dtype=float)
        good = np.isfinite(a) & (np.abs(a - final) <= tolerance)
        bad = np.flatnonzero(~good)
        k = int(bad[-1]) + 1 if len(bad) else 0
        out["t_rpa"] = float(s["time"].iloc[k])
        if not math.isnan(t_rest):
            later = s[(s["time"] >= max(t_rest, out["t_rpa"]) - 1e-9)]
            if len(later):
                out["t_star"] = float(later["time"].iloc[0])
                out["rpa_at_t_star"] = float(later["repose_angle"].iloc[0])
            else:
                notes.append("the series ends before a dump after the rest time")
    if notes:  # each of them leaves t* undefined
        out["note"] = "; ".join(notes) + "; t* undefined (raise --fixed-moment?)"
    return out


def dump_series(job_path: str | Path, case: Case, ke: pd.DataFrame) -> pd.DataFrame:
    """Repose angle on every intermediate dump of a job (and the final dump), MOMENT_COLUMNS."""
    from .. import pile

    job_path = Path(job_path)
    dt = case.timestep(case.defaults())
    steps = []
    for p in (job_path / "post").glob("dump.*.txt"):
        m = _DUMP_NAME.match(p.name)
        if m:
            steps.append((int(m.group(1)), p))
    steps.sort()
    final = job_path / rcm.FINAL_DUMP
    items = [(s, p) for s, p in steps]
    if final.is_file():
        try:
            fstep = pile.read_dump(final).timestep
        except InputError:
            fstep = None
        if fstep is not None and all(s != fstep for s, _ in items):
            items.append((int(fstep), final))
    ks = ke["step"].to_numpy(dtype=float)
    rows = []
    for step, path in items:
        row: dict[str, Any] = {"time": step * dt, "step": step, "note": ""}
        for col in ("ke_total", "cylinder_z", "top_z", "gap"):
            row[col] = float(np.interp(step, ks, ke[col].to_numpy(dtype=float))) if len(ks) else math.nan
        lifted = row["cylinder_z"] > 0
        row["cleared"] = bool(row["gap"] > 0 and lifted)
        row["repose_angle"] = row["repose_angle_std"] = row["repose_angle_raw"] = math.nan
        if lifted:
            try:
                ang = pile.repose_angle(pile.read_dump(path).atoms, floor_z=0.0)
                row["repose_angle_raw"] = ang.mean
                if row["cleared"]:
                    row["repose_angle"], row["repose_angle_std"] = ang.mean, ang.std
            except InputError as exc:
                row["note"] = str(exc)
        else:
            row["note"] = "before the lift"
        if lifted and not row["cleared"] and not row["note"]:
            row["note"] = "tube not clear of the pile"
        rows.append(row)
    return pd.DataFrame(rows, columns=MOMENT_COLUMNS)


# --------------------------------------------------------------------------- the stage
@dataclass
class StudyOutput:
    case_name: str
    workdir: Path
    speeds: list[float]
    repeats: int
    tolerance: float
    alpha: float
    runs: pd.DataFrame  # RUN_COLUMNS
    summary: pd.DataFrame  # SUMMARY_COLUMNS
    anova: dict
    speed: dict  # recommend_speed()
    moment: dict  # settle_moment() + fixed moment, adaptive stop, job ids
    series: pd.DataFrame  # MOMENT_COLUMNS
    recommendation: pd.DataFrame  # RECOMMENDATION_COLUMNS
    files: dict[str, Path]
    failed: list[dict] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def study(
    workdir: str | Path,
    case: str | Path | None = None,
    *,
    runner: Runner | None = None,
    speeds: str | Sequence[float] | None = None,
    repeats: int | None = None,
    dump_interval: float = DEFAULT_DUMP_INTERVAL,
    fixed_moment: float = DEFAULT_FIXED_MOMENT,
    tolerance: float = DEFAULT_TOLERANCE,
    speed_rule: str = "tolerance",
    alpha: float | None = None,
    response: str | None = None,
) -> StudyOutput:
    """Run the lift-speed sweep and the measurement-moment run, write ``W/study/``.

    ``case``: a case file (None: W's case); ``runner``: the run context (None:
    :class:`rkbcal.run.runner.Runner` with the library's defaults). The progress lines are
    labelled with the part and the lift speed.

    ``response``: the response studied (None: the experiment's first, the angle); one the study cannot
    change (its ``before_process``: the bulk density) is refused in one line before anything runs."""
    w = Path(workdir)
    case, notes = stage_case(w, case)
    study_response(case, response)
    speeds_l = parse_speeds(speeds)
    repeats = int(repeats or case.run.repeats)
    if repeats < 1:
        raise InputError(f"value {repeats} out of range; allowed: >= 1", field="--repeats")
    tolerance = check_float(
        tolerance, 0.0, MAX_TOLERANCE_DEG, lo_open=True, field="--tolerance-deg", what="an angle tolerance", unit=" deg"
    )
    if speed_rule not in SPEED_RULES:
        raise InputError(
            f"value {speed_rule!r} is not allowed; allowed: {', '.join(SPEED_RULES)}", field="--speed-rule"
        )
    alpha = float(case.run.alpha if alpha is None else alpha)
    base, base_notes = sweep_base(case)
    notes += base_notes
    mcase = moment_case(base, dump_interval, fixed_moment)
    point = base.defaults()

    # every simulation of the study, in one pool: sweep, adaptive reference, moment run
    tasks: list[tuple[str, float, int, Case]] = []
    for s in speeds_l:
        c = speed_case(base, s)
        for rep in range(repeats):
            tasks.append(("sweep", s, rep, c))
    v0 = base.process.lift_speed
    if not any(abs(s - v0) <= 1e-12 for s in speeds_l):
        tasks.append(("reference", v0, 0, base))
    tasks.append(("moment", v0, 0, mcase))
    # one pool for all of them, exact seeds; a failed run is retried as the runner says (--retries)
    results = runner_for(w, runner).run(
        [Task(c, point, seed, {"speed": sp, "part": part}, f"{part} {sp:g} m/s") for part, sp, seed, c in tasks],
        stage=STAGE,
    )

    out_dir = stage_dir(w, STAGE)
    files: dict[str, Path] = {}

    # ---- lift speed
    rows = []
    for (part, s, rep, c), r in zip(tasks, results):
        if part != "sweep":
            continue
        rows.append(_run_row(s, rep, c, r))
    runs = pd.DataFrame(rows, columns=RUN_COLUMNS)
    summary = summarise_speeds(runs)
    anova = one_way_anova(runs, alpha)
    summary["anova_F"], summary["anova_p"] = anova["F"], anova["p"]
    speed = recommend_speed(summary, runs, tolerance=tolerance, rule=speed_rule, alpha=alpha)
    if anova["note"]:
        notes.append(f"ANOVA: {anova['note']}")
    failed = [
        {"speed": r.speed, "seed": int(r.seed), "status": r.status, "job_id": r.job_id, "message": r.message}
        for r in runs.itertuples()
        if r.status != jobs.VALID
    ]
    files["lift_speed"] = out_dir / "lift_speed.csv"
    files["lift_speed_summary"] = out_dir / "lift_speed_summary.csv"
    files["lift_speed_anova"] = out_dir / "lift_speed_anova.csv"
    atomic_write_csv(files["lift_speed"], runs)
    atomic_write_csv(files["lift_speed_summary"], summary)
    atomic_write_csv(files["lift_speed_anova"], pd.DataFrame([anova]))
    files["lift_speed_png"] = lift_speed_figure(runs, summary, anova, speed.get("speed"), out_dir / "lift_speed.png")

    # ---- measurement moment
    ref_i = next(
        i for i, t in enumerate(tasks) if t[0] in ("sweep", "reference") and abs(t[1] - v0) <= 1e-12 and t[2] == 0
    )
    ref = results[ref_i]
    mres = results[-1]
    mpath = jobs.job_dir(w, mres["job_id"])
    ke = (
        read_ke(mpath / "ke.dat", base.process.clearance)
        if (mpath / "ke.dat").is_file()
        else pd.DataFrame(columns=KE_COLUMNS)
    )
    if ke.empty:
        notes.append(f"moment run {mres['job_id']} ({mres['status']}) left no KE series")
        series = pd.DataFrame(columns=MOMENT_COLUMNS)
        moment: dict[str, Any] = {
            k: math.nan for k in ("t_clear", "t_ke", "t_rest", "t_rpa", "t_star", "rpa_final", "rpa_at_t_star")
        }
        moment["note"] = "no KE series"
    else:
        series = dump_series(mpath, mcase, ke)
        moment = settle_moment(series, ke, base.process.ke_threshold, tolerance)
    adaptive = ref.get("sim_time") if ref.get("status") == jobs.VALID else None
    moment.update(
        {
            "fixed_moment": float(fixed_moment),
            "dump_interval": float(dump_interval),
            "rpa_at_fixed_moment": _num(mres.get("repose_angle")),
            "moment_status": mres.get("status"),
            "moment_job_id": mres.get("job_id"),
            "adaptive_stop": _num(adaptive),
            "rpa_at_adaptive_stop": _num(ref.get("repose_angle")) if ref.get("status") == jobs.VALID else math.nan,
            "adaptive_job_id": ref.get("job_id"),
            "adaptive_status": ref.get("status"),
            "lift_start_time": _num(mres.get("lift_start_time")),
            "speed": v0,
        }
    )
    if mres.get("status") != jobs.VALID:
        notes.append(f"moment run {mres['job_id']}: {mres['status']} {mres.get('message', '')}".rstrip())
    if ref.get("status") != jobs.VALID:
        notes.append(f"adaptive reference run {ref.get('job_id')}: {ref.get('status')} {ref.get('message', '')}")
    elif adaptive is not None and adaptive >= fixed_moment:
        notes.append(
            f"the fixed moment {fixed_moment:g} s is not past the adaptive stop {adaptive:.3g} s; "
            f"raise --fixed-moment to see the pile at rest"
        )
    if moment.get("note"):
        notes.append(f"moment: {moment['note']}")
    files["moment"] = out_dir / "moment.csv"
    files["moment_ke"] = out_dir / "moment_ke.csv"
    atomic_write_csv(files["moment"], series)
    atomic_write_csv(files["moment_ke"], ke)
    files["moment_png"] = moment_figure(
        ke, series, moment, base.process.ke_threshold, tolerance, out_dir / "moment.png"
    )

    # ---- recommendation
    rec = recommendation_table(speed, anova, moment, base.process.ke_threshold, tolerance)
    files["recommendation"] = out_dir / "recommendation.csv"
    atomic_write_csv(files["recommendation"], rec)
    return StudyOutput(
        case.name,
        w,
        speeds_l,
        repeats,
        float(tolerance),
        alpha,
        runs,
        summary,
        anova,
        speed,
        moment,
        series,
        rec,
        files,
        failed,
        notes,
    )


def recommendation_table(speed: dict, anova: dict, moment: dict, threshold: float, tolerance: float) -> pd.DataFrame:
    p = anova.get("p", math.nan)
    sig = "n/a" if p != p else ("significant" if p < anova.get("alpha", 0.05) else "not significant")
    t_star, fixed = moment.get("t_star", math.nan), moment.get("fixed_moment", math.nan)
    rpa_t, rpa_f = moment.get("rpa_at_t_star", math.nan), moment.get("rpa_at_fixed_moment", math.nan)
    rows = [
        {
            "item": "lift_speed",
            "value": speed.get("speed", math.nan),
            "unit": "m/s",
            "repose_angle": speed.get("repose_angle", math.nan),
            "rule": speed.get("rule", ""),
            "detail": f"{speed.get('detail', '')}; ANOVA across speeds p {p:.3g} ({sig})",
        },
        {
            "item": "measurement_moment",
            "value": round(t_star, 3) if t_star == t_star else t_star,
            "unit": "s",
            "repose_angle": rpa_t,
            "rule": (
                f"first dump time after which the tube is clear, the total KE stays below {threshold:g} J and "
                f"the RPA stays within {tolerance:g} deg of its value at the end ({fixed:g} s)"
            ),
            "detail": (
                f"tube clear {moment.get('t_clear', math.nan):.3g} s, KE below threshold from "
                f"{moment.get('t_ke', math.nan):.3g} s, RPA stable from {moment.get('t_rpa', math.nan):.3g} s; "
                f"speed {moment.get('speed', math.nan):g} m/s, seed 0"
                + (f"; {moment['note']}" if moment.get("note") else "")
            ),
        },
        {
            "item": "fixed_moment",
            "value": fixed,
            "unit": "s",
            "repose_angle": rpa_f,
            "rule": "given (--fixed-moment), for comparison",
            "detail": (
                f"RPA at t* minus RPA at the fixed moment: {rpa_t - rpa_f:+.3g} deg; "
                f"t* saves {fixed - t_star:.3g} s of simulated time"
                if t_star == t_star and rpa_f == rpa_f
                else "t* undefined"
            ),
        },
        {
            "item": "adaptive_stop",
            "value": moment.get("adaptive_stop", math.nan),
            "unit": "s",
            "repose_angle": moment.get("rpa_at_adaptive_stop", math.nan),
            "rule": "the case's adaptive stop: KE below the threshold for the hold time after the tube cleared",
            "detail": f"job {moment.get('adaptive_job_id')} ({moment.get('adaptive_status')}), seed 0",
        },
    ]
    return pd.DataFrame(rows, columns=RECOMMENDATION_COLUMNS)


def _run_row(speed: float, rep: int, case: Case, r: dict) -> dict:
    sim, lift = _num(r.get("sim_time")), _num(r.get("lift_start_time"))
    ok = r.get("status") == jobs.VALID
    seed = r.get("seed")  # the retry's (seed + 1000 k) when the first attempt failed
    return {
        "speed": float(speed),
        "repeat": rep,
        "seed": int(seed) if isinstance(seed, int) else rep,
        "repose_angle": _num(r.get("repose_angle")) if ok else math.nan,
        "sim_time": sim,
        "time_to_rest": sim - lift if ok else math.nan,
        "wall_time": _num(r.get("wall_time")),
        "peak_memory_mb": _num(r.get("peak_memory_mb")),
        "status": r.get("status"),
        "job_id": r.get("job_id"),
        "lift_start_time": lift,
        "max_time": case.process.max_time,
        "stop_reason": r.get("stop_reason"),
        "message": r.get("message") or "",
    }


def _valid(runs: pd.DataFrame) -> pd.DataFrame:
    return runs[read_ok(runs)]


def _num(v) -> float:
    try:
        v = float(v)
    except (TypeError, ValueError):
        return math.nan
    return v


def _mean(s: pd.Series) -> float:
    s = pd.to_numeric(s, errors="coerce").dropna()
    return float(s.mean()) if len(s) else math.nan


def _sd(s: pd.Series) -> float:
    s = pd.to_numeric(s, errors="coerce").dropna()
    return float(s.std(ddof=1)) if len(s) > 1 else math.nan


# --------------------------------------------------------------------------- figures
def lift_speed_figure(
    runs: pd.DataFrame, summary: pd.DataFrame, anova: dict, recommended: float | None, path: str | Path
) -> Path:
    """Figure 8: (a) RPA mean +/- sd and each run vs speed; (b) wall time and peak memory vs speed."""
    from ..plots import plt, save_figure

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6.4, 6.6), sharex=True)
    ok = _valid(runs)
    a1.plot(ok["speed"], ok["repose_angle"], "o", color="0.6", markersize=4, label="runs")
    s = summary[summary["n_valid"] > 0]
    a1.errorbar(
        s["speed"],
        s["repose_angle_mean"],
        yerr=s["repose_angle_sd"].fillna(0.0),
        fmt="s-",
        color="#1b9e77",
        capsize=4,
        label="mean ± sd",
    )
    p = anova.get("p", math.nan)
    a1.set_title(
        "Effect of the lift speed"
        + (f" (one-way ANOVA p = {p:.3g})" if p == p else " (ANOVA n/a: fewer than 2 runs per speed)"),
        fontsize=10,
    )
    a1.set_ylabel("repose angle / deg")
    a2.errorbar(
        s["speed"],
        s["wall_time_mean"],
        yerr=s["wall_time_sd"].fillna(0.0),
        fmt="o-",
        color="#d95f02",
        capsize=4,
        label="wall time",
    )
    a2.set_ylabel("wall time / s", color="#d95f02")
    a2.set_xlabel("lift speed / (m/s)")
    a3 = a2.twinx()
    a3.plot(s["speed"], s["peak_memory_mb_mean"], "^--", color="#7570b3", label="peak memory")
    a3.set_ylabel("peak memory / MB", color="#7570b3")
    if recommended is not None and recommended == recommended:
        for ax in (a1, a2):
            ax.axvline(recommended, color="black", linestyle=":", linewidth=1.0)
        a1.plot([], [], ":", color="black", label=f"recommended {recommended:g} m/s")
    a1.legend(fontsize=8, loc="best")
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, Path(path), dpi=130)


def moment_figure(
    ke: pd.DataFrame, series: pd.DataFrame, moment: dict, threshold: float, tolerance: float, path: str | Path
) -> Path:
    """Figure 10: (a) total KE (log) vs time with the threshold; (b) RPA vs time at the dumps."""
    from ..plots import plt, save_figure

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7.0, 6.6), sharex=True)
    if len(ke):
        pos = ke[ke["ke_total"] > 0]
        a1.semilogy(pos["time"], pos["ke_total"], color="#1b9e77", linewidth=1.0, label="total KE")
    a1.axhline(threshold, color="red", linestyle="--", linewidth=1.0, label=f"threshold {threshold:g} J")
    marks = [
        ("lift_start_time", "lift start", "0.5", "-."),
        ("t_clear", "tube clear", "#7570b3", "-."),
        ("adaptive_stop", "adaptive stop", "#d95f02", "--"),
        ("t_star", "t*", "black", "-"),
        ("fixed_moment", "fixed moment", "0.3", ":"),
    ]
    for key, label, colour, style in marks:
        t = moment.get(key, math.nan)
        if t is not None and t == t:
            for ax in (a1, a2):
                ax.axvline(t, color=colour, linestyle=style, linewidth=1.0)
            a1.plot([], [], linestyle=style, color=colour, label=f"{label} {t:.3g} s")
    a1.set_ylabel("kinetic energy / J")
    a1.set_title("Kinetic energy and repose angle against time", fontsize=10)
    a1.legend(fontsize=7, loc="lower left")
    if len(series):
        raw = series[~series["cleared"].astype(bool)]
        a2.plot(
            raw["time"],
            raw["repose_angle_raw"],
            "o",
            mfc="none",
            color="0.6",
            markersize=4,
            label="tube not clear (indicative)",
        )
        a2.plot(series["time"], series["repose_angle"], "o-", color="#1b9e77", markersize=4, label="repose angle")
        final = moment.get("rpa_final", math.nan)
        if final == final:
            a2.axhspan(
                final - tolerance, final + tolerance, color="#1b9e77", alpha=0.12, label=f"final ± {tolerance:g} deg"
            )
    a2.set_ylabel("repose angle / deg")
    a2.set_xlabel("simulated time / s")
    a2.legend(fontsize=7, loc="best")
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, Path(path), dpi=130)
