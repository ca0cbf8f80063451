"""The follower arm's published model: standard DH table, link inertial data and joint limits."""

from __future__ import annotations

import math
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from controllers.bounds import bounded, positive
from controllers.vectors import vector

JOINT_ANGLE = bounded(-2 * math.pi, 2 * math.pi, "rad")
"""Any joint angle of the arm: the UR5e's joints turn ±360° (configs/ur5e.toml)."""
LINK = bounded(-1.0, 1.0, "m")
"""A DH length or a centre-of-mass coordinate: the UR5e's longest link is 0.425 m."""


class Joint(BaseModel):
    """One row of the DH table with the link that joint moves."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    a_m: Annotated[float, LINK]
    """DH link length a [m] (UR's "a", Wikipedia's "r")."""
    d_m: Annotated[float, LINK]
    """DH link offset d [m]."""
    alpha_rad: Annotated[float, bounded(-math.pi, math.pi, "rad")]
    """DH link twist α [rad]."""
    mass_kg: Annotated[float, positive(20.0, "kg")]
    """Mass of the link this joint moves [kg]."""
    com_m: vector(3, LINK)
    """Centre of mass of the link in its DH frame [m]."""
    q_min_rad: Annotated[float, JOINT_ANGLE]
    """Lower position limit [rad]."""
    q_max_rad: Annotated[float, JOINT_ANGLE]
    """Upper position limit [rad]."""
    speed_max_rad_s: Annotated[float, positive(2 * math.pi, "rad/s")]
    """Maximum joint speed [rad/s]."""
    torque_max_nm: Annotated[float, positive(500.0, "N·m")]
    """Maximum joint torque [N·m]."""

    @model_validator(mode="after")
    def _range_is_a_range(self) -> Joint:
        if self.q_min_rad >= self.q_max_rad:
            raise ValueError(f"{self.name}: q_min_rad = {self.q_min_rad:g} must be below "
                             f"q_max_rad = {self.q_max_rad:g}")  # fmt: skip
        return self


class Tool(BaseModel):
    """The gripper on the flange, as the arm sees it (payload and TCP)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    mass_kg: Annotated[float, positive(5.0, "kg")]
    """Payload mass [kg]: the UR5e carries up to 5 kg."""
    tcp_offset_m: Annotated[float, positive(0.5, "m")]
    """Distance from the flange to the TCP along the flange z axis [m]."""
    stroke_m: Annotated[float, positive(0.3, "m")]
    """Full opening between the fingers [m]."""
    grip_force_min_n: Annotated[float, positive(500.0, "N")]
    """Grip force at the lowest force setting [N]."""
    grip_force_max_n: Annotated[float, positive(500.0, "N")]
    """Grip force at the highest force setting [N]."""
    finger_speed_min_m_s: Annotated[float, positive(1.0, "m/s")]
    """Finger closing speed at the lowest speed setting [m/s]."""
    finger_speed_max_m_s: Annotated[float, positive(1.0, "m/s")]
    """Finger closing speed at the highest speed setting [m/s]."""

    @model_validator(mode="after")
    def _lowest_below_highest(self) -> Tool:
        for low, high in (("grip_force_min_n", "grip_force_max_n"),
                          ("finger_speed_min_m_s", "finger_speed_max_m_s")):  # fmt: skip
            if getattr(self, low) > getattr(self, high):
                raise ValueError(f"{low} = {getattr(self, low):g} exceeds "
                                 f"{high} = {getattr(self, high):g}")  # fmt: skip
        return self


class RobotModel(BaseModel):
    """A six-joint arm with its tool; arrays are derived once and read-only."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    joints: list[Joint] = Field(min_length=6, max_length=6)
    tool: Tool

    def column(self, field: str) -> np.ndarray:
        """One joint field for all joints. Shape (6,), read-only."""
        values = np.array([getattr(j, field) for j in self.joints], dtype=np.float64)
        values.setflags(write=False)
        return values
