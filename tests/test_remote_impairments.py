"""The real operator bridge drives the robot over an impaired network (`sim/udp_relay.py`): with
delay, jitter and loss the arm follows; a blackout stops it and only the pedal moves it again; a
message held up in the network is dropped as late, never applied."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import time
from collections.abc import AsyncIterator, Callable

import numpy as np
import pytest

from controllers.guard import ArmMode
from drivers.base import Arm, LeaderArm, LeaderSample
from drivers.remote.leader import RemoteLeaders
from drivers.wire.channel_messages import decode_leader
from sim.udp_relay import Direction, Impairment, UdpRelay, through_relay
from sparkd.control.arm_control import ArmControl
from sparkd.control.daemon import Daemon
from sparkd.remote.operator_bridge import LinkState, OperatorBridge
from sparkd.remote.service import RemoteSide
from sparkd.setup.config import Setup
from sparkd.timing.clock import Clock, Timer
from sparkd.wiring.leaders import make_leaders
from tests.support.recorder import Recorder
from tests.support.remote import AT_REST_RAD_S, guard_reason, relayed, remote_daemon, token
from tests.support.ur import until

POOR = Impairment(delay_s=0.020, jitter_s=0.005, loss=0.02)
"""A poor wide-area link: 20 ± 5 ms one way, 2 % of the datagrams lost in each direction."""
FOLLOWING = (ArmMode.ALIGNING, ArmMode.ENGAGED)
TRACKING_P99_BOUND_RAD = 0.06
"""The demo's pan joint moves up to 1.1 rad/s, so a sample 20–25 ms old is ~0.03 rad behind
(measured p99: 0.03 rad); twice that leaves room for the servo's lag."""


class FootPedal:
    """A leader arm with the test's foot on its pedal as well: pressed only while its script
    and the foot both press it. Each reading is stamped `clock`'s now, as a real device keeps
    streaming while its arm is held still (the script's time may stand still, `LeaderTime`)."""

    def __init__(self, leader: LeaderArm, clock: Clock) -> None:
        self.leader = leader
        self.clock = clock
        self.down = True

    @property
    def bad_frames(self) -> int:
        return self.leader.bad_frames

    def latest(self) -> LeaderSample | None:
        sample = self.leader.latest()
        if sample is None:
            return None
        return dataclasses.replace(
            sample, pedal=sample.pedal and self.down, host_time_s=self.clock.now()
        )


class LeaderTime:
    """The scripted leaders' clock: `clock`, except that it stands still while the operator
    holds the leaders still (so the demo goes on from where it stopped)."""

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self._held_s = 0.0
        self._since: float | None = None

    def now(self) -> float:
        now = self.clock.now() if self._since is None else self._since
        return now - self._held_s

    def timer(self) -> Timer:
        return self.clock.timer()

    def hold(self) -> None:
        if self._since is None:
            self._since = self.clock.now()

    def go(self) -> None:
        if self._since is not None:
            self._held_s += self.clock.now() - self._since
            self._since = None


