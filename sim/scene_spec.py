"""What the simulated bench looks like: where the arms stand, the table, the props, the servos."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from controllers.bounds import bounded, positive
from controllers.vectors import vector
from controllers.workcell import PLACE, ArmMount, Table

SPOT = vector(2, PLACE)
"""Where on the table a thing is, x and y in the world [m]."""
BASE_OVER_TABLE_M = (0.0, 0.5)
"""How far above the table top an arm's base may stand [m]: on it, or on a riser."""


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


Color = Literal["natural", "red", "green", "blue"]


class Prop(_Spec):
    """A chess piece or a marker pen standing on the table."""

    kind: Literal["pawn", "rook", "king", "marker"]
    xy_m: SPOT
    """Where it stands on the table [m]."""
    color: Color = "natural"


class Rope(_Spec):
    """A rope tied in an overhand knot, lying on the table (`sim.rope`)."""

    xy_m: SPOT
    """The knot's centre on the table [m]."""
    scale_m: Annotated[float, bounded(0.015, 0.05, "m")] = 0.025
    """The trefoil's scale: the knot spans about six times it [m]."""
    radius_m: Annotated[float, bounded(0.002, 0.01, "m")] = 0.005
    """The rope's radius [m]."""
    color: Color = "natural"


class Square(_Spec):
    """A coloured square marked on the table top (drawn only: nothing collides with it)."""

    xy_m: SPOT
    """Its centre on the table [m]."""
    size_m: Annotated[float, positive(0.3, "m")] = 0.07
    """Its side [m]."""
    color: Color


class Container(_Spec):
    """An open box standing on the table, fixed to it: the rigid stand-in of a pouch."""

    xy_m: SPOT
    """Its centre on the table [m]."""
    inner_m: vector(2, positive(0.5, "m")) = [0.16, 0.12]
    """Inside length and width [m]."""
    height_m: Annotated[float, positive(0.3, "m")] = 0.06
    """Height of its walls [m]."""


class Servo(_Spec):
    """The simulated joint drives: velocity servos, as UR's speedj loop behaves."""

    kv: vector(6, positive(6000.0, "N·m·s/rad"))
    """Velocity-servo gain per joint [N·m·s/rad]."""
    armature: vector(6, positive(5.0, "kg·m²"))
    """Reflected rotor inertia per joint [kg·m²]."""
    damping: vector(6, bounded(0.0, 10.0, "N·m·s/rad"))
    """Joint viscous damping [N·m·s/rad]."""


class ProtectiveStopLimits(_Spec):
    """When the emulated controller trips a protective stop."""

    tool_force_n: Annotated[float, positive(500.0, "N")] = 150.0
    """Norm of the external TCP force that trips a stop [N] (UR's default tool force limit)."""
    force_window_s: Annotated[float, positive(0.25, "s")] = 0.05
    """The force check reads the TCP force's norm averaged over this last stretch [s]: a
    model of the safety system's filtering, the same for every follower
    (docs/architecture.md, "The e-stop bench", says why 50 ms)."""
    joint_torque_nm: vector(6, positive(500.0, "N·m")) | None = None
    """Residual torque per joint that trips a stop [N·m]; None uses the joints' torque limits."""


class SceneSpec(_Spec):
    """The whole simulated bench."""

    timestep_s: Annotated[float, bounded(0.0005, 0.004, "s")] = 0.002
    """Physics step [s]; 2 ms is the UR5e controller cycle."""
    arms: list[ArmMount] = Field(min_length=1, max_length=2)
    table: Table
    props: list[Prop] = []
    ropes: list[Rope] = []
    squares: list[Square] = []
    containers: list[Container] = []
    servo: Servo
    protective_stop: ProtectiveStopLimits = ProtectiveStopLimits()

    @model_validator(mode="after")
    def _arms_at_the_table(self) -> SceneSpec:
        low, high = BASE_OVER_TABLE_M
        for k, arm in enumerate(self.arms):
            over = arm.base_pos_m[2] - self.table.top_z_m
            if not low <= over <= high:
                raise ValueError(
                    f"arms[{k}].base_pos_m[2] = {arm.base_pos_m[2]:g} m stands {over:g} m over "
                    f"table.top_z_m = {self.table.top_z_m:g} m: allowed [{low:g}, {high:g}] m"
                )
        return self
