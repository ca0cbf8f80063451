"""A simulated Robotiq 2F-85 behind the `Gripper` protocol: normalised width, speed and force.

The two fingers are coupled slide joints driven by one position servo on finger A. Each step the
servo's set point moves toward the commanded finger position at the commanded finger speed (as
the 2F-85 moves its fingers at a set speed); the grip force caps the servo's force.
"""

from __future__ import annotations

import math

import mujoco

from controllers.robot_model import Tool
from drivers.base import GripperState, clip_fraction
from sim.mjcf import ArmNames

STALL_SPEED_M_S = 0.005
"""A finger slower than this [m/s] has stopped."""
DETECT_GAP_M = 0.001
"""A stopped finger this far [m] short of its commanded position is held by an object."""


class MujocoGripper:
    """The gripper on one arm of the MuJoCo world."""

    def __init__(
        self, model: mujoco.MjModel, data: mujoco.MjData, names: ArmNames, tool: Tool
    ) -> None:
        self._model = model
        self._data = data
        self._tool = tool
        self._dt = model.opt.timestep
        self._half_stroke = tool.stroke_m / 2
        joint_a, joint_b = (model.joint(n) for n in names.finger_joints)
        self.finger_bodies = (int(joint_a.bodyid[0]), int(joint_b.bodyid[0]))
        """The two fingers' bodies (what touches a held object)."""
        self._qpos_a, self._qpos_b = int(joint_a.qposadr[0]), int(joint_b.qposadr[0])
        self._dof_a, self._dof_b = int(joint_a.dofadr[0]), int(joint_b.dofadr[0])
        self._actuator = model.actuator(names.gripper_actuator).id
        self._goal_m = self._half_stroke
        """Commanded finger position (distance from closed) [m]."""
        self._setpoint_m = self._half_stroke
        self._speed_m_s = tool.finger_speed_max_m_s
        self.command(1.0, 1.0, 0.0)

    def command(self, width: float, speed: float, force: float) -> None:
        """Move to `width` (0 closed … 1 open) at `speed` and with `force`, each 0 … 1 (clipped).

        Speed maps linearly onto the tool's finger speed range (each finger moves at it), force
        onto its grip force range (the force each finger presses an object with)."""
        for name, value in (("width", width), ("speed", speed), ("force", force)):
            if not math.isfinite(value):
                raise ValueError(f"gripper {name} must be finite, got {value}")
        tool = self._tool
        self._goal_m = clip_fraction(width) * self._half_stroke
        self._speed_m_s = tool.finger_speed_min_m_s + clip_fraction(speed) * (
            tool.finger_speed_max_m_s - tool.finger_speed_min_m_s
        )
        grip_n = tool.grip_force_min_n + clip_fraction(force) * (
            tool.grip_force_max_n - tool.grip_force_min_n
        )
        # Finger B is pulled along through the coupling, so finger A's servo pushes for both.
        self._model.actuator_forcerange[self._actuator] = (-2 * grip_n, 2 * grip_n)

    def state(self) -> GripperState:
        """Opening from the finger positions, and whether an object stopped them."""
        d = self._data
        finger = d.qpos[self._qpos_a]
        settled = self._setpoint_m == self._goal_m and abs(d.qvel[self._dof_a]) < STALL_SPEED_M_S
        return GripperState(
            width=clip_fraction((finger + d.qpos[self._qpos_b]) / (2 * self._half_stroke)),
            object_detected=bool(settled and abs(finger - self._goal_m) > DETECT_GAP_M),
        )

    # -- called by the world ------------------------------------------------------------------

    def reset(self, width: float) -> None:
        """Put the fingers at rest at `width` (0 … 1) with the set point there."""
        finger = clip_fraction(width) * self._half_stroke
        self._data.qpos[self._qpos_a] = self._data.qpos[self._qpos_b] = finger
        self._data.qvel[self._dof_a] = self._data.qvel[self._dof_b] = 0.0
        self._goal_m = self._setpoint_m = finger
        self._data.ctrl[self._actuator] = finger

    def actuate(self) -> None:
        """Move the servo's set point one step toward the commanded position."""
        gap = self._goal_m - self._setpoint_m
        if gap == 0.0:
            return
        step = self._speed_m_s * self._dt
        self._setpoint_m = (
            self._goal_m if abs(gap) <= step else self._setpoint_m + math.copysign(step, gap)
        )
        self._data.ctrl[self._actuator] = self._setpoint_m
