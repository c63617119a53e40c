"""Where every pipeline run of LIGGGHTS starts: an argument list (never a shell), its own
process group, a wall-clock timeout, and the log parsed into plain data. (The SLURM backend
starts it through this module too, on the compute node; run/spindown.py's short lever
measurement runs LIGGGHTS itself with subprocess.run and a timeout.)

Nothing is left running: a run is killed (its whole process group) on timeout,
when its run context's :class:`Stop` is set (Ctrl-C / SIGTERM), and -- through
``setpriv --pdeathsig TERM`` when util-linux has it -- when the driver dies by
SIGKILL. Each run also leaves ``engine.pid`` (process group, host, boot id,
the leader's create time) in its scratch directory, so a later driver can find and kill an
orphan that outlived its parent (``kill_recorded``).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import psutil

from ..errors import InputError

DEFAULT_BINARY = "/usr/bin/liggghts"
ENV_BINARY = "RKBCAL_LIGGGHTS"
LOG_NAME = "log.liggghts"
STDOUT_NAME = "stdout.txt"
PID_NAME = "engine.pid"  # written next to the run: who to kill if the driver died
ENGINE_RECORD = "engine.json"  # the engine's outcome, written as soon as it ended (adoptable: jobs, backends)
ENV_NO_PDEATHSIG = "RKBCAL_NO_PDEATHSIG"  # set to 1 to start runs without setpriv --pdeathsig


class Interrupted(Exception):
    """A run stopped because the driver is stopping (Ctrl-C, SIGTERM, scancel): not a result."""


def find_liggghts(binary: str | None = None) -> str:
    """Resolve the engine: explicit path, $RKBCAL_LIGGGHTS, /usr/bin/liggghts, then PATH.

    A $RKBCAL_LIGGGHTS that names no executable file is an InputError, not a fallback:
    whoever set it meant that engine, and runs of another one would be cached as its."""
    env = "" if binary else (os.environ.get(ENV_BINARY) or "").strip()  # set but empty: as unset
    if env:
        if os.path.isfile(env) and os.access(env, os.X_OK):
            return env
        raise InputError(
            f"LIGGGHTS engine not found at {env!r}: {ENV_BINARY}={env!r} is not an executable file; "
            f"allowed: the path of an executable liggghts, or unset {ENV_BINARY} to use {DEFAULT_BINARY} "
            f"or liggghts on PATH",
            field=ENV_BINARY,
        )
    candidates = [binary] if binary else [DEFAULT_BINARY, shutil.which("liggghts")]
    for cand in candidates:
        if cand and os.path.isfile(cand) and os.access(cand, os.X_OK):
            return cand
    wanted = binary or DEFAULT_BINARY
    raise InputError(
        f"LIGGGHTS engine not found at {wanted!r}; allowed: an executable liggghts "
        f"(apt-get install -y liggghts, or set {ENV_BINARY})",
        field="engine",
    )


def find_mpirun() -> str:
    path = shutil.which("mpirun")
    if not path:
        raise InputError(
            "mpirun not found; allowed: Open MPI's mpirun on PATH (apt-get install -y openmpi-bin)",
            field="run.mpi_ranks",
        )
    return path


def command(binary: str, deck: str, ranks: int = 1) -> list[str]:
    """The argument list for one run, with or without MPI."""
    core = [binary, "-in", deck, "-log", LOG_NAME, "-echo", "none"]
    if ranks <= 1:
        return core
    mpi = [find_mpirun(), "-np", str(int(ranks)), "--bind-to", "none"]
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        mpi.append("--allow-run-as-root")  # CI and the dev machines run as root
    return mpi + core


@dataclass(frozen=True)
class EngineRun:
    returncode: int | None
    timed_out: bool
    wall_time: float  # s
    peak_memory_mb: float  # peak RSS (VmHWM) of the largest process in the run's tree
    peak_memory_total_mb: float  # sum of the per-process peaks (all MPI ranks)
    argv: tuple[str, ...]
    note: str = ""  # what the backend knows beyond the exit code (e.g. "SLURM job 12 TIMEOUT")
    host: str = ""  # where it ran ("" = this host)
    backend_job_id: str | None = None  # e.g. the SLURM job id
    cpu_time: float | None = None  # s, user + system of the run's process tree (wait4), None if unknown

    def to_dict(self) -> dict:
        return {
            "returncode": self.returncode,
            "timed_out": self.timed_out,
            "wall_time": self.wall_time,
            "cpu_time": self.cpu_time,
            "peak_memory_mb": self.peak_memory_mb,
            "peak_memory_total_mb": self.peak_memory_total_mb,
            "argv": list(self.argv),
            "note": self.note,
            "host": self.host or socket.gethostname(),
            "backend_job_id": self.backend_job_id,
        }

    @classmethod
    def from_dict(cls, d: dict) -> EngineRun:
        def num(v):
            return float("nan") if v is None else float(v)

        return cls(
            returncode=d.get("returncode"),
            timed_out=bool(d.get("timed_out")),
            wall_time=num(d.get("wall_time")),
            peak_memory_mb=num(d.get("peak_memory_mb")),
            peak_memory_total_mb=num(d.get("peak_memory_total_mb")),
            argv=tuple(d.get("argv") or ()),
            note=str(d.get("note") or ""),
            host=str(d.get("host") or ""),
            backend_job_id=d.get("backend_job_id"),
            cpu_time=None if d.get("cpu_time") is None else float(d["cpu_time"]),
        )


def _terminate(pid: int, grace: float = 5.0):
    """SIGTERM the run's group, reap its leader (SIGKILL after `grace` s), then SIGKILL whatever
    of the group is left; returns the leader's (status, rusage). Reaping as we go matters: a
    zombie leader still counts as a member of its group."""
    result = None
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(pid, sig)
        except ProcessLookupError:
            pass
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline:
            got, status, rusage = os.wait4(pid, os.WNOHANG)
            if got:
                result = (status, rusage)
                break
            time.sleep(0.02)
        if result is not None:
            break
    if result is None:
        _, status, rusage = os.wait4(pid, 0)
        result = (status, rusage)
    _kill_group(pid, grace=1.0)  # ranks the leader left behind
    return result


def _kill_group(pgid: int, grace: float = 5.0) -> None:
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(pgid, sig)
        except ProcessLookupError:
            return
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline:
            try:
                os.killpg(pgid, 0)
            except ProcessLookupError:
                return
            time.sleep(0.05)


class Stop:
    """The stop switch of one run context (:class:`rkbcal.run.runner.Runner`).

    Once set (Ctrl-C, SIGTERM), no new run starts and every run in flight is killed: its
    :func:`run` raises Interrupted instead of returning a result. Backends that run elsewhere
    add a hook (SLURM's scancel). :meth:`clear` re-arms it for a new batch."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self._mutex = threading.Lock()
        self._groups: set[int] = set()  # process groups of the local runs in flight
        self._hooks: list[Callable[[], None]] = []

    def set(self) -> None:
        self._event.set()
        with self._mutex:
            hooks, groups = list(self._hooks), list(self._groups)
        for hook in hooks:
            try:
                hook()
            except Exception:  # noqa: BLE001 -- stopping must go on with the other runs
                pass
        for pgid in groups:
            _kill_group(pgid, grace=2.0)

    def clear(self) -> None:
        self._event.clear()

    def is_set(self) -> bool:
        return self._event.is_set()

    def add_hook(self, hook: Callable[[], None]) -> None:
        with self._mutex:
            if hook not in self._hooks:
                self._hooks.append(hook)

    def active(self) -> int:
        """Local runs in flight."""
        with self._mutex:
            return len(self._groups)

    def _started(self, pgid: int) -> None:
        with self._mutex:
            self._groups.add(pgid)

    def _ended(self, pgid: int) -> None:
        with self._mutex:
            self._groups.discard(pgid)


def _pdeathsig_prefix() -> list[str]:
    """``setpriv --pdeathsig TERM --``: the kernel sends SIGTERM to the run when the thread that
    started it dies (the driver killed by SIGKILL). An exec wrapper, because preexec_fn is not
    safe with threads; the run keeps its pid (setpriv execs)."""
    if os.environ.get(ENV_NO_PDEATHSIG) or not sys_is_linux():
        return []
    path = shutil.which("setpriv")
    return [path, "--pdeathsig", "TERM", "--"] if path else []


def sys_is_linux() -> bool:
    import sys

    return sys.platform.startswith("linux")


def run(
    job_dir: str | Path,
    deck: str,
    *,
    ranks: int = 1,
    timeout: float = 3600.0,
    binary: str | None = None,
    stop: Stop | None = None,
) -> EngineRun:
    """Run LIGGGHTS on `deck` inside `job_dir`; never raises for a failed run.

    Raises Interrupted when `stop` was set while it ran (or before it started)."""
    import subprocess

    stop = stop if stop is not None else Stop()

    exe = find_liggghts(binary)
    argv = command(exe, deck, ranks)
    job_dir = Path(job_dir)
    if stop.is_set():
        raise Interrupted("the driver is stopping")
    start = time.monotonic()
    with open(job_dir / STDOUT_NAME, "wb") as out:
        proc = subprocess.Popen(
            _pdeathsig_prefix() + argv,
            cwd=job_dir,
            stdout=out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
        stop._started(proc.pid)
        timed_out = False
        status = None
        rusage = None
        memory = _MemoryProbe(proc.pid, engine_name=Path(exe).name)
        try:
            write_pid_record(job_dir / PID_NAME, proc.pid)
            while True:
                memory.sample()
                pid, status, rusage = os.wait4(proc.pid, os.WNOHANG)
                if pid:
                    break
                if stop.is_set():  # the stop may have looked at its groups before this run was in them
                    status, rusage = _terminate(proc.pid, grace=2.0)
                    break
                if time.monotonic() - start > timeout:
                    timed_out = True
                    status, rusage = _terminate(proc.pid)
                    break
                time.sleep(0.05)
        except BaseException:  # Ctrl-C or a stage being stopped: leave nothing running
            try:
                _terminate(proc.pid)
            except ChildProcessError:
                pass
            raise
        finally:
            stop._ended(proc.pid)
            proc.returncode = os.waitstatus_to_exitcode(status) if status is not None else -1
            _kill_group(proc.pid, grace=1.0)  # ranks or helpers the leader left behind
    wall = time.monotonic() - start
    if stop.is_set() and not timed_out:
        raise Interrupted(f"run stopped by the driver (exit code {proc.returncode})")
    # wait4 counts the leader and every descendant it reaped (mpirun reaps its ranks)
    cpu = round(rusage.ru_utime + rusage.ru_stime, 3) if rusage is not None else None
    return EngineRun(
        proc.returncode,
        timed_out,
        wall,
        memory.peak_mb,
        memory.total_mb,
        tuple(argv),
        host=socket.gethostname(),
        cpu_time=cpu,
    )


# --------------------------------------------------------------------------- orphans


def _boot_id() -> str:
    # psutil has boot_time() but not the kernel's boot id; the id cannot collide across reboots
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return ""


def _create_time(pid: int) -> float | None:
    """When `pid` started (s since the epoch, to the kernel's clock tick), None if there is no such
    process: with the pid, what names a process (psutil's own identity check)."""
    try:
        return psutil.Process(pid).create_time()
    except psutil.Error:
        return None


def _start_ticks(pid: int) -> int | None:
    """The leader's start time in clock ticks since boot, as records written before ``create_time``
    hold it (/proc/<pid>/stat field 22; psutil's create_time is boot time + that / ticks per s)."""
    created = _create_time(pid)
    if created is None:
        return None
    return int(round((created - psutil.boot_time()) * os.sysconf("SC_CLK_TCK")))


def write_pid_record(path: str | Path, pgid: int) -> None:
    from ..util import atomic_write_json

    atomic_write_json(
        path,
        {
            "pgid": pgid,
            "host": socket.gethostname(),
            "boot_id": _boot_id(),
            "create_time": _create_time(pgid),
            "driver_pid": os.getpid(),
        },
    )


def kill_recorded(path: str | Path) -> str:
    """Kill the process group an ``engine.pid`` record names, if it still runs on this host.

    Returns "killed", "gone" (nothing left), "remote" (recorded on another host: cannot tell)
    or "none" (no readable record). The leader's start time guards against a reused pid."""
    try:
        rec = json.loads(Path(path).read_text())
        pgid = int(rec["pgid"])
    except (OSError, ValueError, KeyError, TypeError):
        return "none"
    if rec.get("host") != socket.gethostname():
        return "remote"
    if rec.get("boot_id") and rec.get("boot_id") != _boot_id():
        return "gone"
    if rec.get("create_time") is not None:
        created = _create_time(pgid)
        if created is not None and abs(created - float(rec["create_time"])) > 1e-3:
            return "gone"  # the pid now belongs to another process
    elif rec.get("start_ticks") is not None:  # a record of an older rkbcal
        ticks = _start_ticks(pgid)
        if ticks is not None and ticks != rec["start_ticks"]:
            return "gone"
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return "gone"
    except PermissionError:
        return "gone"
    _kill_group(pgid, grace=3.0)
    return "killed"


class _MemoryProbe:
    """Peak RSS of a process group from /proc/<pid>/status VmHWM.

    Not wait4's ru_maxrss: that survives exec, so it reports the Python driver's
    own size at fork for any engine smaller than the driver. Not psutil: its
    memory_info() is the current RSS, and no psutil call gives the peak (VmHWM),
    which a sample every 0.05 s would miss between samples."""

    def __init__(self, pgid: int, scan_every: float = 0.5, engine_name: str | None = None):
        self.pgid = pgid
        self.peaks: dict[int, int] = {}  # pid -> VmHWM kB
        self.names: dict[int, str] = {}  # pid -> /proc comm
        self.scan_every = scan_every
        # /proc comm is the executable's name cut to 15 characters
        self.engine_name = engine_name[:15] if engine_name else None
        self._members = {pgid}
        self._last_scan = 0.0

    def sample(self) -> None:
        now = time.monotonic()
        if now - self._last_scan > self.scan_every:
            self._last_scan = now
            self._members |= _group_members(self.pgid)
            for pid in self._members:  # again each scan: the leader is setpriv until it execs
                self.names[pid] = _comm(pid) or self.names.get(pid, "")
        for pid in list(self._members):
            hwm = _vm_hwm_kb(pid)
            if hwm is None:
                continue
            self.peaks[pid] = max(self.peaks.get(pid, 0), hwm)

    def _engine_peaks(self) -> list[int]:
        """The ranks' peaks. Not the MPI helpers: a 1-rank run starts a singleton orted,
        mpirun runs beside its ranks; neither is the engine's memory."""
        ranks = [kb for pid, kb in self.peaks.items() if self.engine_name and self.names.get(pid) == self.engine_name]
        return ranks or list(self.peaks.values())

    @property
    def peak_mb(self) -> float:
        peaks = self._engine_peaks()
        return max(peaks) / 1024.0 if peaks else float("nan")

    @property
    def total_mb(self) -> float:
        peaks = self._engine_peaks()
        return sum(peaks) / 1024.0 if peaks else float("nan")


def _comm(pid: int) -> str:
    """The process's name as /proc comm has it: cut to 15 characters (psutil's name() may give the
    whole name, from the command line)."""
    try:
        return psutil.Process(pid).name()[:15]
    except psutil.Error:
        return ""


def _vm_hwm_kb(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def _group_members(pgid: int) -> set[int]:
    """The run's processes: its process group and every descendant of its leader.

    Descendants too, because Open MPI starts the ranks in process groups of their own."""
    members = {pgid}
    parent = {}
    for proc in psutil.process_iter(["ppid"]):
        parent[proc.pid] = proc.info["ppid"]
        try:
            if os.getpgid(proc.pid) == pgid:
                members.add(proc.pid)
        except OSError:  # gone since the listing
            continue
    # one listing of the parents, not Process.children(recursive=True) per member (a listing each)
    grown = True
    while grown:
        kids = {pid for pid, ppid in parent.items() if ppid in members and pid not in members}
        members |= kids
        grown = bool(kids)
    return members


@dataclass(frozen=True)
class LogInfo:
    version: str
    errors: tuple[str, ...]
    warnings: int
    markers: dict = field(default_factory=dict)  # RKBCAL key -> value printed by the deck
    rayleigh_fraction_max: float = float("nan")


_VERSION = re.compile(r"LIGGGHTS \(Version ([^)]*)\)")
_MARKER = re.compile(r"^RKBCAL (\w+) (\S+)\s*$", re.M)


def version_of(text: str) -> str:
    m = _VERSION.search(text)
    return m.group(1).split(",")[0].strip() if m else "unknown"


def parse_log(text: str) -> LogInfo:
    markers = {}
    for key, value in _MARKER.findall(text):
        try:
            markers[key] = float(value) if key != "stop_reason" else value
        except ValueError:
            markers[key] = value
    errors = tuple(line.strip() for line in text.splitlines() if line.startswith("ERROR"))
    return LogInfo(
        version=version_of(text),
        errors=errors,
        warnings=text.count("WARNING"),
        markers=markers,
        rayleigh_fraction_max=_rayleigh_fraction(text),
    )


def _rayleigh_fraction(text: str) -> float:
    """Largest ts[1] (f_ts[1], the step as a fraction of the Rayleigh time) in the thermo tables."""
    best = float("nan")
    col = None
    for line in text.splitlines():
        parts = line.split()
        if parts[:1] == ["Step"]:
            col = parts.index("ts[1]") if "ts[1]" in parts else None
            width = len(parts)
            continue
        if col is None or len(parts) != width:
            if line.startswith("Loop time"):
                col = None
            continue
        try:
            val = float(parts[col])
        except ValueError:
            continue
        best = val if best != best else max(best, val)
    return best


def tail(path: str | Path, lines: int = 25) -> str:
    try:
        text = Path(path).read_text(errors="replace")
    except OSError:
        return ""
    return "\n".join(text.splitlines()[-lines:])


def engine_version(binary: str | None = None) -> str:
    """Version string of the engine, from a throwaway run of an empty deck."""
    import subprocess
    import tempfile

    exe = find_liggghts(binary)
    with tempfile.TemporaryDirectory() as tmp:
        Path(tmp, "in.empty").write_text("")
        out = subprocess.run(
            [exe, "-in", "in.empty", "-log", "none"],
            cwd=tmp,
            capture_output=True,
            text=True,
            timeout=60,
            stdin=subprocess.DEVNULL,
        )
    return version_of(out.stdout + out.stderr)
