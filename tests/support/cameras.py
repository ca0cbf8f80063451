"""A camera for recording tests: each picture sampled is the next test-pattern frame, so the
k-th picture a recording took carries the number k (`tests.support.video.frame_number`)."""

from __future__ import annotations

import asyncio
import itertools
import time

from drivers.base import CameraFrame
from drivers.camera.test_pattern import TestPatternCamera


class CountingCamera:
    """A `Camera` whose `latest()` draws test-pattern frame 0, 1, 2 … one per call: what a
    camera as fast as the recording would give."""

    def __init__(self, width: int, height: int) -> None:
        self._pattern = TestPatternCamera(width, height, 30.0)
        self._numbers = itertools.count()

    def latest(self) -> CameraFrame:
        return CameraFrame(self._pattern.draw(next(self._numbers)), time.monotonic())

    async def next_frame(self, after_s: float) -> CameraFrame:
        return self.latest()

    async def run(self) -> None:
        await asyncio.Event().wait()  # nothing to capture: pictures are drawn when asked
