"""Whether this machine held the control loop's 500 Hz deadlines: a test marked `realtime` that
fails is judged by its own runs' records where it has them (the loops it `watch`es, the shares
it `record`s) and by a probe at once (tests/conftest.py); a failure on a machine that could not
keep 500 Hz then (a busy host's neighbours) is reported as not judged, with the figures,
instead of as a failure of sparkd."""

from __future__ import annotations

import asyncio

from sparkd.setup.config import Setup
from sparkd.timing.clock import RealClock
from sparkd.timing.loop import Loop
from sparkd.wiring.leaders import make_leaders
from sparkd.wiring.robot import build_sim

MAX_OVERRUN_SHARE = 0.02
"""Missed deadlines a machine may show (in the probe, or in a test's own run) and still count
as real-time capable."""


_watched: list[Loop] = []
_recorded: list[float] = []


def watch(loop: Loop) -> None:
    """Count `loop`'s missed deadlines as the running test's own record."""
    _watched.append(loop)


def record(share: float) -> None:
    """A share of missed deadlines the running test measured itself (a daemon it ran)."""
    _recorded.append(share)


def own_share() -> float | None:
    """The largest share of missed deadlines in the running test's own record; None if none."""
    shares = [*_recorded, *(_share(loop) for loop in _watched)]
    return max(shares) if shares else None


def forget() -> None:
    """A new test: nothing recorded yet."""
    _watched.clear()
    _recorded.clear()


def _share(loop: Loop) -> float:
    return loop.overruns / max(loop.ticks + loop.overruns, 1)


def probe(setup: Setup, duration_s: float = 1.0) -> tuple[bool, str]:
    """Run the simulated bench with the demo leader on the real clock for `duration_s`; whether
    its control loop missed at most `MAX_OVERRUN_SHARE` of its deadlines, and the figures."""
    clock = RealClock()
    daemon = build_sim(setup, clock, make_leaders("scripted:demo", setup, clock)[0])
    asyncio.run(daemon.run(duration_s))
    loop = daemon.control_loop
    share = _share(loop)
    work = loop.work_time.summary(1e6)
    text = (f"this machine's control loop missed {share:.1%} of its 500 Hz deadlines in the "
            f"probe (tick work p50 {work['p50']:.0f} µs, p99 {work['p99']:.0f} µs)")  # fmt: skip
    return share <= MAX_OVERRUN_SHARE, text
