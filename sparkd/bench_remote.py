"""Benchmarks of the remote link, both peers real aiortc on this host (so they share one clock):

- `video.latency_ms.{vp8,h264}.{480p,720p}`: a test-pattern frame's capture (its pixel stamp) to
  the viewer holding it decoded, with `video.fps.*` the frames decoded per second;
- `remote.leader_latency_us`: a leader message's send (its `sent_us`) to the robot taking it,
  the operator sending at 500 Hz (only when nothing waits to go out, as the bridge does) while
  its own connection also carries 720p30 VP8 to it.
"""

from __future__ import annotations

import asyncio
import contextlib
import time

import numpy as np
from av import VideoFrame

from drivers import frame_stamp
from drivers.base import LeaderError
from drivers.channel_messages import LeaderArmSample, LeaderMessage, decode_leader, encode_leader
from drivers.remote_leader import RemoteLeaders
from drivers.test_pattern_camera import TestPatternCamera
from sparkd.clock import RealClock
from sparkd.loop import Loop
from sparkd.peer_client import negotiate
from sparkd.peer_session import idle, open_channels, peer_connection
from sparkd.remote_params import RemoteParams
from sparkd.signalling import Signalling
from sparkd.stats import Samples

SIZES = {"480p": (640, 480), "720p": (1280, 720)}
PORT = 18470


class TimedLeaders(RemoteLeaders):
    """Remote leaders that also record each message's one-way time (same host, same clock)."""

    def __init__(self) -> None:
        super().__init__(RealClock())
        self.one_way = Samples()

    def receive(self, data: bytes | str) -> None:
        now_us = time.monotonic_ns() // 1000
        if isinstance(data, bytes):
            self.one_way.record((now_us - decode_leader(data).sent_us) * 1e-6)
        super().receive(data)


def _stamp_of(frame: VideoFrame) -> int | None:
    """The stamp read off the luma plane (no colour conversion)."""
    plane = frame.planes[0]
    rows = np.frombuffer(plane, np.uint8).reshape(frame.height, plane.line_size)
    return frame_stamp.read(rows[:, : frame.width])


@contextlib.asynccontextmanager
async def _robot(codec: str, size: tuple[int, int], leaders: RemoteLeaders):
    camera = TestPatternCamera(size[0], size[1], 30.0)
    drawing = asyncio.create_task(camera.run())
    params = RemoteParams(port=PORT, codec=codec)  # type: ignore[arg-type]
    signalling = Signalling(params, leaders, camera=camera)
    await signalling.start()
    try:
        yield signalling
    finally:
        await signalling.close()
        drawing.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await drawing


async def _peer(url: str, role: str):
    """A peer that receives the video; its data channels and the video track."""
    pc = peer_connection(RemoteParams())
    channels = open_channels(pc)
    tracks: list = []
    pc.addTransceiver("video", direction="recvonly")
    pc.on("track", tracks.append)
    await negotiate(pc, url, role, None)
    return pc, channels, tracks[0]


async def _video(codec: str, size: tuple[int, int], duration_s: float) -> tuple[Samples, float]:
    """Capture → decoded latencies, and decoded frames per second."""
    latency = Samples()
    async with _robot(codec, size, RemoteLeaders(RealClock())) as robot:
        pc, _, track = await _peer(robot.url, "viewer")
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


async def _leader(duration_s: float) -> Samples:
    """One-way leader latency at 500 Hz beside 720p30 VP8 video on the same connection."""
    leaders = TimedLeaders()
    async with _robot("VP8", SIZES["720p"], leaders) as robot:
        pc, channels, track = await _peer(robot.url, "operator")
        opened = asyncio.Event()
        channels["leader"].on("open", opened.set)
        if channels["leader"].readyState != "open":
            await asyncio.wait_for(opened.wait(), 10.0)
        seq = 0
        q = (0.0, -1.57, 1.57, -1.57, -1.57, 0.0)

        def send(_: float) -> None:
            nonlocal seq
            leader = channels["leader"]
            if not idle(leader):
                return
            seq += 1
            now_us = time.monotonic_ns() // 1000
            arm = LeaderArmSample(q, 0.0, True, LeaderError.NONE, now_us)
            leader.send(encode_leader(LeaderMessage(seq, now_us, {"left": arm, "right": arm})))

        async def watch() -> None:  # the viewer's end keeps decoding, as a viewer would
            while True:
                await track.recv()

        tasks = [
            asyncio.create_task(Loop("operator", 0.002, send, RealClock()).run()),
            asyncio.create_task(watch()),
        ]
        await asyncio.sleep(duration_s)  # the measurement's length, not a wait for an event
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await pc.close()
    return leaders.one_way


def _entry(samples: Samples, unit: str, scale: float) -> dict[str, object]:
    s = samples.summary(scale)
    return {"unit": unit, "p50": s["p50"], "p99": s["p99"], "n": s["n"]}


async def bench_remote(duration_s: float) -> dict[str, dict[str, object]]:
    """Every remote figure, one configuration after another (never two at once)."""
    results: dict[str, dict[str, object]] = {}
    for codec in ("VP8", "H264"):
        for name, size in SIZES.items():
            latency, fps = await _video(codec, size, duration_s)
            key = f"{codec.lower()}.{name}"
            results[f"video.latency_ms.{key}"] = _entry(latency, "ms", 1e3)
            results[f"video.fps.{key}"] = {"unit": "fps", "value": fps}
    results["remote.leader_latency_us"] = _entry(await _leader(duration_s), "us", 1e6)
    return results
