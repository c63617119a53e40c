"""One self-contained HTML report of a work directory (``rkbcal report``).

Reads what the stages wrote under W (case.toml, lab/, screen/, ascent/, ccd/,
optimize/, calibrate/, validate/, study/, pipeline/full_run.json and every
jobs/<id>/result.json) and renders ``templates/report.html.j2`` (Jinja2,
StrictUndefined, autoescape) with the figures embedded as base64 data URIs, so
the one file can be mailed or archived.  It never runs anything.

A stage without output is shown as "not run"; a stage whose files cannot be
read is shown with the reason (the rest of the report still renders).  A W
without ``case.toml`` is an InputError.

Cost: the distinct finished jobs in ``W/jobs`` and, per stage, the distinct
job ids of its runs table (a run shared by two stages -- the ascent's start is
the screening's centre point -- counts once in the total).  CPU-hours are the
sum over ``W/jobs/*/result.json`` of ``wall_time x mpi_ranks``.
"""

from __future__ import annotations

import base64
import datetime as _dt
import json
import math
import platform
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from types import MappingProxyType
from typing import Any

import pandas as pd

from . import __version__
from .case import Case, target_line
from .errors import InputError
from .run import jobs, lock
from .run.workdir import CASE_NAME, read_ok
from .util import atomic_write_text, fmt_num, template_dir

TEMPLATE = "report.html.j2"
TEMPLATE_DIR = template_dir()
REPORT_NAME = "report.html"
RUN_STAGES = ("screen", "ascent", "ccd", "calibrate", "validate", "study")
NOT_RUN = "not run"
EXTERNAL = "external"
KEY_LABELS = MappingProxyType(
    {
        "lab": "Lab",
        "screen": "Screening",
        "ascent": "Steepest ascent",
        "ccd": "Response surface (CCD)",
        "optimize": "Optimisation",
        "calibrate": "Direct calibration",
        "validate": "Validation",
        "study": "Process study",
    }
)


# --------------------------------------------------------------------------- formatting


# a report cell: util.fmt_num with an en dash for a missing value, yes/no, whole numbers as integers
num = partial(fmt_num, nan="–", cell=True)
pvalue = partial(fmt_num, fmt=".3g", nan="–", cell=True)


def point_text(values: Mapping[str, float], fmt: str = ".4g") -> str:
    return ", ".join(f"{s} = {num(v, fmt)}" for s, v in values.items())


@dataclass
class Table:
    columns: list[str]
    rows: list[list[str]]
    marked: list[bool]  # rows drawn highlighted (best step, significant term, recommended point)
    caption: str = ""
    text: list[bool] | None = None  # per column: text (left-aligned) rather than numbers


# column names of the stages' CSV files, as a reader wants them in a table's header; a column not
# named here is shown with its underscores as spaces, "X_coded" as "X coded"
HEADERS = MappingProxyType(
    {
        "sum_sq": "sum of squares",
        "mean_sq": "mean square",
        "half_range": "half range",
        "coded_se": "SE coded",
        "coded_p": "p coded",
        "natural_se": "SE natural",
        "n_valid": "valid runs",
        "n_runs": "runs",
        "welch_t": "Welch t",
        "welch_df": "Welch df",
        "welch_p": "Welch p",
        "welch_verdict": "Welch verdict",
        "onesample_t": "one-sample t",
        "onesample_df": "one-sample df",
        "onesample_p": "one-sample p",
        "onesample_verdict": "one-sample verdict",
        "mean_ci_low": "mean CI low °",
        "mean_ci_high": "mean CI high °",
        "relative_error_ci_low_percent": "RE CI low %",
        "relative_error_ci_high_percent": "RE CI high %",
        "tost_p": "TOST p",
        "tost_welch_p": "TOST p (Welch)",
        "onesample_power_margin": "power, one-sample",
        "welch_power_margin": "power, Welch",
        "tost_n_needed": "runs for TOST power 0.8",
        "tost_verdict": "TOST verdict",
        "tost_note": "TOST note",
        "repose_angle": "RPA °",
        "repose_angle_left": "left °",
        "repose_angle_right": "right °",
        "repose_angle_band": "band fit °",
        "repose_angle_whole": "whole fit °",
        "sim_time": "simulated s",
        "wall_time": "wall s",
        "cpu_time": "CPU-s",
        "job_id": "job",
        "external_rows": "rows from --results",
        "distinct_jobs": "distinct jobs",
        "not_in_earlier_stage": "new in this stage",
        "cpu_hours": "CPU-hours",
    }
)


def header(column: str) -> str:
    """A CSV column's name as a table header (:data:`HEADERS`)."""
    if column in HEADERS:
        return HEADERS[column]
    if column.endswith("_coded"):
        return f"{column[: -len('_coded')]} coded"
    return column.replace("_", " ")


def table(
    frame: pd.DataFrame,
    columns: Sequence[str] | None = None,
    *,
    headers: Mapping[str, str] | None = None,
    formats: Mapping[str, Callable[[Any], str]] | None = None,
    mark: Iterable[bool] | None = None,
    caption: str = "",
) -> Table:
    cols = [c for c in (columns or list(frame.columns)) if c in frame.columns]
    headers = dict(headers or {})
    formats = dict(formats or {})
    rows = [[formats.get(c, num)(r[c]) for c in cols] for _, r in frame.iterrows()]
    marked = [bool(m) for m in mark] if mark is not None else [False] * len(rows)
    text = [not (pd.api.types.is_numeric_dtype(frame[c]) and not pd.api.types.is_bool_dtype(frame[c])) for c in cols]
    return Table([headers.get(c, header(c)) for c in cols], rows, marked, caption, text)


def kv_table(items: Iterable[tuple[str, Any]], caption: str = "") -> Table:
    rows = [[k, v if isinstance(v, str) else num(v)] for k, v in items]
    return Table(["quantity", "value"], rows, [False] * len(rows), caption, [True, True])


