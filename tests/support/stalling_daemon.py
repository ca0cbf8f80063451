"""The simulated bench's daemon wired for its service manager as `sparkd run` wires it, whose
control loop stalls for good at tick N (a tick that never returns): for the test that the
watchdog pings stop and the daemon exits with status 3.

Usage: python -m tests.support.stalling_daemon N STALL_S"""

from __future__ import annotations

import asyncio
import sys
import time

from sparkd.setup.config import DEFAULT_SETUP, load_setup
from sparkd.setup.service_params import ServiceParams
from sparkd.timing.clock import RealClock
from sparkd.wiring.leaders import make_leaders
from sparkd.wiring.robot import build_sim
from sparkd.wiring.service import attach_service


async def run(stall_at: int, stall_s: float) -> None:
    loaded = load_setup(DEFAULT_SETUP)
    setup = loaded.model_copy(update={"service": ServiceParams(stall_s=stall_s)})
    clock = RealClock()
    daemon = build_sim(setup, clock, make_leaders("scripted:demo", setup, clock)[0])
    await attach_service(daemon, loaded, DEFAULT_SETUP, load_setup)

    def stall(_now_s: float) -> None:
        if daemon.control_loop.ticks >= stall_at:
            print(f"stalling at tick {daemon.control_loop.ticks}", file=sys.stderr, flush=True)
            time.sleep(3600)

    daemon.on_tick(stall)
    await daemon.run(None)


if __name__ == "__main__":
    asyncio.run(run(int(sys.argv[1]), float(sys.argv[2])))
