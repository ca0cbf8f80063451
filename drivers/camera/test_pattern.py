"""A camera that draws a test pattern: colour bars that move one step per frame and a white
square per frame number bit, so a viewer sees at once whether frames advance or repeat."""

from __future__ import annotations

import asyncio
import time

import numpy as np

from drivers.base import CameraFrame
from drivers.camera.mailbox import MailboxCamera

BARS = np.array(
    [[255, 255, 255], [255, 255, 0], [0, 255, 255], [0, 255, 0],
     [255, 0, 255], [255, 0, 0], [0, 0, 255], [0, 0, 0]], dtype=np.uint8,
)  # fmt: skip


class TestPatternCamera(MailboxCamera):
    """`width`×`height` at `fps`; `run()` is its service coroutine."""

    __test__ = False  # not a pytest class

    def __init__(self, width: int, height: int, fps: float) -> None:
        if width < 64 or height < 48 or fps <= 0:
            raise ValueError(f"test pattern {width}x{height} at {fps} fps: too small")
        self.width, self.height, self.fps = width, height, fps
        self._bars = np.repeat(BARS, -(-width // len(BARS)), axis=0)[:width]
        super().__init__()

    def draw(self, n: int) -> np.ndarray:
        """Frame `n`."""
        image = np.empty((self.height, self.width, 3), dtype=np.uint8)
        image[:] = np.roll(self._bars, 4 * n, axis=0)[np.newaxis]
        size = self.height // 12
        for bit in range(16):
            x = bit * size
            image[:size, x : x + size] = 255 if n >> bit & 1 else 0
        return image

    async def run(self) -> None:
        """Draw frames at `fps` until cancelled, each in a worker thread: numpy lets go of the
        GIL while it fills a large picture (a millisecond or more at 720p, on the loop that
        would hold up every other loop)."""
        period, start, n = 1.0 / self.fps, time.monotonic(), 0
        while True:
            image = await asyncio.to_thread(self.draw, n)
            self._mailbox.put(CameraFrame(image, time.monotonic()))
            n += 1
            await asyncio.sleep(max(0.0, start + n * period - time.monotonic()))
