"""Noise model: the run-to-run spread of the repose angle at one point (docs/noise.md).

``rkbcal noise CASE --repeats N`` runs seeds 0..N-1 at one point and writes
``W/noise/noise.json`` and ``W/noise/noise.png``. Every stage then reads the per-run
sd through :func:`noise_level` (the measured one of this case first, else the case
field ``run.noise_sd``), and with ``--target-se`` picks its repeats per design point
with :func:`repeats_for`. The same runs give every other response's noise too (noise.json
``responses``); ``--response NAME`` puts one of them at the head of the printout.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

from ..case import Case
from ..errors import InputError
from ..limits import MAX_REPEATS

STAGE = "noise"
NOISE_JSON = "noise.json"
NOISE_PNG = "noise.png"
CONFIDENCE = 0.95


@dataclass(frozen=True)
class NoiseLevel:
    sd: float  # per-run sd of the repose angle, deg
    ci: tuple  # 95 % CI of sd (chi-square), deg; (nan, nan) when from the case field
    n: int  # runs it was measured from (0: the case field)
    source: str  # "W/noise/noise.json" or "case run.noise_sd"
    unit: str = "deg"  # the response's

    def describe(self) -> str:
        u = self.unit
        if self.n:
            return (
                f"sd {self.sd:.3g} {u} (95 % CI {self.ci[0]:.3g}..{self.ci[1]:.3g}) from {self.n} runs, {self.source}"
            )
        return f"sd {self.sd:.3g} {u} from {self.source}"


# ----------------------------------------------------------------------------- statistics
def sd_ci(sd: float, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Two-sided CI of a normal population's sd from a sample sd of n runs (chi-square, n-1 dof):
    ( s sqrt((n-1)/chi2_{1-a/2}), s sqrt((n-1)/chi2_{a/2}) )."""
    from scipy import stats

    if n < 2 or not math.isfinite(sd):
        return (math.nan, math.nan)
    a = 1.0 - confidence
    dof = n - 1
    return (sd * math.sqrt(dof / stats.chi2.ppf(1 - a / 2, dof)), sd * math.sqrt(dof / stats.chi2.ppf(a / 2, dof)))


