"""A load from another process, measured over one window of the daemon's control loop: what the
benches that drive the robot as another machine would (peers, an offer storm) have in common.

The process is `target(conn, *args)`: it says "ready" on `conn` once its load can begin, loads
the robot from "start" until "stop", then sends what it counted.
"""

from __future__ import annotations

import asyncio
import multiprocessing
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from sparkd.control.daemon import Daemon
from sparkd.timing.idle_process import start_idle
from sparkd.timing.stats import Samples


@dataclass(frozen=True, slots=True)
class Window:
    """One measured window of the daemon under the load."""

    counted: Any
    """What the load's process sent at "stop"."""
    ticks: int
    """Control ticks in the window."""
    overruns: int
    """Control deadlines missed in the window."""


async def under_load(
    daemon: Daemon,
    target: Callable[..., None],
    args: tuple[object, ...],
    what: str,
    ready_timeout_s: float,
    warm_up_s: float,
    duration_s: float,
    idle: bool = False,
) -> Window:
    """`duration_s` of `daemon`'s control loop, after `warm_up_s`, while `target` loads it from
    a process of its own (on the idle scheduling class with `idle`: only on CPU time the robot
    leaves). The loop's `period` holds the window's periods only; `what` names the process in
    errors."""
    context = multiprocessing.get_context("spawn")
    here, there = context.Pipe()
    process = context.Process(target=target, args=(there, *args), daemon=True)
    if idle:
        await asyncio.to_thread(start_idle, process)
    else:
        process.start()
    there.close()  # only the child holds its end, so its death ends a read here
    try:
        ready = await asyncio.wait_for(asyncio.to_thread(here.recv), ready_timeout_s)
        if ready != "ready":
            raise RuntimeError(f"{what} said {ready!r}")
        await asyncio.sleep(warm_up_s)
        control = daemon.control_loop
        control.period = Samples()  # this window's periods only
        ticks, overruns = control.ticks, control.overruns
        here.send("start")
        await asyncio.sleep(duration_s)  # the measurement's length, not a wait for an event
        here.send("stop")
        ticks, overruns = control.ticks - ticks, control.overruns - overruns
        counted = await asyncio.wait_for(asyncio.to_thread(here.recv), 10.0)
        return Window(counted, ticks, overruns)
    finally:
        process.kill()
        await asyncio.to_thread(process.join)
        here.close()
