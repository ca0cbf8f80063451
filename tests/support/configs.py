"""A copy of the shipped default setup (configs/sim.toml and the files it names) in a test's
folder, to edit."""

from __future__ import annotations

import shutil
from pathlib import Path

from sparkd.setup.config import CONFIGS


def copy_configs(folder: Path, extra: str = "") -> Path:
    """The copy's `sim.toml` in `folder`, with `extra` TOML appended."""
    for name in ("sim.toml", "ur5e.toml", "spark.toml"):
        shutil.copy(CONFIGS / name, folder / name)
    setup = folder / "sim.toml"
    if extra:
        setup.write_text(setup.read_text() + "\n" + extra)
    return setup
