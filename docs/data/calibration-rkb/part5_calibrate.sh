#!/bin/bash
cd /work/calrun2
export PYTHONPATH=/work/calrun2
exec /work/main/.venv/bin/python -m rkbcal.cli calibrate /work/main/docs/data/calibration-rkb/rkb-wide-box.toml --workdir /work/main/work-cal-wide-rkb --factors C,D --noise-sd 1.39 --tolerance 0.02 --budget 60 --batch 2 --jobs 2 --seed 0
