"""The SPARK mirror follower: a joint-space P controller with leader-velocity feed-forward.

qd = k_ff · q̇_leader + k_p · wrap(q_leader − q). SPARK's published pure P law (k_ff = 0) lags a
leader moving at v by v/k_p; the feed-forward removes most of that lag, which is what lets the
follower track a 1 rad/s motion within a few hundredths of a radian at a stable gain.
"""

from __future__ import annotations

from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict

from controllers.bounds import bounded, positive
from controllers.joint_map import wrap_angle


class MirrorParams(BaseModel):
    """Gains of the mirror follower."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kp_1_s: Annotated[float, positive(100.0, "1/s")] = 20.0
    """Position gain [1/s]."""
    kff: Annotated[float, bounded(0.0, 1.0)] = 1.0
    """Share of the leader's velocity fed forward (0 = the published pure P follower)."""
    velocity_filter_s: Annotated[float, bounded(0.0, 1.0, "s")] = 0.01
    """Time constant of the low-pass on the leader velocity estimate [s]."""
    feedforward_hold_s: Annotated[float, positive(0.5, "s")] = 0.05
    """A leader sample older than this gets no feed-forward [s]: a leader that went quiet
    must not drag the arm on at its last speed until the watchdog trips."""


class Mirror:
    """Follows one leader arm; keeps the leader-velocity estimate between ticks."""

    def __init__(self, params: MirrorParams) -> None:
        self.params = params
        self._last_q: np.ndarray | None = None
        self._last_t = 0.0
        self._velocity = np.zeros(6)

    def reset(self) -> None:
        """Forget the velocity estimate (after a gap in the leader stream)."""
        self._last_q = None
        self._velocity = np.zeros(6)

    def leader_velocity(self, q_leader: np.ndarray, t_s: float) -> np.ndarray:
        """Low-passed finite-difference velocity of the leader [rad/s], updated per new sample."""
        if self._last_q is not None and t_s > self._last_t:
            dt = t_s - self._last_t
            raw = wrap_angle(q_leader - self._last_q) / dt
            blend = dt / (dt + self.params.velocity_filter_s)
            self._velocity = self._velocity + blend * (raw - self._velocity)
        if self._last_q is None or t_s > self._last_t:
            self._last_q, self._last_t = q_leader.copy(), t_s
        return self._velocity

    def step(
        self, q_leader: np.ndarray, leader_time_s: float, age_s: float, q: np.ndarray
    ) -> np.ndarray:
        """Joint speed command [rad/s] that brings `q` onto `q_leader`, whose sample was taken
        at device time `leader_time_s` and is `age_s` old [s]. Shapes (6,) → (6,)."""
        v = self.fresh_velocity(q_leader, leader_time_s, age_s)
        return self.params.kff * v + self.params.kp_1_s * wrap_angle(q_leader - q)

    def fresh_velocity(
        self, q_leader: np.ndarray, leader_time_s: float, age_s: float
    ) -> np.ndarray:
        """`leader_velocity`, or zero for a sample older than `feedforward_hold_s` (a leader
        gone quiet must not drag the arm on at its last speed) [rad/s]."""
        v = self.leader_velocity(q_leader, leader_time_s)
        return v if age_s <= self.params.feedforward_hold_s else np.zeros(6)
