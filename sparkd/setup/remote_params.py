"""Settings of the robot's remote side: where the viewer and signalling listen, who may connect,
and which ICE servers the peers use. They sit in the setup's `[remote]` table."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from controllers.bounds import bounded, positive
from sparkd.setup.hosts import HostNames, is_loopback, is_wildcard

Kbps = Annotated[int, bounded(50, 20000, "kbit/s")]
"""A video bit rate: aiortc's encoders work from a few tens of kbit/s to a few Mbit/s."""


class IceServer(BaseModel):
    """One STUN or TURN server (the browser's RTCIceServer)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    urls: list[str] = Field(min_length=1)
    username: str | None = None
    credential: str | None = None


class RemoteParams(BaseModel):
    """The viewer page, `POST /offer` and the peers' network."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    host: str = "127.0.0.1"
    """Address the server binds; loopback by default. Any other needs TLS (or
    `allow_plain_http`), and a wildcard (`0.0.0.0`, `::`) needs `allowed_hosts`."""
    port: Annotated[int, bounded(0, 65535)] = 8080
    """The server's TCP port; 0 takes a free one (the tests), kept across restarts."""
    allowed_hosts: HostNames = []
    """Names or addresses (no port) clients may reach the server by, besides `host` itself and,
    on a loopback bind, `localhost`, `127.0.0.1` and `::1`: a request whose `Host` header is
    none of them, with the port, is refused (403), so a web page on a rebound DNS name cannot
    reach the server through a browser."""
    allow_plain_http: bool = False
    """Allow a bind off loopback without TLS (and, for `sparkd operator`, an `http://` robot
    off loopback): the tokens then cross the network in the clear. Only for a trusted LAN."""
    operator_token_file: Path | None = None
    """A file holding the operator's bearer token (one line, ≥ 16 characters); the operator
    may drive. Without it the daemon makes a random one at start and prints it."""
    viewer_token_file: Path | None = None
    """A file holding the viewers' bearer token; viewers watch (and may e-stop, see
    `viewer_estop`). Without it the daemon makes a random one. It must differ from the
    operator's."""
    viewer_estop: bool = True
    """A viewer's e-stop is honoured (anyone watching may stop the arms; only the operator's
    pedal engages them again). False: only the operator may stop."""
    connect_timeout_s: Annotated[float, positive(300.0, "s")] = 15.0
    """A peer whose connection is not up this long [s] after its offer was answered is
    closed, and its slot freed: half-open offers cannot hold the server's sessions."""
    offer_burst: Annotated[int, bounded(1, 100)] = 10
    """Offers one client address may make at once; more within a short time get 429."""
    offer_rate_per_s: Annotated[float, positive(100.0, "1/s")] = 1.0
    """Offers per second [1/s] each client address gets back after its burst is spent."""
    event_burst: Annotated[int, bounded(1, 1000)] = 20
    """Events (heartbeats, e-stops, requests) one peer may send at once; more within a short
    time are counted and dropped, except an e-stop while any arm is not yet held by one."""
    event_rate_per_s: Annotated[float, positive(1000.0, "1/s")] = 10.0
    """Events per second [1/s] each peer gets back after its burst is spent: five times what
    the page and `sparkd operator` send (a heartbeat every 0.5 s, requests at a person's pace)."""
    takeover: bool = False
    """A second operator replaces the first instead of being refused (409)."""
    operator_silence_s: Annotated[float, positive(10.0, "s")] = 1.0
    """An operator that has sent nothing for this long [s] (its bridge sends samples as its
    devices make them and beats twice a second) is taken for gone, and a new operator replaces
    it: a link that died without closing would otherwise hold the role until aiortc's ~30 s
    consent check."""
    tls_cert_file: Path | None = None
    """The robot's TLS certificate (PEM); with `tls_key_file` the server speaks HTTPS only."""
    tls_key_file: Path | None = None
    tls_ca_file: Path | None = None
    """The operator's side: the authority (or the robot's own self-signed certificate, PEM)
    the robot's certificate must chain to; None trusts the system's authorities."""
    ice_servers: list[IceServer] = []
    """STUN/TURN for the peers; none by default (a LAN, or loopback, needs none). A remote
    leader goes stale after the guard's `leader_timeout_s` like any other."""
    ice_transport_policy: Literal["all", "relay"] = "all"
    """Which candidates the peers may use: `all`, or `relay` = only TURN candidates (every
    packet goes through the TURN server of `ice_servers`, e.g. when the networks between
    operator and robot allow nothing else, or the robot must not reveal its addresses)."""
    max_leader_delay_s: Annotated[float, positive(0.5, "s")] = 0.05
    """A leader message that arrives this much later than the fastest recent one is dropped as
    stale (a backlog after an outage, a packet held in a queue) [s]."""
    codec: Literal["VP8", "H264"] = "VP8"
    """The video codec peers receive."""
    video_bitrate_kbps: tuple[Kbps, Kbps] | None = None
    """The range [kbit/s] the receiver's bandwidth estimate may move the encoder in; None keeps
    aiortc's (VP8 250–1500, H.264 500–3000). The encoder starts at the top of it. A narrow range
    on a steady LAN avoids VP8's encoder restarts (and their keyframe bursts) on every swing."""
    keyframe_interval_s: Annotated[float, positive(60.0, "s")] = 1.0
    """A keyframe at least this often [s], so a lost picture-loss report never freezes the
    video for long (aiortc's VP8 alone makes one every 100 s)."""
    max_sessions: Annotated[int, bounded(2, 64)] = 8
    """Peer connections at once, operator and viewers together; more are refused (503). One
    of them is the operator's: viewers get at most `max_sessions` − 1, so they can never keep
    the operator out."""

    @field_validator("operator_token_file", "viewer_token_file")
    @classmethod
    def _exists(cls, path: Path | None) -> Path | None:
        if path is not None and not path.is_file():
            raise ValueError(f"{path}: no such file (leave the setting out and the daemon "
                             "makes a token at start)")  # fmt: skip
        return path

    @model_validator(mode="after")
    def _safe(self) -> RemoteParams:
        if self.video_bitrate_kbps is not None:
            low, high = self.video_bitrate_kbps
            if low > high:
                raise ValueError(f"video_bitrate_kbps {list(self.video_bitrate_kbps)}: "
                                 f"need low ≤ high, allowed [{low}, 20000] kbit/s")  # fmt: skip
        if (self.tls_cert_file is None) != (self.tls_key_file is None):
            raise ValueError("tls_cert_file and tls_key_file go together")
        if not is_loopback(self.host) and self.tls_cert_file is None and not self.allow_plain_http:
            raise ValueError(
                f"binding {self.host} (not loopback) without TLS would send the tokens in the "
                "clear: set tls_cert_file and tls_key_file, or allow_plain_http = true"
            )
        if is_wildcard(self.host) and not self.allowed_hosts:
            raise ValueError(f"binding {self.host!r} (every address) needs allowed_hosts: the "
                             "names or addresses clients reach the robot by")  # fmt: skip
        turn = any(u.startswith(("turn:", "turns:")) for s in self.ice_servers for u in s.urls)
        if self.ice_transport_policy == "relay" and not turn:
            raise ValueError("ice_transport_policy 'relay' needs a turn: server in ice_servers")
        return self