def data_uri(path: Path) -> str | None:
    if not path.is_file():
        return None
    kind = {"png": "image/png", "jpg": "image/jpeg", "jpeg": "image/jpeg", "svg": "image/svg+xml"}.get(
        path.suffix.lower().lstrip("."), "application/octet-stream"
    )
    return f"data:{kind};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _read_csv(path: Path) -> pd.DataFrame:
    try:
        return pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a readable CSV ({str(exc).splitlines()[0]})") from None


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: not a JSON object")
    return data


def _symbols(frame: pd.DataFrame) -> list[str]:
    return [c for c in frame.columns if len(c) == 1 and c.isupper()]


def _point_means(runs: pd.DataFrame, response: str = "repose_angle") -> pd.DataFrame:
    """Per design point: the response's mean (column ``RPA``, the angle's name in the paper), sd and count."""
    ok = runs[read_ok(runs, response)]
    g = ok.groupby("point")[response]
    return pd.DataFrame({"RPA": g.mean(), "RPA_sd": g.std(), "n": g.count()})


def _with_rpa(design: pd.DataFrame, runs: pd.DataFrame | None, response: str = "repose_angle") -> pd.DataFrame:
    out = design.copy()
    if runs is not None and "point" in runs.columns and response in runs.columns:
        m = _point_means(runs, response)
        out["RPA"] = out["point"].map(m["RPA"])
        out["RPA_sd"] = out["point"].map(m["RPA_sd"])
        out["n"] = out["point"].map(m["n"]).fillna(0).astype(int)
    return out


# --------------------------------------------------------------------------- sections


class _NotRun(Exception):
    """A stage folder without its outputs."""


@dataclass
class Section:
    key: str
    title: str
    status: str = NOT_RUN  # "done", "not run", or "unreadable: ..."
    intro: str = ""
    facts: Table | None = None
    tables: list[Table] = field(default_factory=list)
    figures: list[dict] = field(default_factory=list)  # {"title", "src"}
    notes: list[str] = field(default_factory=list)
    key_figure: str = ""  # the one line for the key-figures box
    equation: str = ""  # ccd: the fitted model, coded units
    equation_natural: str = ""
    raw: str = ""  # case: the TOML text

    @property
    def done(self) -> bool:
        return self.status == "done"


def _section(key: str, title: str, builder: Callable[[Section], None], needed: Path) -> Section:
    s = Section(key, title, tables=[], figures=[], notes=[])
    if not needed.exists():
        return s
    try:
        builder(s)
        s.status = "done"
    except _NotRun:
        s.tables, s.figures, s.facts = [], [], None
    except (ValueError, KeyError, TypeError, IndexError, OSError) as exc:
        s.status = f"unreadable: {type(exc).__name__}: {exc}"
        s.tables, s.figures, s.facts = [], [], None
    return s


def _figure(s: Section, title: str, path: Path) -> None:
    uri = data_uri(path)
    if uri:
        s.figures.append({"title": title, "src": uri, "file": path.name})


def _case_section(w: Path, case) -> Section:
    s = Section("case", "Case", status="done", tables=[], figures=[], notes=[])
    from .case import case_summary

    info = case_summary(case)
    s.intro = case.description or ""
    lab = case.lab
    s.facts = kv_table(
        [
            ("name", case.name),
            ("file", str(w / CASE_NAME)),
            (
                "beans",
                f"{info['bean_count']} × {info['spheres_per_bean']} spheres (length {info['bean_length_mm']} mm)",
            ),
            (
                "cylinder",
                f"{case.geometry.cylinder_diameter * 1000:g} mm × {case.geometry.cylinder_height * 1000:g} mm",
            ),
            ("lift speed", f"{case.process.lift_speed:g} m/s"),
            ("time step", f"{info['timestep_s']:.4g} s ({info['timestep_fraction']:g} of Rayleigh)"),
            ("lab set-up", ("" if case.lab.setup_stated else "⚠ ") + info["lab_setup"]),
            (
                "rolling model",
                f"{info['rolling_model']}; D and G in the {info['rolling_convention']} convention "
                f"(deck: D × {info['rolling_scale']['factor_pp']:.4g}, "
                f"G × {info['rolling_scale']['factor_pw']:.4g})",
            ),
            ("repeats / MPI ranks / alpha", f"{case.run.repeats} / {case.run.mpi_ranks} / {case.run.alpha:g}"),
            (
                "measured repose angle",
                f"{num(lab.repose_angle_mean)}° (readings: {', '.join(num(v) for v in lab.repose_angles) or 'none'})",
            ),
        ]
    )
    rows = [
        {"symbol": f.symbol, "name": f.name, "default": f.default, "low": f.low, "high": f.high} for f in case.factors
    ]
    s.tables.append(table(pd.DataFrame(rows), caption="Factors (Table 2): default and Plackett-Burman levels"))
    s.raw = (w / CASE_NAME).read_text()
    return s


def _lab(s: Section, w: Path, case: Case) -> None:
    d = w / "lab"
    summ = _read_csv(d / "summary.csv")
    s.tables.append(
        table(
            summ,
            ["quantity", "pair", "mean", "sd", "n", "ci95_low", "ci95_high", "unit"],
            caption="Lab properties (mean, sample sd, 95 % confidence interval)",
        )
    )
    if (d / "repose.csv").is_file():
        s.tables.append(
            table(
                _read_csv(d / "repose.csv"),
                ["photo", "file", "left", "right", "mean", "left_r2", "right_r2"],
                caption="Repose angle per photograph",
            )
        )
    rep = summ[summ["quantity"] == "repose_angle"]
    s.key_figure = f"{len(summ)} quantities, no repose angle photographs"
    if len(rep):
        lab_mean, target = float(rep["mean"].iloc[0]), case.lab.repose_angle_mean
        s.key_figure = f"lab repose angle {num(lab_mean)}° (n {int(rep['n'].iloc[0])})"
        if not math.isclose(lab_mean, target, abs_tol=0.005):
            s.key_figure += f": not the target; the stages target the case's {num(target)}° (lab.repose_angle_mean)"
            s.notes.append(
                f"the lab readings give {num(lab_mean)}° but the case's lab.repose_angle_mean is {num(target)}°, "
                f"which every stage targets; paste {w / 'lab'}/case-fragment.toml into the case to target the readings"
            )
    _figure(s, "Bean dimensions (Figure 7)", d / "dimensions.png")


