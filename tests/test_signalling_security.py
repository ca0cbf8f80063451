"""What strangers can do to the robot's server, against the real server on loopback with real
aiortc offers: cross-site and rebound requests, oversized and malformed bodies, bad
`Authorization` headers, floods and half-open sessions are refused cheaply and change nothing;
the tokens and the plain-HTTP rule are checked at start, and the tokens made at start reach
private files and a person's terminal, never a log."""

from __future__ import annotations

import asyncio
import logging
import os
import pty
import signal
import stat
import subprocess
import sys
import urllib.error
import urllib.request
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

import aiohttp
import pytest
from aiortc import RTCPeerConnection, sdp

from drivers.base import LeaderError
from drivers.remote.leader import RemoteLeaders
from drivers.wire.channel_events import EStop, Event, Heartbeat, encode_event
from drivers.wire.channel_messages import LeaderArmSample, LeaderMessage, encode_leader
from sparkd.cli.main import main
from sparkd.remote import signalling as signalling_module
from sparkd.remote.operator_bridge import OperatorBridge
from sparkd.remote.peer_session import PeerSession, Role, open_channels
from sparkd.remote.signalling import (
    MAX_OFFER_BYTES,
    MAX_OFFER_LINES,
    MAX_OFFER_SECTIONS,
    MAX_SECTION_CANDIDATES,
    SECURITY_HEADERS,
    Signalling,
)
from sparkd.setup.config import CONFIGS, ConfigError
from sparkd.setup.remote_params import RemoteParams
from sparkd.testing.offers import chromium_offer, largest_offer, offer_body
from sparkd.timing.clock import RealClock, SimClock
from tests.support.configs import copy_configs
from tests.support.peers import connect, server
from tests.support.ports import free_port
from tests.support.ur import until


async def an_offer(videos: int = 0) -> str:
    """A real aiortc offer with the three channels (and `videos` recvonly video sections), from
    a peer that is gone at once: whoever posts it never completes the connection."""
    pc = RTCPeerConnection()
    open_channels(pc)
    for _ in range(videos):
        pc.addTransceiver("video", direction="recvonly")
    await pc.setLocalDescription(await pc.createOffer())
    offer = pc.localDescription.sdp
    await pc.close()
    return offer


async def post(
    url: str,
    headers: dict[str, str],
    data: bytes | AsyncIterator[bytes],
    local_addr: tuple[str, int] | None = None,
) -> int:
    """POST `data` to `url`'s /offer with exactly `headers` (and what aiohttp adds); the status."""
    connector = aiohttp.TCPConnector(local_addr=local_addr)
    async with aiohttp.ClientSession(connector=connector) as http, http.post(
        url + "/offer", data=data, headers=headers, skip_auto_headers=["Content-Type"]
    ) as reply:  # fmt: skip
        await reply.read()
        return reply.status


def bearer(signalling: Signalling, role: Role = Role.OPERATOR) -> dict[str, str]:
    """The headers of a well-formed offer from `role`."""
    token = signalling.tokens[role]
    return {"Authorization": f"Bearer {token}", "Content-Type": "application/json"}


