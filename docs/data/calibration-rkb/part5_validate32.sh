#!/bin/bash
# Part 5d: 24 more fresh seeds (108-131) at calibrate's widened-box point, 32 in all with part 5c's 100-107
# (reused from the cache), run from a frozen worktree of the code (see "Records and how to resume").
cd /work/calrun2
export PYTHONPATH=/work/calrun2
exec /work/main/.venv/bin/python -m rkbcal.cli validate --workdir /work/main/work-cal-wide-rkb --point calibrate --first-seed 100 --repeats 32 --jobs 2
