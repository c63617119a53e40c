"""Part 5 of docs/calibration-rkb.md: one work directory holding every real run of parts 1-4 as data for a
`calibrate` in the widened box (rkb-wide-box.toml), built from the committed records, no LIGGGHTS.

    python docs/data/calibration-rkb/part5_setup.py W

Each record folder is restored into a scratch W (`rkbcal records restore`); its job records go to W/jobs
and each stage's runs.csv to W/<source>-<stage>/runs.csv. Only runs.csv is copied: calibrate reads every
W/*/runs.csv as observations (those whose other factors are the case defaults, each checked against its
job's result.json and job id), and W then holds no screen/significant.csv to choose its factors. W must
not exist; it is built aside and renamed into place.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SOURCES = {  # record folder -> (prefix, stages)
    "work-cal-rkb": ("cal", ("calibrate", "validate")),
    "work-chain-rkb": ("chain", ("screen", "ascent", "ccd", "validate")),
    "work-paper-rkb": ("paper", ("validate",)),
}


def main(argv: list[str]) -> None:
    if len(argv) != 1:
        sys.exit(__doc__)
    build_workdir(Path(argv[0]).resolve(), SOURCES)


def build_workdir(w: Path, sources: dict, case: Path | None = None) -> None:
    """W from the record folders ``sources`` (folder -> (prefix, stages)), with ``case`` as its case.toml
    when given (else the first folder's); built aside and renamed into place (part 6 uses it too)."""
    if w.exists():
        sys.exit(f"{w}: exists; allowed: a new path")
    with tempfile.TemporaryDirectory(dir=w.parent) as tmp:
        build = Path(tmp) / "W"
        (build / "jobs").mkdir(parents=True)
        for folder, (prefix, stages) in sources.items():
            scratch = Path(tmp) / folder
            cmd = [sys.executable, "-m", "rkbcal.cli", "records", "restore", str(HERE / folder), str(scratch)]
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
            for job in sorted((scratch / "jobs").iterdir()):
                if not (build / "jobs" / job.name).exists():
                    shutil.copytree(job, build / "jobs" / job.name)
            for stage in stages:
                (build / f"{prefix}-{stage}").mkdir()
                shutil.copy2(scratch / stage / "runs.csv", build / f"{prefix}-{stage}" / "runs.csv")
        if case is not None:
            shutil.copy2(case, build / "case.toml")
        build.rename(w)
    n = len(list((w / "jobs").iterdir()))
    print(f"{w}: {n} job records; runs.csv of " + ", ".join(sorted(p.parent.name for p in w.glob("*/runs.csv"))))

if __name__ == "__main__":
    main(sys.argv[1:])
