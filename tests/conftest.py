import os
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CASES = ROOT / "cases"
HAVE_LIGGGHTS = os.path.exists("/usr/bin/liggghts") or shutil.which("liggghts") is not None


# the session fixtures of the real engine (and the SLURM cluster): their tests share one xdist worker
ENGINE_FIXTURES = frozenset({"smoke_run", "smoke_seeds", "smoke_full_run", "slurm_cluster"})


def pytest_collection_modifyitems(config, items):
    # `make test` runs two pytest-xdist workers (-n 2 --dist loadgroup): the real-engine tests on one, so
    # that each session fixture is made once, and each other module's tests together, so that its module
    # fixtures are made once.
    for item in items:
        engine = "liggghts" in item.keywords or ENGINE_FIXTURES & set(getattr(item, "fixturenames", ()))
        item.add_marker(pytest.mark.xdist_group("engine" if engine else item.module.__name__))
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
def smoke_seeds(tmp_path_factory, smoke_case, smoke_run):
    """A W holding real LIGGGHTS runs of cases/smoke.toml at its defaults with seeds 0, 1 and 2 (seed 0 is
    ``smoke_run``'s, the other two run side by side): the runs that the noise, validate and local-backend
    tests ask for at the defaults, with the same job ids, made once per session (issue 24). A test copies
    them with :func:`copy_jobs`."""
    import pandas as pd

    from rkbcal.run.runner import Runner

    w = tmp_path_factory.mktemp("smoke-seeds") / "w"
    copy_jobs(smoke_run[0], w)
    design = pd.DataFrame([{"point": 1, **{f.symbol: f.default for f in smoke_case.factors}}])
    Runner(w, jobs=2).run_points(smoke_case, design, repeats=3, stage="seeds")
    return w


def copy_jobs(src_w: Path, dst_w: Path) -> None:
    """The finished jobs of W `src_w` into W `dst_w` (no scratch directories)."""
    shutil.copytree(src_w / "jobs", dst_w / "jobs", ignore=shutil.ignore_patterns(".*"), dirs_exist_ok=True)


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