def _screen(s: Section, w: Path) -> None:
    d = w / "screen"
    summary = _read_json(d / "summary.json")
    design = _read_csv(d / "design.csv")
    runs = _read_csv(d / "runs.csv") if (d / "runs.csv").is_file() else None
    syms = [c for c in _symbols(design)]
    response = str(summary.get("response") or "repose_angle")  # summaries before there were several: the angle
    t3 = _with_rpa(design, runs, response)
    head = "RPA °" if response == "repose_angle" else f"{response} ({summary.get('unit') or '?'})"
    s.tables.append(
        table(
            t3,
            ["point", "kind", *syms, "RPA", "RPA_sd", "n"],
            headers={"RPA": head, "RPA_sd": "sd"},
            caption="Plackett-Burman design and response (Table 3; natural units, B in Pa)",
        )
    )
    eff = _read_csv(d / "effects.csv")
    s.tables.append(
        table(
            eff,
            ["rank", "symbol", "name", "coefficient", "effect", "t", "sum_sq", "F", "p", "significant"],
            formats={"p": pvalue},
            mark=eff["significant"].astype(bool),
            caption=f"Effects and significance (Table 4), alpha {num(summary.get('alpha'))}",
        )
    )
    anova = _read_csv(d / "anova.csv")
    s.tables.append(table(anova, formats={"p": pvalue}, caption="Main-effects ANOVA"))
    sig = list(summary.get("significant") or [])
    s.facts = kv_table(
        [
            (
                "runs",
                f"{summary.get('n_runs')} ({summary.get('n_valid')} valid)"
                + (f", external results {summary['external_results']}" if summary.get("external_results") else ""),
            ),
            ("R² / adj R²", f"{num(summary.get('r2'), '.4f')} / {num(summary.get('adj_r2'), '.4f')}"),
            ("Pareto order", " > ".join(summary.get("pareto_order") or [])),
            ("significant factors", ", ".join(sig) or "none"),
        ]
    )
    s.key_figure = f"significant factors: {', '.join(sig) or 'none'}"
    _figure(s, "Pareto chart of standardised effects (Figure 11)", d / "pareto.png")


# the ascent's sign (summary.json "sign", may be absent) in words
_DIRECTIONS: Mapping[Any, str] = MappingProxyType({1: "ascent", -1: "descent", 0: "given steps"})


def _ascent(s: Section, w: Path) -> None:
    d = w / "ascent"
    summary = _read_json(d / "summary.json")
    path = _read_csv(d / "path.csv")
    region = _read_csv(d / "region.csv")
    moved = list(summary.get("symbols") or region["symbol"])
    path["RE_percent"] = 100 * path["relative_error"]
    s.tables.append(
        table(
            path,
            [
                "point",
                "step",
                *moved,
                *[f"{m}_coded" for m in moved],
                "repose_angle",
                "repose_angle_sd",
                "n",
                "RE_percent",
                "best",
            ],
            headers={"repose_angle": "RPA °", "repose_angle_sd": "sd", "RE_percent": "RE %"},
            formats={"RE_percent": lambda v: num(v, ".2f")},
            mark=path["best"].astype(bool),
            caption="Steepest-ascent path (Table 5)",
        )
    )
    s.tables.append(table(region, caption="Region for the CCD (the steps bracketing the best one)"))
    reg_text = region_text(region)
    s.facts = kv_table(
        [
            ("moved factors", ", ".join(moved)),
            (
                "direction",
                _DIRECTIONS.get(summary.get("sign"), "–")
                + (f", base {summary['base']}, step {num(summary.get('step'))} coded" if summary.get("base") else ""),
            ),
            (
                "best step",
                f"point {summary.get('best_point')}: RPA {num(summary.get('best_repose_angle'))}° "
                f"(RE {num(100 * float(summary.get('best_relative_error', math.nan)), '.2f')} %)",
            ),
            ("region", reg_text),
        ]
    )
    s.notes.extend(summary.get("notes") or [])
    s.key_figure = f"region {reg_text}"


def region_text(region: pd.DataFrame) -> str:
    return ", ".join(f"{r.symbol} {num(r.low)}..{num(r.high)}" for r in region.itertuples())


