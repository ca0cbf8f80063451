"""The robot's remote side: signalling, the remote leaders and gloves, and the haptics sender.

The operator's `leader` channel feeds `RemoteLeaders` (the daemon's leaders in a remote mode);
`haptics_tick` puts every arm's glove levels and TCP wrench on each peer's `haptics` channel at
the glove rate, skipping a peer whose channel still holds the previous message (latest wins).
"""

from __future__ import annotations

import asyncio
import logging
import os
from concurrent.futures import ThreadPoolExecutor

from drivers.base import Camera
from drivers.remote.glove import RemoteGlove
from drivers.remote.leader import RemoteLeaders
from drivers.wire.channel_events import (
    ArmStatus,
    Discard,
    Error,
    EStop,
    Event,
    Hello,
    Home,
    Recover,
    Status,
    TrialCommand,
)
from drivers.wire.channel_messages import (
    HapticsArm,
    HapticsMessage,
    encode_haptics,
    levels_to_bytes,
)
from sparkd.control.arm_control import ArmControl
from sparkd.control.daemon import Daemon
from sparkd.remote.peer_session import PeerSession, Role
from sparkd.remote.signalling import Signalling, ViewerConfig
from sparkd.setup.remote_params import RemoteParams
from sparkd.timing.clock import Clock, now_us
from sparkd.trials.requests import Request, carry_out, what
from sparkd.trials.service import TrialError, Trials

log = logging.getLogger(__name__)


