"""The daemon in a remote mode with a real aiortc operator peer: it drives the simulated arms,
haptics come back, and the arms stop when the operator goes quiet."""

from __future__ import annotations

import asyncio
import contextlib
import sys
import time
from pathlib import Path

import numpy as np

from controllers.guard import ArmMode
from drivers.base import LeaderError
from drivers.channel_events import EStop, Hello, Status, encode_event
from drivers.channel_messages import LeaderArmSample, LeaderMessage, decode_haptics, encode_leader
from sparkd.config import Setup
from sparkd.loop import Loop
from sparkd.modes import Mode
from sparkd.remote import simulated_robot
from sparkd.remote_params import RemoteParams
from tests.test_signalling import connect
from tests.ur_support import until

OFFSET = np.array([0.2, 0, 0, 0, 0, 0])
SPARKD = str(Path(sys.executable).parent / "sparkd")
AT_REST_RAD_S = 0.01
"""Slower than this on every joint counts as at rest (0.6°/s; the servo's tail is slower)."""


@contextlib.asynccontextmanager
async def remote_daemon(setup: Setup, port: int, mode: str = "remote-basic"):
    """The daemon on the simulated bench in a remote `mode`, serving on `port` without video,
    its haptics at 50 Hz and its status at 20 Hz (quicker than the daemon's, for the tests)."""
    setup = setup.model_copy(update={"remote": RemoteParams(port=port)})
    robot = simulated_robot(setup, Mode(mode), None, haptics_period_s=0.02, status_period_s=0.05)
    async with robot as (daemon, remote):
        yield daemon, remote


