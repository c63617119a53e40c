"""rkbcal installs from a wheel (issue 24 item 1): the templates ship inside the package.

The wheel is built from this checkout and installed into a fresh virtual environment without its
dependencies; those come from the running environment through a .pth line (the machine may have no
network), so what is tested is the package itself: a real LIGGGHTS run of cases/smoke.toml from another
folder, with rkbcal imported from the fresh environment, not from this source tree.
"""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

try:  # Python 3.11+
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parent.parent


def test_the_package_list_names_every_package():
    """pyproject.toml lists the packages by name (to map templates/ into the wheel): a new one must be added."""
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "rkbcal").rglob("__init__.py") if p.is_file()}
    assert found | {"rkbcal.templates"} == listed


@pytest.mark.liggghts
def test_a_wheel_install_runs_the_smoke_case(tmp_path):
    wheels = tmp_path / "wheels"
    build = [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(wheels)]
    subprocess.run([*build, str(ROOT)], check=True, cwd=tmp_path, timeout=600)
    (wheel,) = wheels.glob("rkbcal-*.whl")
    env_dir = tmp_path / "env"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    site = subprocess.run(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    # the wheel first, and without PYTHONPATH: with this checkout (whose build just wrote rkbcal.egg-info)
    # or the running environment on the path, pip calls the wheel "already satisfied" and installs nothing
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps", str(wheel)],
        check=True,
        timeout=600,
        env=env,
    )
    # the dependencies, from the running environment (after the fresh one's own site-packages)
    Path(site, "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    where = subprocess.run(
        [str(py), "-c", "import rkbcal, rkbcal.util as u; print(rkbcal.__file__); print(u.template_dir())"],
        check=True,
        capture_output=True,
        text=True,
        cwd=elsewhere,
        env=env,
    ).stdout.split()
    assert all(Path(p).is_relative_to(env_dir) for p in where), where
    run = subprocess.run(
        [str(env_dir / "bin" / "rkbcal"), "run", str(ROOT / "cases" / "smoke.toml"), "--workdir", "W"],
        capture_output=True,
        text=True,
        cwd=elsewhere,
        env=env,
        timeout=900,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    assert "run: ok (" in run.stdout and "repose angle: " in run.stdout, run.stdout
    assert list((elsewhere / "W" / "jobs").glob("*/post/final.dump"))
