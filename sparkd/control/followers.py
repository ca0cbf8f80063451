"""What turns the leaders into speed requests: the follower protocol and the mirror follower
(the force controller's follower is `sparkd.control.force_follower`, apart so that the mirror
path never imports torch). A follower sees every arm in one call: the force controller is one
optimisation over both arms. Its output is only a request; each arm's guard decides."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from controllers.mirror import Mirror, MirrorParams


@dataclass(frozen=True, slots=True)
class FollowInput:
    """One arm's inputs to the follower in one tick."""

    q_target: np.ndarray | None
    """The leader's joint angles in follower joint space [rad], None without a sample."""
    leader_time_s: float
    """Device time of the leader sample [s]."""
    age_s: float
    """Age of the leader sample [s]."""
    q: np.ndarray
    """The arm's joint angles [rad]. Shape (6,)."""
    joint_torque: np.ndarray
    """The arm's residual joint torque [N·m] (the sign of docs/architecture.md). Shape (6,)."""
    wrench: np.ndarray
    """The external wrench on the tool at the TCP, in base axes [N, N·m] (the F/T sensor's).
    Shape (6,)."""


class Follower(Protocol):
    """Speed requests [rad/s] of the arms in `inputs` that have a leader sample; the others
    get none (their guards stop them), but a batched controller still sees where they are."""

    def step(self, inputs: dict[str, FollowInput], dt_s: float) -> dict[str, np.ndarray]: ...

    def blend_ratio(self, arm: str) -> float | None:
        """The latest step's blend ratio M of `arm` (force control), None where there is none."""
        ...

    def report(self) -> dict[str, object]:
        """The follower's figures for the run report (empty where it has none)."""
        ...


class MirrorFollower:
    """SPARK's joint-space follower, one `Mirror` per arm."""

    def __init__(self, params: MirrorParams, arms: list[str]) -> None:
        self.mirrors = {arm: Mirror(params) for arm in arms}

    def step(self, inputs: dict[str, FollowInput], dt_s: float) -> dict[str, np.ndarray]:
        return {
            arm: self.mirrors[arm].step(i.q_target, i.leader_time_s, i.age_s, i.q)
            for arm, i in inputs.items()
            if i.q_target is not None
        }

    def blend_ratio(self, arm: str) -> float | None:
        return None

    def report(self) -> dict[str, object]:
        return {}
