"""A throw-away single-node SLURM cluster on localhost, for the SLURM backend's tests.

``slurm_cluster`` (session fixture): writes a slurm.conf for this host in a temp dir
(its own ports, munge socket, state, spool, pid and log files, so it disturbs no
system SLURM or munge), starts munged, slurmctld and slurmd, waits until ``sinfo``
shows the node idle, sets ``SLURM_CONF`` for the session (child processes inherit
it), and at the end stops slurmd, slurmctld and munged by the PIDs in their pid
files (never by name). Needs root and ``scripts/install-slurm.sh``; without them
it skips, or fails when ``$CI`` is set (CI runs ``make system-deps`` first).
Facts from /work/shared/platform-notes.md (Slurm 22.05 on Debian 12).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

TOOLS = ("munged", "slurmctld", "slurmd", "sbatch", "squeue", "scancel", "sinfo", "scontrol")
MUNGE_KEY = Path("/etc/munge/munge.key")


def missing() -> list[str]:
    out = [t for t in TOOLS if shutil.which(t) is None]
    if not MUNGE_KEY.exists():
        out.append(str(MUNGE_KEY))
    if os.geteuid() != 0:
        out.append("root")
    return out


@dataclass
class Cluster:
    root: Path
    conf: Path
    host: str
    cpus: int
    partition: str = "debug"

    def env(self) -> dict:
        return {**os.environ, "SLURM_CONF": str(self.conf)}

    def run(self, *argv: str, timeout: float = 30) -> subprocess.CompletedProcess:
        return subprocess.run(list(argv), capture_output=True, text=True, timeout=timeout, env=self.env())

    def queue(self) -> list[str]:
        out = self.run("squeue", "-h", "-o", "%i %T")
        return [line for line in out.stdout.splitlines() if line.strip()]

    def wait_empty(self, timeout: float = 60) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if not self.queue():
                return True
            time.sleep(0.5)
        return False


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _mem_mb() -> int:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return max(256, int(int(line.split()[1]) / 1024 * 0.8))
    except (OSError, ValueError):
        pass
    return 1024


def write_conf(root: Path, host: str, cpus: int, munge_socket: Path) -> Path:
    for d in ("state", "spool", "log"):
        (root / d).mkdir(parents=True, exist_ok=True)
    conf = root / "slurm.conf"
    conf.write_text(f"""# rkbcal test cluster (tests/slurm_cluster.py)
ClusterName=rkbcaltest
SlurmctldHost={host}
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket={munge_socket}
SlurmctldPort={_free_port()}
SlurmdPort={_free_port()}
StateSaveLocation={root}/state
SlurmdSpoolDir={root}/spool
SlurmctldPidFile={root}/slurmctld.pid
SlurmdPidFile={root}/slurmd.pid
SlurmctldLogFile={root}/log/slurmctld.log
SlurmdLogFile={root}/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
MpiDefault=none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
KillWait=5
MinJobAge=300
NodeName={host} CPUs={cpus} RealMemory={_mem_mb()} State=UNKNOWN
PartitionName=debug Nodes={host} Default=YES MaxTime=INFINITE State=UP
""")
    return conf


def _pid(path: Path) -> int | None:
    try:
        return int(path.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def _stop(pid_file: Path, timeout: float = 15) -> None:
    pid = _pid(pid_file)
    if pid is None:
        return
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def start(root: Path) -> Cluster:
    host = socket.gethostname()
    cpus = os.cpu_count() or 1
    munge_dir = root / "munge"
    munge_dir.mkdir(parents=True, exist_ok=True)
    os.chmod(munge_dir, 0o755)
    sock = munge_dir / "munge.socket"
    subprocess.run(
        [
            "munged",
            "--force",
            f"--socket={sock}",
            f"--pid-file={munge_dir / 'munged.pid'}",
            f"--log-file={munge_dir / 'munged.log'}",
            f"--seed-file={munge_dir / 'munged.seed'}",
            f"--key-file={MUNGE_KEY}",
        ],
        check=True,
        capture_output=True,
        timeout=30,
    )
    conf = write_conf(root, host, cpus, sock)
    cluster = Cluster(root, conf, host, cpus)
    env = cluster.env()
    subprocess.run(["slurmctld", "-f", str(conf)], check=True, capture_output=True, timeout=30, env=env)
    subprocess.run(["slurmd", "-f", str(conf)], check=True, capture_output=True, timeout=30, env=env)
    deadline = time.monotonic() + 60
    state = ""
    while time.monotonic() < deadline:
        out = cluster.run("sinfo", "-h", "-o", "%T")
        state = out.stdout.strip()
        if state.startswith("idle"):
            return cluster
        time.sleep(0.5)
    stop(cluster)
    raise RuntimeError(f"the test SLURM node is not idle after 60 s (sinfo: {state!r}); logs in {root}/log")


def stop(cluster: Cluster) -> None:
    """slurmd, then slurmctld, then munged, by their pid files."""
    _stop(cluster.root / "slurmd.pid")
    _stop(cluster.root / "slurmctld.pid")
    _stop(cluster.root / "munge" / "munged.pid")


@pytest.fixture(scope="session")
def slurm_cluster(tmp_path_factory):
    lack = missing()
    if lack:
        msg = f"SLURM test cluster needs {', '.join(lack)} (bash scripts/install-slurm.sh, as root)"
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    root = Path(tmp_path_factory.mktemp("slurm"))
    cluster = start(root)
    old = os.environ.get("SLURM_CONF")
    os.environ["SLURM_CONF"] = str(cluster.conf)
    try:
        yield cluster
    finally:
        subprocess.run(["scancel", "--user", "root"], capture_output=True, timeout=30, env=cluster.env())
        cluster.wait_empty(30)
        stop(cluster)
        if old is None:
            os.environ.pop("SLURM_CONF", None)
        else:
            os.environ["SLURM_CONF"] = old
