"""`sparkd operator`: the operator's side of a remote session, beside the SPARK arms and gloves.

It asks the robot what it drives where told to vet it (an automatic leader drives only a
simulated robot unless the run is unattended), dials the robot's `POST /offer` as the operator,
sends the leaders' new samples on `leader` (at most `rate_hz`, only into an idle channel),
drives the gloves from `haptics`, beats on `events`, and reconnects when the robot falls silent
(docs/architecture.md, "Remote operation").
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import ssl
from collections.abc import Callable
from urllib.parse import urlsplit

import aiohttp
import numpy as np
from aiortc import RTCDataChannel
from aiortc.exceptions import InvalidStateError

from drivers.base import Glove, LeaderArm
from drivers.wire.channel_events import (
    Error,
    Event,
    Heartbeat,
    Status,
    TrialStatus,
    decode_event,
    encode_event,
)
from drivers.wire.channel_messages import (
    LeaderArmSample,
    LeaderMessage,
    MessageError,
    SequenceGate,
    decode_haptics,
    encode_leader,
)
from sparkd.remote.peer_client import negotiate
from sparkd.remote.peer_session import idle, open_channels, peer_connection
from sparkd.setup.config import ConfigError
from sparkd.setup.hosts import is_loopback
from sparkd.setup.remote_params import RemoteParams
from sparkd.timing.clock import Clock, now_us
from sparkd.timing.loop import Loop

log = logging.getLogger(__name__)

OFF = np.zeros(6)
MAX_SAMPLE_AGE_S = 0.05
"""A leader sample older than this is not sent (its pose is stale; the robot's own watchdog
takes over). Well above the devices' periods: 1 ms (sparkd's firmware), 33 ms (SPARK's)."""


class LinkState(enum.Enum):
    CONNECTING = "connecting"
    UP = "up"
    DOWN = "down"


class OperatorBridge:
    """Leaders and gloves here, the robot at `url`."""

    def __init__(
        self,
        url: str,
        token: str | None,
        leaders: dict[str, LeaderArm],
        gloves: dict[str, Glove],
        clock: Clock,
        rate_hz: float = 500.0,
        link_timeout_s: float = 1.0,
        backoff_s: tuple[float, float] = (0.5, 5.0),
        params: RemoteParams | None = None,
        vet_robot: Callable[[str], None] | None = None,
    ) -> None:
        """`params`: the operator's `[remote]` table, for its ICE servers, transport policy and
        TLS authority (the robot's own may differ: each end reaches the TURN server its own
        way). `vet_robot`: given what the robot drives before each session ("sim", "ur", or ""
        from a robot that does not say), it may refuse with a ConfigError, which ends `run`.
        A ConfigError for a URL that is not http(s), or plain http off loopback."""
        self.url, self.token = url.rstrip("/"), token
        self.params = params if params is not None else RemoteParams()
        _check_robot_url(self.url, self.params.allow_plain_http)
        # The robot's certificate is always verified on an https URL: the signalling carries
        # the DTLS fingerprints, so it is all that authenticates the robot.
        try:
            self._tls = ssl.create_default_context(cafile=self.params.tls_ca_file)
        except (OSError, ssl.SSLError) as e:
            raise ConfigError(f"[remote] tls_ca_file {self.params.tls_ca_file}: {e}") from None
        self.leaders, self.gloves, self.clock = leaders, gloves, clock
        self.vet_robot = vet_robot
        self.rate_hz, self.link_timeout_s, self.backoff_s = rate_hz, link_timeout_s, backoff_s
        self.state = LinkState.DOWN
        self.sent = 0
        self.skipped = 0
        """Samples left out because the channel still held the previous one."""
        self.haptics_received = 0
        self.bad_messages = 0
        self.connects = 0
        self.last_error = ""
        self.rtt_s: float | None = None
        """The last heartbeat's round trip [s]."""
        self.robot_offset_s: float | None = None
        """The robot's clock minus ours, from the last heartbeat answer [s]."""
        self.haptics_age_s: float | None = None
        """How old the newest haptics message was when it arrived [s]."""
        self.leader_delay_ms: float | None = None
        """How late the robot says our newest sample arrived, over the fastest [ms]."""
        self.arm_modes: dict[str, str] = {}
        self.trial: TrialStatus | None = None
        """The robot's trial in progress, from its status."""
        self.robot_said = ""
        """The robot's last error event (a refused trial request, say)."""
        self._events: RTCDataChannel | None = None
        """The events channel of the session that is up, if any."""
        self._seq = 0
        self._sent_at: dict[str, float] = {}
        """Each arm's newest sample sent (its `host_time_s`)."""
        self._heard_s = 0.0

    async def run(self) -> None:
        """Connect, stay connected, reconnect; until cancelled. Gloves off whenever down."""
        first, longest = self.backoff_s
        backoff = first
        try:
            while True:
                try:
                    await self._session()
                    backoff = first
                except (
                    aiohttp.ClientError, OSError, TimeoutError, ConnectionError, InvalidStateError,
                ) as e:  # fmt: skip
                    self.last_error = f"{type(e).__name__}: {e}"
                    log.warning("robot link: %s; again in %.1f s", self.last_error, backoff)
                self.state = LinkState.DOWN
                self._gloves_off()
                await asyncio.sleep(backoff)
                backoff = min(2 * backoff, longest)
        finally:
            self._gloves_off()

    async def _session(self) -> None:
        self.state = LinkState.CONNECTING
        tls = self._tls if self.url.startswith("https:") else None
        if self.vet_robot is not None:
            self.vet_robot(await self._robot_backend(tls))
        pc = peer_connection(self.params)
        channels = open_channels(pc)
        opened = asyncio.Event()
        channels["leader"].on("open", opened.set)
        gate = SequenceGate()
        channels["haptics"].on("message", lambda data: self._haptics(data, gate))
        channels["events"].on("message", self._event)
        self._events = channels["events"]
        try:
            await negotiate(pc, self.url, "operator", self.token, tls)
            await asyncio.wait_for(opened.wait(), 10.0)
            self.state, self.connects = LinkState.UP, self.connects + 1
            self._heard()
            log.info("robot link up (%s)", self.url)
            await self._stream(channels)
        finally:
            self._events = None
            await pc.close()

    async def _robot_backend(self, tls: ssl.SSLContext | None) -> str:
        """What the robot drives, from its `GET /viewer/config.json`: "sim", "ur", or "" where
        it does not say (an older robot). A robot that does not answer is a ConnectionError,
        tried again like a failed offer."""
        async with aiohttp.ClientSession() as http, http.get(
            self.url + "/viewer/config.json", ssl=tls if tls else True,
            timeout=aiohttp.ClientTimeout(total=10.0),
        ) as reply:  # fmt: skip
            if reply.status != 200:
                raise ConnectionError(f"the robot's viewer config: {reply.status} {reply.reason}")
            try:
                said = (await reply.json()).get("backend")
            except (ValueError, AttributeError, aiohttp.ContentTypeError) as e:
                raise ConnectionError(f"the robot's viewer config is not one: {e}") from e
        return said if isinstance(said, str) else ""

    async def _stream(self, channels: dict) -> None:
        """Send samples and beat until the robot goes quiet."""
        leader, events = channels["leader"], channels["events"]
        beat_every, ticks = max(1, round(self.rate_hz / 2)), 0

        def tick(_: float) -> None:
            nonlocal ticks
            ticks += 1
            self._send(leader)
            if ticks % beat_every == 0 and events.readyState == "open":
                events.send(encode_event(Heartbeat(t_us=now_us(self.clock))))

        loop = asyncio.create_task(Loop("operator", 1.0 / self.rate_hz, tick, self.clock).run())
        try:
            while self.clock.now() - self._heard_s < self.link_timeout_s:
                await asyncio.sleep(self.link_timeout_s / 4)
            raise ConnectionError(f"the robot was silent for {self.link_timeout_s} s")
        finally:
            loop.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await loop

    def _send(self, channel) -> None:
        """The arms' samples that are new since the last send, if any. An arm whose device
        went quiet (unplugged, stuck), or whose newest sample is older than
        `MAX_SAMPLE_AGE_S`, is left out, so on the robot its sample ages and the guard stops
        it: sending an old sample would have it stamped fresh on arrival."""
        arms, taken = {}, {}
        now = self.clock.now()
        for name, arm in self.leaders.items():
            s = arm.latest()
            if s is None or now - s.host_time_s > MAX_SAMPLE_AGE_S:
                continue  # a sample held back by a busy link is a stale pose by now
            if s.host_time_s != self._sent_at.get(name):
                arms[name] = LeaderArmSample(
                    tuple(s.q.tolist()), s.gripper, s.pedal, s.errors,
                    round(s.device_time_s * 1e6) % (1 << 64),
                )  # fmt: skip
                taken[name] = s.host_time_s
        if not arms:
            return
        if not idle(channel):
            self.skipped += 1
            return
        self._seq = (self._seq + 1) % (1 << 32)
        channel.send(encode_leader(LeaderMessage(self._seq, now_us(self.clock), arms)))
        self._sent_at.update(taken)
        self.sent += 1

    def _haptics(self, data: bytes | str, gate: SequenceGate) -> None:
        self._heard()
        try:
            if isinstance(data, str):
                raise MessageError("a text message on a binary channel")
            message = decode_haptics(data)
        except MessageError:
            self.bad_messages += 1
            return
        if not gate.accept(message.seq):
            return
        self.haptics_received += 1
        if self.robot_offset_s is not None:
            self.haptics_age_s = self.clock.now() - (message.sent_us * 1e-6 - self.robot_offset_s)
        for name, arm in message.arms.items():
            glove = self.gloves.get(name)
            if glove is not None:
                glove.set_levels(np.array(arm.levels) / 255.0)

    def _event(self, data: bytes | str) -> None:
        """The robot's events: heartbeat answers give the round trip and the robot's clock,
        status the arms' modes and how late our samples arrive."""
        self._heard()
        try:
            event = decode_event(data)
        except MessageError:
            self.bad_messages += 1
            return
        t_us = now_us(self.clock)
        if isinstance(event, Heartbeat) and event.echo_us is not None:
            rtt_us = t_us - event.echo_us
            self.rtt_s = rtt_us * 1e-6
            self.robot_offset_s = (event.t_us + rtt_us / 2 - t_us) * 1e-6
        elif isinstance(event, Status):
            self.arm_modes = {name: arm.mode for name, arm in event.arms.items()}
            self.leader_delay_ms = event.leader_delay_ms
            self.trial = event.trial
        elif isinstance(event, Error):
            self.robot_said = event.text
            log.warning("the robot: %s", event.text)

    def send_event(self, event: Event) -> bool:
        """`event` to the robot (a trial request, a recover, an e-stop); False while the link
        is down."""
        channel = self._events
        if channel is None or channel.readyState != "open":
            return False
        channel.send(encode_event(event))
        return True

    def status_text(self) -> str:
        """One line for the operator's terminal: the link, its latencies and the arms."""

        def ms(value: float | None, scale: float = 1e3) -> str:
            return "–" if value is None else f"{value * scale:.1f} ms"

        arms = " · ".join(f"{name} {mode}" for name, mode in self.arm_modes.items())
        trial = "no trial"
        if self.trial is not None:
            t = self.trial
            trial = (f"trial {t.task} {t.time_s:.1f} s{' paused' if t.paused else ''}, "
                     f"e-stops {t.estops}")  # fmt: skip
        return (
            f"link {self.state.value} · rtt {ms(self.rtt_s)} · haptics age "
            f"{ms(self.haptics_age_s)} · leader delay {ms(self.leader_delay_ms, 1.0)} · "
            f"{arms or 'no status'} · {trial} · sent {self.sent} (skipped {self.skipped}) · "
            f"connects {self.connects}"
        )

    def _heard(self) -> None:
        self._heard_s = self.clock.now()

    def _gloves_off(self) -> None:
        for glove in self.gloves.values():
            glove.set_levels(OFF)


def _check_robot_url(url: str, allow_plain_http: bool) -> None:
    """A ConfigError unless `url` is an https URL, or an http one to this machine (or
    anywhere, with `allow_plain_http`): over plain HTTP the operator's token is readable by
    anyone on the way, and so is the signalling that authenticates the robot."""
    parts = urlsplit(url)
    try:
        host, _ = parts.hostname, parts.port  # a bad port raises ValueError
    except ValueError:
        host = None
    if parts.scheme not in ("http", "https") or not host:
        raise ConfigError(f"the robot's URL {url!r}: expected http[s]://host:port")
    if parts.scheme == "http" and not is_loopback(host) and not allow_plain_http:
        raise ConfigError(
            f"the robot's URL {url}: plain http:// off this machine sends the operator token in "
            "the clear; use https:// (the robot's tls_cert_file) or set [remote] "
            "allow_plain_http = true"
        )
