"""Issue 13 part 4: the paper's chain on cases/rkb.toml after the screen, with the paper set's
runs filling a free core. Commands as lists (no shell)."""
import subprocess, sys, time, os
from pathlib import Path

PY = "/work/main/.venv/bin/python"
CODE = "/work/calrun2"
W = "/work/main/work-chain-rkb"
W3 = "/work/main/work-paper-rkb"
CASE = "/work/calrun2/cases/rkb.toml"
LOG = Path("/work/chain")
env = dict(os.environ, PYTHONPATH=CODE)
paper_done = [4]  # runs at the paper set already in W3 (seeds 0-3)
paper_proc = [None]


def say(msg):
    with open(LOG / "driver.log", "a") as f:
        f.write(time.strftime("%H:%M:%S ") + msg + "\n")


def rk(*args):
    return [PY, "-m", "rkbcal.cli", *args]


def n_liggghts():
    r = subprocess.run(["pgrep", "-c", "-x", "liggghts"], capture_output=True, text=True)
    return int(r.stdout.strip() or 0)


def paper_cmd(n):
    return rk("validate", "--case", CASE, "--workdir", W3, "--set", "C=0.1338", "--set", "D=0.0308",
              "--repeats", str(n), "--jobs", "1" if n - paper_done[0] == 1 else "2")


def start_paper(n):
    name = f"paper-r{n}"
    say(f"start {name}")
    out = open(LOG / f"{name}-stdout.txt", "w"); err = open(LOG / f"{name}-stderr.txt", "w")
    paper_proc[0] = (subprocess.Popen(paper_cmd(n), cwd=CODE, env=env, stdout=out, stderr=err), n)


def paper_count():
    return sum(1 for j in Path(W3, "jobs").glob("*/result.json"))


def other_paper_running():
    r = subprocess.run(["pgrep", "-f", "workdir " + W3], capture_output=True, text=True)
    return bool(r.stdout.strip())


def poll_paper():
    if paper_proc[0] is None and other_paper_running():
        return
    if paper_proc[0] is None:
        paper_done[0] = paper_count()
    if paper_proc[0] is not None:
        p, n = paper_proc[0]
        if p.poll() is not None:
            say(f"paper-r{n} rc {p.returncode}")
            if p.returncode == 0:
                paper_done[0] = n
            paper_proc[0] = None


def wait_fill(proc):
    """Wait for proc; while it holds one core only for 45 s, run one more paper-set run."""
    one_since = None
    while proc.poll() is None:
        poll_paper()
        if paper_proc[0] is None and not other_paper_running() and paper_done[0] < 8 and n_liggghts() == 1:
            one_since = one_since or time.time()
            if time.time() - one_since > 45:
                start_paper(paper_done[0] + 1)
                one_since = None
        else:
            one_since = None
        time.sleep(5)
    return proc.returncode


def stage(name, args):
    say(f"start {name}: {' '.join(args)}")
    out = open(LOG / f"{name}-stdout.txt", "w"); err = open(LOG / f"{name}-stderr.txt", "w")
    p = subprocess.Popen(rk(*args), cwd=CODE, env=env, stdout=out, stderr=err)
    rc = wait_fill(p)
    say(f"end {name} rc {rc}")
    if rc != 0:
        sys.exit(rc)


def wait_pid(pid):
    while Path(f"/proc/{pid}").exists():
        poll_paper()
        if paper_proc[0] is None and paper_done[0] < 8 and n_liggghts() == 1:
            time.sleep(45)
            if Path(f"/proc/{pid}").exists() and n_liggghts() == 1 and paper_proc[0] is None:
                start_paper(paper_done[0] + 1)
        time.sleep(5)


if __name__ == "__main__":
    steps = sys.argv[1:] or ["screen", "ascent", "ccd", "optimize", "validate", "paper"]
    if "screen" in steps:
        say("waiting for the screen (pid 31382)")
        wait_pid(31382)
        say("screen process gone")
        if not (Path(W) / "screen" / "effects.csv").is_file():
            say("no screen effects: stop"); sys.exit(1)
    if "ascent" in steps:
        stage("ascent", ["ascent", "--workdir", W, "--repeats", "1", "--jobs", "2", "--step", "0.25", "--steps", "8",
                        "--factors", "C,D"])
    if "ccd" in steps:
        stage("ccd", ["ccd", "--workdir", W, "--repeats", "1", "--jobs", "2"])
    if "optimize" in steps:
        stage("optimize", ["optimize", "--workdir", W])
    if "validate" in steps:
        stage("validate", ["validate", "--workdir", W, "--repeats", "8", "--jobs", "2"])
    if "paper" in steps:
        while paper_proc[0] is not None or other_paper_running():
            poll_paper(); time.sleep(5)
        paper_done[0] = paper_count()
        if paper_done[0] < 8:
            start_paper(8)
            while paper_proc[0] is not None:
                poll_paper(); time.sleep(5)
    say("driver done")
