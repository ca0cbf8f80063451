"""Video from the robot to a real aiortc peer: frames advance, come with their capture time,
and arrive young; both codecs."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
import time

import mujoco
import numpy as np
import pytest

from drivers.base import CameraFrame
from drivers.camera.mailbox import MailboxCamera
from drivers.camera.test_pattern import TestPatternCamera
from drivers.remote.leader import RemoteLeaders
from drivers.wire import frame_stamp
from sim.scene_camera import SceneCamera
from sim.world import World
from sparkd.remote.peer_client import negotiate
from sparkd.remote.peer_session import Role, open_channels, peer_connection
from sparkd.remote.signalling import Signalling
from sparkd.setup.config import Setup
from sparkd.setup.remote_params import RemoteParams
from sparkd.timing.clock import RealClock
from tests.support.peers import connect
from tests.support.ur import until
from tests.support.video import frame_number


@pytest.mark.parametrize("codec", ["VP8", "H264"])
async def test_a_peer_receives_advancing_fresh_frames(codec: str) -> None:
    camera = TestPatternCamera(640, 480, 30.0)
    drawing = asyncio.create_task(camera.run())
    params = RemoteParams(port=0, codec=codec)  # type: ignore[arg-type]
    signalling = Signalling(params, RealClock(), RemoteLeaders(RealClock()),
                            cameras={"front": camera})  # fmt: skip
    await signalling.start()
    try:
        tracks: list = []
        token = signalling.tokens[Role.VIEWER]
        status, pc, _ = await connect(signalling.url, "viewer", token, video=tracks)
        assert status == 200 and tracks
        numbers, ages = [], []
        for _ in range(30):
            frame = await asyncio.wait_for(tracks[0].recv(), 5.0)
            now = time.monotonic()  # this peer shares the robot's clock
            image = frame.to_ndarray(format="rgb24")
            stamp = frame_stamp.read(image)
            assert stamp is not None  # the capture time survived the codec
            ages.append(frame_stamp.age_s(stamp, now))
            numbers.append(frame_number(image))
        session = next(iter(signalling.sessions))
        answer = session.pc.localDescription.sdp
        await pc.close()
    finally:
        await signalling.close()
        drawing.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await drawing
    assert session.video["front"].sent >= 30
    # The counter advances (a repeated number is a frame sent twice or decoded twice).
    assert all(b > a for a, b in itertools.pairwise(numbers)), numbers
    # Capture to decoded on this host; the first frames wait for the keyframe and the link.
    assert float(np.median(ages[5:])) < 0.1, ages
    other = {"VP8": "H264", "H264": "VP8"}[codec]
    assert f" {codec}/90000" in answer and f" {other}/90000" not in answer  # only the one offered


async def test_a_peer_gets_a_camera_per_video_section_in_order_and_their_names() -> None:
    cameras = {"front": TestPatternCamera(640, 480, 30.0),
               "left_wrist": TestPatternCamera(320, 240, 30.0)}  # fmt: skip
    drawing = [asyncio.create_task(c.run()) for c in cameras.values()]
    params = RemoteParams(port=0)
    signalling = Signalling(params, RealClock(), RemoteLeaders(RealClock()), cameras=cameras)
    await signalling.start()
    pc = peer_connection(params)
    open_channels(pc)
    try:
        # Three views asked for, two cameras: the third section stays without video.
        views = [pc.addTransceiver("video", direction="recvonly") for _ in range(3)]
        answer = await negotiate(pc, signalling.url, "viewer", signalling.tokens[Role.VIEWER])
        assert answer["cameras"] == ["front", "left_wrist"]
        sizes = []
        for view in views[:2]:
            frame = await asyncio.wait_for(view.receiver.track.recv(), 10.0)
            sizes.append((frame.width, frame.height))
        assert sizes == [(640, 480), (320, 240)]
        assert [v.currentDirection for v in views] == ["recvonly", "recvonly", "inactive"]
    finally:
        await pc.close()
        await signalling.close()
        for task in drawing:
            task.cancel()
        await asyncio.gather(*drawing, return_exceptions=True)


async def test_a_caller_waiting_for_a_frame_asks_for_as_long_as_it_waits() -> None:
    """A first picture slower than the rest window (a loaded machine's render process starting)
    must not put the camera to rest while its caller still waits: it would wait forever."""
    camera = MailboxCamera()
    assert not camera.asked_within(1e9)  # nobody ever asked
    waiting = asyncio.create_task(camera.next_frame(0.0))
    await until(lambda: camera.asked_within(-math.inf), 5.0, "the caller counted as asking")
    assert not waiting.done()
    camera._mailbox.put(CameraFrame(np.zeros((2, 2, 3), np.uint8), 1.0))
    assert (await waiting).captured_s == 1.0
    assert not camera.asked_within(-math.inf) and camera.asked_within(1e9)


async def test_a_scene_camera_nobody_asks_draws_nothing_until_asked(setup: Setup) -> None:
    world = World(setup.robot, setup.scene)
    camera = SceneCamera(setup.robot, setup.scene, world.data, "front", (160, 120), 20.0)
    task = asyncio.create_task(camera.run())
    try:
        await until(lambda: camera.rested >= 5, 30.0, "frame periods passing unasked")
        assert camera.delivered == 0 and camera.latest() is None  # latest() asks, too
        first = await asyncio.wait_for(camera.next_frame(0.0), 30.0)
        assert first.image.std() > 10 and camera.delivered >= 1
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


@pytest.mark.parametrize(
    ("view", "turn_rad", "least_change"),
    [
        # The left arm turns every joint: the front view of the bench changes.
        ("front", [0.6] * 6, 1.0),
        # Only its wrist turns: the front view would barely change, the wrist's view swings.
        ("left/wrist", [0.0, 0.0, 0.0, 0.0, 0.0, 1.2], 5.0),
    ],
)
async def test_a_scene_camera_renders_the_bench_off_the_loop_as_the_arm_moves(
    setup: Setup, view: str, turn_rad: list[float], least_change: float
) -> None:
    world = World(setup.robot, setup.scene)
    mujoco.mj_forward(world.model, world.data)
    camera = SceneCamera(setup.robot, setup.scene, world.data, view, (160, 120), 10.0)
    task = asyncio.create_task(camera.run())
    try:
        first = await asyncio.wait_for(camera.next_frame(0.0), 30.0)
        world.arms["left"].reset(np.array(setup.scene.arms[0].start_q_rad) + turn_rad)
        mujoco.mj_forward(world.model, world.data)
        moved = await asyncio.wait_for(camera.next_frame(asyncio.get_running_loop().time()), 30.0)
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
    assert camera.backend in ("egl", "osmesa")
    assert first.image.shape == (120, 160, 3) and first.image.std() > 10  # a picture, not a fill
    assert np.abs(moved.image.astype(int) - first.image.astype(int)).mean() > least_change
