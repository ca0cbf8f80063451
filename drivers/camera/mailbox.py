"""A one-slot mailbox of camera frames, filled from any thread, awaited on the event loop, and
the base every camera driver keeps its newest frame in.

Frames are kept as captured: the capture-time stamp (`drivers.wire.frame_stamp`) is drawn by
the video encoder on its own copy, so a recording stores the clean picture."""

from __future__ import annotations

import asyncio
import math
import time

from drivers.base import CameraFrame


class FrameMailbox:
    """Holds the newest frame; `next_frame` waits for a newer one than the caller has."""

    def __init__(self, loop: asyncio.AbstractEventLoop | None = None) -> None:
        """`loop`: the event loop that awaits frames, needed only by `put_threadsafe`."""
        self._loop = loop
        self.frame: CameraFrame | None = None
        """The newest frame, None before the first."""
        self.count = 0
        """Frames put so far."""
        self._changed = asyncio.Event()

    def put(self, frame: CameraFrame) -> None:
        """From the event loop's thread."""
        self.frame = frame
        self.count += 1
        self._changed.set()

    def put_threadsafe(self, frame: CameraFrame) -> None:
        """From a capture or render thread."""
        if self._loop is None:
            raise RuntimeError("a mailbox filled from a thread needs its event loop")
        self._loop.call_soon_threadsafe(self.put, frame)

    async def next_frame(self, after_s: float) -> CameraFrame:
        while self.frame is None or self.frame.captured_s <= after_s:
            self._changed.clear()
            await self._changed.wait()
        return self.frame


class MailboxCamera:
    """A camera driver's half of the `Camera` protocol: its newest frame, from its mailbox,
    and whether somebody asked for one lately (a camera that costs much to run may rest)."""

    def __init__(self) -> None:
        self._mailbox = FrameMailbox()
        self._asked_s = -math.inf
        self._waiting = 0

    def asked_within(self, window_s: float) -> bool:
        """Whether a caller waits for a frame now or asked for one in the last `window_s`."""
        return self._waiting > 0 or time.monotonic() - self._asked_s <= window_s

    async def next_frame(self, after_s: float) -> CameraFrame:
        # A caller asks for as long as it waits: a slow first picture must not put it to rest.
        self._waiting += 1
        try:
            return await self._mailbox.next_frame(after_s)
        finally:
            self._waiting -= 1
            self._asked_s = time.monotonic()

    def latest(self) -> CameraFrame | None:
        self._asked_s = time.monotonic()
        return self._mailbox.frame

    @property
    def delivered(self) -> int:
        """Frames the camera has handed over so far."""
        return self._mailbox.count
