"""The workcell the arms stand in: where each arm's base is and where the table top is. The
guard's floor, the force controller's clearance and floor terms and the simulated scene all
take their geometry from here."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict

from controllers.bounds import bounded, positive
from controllers.robot_model import JOINT_ANGLE
from controllers.vectors import vector

PLACE = bounded(-2.0, 2.0, "m")
"""A coordinate in the workcell: within 2 m of the world's origin (the simulated floor is
8 m × 8 m around it)."""
JOINTS = vector(6, JOINT_ANGLE)
"""A pose of the arm: its six joint angles [rad]."""


class ArmMount(BaseModel):
    """One follower arm on the bench."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: Literal["left", "right"]
    base_pos_m: vector(3, PLACE)
    """Base origin in the world [m]."""
    base_yaw_rad: Annotated[float, bounded(-math.pi, math.pi, "rad")]
    """Rotation of the base about the world z axis [rad]."""
    start_q_rad: JOINTS
    """Joint angles the arm starts at [rad]."""
    home_q_rad: JOINTS | None = None
    """Joint angles `home` returns the arm to [rad]; None: `start_q_rad`."""

    @property
    def home_q(self) -> tuple[float, ...]:
        return tuple(self.start_q_rad if self.home_q_rad is None else self.home_q_rad)


class Table(BaseModel):
    """The table in front of (and under) the arms."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    top_z_m: Annotated[float, bounded(0.3, 1.5, "m")]
    """Height of the table top in the world [m], over the floor at z = 0."""
    center_xy_m: vector(2, PLACE)
    """Centre of the table top [m]."""
    size_xy_m: vector(2, positive(4.0, "m"))
    """Length and width of the table top [m]."""
