"""The client's half of `POST /offer`, for every peer that dials a robot: the operator bridge,
the benchmarks and the tests' peers.

aiortc has no trickle ICE: `setLocalDescription` gathers every candidate, so the offer posted
is complete, and so is the robot's answer.
"""

from __future__ import annotations

import ssl

import aiohttp
from aiortc import RTCPeerConnection, RTCSessionDescription


class OfferRefused(ConnectionError):
    """The robot answered the offer with an HTTP error."""

    def __init__(self, status: int, reason: str) -> None:
        super().__init__(f"the robot refused: {status} {reason}")
        self.status = status


async def negotiate(
    pc: RTCPeerConnection,
    url: str,
    role: str,
    token: str | None,
    tls: ssl.SSLContext | None = None,
    timeout_s: float = 10.0,
) -> dict[str, object]:
    """Offer `pc` to the robot at `url` as `role` and apply its answer, which it returns (with
    `cameras`: the cameras in its video sections' order); OfferRefused if it says no."""
    await pc.setLocalDescription(await pc.createOffer())
    offer = {"sdp": pc.localDescription.sdp, "type": "offer", "role": role}
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    async with aiohttp.ClientSession() as http, http.post(
        url.rstrip("/") + "/offer", json=offer, headers=headers, ssl=tls if tls else True,
        timeout=aiohttp.ClientTimeout(total=timeout_s),
    ) as reply:  # fmt: skip
        if reply.status != 200:
            raise OfferRefused(reply.status, await reply.text())
        try:
            answer = await reply.json()
            description = RTCSessionDescription(answer["sdp"], answer["type"])
            await pc.setRemoteDescription(description)
        except (ValueError, KeyError, TypeError, aiohttp.ContentTypeError) as e:
            raise ConnectionError(f"the robot's answer is not one: {type(e).__name__}: {e}") from e
    return answer
