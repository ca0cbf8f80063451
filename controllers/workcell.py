"""The workcell the arms stand in: where each arm's base is and where the table top is. The
guard's floor, the force controller's clearance and floor terms and the simulated scene all
take their geometry from here."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict

from controllers.vectors import Vec2, Vec3, Vec6


class ArmMount(BaseModel):
    """One follower arm on the bench."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: Literal["left", "right"]
    base_pos_m: Vec3
    """Base origin in the world [m]."""
    base_yaw_rad: float
    """Rotation of the base about the world z axis [rad]."""
    start_q_rad: Vec6
    """Joint angles the arm starts at [rad]."""
    home_q_rad: Vec6 | None = None
    """Joint angles `home` returns the arm to [rad]; None: `start_q_rad`."""

    @property
    def home_q(self) -> tuple[float, ...]:
        return tuple(self.start_q_rad if self.home_q_rad is None else self.home_q_rad)


class Table(BaseModel):
    """The table in front of (and under) the arms."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    top_z_m: float
    """Height of the table top in the world [m]."""
    center_xy_m: Vec2
    """Centre of the table top [m]."""
    size_xy_m: Vec2
    """Length and width of the table top [m]."""
