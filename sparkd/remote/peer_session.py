"""One remote peer: its aiortc connection and the three pre-negotiated data channels.

`leader` (id 0) and `haptics` (id 1) unordered without retransmits, `events` (id 2) reliable,
negotiated out of band so no open handshake delays them. A viewer only watches: what it sends
on `leader`, and any event but a heartbeat or (`viewer_estop`) an e-stop, is counted and dropped.
Each session's events share one token bucket (`event_burst`, `event_rate_per_s`): past it an
event is counted and dropped, but never an e-stop that would stop anything.
"""

from __future__ import annotations

import asyncio
import enum
import logging
from collections.abc import Callable

from aiortc import (
    RTCConfiguration,
    RTCDataChannel,
    RTCIceServer,
    RTCIceTransportPolicy,
    RTCPeerConnection,
)

from drivers.wire.channel_events import EStop, Event, Heartbeat, decode_event, encode_event
from drivers.wire.channel_messages import MessageError
from sparkd.remote import aiortc_patches
from sparkd.remote.rate_limit import RateLimit
from sparkd.remote.video_track import CameraTrack
from sparkd.setup.remote_params import RemoteParams
from sparkd.timing.clock import Clock, now_us

log = logging.getLogger(__name__)

LEADER_ID, HAPTICS_ID, EVENTS_ID = 0, 1, 2


class Role(enum.Enum):
    OPERATOR = "operator"
    """Drives the arms: its leader channel feeds the remote leaders."""
    VIEWER = "viewer"
    """Watches: video, haptics and events; nothing it sends moves anything (its e-stop may
    stop the arms)."""


def open_channels(pc: RTCPeerConnection) -> dict[str, RTCDataChannel]:
    """The three channels on `pc`, created the same way on both ends."""
    fast = {"negotiated": True, "ordered": False, "maxRetransmits": 0}
    return {
        "leader": pc.createDataChannel("leader", id=LEADER_ID, **fast),
        "haptics": pc.createDataChannel("haptics", id=HAPTICS_ID, **fast),
        "events": pc.createDataChannel("events", negotiated=True, id=EVENTS_ID),
    }


def idle(channel: RTCDataChannel) -> bool:
    """Nothing we sent waits to go on the wire: the channel is open, its buffer is empty, and
    so is the SCTP association's queue of chunks the congestion window holds back. aiortc moves
    a message out of `bufferedAmount` into that queue before the window lets it go, so after a
    loss on a slow link a sender gated on `bufferedAmount` alone still queues stale samples.
    (The queue is private to aiortc; without it the check is `bufferedAmount` only.)"""
    if channel.readyState != "open" or channel.bufferedAmount > 0:
        return False
    return aiortc_patches.sctp_queue_empty(channel)


def peer_connection(params: RemoteParams) -> RTCPeerConnection:
    """A connection with the configured ICE servers only (aiortc's default is Google's public
    STUN server, which a LAN without internet waits 5 s for) and the configured transport
    policy."""
    servers = [
        RTCIceServer(urls=s.urls, username=s.username, credential=s.credential)
        for s in params.ice_servers
    ]
    policy = RTCIceTransportPolicy(params.ice_transport_policy)
    return RTCPeerConnection(RTCConfiguration(iceServers=servers, iceTransportPolicy=policy))


