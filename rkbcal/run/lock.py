"""One writer per work directory, and the stage log.

``hold(W)`` takes ``W/.rkbcal.lock`` with ``flock`` (exclusive, non-blocking) and
writes who holds it (pid, host, command, since) into it. The kernel drops the lock
when its holder dies, however it dies (SIGKILL included), so a dead process never
leaves W stuck; a live one makes a second writer refuse with one line naming it.
The lock is re-entrant inside a process (a CLI command, then the stage's
``run_points``, share it), and the outermost holder cleans what a killed driver
left in W (``on_first``: orphan runs, scratch directories, temp files).

``session(W, stage)`` is a held lock plus ``W/<stage>/stage.log``: a start line,
one line per finished run (``record``, called by ``jobs.run_job``), an end line.

On NFS, flock is emulated with POSIX byte-range locks (Linux >= 2.6.12, lockd);
the recorded host says which machine holds W.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

from ..errors import InputError
from ..util import ensure_dir

LOCK_NAME = ".rkbcal.lock"
LOG_NAME = "stage.log"
# what W's own entries must be (workdir.CASE_NAME, the lock, jobs.job_dir's folder): another kind is refused
WORKDIR_ENTRIES = {"case.toml": "file", LOCK_NAME: "file", "jobs": "directory"}
WORKDIR_HINT = "a directory for rkbcal's work in a writable place (a new one, or one rkbcal wrote)"
_MUTEX = threading.RLock()
_HELD: dict[str, "_Held"] = {}  # realpath of W -> lock held by this process
_SESSIONS: dict[str, list["Session"]] = {}  # realpath of W -> open sessions, innermost last


@dataclass
class _Held:
    fd: int
    count: int


def _key(workdir: str | Path) -> str:
    return os.path.realpath(os.fspath(workdir))


def _stamp(t: float | None = None) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(time.time() if t is None else t))


def holder(workdir: str | Path) -> dict | None:
    """What the lock file of W says (it may be stale: only flock tells whether it is held)."""
    try:
        text = (Path(workdir) / LOCK_NAME).read_text()
        return json.loads(text) if text.strip() else None
    except (OSError, ValueError):
        return None


def is_locked(workdir: str | Path) -> bool:
    """Whether some process (this one included) holds W's lock."""
    if _key(workdir) in _HELD:
        return True
    path = Path(workdir) / LOCK_NAME
    if not path.exists():
        return False
    fd = os.open(path, os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)  # closing drops a lock we may just have taken
    return False


def check_workdir(workdir: str | Path) -> Path:
    """Validate W without creating anything: a directory (or a path one can be made at), whose
    case.toml, lock file and jobs/ are of the right kind. The one check of every work directory:
    :func:`hold` (which creates W) runs it, and so do the commands before they take the lock."""
    from ..util import first_existing

    w = Path(workdir)
    if not w.exists():
        anc = first_existing(w)
        problem = (f"{anc} is a file, not a directory" if not anc.is_dir()
                   else f"{anc} is not writable" if not os.access(anc, os.W_OK | os.X_OK) else None)
        if problem:
            raise InputError(f"{problem}; allowed: {WORKDIR_HINT}", file=str(w), field="workdir")
        return w
    if not w.is_dir():
        raise InputError(f"is a file, not a directory; allowed: {WORKDIR_HINT}", file=str(w), field="workdir")
    for name, kind in WORKDIR_ENTRIES.items():
        p = w / name
        if not (p.exists() or p.is_symlink()):
            continue
        ok = p.is_file() if kind == "file" else p.is_dir()
        if not ok:
            other = "a directory" if kind == "file" else "a file" if p.exists() else "a broken link"
            raise InputError(f"is {other}, not a {kind}; allowed: a work directory whose {name} is a {kind} "
                             f"(remove it), or another --workdir", file=str(p), field="workdir")
    if not os.access(w, os.W_OK | os.X_OK):
        raise InputError(f"is not writable; allowed: {WORKDIR_HINT}", file=str(w), field="workdir")
    return w


def prepare_workdir(workdir: str | Path) -> Path:
    """:func:`check_workdir`, then create W (InputError, one line, where it cannot be made)."""
    return ensure_dir(check_workdir(workdir), field="workdir", hint=WORKDIR_HINT)