def _ccd(s: Section, w: Path) -> None:
    d = w / "ccd"
    model = _read_json(d / "model.json")
    design = _read_csv(d / "design.csv")
    runs = _read_csv(d / "runs.csv") if (d / "runs.csv").is_file() else None
    moved = [f["symbol"] for f in model["factors"]]
    t6 = _with_rpa(design, runs)
    s.tables.append(
        table(
            t6,
            ["point", "kind", *moved, *[f"{m}_coded" for m in moved], "RPA", "RPA_sd", "n"],
            headers={"RPA": "RPA °", "RPA_sd": "sd"},
            caption=f"Central composite design and response (Table 6), alpha {num(model.get('alpha'))}",
        )
    )
    coef = _read_csv(d / "coefficients.csv")
    s.tables.append(
        table(
            coef,
            formats={"coded_p": pvalue, "natural": lambda v: num(v, ".6g"), "natural_se": lambda v: num(v, ".4g")},
            mark=coef["coded_p"] < float(model.get("significance_level") or 0.05),
            caption="Quadratic model coefficients, coded and natural units (Eq. 4)",
        )
    )
    anova = _read_csv(d / "anova.csv")
    s.tables.append(
        table(
            anova,
            formats={"p": pvalue},
            mark=anova["significant"].astype(bool) if "significant" in anova else None,
            caption="ANOVA of the quadratic model",
        )
    )
    st = model["statistics"]
    can = model.get("canonical") or {}
    coded = model["coefficients"]["coded"]
    terms = list(model.get("terms") or coded)
    s.equation = "RPA = " + _equation(coded, terms, ".4g")
    s.equation_natural = "RPA = " + _equation(model["coefficients"]["natural"], terms, ".6g")
    s.facts = kv_table(
        [
            (
                "observations",
                f"{st.get('n_obs')} at {st.get('n_points')} points ({model.get('n_valid')} valid of "
                f"{model.get('n_runs')})",
            ),
            ("R²", num(st.get("r2"), ".4f")),
            ("adj R²", num(st.get("adj_r2"), ".4f")),
            ("pred R² (PRESS)", f"{num(st.get('pred_r2'), '.4f')} ({num(st.get('press'))})"),
            ("model F, p", f"{num(st.get('model_F'))}, {pvalue(st.get('model_p'))}"),
            (
                "lack of fit F, p",
                f"{num(st.get('lack_of_fit_F'))}, {pvalue(st.get('lack_of_fit_p'))} "
                f"(df {st.get('df_lack_of_fit')}, pure error df {st.get('df_pure_error')})",
            ),
            ("adequate precision", num(st.get("adeq_precision"))),
            ("std dev / CV %", f"{num(st.get('std_dev'))} / {num(st.get('cv_percent'))}"),
            (
                "canonical",
                f"{can.get('nature', '–')}; stationary point "
                f"{point_text(can.get('stationary_natural') or {})} (coded distance "
                f"{num(can.get('distance_coded'))}), predicted {num(can.get('predicted'))}°",
            ),
        ]
    )
    s.key_figure = (
        f"R² {num(st.get('r2'), '.4f')}, adj R² {num(st.get('adj_r2'), '.4f')}, "
        f"pred R² {num(st.get('pred_r2'), '.4f')}, lack of fit p {pvalue(st.get('lack_of_fit_p'))}"
    )
    _figure(s, "Response surface (contour) with the measured angle in red", d / "surface.png")


def _equation(coefs: Mapping[str, float], terms: Sequence[str], fmt: str) -> str:
    parts = []
    for term in terms:
        v = float(coefs[term])
        body = num(abs(v), fmt) + ("" if term == "Intercept" else " " + term.replace(":", "·").replace("^2", "²"))
        parts.append(("− " if v < 0 else "+ ") + body)
    text = " ".join(parts)
    return text[2:] if text.startswith("+ ") else text


def _optimize(s: Section, w: Path) -> None:
    d = w / "optimize"
    summary = _read_csv(d / "summary.csv")
    info = _read_json(d / "optimize.json") if (d / "optimize.json").is_file() else {}
    syms = _symbols(summary)
    cols = [
        "algorithm",
        *syms,
        "predicted_repose_angle",
        "relative_error",
        "iterations_to_1e-6",
        "iterations_to_1e-6_median",
        "iterations_to_1e-6_min",
        "iterations_to_1e-6_max",
        "seeds_reaching_1e-6",
        "distance_coded",
        "wall_time_per_run_s",
    ]
    s.tables.append(
        table(
            summary,
            cols,
            headers={
                "predicted_repose_angle": "RSM RPA °",
                "relative_error": "RE",
                "iterations_to_1e-6": "it. to RE<1e-6 (best seed)",
                "iterations_to_1e-6_median": "median",
                "iterations_to_1e-6_min": "min",
                "iterations_to_1e-6_max": "max",
                "seeds_reaching_1e-6": "seeds reaching",
                "distance_coded": "coded distance",
                "wall_time_per_run_s": "s per run",
            },
            formats={"relative_error": lambda v: num(v, ".2e")},
            mark=summary["algorithm"] == "recommended",
            caption="GWO and FPA optima and the recommended point (Table 7)",
        )
    )
    rec = summary[summary["algorithm"] == "recommended"]
    recommended = {s_: float(rec[s_].iloc[0]) for s_ in syms} if len(rec) else {}
    span = (info.get("solutions") or {}).get("span") or {}
    settings = info.get("settings") or {}
    reg = info.get("region") or {}
    s.facts = kv_table(
        [
            ("target", f"{num(info.get('measured_repose_angle', summary['measured_repose_angle'].iloc[0]))}°"),
            (
                "region",
                f"{reg.get('kind', summary['region'].iloc[0])}: "
                + ", ".join(f"{k} {num(a)}..{num(b)}" for k, (a, b) in (reg.get("natural") or {}).items()),
            ),
            ("model predicts there", "..".join(num(v) for v in info.get("predicted_range") or []) + "°"),
            (
                "search",
                f"{settings.get('seeds')} seed(s) × {settings.get('iterations')} iterations × population "
                f"{settings.get('population')}, {settings.get('space')} units",
            ),
            ("recommended point", point_text(recommended, ".4g")),
            ("rule", str(rec["rule"].iloc[0]) if len(rec) and "rule" in rec else "–"),
            (
                "solution set",
                f"{(info.get('solutions') or {}).get('points', '–')} points in "
                f"{(info.get('solutions') or {}).get('branches', '–')} branch(es), span "
                + ", ".join(f"{k} {num(a)}..{num(b)}" for k, (a, b) in span.items()),
            ),
        ]
    )
    s.notes.extend(info.get("notes") or [])
    s.key_figure = f"recommended point {point_text(recommended, '.4g')}"
    _figure(s, "Convergence of GWO and FPA (Figure 12)", d / "convergence.png")
    _figure(s, "Response surface with the solution set", d / "surface.png")


