"""The PyAV camera, fed by FFmpeg's own test source (lavfi) in place of a V4L2 device, which
this machine lacks: the same demux-decode-scale path with another demuxer."""

from __future__ import annotations

import asyncio
import contextlib

import pytest

from drivers.camera.av_camera import AvCamera, CameraError
from drivers.wire import frame_stamp
from tests.support.ur import until

LIVE = "testsrc2=size=320x240:rate=30,realtime"
"""A 30 fps source paced at real time, like a camera."""


async def test_frames_arrive_scaled_clean_and_fresh() -> None:
    camera = AvCamera(LIVE, "lavfi", {}, (640, 480))
    task = asyncio.create_task(camera.run())
    try:
        first = await asyncio.wait_for(camera.next_frame(0.0), 5.0)
        later = await asyncio.wait_for(camera.next_frame(first.captured_s + 0.2), 5.0)
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
    assert first.image.shape == (480, 640, 3) and first.image[:200].std() > 10
    # As captured: the capture-time stamp is drawn by a video encoder on its own copy.
    assert frame_stamp.read(later.image) is None and camera.latest() is not None
    assert later.captured_s > first.captured_s + 0.2
    assert camera.frames >= 7  # 30 fps for over 0.2 s


async def test_a_source_that_ends_is_reopened() -> None:
    camera = AvCamera("testsrc2=size=640x480:rate=30:duration=0.3,realtime", "lavfi", {},
                      (640, 480), reopen_s=0.05)  # fmt: skip
    task = asyncio.create_task(camera.run())
    try:
        await until(lambda: camera.failures >= 1 and camera.frames > 12, 5.0, "reopened")
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


def test_a_missing_device_is_an_error_naming_it() -> None:
    with pytest.raises(CameraError, match="/dev/video-none"):
        AvCamera("/dev/video-none", "v4l2", {"input_format": "mjpeg"}, (640, 480))
