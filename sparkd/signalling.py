"""The robot's web server: the viewer page and `POST /offer` signalling for operator and viewer
peers.

`GET /` is the viewer page (`sparkd/viewer/`, every asset local: the robot may have no internet)
and `GET /viewer/config.json` what its virtual leader needs of each arm, when the daemon gave it.

An offer is JSON `{"sdp": …, "type": "offer", "role": "operator" | "viewer"}` with
`Authorization: Bearer <token>`. The operator token may also watch; the viewer token only
watches. Without token files (allowed on a loopback bind only) anyone who can reach the port
may take either role. One operator at a time: a second is refused with 409 unless `takeover` is
set, or the first has been silent for `operator_silence_s` (its link died without closing), in
which case it replaces the first. A malformed request or SDP is answered 400 and counted,
and nothing else changes. The answer carries the server's ICE candidates (aiortc gathers them
before answering; there is no trickle ICE).
"""

from __future__ import annotations

import asyncio
import collections
import hmac
import logging
import ssl
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from aiohttp import web
from aiortc import RTCSessionDescription
from pydantic import BaseModel, ValidationError

from drivers.base import Camera
from drivers.channel_events import Event
from drivers.remote_leader import RemoteLeaders
from sparkd import video_encoders
from sparkd.config import ConfigError
from sparkd.peer_session import PeerSession, Role
from sparkd.remote_params import RemoteParams
from sparkd.video_track import CameraTrack, prefer_codec

if TYPE_CHECKING:
    from sparkd.config import Setup

log = logging.getLogger(__name__)

VIEWER_DIR = Path(__file__).resolve().parent / "viewer"
PAGE_POLICY = (
    "default-src 'self'; img-src 'self' data:; media-src 'self' blob: mediastream:; "
    "object-src 'none'; base-uri 'none'; frame-ancestors 'none'"
)
"""The page's Content-Security-Policy: nothing but this server's own assets, ever."""


class Offer(BaseModel):
    sdp: str
    type: Literal["offer"]
    role: Role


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
    """`GET /viewer/config.json`: the arms of the bench, for the page's virtual leader."""

    arms: list[ViewerArm]

    @classmethod
    def of(cls, setup: Setup) -> ViewerConfig:
        """The arms of `setup`'s scene with the robot's joint limits."""
        low = [j.q_min_rad for j in setup.robot.joints]
        high = [j.q_max_rad for j in setup.robot.joints]
        arms = [ViewerArm(name=m.name, start_q_rad=list(m.start_q_rad), q_min_rad=low,
                          q_max_rad=high) for m in setup.scene.arms]  # fmt: skip
        return cls(arms=arms)


def read_token(path: Path | None) -> str | None:
    """The token in `path` (its first line, stripped), or None without a file."""
    if path is None:
        return None
    try:
        token = path.read_text().strip().splitlines()[0].strip()
    except (OSError, IndexError):
        raise ConfigError(f"{path}: cannot read a token from it") from None
    if len(token) < 16:
        raise ConfigError(f"{path}: a token needs at least 16 characters")
    return token


