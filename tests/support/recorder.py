"""Test instrumentation: every guard output of every arm, tick by tick, with the tick's time,
and the leader's target each tick took."""

from __future__ import annotations

import numpy as np

from controllers.guard import ArmMode, GuardOutput
from sparkd.control.daemon import Daemon


class Recorder:
    """Keeps `(now_s, output, measured top joint speed, joint angles)` for each tick of each
    arm."""

    def __init__(self, daemon: Daemon) -> None:
        self.out: dict[str, list[tuple[float, GuardOutput]]] = {n: [] for n in daemon.controls}
        self.speed: dict[str, list[float]] = {n: [] for n in daemon.controls}
        """The arm's top joint speed as the tick read it [rad/s]."""
        self.q: dict[str, list[np.ndarray]] = {n: [] for n in daemon.controls}
        """The arm's joint angles as the tick read them [rad]."""
        self.targets: dict[str, dict[float, np.ndarray]] = {n: {} for n in daemon.controls}
        """By tick time: the leader's target the tick took (follower joints and gripper), where
        it had a sample."""
        for name, control in daemon.controls.items():
            command = control.command

            def recorded(now_s, reading, request, enabled=True, blend=None, *, name=name,
                         command=command):  # fmt: skip
                out = command(now_s, reading, request, enabled, blend)
                self.out[name].append((now_s, out))
                self.speed[name].append(float(abs(reading.state.qd).max()))
                self.q[name].append(reading.state.q.copy())
                if (sample := reading.sample) is not None:
                    self.targets[name][now_s] = np.append(sample.q, sample.gripper)
                return out

            control.command = recorded  # type: ignore[method-assign]

    def modes(self, arm: str) -> list[ArmMode]:
        return [o.mode for _, o in self.out[arm]]