class Parsers:
    """Spies on the server's two parsers (the offer's JSON, aiortc's SDP): the real ones,
    wrapped to count their calls."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.offers = self.sdps = 0
        parse_offer, parse_sdp = signalling_module.parse_offer, sdp.SessionDescription.parse

        def offers(body: bytes) -> signalling_module.Offer:
            self.offers += 1
            return parse_offer(body)

        def sdps(_: type, text: str) -> sdp.SessionDescription:
            self.sdps += 1
            return parse_sdp(text)

        monkeypatch.setattr(signalling_module, "parse_offer", offers)
        monkeypatch.setattr(sdp.SessionDescription, "parse", classmethod(sdps))


async def test_cross_site_and_rebound_offers_are_refused_before_anything_is_read(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    async with server() as (signalling, _):
        url, body = signalling.url, offer_body(await an_offer(), "operator")
        parsers = Parsers(monkeypatch)  # from here on: the server's parsers only
        host = url.removeprefix("http://")
        good = {**bearer(signalling), "Origin": url}
        # The CSRF / DNS-rebinding offer: another site's page, under its own name, as a
        # "simple" request (text/plain needs no preflight), with no token.
        attack = {"Origin": "http://evil.example", "Host": f"rebind.evil.example:{signalling.port}",
                  "Content-Type": "text/plain"}  # fmt: skip
        assert await post(url, attack, body) == 403
        # Each of its parts alone is refused too.
        assert await post(url, {**good, "Host": f"rebind.evil.example:{signalling.port}"},
                          body) == 403  # fmt: skip
        assert await post(url, {**good, "Origin": "http://evil.example"}, body) == 403
        assert await post(url, {**good, "Content-Type": "text/plain"}, body) == 415
        assert await post(url, {**good, "Authorization": ""}, body) == 401
        # The pages, too, answer only under the server's own names.
        async with aiohttp.ClientSession() as http:
            async with http.get(url + "/", headers={"Host": "rebind.evil.example"}) as r:
                assert r.status == 403
            async with http.get(url + "/", headers={"Host": f"localhost:{signalling.port}"}) as r:
                assert r.status == 200
        assert parsers.offers == parsers.sdps == 0 and not signalling.sessions
        assert signalling.refused == {403: 4, 415: 1, 401: 1}
        # The same offer from the page's own origin is answered.
        assert await post(url, {**good, "Host": host}, body) == 200
        assert parsers.offers == 1 and parsers.sdps > 0 and len(signalling.sessions) == 1


async def test_a_1_mb_offer_is_refused_before_any_parser_runs(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    async with server() as (signalling, _):
        parsers = Parsers(monkeypatch)
        huge = offer_body("v=0\r\n" + "a=x\r\n" * (1 << 18))
        assert len(huge) > 1 << 20
        headers = bearer(signalling)
        # With its length announced, and streamed without one (chunked).
        assert await post(signalling.url, headers, huge) == 413

        async def chunks() -> AsyncIterator[bytes]:
            for at in range(0, len(huge), 1 << 16):
                yield huge[at : at + (1 << 16)]

        assert await post(signalling.url, headers, chunks()) == 413
        assert parsers.offers == parsers.sdps == 0 and signalling.refused == {413: 2}
        # Just under the limit is read and parsed (and refused as the garbage it is).
        filler = offer_body("v=0\r\n")
        near = offer_body("v=0\r\n" + "x" * (MAX_OFFER_BYTES - len(filler) - 10))
        assert len(near) <= MAX_OFFER_BYTES
        assert await post(signalling.url, headers, near) == 400
        assert parsers.offers == 1


@pytest.mark.parametrize(
    "authorization",
    [
        "Bearer t\u00f6ken-with-non-ascii-\u20ac",  # sent as UTF-8 bytes
        "{token}",  # the bare token, no scheme
        "Basic {token}",
        "Bearer",
        "Bearer {token}x",
    ],
)
async def test_a_malformed_or_wrong_authorization_is_401(authorization: str) -> None:
    async with server() as (signalling, _):
        value = authorization.format(token=signalling.tokens[Role.OPERATOR])
        headers = {"Authorization": value, "Content-Type": "application/json"}
        assert await post(signalling.url, headers, offer_body(await an_offer())) == 401
        assert signalling.refused == {401: 1} and not signalling.sessions
        # The scheme's case does not matter (RFC 7235); the token's does.
        headers["Authorization"] = f"bearer {signalling.tokens[Role.OPERATOR]}"
        assert await post(signalling.url, headers, offer_body(await an_offer())) == 200


async def test_an_authorization_of_raw_non_utf8_bytes_is_401() -> None:
    async with server() as (signalling, _):
        reader, writer = await asyncio.open_connection("127.0.0.1", signalling.port)
        writer.write(
            b"POST /offer HTTP/1.1\r\nHost: %s\r\nContent-Type: application/json\r\n"
            b"Authorization: Bearer \xff\xfe\x80-not-a-token\r\nContent-Length: 2\r\n\r\n{}"
            % signalling.url.removeprefix("http://").encode()
        )
        await writer.drain()
        status_line = await reader.readline()
        writer.close()
        await writer.wait_closed()
        assert status_line.startswith(b"HTTP/1.1 401 ") and signalling.refused == {401: 1}


async def test_offers_are_rate_limited_per_address() -> None:
    async with server(offer_burst=2, offer_rate_per_s=0.01) as (signalling, _):
        headers = bearer(signalling)
        statuses = [await post(signalling.url, headers, b"{}") for _ in range(3)]
        assert statuses == [400, 400, 429]
        # Another address has a bucket of its own.
        assert await post(signalling.url, headers, b"{}", ("127.0.0.2", 0)) == 400
        assert signalling.refused == {400: 3, 429: 1}


def with_lines(sdp_text: str, lines: int, end: str = "\r\n") -> str:
    """`sdp_text` grown to `lines` lines by an attribute nobody reads, each ended by `end`."""
    return sdp_text + f"a=x-filler{end}" * (lines - len(sdp_text.splitlines()))


def with_candidates(sdp_text: str, candidates: int) -> str:
    """`sdp_text` with host candidates added to its first media section to make `candidates`
    there."""
    start = sdp_text.index("\r\nm=")
    have = sdp_text.count("a=candidate:", start, sdp_text.index("\r\nm=", start + 1))
    first = sdp_text.index("a=candidate:", start)
    extra = "".join(f"a=candidate:{k} 1 udp 2113937151 192.0.2.{k + 1} 9 typ host\r\n"
                    for k in range(candidates - have))  # fmt: skip
    return sdp_text[:first] + extra + sdp_text[first:]


async def grown(cap: str, count: int) -> str:
    """A browser's or aiortc's offer with `count` of what `cap` limits."""
    if cap == "media-sections":
        return await an_offer(videos=count - 1)
    if cap == "candidates-in-a-section":
        return with_candidates(chromium_offer(), count)
    # Lines ended by a lone CR: aiortc's parser splits them as lines too.
    return with_lines(chromium_offer(), count, "\r" if cap == "lines-ended-by-cr" else "\r\n")


async def test_the_browsers_offer_and_the_largest_one_like_it_are_answered() -> None:
    async with server() as (signalling, _):
        viewer = bearer(signalling, Role.VIEWER)
        for sdp_text in (chromium_offer(), largest_offer()):
            assert await post(signalling.url, viewer, offer_body(sdp_text)) == 200
        assert len(offer_body(largest_offer())) > MAX_OFFER_BYTES - 200
        assert len(signalling.sessions) == 2 and not signalling.refused


@pytest.mark.parametrize(
    ("cap", "limit", "status"),
    [
        ("lines", MAX_OFFER_LINES, 413),
        ("lines-ended-by-cr", MAX_OFFER_LINES, 413),
        ("media-sections", MAX_OFFER_SECTIONS, 400),
        ("candidates-in-a-section", MAX_SECTION_CANDIDATES, 400),
    ],
)
async def test_an_offer_one_past_a_cap_is_refused_before_any_sdp_parser_runs(
    monkeypatch: pytest.MonkeyPatch, cap: str, limit: int, status: int
) -> None:
    async with server() as (signalling, _):
        viewer = bearer(signalling, Role.VIEWER)
        at, past = await grown(cap, limit), await grown(cap, limit + 1)
        parsers = Parsers(monkeypatch)
        assert len(offer_body(past)) <= MAX_OFFER_BYTES  # the cap refuses it, not its size
        assert await post(signalling.url, viewer, offer_body(past)) == status
        assert parsers.sdps == 0 and not signalling.sessions and signalling.refused == {status: 1}
        assert await post(signalling.url, viewer, offer_body(at)) == 200
        assert parsers.sdps > 0 and len(signalling.sessions) == 1


async def test_four_half_open_viewers_leave_the_operators_slot_free() -> None:
    async with server(max_sessions=5) as (signalling, _):
        url, body = signalling.url, offer_body(await an_offer())
        viewer = bearer(signalling, Role.VIEWER)
        assert [await post(url, viewer, body) for _ in range(5)] == [200] * 4 + [503]
        status, pc, channels = await connect(url, "operator", signalling.tokens[Role.OPERATOR])
        assert status == 200 and channels is not None and signalling.operator is not None
        assert len(signalling.sessions) == 5
        assert pc is not None
        await pc.close()


async def test_a_half_open_session_is_closed_after_the_connect_timeout() -> None:
    async with server(max_sessions=3, connect_timeout_s=3.0) as (signalling, _):
        url, body = signalling.url, offer_body(await an_offer())
        viewer = bearer(signalling, Role.VIEWER)
        # A real viewer connects; then a half-open offer takes the last viewer slot.
        status, pc, _ = await connect(url, "viewer", signalling.tokens[Role.VIEWER])
        assert status == 200 and pc is not None
        (watching,) = signalling.sessions
        assert await post(url, viewer, body) == 200
        assert await post(url, viewer, body) == 503
        (held,) = signalling.sessions - {watching}
        # The half-open one is closed once its time is up; the connected one, whose time
        # was up before, stays.
        await until(lambda: held.closed and held not in signalling.sessions, 10.0, "closed")
        assert signalling.unconnected == 1 and not watching.closed
        assert await post(url, viewer, body) == 200  # its slot is free again
        await pc.close()


async def test_the_security_headers_are_on_every_path() -> None:
    async with server() as (signalling, _), aiohttp.ClientSession() as http:
        for path in ("/", "/viewer/index.html", "/viewer/viewer.js", "/viewer/viewer.css",
                     "/viewer/config.json", "/viewer/missing.js", "/offer"):  # fmt: skip
            async with http.get(signalling.url + path) as r:
                assert r.status in (200, 404, 405), path
                for name, value in SECURITY_HEADERS.items():
                    assert r.headers.get(name) == value, (path, name)
                policy = r.headers["Content-Security-Policy"]
                assert "frame-ancestors 'none'" in policy and "default-src 'self'" in policy
                assert r.headers["X-Frame-Options"] == "DENY"


def test_the_tokens_must_differ_and_be_kept_private(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    operator, viewer = tmp_path / "operator.token", tmp_path / "viewer.token"
    for file in (operator, viewer):
        file.write_text("the-same-token-0123456789\n")
        file.chmod(0o600)
    params = RemoteParams(operator_token_file=operator, viewer_token_file=viewer)
    with pytest.raises(ConfigError, match=rf"{operator}.*{viewer}.*same token"):
        Signalling(params, RealClock(), RemoteLeaders(RealClock()))
    viewer.write_text("another-token-0123456789\n")
    viewer.chmod(0o644)
    with caplog.at_level(logging.WARNING, "sparkd.remote.signalling"):
        made = Signalling(params, RealClock(), RemoteLeaders(RealClock()))
    assert [r.getMessage() for r in caplog.records] == [
        f"{viewer}: the token file is readable by group or others (chmod 600 it)"
    ]
    assert made.tokens == {Role.OPERATOR: "the-same-token-0123456789",
                           Role.VIEWER: "another-token-0123456789"}  # fmt: skip
    assert not made.generated and "another-token" not in made.invitation
    # Without files both are made at start, differ, and the printed URLs carry them.
    made = Signalling(RemoteParams(), RealClock(), RemoteLeaders(RealClock()))
    tokens = made.tokens
    assert made.generated == set(Role) and tokens[Role.OPERATOR] != tokens[Role.VIEWER]
    assert min(len(t) for t in tokens.values()) >= 32
    assert made.invitation == (
        f"http://127.0.0.1:8080/#token={tokens[Role.VIEWER]}; to drive: "
        f"http://127.0.0.1:8080/#token={tokens[Role.OPERATOR]}&role=operator"
    )


def test_the_tokens_made_at_start_are_saved_for_their_owners_and_the_directions_hold_none(
    tmp_path: Path,
) -> None:
    own = tmp_path / "own.token"
    own.write_text("the-operators-own-token-0123456789\n")
    own.chmod(0o600)
    made = Signalling(
        RemoteParams(operator_token_file=own), RealClock(), RemoteLeaders(RealClock())
    )
    earlier = tmp_path / "viewer.token"  # an earlier run's, readable by others
    earlier.write_text("an-earlier-runs-token\n")
    earlier.chmod(0o644)
    files = made.save_generated(tmp_path)
    assert files == {Role.VIEWER: earlier}  # a token from a file is its owner's: not copied
    assert earlier.read_text() == made.tokens[Role.VIEWER] + "\n"
    assert stat.S_IMODE(earlier.stat().st_mode) == 0o600
    assert not (tmp_path / "operator.token").exists()
    said = made.directions(files)
    assert said == (
        f"http://127.0.0.1:8080/#token=TOKEN with the viewer's token (in {earlier}); to drive, "
        "the operator's (in operator_token_file) and &role=operator"
    )
    assert all(token not in said for token in made.tokens.values())


def _lines(fd: int) -> Iterator[str]:
    """The lines written to `fd` (a pipe's or a terminal's reading end) until the writer is
    gone (a terminal's end then reads as an I/O error)."""
    with os.fdopen(fd, "rb") as stream:
        while True:
            try:
                line = stream.readline()
            except OSError:
                return
            if not line:
                return
            yield line.decode()


@pytest.mark.parametrize("terminal", [False, True], ids=["journal", "terminal"])
def test_sparkd_run_keeps_its_tokens_in_private_files_and_off_every_log(
    terminal: bool, tmp_path: Path
) -> None:
    """`sparkd run --mode remote-basic` on the simulated bench: the tokens it makes are in
    0600 files beside its control socket while it runs. Under the journal (stderr not a
    terminal, `$JOURNAL_STREAM` naming it: the journal's lines, as journald would keep them) no
    token is in anything it writes, a logged request that carried one included; a person's
    terminal (`make demo`) gets the page's URL with them."""
    port = free_port()
    config = copy_configs(tmp_path, f'[remote]\nport = {port}\n[service]\nlog_level = "debug"\n')
    runtime = tmp_path / "runtime"
    runtime.mkdir(mode=0o700)
    env = {**os.environ, "XDG_RUNTIME_DIR": str(runtime)}
    reading, writing = pty.openpty() if terminal else os.pipe()
    if not terminal:
        written = os.fstat(writing)
        env["JOURNAL_STREAM"] = f"{written.st_dev}:{written.st_ino}"
    sparkd = Path(sys.executable).parent / "sparkd"
    proc = subprocess.Popen(
        [sparkd, "run", "--config", str(config), "--mode", "remote-basic", "--duration", "60"],
        stdout=subprocess.PIPE, stderr=writing, env=env, text=True,
    )  # fmt: skip
    os.close(writing)
    lines = _lines(reading)
    seen: list[str] = []
    try:
        for line in lines:
            seen.append(line)
            if "open the viewer at" in line:
                break
        else:
            raise AssertionError(f"the daemon ended before it said where the viewer is: {seen}")
        files = {role: runtime / "sparkd" / f"{role}.token" for role in ("operator", "viewer")}
        tokens = {}
        for role, file in files.items():
            info = file.stat()
            assert stat.S_IMODE(info.st_mode) == 0o600 and info.st_uid == os.getuid()
            tokens[role] = file.read_text().strip()
        assert min(len(t) for t in tokens.values()) >= 32
        # An offer with the operator's token that is refused, and so logged.
        request = urllib.request.Request(
            f"http://127.0.0.1:{port}/offer", data=b"{}", method="POST",
            headers={"Authorization": f"Bearer {tokens['operator']}",
                     "Content-Type": "application/json"},
        )  # fmt: skip
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(request, timeout=30)
        assert refused.value.code == 400
        proc.send_signal(signal.SIGTERM)
        seen.extend(lines)
        assert proc.wait(60) == 0, "".join(seen)
    finally:
        proc.kill()
        proc.wait()
    assert proc.stdout is not None
    stderr, stdout = "".join(seen), proc.stdout.read()
    assert "request refused (400): not an offer" in stderr  # what it logged is here
    assert not any(f.exists() for f in files.values())  # gone with the run
    if terminal:
        url = f"http://127.0.0.1:{port}/#token="
        invitation = f"{url}{tokens['viewer']}; to drive: {url}{tokens['operator']}&role=operator"
        assert invitation in stderr
        return
    assert "<6>" in stderr  # the journal's format: its priority prefix
    for token in tokens.values():
        assert token not in stderr and token not in stdout
    assert f"(in {files['viewer']}); to drive, the operator's (in {files['operator']})" in stderr


def test_plain_http_off_loopback_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(ValueError, match="allow_plain_http"):
        RemoteParams(host="192.0.2.10")
    RemoteParams(host="192.0.2.10", allow_plain_http=True)
    with pytest.raises(ValueError, match="allowed_hosts"):
        RemoteParams(host="0.0.0.0", allow_plain_http=True)
    # `sparkd check` says so, naming the setting; and a token file that is not there.
    base = (CONFIGS / "sim.toml").read_text()
    for remote, expected in (('host = "0.0.0.0"', "allow_plain_http"),
                             ('operator_token_file = "/nonexistent/op.token"',
                              "/nonexistent/op.token: no such file")):  # fmt: skip
        setup = tmp_path / "setup.toml"
        absolute = base.replace('robot = "', f'robot = "{CONFIGS}/').replace(
            'leader = "', f'leader = "{CONFIGS}/'
        )
        setup.write_text(f"{absolute}\n[remote]\n{remote}\n")
        assert main(["check", str(setup)]) == 2
        assert expected in capsys.readouterr().err
    # The operator's bridge will not send its token over plain HTTP off this machine either.
    clock = RealClock()
    with pytest.raises(ConfigError, match="allow_plain_http"):
        OperatorBridge("http://192.0.2.10:8080", "a-token-0123456789", {}, {}, clock)
    with pytest.raises(ConfigError, match="expected http"):
        OperatorBridge("ftp://192.0.2.10", "a-token-0123456789", {}, {}, clock)
    plain = RemoteParams(allow_plain_http=True)
    for url, params in (("https://192.0.2.10:8080", RemoteParams()),
                        ("http://[::1]:8080", RemoteParams()),
                        ("http://192.0.2.10:8080", plain)):  # fmt: skip
        OperatorBridge(url, "a-token-0123456789", {}, {}, clock, params=params)


@pytest.mark.parametrize("viewer_estop", [True, False])
async def test_a_viewers_estop_is_passed_on_only_where_allowed(viewer_estop: bool) -> None:
    taken: list[Event] = []

    def on_event(session: PeerSession, event: Event) -> None:
        if isinstance(event, EStop):
            taken.append(event)

    params = RemoteParams(port=0, viewer_estop=viewer_estop)
    signalling = Signalling(params, RealClock(), RemoteLeaders(RealClock()), on_event)
    await signalling.start()
    try:
        status, pc, channels = await connect(
            signalling.url, "viewer", signalling.tokens[Role.VIEWER]
        )
        assert status == 200 and pc is not None and channels is not None
        async with aiohttp.ClientSession() as http, http.get(
            signalling.url + "/viewer/config.json"
        ) as r:  # fmt: skip
            assert (await r.json())["viewer_estop"] is viewer_estop
        await until(lambda: channels["events"].readyState == "open", 5.0, "events open")
        channels["events"].send(encode_event(EStop()))
        (session,) = signalling.sessions
        if viewer_estop:
            await until(lambda: len(taken) == 1, 5.0, "the viewer's e-stop taken")
        else:
            await until(lambda: session.refused_control == 1, 5.0, "the e-stop refused")
            assert not taken
        await pc.close()
    finally:
        await signalling.close()


async def test_a_peers_events_past_its_rate_limit_are_dropped_but_never_a_stop_that_stops(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """Heartbeats and e-stops share a session's bucket (2 at once, then 1/s), on a simulated
    clock that moves only when told."""
    clock = SimClock()
    leaders = RemoteLeaders(clock)
    taken: list[Event] = []

    def on_event(session: PeerSession, event: Event) -> None:
        taken.append(event)
        if isinstance(event, EStop):  # as the remote side does: every arm held
            leaders.estop()

    params = RemoteParams(port=0, event_burst=2, event_rate_per_s=1.0)
    signalling = Signalling(params, clock, leaders, on_event)
    await signalling.start()
    answers: list[Event] = []
    try:
        status, pc, channels = await connect(
            signalling.url, "viewer", signalling.tokens[Role.VIEWER], answers
        )
        assert status == 200 and pc is not None and channels is not None
        (session,) = signalling.sessions
        events = channels["events"]
        await until(lambda: events.readyState == "open", 5.0, "events open")
        with caplog.at_level(logging.INFO, "sparkd.remote.peer_session"):
            for t_us in (1, 2, 3):
                events.send(encode_event(Heartbeat(t_us=t_us)))
            await until(lambda: session.over_limit == 1, 5.0, "the third heartbeat dropped")
            assert session.last_heartbeat_us == 2
            # Past the limit, the e-stop that stops the arms goes through; its repeat, with
            # every arm held already, is dropped.
            events.send(encode_event(EStop()))
            events.send(encode_event(EStop()))
            await until(lambda: session.over_limit == 2, 5.0, "the repeated e-stop dropped")
            assert [type(e) for e in taken] == [Heartbeat, Heartbeat, EStop] and leaders.held
            # The operator's pedal seen up frees the arms: the next e-stop stops them again.
            up = LeaderArmSample((0.0,) * 6, 0.0, False, LeaderError.NONE, 0)
            leaders.receive(encode_leader(LeaderMessage(1, 0, {"left": up, "right": up})))
            assert not leaders.held
            events.send(encode_event(EStop()))
            await until(lambda: len(taken) == 4, 5.0, "the e-stop after the release taken")
            # A second later the bucket holds one more event, and the log may say so again.
            await clock.run_until(1.0)
            for t_us in (4, 5):
                events.send(encode_event(Heartbeat(t_us=t_us)))
            await until(lambda: session.over_limit == 3, 5.0, "the fifth heartbeat dropped")
        assert session.last_heartbeat_us == 4 and signalling.events_over_limit == 3
        # One line a second at most: at the first drop, and after the clock moved on.
        said = [r.getMessage() for r in caplog.records if "past the rate limit" in r.getMessage()]
        assert said == [f"viewer: events past the rate limit dropped: {n} so far (2 at once, "
                        "then 1/s)" for n in (1, 3)]  # fmt: skip
        await until(lambda: [e.echo_us for e in answers] == [1, 2, 4], 5.0, "three answers")
        await pc.close()
    finally:
        await signalling.close()
