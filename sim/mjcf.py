"""The MJCF of one UR5e with a two-finger gripper, built from the robot model's standard DH table.

Body i turns about its own z axis (joint i) and carries DH frame i as its child's frame:
the child sits at (a_i, 0, d_i) rotated by Rot_x(α_i), so MuJoCo's forward kinematics is
Rot_z(q_i) · Trans_z(d_i) · Trans_x(a_i) · Rot_x(α_i) exactly, as in `controllers.kinematics`.
The gripper body is DH frame 6 (the flange); the TCP site sits `tcp_offset_m` along its z axis.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from controllers.robot_model import Joint, RobotModel, Tool
from sim.scene_spec import Servo

LINK_RADII_M = (0.06, 0.054, 0.045, 0.04, 0.04, 0.035)
"""Collision capsule radius of each link [m], roughly the UR5e's housings."""
FINGER_MASS_FRACTION = 0.1
"""Share of the tool mass in each finger; the rest is the gripper body and coupling."""
FINGER_KP_N_M = 10_000.0
"""Finger position-servo stiffness [N/m]: stiff enough to squeeze with the full grip force
within a couple of centimetres of travel."""
FINGER_KV_N_S_M = 90.0
"""Finger position-servo damping [N·s/m]: about critical for the two coupled fingers."""
ARM_SOLREF = "0.004 1"
"""Contact time constant and damping ratio of arm and gripper geoms: stiff (2 physics steps),
so pressing on the table with 150 N sinks a fraction of a millimetre."""

_PALM_HALF_M = (0.035, 0.06, 0.045)
"""Half extents of the gripper's palm box [m], below the coupling."""
_COUPLING_H_M = 0.02
"""Height of the coupling between the flange and the palm [m]."""
_FINGER_HALF_M = (0.011, 0.006)
"""Half width (flange x) and half thickness (flange y) of a finger [m]."""
_WRIST_CAMERA_OUT_M = 0.02
"""How far the wrist camera stands out from the palm's side [m]."""
_WRIST_CAMERA_PAST_TCP_M = 0.08
"""The point on the tool axis, past the TCP, the wrist camera looks at [m]."""
_FINGERTIP_PAST_TCP_M = 0.01
"""How far the fingertips reach past the TCP [m]; the TCP lies between the finger pads."""


@dataclass(frozen=True, slots=True)
class ArmNames:
    """The MJCF names of one arm's parts; every one starts with the arm's prefix."""

    prefix: str
    base_body: str
    link_bodies: tuple[str, ...]
    """Bodies moved by joints 1..6."""
    joints: tuple[str, ...]
    actuators: tuple[str, ...]
    """Velocity servos of joints 1..6."""
    gripper_body: str
    """The gripper on the flange; its subtree is the payload the F/T sensor carries."""
    finger_joints: tuple[str, str]
    """Slide joints; each is a finger's distance from the closed position [m]."""
    gripper_actuator: str
    flange_site: str
    tcp_site: str
    force_sensor: str
    torque_sensor: str
    wrist_camera: str

    @classmethod
    def of(cls, prefix: str, robot: RobotModel) -> ArmNames:
        """The names `arm_mjcf` gives the parts of the arm with `prefix`."""
        return cls(
            prefix=prefix,
            base_body=f"{prefix}base",
            link_bodies=tuple(f"{prefix}{j.name}_link" for j in robot.joints),
            joints=tuple(f"{prefix}{j.name}" for j in robot.joints),
            actuators=tuple(f"{prefix}{j.name}_servo" for j in robot.joints),
            gripper_body=f"{prefix}gripper",
            finger_joints=(f"{prefix}finger_a", f"{prefix}finger_b"),
            gripper_actuator=f"{prefix}fingers",
            flange_site=f"{prefix}flange",
            tcp_site=f"{prefix}tcp",
            force_sensor=f"{prefix}flange_force",
            torque_sensor=f"{prefix}flange_torque",
            wrist_camera=f"{prefix}wrist",
        )


def fmt(values: float | Iterable[float]) -> str:
    """MJCF attribute text with full float precision (FK must match the DH table to 1e-9)."""
    if isinstance(values, int | float):
        return repr(float(values))
    return " ".join(repr(float(v)) for v in values)


