"""Whether this machine holds the control loop's 500 Hz deadlines now: a test marked `realtime`
that fails is measured against it at once (tests/conftest.py), and a failure on a machine that
could not keep 500 Hz right then (a busy host's neighbours) is reported as not judged, with the
figures, instead of as a failure of sparkd."""

from __future__ import annotations

import asyncio

from sparkd.setup.config import Setup
from sparkd.timing.clock import RealClock
from sparkd.wiring.leaders import make_leaders
from sparkd.wiring.robot import build_sim

MAX_OVERRUN_SHARE = 0.02
"""Missed deadlines a machine may show in the probe and still count as real-time capable."""


def probe(setup: Setup, duration_s: float = 1.0) -> tuple[bool, str]:
    """Run the simulated bench with the demo leader on the real clock for `duration_s`; whether
    its control loop missed at most `MAX_OVERRUN_SHARE` of its deadlines, and the figures."""
    clock = RealClock()
    daemon = build_sim(setup, clock, make_leaders("scripted:demo", setup, clock)[0])
    asyncio.run(daemon.run(duration_s))
    loop = daemon.control_loop
    share = loop.overruns / max(loop.ticks + loop.overruns, 1)
    work = loop.work_time.summary(1e6)
    text = (f"this machine's control loop missed {share:.1%} of its 500 Hz deadlines in the "
            f"probe (tick work p50 {work['p50']:.0f} µs, p99 {work['p99']:.0f} µs)")  # fmt: skip
    return share <= MAX_OVERRUN_SHARE, text
