"""aiortc's video encoders with the settings teleoperation needs and aiortc has no API for.

A keyframe at least every `keyframe_interval_s`, H.264 at x264's `ultrafast`, and the bitrate
range REMB may move the encoder in; `make` builds one with them (the bitrate range through
`aiortc_patches`, for the whole process: the encoder process's). Why each:
docs/architecture.md, "Remote operation" (Video).
"""

from __future__ import annotations

import fractions

import av

from sparkd.remote import aiortc_patches
from sparkd.setup.remote_params import RemoteParams


class KeyframeClock:
    """Says when the next frame must be a keyframe: `interval_s` of video after the last."""

    def __init__(self, interval_s: float) -> None:
        self.interval_s = interval_s
        self.last = False
        """Whether the last frame asked about was to be a keyframe."""
        self._last_s: float | None = None

    def due(self, frame: av.VideoFrame, forced: bool) -> bool:
        """Whether `frame` is to be a keyframe (`forced`: the peer asked for one)."""
        t = float(frame.pts * frame.time_base)
        self.last = forced or self._last_s is None or t - self._last_s >= self.interval_s
        if self.last:
            self._last_s = t
        return self.last


class _Keyframes:
    """Mixed into an aiortc encoder: every frame's keyframe flag comes from a `KeyframeClock`."""

    def __init__(self, interval_s: float) -> None:
        super().__init__()
        self.keyframes = KeyframeClock(interval_s)

    def encode(self, frame, force_keyframe: bool = False):  # type: ignore[no-untyped-def]
        return super().encode(frame, self.keyframes.due(frame, force_keyframe))  # type: ignore[misc]


class Vp8Encoder(_Keyframes, aiortc_patches.Vp8Encoder):
    """aiortc's VP8 with a keyframe every `interval_s`."""


class H264Encoder(_Keyframes, aiortc_patches.H264EncoderOwnCodec):
    """aiortc's H.264 (Baseline, zerolatency) at the ultrafast preset, with a keyframe every
    `interval_s`."""

    def open_codec(self, width: int, height: int, bitrate: int) -> av.VideoCodecContext:
        codec = av.CodecContext.create("libx264", "w")
        codec.width, codec.height, codec.bit_rate = width, height, bitrate
        codec.pix_fmt = "yuv420p"
        # What x264 plans its rate control for.
        rate = fractions.Fraction(aiortc_patches.H264_FRAME_RATE, 1)
        codec.framerate, codec.time_base = rate, 1 / rate
        codec.options = {"preset": "ultrafast", "tune": "zerolatency", "level": "31"}
        codec.profile = "Baseline"
        return codec


def make(codec: str, params: RemoteParams) -> Vp8Encoder | H264Encoder:
    """An encoder of `codec` ("VP8" or "H264") with `params`' keyframe interval; it and every
    other encoder of this process clamp the receiver's bitrate to `params`' range."""
    range_bps = None
    if params.video_bitrate_kbps is not None:
        low, high = (1000 * k for k in params.video_bitrate_kbps)
        range_bps = (low, high, high)  # the encoder starts at the top of the range
    aiortc_patches.set_video_bitrates(range_bps)
    encoders = {"VP8": Vp8Encoder, "H264": H264Encoder}
    return encoders[codec](params.keyframe_interval_s)
