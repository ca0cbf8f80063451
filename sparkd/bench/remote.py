"""Benchmarks of the remote link, both peers real aiortc on this host (so they share one clock):
`video.latency_ms.*` and `video.fps.*`, `remote.leader_latency_us`, and the daemon in
remote-fgc serving two peers (`control.tick_period_us.remote`, `control.overruns.remote`,
`remote.haptics_delivered_ratio`, `video.fps.remote`). What each measures:
docs/architecture.md, "The bench".
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import time
from multiprocessing.connection import Connection

import numpy as np
from aiortc import MediaStreamTrack, RTCDataChannel
from av import VideoFrame

from drivers.base import LeaderArm
from drivers.camera.test_pattern import TestPatternCamera
from drivers.remote.leader import RemoteLeaders
from drivers.wire import frame_stamp
from drivers.wire.channel_events import Heartbeat, encode_event
from drivers.wire.channel_messages import (
    LeaderArmSample,
    LeaderMessage,
    decode_haptics,
    decode_leader,
    encode_leader,
)
from sparkd.bench.load_process import under_load
from sparkd.remote.peer_client import negotiate
from sparkd.remote.peer_session import Role, idle, open_channels, peer_connection
from sparkd.remote.signalling import Signalling
from sparkd.setup.config import Setup
from sparkd.setup.modes import Mode
from sparkd.setup.remote_params import RemoteParams
from sparkd.testing.simulated_robot import simulated_robot
from sparkd.timing.clock import RealClock, now_us
from sparkd.timing.loop import Loop
from sparkd.timing.stats import Samples
from sparkd.wiring.leaders import make_leaders

SIZES = {"480p": (640, 480), "720p": (1280, 720)}
LEADER_PERIOD_S = 0.002
"""The operator's send period: 500 Hz, as `sparkd operator` sends."""
BEAT_EVERY = round(0.5 / LEADER_PERIOD_S)
"""Operator ticks per heartbeat: twice a second, as the bridge beats."""
WARM_UP_S = 3.0
"""Before counting under load: the arms engage (their pedals go down 0.5 s into the demo) and
the encoders ramp their bitrate."""
PEERS_TIMEOUT_S = 60.0
"""For the peers' process to start (it imports what the bench does), connect both peers and
decode a frame on each."""


CLOCK = RealClock()
"""The operator side's clock, the robot's too: both run on this host."""


class TimedLeaders(RemoteLeaders):
    """Remote leaders that also record each message's one-way time (same host, same clock)."""

    def __init__(self) -> None:
        super().__init__(RealClock())
        self.one_way = Samples()

    def receive(self, data: bytes | str) -> None:
        arrived_us = now_us(self.clock)
        if isinstance(data, bytes):
            self.one_way.record((arrived_us - decode_leader(data).sent_us) * 1e-6)
        super().receive(data)


class OperatorTicks:
    """The operator bridge's tick: every arm's newest sample of `leaders` in one message on
    `channels["leader"]`, sent only when nothing waits to go out (a busy link skips, never
    queues), and a heartbeat on `events` every `beat_every` ticks."""

    def __init__(
        self, channels: dict[str, RTCDataChannel], leaders: dict[str, LeaderArm], beat_every: int
    ) -> None:
        self.channels, self.leaders, self.beat_every = channels, leaders, beat_every
        self.ticks = 0
        self.seq = 0

    def __call__(self, _: float) -> None:
        self.ticks += 1
        events = self.channels["events"]
        if self.ticks % self.beat_every == 0 and events.readyState == "open":
            events.send(encode_event(Heartbeat(t_us=now_us(CLOCK))))
        leader = self.channels["leader"]
        if not idle(leader):
            return
        arms = {}
        for name, arm in self.leaders.items():
            s = arm.latest()
            if s is not None:
                arms[name] = LeaderArmSample(tuple(s.q.tolist()), s.gripper, s.pedal, s.errors,
                                             round(s.device_time_s * 1e6))  # fmt: skip
        self.seq = (self.seq + 1) % (1 << 32)
        leader.send(encode_leader(LeaderMessage(self.seq, now_us(CLOCK), arms)))


def _stamp_of(frame: VideoFrame) -> int | None:
    """The stamp read off the luma plane (no colour conversion)."""
    plane = frame.planes[0]
    rows = np.frombuffer(plane, np.uint8).reshape(frame.height, plane.line_size)
    return frame_stamp.read(rows[:, : frame.width])


