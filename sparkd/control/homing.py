"""`home`: an arm returns to its home pose, hold-to-run, through the same guarded path as any
leader: a leader that stands in for the operator's, moving from where the arm is to the home
pose at a limited joint speed, and only while the operator holds the arm's pedal and the arm
follows. The rules: docs/trials.md, "Recovery and home"."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from drivers.base import LeaderArm, LeaderSample
from sparkd.timing.clock import Clock

ARRIVED_RAD = 1e-3
"""The stand-in leader is home when every joint is this close [rad]."""


class HomingLeader:
    """Samples of `leader` (its pedal and trigger: the operator's hold) with the joints on
    the way from `from_q` to `home_q`, advanced at `speed_rad_s` (the fastest joint) on
    `clock` only while the pedal is held and `following()` says the arm follows."""

    def __init__(
        self,
        leader: LeaderArm,
        from_q: np.ndarray,
        home_q: np.ndarray,
        speed_rad_s: float,
        clock: Clock,
        following: Callable[[], bool],
    ) -> None:
        self.leader, self.home_q, self.speed_rad_s = leader, home_q, speed_rad_s
        self.clock, self.following = clock, following
        self.q = from_q.copy()
        self._last_s = clock.now()
        self._seq = 0

    @property
    def arrived(self) -> bool:
        return bool(np.abs(self.home_q - self.q).max() <= ARRIVED_RAD)

    def latest(self) -> LeaderSample | None:
        held = self.leader.latest()
        now = self.clock.now()
        dt, self._last_s = now - self._last_s, now
        if held is None:
            return None
        if held.pedal and self.following():
            gap = self.home_q - self.q
            step = self.speed_rad_s * dt
            largest = float(np.abs(gap).max())
            self.q = self.home_q.copy() if largest <= step else self.q + gap * (step / largest)
        # The operator's sample's arrival time stays: a silent operator still stops the arm.
        self._seq = (self._seq + 1) & 0xFFFF
        return replace(held, q=self.q.copy(), device_time_s=now, seq=self._seq)