def _calibrate(s: Section, w: Path) -> None:
    d = w / "calibrate"
    summary = _read_csv(d / "summary.csv")
    info = _read_json(d / "calibrate.json") if (d / "calibrate.json").is_file() else {}
    r = summary.iloc[0]
    syms = _symbols(summary)
    best = {f: float(r[f]) for f in syms}
    box = info.get("box") or {}
    scale = info.get("scale") or {}
    name, unit = str(info.get("response") or "repose_angle"), str(info.get("unit") or "deg")
    u = "°" if unit == "deg" else f" {unit}"
    band = f"{num(r[f'measured_{name}'])} ± {num(100 * float(r['tolerance']), '.3g')} %"
    targets = info.get("targets") or []
    joint = info.get("joint_set") or {}

    def span(kind: str) -> str:
        return ", ".join(f"{f} {num(r[f'{f}_{kind}_min'])}..{num(r[f'{f}_{kind}_max'])}" for f in syms)

    s.facts = kv_table(
        [
            ("status", f"{r['status']}: {r['reason']}"),
            ("target", f"{name + ' ' if targets else ''}{band} ({r['target_source']})"),
            *[
                (
                    "and target",
                    f"{t['response']} {num(t['value'])} {t['unit']} ± {num(100 * float(r['tolerance']), '.3g')} % "
                    f"({t['source']})",
                )
                for t in targets[1:]
            ],
            (
                "box",
                ", ".join(f"{f} {num(a)}..{num(b)} ({scale.get(f, '–')})" for f, (a, b) in box.items()) or "–",
            ),
            ("best point", point_text(best)),
            (
                "predicted there",
                f"{num(r[f'predicted_{name}'])}{u} ± {num(r['predicted_sd'], '.2g')} (posterior sd), "
                f"P(within the tolerance) {num(r['probability'], '.3f')}" + (" (of every target)" if targets else ""),
            ),
            (
                "simulated there",
                f"mean {num(r[f'simulated_{name}'])}{u}, sd {num(r['simulated_sd'], '.2g')}, n {num(r['n_at_best'])}",
            ),
            *[
                (
                    f"{t['response']} there",
                    f"predicted {num(t['at_best'].get('mu'))} {t['unit']} ± {num(t['at_best'].get('sd'), '.2g')}, "
                    f"P {num(t['at_best'].get('probability'), '.3f')}; simulated mean "
                    f"{num(t['simulated'].get('mean'))} {t['unit']}, sd {num(t['simulated'].get('sd'), '.2g')}, "
                    f"n {num(t['simulated'].get('n'))}",
                )
                for t in targets[1:]
            ],
            (
                "runs",
                f"{num(r['runs_used'])} of a budget of {num(r['budget'])} ({num(r['runs_new'])} new, "
                f"{num(r['runs_failed'])} failed), {num(r['runs_reused'])} reused from other stages",
            ),
            (
                "seed scatter",
                f"{num(r['noise_sd'], '.3g')}° ({r['noise_source']}); exact repeats "
                f"{num(r['noise_sd_repeats'], '.3g')}° (df {num(r['noise_df'])})",
            ),
            (
                "95 % solution set" + (f" of {name}" if targets else ""),
                f"{num(r['set_points'])} grid points, {num(100 * float(r['set_fraction']), '.3g')} % of the box: "
                + span("set"),
            ),
            *[
                (
                    f"95 % solution set of {t['response']}",
                    f"{num(t['solution_set'].get('set_points'))} grid points, "
                    f"{num(100 * float(t['solution_set'].get('set_fraction', math.nan)), '.3g')} % of the box: "
                    + ", ".join(
                        f"{f} {num(st.get(f'{f}_set_min'))}..{num(st.get(f'{f}_set_max'))}"
                        for f in syms
                        for st in [t["solution_set"]]
                    ),
                )
                for t in targets[1:]
            ],
            *(
                [
                    (
                        "joint solution set (in every target's set)",
                        f"{num(joint.get('set_points'))} grid points, "
                        f"{num(100 * float(joint.get('set_fraction', math.nan)), '.3g')} % of the box, area "
                        f"{num(joint.get('set_area'), '.3g')} ({num(joint.get('area_against_primary'), '.3g')} of "
                        f"{name}'s alone): "
                        + ", ".join(
                            f"{f} {num(joint.get(f'{f}_set_min'))}..{num(joint.get(f'{f}_set_max'))}" for f in syms
                        ),
                    )
                ]
                if joint
                else []
            ),
            ("posterior mean within the tolerance", span("band")),
            ("kernel", str(r["kernel"])),
        ]
    )
    if (d / "trace.csv").is_file():
        trace = _read_csv(d / "trace.csv")
        s.tables.append(
            table(
                trace,
                [
                    "iteration",
                    "runs_used",
                    *syms,
                    f"predicted_{name}",
                    "predicted_sd",
                    *[f"predicted_{t['response']}" for t in targets[1:]],
                    "probability",
                    "n_at_best",
                    "action",
                    "confirmation",
                ],
                headers={
                    f"predicted_{name}": f"GP {name}{u}",
                    "predicted_repose_angle": "GP RPA °",
                    "predicted_sd": "sd",
                    "n_at_best": "n there",
                },
                formats={"probability": lambda v: num(v, ".3f")},
                caption="Iterations: the incumbent (largest P) after each batch and the next action",
            )
        )
    if (d / "runs.csv").is_file():
        runs = _read_csv(d / "runs.csv")
        s.tables.append(
            table(
                runs,
                [
                    "iteration",
                    "kind",
                    *syms,
                    "seed",
                    "status",
                    *dict.fromkeys([name, *[t["response"] for t in targets]]),
                    f"{name}_quality",
                    "job_id",
                ],
                caption="The stage's own runs",
            )
        )
    s.notes.extend(info.get("notes") or [])
    s.key_figure = (
        f"{r['status']}: {point_text(best)}, predicted {num(r[f'predicted_{name}'])}{u} "
        f"± {num(r['predicted_sd'], '.2g')} (P {num(r['probability'], '.3f')}); {num(r['runs_used'])} runs"
        + (f"; joint set {num(100 * float(joint.get('set_fraction', math.nan)), '.3g')} % of the box" if joint else "")
    )
    _figure(s, "GP surface, target contour and 95 % solution set", d / "surface.png")
    if targets:
        _figure(s, "Each target's 95 % solution set and their intersection", d / "sets.png")


