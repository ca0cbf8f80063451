"""`sparkd replay`: a recorded episode played back as the arm's leader, through the same guarded
path as any leader. First the way from where the arm is to the episode's start pose at a
limited speed (as `home` takes it), then the episode's targets at its own pace times `speed`;
both advance only while the pedal is held and the arm follows. Rules: docs/recording.md,
"Replay"."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from drivers.base import LeaderArm, LeaderSample
from sparkd.control.homing import HomingLeader
from sparkd.timing.clock import Clock


class ReplayLeader:
    """Samples of `pedal` (its pedal: the operator's hold; its joints are not used) with the
    joints and gripper of `targets` ((frames, 7), at `fps`), played at `speed` on `clock`,
    after the way from `from_q` to `start_q` at `approach_rad_s`. `following()`: the arm
    follows its leader (the guard engaged)."""

    def __init__(
        self,
        pedal: LeaderArm,
        from_q: np.ndarray,
        start_q: np.ndarray,
        targets: np.ndarray,
        fps: float,
        speed: float,
        approach_rad_s: float,
        clock: Clock,
        following: Callable[[], bool],
    ) -> None:
        self.pedal, self.targets, self.fps, self.speed = pedal, targets, fps, speed
        self.clock, self.following = clock, following
        self.approach = HomingLeader(pedal, from_q, start_q, approach_rad_s, clock, following)
        self.played_s = 0.0
        """Episode time played so far [s]."""
        self.end_s = (len(targets) - 1) / fps
        self._last_s = clock.now()
        self._seq = 0

    @property
    def bad_frames(self) -> int:
        return self.pedal.bad_frames

    @property
    def done(self) -> bool:
        """The whole episode has been played."""
        return self.played_s >= self.end_s

    def latest(self) -> LeaderSample | None:
        if not self.approach.arrived:
            sample = self.approach.latest()
            self._last_s = self.clock.now()
            return None if sample is None else replace(sample, gripper=float(self.targets[0, 6]))
        held = self.pedal.latest()
        now = self.clock.now()
        dt, self._last_s = now - self._last_s, now
        if held is None:
            return None
        if held.pedal and self.following():
            self.played_s = min(self.end_s, self.played_s + dt * self.speed)
        target = self._at(self.played_s)
        self._seq = (self._seq + 1) & 0xFFFF
        # The pedal's sample's arrival time stays: a silent pedal still stops the arm.
        return replace(held, q=target[:6], gripper=float(target[6]), device_time_s=now,
                       seq=self._seq)  # fmt: skip

    def _at(self, t_s: float) -> np.ndarray:
        """The target at episode time `t_s`: between two recorded frames, the straight line
        from one to the next (a 500 Hz command from 30 frames a second)."""
        last = len(self.targets) - 1
        x = min(t_s * self.fps, last)
        k = min(int(x), max(last - 1, 0))
        w = x - k
        return (1.0 - w) * self.targets[k] + w * self.targets[min(k + 1, last)]
