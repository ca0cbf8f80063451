"""Video encoded in a process of its own: decodable frames on the keyframe clock and when a peer
asks, the receiver's bitrate estimate obeyed, and a dead encoder that ends only the video."""

from __future__ import annotations

import asyncio
import contextlib
import multiprocessing

import numpy as np
import pytest
from aiortc import RTCPeerConnection
from aiortc.codecs.vpx import Vp8Decoder, vp8_depayload
from aiortc.jitterbuffer import JitterFrame
from aiortc.mediastreams import MediaStreamError

from drivers.base import CameraFrame
from drivers.camera.test_pattern import TestPatternCamera
from drivers.wire import frame_stamp
from sparkd.remote import aiortc_patches
from sparkd.remote.encoder_process import EncoderError, EncoderProcess
from sparkd.remote.video_track import CameraTrack, EncodedFrame, PrePacked
from sparkd.setup.remote_params import RemoteParams
from tests.support.video import vp8_keyframe

FPS = 30
TICK = 90_000 // FPS


def scene(i: int, size: tuple[int, int] = (320, 240)) -> CameraFrame:
    """A textured picture panning a pixel a frame (what an encoder can fit into a bitrate),
    captured at frame `i`'s time."""
    width, height = size
    rng = np.random.default_rng(i)
    x = np.arange(width) + i
    bars = 127 + 100 * np.sin(x / 7.0)[np.newaxis, :, np.newaxis]
    image = bars + rng.normal(0, 3, (height, width, 3))
    return CameraFrame(image.clip(0, 255).astype(np.uint8), 1000.0 + i / FPS)


@pytest.fixture
async def encoder():
    process = EncoderProcess(RemoteParams(codec="VP8", keyframe_interval_s=1.0))
    try:
        yield process
    finally:
        await process.close()


async def test_frames_come_back_decodable_with_keyframes_on_the_clock_and_when_asked(
    encoder: EncoderProcess,
) -> None:
    decoder = Vp8Decoder()
    keys, sizes = [], []
    for i in range(45):
        encoded = await encoder.encode(scene(i), i * TICK, keyframe=(i == 10), bitrate=0)
        assert abs(encoded.timestamp - i * TICK) <= 1  # pts kept (aiortc rounds it)
        assert encoded.keyframe == vp8_keyframe(encoded.payloads)  # what it says it sent
        keys += [i] if encoded.keyframe else []
        data = b"".join(vp8_depayload(p) for p in encoded.payloads)
        (frame,) = decoder.decode(JitterFrame(data, encoded.timestamp))
        sizes.append((frame.width, frame.height))
    assert keys == [0, 10, 40]  # the first, the one asked for, then a second after it
    assert set(sizes) == {(320, 240)}


async def test_the_encoder_stamps_its_copy_with_the_capture_time_and_leaves_the_frame_clean(
    encoder: EncoderProcess,
) -> None:
    # The camera's frame is what a recording stores: the stamp is the video's alone.
    frame = scene(3, (640, 480))
    before = frame.image.copy()
    encoded = await encoder.encode(frame, 0, keyframe=True, bitrate=0)
    assert np.array_equal(frame.image, before)
    data = b"".join(vp8_depayload(p) for p in encoded.payloads)
    (decoded,) = Vp8Decoder().decode(JitterFrame(data, encoded.timestamp))
    assert frame_stamp.read(decoded.to_ndarray(format="rgb24")) == frame_stamp.stamp_us(
        frame.captured_s
    )


async def test_the_receivers_bitrate_reaches_the_encoder(encoder: EncoderProcess) -> None:
    async def bytes_at(bitrate: int, first: int) -> int:
        total = 0
        for i in range(first, first + 30):
            encoded = await encoder.encode(scene(i), i * TICK, keyframe=False, bitrate=bitrate)
            total += 0 if encoded.keyframe else sum(map(len, encoded.payloads))
        return total

    high = await bytes_at(1_500_000, 0)
    low = await bytes_at(250_000, 30)
    assert low < 0.5 * high, (low, high)


async def test_a_dead_encoder_process_is_an_error_not_a_hang(encoder: EncoderProcess) -> None:
    await encoder.encode(scene(0), 0, keyframe=False, bitrate=0)
    process = encoder._process
    assert process is not None
    process.kill()
    await asyncio.to_thread(process.join)
    with pytest.raises(EncoderError, match="went away"):
        await encoder.encode(scene(1), TICK, keyframe=False, bitrate=0)


@pytest.fixture
async def camera():
    camera = TestPatternCamera(320, 240, 30.0)
    drawing = asyncio.create_task(camera.run())
    try:
        yield camera
    finally:
        drawing.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await drawing


async def test_a_track_whose_encoder_dies_ends_and_closing_a_track_ends_its_process(
    camera: TestPatternCamera, caplog: pytest.LogCaptureFixture
) -> None:
    track = CameraTrack(camera, RemoteParams())
    before = set(multiprocessing.active_children())
    frame = await track.recv()
    (process,) = set(multiprocessing.active_children()) - before
    assert isinstance(frame, EncodedFrame) and frame.track is track and track.keyframes == 1
    process.kill()
    with pytest.raises(MediaStreamError):
        await track.recv()
    assert track.readyState == "ended"
    assert "video stops for this peer" in caplog.text
    await track.close()
    assert not process.is_alive()
    # A track that is closed has no process left behind.
    track = CameraTrack(camera, RemoteParams())
    await track.recv()
    (process,) = set(multiprocessing.active_children()) - before
    await track.close()
    assert not process.is_alive() and process not in multiprocessing.active_children()


async def test_a_peers_keyframe_request_and_bitrate_reach_the_track(
    camera: TestPatternCamera,
) -> None:
    aiortc_patches.forward_keyframe_requests()
    aiortc_patches.forward_keyframe_requests()  # once is enough; twice changes nothing
    track = CameraTrack(camera, RemoteParams(keyframe_interval_s=10.0))
    pc = RTCPeerConnection()
    try:
        sender = pc.addTrack(track)
        await track.recv()  # the first frame is a keyframe anyway
        sender._send_keyframe()  # what aiortc does on a PLI or FIR
        frame = await track.recv()
        assert track.keyframes == 2 and vp8_keyframe(frame.encoded.payloads)
        await track.recv()
        assert track.keyframes == 2  # asked once, sent once
        # The sender's encoder passes frames through and gives the track the REMB.
        packer = PrePacked()
        packer.target_bitrate = 400_000
        assert packer.pack(frame) == (frame.encoded.payloads, frame.encoded.timestamp)
        assert track.bitrate_bps == 400_000
        with pytest.raises(TypeError, match="encoded frames"):
            packer.encode(None)
    finally:
        await pc.close()
        await track.close()