class Signalling:
    """Serves the viewer page and `POST /offer`, and keeps the peer sessions; the operator's
    leader channel feeds `leaders`."""

    def __init__(
        self,
        params: RemoteParams,
        leaders: RemoteLeaders,
        on_event: Callable[[PeerSession, Event], None] = lambda session, event: None,
        camera: Camera | None = None,
        viewer: ViewerConfig | None = None,
    ) -> None:
        """`on_event`: what to do with each peer's accepted events (heartbeats, an operator's
        e-stop); `camera`: the video every peer that asks for it gets; `viewer`: the arms the
        page's virtual leader offers (without it the page offers none)."""
        self.params = params
        self.leaders = leaders
        self.on_event = on_event
        self.camera = camera
        self.viewer = viewer
        self.tokens = {
            Role.OPERATOR: read_token(params.operator_token_file),
            Role.VIEWER: read_token(params.viewer_token_file),
        }
        self.sessions: set[PeerSession] = set()
        self.operator: PeerSession | None = None
        self.refused: collections.Counter[int] = collections.Counter()
        """Offers refused, by HTTP status."""
        self.bad_events = 0
        """Malformed events from any peer, dropped."""
        self.app = web.Application()
        self.app.router.add_post("/offer", self.offer)
        self.app.router.add_get("/", self.page)
        self.app.router.add_get("/viewer/config.json", self.viewer_config)
        self.app.router.add_static("/viewer/", VIEWER_DIR)
        self._runner: web.AppRunner | None = None
        self._answering = asyncio.Lock()
        self.listening = asyncio.Event()
        """Set while the server listens."""

    @property
    def url(self) -> str:
        scheme = "https" if self.params.tls_cert_file else "http"
        return f"{scheme}://{self.params.host}:{self.params.port}"

    @property
    def serving(self) -> bool:
        """The server is listening."""
        return self.listening.is_set()

    async def start(self) -> None:
        video_encoders.install(self.params)
        context = None
        if self.params.tls_cert_file is not None:
            context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
            try:
                context.load_cert_chain(self.params.tls_cert_file, self.params.tls_key_file)
            except (OSError, ssl.SSLError) as e:
                raise ConfigError(f"[remote] tls_cert_file/tls_key_file: {e}") from None
        runner = web.AppRunner(self.app, access_log=None)
        await runner.setup()
        site = web.TCPSite(runner, self.params.host, self.params.port, ssl_context=context)
        try:
            await site.start()
        except OSError as e:
            await runner.cleanup()
            where = f"{self.params.host}:{self.params.port}"
            raise ConfigError(f"[remote] host/port: cannot listen on {where}: {e}") from None
        self._runner = runner
        self.listening.set()

    async def close(self) -> None:
        for session in list(self.sessions):
            await session.close()
        self.listening.clear()
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None

    async def page(self, _: web.Request) -> web.FileResponse:
        return web.FileResponse(
            VIEWER_DIR / "index.html", headers={"Content-Security-Policy": PAGE_POLICY}
        )

    async def viewer_config(self, _: web.Request) -> web.Response:
        """The virtual leader's arms; 404 when the daemon gave none (no sliders then)."""
        if self.viewer is None:
            return web.json_response({"error": "no virtual leader on this robot"}, status=404)
        return web.json_response(self.viewer.model_dump())

    def _bad_event(self) -> None:
        self.bad_events += 1

    def _refuse(self, status: int, reason: str) -> web.Response:
        self.refused[status] += 1
        log.info("offer refused (%d): %s", status, reason)
        return web.json_response({"error": reason}, status=status)

    def _authorised(self, request: web.Request, role: Role) -> bool:
        if all(t is None for t in self.tokens.values()):
            return True  # no token files: a loopback bind, checked by RemoteParams
        given = request.headers.get("Authorization", "").removeprefix("Bearer ").strip()
        allowed = [self.tokens[Role.OPERATOR]]
        if role is Role.VIEWER:
            allowed.append(self.tokens[Role.VIEWER])
        return any(t is not None and hmac.compare_digest(given, t) for t in allowed)

    async def offer(self, request: web.Request) -> web.Response:
        try:
            offer = Offer.model_validate_json(await request.read())
        except ValidationError as e:
            return self._refuse(400, f"not an offer: {e.errors()[0]['msg']}")
        if "\nm=application " not in offer.sdp:
            return self._refuse(400, "the offer has no data channel section (m=application)")
        if not self._authorised(request, offer.role):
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
            await self.operator.close()
            self.operator = None
        self.sessions = {s for s in self.sessions if not s.closed}
        if len(self.sessions) >= self.params.max_sessions:
            return self._refuse(503, "too many sessions")
        session = PeerSession(
            offer.role, self.params, self.leaders.receive, self.on_event, self._bad_event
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
        answer = session.pc.localDescription
        return web.json_response({"sdp": answer.sdp, "type": answer.type})

    def _add_video(self, session: PeerSession, sdp: str) -> None:
        """The camera's track for a peer whose offer asks for video. Its transceiver exists
        before the offer is applied, which takes it for the offer's video section and keeps
        only the preferred codec (aiortc negotiates codecs while applying the offer)."""
        if self.camera is None or "\nm=video " not in sdp:
            return
        session.video = CameraTrack(self.camera)
        transceiver = session.pc.addTransceiver(session.video, direction="sendonly")
        prefer_codec(transceiver, self.params.codec)

    def _forget(self, session: PeerSession) -> None:
        if session.pc.connectionState in ("failed", "closed") and self.operator is session:
            self.operator = None