def _validate(s: Section, w: Path) -> None:
    d = w / "validate"
    summary = _read_csv(d / "summary.csv")
    info = _read_json(d / "validate.json") if (d / "validate.json").is_file() else {}
    syms = _symbols(summary)
    s.tables.append(
        table(
            summary,
            [
                "label",
                *syms,
                "predicted_repose_angle",
                "n_valid",
                "n_runs",
                "mean_repose_angle",
                "sd_repose_angle",
                "relative_error_percent",
            ],
            headers={
                "predicted_repose_angle": "RSM RPA °",
                "mean_repose_angle": "DEM mean °",
                "sd_repose_angle": "sd",
                "relative_error_percent": "RE %",
            },
            formats={"relative_error_percent": lambda v: num(v, ".2f")},
            caption="Validation: DEM runs at the optimum (Eq. 3)",
        )
    )
    s.tables.append(
        table(
            summary,
            [
                "label",
                "welch_t",
                "welch_df",
                "welch_p",
                "welch_verdict",
                "onesample_t",
                "onesample_df",
                "onesample_p",
                "onesample_verdict",
            ],
            formats={"welch_p": pvalue, "onesample_p": pvalue},
            caption=f"t-tests against the lab (alpha {num(info.get('alpha'))})",
        )
    )
    if "tost_p" in summary.columns:  # issue 12: CI, equivalence test and power
        s.tables.append(
            table(
                summary,
                [
                    "label",
                    "mean_ci_low",
                    "mean_ci_high",
                    "relative_error_ci_low_percent",
                    "relative_error_ci_high_percent",
                    "tost_p",
                    "tost_welch_p",
                    "onesample_power_margin",
                    "welch_power_margin",
                    "tost_n_needed",
                    "tost_verdict",
                    "tost_note",
                ],
                formats={"tost_p": pvalue, "tost_welch_p": pvalue},
                caption=f"Mean with its 95 % CI and equivalence (TOST) within "
                f"±{num(info.get('margin_percent', 1))} % of the target; power of the "
                f"t-tests to detect that difference",
            )
        )
    if (d / "runs.csv").is_file():
        runs = _read_csv(d / "runs.csv")
        s.tables.append(
            table(
                runs,
                [
                    "label",
                    "seed",
                    "status",
                    "repose_angle",
                    "repose_angle_left",
                    "repose_angle_right",
                    "sim_time",
                    "wall_time",
                    "job_id",
                    "message",
                ],
                caption="Validation runs",
            )
        )
    r = summary.iloc[0]
    s.facts = kv_table(
        [
            (
                "measured",
                f"{num(info.get('measured_repose_angle', r.get('measured_mean')))}° "
                f"(lab readings {', '.join(num(v) for v in info.get('lab_readings') or []) or 'none'}; "
                f"{READINGS_SHOWN.get(str(info.get('lab_readings_source')), 'source not recorded')})",
            ),
            (
                "measurand",
                str(info.get("measurand_label") or "band fit (a record made before lab.measurand, which was the band)"),
            ),
            ("simulated mean", validation_text(r)),
            ("verdict", str(r.get("verdict", "–"))),
            *([("equivalence", f"{r.get('tost_verdict')}: {r.get('tost_note')}")] if "tost_verdict" in r else []),
        ]
    )
    s.notes.extend(info.get("notes") or [])
    s.key_figure = validation_text(r)
    _figure(s, "Simulated pile at the optimum (Figure 13)", d / "pile.png")


READINGS_SHOWN = MappingProxyType(
    {
        "measured": "measured",
        "illustrative": "ILLUSTRATIVE readings, not measured: the Welch tests against them show nothing",
        "published-mean": "a published mean, no readings: no Welch test",
        "--target": "validated against --target",
    }
)


def validation_text(r: Mapping[str, Any]) -> str:
    """A validation in one line, led by what a calibration is judged by: the relative error with its 95 % CI
    and the equivalence verdict; then the mean and the paper's t-tests (which cannot show a match)."""

    def finite(v) -> bool:
        try:
            return math.isfinite(float(v))
        except (TypeError, ValueError):
            return False

    keys = ("relative_error_signed_percent", "relative_error_ci_low_percent", "relative_error_ci_high_percent")
    if all(finite(r.get(k)) for k in keys):
        signed, lo, hi = (float(r[k]) for k in keys)
        re = f"RE {signed:+.2f} % (95 % CI {lo:+.2f} … {hi:+.2f} %)"
    else:
        re = f"RE {num(r.get('relative_error_percent'), '.2f')} % (no CI)"
    parts = [re]
    if r.get("tost_verdict"):
        margin = f" ±{num(r.get('margin_percent'))} %" if finite(r.get("margin_percent")) else ""
        parts.append(f"TOST{margin}: {r.get('tost_verdict')} (p {pvalue(r.get('tost_p'))})")
    parts.append(
        f"mean {num(r.get('mean_repose_angle'))}° ± {num(r.get('sd_repose_angle'), '.3g')} (n {num(r.get('n_valid'))})"
    )
    parts.append(f"Welch p {pvalue(r.get('welch_p'))}, one-sample p {pvalue(r.get('onesample_p'))}")
    return "; ".join(parts)


