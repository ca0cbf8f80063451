"""The SPARK leader arms of a remote operator, behind the `LeaderArm` protocol.

`RemoteLeaders.receive` stamps each good `leader` message with the robot's clock at arrival, so
silence makes it stale; a bad one, or one more than `max_delay_s` behind the fastest delivery,
is counted and dropped, an old one dropped. Why: docs/architecture.md, "Remote operation".
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from drivers.base import LeaderSample
from drivers.wire.channel_messages import MessageError, SequenceGate, decode_leader
from sparkd.timing.clock import Clock

log = logging.getLogger(__name__)

WINDOW_S = 10.0
"""How long a fastest delivery stays the baseline; clock drift between the hosts (≤ 100 ppm)
moves it by at most 2 ms in two windows."""


class RemoteLeader:
    """One arm's view of the remote leaders (a `LeaderArm`)."""

    def __init__(self, link: RemoteLeaders, name: str) -> None:
        self._link = link
        self.name = name
        self.sample: LeaderSample | None = None

    def latest(self) -> LeaderSample | None:
        return self.sample

    @property
    def bad_frames(self) -> int:
        return self._link.bad_messages


class RemoteLeaders:
    """Both remote leader arms, fed by the `leader` channel of the current operator."""

    def __init__(
        self, clock: Clock, arms: tuple[str, ...] = ("left", "right"), max_delay_s: float = 0.05
    ) -> None:
        self.clock = clock
        self.arms = {name: RemoteLeader(self, name) for name in arms}
        self.max_delay_s = max_delay_s
        self.gate = SequenceGate()
        self.bad_messages = 0
        self.received = 0
        self.late = 0
        """Messages dropped because they came more than `max_delay_s` after their time."""
        self.old = 0
        """Messages dropped because a newer one of the connection came first."""
        self.delay_s: float | None = None
        """The newest accepted message's delay over the fastest delivery [s]."""
        self.estops = 0
        self._fastest = (float("inf"), float("inf"))
        """The smallest arrival − sent [s] in the previous and the current window."""
        self._window_end = float("-inf")
        self._latched: set[str] = set()
        """Arms held disengaged by an e-stop until their pedal is seen released."""

    def receive(self, data: bytes | str) -> None:
        """One message of the `leader` channel, as it arrived."""
        now = self.clock.now()
        try:
            if isinstance(data, str):
                raise MessageError("a text message on a binary channel")
            message = decode_leader(data)
        except MessageError as e:
            self.bad_messages += 1
            if self.bad_messages == 1 or self.bad_messages % 1000 == 0:
                log.warning("leader channel: dropped a bad message (%d so far): %s",
                            self.bad_messages, e)  # fmt: skip
            return
        delay = self._delay(now, message.sent_us * 1e-6)
        if delay > self.max_delay_s:
            self.late += 1
            return
        if not self.gate.accept(message.seq):
            self.old += 1
            return
        self.received += 1
        self.delay_s = delay
        for name, arm in message.arms.items():
            view = self.arms.get(name)
            if view is None:
                continue
            if name in self._latched and not arm.pedal:
                self._latched.discard(name)
            view.sample = LeaderSample(
                q=np.array(arm.q),
                gripper=arm.gripper,
                pedal=arm.pedal and name not in self._latched,
                device_time_s=arm.sample_us * 1e-6,
                host_time_s=now,
                seq=message.seq & 0xFFFF,
                errors=arm.errors,
            )

    def _delay(self, arrived_s: float, sent_s: float) -> float:
        """How much later than the fastest recent delivery a message sent at `sent_s` (the
        sender's clock) arrived at `arrived_s` (ours)."""
        offset = arrived_s - sent_s
        previous, current = self._fastest
        if arrived_s >= self._window_end:
            previous, current = current, float("inf")
            self._window_end = arrived_s + WINDOW_S
        self._fastest = (previous, min(current, offset))
        return offset - min(self._fastest)

    @property
    def held(self) -> bool:
        """Every arm is held disengaged by an e-stop (its pedal not yet seen released since):
        another e-stop would change nothing."""
        return self._latched == set(self.arms)

    def estop(self) -> None:
        """The operator's stop button: every arm reads its pedal as up (so the guard stops it)
        until the operator's pedal is really released; only a new press engages again."""
        self.estops += 1
        self._latched = set(self.arms)
        for view in self.arms.values():
            if view.sample is not None:
                view.sample = dataclasses.replace(view.sample, pedal=False)

    def restart(self) -> None:
        """A new operator connection: its sequence and clock start afresh; old samples stay
        (and age)."""
        self.gate = SequenceGate()
        self._fastest = (float("inf"), float("inf"))
        self._window_end = float("-inf")
        self.delay_s = None
