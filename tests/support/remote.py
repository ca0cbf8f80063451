"""The daemon on the simulated bench in a remote mode, for the remote tests."""

from __future__ import annotations

import contextlib
from pathlib import Path

from sim.udp_relay import Impairment, SignallingProxy, UdpRelay
from sparkd.remote.peer_session import Role
from sparkd.remote.service import RemoteSide
from sparkd.setup.config import Setup
from sparkd.setup.modes import Mode
from sparkd.setup.remote_params import RemoteParams
from sparkd.testing.simulated_robot import simulated_robot
from sparkd.trials.trials_file import TrialsFile
from tests.support import realtime

AT_REST_RAD_S = 0.01
"""Slower than this on every joint counts as at rest (0.6°/s; the servo's tail is slower)."""


@contextlib.asynccontextmanager
async def remote_daemon(
    setup: Setup, mode: str = "remote-basic", trials: Path | None = None, **settings: object
):
    """The daemon on the simulated bench in a remote `mode`, serving on a free port without
    video with the `[remote]` `settings`, its haptics at 50 Hz and its status at 20 Hz (quicker
    than the daemon's, for the tests), its trials written to `trials` if given."""
    remote = RemoteParams(port=0, **settings)  # type: ignore[arg-type]
    setup = setup.model_copy(update={"remote": remote})
    file = None if trials is None else TrialsFile(trials)
    robot = simulated_robot(setup, Mode(mode), None, haptics_period_s=0.02, status_period_s=0.05,
                            trials_file=file)  # fmt: skip
    async with robot as (daemon, remote):
        realtime.watch(daemon.control_loop)  # the test's own record, if it fails
        yield daemon, remote


@contextlib.asynccontextmanager
async def relayed(robot_url: str, impairment: Impairment | None = None):
    """A UDP relay with `impairment` (none by default) and a signalling proxy in front of the
    robot at `robot_url` that routes every session through it; (relay, proxy), both closed
    at the end."""
    relay = UdpRelay(impairment=impairment)
    await relay.start()
    proxy = SignallingProxy(robot_url, relay)
    await proxy.start()
    try:
        yield relay, proxy
    finally:
        await proxy.close()
        relay.close()


def token(remote: RemoteSide, role: Role = Role.OPERATOR) -> str:
    """The token the robot made for `role`."""
    return remote.signalling.tokens[role]


def guard_reason(daemon) -> str:
    last = daemon.controls["left"].telemetry.last
    return "" if last is None else last.reason