@contextmanager
def hold(workdir: str | Path, what: str = "rkbcal",
         on_first: Callable[[Path], None] | None = None) -> Iterator[Path]:
    """Hold W's lock for the block (re-entrant in this process); InputError if another has it."""
    w = Path(workdir)
    key = _key(w)
    with _MUTEX:
        held = _HELD.get(key)
        if held is not None:
            held.count += 1
            first = False
        else:
            prepare_workdir(w)
            try:
                fd = os.open(w / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            except OSError as exc:
                raise InputError(f"cannot create the lock file: {exc.strerror or exc}; allowed: {WORKDIR_HINT}",
                                 file=str(w / LOCK_NAME), field="workdir") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                raise _busy(w) from None
            info = {"pid": os.getpid(), "host": socket.gethostname(), "command": what, "since": _stamp(),
                    "argv": sys.argv}
            os.ftruncate(fd, 0)
            os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
            _HELD[key] = _Held(fd, 1)
            first = True
    try:
        if first and on_first is not None:
            on_first(w)
        yield w
    finally:
        with _MUTEX:
            held = _HELD[key]
            held.count -= 1
            if held.count == 0:
                del _HELD[key]
                try:
                    os.ftruncate(held.fd, 0)  # no stale holder text; the file itself stays (see flock)
                finally:
                    os.close(held.fd)


def _busy(w: Path) -> InputError:
    h = holder(w) or {}
    who = f"`{h.get('command', 'rkbcal')}` (pid {h.get('pid', '?')} on host {h.get('host', '?')}, " \
          f"since {h.get('since', '?')})"
    return InputError(f"the work directory is in use by {who}; allowed: wait for it to finish, stop it, "
                      f"or use another --workdir", file=str(w), field="workdir")


# --------------------------------------------------------------------------- stage log

@dataclass
class Session:
    workdir: Path
    stage: str
    log_path: Path
    started: float = field(default_factory=time.time)
    counts: dict = field(default_factory=lambda: {"runs": 0, "new": 0, "cached": 0, "failed": 0})
    failed: list = field(default_factory=list)  # result dicts of failed runs (job_id, status, message, log_tail)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def write(self, line: str) -> None:
        with self._lock:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.log_path, "a") as fh:
                fh.write(f"{_stamp()} {line.rstrip()}\n")

    def record(self, result: dict) -> None:
        """One line per finished run (cached ones too), with the log tail of a failure."""
        status = result.get("status")
        angle = result.get("repose_angle")
        shown = f"{angle:.3f} deg" if isinstance(angle, (int, float)) else "-"
        how = "cached" if result.get("cached") else "adopted" if result.get("adopted") else "new"
        with self._lock:
            self.counts["runs"] += 1
            self.counts["cached" if result.get("cached") else "new"] += 1
            if status != "ok":
                self.counts["failed"] += 1
                self.failed.append({k: result.get(k) for k in ("job_id", "seed", "status", "message", "log_tail")})
        wall = result.get("wall_time")
        wall_s = f" wall {wall:.1f} s" if isinstance(wall, (int, float)) else ""
        backend = result.get("backend") or "local"
        extra = f" {backend} {result['backend_job_id']}" if result.get("backend_job_id") else ""
        line = (f"run job {result.get('job_id')} seed {result.get('seed')} {status} {shown}{wall_s} "
                f"({how}{extra})")
        if status != "ok" and result.get("message"):
            line += f": {result['message']}"
        self.write(line)
        if status != "ok" and result.get("log_tail") and not result.get("cached"):
            tail = [t for t in str(result["log_tail"]).splitlines() if t.strip()][-6:]
            for t in tail:
                self.write(f"    | {t}")

    def failed_summary(self, n: int = 3) -> str:
        """``job X status: last log line; ...`` of the failed runs, for an error line."""
        parts = []
        for f in self.failed[:n]:
            last = [t for t in str(f.get("log_tail") or "").splitlines() if t.strip()][-1:] or [""]
            tail = f" (log: {last[0].strip()[:120]!r})" if last[0] else ""
            parts.append(f"job {f.get('job_id')} seed {f.get('seed')} {f.get('status')}: {f.get('message')}{tail}")
        more = f"; {len(self.failed) - n} more" if len(self.failed) > n else ""
        return "; ".join(parts) + more


def active_session(workdir: str | Path) -> Session | None:
    with _MUTEX:
        stack = _SESSIONS.get(_key(workdir))
        return stack[-1] if stack else None


def record(workdir: str | Path, result: dict) -> None:
    """Log a finished run into W's open session, if any (jobs.run_job calls this)."""
    s = active_session(workdir)
    if s is not None:
        s.record(result)


@contextmanager
def session(workdir: str | Path, stage: str, *, what: str | None = None, detail: str = "",
            on_first: Callable[[Path], None] | None = None) -> Iterator[Session]:
    """W's lock plus ``W/<stage>/stage.log`` (start line, run lines, end line). A session of the
    same stage already open on W in this process is reused (the CLI opens it, the stage's
    run_points finds it); another stage nests its own (the runs go to the innermost log)."""
    existing = active_session(workdir)
    if existing is not None and existing.stage == stage:
        with hold(workdir, what or f"rkbcal {stage}", on_first):
            yield existing
        return
    with hold(workdir, what or f"rkbcal {stage}", on_first) as w:
        ensure_dir(w / stage, field="workdir", hint=f"a work directory whose {stage} is a folder (remove the file), "
                                                    f"or another --workdir")
        s = Session(w, stage, w / stage / LOG_NAME)
        s.write(f"start {stage} pid {os.getpid()} host {socket.gethostname()}"
                + (f" {detail}" if detail else "") + f" argv {' '.join(sys.argv)}")
        with _MUTEX:
            _SESSIONS.setdefault(_key(w), []).append(s)
        outcome = "ok"
        try:
            yield s
        except KeyboardInterrupt:
            outcome = "interrupted"
            raise
        except BaseException as exc:
            outcome = f"error: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
            raise
        finally:
            with _MUTEX:
                _SESSIONS[_key(w)].remove(s)
                if not _SESSIONS[_key(w)]:
                    del _SESSIONS[_key(w)]
            c = s.counts
            s.write(f"end {stage} {outcome}: {c['runs']} runs ({c['new']} new, {c['cached']} cached, "
                    f"{c['failed']} failed) in {time.time() - s.started:.1f} s")