def look_at(pos: Sequence[float], target: Sequence[float], up: Sequence[float]) -> np.ndarray:
    """MJCF camera `xyaxes` for a camera at `pos` looking at `target`, `up` (in the parent's
    frame) towards the picture's top."""
    forward = np.subtract(target, pos, dtype=float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    return np.concatenate([right, np.cross(right, forward)])


def quat_x(angle_rad: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a rotation about x."""
    return (math.cos(angle_rad / 2), math.sin(angle_rad / 2), 0.0, 0.0)


def quat_z(angle_rad: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a rotation about z."""
    return (math.cos(angle_rad / 2), 0.0, 0.0, math.sin(angle_rad / 2))


def rod_inertia(mass_kg: float, axis: np.ndarray, radius_m: float) -> np.ndarray:
    """Inertia [kg·m²] about the CoM of a solid rod along `axis` (its length is |axis|), as
    fullinertia (xx yy zz xy xz yz); a solid sphere of `radius_m` when the rod has no length.
    UR calls the UR5e's link inertias negligible; MuJoCo only needs plausible positive ones."""
    length = float(np.linalg.norm(axis))
    if length < 1e-9:
        i = 0.4 * mass_kg * radius_m**2
        return np.array([i, i, i, 0.0, 0.0, 0.0])
    u = axis / length
    across = mass_kg * (3 * radius_m**2 + length**2) / 12
    along = mass_kg * radius_m**2 / 2
    m = across * (np.eye(3) - np.outer(u, u)) + along * np.outer(u, u)
    return np.array([m[0, 0], m[1, 1], m[2, 2], m[0, 1], m[0, 2], m[1, 2]])


def box_inertia(mass_kg: float, half_m: Sequence[float]) -> tuple[float, float, float]:
    """Principal inertia [kg·m²] of a solid box with half extents `half_m`."""
    x, y, z = half_m
    return (
        mass_kg * (y * y + z * z) / 3,
        mass_kg * (x * x + z * z) / 3,
        mass_kg * (x * x + y * y) / 3,
    )


def _sub(parent: ET.Element, tag: str, **attrs: str) -> ET.Element:
    return ET.SubElement(parent, tag, attrs)


def arm_mjcf(
    robot: RobotModel,
    servo: Servo,
    prefix: str = "",
    base_pos_m: Sequence[float] = (0.0, 0.0, 0.0),
    base_yaw_rad: float = 0.0,
    collision_bit: int = 2,
) -> ET.Element:
    """A whole <mujoco> document holding one arm with its gripper, servos and F/T sensor.

    `collision_bit` is the arm's own contype bit; its geoms collide with every other bit but
    not with each other (a real arm's self-collision is the guard's business, not the physics').
    """
    names = ArmNames.of(prefix, robot)
    geom_class = {
        "contype": str(collision_bit),
        "conaffinity": str(0x7FFF_FFFF & ~collision_bit),
        "priority": "1",
        "solref": ARM_SOLREF,
    }
    root = ET.Element("mujoco", model=f"{prefix}{robot.name}")
    _sub(root, "compiler", angle="radian", autolimits="true")
    _sub(root, "option", integrator="implicitfast")
    world = _sub(root, "worldbody")
    actuators = _sub(root, "actuator")

    body = _sub(
        world, "body", name=names.base_body, pos=fmt(base_pos_m), quat=fmt(quat_z(base_yaw_rad))
    )
    _sub(
        body,
        "geom",
        name=f"{prefix}mount",
        type="cylinder",
        size="0.075 0.04",
        pos="0 0 0.04",
        rgba="0.3 0.3 0.32 1",
        **geom_class,
    )
    for i, joint in enumerate(robot.joints):
        body = _sub(body, "body", name=names.link_bodies[i])
        if i > 0:
            prev = robot.joints[i - 1]
            body.set("pos", fmt((prev.a_m, 0.0, prev.d_m)))
            body.set("quat", fmt(quat_x(prev.alpha_rad)))
        _link(body, joint, i, names, servo, geom_class)
        _sub(
            actuators,
            "velocity",
            name=names.actuators[i],
            joint=names.joints[i],
            kv=fmt(servo.kv[i]),
        )
    last = robot.joints[-1]
    gripper = _sub(
        body,
        "body",
        name=names.gripper_body,
        pos=fmt((last.a_m, 0.0, last.d_m)),
        quat=fmt(quat_x(last.alpha_rad)),
        gravcomp="1",
    )
    _gripper(root, gripper, robot.tool, names, geom_class)
    return root


def _link(
    body: ET.Element,
    joint: Joint,
    i: int,
    names: ArmNames,
    servo: Servo,
    geom_class: dict[str, str],
) -> None:
    """Joint i, its link's inertial (DH-frame CoM moved into body coordinates) and capsule."""
    body.set("gravcomp", "1")
    torque = fmt((-joint.torque_max_nm, joint.torque_max_nm))
    _sub(
        body,
        "joint",
        name=names.joints[i],
        type="hinge",
        axis="0 0 1",
        range=fmt((joint.q_min_rad, joint.q_max_rad)),
        armature=fmt(servo.armature[i]),
        damping=fmt(servo.damping[i]),
        actuatorfrcrange=torque,
        actuatorfrclimited="true",
        actuatorgravcomp="true",
    )
    child = np.array([joint.a_m, 0.0, joint.d_m])
    ca, sa = math.cos(joint.alpha_rad), math.sin(joint.alpha_rad)
    rot_x = np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
    com = child + rot_x @ np.asarray(joint.com_m)
    radius = LINK_RADII_M[i]
    _sub(
        body,
        "inertial",
        pos=fmt(com),
        mass=fmt(joint.mass_kg),
        fullinertia=fmt(rod_inertia(joint.mass_kg, child, radius)),
    )
    # The first capsule starts above the mounting plane so it never touches what the base stands on.
    start = np.array([0.0, 0.0, radius + 0.005]) if i == 0 else np.zeros(3)
    geom = {"name": f"{names.link_bodies[i]}_geom", "rgba": "0.62 0.68 0.74 1"}
    if np.linalg.norm(child - start) > 1e-6:
        _sub(
            body,
            "geom",
            type="capsule",
            fromto=fmt((*start, *child)),
            size=fmt(radius),
            **geom,
            **geom_class,
        )
    else:
        _sub(body, "geom", type="sphere", size=fmt(radius), **geom, **geom_class)


def _gripper(
    root: ET.Element, body: ET.Element, tool: Tool, names: ArmNames, geom_class: dict[str, str]
) -> None:
    """The 2F-85 stand-in: coupling, palm, two coupled slide fingers, flange and TCP sites."""
    finger_mass = FINGER_MASS_FRACTION * tool.mass_kg
    base_mass = tool.mass_kg - 2 * finger_mass
    palm_z = _COUPLING_H_M + _PALM_HALF_M[2]
    length = palm_z + _PALM_HALF_M[2]
    base_half = (_PALM_HALF_M[0], _PALM_HALF_M[1], length / 2)
    _sub(
        body,
        "inertial",
        pos=fmt((0.0, 0.0, length / 2)),
        mass=fmt(base_mass),
        diaginertia=fmt(box_inertia(base_mass, base_half)),
    )
    dark = "0.15 0.15 0.17 1"
    _sub(
        body,
        "geom",
        name=f"{names.gripper_body}_coupling",
        type="cylinder",
        rgba=dark,
        size=fmt((0.0375, _COUPLING_H_M / 2)),
        pos=fmt((0.0, 0.0, _COUPLING_H_M / 2)),
        **geom_class,
    )
    _sub(
        body,
        "geom",
        name=f"{names.gripper_body}_palm",
        type="box",
        size=fmt(_PALM_HALF_M),
        pos=fmt((0.0, 0.0, palm_z)),
        rgba=dark,
        **geom_class,
    )
    _sub(body, "site", name=names.flange_site, size="0.01", rgba="1 0.5 0 1")
    _sub(
        body,
        "site",
        name=names.tcp_site,
        pos=fmt((0.0, 0.0, tool.tcp_offset_m)),
        size="0.008",
        rgba="0 1 0 1",
    )

    # The wrist camera: on the palm's side, looking past the fingertips, the palm's far side
    # at the picture's top (as a camera clamped to a 2F-85's coupling sees the grasp).
    camera_pos = (0.0, -(_PALM_HALF_M[1] + _WRIST_CAMERA_OUT_M), palm_z)
    target = (0.0, 0.0, tool.tcp_offset_m + _WRIST_CAMERA_PAST_TCP_M)
    _sub(body, "camera", name=names.wrist_camera, pos=fmt(camera_pos), fovy="75",
         xyaxes=fmt(look_at(camera_pos, target, (0.0, 1.0, 0.0))))  # fmt: skip

    finger_top = length
    finger_bottom = tool.tcp_offset_m + _FINGERTIP_PAST_TCP_M
    half = (_FINGER_HALF_M[0], _FINGER_HALF_M[1], (finger_bottom - finger_top) / 2)
    for name, side in zip(names.finger_joints, (1.0, -1.0), strict=True):
        finger = _sub(body, "body", name=f"{name}_body", gravcomp="1")
        _sub(
            finger,
            "joint",
            name=name,
            type="slide",
            axis=fmt((0.0, side, 0.0)),
            range=fmt((0.0, tool.stroke_m / 2)),
            armature="0.01",
            damping="1",
        )
        center = (0.0, side * half[1], (finger_top + finger_bottom) / 2)
        _sub(
            finger,
            "inertial",
            pos=fmt(center),
            mass=fmt(finger_mass),
            diaginertia=fmt(box_inertia(finger_mass, half)),
        )
        _sub(
            finger,
            "geom",
            name=f"{name}_pad",
            type="box",
            size=fmt(half),
            pos=fmt(center),
            rgba="0.25 0.25 0.28 1",
            friction="1.2 0.02 0.001",
            condim="4",
            **geom_class,
        )

    a, b = names.finger_joints
    _sub(
        _sub(root, "equality"), "joint", joint1=b, joint2=a, polycoef="0 1 0 0 0", solref="0.004 1"
    )
    _sub(
        root.find("actuator"),
        "position",
        name=names.gripper_actuator,
        joint=a,
        kp=fmt(FINGER_KP_N_M),
        kv=fmt(FINGER_KV_N_S_M),
        ctrlrange=fmt((0.0, tool.stroke_m / 2)),
        forcerange=fmt((-2 * tool.grip_force_max_n, 2 * tool.grip_force_max_n)),
    )
    sensors = _sub(root, "sensor")
    _sub(sensors, "force", name=names.force_sensor, site=names.flange_site)
    _sub(sensors, "torque", name=names.torque_sensor, site=names.flange_site)
