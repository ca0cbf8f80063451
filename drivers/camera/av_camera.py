"""A real camera through PyAV: a V4L2 (USB) camera on the robot PC, or any FFmpeg source.

A thread reads and decodes frames into the one-slot mailbox. The device
opens at construction (a wrong path is an error at start); one that fails later is reopened
every `reopen_s` while the robot goes on without video (docs/architecture.md, "Cameras").
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time

import av

from drivers.base import CameraFrame
from drivers.camera.mailbox import FrameMailbox, MailboxCamera

log = logging.getLogger(__name__)


class CameraError(RuntimeError):
    """The camera could not be opened; the message names the source and the reason."""


class AvCamera(MailboxCamera):
    """Frames of `source` (a device path, or an FFmpeg URL) read with the demuxer `format`
    (`v4l2` for a USB camera) and its `options` (FFmpeg's: `video_size`, `framerate`,
    `input_format`), scaled to `size` (width, height) when they differ."""

    def __init__(
        self,
        source: str,
        format: str,
        options: dict[str, str],
        size: tuple[int, int],
        reopen_s: float = 1.0,
    ) -> None:
        self.source, self.format, self.options = source, format, options
        self.size, self.reopen_s = size, reopen_s
        self.frames = 0
        self.failures = 0
        """Times the camera failed while running (and was reopened)."""
        self._container = self._open()
        super().__init__()

    def _open(self) -> av.container.InputContainer:
        try:
            return av.open(self.source, format=self.format, options=self.options)
        except (av.FFmpegError, OSError) as e:
            raise CameraError(f"camera {self.source} ({self.format}): {e}") from None

    async def run(self) -> None:
        """Capture until cancelled."""
        self._mailbox = FrameMailbox(asyncio.get_running_loop())
        stop = threading.Event()
        thread = threading.Thread(target=self._capture, args=(stop,), name="camera", daemon=True)
        thread.start()
        try:
            await asyncio.Event().wait()
        finally:
            stop.set()  # the thread ends after its current frame
            await asyncio.to_thread(thread.join, 2.0)

    def _capture(self, stop: threading.Event) -> None:
        width, height = self.size
        container = self._container
        while not stop.is_set():
            try:
                for frame in container.decode(video=0):
                    captured_s = time.monotonic()
                    if (frame.width, frame.height) != self.size:
                        frame = frame.reformat(width=width, height=height)
                    image = frame.to_ndarray(format="rgb24")
                    self.frames += 1
                    self._mailbox.put_threadsafe(CameraFrame(image, captured_s))
                    if stop.is_set():
                        break
                else:
                    raise EOFError("the source ended")
            except (av.FFmpegError, OSError, EOFError) as e:
                self.failures += 1
                log.warning("camera %s: %s; reopening in %.1f s", self.source, e, self.reopen_s)
                container.close()
                while not stop.wait(self.reopen_s):
                    try:
                        container = self._open()
                        break
                    except CameraError as again:
                        log.debug("%s", again)
        container.close()
