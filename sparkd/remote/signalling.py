"""The robot's web server: the viewer page and `POST /offer` signalling for operator and viewer
peers.

Strangers can neither use nor starve it: each check runs before anything dearer, in the order
docs/protocol.md gives ("Signalling security"), with the tokens, roles and slots it describes.
"""

from __future__ import annotations

import asyncio
import collections
import hmac
import logging
import os
import secrets
import ssl
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import TYPE_CHECKING, Literal
from urllib.parse import quote

from aiohttp import web
from aiortc import RTCSessionDescription
from pydantic import BaseModel, ValidationError

from drivers.base import Camera
from drivers.remote.leader import RemoteLeaders
from drivers.wire.channel_events import Event
from sparkd.remote.peer_session import PeerSession, Role
from sparkd.remote.rate_limit import RateLimit
from sparkd.remote.video_track import CameraTrack, install_senders, prefer_codec
from sparkd.setup.config import ConfigError
from sparkd.setup.hosts import is_wildcard, known_hosts, url_host
from sparkd.setup.remote_params import RemoteParams
from sparkd.timing.clock import Clock

if TYPE_CHECKING:
    from sparkd.setup.config import Setup

log = logging.getLogger(__name__)

VIEWER_DIR = Path(__file__).resolve().parent / "viewer"
PAGE_POLICY = (
    "default-src 'self'; img-src 'self' data:; media-src 'self' blob: mediastream:; "
    "object-src 'none'; base-uri 'none'; frame-ancestors 'none'"
)
"""The Content-Security-Policy of every response: nothing but this server's own assets, ever,
and never inside another page's frame."""
SECURITY_HEADERS = {
    "Content-Security-Policy": PAGE_POLICY,
    "X-Frame-Options": "DENY",
    "X-Content-Type-Options": "nosniff",
}
MAX_OFFER_BYTES = 32 * 1024
"""The largest offer body taken [bytes]. The viewer page's own offer from Chromium 156 (four
video sections and the data channel's, two candidates each) is 22.7 kB: the rest leaves room
for 111 more candidates (docs/protocol.md, "Signalling security")."""
MAX_OFFER_LINES = 1024
"""The most lines an offer's SDP may have (that Chromium offer: 691). aiortc's parser, on the
event loop, takes time in proportion to them (~6 ms for 800 on the 2-core development PC)."""
MAX_OFFER_SECTIONS = 6
"""The most media sections (`m=`) an offer may have: the page's five and one to spare. aiortc
builds a transceiver for each on the event loop (~0.6 ms each on the 2-core development PC)."""
MAX_SECTION_CANDIDATES = 32
"""The most ICE candidates one media section may carry (that Chromium offer: 2). aiortc pairs
each candidate of the bundle's first section with its own on the event loop, in time that grows
faster than their number."""


class Offer(BaseModel):
    sdp: str
    type: Literal["offer"]
    role: Role


def parse_offer(body: bytes) -> Offer:
    """The offer in `body` (JSON); ValidationError if it is not one."""
    return Offer.model_validate_json(body)


def past_caps(sdp: str) -> tuple[int, str] | None:
    """Why an offer's `sdp` is refused before any SDP parser sees it (HTTP status and one
    line), or None: its lines, media sections and each section's candidates, counted as
    aiortc's parser splits them (`str.splitlines`) and only by str methods, in C."""
    lines = sdp.splitlines()
    if len(lines) > MAX_OFFER_LINES:
        return 413, f"an offer's SDP has {len(lines)} lines, at most {MAX_OFFER_LINES} allowed"
    sections = "\n".join(["", *lines]).split("\nm=")[1:]
    if len(sections) > MAX_OFFER_SECTIONS:
        return 400, (f"an offer has {len(sections)} media sections (m=), at most "
                     f"{MAX_OFFER_SECTIONS} allowed")  # fmt: skip
    candidates = max((section.count("\na=candidate:") for section in sections), default=0)
    if candidates > MAX_SECTION_CANDIDATES:
        return 400, (f"an offer's media section has {candidates} candidates, at most "
                     f"{MAX_SECTION_CANDIDATES} allowed")  # fmt: skip
    return None


