"""Scale and robustness (issue 6): --jobs / --mpi defaults, progress and stage.log, the lock,
retries, kill-and-resume, orphan runs, the SLURM backend.

Most tests run the real code path (jobs.run_job -> engine.run in its own process group ->
jobs.analyse) on a *fake engine*: a small Python program standing in for LIGGGHTS
(``$RKBCAL_LIGGGHTS``) that reads the rendered deck, sleeps a little and writes a
LIGGGHTS-like log and a dump of a cone pile whose angle is a function of the deck, so
runs are deterministic and take a known time. ``FAKE_FAIL_KEYS`` / ``FAKE_HANG_KEYS``
(12-hex prefixes of a deck's SHA-256) make chosen runs fail or hang.

``@pytest.mark.liggghts``: the same on the real engine (SLURM against local, a real kill
in the middle of a stage). The SLURM tests start a private single-node cluster
(tests/slurm_cluster.py) and skip when SLURM is not installed (fail under $CI).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas as pd
import psutil
import pytest
from click.testing import CliRunner
from conftest import copy_jobs  # the session's finished smoke runs into a W
from slurm_cluster import slurm_cluster  # noqa: F401 -- the session fixture

from rkbcal.case import load_case
from rkbcal.cli import main
from rkbcal.cli.common import ProgressDisplay, run_line
from rkbcal.errors import InputError
from rkbcal.experiments import rcm
from rkbcal.run import backends, engine, jobs, lock, workdir
from rkbcal.run.runner import Runner
from rkbcal.stats import designs

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "cases" / "smoke.toml"
RKBCAL = str(Path(sys.executable).with_name("rkbcal"))
MEASURED = ("wall_time", "peak_memory_mb")  # columns that measure the machine, not the result

FAKE = r"""
import hashlib, math, os, random, re, sys, time
args = sys.argv[1:]
deck = args[args.index("-in") + 1]
log = args[args.index("-log") + 1]
text = open(deck).read()
key = hashlib.sha256(text.encode()).hexdigest()[:12]
spheres = int(re.search(r"v_natoms>=(\d+)", text).group(1))
out = open(log, "w")
out.write("LIGGGHTS (Version LIGGGHTS-PUBLIC 3.8.0, fake engine of tests/test_scale.py)\n")
out.flush()
count = os.environ.get("FAKE_COUNT_DIR")
if count:
    open(os.path.join(count, f"{key}.{os.getpid()}"), "w").close()
hang = key in os.environ.get("FAKE_HANG_KEYS", "").split(",")
time.sleep(600 if hang else float(os.environ.get("FAKE_SLEEP", "0.05")))
if key in os.environ.get("FAKE_FAIL_KEYS", "").split(","):
    out.write("ERROR: fake failure of deck %s (test_scale.py)\n" % key)
    sys.exit(1)
rng = random.Random(int(key, 16))
angle = 18.0 + int(key, 16) % 1200 / 100.0
r = 2.825e-3
beans = spheres // 7
vol = beans * 7 * 4.0 / 3.0 * math.pi * r ** 3 / 0.55
tan = math.tan(math.radians(angle))
R = (3 * vol / (math.pi * tan)) ** (1.0 / 3.0)
H = R * tan
pts = []
while len(pts) < beans:
    x, y = rng.uniform(-R, R), rng.uniform(-R, R)
    rho = math.hypot(x, y)
    h = H - tan * rho
    if rho > R or h < 2 * r:
        continue
    pts.append((x, y, h - r if rng.random() < 0.5 else rng.uniform(r, h - r)))
offx = [-5.1, -1.7, 1.7, 5.1, -3.0, 0.0, 3.0]
offy = [-0.7, -0.4, -0.4, -0.7, 0.8, 1.4, 0.8]
if key in os.environ.get("FAKE_LOSE_KEYS", "").split(","):
    pts = pts[:-5]  # five beans left the box
rows = []
for b, (x, y, z) in enumerate(pts):
    phi = rng.uniform(0, 2 * math.pi)
    c, s = math.cos(phi), math.sin(phi)
    for dx, dy in zip(offx, offy):
        dx, dy = dx * 1e-3, dy * 1e-3
        rows.append("%d 1 %d %.6g %.6g %.6g 0 0 0 %.6g" % (len(rows) + 1, b + 1, x + c * dx - s * dy,
                                                         y + s * dx + c * dy, z, r))
os.makedirs("post", exist_ok=True)
with open("post/final.dump", "w") as fh:
    fh.write("ITEM: TIMESTEP\n100000\nITEM: NUMBER OF ATOMS\n%d\nITEM: BOX BOUNDS ff ff ff\n" % len(rows))
    fh.write("-0.2 0.2\n-0.2 0.2\n0 0.3\nITEM: ATOMS id type mol x y z vx vy vz radius\n")
    fh.write("\n".join(rows) + "\n")
