#!/bin/bash
# Part 5c: validate calibrate's confirmed point in the widened box with 8 fresh seeds (100-107),
# run from a frozen worktree of the code (see "Records and how to resume").
cd /work/calrun2
export PYTHONPATH=/work/calrun2
exec /work/main/.venv/bin/python -m rkbcal.cli validate --workdir /work/main/work-cal-wide-rkb --point calibrate --first-seed 100 --repeats 8 --jobs 2
