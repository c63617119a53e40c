"""Where a run executes: this machine (``local``) or a SLURM cluster (``slurm``).

One narrow interface, used by :func:`rkbcal.run.jobs.run_job` (and so by the
:class:`rkbcal.run.runner.Runner` and every stage)::

    backend.find_engine(binary) -> str    # the engine's path (InputError if there is none), before any job dir
    backend.prepare(ranks=K, timeout=S)   # validate options for these runs (InputError), once
    backend.run(job_dir, deck, ranks=K, timeout=S, binary=B, stop=STOP) -> engine.EngineRun  # blocking
    backend.default_jobs(ranks) -> int    # concurrent runs when --jobs is not given
    backend.counts(stop) -> {"running": n, "queued": m}   # for the progress display

Stopping (Ctrl-C) goes through the run context's ``engine.Stop``: local runs are in its
process groups, and the SLURM backend adds its scancel as a hook of the Stop it was given.

and ``cleanup_scratch(dir)`` stops what a dead driver left running for a scratch dir.

``run`` is given a scratch job directory that already holds the deck, meshes and
params.json; when it returns, the directory holds LIGGGHTS's outputs and the
driver analyses them (``jobs.analyse``), so ``result.json`` has the same shape
whichever backend ran it. A run that the backend stopped because the driver is
stopping raises ``engine.Interrupted``; a run that failed (LIGGGHTS error,
timeout, SLURM FAILED / TIMEOUT / OUT_OF_MEMORY / NODE_FAIL) returns an
EngineRun saying so and becomes a recorded status.

The SLURM backend submits one batch job per run with ``sbatch`` (partition, time
limit, ``--ntasks`` = MPI ranks, memory), polls ``squeue`` from one thread for
all runs in flight, reads the final state with ``sacct`` (or ``scontrol`` when
accounting is off), and ``scancel``s on Ctrl-C. The batch script is a short
Python program (the driver's interpreter, so the cluster needs the same
environment on a shared file system, as it needs the job directories) that runs
``engine.run`` in the job directory and writes ``engine.json``: the run's exit
code, wall time and peak memory measured on the compute node exactly as a
local run measures them. Every SLURM command is an argument list, never a shell.
"""

from __future__ import annotations

import json
import math
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import MappingProxyType

from ..errors import InputError
from ..util import atomic_write_json, atomic_write_text
from . import engine
from .engine import ENGINE_RECORD

SLURM_JOB_FILE = "slurm.jobid"
SLURM_SCRIPT = "slurm-job.py"
SLURM_OUT = "slurm.out"
BACKENDS = ("local", "slurm")
SLURM_MARGIN = 120.0  # s added to the run timeout for the SLURM time limit (start-up, analysis)


def cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover
        return os.cpu_count() or 1