@dataclasses.dataclass
class Operator:
    """The operator's end over the relay, and the robot it drives."""

    bridge: OperatorBridge
    relay: UdpRelay
    feet: dict[str, FootPedal]
    time: LeaderTime
    daemon: Daemon
    remote: RemoteSide
    applied_delays_s: list[float]
    """Each leader message the robot took: its arrival minus its send time. Both ends share
    this host's monotonic clock, so this is the true one-way delay, measured apart from the
    robot's own estimate."""
    presses: int = 0
    """Releases and presses of the pedals so far."""

    def step_on(self, down: bool) -> None:
        for foot in self.feet.values():
            foot.down = down

    async def press_until_engaged(self) -> None:
        """Release the pedals, wait for the leader to come near the arm, hold it still and
        press again until the left arm is engaged: what an operator does after the guard
        stopped it. A press the guard did not see (the link stalled meanwhile) is repeated."""
        guard = self.daemon.controls["left"].guard

        def pedal_up() -> bool:
            return guard_reason(self.daemon) == "pedal up"

        def settled() -> bool:
            return guard.mode is ArmMode.ENGAGED or not (
                guard.mode is ArmMode.ALIGNING or pedal_up()
            )

        for _ in range(5):
            self.presses += 1
            self.step_on(False)
            await until(pedal_up, 5.0, "the pedal seen up, the leader fresh")
            await until(lambda: self.gap() < 0.5, 5.0, "the leader near the arm")
            self.time.hold()
            self.step_on(True)
            try:
                await until(settled, 5.0, "the soft start done")
            finally:
                self.time.go()
            if guard.mode is ArmMode.ENGAGED:
                return
        raise AssertionError("five presses did not engage the arm")

    def following(self, condition: Callable[[], bool]) -> Callable[[], object]:
        """`condition` for `until`, engaging again whenever the guard stopped the left arm on
        the way."""
        guard = self.daemon.controls["left"].guard

        async def check() -> bool:
            if guard.mode in (ArmMode.STOPPED, ArmMode.REFUSED):
                await self.press_until_engaged()
            return condition()

        return check

    def gap(self) -> float:
        """The largest joint gap between the robot's newest left leader sample and the arm."""
        sample = self.remote.leaders.arms["left"].latest()
        assert sample is not None
        return float(np.abs(sample.q - self.daemon.controls["left"].arm.state().q).max())


@contextlib.asynccontextmanager
async def impaired_operator(
    setup: Setup, daemon: Daemon, remote: RemoteSide
) -> AsyncIterator[Operator]:
    """The demo leaders, feet on their pedals, behind a bridge that reaches the robot through
    a relay with `POOR`'s impairments. The bridge waits 3 s of silence before it reconnects, so
    it rides out a 2 s blackout on the same connection."""
    async with relayed(remote.signalling.url, POOR) as (relay, proxy):
        clock: Clock = daemon.clock
        leader_time = LeaderTime(clock)
        scripted, _ = make_leaders("scripted:demo", setup, leader_time)
        feet = {name: FootPedal(arm, clock) for name, arm in scripted.items()}
        leaders: dict[str, LeaderArm] = dict(feet)
        applied = watch_applied(remote.leaders)
        bridge = OperatorBridge(proxy.url, token(remote), leaders, {}, clock, link_timeout_s=3.0)
        task = asyncio.create_task(bridge.run())
        try:
            await until(lambda: bridge.state is LinkState.UP, 10.0, "the link is up")
            yield Operator(bridge, relay, feet, leader_time, daemon, remote, applied)
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task


def watch_applied(leaders: RemoteLeaders) -> list[float]:
    """Record the true one-way delay of every message `leaders` takes from now on (the robot's
    sessions look up `receive` when they are made, so this must run before the bridge
    connects)."""
    delays: list[float] = []
    take = leaders.receive

    def receive(data: bytes | str) -> None:
        before = leaders.received
        take(data)
        if leaders.received > before and isinstance(data, bytes):
            delays.append(time.monotonic() - decode_leader(data).sent_us * 1e-6)

    leaders.receive = receive  # type: ignore[method-assign]
    return delays


def speed(arm: Arm) -> float:
    return float(np.abs(arm.state().qd).max())


def resting(daemon: Daemon) -> bool:
    """The guard commands no motion to the left arm and the arm is at rest."""
    last = daemon.controls["left"].telemetry.last
    commanded = last is not None and not last.qd.any()
    return commanded and speed(daemon.controls["left"].arm) < AT_REST_RAD_S


def stale_stops(control: ArmControl) -> int:
    """The arm's stops for a stale leader so far, as its telemetry counted them."""
    stops = control.telemetry.stops
    return sum(n for cause, n in stops.items() if cause.startswith("leader stale"))


def steady(remote: RemoteSide, period_s: float = 0.5) -> Callable[[], bool]:
    """A condition that holds once the left leader's samples have kept arriving, never 50 ms
    apart, for `period_s`."""
    since: list[float] = []

    def check() -> bool:
        sample = remote.leaders.arms["left"].latest()
        now = remote.leaders.clock.now()
        if sample is None or now - sample.host_time_s > 0.05:
            since.clear()
        elif not since:
            since.append(now)
        return bool(since) and now - since[0] >= period_s

    return check


