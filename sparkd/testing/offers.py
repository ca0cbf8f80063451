"""The viewer page's offer as a browser makes it, and the same grown to the robot's caps: what
the offer tests and the offer storm's bench post to `POST /offer`.

`chromium_viewer_offer.sdp` was recorded from Chromium 156.0.8078.159 (Debian 12) opening the
viewer page served by `sparkd.remote.signalling` on loopback: four recvonly video sections
(`MAX_VIEWS` in `sparkd/remote/viewer/viewer.js`) and the data channel's, two host candidates
in each (the host's one IPv4 and one IPv6 address). Stored with LF line ends; Chromium sends
CRLF.
"""

from __future__ import annotations

import json
from pathlib import Path

from sparkd.remote.signalling import MAX_OFFER_BYTES, MAX_OFFER_LINES, MAX_SECTION_CANDIDATES

RECORDED = Path(__file__).with_name("chromium_viewer_offer.sdp")


def offer_body(sdp: str, role: str = "viewer") -> bytes:
    """The JSON body the viewer page posts for `sdp` as `role`."""
    return json.dumps({"sdp": sdp, "type": "offer", "role": role}).encode()


def chromium_offer() -> str:
    """The recorded offer, with the CRLF line ends Chromium sent it with."""
    return RECORDED.read_text().replace("\n", "\r\n")


def largest_offer() -> str:
    """The recorded offer with more host candidates, one section after another as a PC with
    many addresses (documentation addresses, 192.0.2.0/24) would offer them, as long as its
    body stays within `MAX_OFFER_BYTES` and the candidate and line caps hold: the largest
    offer the robot takes that a browser could make."""
    head, *sections = chromium_offer().split("\r\nm=")
    for k in range(MAX_OFFER_LINES):
        at = k % len(sections)
        first = sections[at].index("a=candidate:")
        candidate = (f"a=candidate:{3000000000 + k} 1 udp 2113937151 192.0.2.{10 + k % 240} "
                     f"{20000 + k} typ host generation 0 network-cost 999\r\n")  # fmt: skip
        grown = [*sections]
        grown[at] = grown[at][:first] + candidate + grown[at][first:]
        sdp = "\r\nm=".join([head, *grown])
        if (grown[at].count("a=candidate:") > MAX_SECTION_CANDIDATES
                or len(offer_body(sdp)) > MAX_OFFER_BYTES
                or len(sdp.splitlines()) > MAX_OFFER_LINES):  # fmt: skip
            break
        sections = grown
    return "\r\nm=".join([head, *sections])
