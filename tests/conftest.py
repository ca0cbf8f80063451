"""Fixtures shared by the tests: the default setup as shipped in configs/, and the gate of the
`realtime` marker (`tests.support.realtime`): those tests run only when asked for
(`SPARKD_REALTIME=1`, `make test-realtime`) and on a machine that holds 500 Hz."""

from __future__ import annotations

import os

import pytest
from hypothesis import settings

from sparkd.setup.config import CONFIGS, Setup, load_setup
from tests.support.examples import PROFILE, THOROUGH_FACTOR
from tests.support.realtime import probe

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


@pytest.fixture(scope="session")
def realtime_capable(setup: Setup) -> tuple[bool, str]:
    return probe(setup)


@pytest.fixture(autouse=True)
def _realtime_gate(request: pytest.FixtureRequest) -> None:
    """Skip a `realtime` test unless asked for, and, naming the measurement, on a machine that
    misses deadlines."""
    if request.node.get_closest_marker("realtime") is None:
        return
    if os.environ.get("SPARKD_REALTIME") != "1":
        pytest.skip("judges real-time behaviour: run with SPARKD_REALTIME=1 (make test-realtime)")
    capable, figures = request.getfixturevalue("realtime_capable")
    if not capable:
        pytest.skip(f"needs a machine that holds 500 Hz: {figures}")
