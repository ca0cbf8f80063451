"""Reading video: whether RTP payloads start a keyframe, and the test pattern's frame number."""

from __future__ import annotations

import numpy as np


def frame_number(image: np.ndarray) -> int:
    """The counter `TestPatternCamera` draws as white squares, one per bit (its square side is
    a twelfth of the picture's height)."""
    size = image.shape[0] // 12
    bits = [image[size // 2, bit * size + size // 2].mean() > 128 for bit in range(16)]
    return sum(1 << i for i, on in enumerate(bits) if on)


def vp8_keyframe(payloads: list[bytes]) -> bool:
    """Whether a frame's RTP payloads start a VP8 keyframe (RFC 7741: the payload descriptor,
    then the VP8 header's P bit, 0 on a keyframe)."""
    p = payloads[0]
    at = 1
    if p[0] & 0x80:  # X: an extension octet
        ext = p[1]
        at = 2
        if ext & 0x80:  # I: a picture ID, 15 bits when its M bit is set
            at += 2 if p[at] & 0x80 else 1
        if ext & 0x40:  # L: TL0PICIDX
            at += 1
        if ext & 0x30:  # T or K: TID / KEYIDX
            at += 1
    assert p[0] & 0x10 and p[0] & 0x07 == 0  # S, partition 0: the frame's first packet
    return p[at] & 0x01 == 0
