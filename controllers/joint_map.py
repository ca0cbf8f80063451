"""Leader joint angles to follower joint angles: offset, sign and a wrap about the range middle.

SPARK's links are the UR5e's at 1:2 scale, so after calibration the angles map one to one:
q_follower = wrap(sign · q_leader + offset) about the middle of each joint's range.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from controllers.robot_model import JOINT_ANGLE
from controllers.vectors import vector


def wrap_angle(x: np.ndarray) -> np.ndarray:
    """Angles folded into [-π, π) [rad]."""
    return (x + np.pi) % (2.0 * np.pi) - np.pi


class JointMapParams(BaseModel):
    """One leader arm's calibration."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    offset_rad: vector(6, JOINT_ANGLE) = [0.0] * 6
    """Added after the sign [rad]."""
    sign: Annotated[list[Literal[1, -1]], Field(min_length=6, max_length=6)] = [1] * 6
    """+1 or -1 per joint: whether the leader joint turns the follower's way."""


class JointMap:
    """Maps leader angles into the follower's joint ranges."""

    def __init__(self, params: JointMapParams, q_min: np.ndarray, q_max: np.ndarray) -> None:
        self.offset = np.array(params.offset_rad)
        self.sign = np.array(params.sign, dtype=np.float64)
        self.middle = (np.asarray(q_min) + np.asarray(q_max)) / 2.0

    def __call__(self, q_leader: np.ndarray) -> np.ndarray:
        """Follower joint angles for `q_leader` [rad]. Shape (6,) → (6,)."""
        q = self.sign * q_leader + self.offset
        return self.middle + wrap_angle(q - self.middle)