for k, v in (("inserted_spheres", spheres), ("lift_start_time", 1.0), ("stop_reason", "settled"),
             ("sim_time", 3.0), ("ke_total", 1e-8), ("cylinder_gap", 0.01), ("final_spheres", spheres)):
    out.write("RKBCAL %s %s\n" % (k, v))
out.close()
"""


@pytest.fixture
def fake_liggghts(tmp_path, monkeypatch):
    """$RKBCAL_LIGGGHTS -> the fake engine; returns its path (in process command lines)."""
    d = tmp_path / "fakebin"
    d.mkdir()
    exe = d / "liggghts"
    exe.write_text(f"#!{sys.executable}\n" + FAKE)
    exe.chmod(0o755)
    counts = tmp_path / "starts"
    counts.mkdir()
    monkeypatch.setenv("RKBCAL_LIGGGHTS", str(exe))
    monkeypatch.setenv("FAKE_COUNT_DIR", str(counts))
    monkeypatch.setenv("FAKE_SLEEP", "0.05")
    for k in ("FAKE_FAIL_KEYS", "FAKE_HANG_KEYS", "FAKE_LOSE_KEYS", "RKBCAL_NO_PDEATHSIG"):
        monkeypatch.delenv(k, raising=False)
    yield exe


def deck_key(case, point, seed) -> str:
    spec = jobs.job_spec(case, point, seed)
    return hashlib.sha256(spec.files[rcm.DECK_NAME].encode()).hexdigest()[:12]


def processes_of(exe: Path, under: Path | None = None) -> list[int]:
    """pids whose command line mentions `exe` (the fake engine), zombies excluded; with `under`,
    only those working in a directory below it (other users of the machine run LIGGGHTS too)."""
    pids = []
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            cmd = Path(f"/proc/{name}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            stat = Path(f"/proc/{name}/stat").read_text()
        except OSError:
            continue
        if str(exe) in cmd and stat.rsplit(")", 1)[1].split()[0] != "Z":
            if under is not None:
                try:
                    if not os.readlink(f"/proc/{name}/cwd").startswith(str(under)):
                        continue
                except OSError:
                    continue
            pids.append(int(name))
    return pids


def _sigint_default() -> None:
    # a suite started as a background job (`make test &`) hands its children SIGINT ignored, which
    # Python then keeps ignored: the driver under test must get Ctrl-C as a terminal would send it
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def interruptible(argv, **kw) -> subprocess.Popen:
    """Popen of a driver that the test will stop with SIGINT."""
    return subprocess.Popen(argv, preexec_fn=_sigint_default, **kw)


def wait_until(cond, timeout=30.0, every=0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = cond()
        if v:
            return v
        time.sleep(every)
    return cond()


def cli(*args, env=None):
    return CliRunner().invoke(main, [str(a) for a in args], env=env)


def one_line_error(res, *words):
    assert res.exit_code == 2, res.output
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("rkbcal: error: "), res.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def stage_csvs(w: Path, stage: str) -> dict[str, pd.DataFrame]:
    out = {}
    for p in sorted((w / stage).glob("*.csv")):
        frame = pd.read_csv(p)
        out[p.name] = frame.drop(columns=[c for c in MEASURED if c in frame.columns])
    return out


def assert_same_csvs(a: Path, b: Path, stage: str):
    ca, cb = stage_csvs(a, stage), stage_csvs(b, stage)
    assert sorted(ca) == sorted(cb)
    for name in ca:
        pd.testing.assert_frame_equal(ca[name], cb[name], check_exact=False, rtol=1e-12, obj=name)


# --------------------------------------------------------------------------- options


def test_jobs_default_is_cores_over_ranks(monkeypatch, tmp_path):
    import rkbcal.stages.screen as scr

    seen = {}

    def fake_screen(w, case=None, *, runner, **kw):
        seen["runner"] = runner
        raise InputError("stop here (test)")

    monkeypatch.setattr(scr, "screen", fake_screen)
    cores = backends.cores()
    cli("screen", SMOKE, "--workdir", tmp_path / "a")
    r = seen["runner"]
    assert r.jobs == max(1, cores) and r.retries == 1 and r.ranks is None and r.backend is backends.LOCAL
    cli("screen", SMOKE, "--workdir", tmp_path / "b", "--mpi", 2)
    assert seen["runner"].jobs == max(1, cores // 2) and seen["runner"].ranks == 2
    cli("screen", SMOKE, "--workdir", tmp_path / "c", "--jobs", 3, "--retries", 0, "--timeout", 60)
    assert (seen["runner"].jobs, seen["runner"].retries, seen["runner"].timeout) == (3, 0, 60.0)
    # the library's defaults are the CLI's: the same jobs (at run time, for the case's ranks) and retries
    lib = Runner(tmp_path / "d")
    assert lib.retries == 1 and lib.workers(load_case(SMOKE)) == max(1, cores)
    for cmd in ("screen", "ascent", "ccd", "validate", "study", "run"):
        res = cli(cmd, "--help")
        assert res.exit_code == 0
        for opt in ("--backend", "--mpi", "--timeout", "--partition", "--time-limit", "--mem", "--sbatch-args"):
            assert opt in res.output, (cmd, opt)
        if cmd != "run":
            assert "--jobs" in res.output and "--retries" in res.output, cmd


def test_slurm_options_are_validated(tmp_path):
    w = tmp_path / "w"
    one_line_error(cli("screen", SMOKE, "--workdir", w, "--partition", "debug"), "--partition", "--backend slurm")
    one_line_error(
        cli("screen", SMOKE, "--workdir", w, "--backend", "slurm", "--mpi", 2, "--sbatch-args", "--ntasks=4"),
        "--ntasks",
        "--mpi",
    )
    for bad in (
        "-n 4",
        "-n4",
        "--ntasks 2",
        "--time=5",
        "-p debug",
        "--mem=1G",
        "--array=1-3",
        "--output=x.log",
        "-J name",
    ):
        with pytest.raises(InputError):
            backends.parse_sbatch_args(bad, ranks_given=True)
    assert backends.parse_sbatch_args("--qos=short --account 'my acct' -N 1") == [
        "--qos=short",
        "--account",
        "my acct",
        "-N",
        "1",
    ]
    one_line_error(cli("screen", SMOKE, "--workdir", w, "--backend", "slurm", "--mem", "lots"), "--mem")
    one_line_error(cli("screen", SMOKE, "--workdir", w, "--backend", "slurm", "--time-limit", "soon"), "--time-limit")
    assert backends.slurm_seconds("30") == 1800 and backends.slurm_seconds("1:00:00") == 3600
    assert backends.slurm_seconds("1-02") == 93600 and backends.slurm_seconds("5:30") == 330
    be = backends.SlurmBackend(time_limit="5")
    be._tools = {t: f"/usr/bin/{t}" for t in ("sbatch", "squeue", "scancel")}
    with pytest.raises(InputError, match="shorter than the run timeout"):
        be.prepare(ranks=1, timeout=600)
    be.prepare(ranks=1, timeout=200)


def test_sbatch_command_line(tmp_path):
    be = backends.SlurmBackend(partition="debug", mem="2G", sbatch_args="--qos=short")
    be._tools = {"sbatch": "/usr/bin/sbatch"}
    d = tmp_path / "jobs" / ".0123456789abcdef.host.42.tmp"
    argv = be.sbatch_argv(d, ranks=2, timeout=600)
    assert argv[0] == "/usr/bin/sbatch" and argv[-1] == str(d / backends.SLURM_SCRIPT)
    assert "--ntasks=2" in argv and "--partition=debug" in argv and "--mem=2G" in argv
    assert "--time=12" in argv  # (600 s + 2 min) in minutes
    assert "--job-name=rkbcal-0123456789abcdef" in argv and f"--chdir={d}" in argv and "--qos=short" in argv
    script = be._script(d, "in.rcm", 2, 600.0, "/usr/bin/liggghts")
    assert script.startswith(f"#!{sys.executable}\n") and "slurm_job_main" in script
    compile(script, "slurm-job.py", "exec")


# --------------------------------------------------------------------------- progress and log


def test_progress_display_on_a_terminal():
    buf = io.StringIO()
    d = ProgressDisplay("screen", stream=buf, tty=True, refresh=0)
    d(1, 4, {"status": "ok", "repose_angle": 21.5, "job_id": "a", "cached": True})
    d(2, 4, {"status": "failed", "repose_angle": None, "job_id": "b", "message": "LIGGGHTS failed"})
    status = d.status()
    assert "2/4 done" in status and "running" in status and "1 failed" in status and "eta" in status
    d.close()
    text = buf.getvalue()
    assert "[1/4] ok 21.50 deg job a (cached)" in text and "\x1b[2K" in text
    assert text.rstrip().splitlines()[-1].split("\x1b[2K")[-1].startswith("screen: 2/4 runs (1 cached, 1 failed)")
    plain = io.StringIO()
    d = ProgressDisplay("screen", stream=plain, tty=False)
    d(1, 2, {"status": "ok", "repose_angle": 20.0, "job_id": "a"})
    d.close()
    assert plain.getvalue() == "[1/2] ok 20.00 deg job a\n"  # no status line, no escapes off a terminal
    assert (
        run_line(3, 5, {"status": "ok", "repose_angle": 1.0, "job_id": "x", "message": "retry 1 (seed +1000)"})
        == "[3/5] ok 1.00 deg job x (retry 1 (seed +1000))"
    )


def test_stage_log_and_progress_through_the_cli(fake_liggghts, tmp_path):
    w = tmp_path / "w"
    res = cli("screen", SMOKE, "--workdir", w, "--repeats", 1, "--jobs", 2)
    assert res.exit_code == 0, res.output
    assert len([x for x in res.stderr.splitlines() if x.startswith("[")]) == 13
    log = (w / "screen" / "stage.log").read_text().splitlines()
    assert " start screen " in log[0] and "backend local jobs 2" in log[0]
    runs = [x for x in log if " run job " in x]
    assert len(runs) == 13 and all("(new)" in x for x in runs)
    assert " end screen ok: 13 runs (13 new, 0 cached, 0 failed)" in log[-1]
    res = cli("screen", SMOKE, "--workdir", w, "--repeats", 1, "--quiet")
    assert res.exit_code == 0 and not res.stderr.strip()
    log = (w / "screen" / "stage.log").read_text().splitlines()
    assert " end screen ok: 13 runs (0 new, 13 cached, 0 failed)" in log[-1]
    result = json.loads(next((w / "jobs").glob("*/result.json")).read_text())
    assert result["backend"] == "local" and result["backend_job_id"] is None
    assert not list((w / "jobs").glob(".*.tmp"))


# --------------------------------------------------------------------------- the lock


def test_second_writer_refused_and_a_dead_holder_does_not_stick(fake_liggghts, tmp_path):
    w = tmp_path / "w"
    w.mkdir()
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            f"""
import sys, time
sys.path.insert(0, {str(ROOT)!r})
from rkbcal.run import lock
with lock.hold({str(w)!r}, "rkbcal screen (test holder)"):
    print("held", flush=True)
    time.sleep(120)
