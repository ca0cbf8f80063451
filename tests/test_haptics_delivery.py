"""Haptics to a real aiortc peer on this host: beside the video nearly every message arrives, a
peer that is gone is not counted, and on a busy channel the newest message replaces the one
still waiting (latest wins), so the peer never gets an older one after a newer."""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections.abc import Coroutine
from typing import Any

from drivers.camera.test_pattern import TestPatternCamera
from drivers.remote.leader import RemoteLeaders
from drivers.wire.channel_messages import HapticsArm, HapticsMessage, decode_haptics, encode_haptics
from sparkd.remote.peer_session import Role
from sparkd.remote.signalling import Signalling
from sparkd.setup.config import Setup
from sparkd.setup.modes import Mode
from sparkd.setup.remote_params import RemoteParams
from sparkd.testing.simulated_robot import simulated_robot
from sparkd.timing.clock import RealClock
from sparkd.timing.loop import Loop
from tests.support.peers import connect
from tests.support.ur import until

N = 200
"""Haptics messages counted in the delivery test."""


async def _watch(track) -> None:
    """Take the peer's decoded frames, as a viewer does (aiortc queues them otherwise)."""
    while True:
        await track.recv()


@contextlib.asynccontextmanager
async def _video_peer(url: str, token: str | None):
    """An operator peer receiving the video if the robot has any, its haptics' sequence
    numbers in a list."""
    tracks: list = []
    status, pc, channels = await connect(url, "operator", token, video=tracks)
    assert status == 200
    seqs: list[int] = []
    channels["haptics"].on("message", lambda data: seqs.append(decode_haptics(data).seq))
    watching = [asyncio.create_task(_watch(track)) for track in tracks]
    try:
        yield channels, seqs
    finally:
        for task in watching:
            task.cancel()
        await asyncio.gather(*watching, return_exceptions=True)
        await pc.close()


async def test_nearly_every_haptics_message_reaches_a_peer_beside_the_video(setup: Setup) -> None:
    remote = setup.remote.model_copy(update={"port": 0})
    setup = setup.model_copy(update={"remote": remote})
    camera = TestPatternCamera(640, 480, 30.0)
    robot = simulated_robot(setup, Mode.REMOTE_BASIC, {"front": camera}, haptics_period_s=0.01)
    async with robot as (daemon, side):
        token = side.signalling.tokens[Role.OPERATOR]
        async with _video_peer(side.signalling.url, token) as (_, seqs):
            await until(lambda: seqs, 5.0, "the first haptics message")
            first = seqs[0]
            await until(lambda: seqs[-1] >= first + N, 10.0, f"{N} more haptics messages")
            got = {s for s in seqs if first <= s < first + N}
            assert len(got) >= 0.99 * N
            (session,) = side.signalling.sessions
        # The peer is gone; its closed session may stay in the server's set until the next
        # offer, and is no peer to count sends or skips for.
        await until(lambda: session.closed, 5.0, "the session closed")
        counted = side.haptics_sent + side.haptics_skipped
        assert side.haptics_sent >= N
        haptics = next(loop for loop in daemon.loops if loop.name == "haptics-out")
        ticks = haptics.ticks
        await until(lambda: haptics.ticks >= ticks + 10, 2.0, "ten more haptics ticks")
        assert side.haptics_sent + side.haptics_skipped == counted


def _message(seq: int) -> bytes:
    return encode_haptics(
        HapticsMessage(seq, seq, {"left": HapticsArm((seq % 256,) * 6, (0.0,) * 6)})
    )


@contextlib.asynccontextmanager
async def _server():
    """The robot's signalling alone (no daemon, so nothing else sends haptics), and its
    operator token."""
    signalling = Signalling(RemoteParams(port=0), RealClock(), RemoteLeaders(RealClock()))
    await signalling.start()
    try:
        yield signalling, signalling.tokens[Role.OPERATOR]
    finally:
        await signalling.close()


async def test_haptics_sent_in_one_go_leave_only_the_newest() -> None:
    async with _server() as (signalling, token), _video_peer(signalling.url, token) as (_, seqs):
        (session,) = signalling.sessions
        # All before aiortc's flush runs: each takes the place of the one before in the buffer.
        replaced = [not session.send_haptics(_message(seq)) for seq in range(1, 51)]
        assert replaced == [False] + [True] * 49
        await until(lambda: seqs, 5.0, "a haptics message")
        assert seqs == [50]


class StalledPeer:
    """An operator peer on an event loop in a thread of its own, so that the test can stall it
    as the OS stalls a starved peer process: meanwhile it reads and acknowledges nothing, and
    the robot's congestion window fills."""

    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.seqs: list[int] = []
        self.pc = None
        self._release = threading.Event()
        self._stalled = threading.Event()

    async def _on_loop(self, coro: Coroutine[Any, Any, Any]) -> Any:
        return await asyncio.wrap_future(asyncio.run_coroutine_threadsafe(coro, self.loop))

    async def connect(self, url: str, token: str) -> None:
        self.thread.start()
        status, self.pc, channels = await self._on_loop(connect(url, "operator", token))
        assert status == 200
        channels["haptics"].on("message", lambda data: self.seqs.append(decode_haptics(data).seq))

    async def stall(self) -> None:
        """Block the peer's loop; returns once it is blocked."""

        def block() -> None:
            self._stalled.set()
            self._release.wait()

        self.loop.call_soon_threadsafe(block)
        await until(self._stalled.is_set, 5.0, "the peer stalled")

    def release(self) -> None:
        self._release.set()

    async def close(self) -> None:
        self.release()
        if self.pc is not None:
            await self._on_loop(self.pc.close())
        self.loop.call_soon_threadsafe(self.loop.stop)
        await asyncio.to_thread(self.thread.join)
        self.loop.close()


async def test_a_stalled_peer_gets_the_newest_haptics_message_when_it_wakes() -> None:
    async with _server() as (signalling, token):
        peer = StalledPeer()
        try:
            await peer.connect(signalling.url, token)
            (session,) = signalling.sessions
            haptics = session.channels["haptics"]
            await peer.stall()
            sent: list[int] = []
            replaced, most_buffered = 0, 0

            def tick(_: float) -> None:  # a message every millisecond, as the link fills
                nonlocal replaced, most_buffered
                sent.append(len(sent) + 1)
                replaced += not session.send_haptics(_message(sent[-1]))
                most_buffered = max(most_buffered, haptics.bufferedAmount)

            ticking = asyncio.create_task(Loop("haptics", 0.001, tick, RealClock()).run())
            # Unacknowledged, the first messages fill the window; the next one waits in the
            # SCTP queue, and every later one takes its place there.
            await until(lambda: replaced >= 20, 5.0, "messages replaced while one waits")
            ticking.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await ticking
            peer.release()
            last = sent[-1]
            await until(lambda: peer.seqs and peer.seqs[-1] == last, 5.0, "the newest message")
            # What left before the window filled, in order, then only the newest.
            assert peer.seqs == [*range(1, len(peer.seqs)), last]
            assert len(peer.seqs) == len(sent) - replaced  # every replaced one is dropped
            assert most_buffered <= len(_message(last))  # never a second message behind one
        finally:
            await peer.close()