class PeerSession:
    """The robot's end of one peer's connection."""

    def __init__(
        self,
        role: Role,
        params: RemoteParams,
        clock: Clock,
        on_leader: Callable[[bytes | str], None],
        on_event: Callable[[PeerSession, Event], None],
        on_bad_event: Callable[[], None] = lambda: None,
        on_over_limit: Callable[[], None] = lambda: None,
        estop_held: Callable[[], bool] = lambda: False,
    ) -> None:
        """`clock`: the daemon's, for when the peer was last heard, the heartbeat answers and
        the rate limit; `on_bad_event`, `on_over_limit`: count a malformed event and one past
        the rate limit (the server keeps the counts past the session); `estop_held`: every arm
        is held by an e-stop already, so another would change nothing."""
        self.role = role
        self.clock = clock
        self.viewer_estop = params.viewer_estop
        self.pc = peer_connection(params)
        self.channels = open_channels(self.pc)
        self.refused_control = 0
        """Messages a viewer sent on `leader`, and events other than heartbeats and the e-stops
        it may send: dropped."""
        self.over_limit = 0
        """Events past this session's rate limit: dropped."""
        self.last_heartbeat_us: int | None = None
        self.video: dict[str, CameraTrack] = {}
        """The camera tracks this peer receives, by camera, in its offer's video sections'
        order (none if it asked for no video)."""
        self.closed = False
        self.connected = asyncio.Event()
        """Set once the connection is up (ICE and DTLS)."""
        self._on_event = on_event
        self._on_leader = on_leader
        self._on_bad_event = on_bad_event
        self._on_over_limit = on_over_limit
        self._estop_held = estop_held
        self._events = RateLimit(clock, params.event_rate_per_s, params.event_burst)
        self._log_lines = RateLimit(clock, 1.0, 1)
        """At most one line a second about what this peer sent that was dropped."""
        self.heard_s = clock.now()
        """When this peer last sent anything (`clock.now()`) [s]."""
        leader = self.channels["leader"]
        if role is Role.OPERATOR:
            leader.on("message", self._leader)
        else:
            leader.on("message", self._refuse)
        self.channels["events"].on("message", self._event)

        @self.pc.on("connectionstatechange")
        async def _state() -> None:
            if self.pc.connectionState == "connected":
                self.connected.set()
            if self.pc.connectionState in ("failed", "closed"):
                await self.close()

    def _heard(self) -> None:
        self.heard_s = self.clock.now()

    def _leader(self, data: bytes | str) -> None:
        self._heard()
        self._on_leader(data)

    def silent_s(self) -> float:
        """How long this peer has sent nothing [s]."""
        return self.clock.now() - self.heard_s

    def _refuse(self, _: bytes | str) -> None:
        self._heard()
        self.refused_control += 1

    def _event(self, data: bytes | str) -> None:
        self._heard()
        try:
            event = decode_event(data)
        except MessageError as e:
            self._on_bad_event()
            if self._log_lines.take():
                log.info("%s: dropped an event: %s", self.role.value, e)
            return
        # An e-stop past the limit still goes through unless every arm is held by one already:
        # a limit may drop repeats, never the stop that stops something.
        stops = isinstance(event, EStop) and not self._estop_held()
        if not self._events.take() and not stops:
            self.over_limit += 1
            self._on_over_limit()
            if self._log_lines.take():
                log.info("%s: events past the rate limit dropped: %d so far (%d at once, "
                         "then %g/s)", self.role.value, self.over_limit, self._events.burst,
                         self._events.rate_per_s)  # fmt: skip
            return
        if isinstance(event, Heartbeat):
            self.last_heartbeat_us = event.t_us
            self.send_event(Heartbeat(t_us=now_us(self.clock), echo_us=event.t_us))
        elif self.role is Role.VIEWER and not (isinstance(event, EStop) and self.viewer_estop):
            self._refuse(data)
            return
        self._on_event(self, event)

    def send_event(self, event: Event) -> None:
        """An event to this peer (the channel is reliable; dropped while not open)."""
        channel = self.channels["events"]
        if channel.readyState == "open":
            channel.send(encode_event(event))

    def send_haptics(self, data: bytes) -> bool:
        """Send one haptics message, latest wins: if the previous one still waits to go on the
        wire, `data` takes its place, so a message never queues behind an older one and a busy
        link sends the newest as soon as it can. False when it replaced a waiting message
        (that one is dropped) or the channel is not open.

        Waiting is either aiortc's channel buffer (not yet chunked) or, once chunked, the SCTP
        queue the congestion window holds back (a chunk with its TSN, not yet sent). Whatever
        else waits there, the events channel's say, only delays it. (Both are private to
        aiortc; without them a busy channel skips the message, as `idle` says.)"""
        channel = self.channels["haptics"]
        if channel.readyState != "open":
            return False
        replaced = aiortc_patches.replace_waiting(channel, data)
        if replaced or (replaced is None and not idle(channel)):
            return False
        channel.send(data)
        return True

    async def close(self) -> None:
        if not self.closed:
            self.closed = True
            await self.pc.close()
            for track in self.video.values():
                await track.close()