""",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        line = one_line_error(
            cli("screen", SMOKE, "--workdir", w, "--repeats", 1),
            "in use by",
            f"pid {holder.pid}",
            "rkbcal screen (test holder)",
        )
        assert str(w) in line
        assert lock.is_locked(w)
        holder.send_signal(signal.SIGKILL)
        holder.wait(10)
        assert not lock.is_locked(w)  # the kernel dropped the dead holder's flock
        res = cli("screen", SMOKE, "--workdir", w, "--repeats", 1, "--quiet")
        assert res.exit_code == 0, res.output
    finally:
        holder.kill()
        holder.wait()


def test_lock_is_reentrant_through_its_object_only(tmp_path):
    held = lock.WorkdirLock(tmp_path, "outer")
    with held.held():
        with held.held("inner"):  # a stage's runs inside its CLI command: the run context's one lock
            assert lock.is_locked(tmp_path)
        assert lock.holder(tmp_path)["command"] == "outer"
        with pytest.raises(InputError, match="in use by `outer`"):  # nothing is shared through the process
            with lock.hold(tmp_path, "another"):
                pass
    assert not lock.is_locked(tmp_path) and lock.holder(tmp_path) is None


# --------------------------------------------------------------------------- failures and retries


def pb_points(case):
    fs = designs.as_factors(case.factors)
    from rkbcal.stages import tidy_natural

    design = tidy_natural(designs.plackett_burman(fs, center_points=1), [f.symbol for f in fs])
    return design, [{f.symbol: float(r[f.symbol]) for f in fs} for _, r in design.iterrows()]


def test_failed_run_retried_with_a_new_recorded_seed(fake_liggghts, tmp_path, monkeypatch):
    case = load_case(SMOKE)
    design, points = pb_points(case)
    monkeypatch.setenv(
        "FAKE_FAIL_KEYS",
        ",".join([deck_key(case, points[2], 0), deck_key(case, points[5], 0), deck_key(case, points[5], 1000)]),
    )
    w = tmp_path / "w"
    res = cli("screen", SMOKE, "--workdir", w, "--repeats", 1, "--jobs", 2)
    assert res.exit_code == 0, res.output
    runs = pd.read_csv(w / "screen" / "runs.csv")
    assert len(runs) == 13 and "attempt" in runs.columns
    r3, r6 = runs[runs["point"] == 3].iloc[0], runs[runs["point"] == 6].iloc[0]
    assert (r3["seed"], r3["attempt"], r3["status"]) == (1000, 1, "ok") and r3["message"].startswith("retry 1")
    assert (r6["seed"], r6["attempt"], r6["status"]) == (1000, 1, "failed")  # retried once, failed again
    assert (runs.drop(index=[2, 5])["seed"] == 0).all()
    assert res.output.count("failed: point 6 seed 1000") == 1
    log = (w / "screen" / "stage.log").read_text()
    assert log.count("ERROR: fake failure") >= 3  # the log tail of each failed attempt
    again = cli("screen", SMOKE, "--workdir", w, "--repeats", 1, "--jobs", 2, "--quiet")
    assert again.exit_code == 0
    pd.testing.assert_frame_equal(pd.read_csv(w / "screen" / "runs.csv"), runs)  # resume: the same retries
    assert len(list((tmp_path / "starts").iterdir())) == 13 + 2  # nothing ran twice
    res0 = cli("screen", SMOKE, "--workdir", tmp_path / "w0", "--repeats", 1, "--retries", 0, "--quiet")
    assert res0.exit_code == 0 and res0.output.count("failed: point") == 2


def test_all_failed_stops_with_one_line_naming_jobs_and_log_tails(fake_liggghts, tmp_path, monkeypatch):
    case = load_case(SMOKE)
    _, points = pb_points(case)
    keys = [deck_key(case, p, s) for p in points for s in (0, 1000)]
    monkeypatch.setenv("FAKE_FAIL_KEYS", ",".join(keys))
    line = one_line_error(
        cli("screen", SMOKE, "--workdir", tmp_path, "--repeats", 1, "--quiet"),
        "all 13 runs failed",
        "ERROR: fake failure",
        "stage.log",
    )
    assert "failed" in line


def test_timeout_is_a_status_and_nothing_is_left_running(fake_liggghts, tmp_path, monkeypatch):
    case = load_case(SMOKE)
    p = case.defaults()
    monkeypatch.setenv("FAKE_HANG_KEYS", deck_key(case, p, 0))
    t0 = time.monotonic()
    r = jobs.run_job(case, p, 0, tmp_path, timeout=1.0)
    assert r["status"] == "timeout" and "wall-clock timeout" in r["message"]
    assert time.monotonic() - t0 < 15
    assert not processes_of(fake_liggghts)
    assert jobs.run_job(case, p, 0, tmp_path)["cached"] is True


def test_lost_beans_is_a_status(fake_liggghts, tmp_path, monkeypatch):
    case = load_case(SMOKE)
    p = case.defaults()
    monkeypatch.setenv("FAKE_LOSE_KEYS", deck_key(case, p, 0))
    r = jobs.run_job(case, p, 0, tmp_path)
    assert r["status"] == "lost_beans" and r["beans_lost"] == 5 and "left the simulation box" in r["message"]
    assert jobs.run_job(case, p, 1, tmp_path)["status"] == "ok"


# --------------------------------------------------------------------------- interrupted stages


@pytest.fixture(scope="module")
def reference_screen(tmp_path_factory):
    """An uninterrupted `rkbcal screen --repeats 1` on the fake engine."""
    d = tmp_path_factory.mktemp("ref")
    exe = d / "liggghts"
    exe.write_text(f"#!{sys.executable}\n" + FAKE)
    exe.chmod(0o755)
    env = {**os.environ, "RKBCAL_LIGGGHTS": str(exe), "FAKE_SLEEP": "0.05"}
    for k in ("FAKE_FAIL_KEYS", "FAKE_HANG_KEYS", "FAKE_COUNT_DIR"):
        env.pop(k, None)
    w = d / "w"
    p = subprocess.run(
        [RKBCAL, "screen", str(SMOKE), "--workdir", str(w), "--repeats", "1", "--quiet"],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    return w


@pytest.mark.parametrize("how", ["SIGINT", "SIGTERM", "SIGKILL", "SIGKILL-no-pdeathsig"])
def test_kill_mid_stage_then_resume(how, fake_liggghts, reference_screen, tmp_path):
    w = tmp_path / "w"
    env = {**os.environ, "FAKE_SLEEP": "1.0"}
    if how.endswith("no-pdeathsig"):
        env[engine.ENV_NO_PDEATHSIG] = "1"
    argv = [RKBCAL, "screen", str(SMOKE), "--workdir", str(w), "--repeats", "1", "--jobs", "2"]
    proc = interruptible(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_until(lambda: list((w / "jobs").glob("*/result.json")) if (w / "jobs").is_dir() else [], 60)
        assert wait_until(lambda: processes_of(fake_liggghts), 10)  # killed while runs are in flight
        proc.send_signal(getattr(signal, how.split("-")[0]))
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    expected = {"SIGINT": 130, "SIGTERM": 143}.get(how, -9)
    assert proc.returncode == expected, err
    if how in ("SIGINT", "SIGTERM"):
        assert "run the same command again to resume" in err
        assert not processes_of(fake_liggghts)  # the driver killed its runs before it exited
        # no scratch dir left, but one whose engine had just finished (kept for adoption)
        assert all((d / engine.ENGINE_RECORD).is_file() for d in (w / "jobs").glob(".*.tmp"))
        assert "interrupted" in (w / "screen" / "stage.log").read_text().splitlines()[-1]
    elif how == "SIGKILL":
        assert wait_until(lambda: not processes_of(fake_liggghts), 10)  # pdeathsig: the kernel killed them
    else:
        assert processes_of(fake_liggghts)  # orphans: the rerun must deal with them
    finished = {p.parent.name: p.stat().st_mtime_ns for p in (w / "jobs").glob("*/result.json")}
    assert all(json.loads((w / "jobs" / j / "result.json").read_text())["status"] == "ok" for j in finished)
    starts = {p.name for p in (tmp_path / "starts").iterdir()}
    env = {**os.environ, "FAKE_SLEEP": "0.05"}
    p = subprocess.run(argv + ["--quiet"], env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert not processes_of(fake_liggghts)
    assert {
        p.parent.name: p.stat().st_mtime_ns for p in (w / "jobs").glob("*/result.json") if p.parent.name in finished
    } == finished  # no finished simulation was redone
    new = {p.name.split(".")[0] for p in (tmp_path / "starts").iterdir()} - {s.split(".")[0] for s in starts}
    keys_done = {hashlib.sha256((w / "jobs" / j / rcm.DECK_NAME).read_bytes()).hexdigest()[:12] for j in finished}
    assert not (new & keys_done)
    assert_same_csvs(w, reference_screen, "screen")
    assert not list((w / "jobs").glob(".*.tmp"))


def test_stale_scratch_is_cleaned_and_a_finished_one_adopted(fake_liggghts, tmp_path, monkeypatch):
    case = load_case(SMOKE)
    p = case.defaults()
    first = jobs.run_job(case, p, 0, tmp_path / "a")
    src = jobs.job_dir(tmp_path / "a", first["job_id"])
    # a finished run whose driver died before it analysed it: engine.json, no result.json
    spec = jobs.job_spec(case, p, 0)
    root = tmp_path / "w" / "jobs"
    root.mkdir(parents=True)
    done = root / f".{spec.job_id}.otherhost.999999.tmp"
    import shutil

    shutil.copytree(src, done)
    (done / jobs.RESULT_NAME).unlink()
    # a run killed mid-way: no engine.json; and a torn temp file of an atomic write
    torn = root / f".{jobs.job_spec(case, p, 1).job_id}.otherhost.999999.tmp"
    torn.mkdir()
    (torn / "in.rcm").write_text("half")
    (tmp_path / "w" / "screen").mkdir()
    (tmp_path / "w" / "screen" / ".runs.csv.abc123.tmp").write_text("half")
    counts = workdir.clean_workdir(tmp_path / "w")
    assert counts["removed"] == 1 and counts["kept"] == 1 and counts["temp_files"] == 1
    assert done.is_dir() and not torn.exists()
    monkeypatch.setenv("RKBCAL_LIGGGHTS", str(tmp_path / "no-engine-needed"))
    r = jobs.run_job(case, p, 0, tmp_path / "w")
    assert r["adopted"] is True and r["status"] == "ok"
    assert r["repose_angle"] == pytest.approx(first["repose_angle"])
    assert jobs.load_result(jobs.job_dir(tmp_path / "w", spec.job_id)) is not None and not done.exists()


def test_orphan_recorded_by_a_dead_driver_is_killed(fake_liggghts, tmp_path, monkeypatch):
    monkeypatch.setenv("FAKE_SLEEP", "60")
    d = tmp_path / "jobs" / ".0000000000000000.host.1.tmp"
    d.mkdir(parents=True)
    (d / "in.rcm").write_text("v_natoms>=700\n")
    # started by a process that exits at once, as an orphan is: not our child (init reaps it)
    launch = subprocess.run(
        [
            sys.executable,
            "-c",
            "import subprocess, sys; print(subprocess.Popen(sys.argv[1:], "
            "start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).pid)",
            str(fake_liggghts),
            "-in",
            "in.rcm",
            "-log",
            "log.liggghts",
        ],
        cwd=d,
        capture_output=True,
        text=True,
    )
    pid = int(launch.stdout.strip())
    engine.write_pid_record(d / engine.PID_NAME, pid)
    assert wait_until(lambda: processes_of(fake_liggghts), 10) == [pid]
    counts = workdir.clean_workdir(tmp_path)
    assert counts["killed"] == 1 and counts["removed"] == 1
    assert wait_until(lambda: not processes_of(fake_liggghts), 10)
    # a record whose pid now belongs to another process is left alone
    other = subprocess.Popen(["sleep", "30"], start_new_session=True)
    try:
        rec = tmp_path / "rec.json"
        engine.write_pid_record(rec, other.pid)
        data = json.loads(rec.read_text())
        assert data["create_time"] == pytest.approx(psutil.Process(other.pid).create_time())
        rec.write_text(json.dumps({**data, "create_time": data["create_time"] + 1}))
        assert engine.kill_recorded(rec) == "gone" and other.poll() is None
        # a record of an older rkbcal holds the start in clock ticks since boot: still compared
        old = {k: v for k, v in data.items() if k != "create_time"}
        rec.write_text(json.dumps({**old, "start_ticks": engine._start_ticks(other.pid) + 1}))
        assert engine.kill_recorded(rec) == "gone" and other.poll() is None
        with open(f"/proc/{other.pid}/stat") as fh:  # what older rkbcal read: field 22
            assert engine._start_ticks(other.pid) == int(fh.read().rsplit(")", 1)[1].split()[19])
        rec.write_text(json.dumps({**old, "start_ticks": engine._start_ticks(other.pid)}))
        assert engine.kill_recorded(rec) == "killed" and other.wait(10) is not None
    finally:
        other.kill()
        other.wait()


def test_group_members_take_descendants_in_their_own_groups():
    """A run's tree as _MemoryProbe sees it: the leader's group and its descendants, also those in a
    group of their own (Open MPI's ranks); not the driver."""
    leader = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import subprocess, sys, time\n"
            "k = subprocess.Popen(['sleep', '30'], start_new_session=True)\n"
            "print(k.pid, flush=True)\ntime.sleep(30)",
        ],
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        kid = int(leader.stdout.readline())
        members = engine._group_members(leader.pid)
        assert {leader.pid, kid} <= members and os.getpid() not in members
        assert engine._comm(kid) == "sleep" and engine._create_time(kid) is not None
        engine._kill_group(kid, grace=2.0)
    finally:
        engine._kill_group(leader.pid, grace=2.0)
        leader.wait(10)
    assert not psutil.pid_exists(leader.pid) and engine._create_time(leader.pid) is None


