"""A non-editable install works on its own: the wheel carries the shipped setups, the viewer and
the force presets, installs only sparkd's four top-level packages, and runs `sparkd run`."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.slow


def test_a_wheel_install_runs_the_default_setup(tmp_path: Path) -> None:
    source = tmp_path / "source"  # a copy: the build leaves its build/ folder beside the code
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "build")
    for name in ("sparkd", "drivers", "controllers", "sim"):
        shutil.copytree(ROOT / name, source / name, ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, source)
    built = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(source)],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert built.returncode == 0, built.stderr
    (wheel,) = tmp_path.glob("sparkd-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names if not n.startswith("sparkd-")}
    assert tops == {"sparkd", "drivers", "controllers", "sim"}
    for data in ("sparkd/configs/sim.toml", "sparkd/configs/sparkd.service",
                 "sparkd/remote/viewer/index.html", "controllers/force/presets.toml"):  # fmt: skip
        assert data in names
    target = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(target)
    env = {**os.environ, "PYTHONPATH": str(target)}
    run = subprocess.run(
        [sys.executable, "-c",
         "import sys, sparkd; assert sparkd.__file__.startswith(sys.argv[1]), sparkd.__file__;"
         "from sparkd.cli.main import main; sys.exit(main(['run', '--clock', 'sim',"
         " '--duration', '1']))", str(target)],
        capture_output=True, text=True, timeout=300, check=False, cwd=tmp_path, env=env,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert "ticks" in run.stdout
