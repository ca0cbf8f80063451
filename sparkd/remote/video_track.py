"""The robot's video: a `Camera`'s newest frame, encoded in a process of its own, as an aiortc
video track.

Each frame the sender asks for is the camera's newest (never a queue), its pts the capture
time on the 90 kHz clock. The track hands aiortc frames already encoded and packetized
(`EncodedFrame`), which a sender passes through `PrePacked`; a peer's keyframe requests and
bitrate estimate come back to the track for the next frame. Why: docs/architecture.md,
"Remote operation" (Video).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

from aiortc import MediaStreamTrack, RTCRtpSender
from aiortc.codecs.base import Encoder
from aiortc.mediastreams import MediaStreamError
from aiortc.rtcrtptransceiver import RTCRtpTransceiver

from drivers.base import Camera
from sparkd.remote import aiortc_patches
from sparkd.remote.encoder_process import CLOCK_RATE, Encoded, EncoderError, EncoderProcess
from sparkd.setup.remote_params import RemoteParams

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class EncodedFrame:
    """A frame as `CameraTrack` gives it to its sender."""

    encoded: Encoded
    track: CameraTrack
    """Where the sender's bitrate estimate goes (`PrePacked`)."""


class CameraTrack(MediaStreamTrack):
    """A video track of `camera`'s frames, stamped with their capture times, in `params`'
    codec and encoder settings."""

    kind = "video"

    def __init__(self, camera: Camera, params: RemoteParams) -> None:
        super().__init__()
        self.camera = camera
        self.epoch_s = time.monotonic()
        self.sent = 0
        self.keyframes = 0
        """Frames sent as keyframes."""
        self.bitrate_bps = 0
        """The receiver's latest estimate (REMB) [bit/s]; 0 until it sends one."""
        self._keyframe_asked = False
        self._encoder = EncoderProcess(params)
        self._last_s = self.epoch_s

    def request_keyframe(self) -> None:
        """The peer asked for a keyframe (PLI or FIR): the next frame is one."""
        self._keyframe_asked = True

    async def recv(self) -> EncodedFrame:
        frame = await self.camera.next_frame(self._last_s)
        self._last_s = frame.captured_s
        pts = round((frame.captured_s - self.epoch_s) * CLOCK_RATE)
        asked, self._keyframe_asked = self._keyframe_asked, False
        try:
            encoded = await self._encoder.encode(frame, pts, asked, self.bitrate_bps)
        except EncoderError as e:
            log.warning("video stops for this peer: %s", e)
            self.stop()
            raise MediaStreamError(str(e)) from e
        self.sent += 1
        self.keyframes += encoded.keyframe
        return EncodedFrame(encoded, self)

    async def close(self) -> None:
        """End the track and its encoder process."""
        self.stop()
        await self._encoder.close()


class PrePacked(Encoder):
    """A sender's encoder for `CameraTrack`: its frames come encoded, so this passes their
    payloads on and gives the track the bitrate the receiver asks for (REMB)."""

    def __init__(self) -> None:
        self.target_bitrate = 0
        """Set by the sender from the receiver's REMB [bit/s]."""

    def encode(self, frame, force_keyframe: bool = False):  # type: ignore[no-untyped-def]
        raise TypeError("a sparkd video sender takes encoded frames (CameraTrack) only")

    def reset(self) -> None:
        """Nothing to discard: each `CameraTrack` has an encoder process of its own."""

    def pack(self, packet: EncodedFrame) -> tuple[list[bytes], int]:  # type: ignore[override]
        packet.track.bitrate_bps = self.target_bitrate
        return packet.encoded.payloads, packet.encoded.timestamp


def install_senders() -> None:
    """Make every video sender of this process take `CameraTrack`'s encoded frames and pass a
    peer's keyframe requests to it."""
    video = ("video/vp8", "video/h264")
    aiortc_patches.install_encoder_factory(lambda mime: PrePacked() if mime in video else None)
    aiortc_patches.forward_keyframe_requests()


def prefer_codec(transceiver: RTCRtpTransceiver, codec: str) -> None:
    """Offer only `codec` ("VP8" or "H264") on `transceiver`."""
    mime = f"video/{codec}"
    codecs = [c for c in RTCRtpSender.getCapabilities("video").codecs if c.mimeType == mime]
    if not codecs:
        raise ValueError(f"aiortc cannot send {codec}")
    transceiver.setCodecPreferences(codecs)