class RemoteSide:
    """Everything a remote mode adds to the daemon, for the arms `arms`."""

    def __init__(
        self,
        params: RemoteParams,
        clock: Clock,
        arms: list[str],
        mode: str,
        viewer: ViewerConfig | None = None,
    ) -> None:
        """`viewer`: the robot's backend and the arms as the page shows them (None: a robot
        that says neither)."""
        self.mode = mode
        self.arms = arms
        self.virtual_leader = viewer is not None and viewer.backend == "sim"
        """The robot is simulated, so the viewer page may offer an operator its sliders."""
        self.clock = clock
        self.leaders = RemoteLeaders(clock, tuple(arms), params.max_leader_delay_s)
        self.gloves = {name: RemoteGlove() for name in arms}
        self.signalling = Signalling(params, clock, self.leaders, self.on_event, viewer=viewer)
        self._greeted: set[PeerSession] = set()
        self.estops = {role: 0 for role in Role}
        """E-stops taken, by the role of the peer that sent them."""
        self.haptics_sent = 0
        self.haptics_skipped = 0
        """Sends left out because a peer's channel was still busy."""
        self._seq = 0
        self.round_trip_s: float | None = None
        """The operator link's round trip as its last RTCP reports gave it (`measure_round_trip`),
        None without an operator or before a report."""
        self.trials: Trials | None = None
        """The daemon's trials, which the operator starts and ends (set by `attach`)."""
        self.daemon: Daemon | None = None
        """The daemon whose arms the operator's `recover` recovers (set by `attach`)."""

    def haptics_tick(self, controls: dict[str, ArmControl]) -> None:
        """One haptics message to every peer whose channel is open: one still connecting, or
        closed but not yet forgotten by the server, is no peer to count a send or skip for."""
        self._seq = (self._seq + 1) % (1 << 32)
        arms = {
            name: HapticsArm(
                levels_to_bytes(self.gloves[name].levels),
                tuple(control.snapshot.wrench.tolist()),
            )
            for name, control in controls.items()
        }
        data = encode_haptics(HapticsMessage(self._seq, now_us(self.clock), arms))
        for session in list(self.signalling.sessions):
            if session.closed or session.channels["haptics"].readyState != "open":
                continue
            if session.send_haptics(data):
                self.haptics_sent += 1
            else:
                self.haptics_skipped += 1

    def report(self) -> dict[str, object]:
        """The remote link's counts for the run report: what came in, what was dropped, what
        went out and what was refused."""
        leaders, signalling = self.leaders, self.signalling
        return {
            "leader_messages": leaders.received,
            "leader_bad": leaders.bad_messages,
            "leader_late": leaders.late,
            "leader_out_of_order": leaders.gate.dropped,
            "operator_estops": self.estops[Role.OPERATOR],
            "viewer_estops": self.estops[Role.VIEWER],
            "operator_changes": signalling.operator_changes,
            "bad_events": signalling.bad_events,
            "events_over_limit": signalling.events_over_limit,
            "haptics_sent": self.haptics_sent,
            "haptics_skipped": self.haptics_skipped,
            "offers_refused": {str(k): v for k, v in sorted(signalling.refused.items())},
            "unconnected_closed": signalling.unconnected,
        }

    def attach(
        self,
        daemon: Daemon,
        cameras: dict[str, Camera],
        haptics_period_s: float,
        status_period_s: float = 0.5,
        trials: Trials | None = None,
    ) -> None:
        """Wire into `daemon`, before it starts: `cameras` (running as its services already)
        as the peers' videos, the haptics and status senders as loops, and `trials` to the
        operator's trial events and the peers' e-stops."""
        self.trials, self.daemon = trials, daemon
        self.signalling.cameras = cameras
        daemon.add_loop(
            "haptics-out", haptics_period_s, lambda _: self.haptics_tick(daemon.controls)
        )
        daemon.add_loop("status-out", status_period_s, lambda _: self.status_tick(daemon.controls))

    def on_event(self, session: PeerSession, event: Event) -> None:
        """An accepted event: an e-stop (the operator's, or a viewer's where `viewer_estop`
        lets the session pass it on) stops every arm until the operator's pedal comes up."""
        if isinstance(event, EStop):
            log.warning("%s e-stop: every arm disengages until the pedal is released",
                        session.role.value)  # fmt: skip
            self.estops[session.role] += 1
            if self.trials is not None:
                cause = "operator_estop" if session.role is Role.OPERATOR else "viewer_estop"
                self.trials.estop(cause)
            self.leaders.estop()
        elif isinstance(event, TrialCommand | Recover | Home | Discard):
            self._request(session, event)

    def _request(self, session: PeerSession, request: Request) -> None:
        """The operator's request (a viewer's never gets here), as the robot PC's own would
        be carried out; what cannot be done now is answered with an error event saying why."""
        try:
            if self.trials is None or self.daemon is None:
                raise TrialError("this robot runs no trials")
            carry_out(request, self.trials, self.daemon)
        except TrialError as e:
            session.send_event(Error(text=f"{what(request)}: {e}"))

    def status_tick(self, controls: dict[str, ArmControl]) -> None:
        """Each arm's guard mode, protective stops and pose, and the leader messages' delay, to
        every peer (and a hello to new ones)."""
        arms = {}
        for name, control in controls.items():
            snap = control.snapshot
            arms[name] = ArmStatus(
                mode=snap.mode.value,
                reason=snap.reason,
                estops=snap.protective_stops,
                q_rad=snap.q_rad.tolist(),
            )
        delay_s = None if self.signalling.operator is None else self.leaders.delay_s
        delay_ms = None if delay_s is None else delay_s * 1e3
        trial = None if self.trials is None else self.trials.status()
        status = Status(arms=arms, trial=trial, leader_delay_ms=delay_ms)
        for session in list(self.signalling.sessions):
            if session not in self._greeted and session.channels["events"].readyState == "open":
                hello = Hello(
                    mode=self.mode, arms=self.arms, role=session.role.value,
                    virtual_leader=self.virtual_leader,
                    task=None if self.trials is None else self.trials.default_task,
                )  # fmt: skip
                session.send_event(hello)
                self._greeted.add(session)
            session.send_event(status)
        self._greeted &= self.signalling.sessions

    async def measure_round_trip(self) -> None:
        """`round_trip_s` from the operator's peer connection: the largest round trip its
        remote-inbound RTP reports give (each from an RTCP receiver report on a sent stream)."""
        session = self.signalling.operator
        if session is None:
            self.round_trip_s = None
            return
        report = await session.pc.getStats()
        trips = [s.roundTripTime for s in report.values()
                 if s.type == "remote-inbound-rtp" and s.roundTripTime is not None]  # fmt: skip
        self.round_trip_s = max(trips) if trips else None

    async def run(self) -> None:
        """Serve until cancelled (a daemon service). The event loop's default thread pool
        (aiortc's work off the loop, the pictures handed to the encoder processes) runs niced,
        so on a small PC that work waits for the control loop rather than the other way round."""
        loop = asyncio.get_running_loop()
        loop.set_default_executor(ThreadPoolExecutor(initializer=_lower_priority))
        await self.signalling.start()
        try:
            await asyncio.Event().wait()
        finally:
            await self.signalling.close()


def _lower_priority() -> None:
    """Nice the calling thread (Linux keeps a nice value per thread)."""
    os.setpriority(os.PRIO_PROCESS, 0, 10)