@contextlib.asynccontextmanager
async def _robot(codec: str, size: tuple[int, int], leaders: RemoteLeaders):
    camera = TestPatternCamera(size[0], size[1], 30.0)
    drawing = asyncio.create_task(camera.run())
    params = RemoteParams(port=0, codec=codec)  # type: ignore[arg-type]
    signalling = Signalling(params, leaders.clock, leaders, cameras={"front": camera})
    await signalling.start()
    try:
        yield signalling
    finally:
        await signalling.close()
        drawing.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await drawing


async def _peer(url: str, role: str, token: str | None):
    """A peer that receives the video, its channels open; its data channels and the track."""
    pc = peer_connection(RemoteParams())
    channels = open_channels(pc)
    opened = asyncio.Event()
    channels["leader"].on("open", opened.set)
    tracks: list = []
    pc.addTransceiver("video", direction="recvonly")
    pc.on("track", tracks.append)
    await negotiate(pc, url, role, token)
    await asyncio.wait_for(opened.wait(), 10.0)
    return pc, channels, tracks[0]


def _token(signalling: Signalling, role: Role) -> str | None:
    """`role`'s bearer token; the operator's also watches (None on a robot that has none)."""
    tokens = signalling.tokens
    return tokens.get(role) or tokens.get(Role.OPERATOR)


async def _video(codec: str, size: tuple[int, int], duration_s: float) -> tuple[Samples, float]:
    """Capture → decoded latencies, and decoded frames per second."""
    latency = Samples()
    async with _robot(codec, size, RemoteLeaders(RealClock())) as robot:
        pc, _, track = await _peer(robot.url, "viewer", _token(robot, Role.VIEWER))
        try:
            await asyncio.wait_for(track.recv(), 10.0)  # the first keyframe: setup, not latency
            start, frames = time.monotonic(), 0
            while time.monotonic() - start < duration_s:
                frame = await asyncio.wait_for(track.recv(), 5.0)
                now = time.monotonic()
                frames += 1
                stamp = _stamp_of(frame)
                if stamp is not None:
                    latency.record(frame_stamp.age_s(stamp, now))
            fps = frames / (time.monotonic() - start)
        finally:
            await pc.close()
    return latency, fps


class PeerCounts:
    """What one peer received: the haptics messages' sequence numbers and decoded frames."""

    def __init__(self) -> None:
        self.seqs: list[int] = []
        self.frames = 0
        self.first_frame = asyncio.Event()

    def haptic(self, data: bytes | str) -> None:
        if isinstance(data, bytes):
            self.seqs.append(decode_haptics(data).seq)

    async def watch(self, track: MediaStreamTrack) -> None:
        """Keep taking `track`'s decoded frames, as a viewer would."""
        while True:
            await track.recv()
            self.frames += 1
            self.first_frame.set()


async def _leader(setup: Setup, duration_s: float) -> Samples:
    """One-way leader latency at 500 Hz beside 720p30 VP8 video on the same connection."""
    leaders = TimedLeaders()
    async with _robot("VP8", SIZES["720p"], leaders) as robot:
        pc, channels, track = await _peer(robot.url, "operator", _token(robot, Role.OPERATOR))
        clock = RealClock()
        send = OperatorTicks(channels, make_leaders("scripted:demo", setup, clock)[0], BEAT_EVERY)
        tasks = [
            asyncio.create_task(Loop("operator", LEADER_PERIOD_S, send, clock).run()),
            asyncio.create_task(PeerCounts().watch(track)),
        ]
        await asyncio.sleep(duration_s)  # the measurement's length, not a wait for an event
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await pc.close()
    return leaders.one_way


def _peers_process(
    conn: Connection, setup_json: str, url: str, tokens: dict[str, str | None]
) -> None:
    """The peers' process: an operator and a viewer on the robot at `url` (`_peers`). It runs
    only on CPU time the robot leaves (SCHED_IDLE): on the robot PC the peers are other
    machines, so what they take here is the bench host's, not the robot's, and the robot's
    process comes first (a niced process still holds a CPU for its time slice)."""
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    asyncio.run(_peers(conn, Setup.model_validate_json(setup_json), url, tokens))


