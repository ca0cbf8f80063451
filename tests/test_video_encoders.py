"""The encoder settings aiortc has no API for: keyframes on a clock, H.264 at ultrafast, the
bitrate range."""

from __future__ import annotations

import fractions

import numpy as np
from aiortc.codecs import h264, vpx
from av import VideoFrame

from sparkd.remote import aiortc_patches, video_encoders
from sparkd.setup.remote_params import RemoteParams
from tests.support.video import vp8_keyframe


def frames(n: int, fps: float = 30.0):
    rng = np.random.default_rng(0)
    for i in range(n):
        frame = VideoFrame.from_ndarray(rng.integers(0, 255, (480, 640, 3), np.uint8), "rgb24")
        frame.pts, frame.time_base = round(i * 90000 / fps), fractions.Fraction(1, 90000)
        yield frame


def test_a_keyframe_comes_on_the_clock_and_when_a_peer_asks() -> None:
    clock = video_encoders.KeyframeClock(1.0)
    decisions = [clock.due(frame, forced=(i == 40)) for i, frame in enumerate(frames(100))]
    assert [i for i, key in enumerate(decisions) if key] == [0, 30, 40, 70]


def test_h264_runs_x264_at_the_ultrafast_preset_with_its_keyframes() -> None:
    encoder = video_encoders.H264Encoder(1.0)
    packets = [encoder.encode(frame)[0] for frame in frames(65)]
    # x264 writes its settings into the first keyframe; ultrafast is the preset without
    # subpixel refinement (medium has subme=7).
    assert b"subme=0" in b"".join(packets[0])
    idr = [i for i, payloads in enumerate(packets) if IDR in nal_types(payloads)]
    assert idr == [0, 30, 60]


IDR, STAP_A, FU_A = 5, 24, 28


def nal_types(payloads: list[bytes]) -> set[int]:
    """The NAL unit types in H.264 RTP payloads (RFC 6184: single, STAP-A, FU-A)."""
    types = set()
    for p in payloads:
        kind = p[0] & 0x1F
        if kind == FU_A:
            types.add(p[1] & 0x1F)
        elif kind == STAP_A:
            at = 1
            while at + 2 < len(p):
                size = int.from_bytes(p[at : at + 2], "big")
                types.add(p[at + 2] & 0x1F)
                at += 2 + size
        else:
            types.add(kind)
    return types


def scenes(n: int, fps: float = 30.0):
    """A textured scene panning a pixel a frame, with a little sensor noise: what a camera
    shows, which an encoder can fit into the bitrate it is given."""
    rng = np.random.default_rng(1)
    texture = rng.integers(0, 255, (480, 640 + n, 3)).astype(np.float32)
    texture = (texture + np.roll(texture, 1, 0) + np.roll(texture, 1, 1)) / 3
    for i in range(n):
        image = texture[:, i : i + 640] + rng.normal(0, 2, (480, 640, 3))
        frame = VideoFrame.from_ndarray(image.clip(0, 255).astype(np.uint8), "rgb24")
        frame.pts, frame.time_base = round(i * 90000 / fps), fractions.Fraction(1, 90000)
        yield frame


def encoded_bytes(encoder, n: int) -> tuple[list[int], int]:  # type: ignore[no-untyped-def]
    """The keyframes' indices and the bytes of `n` frames of a scene through `encoder`."""
    keys, size = [], 0
    for i, frame in enumerate(scenes(n)):
        payloads, _ = encoder.encode(frame)
        size += sum(map(len, payloads))
        if vp8_keyframe(payloads):
            keys.append(i)
    return keys, size


def test_a_made_vp8_encoder_keys_on_the_clock_and_keeps_the_bitrate_range() -> None:
    try:
        params = RemoteParams(video_bitrate_kbps=(1500, 4000), keyframe_interval_s=1.0)
        low, high = video_encoders.make("VP8", params), video_encoders.make("VP8", params)
        low.target_bitrate, high.target_bitrate = 1, 10**9  # clamped to 1.5 and 4 Mb/s
        low_keys, low_bytes = encoded_bytes(low, 65)
        high_keys, high_bytes = encoded_bytes(high, 65)
    finally:
        aiortc_patches.set_video_bitrates(None)
    assert low_keys == high_keys == [0, 30, 60]
    # Over the 2 s after the first keyframe, each holds its end of the range.
    low_rate, high_rate = (8 * b / (65 / 30) for b in (low_bytes, high_bytes))
    assert low_rate < 2.5e6 < high_rate, (low_rate, high_rate)


def test_made_encoders_have_the_settings_and_the_bitrate_range() -> None:
    try:
        params = RemoteParams(video_bitrate_kbps=(1500, 4000))
        encoder = video_encoders.make("VP8", params)
        assert (vpx.MIN_BITRATE, vpx.MAX_BITRATE, h264.DEFAULT_BITRATE) == (1.5e6, 4e6, 4e6)
        assert isinstance(encoder, video_encoders.Vp8Encoder)
        assert encoder.keyframes.interval_s == 1.0
        assert isinstance(video_encoders.make("H264", params), video_encoders.H264Encoder)
        encoder.target_bitrate = 10_000_000  # a generous REMB is clamped to the range
        assert encoder.target_bitrate == 4_000_000
        # Without a range, aiortc's own comes back.
        video_encoders.make("VP8", RemoteParams())
        assert (vpx.MIN_BITRATE, vpx.MAX_BITRATE, h264.MAX_BITRATE) == (250_000, 1_500_000, 3e6)
    finally:
        aiortc_patches.set_video_bitrates(None)
