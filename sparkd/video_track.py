"""The robot's video: a `Camera`'s newest frame as an aiortc video track.

aiortc pulls one frame per encode and never drops frames by itself, so the track asks the
camera for the newest frame each time (a camera keeps one, never a queue). The frame's
presentation time is its capture time on the 90 kHz clock from the track's start, so the
encoder paces by real time; a receiver rebases RTP times to its first frame, so peers read a
frame's capture time from its pixel stamp (`drivers.frame_stamp`) instead.
"""

from __future__ import annotations

import fractions
import time

from aiortc import MediaStreamTrack, RTCRtpSender
from aiortc.rtcrtptransceiver import RTCRtpTransceiver
from av import VideoFrame

from drivers.base import Camera

CLOCK_RATE = 90_000
TIME_BASE = fractions.Fraction(1, CLOCK_RATE)


class CameraTrack(MediaStreamTrack):
    """A video track of `camera`'s frames, stamped with their capture times."""

    kind = "video"

    def __init__(self, camera: Camera) -> None:
        super().__init__()
        self.camera = camera
        self.epoch_s = time.monotonic()
        self.sent = 0
        self._last_s = self.epoch_s

    async def recv(self) -> VideoFrame:
        frame = await self.camera.next_frame(self._last_s)
        self._last_s = frame.captured_s
        video = VideoFrame.from_ndarray(frame.image, format="rgb24")
        video.pts = round((frame.captured_s - self.epoch_s) * CLOCK_RATE)
        video.time_base = TIME_BASE
        self.sent += 1
        return video


def prefer_codec(transceiver: RTCRtpTransceiver, codec: str) -> None:
    """Offer only `codec` ("VP8" or "H264") on `transceiver`."""
    mime = f"video/{codec}"
    codecs = [c for c in RTCRtpSender.getCapabilities("video").codecs if c.mimeType == mime]
    if not codecs:
        raise ValueError(f"aiortc cannot send {codec}")
    transceiver.setCodecPreferences(codecs)
