"""Every reach of sparkd into aiortc's internals, for what aiortc has no API for: the SCTP
queues behind a data channel (latest-wins sends), its video encoders' factory, bitrate range
and x264 context, and a peer's keyframe requests. These are the only such reaches in sparkd;
`tests/test_aiortc_patches.py` checks each against the pinned aiortc (`ALLOWED_AIORTC`), so a
new release fails there first rather than misbehaving quietly.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable, Iterator

import av
from aiortc import RTCDataChannel, RTCRtpSender, rtcrtpsender
from aiortc.codecs import get_encoder, h264, vpx
from aiortc.codecs.base import Encoder
from aiortc.rtcrtpparameters import RTCRtpCodecParameters

log = logging.getLogger(__name__)

ALLOWED_AIORTC = "1.17"
"""The aiortc release these reaches are checked against (pyproject.toml pins it)."""

OUTBOUND_QUEUE = "_outbound_queue"
"""RTCSctpTransport's chunks the congestion window holds back (each with its TSN)."""
CHANNEL_QUEUE = "_data_channel_queue"
"""RTCSctpTransport's messages not yet chunked: (channel, protocol, data) each."""
_WHOLE_MESSAGE = 0b11
"""A DATA chunk's B and E flags: the chunk is a whole message, not a fragment."""

_UNKNOWN = object()


@functools.cache
def _warn_once(text: str) -> None:
    log.warning(text)


def sctp_queue_empty(channel: RTCDataChannel) -> bool:
    """No chunk waits in `channel`'s SCTP association for the congestion window (of any
    stream). True when aiortc has no such queue (warned once): the caller then goes by
    `bufferedAmount` alone."""
    queue = getattr(channel.transport, OUTBOUND_QUEUE, _UNKNOWN)
    if queue is _UNKNOWN:
        _warn_once(f"aiortc has no SCTP {OUTBOUND_QUEUE}: senders gate on bufferedAmount only")
        return True
    return not queue


def replace_waiting(channel: RTCDataChannel, data: bytes) -> bool | None:
    """Put `data` in place of a message of `channel`'s that still waits to go on the wire:
    a whole-message chunk in the SCTP queue (not yet sent), or a message in the transport's
    buffer (not yet chunked, counted in `bufferedAmount`). True if one was replaced, False if
    none of `channel`'s waits, None if aiortc has no such buffer (nothing to tell by)."""
    sctp = channel.transport
    for chunk in getattr(sctp, OUTBOUND_QUEUE, ()):
        if chunk.stream_id == channel.id and chunk.flags & _WHOLE_MESSAGE == _WHOLE_MESSAGE:
            chunk.user_data, chunk._book_size = data, len(data)
            return True
    buffer = getattr(sctp, CHANNEL_QUEUE, None)
    if buffer is None:
        return None
    for k, (owner, protocol, waiting) in enumerate(buffer):
        if owner is channel:
            buffer[k] = (owner, protocol, data)
            channel._addBufferedAmount(len(data) - len(waiting))
            return True
    return False


VIDEO_BITRATES = {m: (m.MIN_BITRATE, m.MAX_BITRATE, m.DEFAULT_BITRATE) for m in (vpx, h264)}
"""aiortc's own VP8 and H.264 ranges (lowest, highest, start) [bit/s], as imported."""


def set_video_bitrates(range_bps: tuple[int, int, int] | None) -> None:
    """The (lowest, highest, start) bitrate [bit/s] aiortc's VP8 and H.264 encoders clamp the
    receiver's REMB to (module constants, global to the process); None: aiortc's own."""
    for module, own in VIDEO_BITRATES.items():
        low, high, start = own if range_bps is None else range_bps
        module.MIN_BITRATE, module.MAX_BITRATE, module.DEFAULT_BITRATE = low, high, start


def install_encoder_factory(make: Callable[[str], Encoder | None]) -> None:
    """Every video sender of this process gets its encoder from `make` (given the codec's
    lower-case MIME type), or aiortc's own where `make` returns None. aiortc's senders build
    encoders through the `get_encoder` their module imported, so that name is swapped."""

    def encoder(codec: RTCRtpCodecParameters) -> Encoder:
        made = make(codec.mimeType.lower())
        return made if made is not None else get_encoder(codec)

    rtcrtpsender.get_encoder = encoder


def forward_keyframe_requests() -> None:
    """A peer's keyframe request (PLI or FIR) also reaches its sender's track, as the track's
    `request_keyframe()` where it has one: aiortc tells only the encoder it runs itself, which
    a track of encoded frames has none of. Installed once per process."""
    own = RTCRtpSender._send_keyframe
    if getattr(own, "forwards", False):
        return

    def send_keyframe(sender: RTCRtpSender) -> None:
        own(sender)
        request = getattr(sender.track, "request_keyframe", None)
        if request is not None:
            request()

    send_keyframe.forwards = True  # type: ignore[attr-defined]
    RTCRtpSender._send_keyframe = send_keyframe  # type: ignore[method-assign]


Vp8Encoder = vpx.Vp8Encoder
"""aiortc's VP8 encoder, to subclass."""
H264_FRAME_RATE = h264.MAX_FRAME_RATE
"""The frame rate aiortc's H.264 encoder plans x264's rate control for [1/s]."""


class H264EncoderOwnCodec(h264.H264Encoder):
    """aiortc's H.264 encoder with the x264 context `open_codec` makes: opened whenever aiortc
    would open its own (a new size, or a bitrate 10 % off), so the base class then finds one
    that fits and uses it (aiortc has no option for x264's settings)."""

    def open_codec(self, width: int, height: int, bitrate: int) -> av.VideoCodecContext:
        raise NotImplementedError

    def _encode_frame(self, frame: av.VideoFrame, force_keyframe: bool) -> Iterator[bytes]:
        codec = self.codec
        if codec is None or (
            (frame.width, frame.height) != (codec.width, codec.height)
            or abs(self.target_bitrate - codec.bit_rate) > 0.1 * codec.bit_rate
        ):
            self.reset()
            self.codec = self.open_codec(frame.width, frame.height, self.target_bitrate)
        return super()._encode_frame(frame, force_keyframe)
