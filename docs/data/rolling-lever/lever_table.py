"""Issue 25 item 3: the paper's set (C 0.1338, D 0.0308) under each reading of the rolling lever, in this
tube (cases/rkb.toml, 500 beans, 60 x 220 mm) and in the short fill (500 beans, 80 x 130 mm), read by both
measurands, from the committed job records (no LIGGGHTS):

    python docs/data/rolling-lever/lever_table.py

Each row: the finished runs at seeds 100..107 (fresh seeds: no earlier stage ran them), mean with its 95 %
t-interval, per-run sd, and the relative error against the paper's 22.1 deg with its 95 % CI; then each
reading against the default of the same tube (Welch's difference with its 95 % CI).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from scipy import stats

HERE = Path(__file__).resolve().parent
TARGET = 22.1
SEEDS = range(100, 108)
ROWS = [  # (tube, reading, records folder)
    ("60 x 220 mm (rkb.toml)", "centre_of_mass (default)", HERE.parent / "calibration-rkb" / "work-paper-whole-rkb"),
    ("60 x 220 mm (rkb.toml)", "sphere", HERE / "tube60-sphere"),
    ("60 x 220 mm (rkb.toml)", "liggghts (no conversion)", HERE / "tube60-liggghts"),
    ("80 x 130 mm (short fill)", "centre_of_mass (default)", HERE / "short80-com"),
    ("80 x 130 mm (short fill)", "sphere", HERE / "short80-sphere"),
    ("80 x 130 mm (short fill)", "liggghts (no conversion)", HERE / "short80-liggghts"),
]


def runs(folder: Path) -> list[dict]:
    out = []
    for d in sorted((folder / "jobs").glob("*")):
        r, p = d / "result.json", d / "params.json"
        if not r.is_file():
            continue
        res, par = json.loads(r.read_text()), json.loads(p.read_text())
        pt = par["point"]
        if res.get("status") != "ok" or par["seed"] not in SEEDS:
            continue
        if abs(pt["static_friction_pp"] - 0.1338) > 1e-9 or abs(pt["rolling_friction_pp"] - 0.0308) > 1e-9:
            continue
        out.append(
            {
                "seed": par["seed"],
                "band": res["repose_angle"],
                "whole": res["pile"]["whole"],
                "lever": par["rolling_lever"],
                "convention": par["rolling_convention"],
                "engine_D": par["rolling_friction_engine"],
            }
        )
    return out


def summary(x: list[float]) -> str:
    n = len(x)
    if n < 2:
        return f"{n} run(s)"
    m = sum(x) / n
    sd = math.sqrt(sum((v - m) ** 2 for v in x) / (n - 1))
    h = stats.t.ppf(0.975, n - 1) * sd / math.sqrt(n)
    re, reh = 100 * (m - TARGET) / TARGET, 100 * h / TARGET
    return f"{m:.2f} ({m - h:.2f}–{m + h:.2f}) | {sd:.2f} | {re:+.1f} % ({re - reh:+.1f} … {re + reh:+.1f})"


def main() -> int:
    print(
        "| tube | lever reading | deck D, G | runs | whole fit (the paper's): mean (95 % CI) ° | sd ° | RE (95 % CI) "
        "| band fit: mean (95 % CI) ° | sd ° | RE (95 % CI) |"
    )
    print("|---|---|---|---:|---|---:|---|---|---:|---|")
    for tube, reading, folder in ROWS:
        rs = runs(folder) if folder.is_dir() else []
        eng = rs[0]["engine_D"] if rs else {}
        deck = ", ".join(f"{eng[k]:.4g}" for k in ("pp", "pw") if k in eng) or "?"
        w = summary([r["whole"] for r in rs]).split(" | ") if len(rs) > 1 else ["–"] * 3
        b = summary([r["band"] for r in rs]).split(" | ") if len(rs) > 1 else ["–"] * 3
        print(f"| {tube} | {reading} | {deck} | {len(rs)} | {' | '.join(w)} | {' | '.join(b)} |")
    print()
    print("Against the default reading of the same tube (Welch: difference, its 95 % CI, p):")
    print()
    print("| tube | lever reading | whole fit: difference ° (95 % CI), p | band fit: difference ° (95 % CI), p |")
    print("|---|---|---|---|")
    base: dict[str, list[dict]] = {}
    for tube, reading, folder in ROWS:
        rs = runs(folder) if folder.is_dir() else []
        if reading.startswith("centre_of_mass"):
            base[tube] = rs
            continue
        cells = [welch([r[k] for r in rs], [r[k] for r in base.get(tube, [])]) for k in ("whole", "band")]
        print(f"| {tube} | {reading} | {cells[0]} | {cells[1]} |")
    return 0


def welch(x: list[float], y: list[float]) -> str:
    """x - y with the Welch 95 % CI and p."""
    if len(x) < 2 or len(y) < 2:
        return "–"
    mx, my = sum(x) / len(x), sum(y) / len(y)
    vx = sum((v - mx) ** 2 for v in x) / (len(x) - 1) / len(x)
    vy = sum((v - my) ** 2 for v in y) / (len(y) - 1) / len(y)
    df = (vx + vy) ** 2 / (vx**2 / (len(x) - 1) + vy**2 / (len(y) - 1))
    h = stats.t.ppf(0.975, df) * math.sqrt(vx + vy)
    p = stats.ttest_ind(x, y, equal_var=False).pvalue
    return f"{mx - my:+.2f} ({mx - my - h:+.2f} … {mx - my + h:+.2f}), p {p:.2g}"


if __name__ == "__main__":
    sys.exit(main())