async def test_an_operator_peer_drives_the_arms_and_silence_stops_them(setup: Setup) -> None:
    async with remote_daemon(setup, 18091) as (daemon, remote):
        clock = daemon.clock
        guard, arm = daemon.controls["left"].guard, daemon.controls["left"].arm
        status, pc, channels = await connect(remote.signalling.url, "operator", None)
        assert status == 200 and channels is not None
        haptics = []
        channels["haptics"].on("message", lambda data: haptics.append(decode_haptics(data)))
        start = {m.name: np.array(m.start_q_rad) for m in setup.scene.arms}
        seq, last_sent = 0, 0.0

        def send(_: float) -> None:  # the operator bridge at 500 Hz: pedal up, then down
            nonlocal seq, last_sent
            seq += 1
            arms = {
                name: LeaderArmSample(tuple((q + OFFSET).tolist()), 0.0,
                                      seq > 25, LeaderError.NONE, seq * 2000)
                for name, q in start.items()
            }  # fmt: skip
            channels["leader"].send(
                encode_leader(LeaderMessage(seq, time.monotonic_ns() // 1000, arms))
            )
            last_sent = time.perf_counter()

        operator = asyncio.create_task(Loop("operator", 0.002, send, clock).run())
        await until(lambda: guard.mode is ArmMode.ALIGNING, 2.0, "the arm engaged")
        await until(lambda: np.abs(arm.state().qd).max() > 0.1, 1.0, "the arm moves")
        operator.cancel()  # the operator goes quiet (killed, or the link died)
        with contextlib.suppress(asyncio.CancelledError):
            await operator

        def at_rest() -> bool:
            last = daemon.controls["left"].telemetry.last
            commanded = last is not None and not last.qd.any()
            return commanded and np.abs(arm.state().qd).max() < AT_REST_RAD_S

        rest = await until(at_rest, 1.0, "at rest")
        # Stale 100 ms after the last sample, then a 10 rad/s² stop from the soft start's speed.
        assert rest - last_sent < 0.150
        assert guard.mode is ArmMode.STOPPED and "leader stale" in guard_reason(daemon)
        assert haptics and set(haptics[-1].arms) == {"left", "right"}
        assert remote.leaders.bad_messages == 0 and remote.leaders.received > 25
        counts = remote.report()  # the run report's remote section
        assert counts["leader_messages"] == remote.leaders.received > 25
        assert counts["haptics_sent"] > 0 and counts["leader_bad"] == counts["bad_events"] == 0
        await pc.close()


def guard_reason(daemon) -> str:
    last = daemon.controls["left"].telemetry.last
    return "" if last is None else last.reason


async def test_the_operators_estop_holds_the_arms_until_the_pedal_comes_up(setup: Setup) -> None:
    async with remote_daemon(setup, 18092) as (daemon, remote):
        clock = daemon.clock
        guard, arm = daemon.controls["left"].guard, daemon.controls["left"].arm
        events: list[object] = []
        _, pc, channels = await connect(remote.signalling.url, "operator", None, events)
        _, viewer, vchannels = await connect(remote.signalling.url, "viewer", None)
        assert channels is not None and vchannels is not None
        start = {m.name: np.array(m.start_q_rad) for m in setup.scene.arms}
        pedal, seq = [False], [0]

        def send(_: float) -> None:
            seq[0] += 1
            arms = {
                name: LeaderArmSample(tuple((q + OFFSET).tolist()), 0.0, pedal[0],
                                      LeaderError.NONE, seq[0])
                for name, q in start.items()
            }  # fmt: skip
            sent_us = time.monotonic_ns() // 1000
            channels["leader"].send(encode_leader(LeaderMessage(seq[0], sent_us, arms)))

        operator = asyncio.create_task(Loop("operator", 0.002, send, clock).run())
        await until(lambda: remote.leaders.received > 10, 2.0, "the pedal seen up")
        pedal[0] = True
        await until(lambda: guard.mode is ArmMode.ALIGNING, 2.0, "engaged")
        await until(lambda: np.abs(arm.state().qd).max() > 0.1, 1.0, "the arm moves")
        # A viewer's e-stop is refused: viewers only watch.
        vchannels["events"].send(encode_event(EStop()))
        watcher = next(s for s in remote.signalling.sessions if s.role.value == "viewer")
        await until(lambda: watcher.refused_control == 1, 2.0, "the viewer refused")
        assert guard.mode is ArmMode.ALIGNING
        channels["events"].send("{not an event")  # counted and dropped, nothing else changes
        await until(lambda: remote.signalling.bad_events == 1, 1.0, "the bad event counted")
        assert guard.mode in (ArmMode.ALIGNING, ArmMode.ENGAGED)
        channels["events"].send(encode_event(EStop()))
        await until(lambda: guard.mode is ArmMode.IDLE, 1.0, "the e-stop took")
        await until(lambda: np.abs(arm.state().qd).max() < AT_REST_RAD_S, 1.0, "at rest")
        await until(lambda: remote.leaders.received > seq[0] - 5 > 200, 2.0, "samples flow")
        assert guard.mode is ArmMode.IDLE  # the pedal is still down: nothing moves
        pedal[0] = False
        released = remote.leaders.received
        await until(lambda: remote.leaders.received > released + 10, 1.0, "the pedal up seen")
        pedal[0] = True
        following = (ArmMode.ALIGNING, ArmMode.ENGAGED)
        await until(lambda: guard.mode in following, 1.0, "engaged again")
        operator.cancel()
        assert remote.leaders.estops == 1 == remote.report()["operator_estops"]
        hello = next(e for e in events if isinstance(e, Hello))
        assert hello.role == "operator" and hello.arms == ["left", "right"]

        def reported_following() -> bool:
            status = [e for e in events if isinstance(e, Status)][-1]
            return status.arms["left"].mode in ("aligning", "engaged")

        await until(reported_following, 1.0, "the status event shows the arm following")
        for peer in (pc, viewer):
            await peer.close()


async def test_a_killed_operator_process_leaves_the_arms_at_rest_within_150_ms(
    setup: Setup,
) -> None:
    async with remote_daemon(setup, 18093) as (daemon, remote):
        guard, arm = daemon.controls["left"].guard, daemon.controls["left"].arm
        operator = await asyncio.create_subprocess_exec(
            SPARKD, "operator", "--robot", remote.signalling.url, "--leader", "scripted:demo",
            stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.DEVNULL,
        )  # fmt: skip
        try:
            await until(lambda: guard.mode is ArmMode.ENGAGED, 30.0, "the operator engaged")
            await until(lambda: np.abs(arm.state().qd).max() > 0.1, 5.0, "the arm moves")
        finally:
            operator.kill()  # SIGKILL: no goodbye on any channel
            await operator.wait()
        last = remote.leaders.arms["left"].latest()
        assert last is not None

        def at_rest() -> bool:
            commanded = daemon.controls["left"].telemetry.last
            return commanded is not None and not commanded.qd.any() and \
                np.abs(arm.state().qd).max() < AT_REST_RAD_S  # fmt: skip

        await until(at_rest, 1.0, "at rest")
        rest = daemon.clock.now()
        assert remote.leaders.arms["left"].latest() is last  # nothing came after the kill
        assert rest - last.host_time_s < 0.150
        assert guard.mode is ArmMode.STOPPED and "leader stale" in guard_reason(daemon)
