"""The daemon most benchmarks measure: the simulated bench on the real clock, led by the
scripted demo, as `sparkd run` runs it."""

from __future__ import annotations

from sparkd.control.daemon import Daemon
from sparkd.setup.config import Setup
from sparkd.timing.clock import RealClock
from sparkd.wiring.leaders import make_leaders
from sparkd.wiring.robot import build_sim


def demo_daemon(setup: Setup) -> Daemon:
    """The daemon on `setup`'s simulated bench on the real clock, led by the scripted demo."""
    clock = RealClock()
    return build_sim(setup, clock, make_leaders("scripted:demo", setup, clock)[0])


async def run_demo_daemon(setup: Setup, duration_s: float) -> Daemon:
    """`demo_daemon`, after `duration_s`."""
    daemon = demo_daemon(setup)
    await daemon.run(duration_s)
    return daemon