def _study(s: Section, w: Path) -> None:
    d = w / "study"
    found = False
    if (d / "recommendation.csv").is_file():
        rec = _read_csv(d / "recommendation.csv")
        s.tables.append(table(rec, caption="Process settings: recommendation"))
        found = True
        parts = [
            f"{r.item} {num(r.value)} {r.unit}"
            for r in rec.itertuples()
            if r.item in ("lift_speed", "measurement_moment")
        ]
        s.key_figure = "study: " + ", ".join(parts)
    if (d / "lift_speed_summary.csv").is_file():
        s.tables.append(table(_read_csv(d / "lift_speed_summary.csv"), caption="Lift-speed sweep (Figure 8)"))
        found = True
    if (d / "lift_speed_anova.csv").is_file():
        s.tables.append(
            table(
                _read_csv(d / "lift_speed_anova.csv"),
                formats={"p": pvalue},
                caption="One-way ANOVA of the angle across speeds",
            )
        )
    _figure(s, "Lift speed (Figure 8)", d / "lift_speed.png")
    _figure(s, "Measurement moment (Figure 10)", d / "moment.png")
    if not found and not s.figures:
        raise _NotRun(str(d))


# --------------------------------------------------------------------------- cost


def job_results(w: Path) -> dict[str, dict]:
    root = w / "jobs"
    out: dict[str, dict] = {}
    if root.is_dir():
        for d in sorted(root.iterdir()):
            if d.is_dir() and not d.name.startswith("."):
                r = jobs.load_result(d)
                if r is not None:
                    out[d.name] = r
    return out


def cpu_hours(results: Iterable[dict]) -> float:
    total = 0.0
    for r in results:
        try:
            wall = float(r.get("wall_time") or 0.0)
            ranks = int(r.get("mpi_ranks") or 1)
        except (TypeError, ValueError):
            continue
        if math.isfinite(wall):
            total += wall * ranks
    return total / 3600.0


def stage_job_ids(w: Path) -> dict[str, list[str]]:
    """Job ids of each stage's runs table, in order (external rows left out)."""
    files = {
        "screen": w / "screen" / "runs.csv",
        "ascent": w / "ascent" / "runs.csv",
        "ccd": w / "ccd" / "runs.csv",
        "calibrate": w / "calibrate" / "runs.csv",  # its own runs; the reused ones stay with their stages
        "validate": w / "validate" / "runs.csv",
        "study": w / "study" / "lift_speed.csv",
    }
    out: dict[str, list[str]] = {}
    for stage, p in files.items():
        if not p.is_file():
            continue
        try:
            frame = pd.read_csv(p)
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError):
            continue
        if "job_id" in frame.columns:
            out[stage] = [str(j) for j in frame["job_id"].dropna()]
    return out


def cost(w: Path) -> dict[str, Any]:
    results = job_results(w)
    per_stage = stage_job_ids(w)
    rows, seen = [], set()
    for stage in RUN_STAGES:
        if stage not in per_stage:
            continue
        ids = per_stage[stage]
        sim = [j for j in ids if j != EXTERNAL]
        distinct = list(dict.fromkeys(sim))
        new = [j for j in distinct if j not in seen]
        seen.update(distinct)
        rows.append(
            {
                "stage": stage,
                "simulations": len(sim),
                "external_rows": len(ids) - len(sim),
                "distinct_jobs": len(distinct),
                "not_in_earlier_stage": len(new),
                "cpu_hours": cpu_hours(results[j] for j in distinct if j in results),
            }
        )
    other = [j for j in results if j not in seen]
    if other:
        rows.append(
            {
                "stage": "other (rkbcal run, study moment run, ...)",
                "simulations": len(other),
                "external_rows": 0,
                "distinct_jobs": len(other),
                "not_in_earlier_stage": len(other),
                "cpu_hours": cpu_hours(results[j] for j in other),
            }
        )
    statuses: dict[str, int] = {}
    for r in results.values():
        statuses[str(r.get("status"))] = statuses.get(str(r.get("status")), 0) + 1
    versions = sorted({str(r["liggghts_version"]) for r in results.values() if r.get("liggghts_version")})
    walls = [float(r["wall_time"]) for r in results.values() if isinstance(r.get("wall_time"), (int, float))]
    return {
        "distinct_jobs": len(results),
        "cpu_hours": cpu_hours(results.values()),
        "per_stage": rows,
        "statuses": statuses,
        "liggghts_versions": versions,
        "wall_hours": sum(walls) / 3600.0,
        "median_wall_s": float(pd.Series(walls).median()) if walls else math.nan,
    }


# --------------------------------------------------------------------------- the report


@dataclass
class ReportOutput:
    path: Path
    sections: dict[str, str]  # key -> status
    key_figures: list[tuple[str, str]]
    cost: dict[str, Any]


def report_path(workdir: str | Path, out: str | Path | None = None) -> Path:
    if out is None:
        return Path(workdir) / "report" / REPORT_NAME
    out = Path(out)
    if out.is_dir():  # an existing folder, whatever its name
        return out / REPORT_NAME
    return out if out.suffix.lower() in (".html", ".htm") else out / REPORT_NAME