class ViewerArm(BaseModel):
    """One arm as the virtual leader shows it: its sliders start at the arm's start pose."""

    name: str
    start_q_rad: list[float]
    """Joint angles the arm starts at [rad]. Length 6."""
    q_min_rad: list[float]
    """Lower joint limits [rad]. Length 6."""
    q_max_rad: list[float]
    """Upper joint limits [rad]. Length 6."""


class ViewerConfig(BaseModel):
    """`GET /viewer/config.json`: what the robot drives, and the arms of the bench for the
    page's virtual leader."""

    backend: Literal["sim", "ur"]
    """The robot's arms: simulated, or real UR5e arms. `sparkd operator` drives a real robot
    with an automatic leader only when told the run is unattended."""
    arms: list[ViewerArm]
    """The virtual leader's arms: none on real arms, where the page offers no virtual leader."""

    @classmethod
    def of(cls, setup: Setup, backend: Literal["sim", "ur"] = "sim") -> ViewerConfig:
        """The robot on `backend`; on the simulated bench the arms of `setup`'s scene with the
        robot's joint limits."""
        low = [j.q_min_rad for j in setup.robot.joints]
        high = [j.q_max_rad for j in setup.robot.joints]
        arms = [ViewerArm(name=m.name, start_q_rad=list(m.start_q_rad), q_min_rad=low,
                          q_max_rad=high) for m in setup.scene.arms]  # fmt: skip
        return cls(backend=backend, arms=arms if backend == "sim" else [])


def read_token(path: Path | None) -> str | None:
    """The token in `path` (its first line, stripped), or None without a file. A file that
    group or others may read gets a warning: anyone who reads it may drive."""
    if path is None:
        return None
    try:
        token = path.read_text().strip().splitlines()[0].strip()
        mode = path.stat().st_mode
    except (OSError, IndexError, UnicodeDecodeError):
        raise ConfigError(f"{path}: cannot read a token from it") from None
    if len(token) < 16:
        raise ConfigError(f"{path}: a token needs at least 16 characters")
    if not token.isascii() or not token.isprintable() or " " in token:
        raise ConfigError(f"{path}: a token is printable ASCII without spaces")
    if mode & 0o044:
        log.warning("%s: the token file is readable by group or others (chmod 600 it)", path)
    return token


