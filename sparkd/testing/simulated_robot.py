"""The daemon on the simulated bench in a remote mode, serving, as a context manager: what the
tests and the benchmarks drive with real peers on loopback."""

from __future__ import annotations

import asyncio
import contextlib
from asyncio import FIRST_COMPLETED
from collections.abc import AsyncIterator

from drivers.base import Camera
from sparkd.control.daemon import Daemon, ServiceFailed
from sparkd.remote.service import RemoteSide
from sparkd.setup.config import Setup
from sparkd.setup.modes import Mode
from sparkd.timing.clock import RealClock
from sparkd.trials.trials_file import TrialsFile
from sparkd.wiring.cameras import make_cameras
from sparkd.wiring.remote import remote_side, remote_sources
from sparkd.wiring.robot import build_sim, for_mode
from sparkd.wiring.trials import attach_trials


@contextlib.asynccontextmanager
async def simulated_robot(
    setup: Setup,
    mode: Mode,
    cameras: dict[str, Camera] | None = None,
    scene_cameras: bool = False,
    haptics_period_s: float | None = None,
    status_period_s: float = 0.5,
    trials_file: TrialsFile | None = None,
) -> AsyncIterator[tuple[Daemon, RemoteSide]]:
    """The daemon on the simulated bench in the remote `mode`, wired as `sparkd run --backend
    sim` wires it (the virtual leader offered, the force controller in the force modes), with
    `cameras` for video (or, `scene_cameras`, the setup's own as `sparkd run` makes them),
    `setup.remote` for the server and `trials_file` for the trials; serving once entered (on
    the port in `remote.signalling.port`; peers need `remote.signalling.tokens`), the arms at
    rest and the server closed at the end. For the benchmarks and the tests."""
    setup = for_mode(setup, mode)
    clock = RealClock()
    remote = remote_side(setup, mode, clock, "sim")
    leaders, gloves = remote_sources(remote, mode)
    daemon = build_sim(setup, clock, leaders, gloves, [remote.run])
    trials = attach_trials(daemon, mode, trials_file)
    if scene_cameras:
        cameras = make_cameras(setup, daemon)
    else:
        cameras = cameras or {}
        for camera in cameras.values():
            daemon.add_service(camera.run)
    remote.attach(daemon, cameras, haptics_period_s or 1.0 / setup.glove.map.rate_hz,
                  status_period_s, trials)  # fmt: skip
    daemon.start()
    served = asyncio.create_task(remote.signalling.listening.wait())
    failed = asyncio.create_task(daemon.failed.wait())
    try:
        await asyncio.wait([served, failed], timeout=10.0, return_when=FIRST_COMPLETED)
        if daemon.failure is not None:
            raise ServiceFailed(daemon.failure) from daemon.failure
        if not served.done():
            raise RuntimeError(f"the robot's server did not start on {setup.remote.port}")
        yield daemon, remote
    finally:
        for task in (served, failed):
            task.cancel()
        daemon.enabled = False
        await daemon.shutdown()
