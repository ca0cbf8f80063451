"""Fixtures shared by the tests: the default setup as shipped in configs/, the hypothesis
profile, and a runtime folder of the test run's own."""

from __future__ import annotations

import os

import pytest
from hypothesis import settings

from sparkd.setup.config import CONFIGS, Setup, load_setup
from tests.support.examples import PROFILE, THOROUGH_FACTOR

# No deadline: a property's speed is the benchmarks' to judge, and a loaded 2-core machine
# would fail examples on time alone.
settings.register_profile("sparkd", deadline=None)
settings.register_profile("thorough", deadline=None, max_examples=100 * THOROUGH_FACTOR)
settings.load_profile(PROFILE)


@pytest.fixture(scope="session", autouse=True)
def _own_runtime_dir(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Daemons the tests start (and their subprocesses) put their control socket in a folder
    of the test run's own, never where a daemon of the developer's listens."""
    os.environ.pop("RUNTIME_DIRECTORY", None)
    os.environ["XDG_RUNTIME_DIR"] = str(tmp_path_factory.mktemp("runtime"))


@pytest.fixture(scope="session")
def setup() -> Setup:
    return load_setup(CONFIGS / "sim.toml")