@pytest.mark.realtime
async def test_a_poor_link_drives_the_arm_and_a_blackout_stops_it_until_the_pedal(
    setup: Setup,
) -> None:
    async with (
        remote_daemon(setup) as (daemon, remote),
        impaired_operator(setup, daemon, remote) as operator,
    ):
        control, relay = daemon.controls["left"], operator.relay
        guard, arm = control.guard, control.arm
        ticks = Recorder(daemon)

        # (a) 20 ± 5 ms and 2 % loss: the soft start engages and the arm tracks the demo.
        def engaged() -> bool:
            return guard.mode is ArmMode.ENGAGED

        def moving() -> bool:
            return engaged() and speed(arm) > 0.5

        await until(operator.following(moving), 15.0, "the arm follows the demo's motion")
        # The poor link alone never stopped the arm: no release and press was needed.
        assert operator.presses == 0, f"{operator.presses} presses: {guard_reason(daemon)}"
        start, tracked = control.telemetry.engaged_ticks, control.telemetry.tracking_error
        done = len(tracked.values())

        def tracked_long_enough() -> bool:
            assert engaged(), f"the arm stopped while it tracked: {guard_reason(daemon)}"
            return control.telemetry.engaged_ticks > start + 250

        await until(tracked_long_enough, 2.0, "0.5 s of tracking")
        assert np.percentile(tracked.values()[done:], 99) < TRACKING_P99_BOUND_RAD
        # (b) A 2 s blackout: the samples go stale and the guard stops the arm.
        relay.blackout(2.0)
        dark_at = daemon.clock.now()
        # (The guard eases off a late leader while still engaged, so the arm may come to rest
        # a few ticks before the stale timeout turns it to STOPPED.)
        stopped = lambda: resting(daemon) and guard.mode is ArmMode.STOPPED  # noqa: E731
        await until(stopped, 1.0, "the arm stopped")
        assert "leader stale" in guard_reason(daemon)
        # On the ticks' own times: the first tick after the blackout began at which the guard
        # has stopped the arm, sends zero, and reads it at rest. Stale 100 ms after the last
        # sample (≤ 25 ms on its way), then a 10 rad/s² stop from the demo's ≤ 1.1 rad/s.
        out, read = ticks.out["left"], ticks.speed["left"]
        rest = next(
            t for k, (t, o) in enumerate(out)
            if t > dark_at and o.mode is ArmMode.STOPPED and not o.qd.any()
            and read[k] < AT_REST_RAD_S
        )  # fmt: skip
        assert rest - dark_at < 0.35
        await until(lambda: not relay.dark, 3.0, "the blackout is over")
        fresh = steady(remote)

        def still_until_steady() -> bool:
            assert guard.mode is ArmMode.STOPPED and resting(daemon)
            return fresh()

        # Samples flow again, the pedal still down: the arm stays put, however long aiortc's
        # SCTP takes to drain what the blackout left (what comes late meanwhile is dropped).
        await until(still_until_steady, 10.0, "0.5 s of steady samples after the blackout")
        # Whatever the blackout held in the operator's SCTP queue and let through late (some
        # runs none: the leader channel is unordered, with no retransmits) was dropped, never
        # applied: (c) below. Held-up messages dropped as late: the next test.
        # Only a release and a new press move it again, and one press is enough: a press is
        # repeated only where the link stalled again before the soft start was done (2 % loss
        # and a congestion window that the blackout collapsed), which the guard counts as one
        # more stale-leader stop.
        stalls = stale_stops(control)
        await operator.press_until_engaged()
        await until(operator.following(lambda: speed(arm) > 0.1), 5.0, "the arm moves again")
        assert operator.presses == 1 + stale_stops(control) - stalls
        # (c) Nothing applied was stale: no message the robot took had been on its way longer
        # than the link's worst delay (25 ms) plus the robot's allowance (50 ms); and the relay
        # did what it was asked to.
        assert operator.applied_delays_s and max(operator.applied_delays_s) < 0.075
        for direction in Direction:
            counts = relay.counts[direction]
            assert counts.blacked_out > 0 and counts.unroutable == 0
            assert 0.01 < counts.lost / (counts.forwarded + counts.lost) < 0.03


