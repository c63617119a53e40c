import os
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CASES = ROOT / "cases"
HAVE_LIGGGHTS = os.path.exists("/usr/bin/liggghts") or shutil.which("liggghts") is not None


def pytest_collection_modifyitems(config, items):
    # The real engine is part of the test suite: fail loudly rather than skip in CI.
    if HAVE_LIGGGHTS or os.environ.get("CI"):
        return
    skip = pytest.mark.skip(reason="LIGGGHTS not installed (apt-get install -y liggghts)")
    for item in items:
        if "liggghts" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def smoke_case():
    from rkbcal.case import load_case

    return load_case(CASES / "smoke.toml")


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory, smoke_case):
    """One real LIGGGHTS run of cases/smoke.toml, shared by the integration tests."""
    from rkbcal.run.jobs import run_job

    workdir = tmp_path_factory.mktemp("smoke")
    result = run_job(smoke_case, smoke_case.defaults(), 0, workdir)
    return workdir, result


@pytest.fixture(scope="session")
def smoke_full_run(tmp_path_factory):
    """`rkbcal full-run` of cases/smoke.toml on LIGGGHTS (the smoke preset, the example lab photos), once
    per session: (W, the finished process, its wall time in s). Its real runs also serve the smoke chain
    of test_stages_doe, whose points are the same design (issue 24: one engine chain, not two)."""
    import subprocess
    import sys
    import time

    w = tmp_path_factory.mktemp("smoke-full-run") / "w"
    rk = str(Path(sys.executable).with_name("rkbcal"))
    argv = [rk, "full-run", str(CASES / "smoke.toml"), "--workdir", str(w), "--preset", "smoke", "--jobs", "2"]
    t0 = time.time()
    p = subprocess.run([*argv, "--lab", str(CASES / "lab-example")], capture_output=True, text=True, cwd=ROOT)
    return w, p, time.time() - t0
