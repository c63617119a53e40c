"""One writer per work directory, and the stage log.

``hold(W)`` takes ``W/.rkbcal.lock`` with ``flock`` (exclusive, non-blocking) and
writes who holds it (pid, host, command, since) into it. The kernel drops the lock
when its holder dies, however it dies (SIGKILL included), so a dead process never
leaves W stuck; a live one makes a second writer refuse with one line naming it.
A :class:`WorkdirLock` object is re-entrant (a CLI command, then the stage's runs, share
the run context's one), and its outermost hold cleans what a killed driver left in W
(``on_first``: orphan runs, scratch directories, temp files). Nothing is kept per
process: a second lock object on the same W, even in this process, is refused.

``session(lock, stage)`` is a held lock plus ``W/<stage>/stage.log``: a start line,
one line per finished run (``Session.record``, called by ``jobs.run_job``), an end line.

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
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

from ..errors import InputError
from ..util import ensure_dir

LOCK_NAME = ".rkbcal.lock"
LOG_NAME = "stage.log"
# what W's own entries must be (workdir.CASE_NAME, the lock, jobs.job_dir's folder): another kind is refused
WORKDIR_ENTRIES = MappingProxyType({"case.toml": "file", LOCK_NAME: "file", "jobs": "directory"})
WORKDIR_HINT = "a directory for rkbcal's work in a writable place (a new one, or one rkbcal wrote)"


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
        problem = (
            f"{anc} is a file, not a directory"
            if not anc.is_dir()
            else f"{anc} is not writable"
            if not os.access(anc, os.W_OK | os.X_OK)
            else None
        )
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
            raise InputError(
                f"is {other}, not a {kind}; allowed: a work directory whose {name} is a {kind} "
                f"(remove it), or another --workdir",
                file=str(p),
                field="workdir",
            )
    if not os.access(w, os.W_OK | os.X_OK):
        raise InputError(f"is not writable; allowed: {WORKDIR_HINT}", file=str(w), field="workdir")
    return w


def prepare_workdir(workdir: str | Path) -> Path:
    """:func:`check_workdir`, then create W (InputError, one line, where it cannot be made)."""
    return ensure_dir(check_workdir(workdir), field="workdir", hint=WORKDIR_HINT)


class WorkdirLock:
    """W's lock, re-entrant through this object: :meth:`held` nests, the outermost hold takes
    the flock (and runs ``on_first``), the last release drops it."""

    def __init__(self, workdir: str | Path, what: str = "rkbcal", on_first: Callable[[Path], object] | None = None):
        self.workdir = Path(workdir)
        self.what = what
        self.on_first = on_first
        self._mutex = threading.RLock()
        self._fd: int | None = None
        self._count = 0

    @property
    def is_held(self) -> bool:
        return self._count > 0

    @contextmanager
    def held(self, what: str | None = None) -> Iterator[Path]:
        """Hold W's lock for the block; InputError (one line, naming the holder) if another has it."""
        w = self.workdir
        with self._mutex:
            first = self._count == 0
            if first:
                self._fd = self._take(what or self.what)
            self._count += 1
        try:
            if first and self.on_first is not None:
                self.on_first(w)
            yield w
        finally:
            with self._mutex:
                self._count -= 1
                if self._count == 0 and self._fd is not None:
                    fd, self._fd = self._fd, None
                    try:
                        os.ftruncate(fd, 0)  # no stale holder text; the file itself stays (see flock)
                    finally:
                        os.close(fd)

    def _take(self, what: str) -> int:
        w = self.workdir
        prepare_workdir(w)
        try:
            fd = os.open(w / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise InputError(
                f"cannot create the lock file: {exc.strerror or exc}; allowed: {WORKDIR_HINT}",
                file=str(w / LOCK_NAME),
                field="workdir",
            ) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise _busy(w) from None
        info = {"pid": os.getpid(), "host": socket.gethostname(), "command": what, "since": _stamp(), "argv": sys.argv}
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        return fd


@contextmanager
def hold(workdir: str | Path, what: str = "rkbcal", on_first: Callable[[Path], object] | None = None) -> Iterator[Path]:
    """Hold W's lock for the block (a one-off :class:`WorkdirLock`); InputError if another has it."""
    with WorkdirLock(workdir, what, on_first).held() as w:
        yield w


def _busy(w: Path) -> InputError:
    h = holder(w) or {}
    who = (
        f"`{h.get('command', 'rkbcal')}` (pid {h.get('pid', '?')} on host {h.get('host', '?')}, "
        f"since {h.get('since', '?')})"
    )
    return InputError(
        f"the work directory is in use by {who}; allowed: wait for it to finish, stop it, or use another --workdir",
        file=str(w),
        field="workdir",
    )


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
        line = f"run job {result.get('job_id')} seed {result.get('seed')} {status} {shown}{wall_s} ({how}{extra})"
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


@contextmanager
def session(wlock: WorkdirLock, stage: str, *, what: str | None = None, detail: str = "") -> Iterator[Session]:
    """W's lock (held through `wlock` for the block) plus ``W/<stage>/stage.log``: a start line,
    the run lines (:meth:`Session.record`), an end line with the outcome and the counts."""
    with wlock.held(what or f"rkbcal {stage}") as w:
        ensure_dir(
            w / stage,
            field="workdir",
            hint=f"a work directory whose {stage} is a folder (remove the file), or another --workdir",
        )
        s = Session(w, stage, w / stage / LOG_NAME)
        s.write(
            f"start {stage} pid {os.getpid()} host {socket.gethostname()}"
            + (f" {detail}" if detail else "")
            + f" argv {' '.join(sys.argv)}"
        )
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
            c = s.counts
            s.write(
                f"end {stage} {outcome}: {c['runs']} runs ({c['new']} new, {c['cached']} cached, "
                f"{c['failed']} failed) in {time.time() - s.started:.1f} s"
            )