def build_context(workdir: str | Path) -> dict[str, Any]:
    """Everything the template shows (plain data; numbers already formatted)."""
    from .case import load_case

    w = lock.check_workdir(workdir)  # W's own entries of the right kind (a jobs file would read as no runs)
    if not (w / CASE_NAME).is_file():
        raise InputError(
            f"no {CASE_NAME} in the work directory; allowed: a work directory written by "
            f"`rkbcal full-run` or the stage commands",
            file=str(w),
            field="workdir",
        )
    case = load_case(w / CASE_NAME)
    case_s = _case_section(w, case)
    sections = [
        _section("lab", "Lab properties", lambda s: _lab(s, w, case), w / "lab" / "summary.csv"),
        _section(
            "screen",
            "Screening: Plackett-Burman (Tables 3-4, Figure 11)",
            lambda s: _screen(s, w),
            w / "screen" / "summary.json",
        ),
        _section("ascent", "Steepest ascent (Table 5)", lambda s: _ascent(s, w), w / "ascent" / "summary.json"),
        _section(
            "ccd",
            "Central composite design and response surface (Table 6, Eq. 4)",
            lambda s: _ccd(s, w),
            w / "ccd" / "model.json",
        ),
        _section(
            "optimize",
            "Optimisation: GWO, FPA and the solution set (Table 7, Figure 12)",
            lambda s: _optimize(s, w),
            w / "optimize" / "summary.csv",
        ),
        _section(
            "calibrate",
            "Direct calibration: Gaussian-process search for the target",
            lambda s: _calibrate(s, w),
            w / "calibrate" / "summary.csv",
        ),
        _section(
            "validate", "Validation (Eq. 3, Figure 13)", lambda s: _validate(s, w), w / "validate" / "summary.csv"
        ),
        _section(
            "study",
            "Process study: lift speed and measurement moment (Figures 8, 10)",
            lambda s: _study(s, w),
            w / "study",
        ),
    ]
    c = cost(w)
    optional = ("calibrate", "study")  # routes beside the chain: a key figure only when run
    key = [("Target", target_line(case))]  # the one target every stage used, with its measurand and source
    key += [
        (KEY_LABELS[s.key], s.key_figure if s.done else s.status) for s in sections if s.key not in optional or s.done
    ]
    key.append(("Cost", cost_text(c)))
    record = _pipeline_record(w)
    per_stage = table(
        pd.DataFrame(c["per_stage"])
        if c["per_stage"]
        else pd.DataFrame(columns=["stage", "simulations", "distinct_jobs", "cpu_hours"]),
        formats={"cpu_hours": lambda v: num(v, ".3f")},
        caption="Simulations per stage (a job shared by two stages is counted once in the total)",
    )
    versions = [
        ("rkbcal", __version__),
        ("LIGGGHTS", ", ".join(c["liggghts_versions"]) or "unknown (no simulation result in W)"),
        ("Python", platform.python_version()),
        ("pandas", pd.__version__),
    ]
    return {
        "title": f"rkbcal report: {case.name}",
        "generated": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "workdir": str(w.resolve()),
        "case": case_s,
        "case_raw": case_s.raw,
        "sections": sections,
        "key_figures": key,
        "cost": c,
        "cost_text": cost_text(c),
        "cost_table": per_stage,
        "cost_facts": kv_table(
            [
                ("simulations", cost_text(c)),
                ("statuses", ", ".join(f"{k} {v}" for k, v in sorted(c["statuses"].items())) or "none"),
                (
                    "engine wall time",
                    f"{c['wall_hours']:.3f} h in total, median {num(c['median_wall_s'], '.1f')} s per run",
                ),
            ]
        ),
        "versions": versions,
        "pipeline": record,
    }


def cost_text(c: Mapping[str, Any]) -> str:
    return f"{c['distinct_jobs']} distinct simulation(s), {c['cpu_hours']:.3f} CPU-hours (sum of wall time × MPI ranks)"


def _pipeline_record(w: Path) -> dict | None:
    from .pipeline import load_record

    rec = load_record(w)
    if not rec:
        return None
    d = rec.get("decisions") or {}
    status = str(rec.get("status")) + (f": {rec['error']}" if rec.get("error") else "")
    items = [
        ("preset", str(rec.get("preset"))),
        ("status", status),
        ("settings", ", ".join(f"{k}={v}" for k, v in (rec.get("settings") or {}).items() if v is not None)),
        ("concurrent jobs", rec.get("jobs")),
        ("ascent factors", f"{_listed(d.get('ascent_factors'))} ({d.get('ascent_factors_why', '–')})"),
        ("factor rule", d.get("factor_rule", "–")),
        ("optimisation region", f"{d.get('optimize_region', '–')} ({d.get('optimize_region_why', '–')})"),
        ("region rule", d.get("region_rule", "–")),
        ("elapsed", f"{float(rec.get('elapsed_s') or 0):.0f} s, finished {rec.get('finished_at')}"),
    ]
    stages = pd.DataFrame(rec.get("stages") or [])
    t = (
        table(
            stages,
            ["stage", "status", "elapsed_s", "simulations", "new_jobs", "summary"],
            formats={"elapsed_s": lambda v: num(v, ".1f")},
            caption="Stages of the last full run",
        )
        if len(stages)
        else None
    )
    return {"facts": kv_table([(k, v if isinstance(v, str) else num(v)) for k, v in items]), "stages": t}


def _listed(v) -> str:
    if isinstance(v, list):
        return ", ".join(map(str, v))
    return "–" if v is None else str(v)


def render_html(context: Mapping[str, Any]) -> str:
    import jinja2

    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(TEMPLATE_DIR)),
        undefined=jinja2.StrictUndefined,
        autoescape=True,
        trim_blocks=True,
        lstrip_blocks=True,
    )
    return env.get_template(TEMPLATE).render(**context)


def write_report(workdir: str | Path, out: str | Path | None = None) -> ReportOutput:
    """Render the report of W to ``out`` (a folder, default W/report, or a .html path); atomic."""
    ctx = build_context(workdir)
    text = render_html(ctx)
    path = report_path(workdir, out)
    atomic_write_text(path, text)
    return ReportOutput(
        path, {"case": "done", **{s.key: s.status for s in ctx["sections"]}}, list(ctx["key_figures"]), ctx["cost"]
    )


__all__ = [
    "write_report",
    "build_context",
    "render_html",
    "report_path",
    "cost",
    "cpu_hours",
    "job_results",
    "ReportOutput",
    "num",
    "validation_text",
    "region_text",
]
