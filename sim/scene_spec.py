"""What the simulated bench looks like: where the arms stand, the table, the props, the servos."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from controllers.vectors import Vec2, Vec6
from controllers.workcell import ArmMount, Table


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


Color = Literal["natural", "red", "green", "blue"]


class Prop(_Spec):
    """A chess piece or a marker pen standing on the table."""

    kind: Literal["pawn", "rook", "king", "marker"]
    xy_m: Vec2
    """Where it stands on the table [m]."""
    color: Color = "natural"


class Rope(_Spec):
    """A rope tied in an overhand knot, lying on the table (`sim.rope`)."""

    xy_m: Vec2
    """The knot's centre on the table [m]."""
    scale_m: float = Field(default=0.025, ge=0.015, le=0.05)
    """The trefoil's scale: the knot spans about six times it [m]."""
    radius_m: float = Field(default=0.005, ge=0.002, le=0.01)
    """The rope's radius [m]."""
    color: Color = "natural"


class Square(_Spec):
    """A coloured square marked on the table top (drawn only: nothing collides with it)."""

    xy_m: Vec2
    """Its centre on the table [m]."""
    size_m: float = Field(default=0.07, gt=0, le=0.3)
    """Its side [m]."""
    color: Color


class Container(_Spec):
    """An open box standing on the table, fixed to it: the rigid stand-in of a pouch."""

    xy_m: Vec2
    """Its centre on the table [m]."""
    inner_m: Vec2 = (0.16, 0.12)
    """Inside length and width [m]."""
    height_m: float = Field(default=0.06, gt=0, le=0.3)
    """Height of its walls [m]."""


class Servo(_Spec):
    """The simulated joint drives: velocity servos, as UR's speedj loop behaves."""

    kv: Vec6
    """Velocity-servo gain per joint [N·m·s/rad]."""
    armature: Vec6
    """Reflected rotor inertia per joint [kg·m²]."""
    damping: Vec6
    """Joint viscous damping [N·m·s/rad]."""


class ProtectiveStopLimits(_Spec):
    """When the emulated controller trips a protective stop."""

    tool_force_n: float = Field(default=150.0, gt=0)
    """Norm of the external TCP force that trips a stop [N] (UR's default tool force limit)."""
    force_window_s: float = Field(default=0.05, gt=0, le=0.25)
    """The force check reads the TCP force's norm averaged over this last stretch [s]: a
    model of the safety system's filtering, the same for every follower
    (docs/architecture.md, "The e-stop bench", says why 50 ms)."""
    joint_torque_nm: Vec6 | None = None
    """Residual torque per joint that trips a stop [N·m]; None uses the joints' torque limits."""


class SceneSpec(_Spec):
    """The whole simulated bench."""

    timestep_s: float = Field(default=0.002, gt=0)
    """Physics step [s]; 2 ms is the UR5e controller cycle."""
    arms: list[ArmMount] = Field(min_length=1, max_length=2)
    table: Table
    props: list[Prop] = []
    ropes: list[Rope] = []
    squares: list[Square] = []
    containers: list[Container] = []
    servo: Servo
    protective_stop: ProtectiveStopLimits = ProtectiveStopLimits()