async def _peers(conn: Connection, setup: Setup, url: str, tokens: dict[str, str | None]) -> None:
    """Connect the operator and the viewer, both receiving video, the operator driving with the
    scripted demo; say "ready" on `conn` once each has decoded a frame, then count from
    "start" to "stop" what each received and answer the counts."""
    pcs, tasks, counts = [], [], {role: PeerCounts() for role in ("operator", "viewer")}
    clock = RealClock()
    try:
        for role, count in counts.items():
            pc, channels, track = await _peer(url, role, tokens[role])
            pcs.append(pc)
            channels["haptics"].on("message", count.haptic)
            tasks.append(asyncio.create_task(count.watch(track)))
            if role == "operator":
                leaders = make_leaders("scripted:demo", setup, clock)[0]
                send = OperatorTicks(channels, leaders, BEAT_EVERY)
                loop = Loop("operator", LEADER_PERIOD_S, send, clock)
                tasks.append(asyncio.create_task(loop.run()))
        await asyncio.gather(*(c.first_frame.wait() for c in counts.values()))
        conn.send("ready")
        await asyncio.to_thread(conn.recv)  # "start"
        start = {role: (len(c.seqs), c.frames) for role, c in counts.items()}
        await asyncio.to_thread(conn.recv)  # "stop"
        conn.send({
            role: {"seqs": c.seqs[start[role][0] :], "frames": c.frames - start[role][1]}
            for role, c in counts.items()
        })  # fmt: skip
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        for pc in pcs:
            await pc.close()


async def _load(setup: Setup, duration_s: float) -> dict[str, dict[str, object]]:
    """The control loop and the haptics while remote-fgc serves two peers with 720p30 video."""
    remote = setup.remote.model_copy(update={"port": 0, "codec": "VP8"})
    setup = setup.model_copy(update={"remote": remote})
    camera = TestPatternCamera(*SIZES["720p"], 30.0)
    async with simulated_robot(setup, Mode.REMOTE_FGC, {"front": camera}) as (daemon, side):
        tokens = {r.value: _token(side.signalling, r) for r in Role}
        args = (setup.model_dump_json(), side.signalling.url, tokens)
        window = await under_load(daemon, _peers_process, args, "the peers' process",
                                  PEERS_TIMEOUT_S, WARM_UP_S, duration_s)  # fmt: skip
        control = daemon.control_loop
    counts, ticks, overruns = window.counted, window.ticks, window.overruns
    silent = [role for role, c in counts.items() if c["frames"] == 0 or not c["seqs"]]
    if silent:
        raise RuntimeError(f"remote load bench: no video or no haptics at {', '.join(silent)}")
    # The robot numbers its messages one by one, the same for every peer: between the first and
    # the last a peer received, it produced last − first + 1.
    got = {role: len(set(c["seqs"])) for role, c in counts.items()}
    produced = {role: max(c["seqs"]) - min(c["seqs"]) + 1 for role, c in counts.items()}
    fps = {role: c["frames"] / duration_s for role, c in counts.items()}
    return {
        "control.tick_period_us.remote": control.period.entry(),
        "control.overruns.remote": {
            "unit": "count", "value": overruns, "ratio": overruns / (ticks + overruns),
        },
        "remote.haptics_delivered_ratio": {
            "unit": "ratio", "value": sum(got.values()) / sum(produced.values()),
            "per_peer": {role: got[role] / produced[role] for role in counts},
        },
        "video.fps.remote": {
            "unit": "fps", "value": min(fps.values()), "per_peer": fps,
        },
    }  # fmt: skip


async def bench_remote(setup: Setup, duration_s: float) -> dict[str, dict[str, object]]:
    """Every remote figure, one configuration after another (never two at once)."""
    results: dict[str, dict[str, object]] = {}
    for codec in ("VP8", "H264"):
        for name, size in SIZES.items():
            latency, fps = await _video(codec, size, duration_s)
            key = f"{codec.lower()}.{name}"
            results[f"video.latency_ms.{key}"] = latency.entry("ms", 1e3)
            results[f"video.fps.{key}"] = {"unit": "fps", "value": fps}
    results["remote.leader_latency_us"] = (await _leader(setup, duration_s)).entry()
    results.update(await _load(setup, duration_s))
    return results