def write_token(path: Path, token: str) -> None:
    """`token` as the one line of a new file at `path` that only this user may read (0600), in
    place of one an earlier run left; a ConfigError if it cannot be written."""
    try:
        path.unlink(missing_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
        with os.fdopen(fd, "w", encoding="ascii") as file:
            file.write(token + "\n")
    except OSError as e:
        raise ConfigError(f"{path}: cannot write the token: {e.strerror}") from None


class Signalling:
    """Serves the viewer page and `POST /offer`, and keeps the peer sessions; the operator's
    leader channel feeds `leaders`."""

    def __init__(
        self,
        params: RemoteParams,
        clock: Clock,
        leaders: RemoteLeaders,
        on_event: Callable[[PeerSession, Event], None] = lambda session, event: None,
        cameras: dict[str, Camera] | None = None,
        viewer: ViewerConfig | None = None,
    ) -> None:
        """`clock`: the daemon's (peers' silence, heartbeats, the rate limit); `on_event`:
        what to do with each peer's accepted events (heartbeats, e-stops);
        `cameras`: the videos a peer may ask for, one per video section of its offer, in this
        order (the first the main view); `viewer`: the robot's backend and the arms the page's
        virtual leader offers (without it the page offers none, and an operator bridge takes
        the robot for real arms). A ConfigError if a token file
        is unreadable or both hold the same token."""
        self.params = params
        self.clock = clock
        self.leaders = leaders
        self.on_event = on_event
        self.cameras = cameras or {}
        self.viewer = viewer
        files = {Role.OPERATOR: params.operator_token_file, Role.VIEWER: params.viewer_token_file}
        read = {role: read_token(path) for role, path in files.items()}
        if read[Role.OPERATOR] is not None and read[Role.OPERATOR] == read[Role.VIEWER]:
            raise ConfigError(
                f"[remote] operator_token_file {files[Role.OPERATOR]} and viewer_token_file "
                f"{files[Role.VIEWER]} hold the same token: every viewer could drive"
            )
        self.generated = {role for role, token in read.items() if token is None}
        """The roles whose token this server made (no file): `save_generated` writes them."""
        self.tokens: dict[Role, str] = {
            role: token or secrets.token_urlsafe(32) for role, token in read.items()
        }
        """Each role's bearer token."""
        self.port = params.port
        """The port served; the one taken once started on port 0."""
        self.sessions: set[PeerSession] = set()
        self.operator: PeerSession | None = None
        self.operator_changes = 0
        """Operators replaced by a new one (takeover, or silent): each stopped every arm."""
        self.refused: collections.Counter[int] = collections.Counter()
        """Requests refused, by HTTP status (offers, and any path under an unknown Host)."""
        self.unconnected = 0
        """Sessions closed because they did not connect within `connect_timeout_s`."""
        self.bad_events = 0
        """Malformed events from any peer, dropped."""
        self.events_over_limit = 0
        """Events from any peer past its session's rate limit, dropped."""
        self._hosts: frozenset[str] = frozenset()
        self._rate = RateLimit(clock, params.offer_rate_per_s, params.offer_burst)
        self._deadlines: set[asyncio.Task[None]] = set()
        self.app = web.Application(client_max_size=MAX_OFFER_BYTES, middlewares=[self._host])
        self.app.on_response_prepare.append(self._secure)
        self.app.router.add_post("/offer", self.offer)
        self.app.router.add_get("/", self.page)
        self.app.router.add_get("/viewer/config.json", self.viewer_config)
        self.app.router.add_static("/viewer/", VIEWER_DIR)
        self._runner: web.AppRunner | None = None
        self._answering = asyncio.Lock()
        self.listening = asyncio.Event()
        """Set while the server listens."""

    @property
    def scheme(self) -> str:
        """`https` with a certificate, else `http` (loopback, or `allow_plain_http`)."""
        return "https" if self.params.tls_cert_file else "http"

    @property
    def url(self) -> str:
        """The server's base URL (for a wildcard bind, at the first of `allowed_hosts`)."""
        host = self.params.allowed_hosts[0] if is_wildcard(self.params.host) else self.params.host
        return f"{self.scheme}://{url_host(host)}:{self.port}"

    def page_url(self, role: Role) -> str:
        """The viewer page's URL with `role`'s token in its fragment (which a browser never
        sends anywhere; the page takes it out of the address bar once read)."""
        fragment = f"token={quote(self.tokens[role], safe='')}"
        if role is Role.OPERATOR:
            fragment += "&role=operator"
        return f"{self.url}/#{fragment}"

    @property
    def invitation(self) -> str:
        """What `sparkd run` prints on a terminal: the page's URL with each token this server
        made (as notebook servers do). A token from a file is its owner's to hand out: never
        printed."""
        if Role.VIEWER in self.generated:
            text = self.page_url(Role.VIEWER)
        else:
            text = f"{self.url}/ (the token of viewer_token_file)"
        if Role.OPERATOR in self.generated:
            text += f"; to drive: {self.page_url(Role.OPERATOR)}"
        return text

    def save_generated(self, folder: Path) -> dict[Role, Path]:
        """Each token this server made into `folder`/ROLE.token (0600; `folder` private: the
        daemon's runtime directory), where its owner takes it (`sparkd operator --token-file`
        reads it) rather than from a log. The files by role."""
        files = {role: folder / f"{role.value}.token" for role in Role if role in self.generated}
        for role, path in files.items():
            write_token(path, self.tokens[role])
        return files

    def directions(self, files: dict[Role, Path]) -> str:
        """What `sparkd run` prints where its output may be kept (the journal, a file): the
        page's URL and where each token is (`files`, from `save_generated`, or the setting's
        file), never a token."""

        def where(role: Role) -> str:
            return str(files[role]) if role in files else f"{role.value}_token_file"

        return (
            f"{self.url}/#token=TOKEN with the viewer's token (in {where(Role.VIEWER)}); "
            f"to drive, the operator's (in {where(Role.OPERATOR)}) and &role=operator"
        )

    @property
    def serving(self) -> bool:
        """The server is listening."""
        return self.listening.is_set()

    async def start(self) -> None:
        install_senders()
        context = None
        if self.params.tls_cert_file is not None:
            context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
            try:
                context.load_cert_chain(self.params.tls_cert_file, self.params.tls_key_file)
            except (OSError, ssl.SSLError) as e:
                raise ConfigError(f"[remote] tls_cert_file/tls_key_file: {e}") from None
        runner = web.AppRunner(self.app, access_log=None)
        await runner.setup()
        site = web.TCPSite(runner, self.params.host, self.port, ssl_context=context)
        try:
            await site.start()
        except OSError as e:
            await runner.cleanup()
            where = f"{self.params.host}:{self.port}"
            raise ConfigError(f"[remote] host/port: cannot listen on {where}: {e}") from None
        self._runner = runner
        self.port = runner.addresses[0][1]  # a restart binds the same port again
        default_port = 443 if self.params.tls_cert_file is not None else 80
        self._hosts = known_hosts(self.params.host, self.params.allowed_hosts, self.port,
                                  default_port)  # fmt: skip
        self.listening.set()

    async def close(self) -> None:
        for task in list(self._deadlines):
            task.cancel()
        for session in list(self.sessions):
            await session.close()
        self.listening.clear()
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None

    @web.middleware
    async def _host(
        self, request: web.Request, handler: Callable[[web.Request], Awaitable[web.StreamResponse]]
    ) -> web.StreamResponse:
        """Only requests addressed to one of this server's names: a page whose DNS name was
        rebound to the robot's address sends its own name."""
        host = request.headers.get("Host", "")
        if host.lower() not in self._hosts:
            return self._refuse(403, f"unknown Host {host[:100]!r} (see [remote] allowed_hosts)")
        return await handler(request)

    async def _secure(self, _: web.Request, response: web.StreamResponse) -> None:
        """The security headers on every response, the page's assets and errors included."""
        response.headers.update(SECURITY_HEADERS)

    async def page(self, _: web.Request) -> web.FileResponse:
        return web.FileResponse(VIEWER_DIR / "index.html")

    async def viewer_config(self, _: web.Request) -> web.Response:
        """What the page and the operator bridge need of this robot: its backend (absent unless
        the daemon gave it), the virtual leader's arms (none unless the daemon gave them) and
        whether a viewer's e-stop is honoured (the page shows the button)."""
        viewer = {"arms": []} if self.viewer is None else self.viewer.model_dump()
        return web.json_response({**viewer, "viewer_estop": self.params.viewer_estop})

    def _bad_event(self) -> None:
        self.bad_events += 1

    def _over_limit(self) -> None:
        self.events_over_limit += 1

    def _refuse(self, status: int, reason: str) -> web.Response:
        self.refused[status] += 1
        log.info("request refused (%d): %s", status, reason)
        return web.json_response({"error": reason}, status=status)

    def _granted(self, request: web.Request) -> set[Role]:
        """The roles the request's bearer token allows: none without a well-formed
        `Authorization: Bearer <token>` holding one of the tokens."""
        scheme, _, given = request.headers.get("Authorization", "").partition(" ")
        given = given.strip()
        if scheme.lower() != "bearer" or not given.isascii() or not given.isprintable():
            return set()
        # Compared in constant time, and every token each time: the answer's timing tells
        # nothing about either.
        matches = {role: hmac.compare_digest(given.encode(), token.encode())
                   for role, token in self.tokens.items()}  # fmt: skip
        if matches[Role.OPERATOR]:
            return {Role.OPERATOR, Role.VIEWER}
        return {Role.VIEWER} if matches[Role.VIEWER] else set()

    async def offer(self, request: web.Request) -> web.Response:
        if not self._rate.take(request.remote or ""):
            return self._refuse(429, "too many offers from this address: try again shortly")
        origin = request.headers.get("Origin")
        own = f"{self.scheme}://{request.headers['Host']}"  # the Host is one of ours by now
        if origin is not None and origin.lower() != own.lower():
            return self._refuse(403, f"an offer from another site's page ({origin[:100]!r})")
        if request.content_type != "application/json":
            return self._refuse(415, "an offer is application/json")
        granted = self._granted(request)
        if not granted:
            return self._refuse(401, "no valid token (Authorization: Bearer <token>)")
        if request.content_length is not None and request.content_length > MAX_OFFER_BYTES:
            return self._refuse(413, f"an offer has at most {MAX_OFFER_BYTES} bytes")
        try:
            body = await request.read()  # at most client_max_size, also without a length
        except web.HTTPRequestEntityTooLarge:
            return self._refuse(413, f"an offer has at most {MAX_OFFER_BYTES} bytes")
        try:
            offer = parse_offer(body)
        except ValidationError as e:
            return self._refuse(400, f"not an offer: {e.errors()[0]['msg']}")
        refusal = past_caps(offer.sdp)
        if refusal is not None:
            return self._refuse(*refusal)
        if "\nm=application " not in offer.sdp:
            return self._refuse(400, "the offer has no data channel section (m=application)")
        if offer.role not in granted:
            return self._refuse(401, f"no valid {offer.role.value} token")
        # One offer at a time: answering awaits ICE gathering, and two operators answered
        # side by side would both pass the one-operator check and both drive the arms.
        async with self._answering:
            return await self._answer(offer)

    async def _answer(self, offer: Offer) -> web.Response:
        if offer.role is Role.OPERATOR and self.operator is not None:
            silent = self.operator.silent_s() > self.params.operator_silence_s
            if not (self.params.takeover or silent):
                return self._refuse(409, "another operator is connected")
            if silent:
                log.warning("the operator was silent for %.1f s: a new one takes over",
                            self.operator.silent_s())  # fmt: skip
            await self._drop(self.operator)
            # The new operator's pedal may be down already: every arm stops, and engages
            # only on its release and a new press (the e-stop latch), never mid-motion.
            self.leaders.estop()
            self.operator_changes += 1
        self.sessions = {s for s in self.sessions if not s.closed}
        viewers = sum(s.role is Role.VIEWER for s in self.sessions)
        if offer.role is Role.VIEWER and viewers >= self.params.max_sessions - 1:
            return self._refuse(503, "too many sessions (the last slot is the operator's)")
        session = PeerSession(
            offer.role,
            self.params,
            self.clock,
            self.leaders.receive,
            self.on_event,
            self._bad_event,
            self._over_limit,
            lambda: self.leaders.held,
        )
        try:
            self._add_video(session, offer.sdp)
            await session.pc.setRemoteDescription(RTCSessionDescription(offer.sdp, "offer"))
            await session.pc.setLocalDescription(await session.pc.createAnswer())
        except Exception as e:  # aiortc's SDP parser raises assorted errors on garbage
            await session.close()
            return self._refuse(400, f"bad SDP: {type(e).__name__}: {e}")
        self.sessions.add(session)
        if offer.role is Role.OPERATOR:
            self.leaders.restart()
            self.operator = session
            session.pc.on("connectionstatechange", lambda: self._forget(session))
        deadline = asyncio.create_task(self._connect_or_drop(session))
        self._deadlines.add(deadline)
        deadline.add_done_callback(self._deadlines.discard)
        answer = session.pc.localDescription
        # The cameras in the answer's video sections' order: the page labels its views by it.
        return web.json_response({"sdp": answer.sdp, "type": answer.type,
                                  "cameras": list(session.video)})  # fmt: skip

    async def _connect_or_drop(self, session: PeerSession) -> None:
        """Close `session` unless it connects within `connect_timeout_s`: an answered offer
        nobody completes would otherwise hold its slot until aiortc gives up on it."""
        try:
            await asyncio.wait_for(session.connected.wait(), self.params.connect_timeout_s)
        except TimeoutError:
            if session.closed:  # it failed by itself meanwhile
                return
            log.info("a %s peer did not connect within %.1f s: closed", session.role.value,
                     self.params.connect_timeout_s)  # fmt: skip
            self.unconnected += 1
            await self._drop(session)

    async def _drop(self, session: PeerSession) -> None:
        await session.close()
        self.sessions.discard(session)
        if self.operator is session:
            self.operator = None

    def _add_video(self, session: PeerSession, sdp: str) -> None:
        """A camera's track for each video section of the peer's offer, the cameras in order
        (sections beyond them stay inactive). Each transceiver exists before the offer is
        applied, which takes them for its video sections in order and keeps only the preferred
        codec (aiortc negotiates codecs while applying the offer)."""
        sections = sdp.count("\nm=video ")
        for name, camera in list(self.cameras.items())[:sections]:
            track = session.video[name] = CameraTrack(camera, self.params)
            transceiver = session.pc.addTransceiver(track, direction="sendonly")
            prefer_codec(transceiver, self.params.codec)

    def _forget(self, session: PeerSession) -> None:
        if session.pc.connectionState in ("failed", "closed") and self.operator is session:
            self.operator = None