class Backend:
    name = "local"

    def find_engine(self, binary: str | None = None) -> str:
        """The engine these runs use: LIGGGHTS here (a missing engine is bad input, not a failed run)."""
        return engine.find_liggghts(binary)

    def prepare(self, *, ranks: int, timeout: float) -> None:
        """Refuse options that cannot work for runs of `ranks` ranks and `timeout` s."""

    def run(
        self,
        job_dir: Path,
        deck: str,
        *,
        ranks: int,
        timeout: float,
        binary: str | None = None,
        stop: engine.Stop | None = None,
    ) -> engine.EngineRun:
        raise NotImplementedError

    def default_jobs(self, ranks: int) -> int:
        return max(1, cores() // max(1, int(ranks)))

    def counts(self, stop: engine.Stop) -> dict:
        return {"running": stop.active(), "queued": 0}

    def describe(self) -> str:
        return self.name


class LocalBackend(Backend):
    """LIGGGHTS (or mpirun) on this machine, in its own process group: engine.run."""

    name = "local"

    def run(self, job_dir, deck, *, ranks, timeout, binary=None, stop=None):
        return engine.run(job_dir, deck, ranks=ranks, timeout=timeout, binary=binary, stop=stop)


LOCAL = LocalBackend()


def resolve(backend: Backend | str | None) -> Backend:
    """A backend object from an object, a name ("local", "slurm": default options) or None (local)."""
    if backend is None:
        return LOCAL
    if isinstance(backend, Backend):
        return backend
    if backend == "local":
        return LOCAL
    if backend == "slurm":
        return SlurmBackend()
    raise InputError(f"unknown backend {backend!r}; allowed: {', '.join(BACKENDS)}", field="--backend")


def cleanup_scratch(scratch: Path) -> str:
    """Stop what a dead driver left running for `scratch`: a local orphan process group (its
    ``engine.pid``) or an unfinished SLURM job (``slurm.jobid``, scancel). Returns "killed",
    "cancelled", "gone", "remote" or "none"."""
    how = engine.kill_recorded(Path(scratch) / engine.PID_NAME)
    jid = _read(Path(scratch) / SLURM_JOB_FILE)
    if jid and not (Path(scratch) / ENGINE_RECORD).is_file():
        tool = shutil.which("scancel")
        if tool is None:
            return "remote"
        _call([tool, jid], timeout=60)
        return "cancelled"
    return how


# --------------------------------------------------------------------------- SLURM

_TIME = re.compile(r"^(?:(\d+)-)?(\d+)(?::(\d+))?(?::(\d+))?$")
_MEM = re.compile(r"^\d+(?:\.\d+)?[KMGT]?$", re.I)
_PARTITION = re.compile(r"^[A-Za-z0-9_.\-]+(?:,[A-Za-z0-9_.\-]+)*$")
# options rkbcal sets itself: an --sbatch-args string must not set them behind its back
_OWN = MappingProxyType(
    {
        "--ntasks": ("-n", "--mpi K (the MPI ranks are part of the job id)"),
        "--ntasks-per-node": (None, "--mpi K"),
        "--cpus-per-task": ("-c", "--mpi K (one core per rank)"),
        "--time": ("-t", "--time-limit"),
        "--partition": ("-p", "--partition"),
        "--mem": (None, "--mem"),
        "--mem-per-cpu": (None, "--mem"),
        "--chdir": ("-D", "nothing: runs execute in their job directory"),
        "--output": ("-o", "nothing: the job writes slurm.out in its job directory"),
        "--error": ("-e", "nothing: the job writes slurm.out in its job directory"),
        "--job-name": ("-J", "nothing: jobs are named rkbcal-<job id>"),
        "--array": ("-a", "nothing: one SLURM job per run"),
        "--wrap": (None, "nothing: rkbcal writes the batch script"),
        "--parsable": (None, "nothing"),
    }
)
_TRANSIENT = re.compile(r"unable to contact|timed out|temporarily unavailable|try again|connection refused", re.I)
TERMINAL = frozenset(
    {
        "COMPLETED",
        "FAILED",
        "TIMEOUT",
        "CANCELLED",
        "NODE_FAIL",
        "PREEMPTED",
        "BOOT_FAIL",
        "DEADLINE",
        "OUT_OF_MEMORY",
        "REVOKED",
        "SPECIAL_EXIT",
    }
)
QUEUED = frozenset({"PENDING", "CONFIGURING", "REQUEUED", "REQUEUE_HOLD", "REQUEUE_FED", "RESV_DEL_HOLD", "SUSPENDED"})


def slurm_seconds(limit: str) -> float:
    """Seconds of a SLURM time limit: M, M:S, H:M:S, D-H, D-H:M, D-H:M:S."""
    m = _TIME.match(limit.strip())
    if not m or limit.strip() in ("",):
        raise InputError(
            f"value {limit!r} is not a SLURM time limit; allowed: minutes, MM:SS, HH:MM:SS, "
            f"D-HH, D-HH:MM or D-HH:MM:SS",
            field="--time-limit",
        )
    d, a, b, c = m.groups()
    if d is not None:  # D-H[:M[:S]]
        return int(d) * 86400 + int(a) * 3600 + int(b or 0) * 60 + int(c or 0)
    if b is None:
        return int(a) * 60.0  # minutes
    if c is None:
        return int(a) * 60 + int(b)  # M:S
    return int(a) * 3600 + int(b) * 60 + int(c)


def parse_sbatch_args(text: str | None, *, ranks_given: bool = False) -> list[str]:
    """Split a user's extra sbatch arguments (shlex, no shell) and refuse the ones rkbcal sets."""
    if not text:
        return []
    try:
        args = shlex.split(text)
    except ValueError as exc:
        raise InputError(f"cannot split {text!r}: {exc}", field="--sbatch-args") from None
    for tok in args:
        if not tok.startswith("-"):
            continue
        for long, (short, use) in _OWN.items():
            hit = tok == long or tok.startswith(long + "=")
            if short and not tok.startswith("--"):
                hit = hit or tok == short or (tok.startswith(short) and len(tok) > 2 and short[1] == tok[1])
            if hit:
                why = " (and --mpi is given)" if long in ("--ntasks", "--ntasks-per-node") and ranks_given else ""
                raise InputError(
                    f"--sbatch-args sets {long} ({tok!r}), which rkbcal sets itself{why}; allowed: {use}",
                    field="--sbatch-args",
                )
    return args


class _Waiter:
    def __init__(self, job_id: str):
        self.job_id = job_id
        self.state = "PENDING"
        self.final: dict = {}
        self.event = threading.Event()
        self.submitted = time.monotonic()


class SlurmBackend(Backend):
    """Each run is one ``sbatch`` job; see the module docstring."""

    name = "slurm"

    def __init__(
        self,
        *,
        partition: str | None = None,
        time_limit: str | None = None,
        mem: str | None = None,
        sbatch_args: str | list[str] | None = None,
        poll_interval: float | None = None,
        python: str | None = None,
        ranks_given: bool = False,
    ):
        if partition is not None and not _PARTITION.match(partition):
            raise InputError(
                f"value {partition!r} is not a partition name; allowed: letters, digits, _ . - (comma-separated list)",
                field="--partition",
            )
        if mem is not None and not _MEM.match(str(mem)):
            raise InputError(
                f"value {mem!r} is not a SLURM memory size; allowed: a number with an optional "
                f"K/M/G/T suffix (per node), e.g. 2G",
                field="--mem",
            )
        self.partition = partition
        self.time_limit = time_limit
        self.time_limit_s = slurm_seconds(time_limit) if time_limit else None
        self.mem = mem
        self.extra = (
            parse_sbatch_args(sbatch_args, ranks_given=ranks_given)
            if isinstance(sbatch_args, str) or sbatch_args is None
            else list(sbatch_args)
        )
        if not isinstance(sbatch_args, str) and sbatch_args:
            parse_sbatch_args(shlex.join(self.extra), ranks_given=ranks_given)
        env_poll = os.environ.get("RKBCAL_SLURM_POLL")
        self.poll_interval = float(poll_interval or (env_poll and float(env_poll)) or 2.0)
        self.python = python or sys.executable
        self._waiters: dict[str, _Waiter] = {}
        self._mutex = threading.Lock()
        self._poller: threading.Thread | None = None
        self._tools: dict[str, str] = {}

    # ---------------------------------------------------------------- interface
    def describe(self) -> str:
        bits = [
            f"partition {self.partition}" if self.partition else "default partition",
            f"time limit {self.time_limit}" if self.time_limit else "time limit from --timeout",
            f"mem {self.mem}" if self.mem else None,
            f"extra {shlex.join(self.extra)}" if self.extra else None,
        ]
        return "slurm (" + ", ".join(b for b in bits if b) + ")"

    def default_jobs(self, ranks: int) -> int:
        return 256  # submit everything pending; SLURM does the scheduling

    def prepare(self, *, ranks: int, timeout: float) -> None:
        for tool in ("sbatch", "squeue", "scancel"):
            self._tool(tool)
        if self.time_limit_s is not None and self.time_limit_s < timeout:
            raise InputError(
                f"SLURM time limit {self.time_limit} ({self.time_limit_s:.0f} s) is shorter than the "
                f"run timeout {timeout:g} s: SLURM would kill runs that rkbcal still waits for; "
                f"allowed: --time-limit of at least the timeout, or a smaller --timeout",
                field="--time-limit",
            )

    def counts(self, stop: engine.Stop | None = None) -> dict:
        with self._mutex:
            states = [w.state for w in self._waiters.values()]
        return {
            "running": sum(s in ("RUNNING", "COMPLETING") for s in states),
            "queued": sum(s in QUEUED for s in states),
        }

    def run(self, job_dir, deck, *, ranks, timeout, binary=None, stop=None):
        job_dir = Path(job_dir)
        stop = stop if stop is not None else engine.Stop()
        stop.add_hook(self._on_stop)  # Ctrl-C of the run context: scancel what is in flight
        if stop.is_set():
            raise engine.Interrupted("the driver is stopping")
        ranks = int(ranks)
        script = job_dir / SLURM_SCRIPT
        atomic_write_text(script, self._script(job_dir, deck, ranks, timeout, binary))
        os.chmod(script, 0o755)
        argv = self.sbatch_argv(job_dir, ranks, timeout)
        start = time.monotonic()
        for pause in (2.0, 5.0, 10.0, None):  # a busy or restarting slurmctld is not a refusal
            out = _call(argv, timeout=120)
            if out.returncode == 0 or pause is None or not _TRANSIENT.search(out.stderr or ""):
                break
            time.sleep(pause)
        if out.returncode != 0:
            msg = (out.stderr or out.stdout).strip().splitlines()
            raise InputError(
                f"sbatch refused the job: {msg[-1] if msg else f'exit code {out.returncode}'}; "
                f"allowed: options this cluster accepts (--partition, --time-limit, --mem, --mpi, "
                f"--sbatch-args)",
                file=str(job_dir),
                field="--backend slurm",
            )
        jid = out.stdout.strip().split(";")[0].strip()
        if not jid.isdigit():
            raise InputError(f"sbatch printed {out.stdout.strip()!r}, not a job id", field="--backend slurm")
        atomic_write_text(job_dir / SLURM_JOB_FILE, jid + "\n")
        w = _Waiter(jid)
        with self._mutex:
            self._waiters[jid] = w
            if self._poller is None or not self._poller.is_alive():
                self._poller = threading.Thread(target=self._poll_loop, name="rkbcal-squeue", daemon=True)
                self._poller.start()
        if stop.is_set():  # the stop came between sbatch and the registration above
            _call([self._tool("scancel"), jid], timeout=60)
        try:
            while not w.event.wait(0.2):
                pass
        except BaseException:
            _call([self._tool("scancel"), jid], timeout=60)
            raise
        finally:
            with self._mutex:
                self._waiters.pop(jid, None)
        if stop.is_set():
            raise engine.Interrupted(f"SLURM job {jid} cancelled: the driver is stopping")
        return self._outcome(job_dir, deck, ranks, binary, w, time.monotonic() - start)

    # ---------------------------------------------------------------- pieces
    def sbatch_argv(self, job_dir: Path, ranks: int, timeout: float) -> list[str]:
        minutes = math.ceil((float(timeout) + SLURM_MARGIN) / 60.0)
        name = job_dir.name.lstrip(".").split(".")[0]  # the job id of a scratch dir .<id>.<host>.<pid>.tmp
        argv = [
            self._tool("sbatch"),
            "--parsable",
            f"--job-name=rkbcal-{name}",
            f"--chdir={job_dir}",
            f"--output={job_dir / SLURM_OUT}",
            f"--ntasks={ranks}",
            "--cpus-per-task=1",
            f"--time={self.time_limit or minutes}",
            "--export=ALL",
        ]
        if self.partition:
            argv.append(f"--partition={self.partition}")
        if self.mem:
            argv.append(f"--mem={self.mem}")
        return argv + self.extra + [str(job_dir / SLURM_SCRIPT)]

    def _script(self, job_dir: Path, deck: str, ranks: int, timeout: float, binary: str | None) -> str:
        root = str(Path(__file__).resolve().parents[2])
        args = {"job_dir": str(job_dir), "deck": deck, "ranks": ranks, "timeout": float(timeout), "binary": binary}
        return (
            f"#!{self.python}\n"
            f"# rkbcal SLURM job: LIGGGHTS in its job directory, then engine.json for the driver\n"
            f"import sys\n"
            f"sys.path.insert(0, {root!r})\n"
            f"from rkbcal.run.backends import slurm_job_main\n"
            f"sys.exit(slurm_job_main({json.dumps(args)!r}))\n"
        )

    def _tool(self, name: str) -> str:
        if name not in self._tools:
            path = shutil.which(name)
            if not path:
                raise InputError(
                    f"{name} not found; allowed: the SLURM client tools on PATH "
                    f"(apt-get install -y slurm-client), or --backend local",
                    field="--backend",
                )
            self._tools[name] = path
        return self._tools[name]

    def _outcome(
        self, job_dir: Path, deck: str, ranks: int, binary: str | None, w: _Waiter, elapsed: float
    ) -> engine.EngineRun:
        state = w.final.get("state", "UNKNOWN")
        rec = job_dir / ENGINE_RECORD
        for _ in range(20 if state == "COMPLETED" else 2):  # a shared file system may lag
            if rec.is_file():
                break
            time.sleep(0.5)
        data = _load_json(rec)
        if data is not None:
            er = engine.EngineRun.from_dict(data)
            note = "" if state in ("COMPLETED", "UNKNOWN") else f"SLURM job {w.job_id} ended {state}"
            return engine.EngineRun(
                er.returncode,
                er.timed_out,
                er.wall_time,
                er.peak_memory_mb,
                er.peak_memory_total_mb,
                er.argv,
                note=note or er.note,
                host=er.host,
                backend_job_id=w.job_id,
            )
        try:
            argv = tuple(engine.command(binary or engine.find_liggghts(None), deck, ranks))
        except InputError:
            argv = ()
        reason = w.final.get("reason")
        note = (
            f"SLURM job {w.job_id} ended {state}"
            + (f" ({reason})" if reason else "")
            + f", exit code {w.final.get('exit_code', '?')}, no engine record"
        )
        rc = w.final.get("exit_code")
        return engine.EngineRun(
            rc if isinstance(rc, int) and rc != 0 else -1,
            state in ("TIMEOUT", "DEADLINE"),
            float(w.final.get("elapsed") or elapsed),
            float("nan"),
            float("nan"),
            argv,
            note=note,
            host=w.final.get("node", ""),
            backend_job_id=w.job_id,
        )

    def _on_stop(self) -> None:
        """The Stop's hook: scancel every job in flight and wait (60 s at most) until gone."""
        with self._mutex:
            ids = [j for j, w in self._waiters.items() if not w.event.is_set()]
        if not ids:
            return
        try:
            _call([self._tool("scancel"), *ids], timeout=60)
        except InputError:
            pass
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            with self._mutex:
                if all(w.event.is_set() for w in self._waiters.values() if w.job_id in ids):
                    return
            time.sleep(0.2)
        with self._mutex:
            for w in self._waiters.values():
                if w.job_id in ids:
                    w.final.setdefault("state", "CANCELLED")
                    w.event.set()

    def _poll_loop(self) -> None:
        failures = 0
        while True:
            time.sleep(self.poll_interval)
            with self._mutex:
                live = [w for w in self._waiters.values() if not w.event.is_set()]
            if not live:
                with self._mutex:
                    if not any(not w.event.is_set() for w in self._waiters.values()):
                        self._poller = None
                        return
                continue
            try:
                states = self._squeue([w.job_id for w in live])
            except Exception:  # noqa: BLE001 -- the poller must not die and leave runs waiting
                states = None
            if states is None:
                failures += 1
                if failures * self.poll_interval < 600:
                    continue
                states = {}  # squeue has failed for 10 minutes: ask for the final states
            failures = 0
            for w in live:
                st = states.get(w.job_id)
                if st is not None:
                    w.state = st
                if st is None or st in TERMINAL:
                    try:
                        w.final = self._final(w.job_id, st)
                    except Exception:  # noqa: BLE001
                        w.final = {"state": st or "UNKNOWN"}
                    w.state = w.final.get("state", "UNKNOWN")
                    w.event.set()

    def _squeue(self, ids: list[str]) -> dict[str, str] | None:
        out = _call([self._tool("squeue"), "-h", "-t", "all", "-o", "%i|%T", f"--jobs={','.join(ids)}"], timeout=60)
        if out.returncode != 0:
            if "invalid job id" in (out.stderr or "").lower():
                return {}
            return None
        states = {}
        for line in out.stdout.splitlines():
            if "|" in line:
                jid, st = line.split("|", 1)
                states[jid.strip()] = st.strip().split()[0].rstrip("+") if st.strip() else "UNKNOWN"
        return states

    def _final(self, jid: str, seen: str | None) -> dict:
        """State, exit code, elapsed and node of a finished job: sacct, else scontrol."""
        sacct = shutil.which("sacct")
        if sacct:
            out = _call(
                [sacct, "-n", "-X", "-P", "-j", jid, "-o", "State,ExitCode,ElapsedRaw,NodeList,Reason"], timeout=60
            )
            line = out.stdout.strip().splitlines()[:1] if out.returncode == 0 else []
            if line:
                parts = line[0].split("|")
                if len(parts) >= 4 and parts[0]:
                    return {
                        "state": parts[0].split()[0].rstrip("+"),
                        "exit_code": _exit_code(parts[1]),
                        "elapsed": _float(parts[2]),
                        "node": parts[3],
                        "reason": parts[4] if len(parts) > 4 and parts[4] not in ("None", "") else None,
                    }
        scontrol = shutil.which("scontrol")
        if scontrol:
            out = _call([scontrol, "-o", "show", "job", jid], timeout=60)
            if out.returncode == 0 and "JobState=" in out.stdout:
                kv = dict(t.split("=", 1) for t in out.stdout.split() if "=" in t)
                return {
                    "state": kv.get("JobState", seen or "UNKNOWN"),
                    "exit_code": _exit_code(kv.get("ExitCode")),
                    "elapsed": _runtime(kv.get("RunTime")),
                    "node": kv.get("BatchHost", ""),
                    "reason": kv.get("Reason") if kv.get("Reason") not in (None, "None") else None,
                }
        return {"state": seen or "UNKNOWN"}


def _call(argv: list[str], timeout: float = 60) -> subprocess.CompletedProcess:
    try:
        return subprocess.run(argv, capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return subprocess.CompletedProcess(argv, 255, "", str(exc))


def _read(path: Path) -> str | None:
    try:
        return path.read_text().strip() or None
    except OSError:
        return None


def _load_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _exit_code(text) -> int | None:
    try:
        return int(str(text).split(":")[0])
    except (TypeError, ValueError):
        return None


def _float(text) -> float | None:
    try:
        return float(text)
    except (TypeError, ValueError):
        return None


def _runtime(text) -> float | None:
    if not text:
        return None
    try:
        return slurm_seconds(text)
    except InputError:
        return None


def slurm_job_main(args_json: str) -> int:
    """The batch job: run the engine here, write engine.json (atomic), exit 0 if it did."""
    args = json.loads(args_json)
    job_dir = Path(args["job_dir"])

    def stop(signum, frame):  # scancel / time limit: kill the run's group, write nothing
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    started = time.time()
    try:
        er = engine.run(
            job_dir, args["deck"], ranks=int(args["ranks"]), timeout=float(args["timeout"]), binary=args.get("binary")
        )
    except KeyboardInterrupt:
        return 143
    data = er.to_dict()
    data.update({"backend_job_id": os.environ.get("SLURM_JOB_ID"), "started_at": started, "backend": "slurm"})
    atomic_write_json(job_dir / ENGINE_RECORD, data)
    return 0
