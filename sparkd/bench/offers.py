"""The offer storm's benchmark: the control tick period while a holder of the viewers' token
posts the largest offer the robot takes (`sparkd.testing.offers.largest_offer`: a browser's,
grown to the caps) as often as the offer limit lets it (`offer_burst`, then
`offer_rate_per_s`; those past the free slots get 503) and, on a viewer session of its own,
sends heartbeats as often as the event limit lets them (`event_burst`, then
`event_rate_per_s`), each answered; beside the same daemon with no peer, in turn. The storm
runs in a process of its own, as another machine, on CPU time the robot leaves (SCHED_IDLE).
What it measures: docs/architecture.md, "The bench"."""

from __future__ import annotations

import asyncio
import collections
import itertools
import time
from collections.abc import AsyncIterator
from multiprocessing.connection import Connection

import aiohttp

from drivers.wire.channel_events import Heartbeat, decode_event, encode_event
from sparkd.bench.load_process import under_load
from sparkd.control.daemon import Daemon
from sparkd.remote.peer_client import negotiate
from sparkd.remote.peer_session import Role, open_channels, peer_connection
from sparkd.setup.config import Setup
from sparkd.setup.modes import Mode
from sparkd.setup.remote_params import RemoteParams
from sparkd.testing.offers import largest_offer, offer_body
from sparkd.testing.simulated_robot import simulated_robot
from sparkd.timing.clock import RealClock, now_us
from sparkd.timing.stats import Samples

PAIRS = 2
"""Runs of each, in turn."""
WARM_UP_S = 1.0
"""Before counting: the daemon past its start."""
STORM_TIMEOUT_S = 60.0
"""For the storm's process to start (it imports what the bench does) and connect its viewer."""
SLACK_S = 0.05
"""How long after its bucket refills the storm asks [s]: the robot's bucket counts from when
the first request arrived, which is later than the storm sent it (a loaded host: milliseconds),
so a request on the edge would be refused (429)."""


async def bench_offers(setup: Setup, duration_s: float) -> dict[str, dict[str, object]]:
    """The daemon in remote-basic on the simulated bench (`setup`'s `[remote]` on a free port)
    without a peer, then under the storm, `PAIRS` times `duration_s` each."""
    remote = setup.remote.model_copy(update={"port": 0})
    setup = setup.model_copy(update={"remote": remote})
    plain, stormed = Samples(), Samples()
    statuses: collections.Counter[int] = collections.Counter()
    answers = 0
    for _ in range(PAIRS):
        async with simulated_robot(setup, Mode.REMOTE_BASIC) as (daemon, _):
            await asyncio.sleep(WARM_UP_S)
            daemon.control_loop.period = Samples()  # this window's periods only
            await asyncio.sleep(duration_s)  # the measurement's length, not a wait for an event
            plain.extend(daemon.control_loop.period)
        async with simulated_robot(setup, Mode.REMOTE_BASIC) as (daemon, side):
            viewer = side.signalling.tokens[Role.VIEWER]
            got, answered = await _stormed(daemon, side.signalling.url, viewer, remote, duration_s)
            stormed.extend(daemon.control_loop.period)
            statuses.update(got)
            answers += answered
    if not statuses[200] or not answers:
        raise RuntimeError(f"offer storm: offers answered {dict(statuses)}, heartbeats {answers}")
    window_s = PAIRS * duration_s
    return {
        "control.tick_period_us.offer_storm": stormed.entry(),
        "control.tick_period_us.baseline": plain.entry(),
        "remote.offer_storm_offers_per_s": {
            "unit": "1/s", "value": statuses.total() / window_s,
            "body_bytes": len(offer_body(largest_offer())), "burst": remote.offer_burst,
            "rate_per_s": remote.offer_rate_per_s,
            "statuses": {str(k): v for k, v in sorted(statuses.items())},
        },
        "remote.offer_storm_heartbeats_per_s": {
            "unit": "1/s", "value": answers / window_s, "burst": remote.event_burst,
            "rate_per_s": remote.event_rate_per_s,
        },
    }  # fmt: skip


async def _stormed(
    daemon: Daemon, url: str, token: str, remote: RemoteParams, duration_s: float
) -> tuple[dict[int, int], int]:
    """`duration_s` of the storm on the robot at `url`, counted from its first offer: the
    offers by the status they got, and the heartbeats answered."""
    limits = ((remote.offer_burst, remote.offer_rate_per_s),
              (remote.event_burst, remote.event_rate_per_s))  # fmt: skip
    # Another machine's load: only on CPU time the robot leaves over.
    window = await under_load(daemon, offer_storm, (url, token, *limits),
                              "the offer storm's process", STORM_TIMEOUT_S, WARM_UP_S,
                              duration_s, idle=True)  # fmt: skip
    return window.counted


def offer_storm(
    conn: Connection,
    url: str,
    token: str,
    offers: tuple[int, float],
    events: tuple[int, float],
) -> None:
    """The storm's process: a viewer connected, then from "start" to "stop" on `conn` the
    largest offer posted and heartbeats sent, each at its limit (`offers`, `events`: the
    burst and the rate per second); sends the offers' statuses and the heartbeats answered."""
    asyncio.run(_storm(conn, url, token, offers, events))


async def _storm(
    conn: Connection, url: str, token: str, offers: tuple[int, float], events: tuple[int, float]
) -> None:
    pc = peer_connection(RemoteParams())
    channels = open_channels(pc)
    answers: list[int] = []
    channels["events"].on("message", lambda data: answers.extend(_echo(data)))
    opened = asyncio.Event()
    channels["events"].on("open", opened.set)
    statuses: collections.Counter[int] = collections.Counter()
    try:
        await negotiate(pc, url, Role.VIEWER.value, token)
        await asyncio.wait_for(opened.wait(), 10.0)
        conn.send("ready")
        await asyncio.to_thread(conn.recv)  # "start"
        clock = RealClock()

        async def beat() -> None:
            async for _ in _allowed(*events):
                channels["events"].send(encode_event(Heartbeat(t_us=now_us(clock))))

        async def offer() -> None:
            body = offer_body(largest_offer())
            headers = {"Authorization": f"Bearer {token}", "Content-Type": "application/json"}
            async with aiohttp.ClientSession() as http:
                async for _ in _allowed(*offers):
                    async with http.post(url + "/offer", data=body, headers=headers) as reply:
                        await reply.read()
                        statuses[reply.status] += 1

        tasks = [asyncio.create_task(beat()), asyncio.create_task(offer())]
        await asyncio.to_thread(conn.recv)  # "stop"
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        conn.send((dict(statuses), len(answers)))
    finally:
        await pc.close()


def _echo(data: bytes | str) -> list[int]:
    """The heartbeat `data` answers (its `echo_us`), if it is a heartbeat's answer."""
    event = decode_event(data)
    return [event.echo_us] if isinstance(event, Heartbeat) and event.echo_us is not None else []


async def _allowed(burst: int, rate_per_s: float) -> AsyncIterator[None]:
    """Go as often as a full token bucket of `burst`, then `rate_per_s`, lets requests
    through: the `burst` first at once, the k-th after them (k/`rate_per_s`) from the start."""
    start = time.monotonic()
    for k in itertools.count():
        if k >= burst:
            due = start + (k - burst + 1) / rate_per_s + SLACK_S
            await asyncio.sleep(max(0.0, due - time.monotonic()))
        yield