def mean_ci(values, confidence: float = CONFIDENCE) -> tuple[float, float, float]:
    """(mean, low, high): Student-t CI of the mean; (mean, nan, nan) with fewer than 2 values."""
    import numpy as np
    from scipy import stats

    x = np.asarray(values, dtype=float)
    m = float(x.mean()) if x.size else math.nan
    if x.size < 2:
        return (m, math.nan, math.nan)
    half = float(stats.t.ppf(0.5 + confidence / 2, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return (m, m - half, m + half)


def repeats_for(sd: float, target_se: float, floor: int = 1, unit: str = "deg") -> int:
    """Repeats per design point so that the standard error of the point's mean, sd/sqrt(n),
    is at most ``target_se``: n = ceil((sd/target_se)^2), at least ``floor`` (the case's
    run.repeats), and InputError above limits.MAX_REPEATS (``unit``: the response's, for the messages)."""
    if not (target_se > 0 and math.isfinite(target_se)):
        raise InputError(
            f"value {target_se!r} is out of range; allowed: a standard error > 0 {unit}", field="--target-se"
        )
    ratio = (sd / target_se) ** 2
    n = max(int(floor), 1, math.ceil(ratio - 1e-9))  # 1e-9: (0.6/0.3)^2 is 4.000000000000001
    if n > MAX_REPEATS:
        raise InputError(
            f"value {target_se:g} {unit} needs {n} repeats per point at sd {sd:.3g} {unit}; allowed: "
            f"a standard error >= {sd / math.sqrt(MAX_REPEATS):.3g} {unit} "
            f"(at most {MAX_REPEATS} repeats)",
            field="--target-se",
        )
    return n


# ----------------------------------------------------------------------------- where noise comes from
def case_digest(case: Case) -> str:
    """SHA-256 of what makes the pile's physics, apart from the factor values: the bean, wall,
    contact, geometry, process and numerics sections and the factor symbols. The stages run
    other points of the same case, so the measured noise of one point is read for all of
    them (docs/noise.md); a change of tube, fill, bean or process makes it stale."""
    raw = case.raw
    keep = {k: raw.get(k) for k in ("bean", "wall", "contact", "geometry", "process", "numerics")}
    keep["factors"] = sorted(raw.get("factors", {}))
    # the set-up that [lab] may give instead of [geometry]/[process]
    lab = raw.get("lab", {})
    keep["lab_setup"] = {k: lab.get(k) for k in ("tube_diameter", "tube_height", "bean_count", "fill_mass")}
    blob = json.dumps(keep, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def noise_path(workdir: str | Path) -> Path:
    return Path(workdir) / STAGE / NOISE_JSON


def noise_level(case: Case, workdir: str | Path | None, response: str | None = None) -> NoiseLevel | None:
    """The per-run sd of this case: W/noise/noise.json when it was measured on this case
    (same :func:`case_digest`), else the case field run.noise_sd, else None.

    ``response``: another response than the experiment's first (the angle): its sd in noise.json's
    ``responses`` (the case field is the angle's, so no fallback)."""
    if workdir is not None:
        path = noise_path(workdir)
        if path.is_file():
            try:
                data = json.loads(path.read_text())
            except (OSError, ValueError):
                data = None
            if isinstance(data, dict) and data.get("case_digest") == case_digest(case):
                if response is not None:
                    data = (data.get("responses") or {}).get(response)
                    data = data if isinstance(data, dict) else {}
                sd = data.get("sd")
                n = data.get("n")
                ci = data.get("sd_ci") or [math.nan, math.nan]
                if isinstance(sd, (int, float)) and math.isfinite(sd) and sd > 0 and isinstance(n, int) and n >= 2:
                    where = str(path) if response is None else f"{path} (responses.{response})"
                    unit = str(data.get("unit") or "deg")
                    return NoiseLevel(float(sd), (float(ci[0]), float(ci[1])), n, where, unit)
    if response is not None:
        return None
    if case.run.noise_sd is not None:
        return NoiseLevel(float(case.run.noise_sd), (math.nan, math.nan), 0, "case run.noise_sd")
    return None


def choose_repeats(
    case: Case,
    workdir: str | Path | None,
    target_se: float,
    *,
    floor: int = 1,
    stage: str = "",
    response: str | None = None,
) -> tuple[int, str]:
    """The repeats per design point for ``--target-se`` and the line that says so.

    ``response``: the response whose sd sets them, ``target_se`` in its unit (None or the experiment's
    first: the angle's, noise.json's top level or run.noise_sd; another: noise.json's ``responses``).

    No noise known (no noise.json of this case, no run.noise_sd): InputError telling the
    user how to get one."""
    name, unit = None, "deg"
    if response is not None:
        from .. import experiments

        exp = experiments.of(case)
        resp = exp.response(response, file=case.path)
        name, unit = (None, "deg") if resp.name == exp.first_response.name else (resp.name, resp.unit)
    level = noise_level(case, workdir) if name is None else noise_level(case, workdir, response=name)
    if level is None:
        where = f" in {noise_path(workdir)}" if workdir is not None else ""
        if name is not None:  # run.noise_sd is the angle's: only a measurement gives another response's sd
            raise InputError(
                f"value {target_se:g} {unit} needs the per-run sd of {name}, and none is known{where}; "
                f"allowed: run `rkbcal noise CASE --repeats 8 --workdir W` first",
                field="--target-se",
            )
        raise InputError(
            f"value {target_se:g} deg needs the per-run sd of the angle, and none is known{where}; "
            f"allowed: run `rkbcal noise CASE --repeats 8 --workdir W` first, or set run.noise_sd "
            f"in the case",
            field="--target-se",
        )
    n = repeats_for(level.sd, target_se, floor, unit)
    upper = ""
    if level.n and math.isfinite(level.ci[1]):
        hi = max(int(floor), 1, math.ceil((level.ci[1] / target_se) ** 2 - 1e-9))
        upper = f"; at the sd's upper 95 % bound {level.ci[1]:.3g} {unit} it would be {hi}"
    floor_note = f", floor {floor}" if floor > 1 else ""
    who = f"{stage}: " if stage else ""
    line = (
        f"{who}repeats {n} per point = ceil((sd {level.sd:.3g} / target SE {target_se:g})^2){floor_note}, "
        f"noise from {level.describe()}{upper}"
    )
    return n, line


def resolve_repeats(
    workdir: str | Path | None,
    case: Case,
    repeats: int | None,
    target_se: float | None,
    *,
    floor: int = 1,
    stage: str = "",
    response: str | None = None,
) -> tuple[int | None, str | None]:
    """--repeats / --target-se of a stage: (repeats to pass on, line to print or None); ``response``: the
    response whose noise sets them (:func:`choose_repeats`)."""
    if target_se is None:
        return repeats, None
    if repeats is not None:
        raise InputError(
            f"--repeats {repeats} and --target-se {target_se:g} both given; allowed: one of them", field="--target-se"
        )
    return choose_repeats(case, workdir, target_se, floor=floor, stage=stage, response=response)


# ----------------------------------------------------------------------------- the stage
@dataclass(frozen=True, eq=False)
class NoiseOutput:
    runs: Any  # pandas DataFrame, one row per run (valid or not)
    report: dict  # what noise.json holds
    level: NoiseLevel  # the headline response's
    notes: list
    files: dict
    response: str = "repose_angle"  # the headline response (--response; the experiment's first by default)
    unit: str = "deg"  # its unit


def flank_spread(pile: Mapping | None, measurand: str = "band") -> dict:
    """Per-run estimator spread from result.json ``pile.flanks``: the number of flank fits,
    their sample sd, and sd/sqrt(n) (the standard error of their mean, the run's angle), for the
    measurand's reading of each flank (case.MEASURANDS)."""
    flanks = (pile or {}).get("flanks") if isinstance(pile, Mapping) else None
    suffix = "_whole" if measurand == "whole" else ""
    if isinstance(flanks, Mapping):  # the per-view table (columns as lists; None: a flank too sparse to fit)
        raw = [*(flanks.get("left" + suffix) or ()), *(flanks.get("right" + suffix) or ())]
    else:  # records before the per-view table: one dict per flank
        raw = [f.get("whole" if suffix else "angle") for f in flanks or () if isinstance(f, Mapping)]
    angles = [float(a) for a in raw if isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a)]
    n = len(angles)
    if n < 2:
        return {"n_flanks": n, "flank_sd": math.nan, "flank_se": math.nan}
    m = sum(angles) / n
    sd = math.sqrt(sum((a - m) ** 2 for a in angles) / (n - 1))
    return {"n_flanks": n, "flank_sd": sd, "flank_se": sd / math.sqrt(n)}


def noise_statistics(angles, flank_se=(), confidence: float = CONFIDENCE) -> dict:
    """Per-run sd with its chi-square CI, mean with its t CI, and the estimator's share of the
    variance: mean(flank_se^2) / sd^2 (an upper bound, docs/noise.md)."""
    import numpy as np

    x = np.asarray(angles, dtype=float)
    n = int(x.size)
    if n < 2:
        raise InputError(f"{n} valid run(s); allowed: at least 2 valid runs for an sd", field="--repeats")
    sd = float(x.std(ddof=1))
    mean, lo, hi = mean_ci(x, confidence)
    se = np.asarray([v for v in flank_se if v is not None and math.isfinite(v)], dtype=float)
    est_var = float(np.mean(se**2)) if se.size else math.nan
    share = est_var / (sd * sd) if se.size and sd > 0 else math.nan
    return {
        "n": n,
        "mean": mean,
        "mean_ci": [lo, hi],
        "sd": sd,
        "sd_ci": list(sd_ci(sd, n, confidence)),
        "se_of_mean": sd / math.sqrt(n),
        "confidence": confidence,
        "estimator": {
            "runs_with_flanks": int(se.size),
            "rms_flank_se": math.sqrt(est_var) if se.size else math.nan,
            "variance": est_var,
            "variance_share": share,
        },
    }


def noise(
    workdir: str | Path,
    case: str | Path | None = None,
    *,
    runner=None,
    seeds: int,
    sets: Mapping[str, Any] | None = None,
    plot: bool = True,
    response: str | None = None,
) -> NoiseOutput:
    """Run seeds 0..seeds-1 at the case's point (factor defaults after ``sets``) and measure the
    run-to-run noise; writes W/noise/noise.json, runs.csv and noise.png (see docs/noise.md).

    ``case`` None: W's case.toml. W's case.toml is never written or replaced. ``runner``: the run
    context (None: :class:`rkbcal.run.runner.Runner` with the library's defaults).

    ``response``: the headline response (None: the experiment's first, the angle). The runs and noise.json
    are the same whichever it is (a run yields every response; the angle's statistics stay at the top level,
    every other response's under ``responses``); another response adds ``headline_response``, its
    ``repeats_for_target_se`` (in its unit) and ``seeds`` to its entry, and noise.png shows it."""
    import pandas as pd

    from .. import experiments
    from ..case import load_case
    from ..limits import check_int
    from ..run import jobs
    from ..run.runner import runner_for
    from ..run.workdir import CASE_NAME, read_ok, stage_dir
    from ..util import atomic_write_csv, atomic_write_json
    from . import failed_runs

    seeds = check_int(seeds, 2, MAX_REPEATS, field="--repeats", what="a number of seeds")
    w = Path(workdir)
    case_path = case
    if case_path is None:
        if not (w / CASE_NAME).is_file():
            raise InputError(
                f"no {CASE_NAME} in the work directory; allowed: `rkbcal noise CASE --workdir W`",
                file=str(w),
                field="case",
            )
        case_path = w / CASE_NAME
    case = load_case(case_path, dict(sets or {}))
    exp = experiments.of(case)
    resp = exp.response(response, file=case.path)  # an unknown name: one line, before any run
    headline = None if resp.name == exp.first_response.name else resp.name
    point = {f.symbol: float(cast(float, f.default)) for f in case.factors}  # a case factor's default is set
    design = pd.DataFrame([{"point": 1, **point}])
    runs = runner_for(w, runner).run_points(case, design, stage=STAGE, repeats=seeds)
    failed = failed_runs(runs, exp.first_response.name)
    notes = [f"seed {f['seed']}: {f['status']} {f['message']} (job {f['job_id']})" for f in failed]
    per_run = []
    for r in runs.itertuples():
        res = jobs.load_result(jobs.job_dir(w, r.job_id)) if isinstance(r.job_id, str) else None
        res = res or {}
        spread = flank_spread(res.get("pile"), case.lab.measurand)
        per_run.append({"cpu_time": res.get("cpu_time"), "wall_time_result": res.get("wall_time"), **spread})
    extra = pd.DataFrame(per_run, index=runs.index)
    runs = pd.concat([runs, extra], axis=1)
    first = exp.first_response  # noise.json's top level: the raising cylinder's angle, a hopper's flow rate
    ok = runs[read_ok(runs, first.name)]
    out = stage_dir(w, STAGE)
    paths = {"runs": out / "runs.csv", "report": out / NOISE_JSON}
    atomic_write_csv(paths["runs"], runs)
    if len(ok) < 2:
        raise InputError(
            f"{len(ok)} of {len(runs)} runs valid; allowed: at least 2 valid runs for an sd (see {paths['runs']})",
            file=str(case_path),
            field="--repeats",
        )
    st = noise_statistics(ok[first.name].to_numpy(dtype=float), ok["flank_se"].to_numpy(dtype=float))
    share = st["estimator"]["variance_share"]
    if math.isfinite(share) and share > 1:
        notes.append(
            f"the flank spread ({st['estimator']['rms_flank_se']:.3g} deg) exceeds the run-to-run sd: "
            f"with {st['n']} runs the sd is itself uncertain (95 % CI {st['sd_ci'][0]:.3g}.."
            f"{st['sd_ci'][1]:.3g} deg)"
        )

    def _stat(col):
        v = pd.to_numeric(ok[col], errors="coerce").dropna()
        return {
            "mean": float(v.mean()) if len(v) else math.nan,
            "total": float(v.sum()) if len(v) else math.nan,
            "runs": int(len(v)),
        }

    cost = {"cpu_time_s": _stat("cpu_time"), "wall_time_s": _stat("wall_time_result"), "sim_time_s": _stat("sim_time")}
    others = response_noise(ok, case)
    examples = {}
    if first.unit == "deg":  # an angle's example SEs, deg; another response's: shares of its mean
        for se in (0.5, 0.3, 0.22, 0.1):
            examples[f"{se:g}"] = math.ceil((st["sd"] / se) ** 2 - 1e-9)
    else:
        examples = se_examples(st["sd"], st["mean"])
    if headline is not None:
        head = others[headline]
        if head["n"] < 2:
            raise InputError(
                f"{head['n']} of {len(ok)} valid runs read {headline}; allowed: at least 2 for an sd "
                f"(see {paths['runs']})",
                file=str(case_path),
                field="--response",
            )
        head["seeds"] = [int(s) for s, v in zip(ok["seed"], ok[headline]) if _finite(v)]
        head["repeats_for_target_se"] = se_examples(head["sd"], head["mean"])
    report = {
        "stage": STAGE,
        "case": case.name,
        **({"headline_response": headline} if headline is not None else {}),
        "measurand": case.lab.measurand,
        "case_file": str(case_path),
        "case_digest": case_digest(case),
        "point": point,
        "point_names": {f.symbol: f.name for f in case.factors},
        "seeds": list(range(seeds)),
        "n_runs": int(len(runs)),
        "n_failed": int(len(runs) - len(ok)),
        "angles": [float(a) for a in ok[first.name]],  # the first response's values (the name: older readers)
        "angle_seeds": [int(s) for s in ok["seed"]],
        **st,
        "cost": cost,
        "responses": others,
        "repeats_for_target_se": examples,
        "method": {
            "sd": "sample sd (ddof 1) of the valid runs' repose angles",
            "sd_ci": "chi-square: s*sqrt((n-1)/chi2(1-a/2, n-1)) .. s*sqrt((n-1)/chi2(a/2, n-1))",
            "mean_ci": "Student t, n-1 dof",
            "estimator": "per run sd/sqrt(n) of the pile.flanks angles of result.json (the standard error of "
            "the mean of the flank fits); variance_share = mean(se^2) / sd^2, an upper bound "
            "if the flank fits are independent (real pile asymmetry counts as estimator error)",
        },
        "notes": notes,
    }
    if plot:
        paths["plot"] = noise_plot(report, out / NOISE_PNG, headline)
    atomic_write_json(paths["report"], report)
    if headline is None:
        level = NoiseLevel(st["sd"], tuple(st["sd_ci"]), st["n"], str(paths["report"]), first.unit)
    else:
        h = others[headline]
        level = NoiseLevel(h["sd"], tuple(h["sd_ci"]), h["n"], f"{paths['report']} (responses.{headline})", resp.unit)
    return NoiseOutput(runs, report, level, notes, paths, resp.name, resp.unit)


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


SE_FRACTIONS = (0.02, 0.01, 0.005, 0.002)  # of the mean: a response's example standard errors


def se_examples(sd: float, mean: float) -> dict[str, int]:
    """Repeats per point, ceil((sd/SE)^2), for the example standard errors of a response other than the angle
    (whose examples are 0.5, 0.3, 0.22 and 0.1 deg): 2, 1, 0.5 and 0.2 % of its mean, to 2 significant
    figures, in its unit (keys as ``%g``); none when the mean is 0 or not finite."""
    if not (math.isfinite(mean) and mean != 0 and math.isfinite(sd)):
        return {}
    out: dict[str, int] = {}
    for f in SE_FRACTIONS:
        se = float(f"{abs(mean) * f:.2g}")
        out[f"{se:g}"] = math.ceil((sd / se) ** 2 - 1e-9)
    return out


def response_noise(ok, case: Case) -> dict[str, dict]:
    """The same statistics (mean with its t CI, per-run sd with its chi-square CI) for each response of the
    case's experiment after the first, from the valid runs that read it (None where too few did)."""
    from .. import experiments

    out: dict[str, dict] = {}
    for r in experiments.of(case).responses[1:]:
        col = ok[r.name] if r.name in ok.columns else None
        values = [float(v) for v in col if _finite(v)] if col is not None else []
        quality = ok[f"{r.name}_quality"].astype("string").fillna("") if f"{r.name}_quality" in ok.columns else None
        poor = int(quality.str.startswith("poor").sum()) if quality is not None else 0
        rec: dict = {"unit": r.unit, "title": r.title, "values": values, "n_poor": poor}
        if len(values) >= 2:
            st = noise_statistics(values)
            rec.update({k: st[k] for k in ("n", "mean", "mean_ci", "sd", "sd_ci", "se_of_mean")})
        else:
            rec["n"] = len(values)
        out[r.name] = rec
    return out


def noise_plot(report: Mapping, path: str | Path, response: str | None = None) -> Path:
    """Strip of the per-seed angles over a histogram, the mean with its 95 % CI and +-1 sd
    (``response``: another response's, from ``report["responses"]``, in its unit)."""
    import numpy as np

    from ..plots import plt, save_figure

    rec = report if response is None else report["responses"][response]
    x = np.asarray(report["angles"] if response is None else rec["values"], dtype=float)
    mean, (lo, hi), sd = rec["mean"], rec["mean_ci"], rec["sd"]
    u, fmt = ("°", ".2f") if response is None else (f" {rec['unit']}", ".4g")
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(6.4, 4.6), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    ax.hist(x, bins=max(3, min(20, len(x) // 2)), color="#9ecae1", edgecolor="#3182bd")
    ax.axvline(mean, color="black", label=f"mean {mean:{fmt}}{u}")
    ax.axvspan(lo, hi, color="orange", alpha=0.35, label=f"95 % CI of the mean {lo:{fmt}}..{hi:{fmt}}{u}")
    ax.axvline(mean - sd, color="grey", linestyle="--")
    ax.axvline(
        mean + sd,
        color="grey",
        linestyle="--",
        label=f"± sd {sd:.2f}{u} (95 % CI {rec['sd_ci'][0]:.2f}..{rec['sd_ci'][1]:.2f})",
    )
    ax.set_ylabel("runs")
    ax.legend(fontsize=7)
    ax.set_title(f"{report['case']}: {rec['n']} seeds at one point")
    seeds = (report.get("angle_seeds") if response is None else rec.get("seeds")) or list(range(len(x)))
    bx.scatter(x, seeds, color="#3182bd", zorder=3)
    bx.errorbar([mean], [-0.8], xerr=[[mean - lo], [hi - mean]], fmt="o", color="black", capsize=4)
    bx.set_ylabel("seed")
    bx.set_xlabel("repose angle, deg" if response is None else f"{rec['title']}, {rec['unit']}")
    bx.grid(True, alpha=0.3)
    return save_figure(fig, path)
