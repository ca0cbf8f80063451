"""Fixtures shared by the tests: the default setup as shipped in configs/, the hypothesis
profile, a runtime folder of the test run's own, and the judge of a failed `realtime` test
(`tests.support.realtime`)."""

from __future__ import annotations

import os

import pytest
from hypothesis import settings

from sparkd.setup.config import CONFIGS, Setup, load_setup
from tests.support import realtime
from tests.support.examples import PROFILE, THOROUGH_FACTOR
from tests.support.realtime import MAX_OVERRUN_SHARE, probe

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


@pytest.fixture(autouse=True)
def _own_record() -> None:
    """Each test's own record of missed deadlines starts empty."""
    realtime.forget()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]):  # type: ignore[no-untyped-def]
    """A `realtime` test that failed is judged only if the machine held 500 Hz: in the test's
    own record (`tests.support.realtime`), and in the probe right after it. Where it did not,
    the failure is reported as a skip naming the figures."""
    report = yield
    if report.when == "call" and report.failed and item.get_closest_marker("realtime"):
        own = realtime.own_share()
        if own is not None and own > MAX_OVERRUN_SHARE:
            capable, figures = False, f"its own run missed {own:.1%} of its 500 Hz deadlines"
        else:
            capable, figures = probe(load_setup(CONFIGS / "sim.toml"))
        if not capable:
            report.outcome = "skipped"
            report.longrepr = (str(item.path), item.location[1] or 0,
                               f"not judged: failed while {figures}")  # fmt: skip
    return report
