"""The layers' import contract (`[tool.importlinter]` in pyproject.toml) holds and catches an
upward import, and what each process loads at run time: `--backend ur` with the mirror
follower loads neither MuJoCo nor torch, and the emulators load no torch."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.ur import ur_controllers

ROOT = Path(__file__).resolve().parent.parent
LINT_IMPORTS = str(Path(sys.executable).parent / "lint-imports")
PACKAGES = ("sparkd", "drivers", "controllers", "sim")

LOADED = """
import json, sys
from sparkd.cli.main import main
code = main(sys.argv[1:])
print(json.dumps({"code": code, **{m: m in sys.modules for m in ("torch", "mujoco")}}))
"""


def lint_imports(root: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [LINT_IMPORTS, "--no-cache"], cwd=root, capture_output=True, text=True, check=False,
        env={"PYTHONPATH": str(root), "PATH": str(Path(sys.executable).parent)},
    )  # fmt: skip


def loaded(*argv: str) -> dict[str, object]:
    """Run `sparkd ARGV` in a fresh interpreter; its exit code and which heavy libraries it
    had loaded by the end."""
    done = subprocess.run(
        [sys.executable, "-c", LOADED, *argv], capture_output=True, text=True, timeout=120,
        check=False,
    )  # fmt: skip
    assert done.stdout, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_the_tree_keeps_the_import_contract() -> None:
    done = lint_imports(ROOT)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "Contracts: 3 kept, 0 broken." in done.stdout


def test_an_upward_import_breaks_the_contract(tmp_path: Path) -> None:
    for name in PACKAGES:
        shutil.copytree(ROOT / name, tmp_path / name, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path)
    base = tmp_path / "drivers" / "base.py"
    base.write_text(base.read_text() + "\nfrom sparkd.control.daemon import Daemon  # noqa\n")
    done = lint_imports(tmp_path)
    assert done.returncode != 0
    assert "drivers is not allowed to import sparkd.control" in done.stdout, done.stdout


@pytest.mark.ur
def test_the_ur_backend_with_the_mirror_follower_loads_neither_mujoco_nor_torch(
    tmp_path: Path,
) -> None:
    hosts = ("127.0.0.141", "127.0.0.142")
    for toml in (ROOT / "configs").glob("*.toml"):
        text = toml.read_text().replace('"127.0.0.2"', f'"{hosts[0]}"')
        (tmp_path / toml.name).write_text(text.replace('"127.0.0.3"', f'"{hosts[1]}"'))
    with ur_controllers(*hosts):
        got = loaded("run", "--backend", "ur", "--follower", "mirror", "--duration", "1",
                     "--leader", "scripted:demo", "--unattended",
                     "--config", str(tmp_path / "sim.toml"))  # fmt: skip
    assert got == {"code": 0, "torch": False, "mujoco": False}


def test_the_emulators_load_no_torch() -> None:
    ur = loaded("sim", "ur", "--hosts", "127.0.0.143,127.0.0.144", "--duration", "0.5")
    assert ur == {"code": 0, "torch": False, "mujoco": True}  # MuJoCo is their physics
    esp = loaded("sim", "esp32", "--duration", "0.5")
    assert esp["code"] == 0 and esp["torch"] is False
