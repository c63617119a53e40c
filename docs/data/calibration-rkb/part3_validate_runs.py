"""Fresh-seed runs at calibrate's point (C 0.1, D 0.02), seeds 100..107, into work-cal-rkb, so that
`rkbcal validate --point calibrate --first-seed 100 --repeats 8` finds them finished."""
import sys
from rkbcal.case import load_case
from rkbcal.run import jobs
from rkbcal.run.runner import Runner, Task
W = "/work/main/work-cal-rkb"
case = load_case(W + "/case.toml")
pt = case.defaults(); pt.update(static_friction_pp=0.1, rolling_friction_pp=0.02)
print("seed 0 job id", jobs.job_spec(case, pt, 0).job_id, flush=True)
if sys.argv[1:] == ["check"]:
    sys.exit(0)
def progress(done, total, r, label):
    print(f"[{done}/{total}] {r.get('status')} {r.get('repose_angle')} seed {r.get('seed')} job {r.get('job_id')}", flush=True)
r = Runner(W, jobs=2, retries=1, progress=progress)
res = r.run([Task(case, pt, s) for s in range(100, 108)], stage="validate")
for x in res:
    print(x["seed"], x["status"], x["repose_angle"], x["job_id"], x.get("cpu_time"))
