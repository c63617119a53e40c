"""Part 6 of docs/calibration-rkb.md: the calibration redone under the paper's measurand (the whole-boundary
fit, cases/rkb.toml's lab.measurand = "whole"), in the paper's box, with every earlier real run as data.

    python docs/data/calibration-rkb/part6_setup.py W           # build W (no LIGGGHTS)
    python docs/data/calibration-rkb/part6_setup.py --noise     # the noise figure calibrate is given

W holds the job records of parts 1-5 and each stage's runs.csv under W/<source>-<stage>/runs.csv, with
cases/rkb.toml as its case. The earlier records keep the paper's whole-boundary fit in their result.json
(pile.whole), so they serve this measurand as they are: the case's lab section is not part of a job's id,
and the decks are the same. W must not exist; it is built aside and renamed into place.

--noise prints the pooled within-point sd of both measurands over every point of the records with two or
more valid runs: the measured per-run noise that part 6's calibrate takes as --noise-sd.
"""

from __future__ import annotations

import json
import math
import sys
from collections import defaultdict
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent.parent
SOURCES = {  # record folder -> (prefix, stages)
    "work-cal-rkb": ("cal", ("calibrate", "validate")),
    "work-chain-rkb": ("chain", ("screen", "ascent", "ccd", "validate")),
    "work-paper-rkb": ("paper", ("validate",)),
    "work-cal-wide-rkb": ("wide", ("calibrate", "validate")),
}


def pooled_noise() -> None:
    results = {}
    for f in sorted(HERE.glob("work-*/jobs/*/result.json")):
        r = json.loads(f.read_text())
        if r.get("status") == "ok" and isinstance(r.get("pile"), dict):
            results[r["job_id"]] = r
    groups: dict[tuple, list[tuple[float, float]]] = defaultdict(list)
    for r in results.values():
        key = tuple(sorted((k, round(float(v), 8)) for k, v in r["point"].items()))
        groups[key].append((float(r["repose_angle"]), float(r["pile"]["whole"])))
    for i, name in enumerate(("band", "whole")):
        ss = df = 0.0
        for runs in groups.values():
            if len(runs) > 1:
                x = [t[i] for t in runs]
                m = sum(x) / len(x)
                ss += sum((v - m) ** 2 for v in x)
                df += len(x) - 1
        print(f"{name}: pooled within-point sd {math.sqrt(ss / df):.3f} deg on {int(df)} df ({len(results)} runs)")


def main(argv: list[str]) -> None:
    if argv == ["--noise"]:
        pooled_noise()
        return
    if len(argv) != 1:
        sys.exit(__doc__)
    sys.path.insert(0, str(HERE))
    from part5_setup import build_workdir

    build_workdir(Path(argv[0]).resolve(), SOURCES, ROOT / "cases" / "rkb.toml")

if __name__ == "__main__":
    main(sys.argv[1:])