@pytest.mark.realtime
async def test_messages_held_up_in_the_network_are_dropped_as_late(setup: Setup) -> None:
    async with (
        remote_daemon(setup) as (daemon, remote),
        impaired_operator(setup, daemon, remote) as operator,
    ):
        guard = daemon.controls["left"].guard
        await until(operator.following(lambda: guard.mode in FOLLOWING), 15.0, "engaged")
        # A queue somewhere starts holding every packet for 200 ms: what arrives is fresh by
        # its arrival but old by its send time, so it is dropped and the samples go stale.
        operator.relay.impairment = Impairment(delay_s=0.200)
        late = remote.leaders.late
        await until(lambda: remote.leaders.late > late + 20, 3.0, "held messages dropped")
        await until(lambda: resting(daemon), 1.0, "the arm stopped")
        assert guard.mode is ArmMode.STOPPED and "leader stale" in guard_reason(daemon)
        received, late = remote.leaders.received, remote.leaders.late
        await until(lambda: remote.leaders.late > late + 50, 3.0, "more held messages")
        assert remote.leaders.received == received  # none of them was applied
        assert max(operator.applied_delays_s) < 0.075
        # On time again: samples are used, and the arm waits for the pedal.
        operator.relay.impairment = POOR
        await until(lambda: remote.leaders.received > received + 50, 5.0, "on time again")
        assert guard.mode is ArmMode.STOPPED and resting(daemon)


def test_the_proxy_leaves_one_candidate_per_section_on_the_relay() -> None:
    sdp = "\r\n".join([
        "v=0", "o=- 1 1 IN IP4 0.0.0.0", "s=-", "t=0 0", "a=group:BUNDLE 0 1",
        "m=application 40000 DTLS/SCTP 5000", "c=IN IP4 192.0.2.2",
        "a=candidate:1 1 udp 2130706431 fe80::1 40002 typ host",
        "a=candidate:2 1 tcp 1518280447 192.0.2.2 9 typ host tcptype active",
        "a=candidate:3 1 udp 2130706431 3f2a.local 40003 typ host",
        "a=candidate:4 1 udp 2130706431 192.0.2.2 40000 typ host",
        "a=candidate:5 1 udp 1694498815 203.0.113.7 40000 typ srflx raddr 192.0.2.2 rport 40000",
        "a=candidate:6 1 udp 2130706431 198.51.100.3 40001 typ host",
        "a=end-of-candidates",
        "m=video 40000 UDP/TLS/RTP/SAVPF 96", "c=IN IP4 192.0.2.2",
        "a=candidate:4 1 udp 2130706431 192.0.2.2 40000 typ host",
        "a=candidate:7 2 udp 2130706430 192.0.2.2 40001 typ host",
        "m=audio 0 UDP/TLS/RTP/SAVPF 0",
    ]) + "\r\n"  # fmt: skip
    rewritten, peer = through_relay(sdp, ("127.0.0.1", 18299))
    # The relay learns the first IPv4 UDP host candidate, and stands in for it everywhere.
    assert peer == ("192.0.2.2", 40000)
    lines = rewritten.splitlines()
    candidates = [line for line in lines if line.startswith("a=candidate:")]
    assert candidates == ["a=candidate:4 1 udp 2130706431 127.0.0.1 18299 typ host"] * 2
    assert [line for line in lines if line.startswith("m=")] == [
        "m=application 18299 DTLS/SCTP 5000",
        "m=video 18299 UDP/TLS/RTP/SAVPF 96",
        "m=audio 0 UDP/TLS/RTP/SAVPF 0",  # a rejected section stays rejected
    ]
    assert all(line == "c=IN IP4 127.0.0.1" for line in lines if line.startswith("c="))
    assert "a=end-of-candidates" in lines and "a=group:BUNDLE 0 1" in lines


def test_an_impairment_refuses_what_it_cannot_do() -> None:
    with pytest.raises(ValueError, match="probability"):
        Impairment(loss=1.5)
    with pytest.raises(ValueError, match=">= 0"):
        Impairment(delay_s=-0.01)