def test_interrupted_run_leaves_no_record(fake_liggghts, tmp_path, monkeypatch):
    """The run context's stop while a run is in flight: engine.Interrupted, no result.json, no scratch dir."""
    monkeypatch.setenv("FAKE_SLEEP", "30")
    case = load_case(SMOKE)
    box = {}

    def go():
        try:
            box["r"] = jobs.run_job(case, case.defaults(), 0, tmp_path, stop=stop)
        except BaseException as exc:  # noqa: BLE001
            box["e"] = exc

    stop = engine.Stop()
    t = threading.Thread(target=go)
    t.start()
    assert wait_until(lambda: processes_of(fake_liggghts), 10)
    stop.set()
    t.join(20)
    assert isinstance(box.get("e"), engine.Interrupted), box
    assert not processes_of(fake_liggghts)
    assert not list((tmp_path / "jobs").iterdir())


# --------------------------------------------------------------------------- SLURM


def test_slurm_backend_matches_local_on_the_fake_engine(slurm_cluster, fake_liggghts, tmp_path):
    env = {**os.environ, "RKBCAL_SLURM_POLL": "0.3"}
    a, b = tmp_path / "local", tmp_path / "slurm"
    p = subprocess.run(
        [RKBCAL, "screen", str(SMOKE), "--workdir", str(a), "--repeats", "1", "--quiet"],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    p = subprocess.run(
        [
            RKBCAL,
            "screen",
            str(SMOKE),
            "--workdir",
            str(b),
            "--repeats",
            "1",
            "--quiet",
            "--backend",
            "slurm",
            "--partition",
            slurm_cluster.partition,
            "--mem",
            "200M",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr
    assert_same_csvs(a, b, "screen")
    ra = [jobs.load_result(x.parent) for x in sorted((a / "jobs").glob("*/result.json"))]
    rb = {r["job_id"]: r for r in (jobs.load_result(x.parent) for x in (b / "jobs").glob("*/result.json"))}
    for r in ra:
        s = rb[r["job_id"]]
        assert set(s) == set(r)  # the same shape
        assert s["repose_angle"] == r["repose_angle"] and s["status"] == r["status"]
        assert s["backend"] == "slurm" and s["backend_job_id"].isdigit()
    assert "backend slurm (partition debug" in (b / "screen" / "stage.log").read_text()
    assert slurm_cluster.wait_empty(30)


def test_slurm_ctrl_c_cancels_and_a_cancelled_job_is_a_status(slurm_cluster, fake_liggghts, tmp_path):
    env = {**os.environ, "RKBCAL_SLURM_POLL": "0.3", "FAKE_SLEEP": "30"}
    w = tmp_path / "w"
    proc = interruptible(
        [RKBCAL, "screen", str(SMOKE), "--workdir", str(w), "--repeats", "1", "--backend", "slurm"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert wait_until(lambda: len(processes_of(fake_liggghts)) >= 1, 60)
        assert slurm_cluster.queue()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert slurm_cluster.wait_empty(30), slurm_cluster.queue()
    assert wait_until(lambda: not processes_of(fake_liggghts), 30)
    assert not list((w / "jobs").glob("*/result.json"))

    # a job cancelled behind rkbcal's back: a recorded failure naming the SLURM state
    case = load_case(SMOKE)
    be = backends.SlurmBackend(poll_interval=0.3)
    os.environ["FAKE_SLEEP"] = "30"
    box = {}
    t = threading.Thread(
        target=lambda: box.update(r=jobs.run_job(case, case.defaults(), 0, tmp_path / "x", backend=be))
    )
    try:
        t.start()
        jid = wait_until(lambda: [line.split()[0] for line in slurm_cluster.queue() if "RUNNING" in line], 60)
        assert jid
        assert wait_until(lambda: processes_of(fake_liggghts), 30)
        slurm_cluster.run("scancel", jid[0])
        t.join(120)
    finally:
        os.environ["FAKE_SLEEP"] = "0.05"
    r = box["r"]
    assert r["status"] == "failed" and "CANCELLED" in r["message"] and r["backend"] == "slurm"
    assert wait_until(lambda: not processes_of(fake_liggghts), 30)


# --------------------------------------------------------------------------- real engine


def _run_two_seeds(w: Path, backend) -> pd.DataFrame:
    case = load_case(SMOKE)
    design = pd.DataFrame([{"point": 1, **{f.symbol: f.default for f in case.factors}}])
    return Runner(w, backend=backend, jobs=2).run_points(case, design, repeats=2, stage="test")


@pytest.mark.liggghts
def test_slurm_equals_local_on_liggghts(slurm_cluster, tmp_path, monkeypatch, smoke_seeds):
    """Two seeds through SLURM against the same two run locally (the session's smoke runs at the defaults,
    seeds 0 and 1)."""
    monkeypatch.setenv("RKBCAL_SLURM_POLL", "0.5")
    copy_jobs(smoke_seeds, tmp_path / "local")
    local = _run_two_seeds(tmp_path / "local", backends.LOCAL)
    slurm = _run_two_seeds(tmp_path / "slurm", backends.SlurmBackend())
    assert list(local["job_id"]) == list(slurm["job_id"])
    assert list(local["status"]) == ["ok", "ok"] == list(slurm["status"])
    assert list(local["repose_angle"]) == list(slurm["repose_angle"])  # deterministic: same deck, same ranks
    for j in local["job_id"]:
        a = json.loads((tmp_path / "local" / "jobs" / j / "result.json").read_text())
        b = json.loads((tmp_path / "slurm" / "jobs" / j / "result.json").read_text())
        assert set(a) == set(b) and a["sim_time"] == b["sim_time"] and a["bean_count"] == b["bean_count"]
        assert b["peak_memory_mb"] > 0  # measured on the node, as locally
    assert slurm_cluster.wait_empty(30)


def _optimum(w: Path):
    """A W ready for `rkbcal validate`: the case and an optimize/summary.csv at the defaults."""
    case = load_case(SMOKE)
    (w / "optimize").mkdir(parents=True)
    row = {
        "algorithm": "recommended",
        "C": case.factor("C").default,
        "D": case.factor("D").default,
        "predicted_repose_angle": 22.1,
    }
    pd.DataFrame([row]).to_csv(w / "optimize" / "summary.csv", index=False)


def _liggghts_running(under: Path) -> list[int]:
    return processes_of(Path(engine.find_liggghts()), under)


@pytest.mark.liggghts
def test_real_kill_mid_validate_then_resume(tmp_path, smoke_seeds):
    """validate killed mid-run and resumed gives the CSVs of an uninterrupted validate: the reference is
    the session's smoke runs at the defaults (seeds 0-2, the runs it asks for); the killed one runs."""
    ref, w = tmp_path / "ref", tmp_path / "w"
    for d in (ref, w):
        _optimum(d)
    copy_jobs(smoke_seeds, ref)
    base = [RKBCAL, "validate", str(SMOKE), "--repeats", "3", "--no-render"]
    p = subprocess.run(
        base + ["--workdir", str(ref), "--jobs", "2", "--quiet"], capture_output=True, text=True, timeout=900
    )
    assert p.returncode == 0, p.stderr
    proc = subprocess.Popen(
        base + ["--workdir", str(w), "--jobs", "1"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        assert wait_until(
            lambda: list((w / "jobs").glob("*/result.json")) if (w / "jobs").is_dir() else [], 600, every=0.5
        )
        time.sleep(1.0)  # the second run is under way
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    finally:
        proc.kill()
    assert wait_until(lambda: not _liggghts_running(tmp_path), 15), "an orphan LIGGGHTS outlived its driver"
    finished = {x.parent.name: x.stat().st_mtime_ns for x in (w / "jobs").glob("*/result.json")}
    assert 1 <= len(finished) < 3
    p = subprocess.run(
        base + ["--workdir", str(w), "--jobs", "2", "--quiet"], capture_output=True, text=True, timeout=900
    )
    assert p.returncode == 0, p.stderr
    assert {
        x.parent.name: x.stat().st_mtime_ns for x in (w / "jobs").glob("*/result.json") if x.parent.name in finished
    } == finished
    assert_same_csvs(w, ref, "validate")
    assert not _liggghts_running(tmp_path)
